"""Writers (and readers) of 3D results: npz, aniposelib-style CSV, OpenSim / Pose2Sim TRC, C3D.

Every writer writes a temporary file in the target folder and renames it, so an
interrupted run leaves the old file or the new one, never a truncated file.
Numbers are written with 17 significant digits, so they read back exactly.
"""

from __future__ import annotations

import csv
import io as _io
from pathlib import Path

import numpy as np

from .._validation import as_float_array
from ..exceptions import DataError, ProblemError
from ._atomic import atomic_write, read_npz_arrays
from ._poses import Poses, _check_joints, _check_rate, _frames
from .trc import AXES, TRC, read_trc, to_trc_axes

__all__ = ["Poses", "write_npz", "read_npz", "write_csv", "read_csv", "write_trc", "write_result", "RESULT_FORMATS"]

#: Output formats of :func:`write_result`, by suffix.
RESULT_FORMATS = (".npz", ".csv", ".trc", ".c3d")

#: Length units the TRC writer converts from, to metres.
_TO_METRES = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}


# -- npz -----------------------------------------------------------------------------------
def write_npz(path, joints, joint_names, status=None, bone_lengths=None, units: str = "mm", frames=None,
              **extras) -> Path:
    """Write 3D results to ``.npz`` (atomically).

    Parameters
    ----------
    path : str or Path
    joints : array_like, shape (F, J, 3)
        In ``units`` (the calibration's).
    joint_names : sequence of str, (J,)
    status : sequence, (F,), optional
        Per-frame status words (``"solved"``, ``"degenerate"``, ...).
    bone_lengths : array_like, shape (J-1,) or (F, J-1), optional
        In ``units``; bones ordered by distal joint.
    units : str
    frames : array_like (F,), optional
        Frame numbers.
    **extras : arrays
        Stored under their own names (e.g. ``reprojection_error`` (F,) in pixels).

    Keys: ``joints``, ``joint_names``, ``status``, ``bone_lengths``, ``units``, ``frames``
    and the extras. ``status`` is an empty array and ``bone_lengths`` a (0,) array when not given.
    """
    X, names = _check_joints(joints, joint_names)
    F = X.shape[0]
    st = np.array([str(s) for s in (status if status is not None else [])], dtype=str)
    if status is not None and st.shape != (F,):
        raise ProblemError(f"status: expected {F} entries (one per frame), got {st.shape[0]}")
    arrays = {"joints": X, "joint_names": np.array(names), "status": st,
              "bone_lengths": np.zeros(0) if bone_lengths is None else as_float_array(bone_lengths, "bone_lengths"),
              "units": np.array(str(units)), "frames": _frames(frames, F)}
    for key, value in extras.items():
        arrays[key] = np.asarray(value)
    with atomic_write(path, "wb") as handle:
        np.savez(handle, **arrays)
    return Path(path)


def read_npz(path) -> Poses:
    """Read a file written by :func:`write_npz`."""
    path = Path(path)
    arrays = read_npz_arrays(path, "result file")
    for key in ("joints", "joint_names"):
        if key not in arrays:
            raise DataError(f"{path}: no {key!r} array; expected a file written by st_opt.io.write_npz")
    status = arrays.pop("status", np.zeros(0, dtype=str))
    lengths = arrays.pop("bone_lengths", np.zeros(0))
    return Poses(joints=arrays.pop("joints"), joint_names=tuple(str(n) for n in arrays.pop("joint_names")),
                 status=status if status.size else None, bone_lengths=lengths if lengths.size else None,
                 units=str(arrays.pop("units", "")), frames=arrays.pop("frames", None), extras=arrays)


# -- CSV (aniposelib) -----------------------------------------------------------------------
def write_csv(path, joints, joint_names, error=None, ncams=None, frames=None, status=None, units=None) -> Path:
    """Write 3D results as CSV in the aniposelib layout (atomically).

    Columns, per joint in order: ``{joint}_x, {joint}_y, {joint}_z`` (calibration units),
    ``{joint}_error`` (mean reprojection error over the views that see the joint, pixels) and
    ``{joint}_ncams`` (views with confidence > 0); then ``fnum`` (frame number) and, when given,
    ``status`` and ``units`` (the length unit of the coordinates, on every row). Missing values
    are written as ``nan``.

    Parameters
    ----------
    joints : array_like, shape (F, J, 3)
    joint_names : sequence of str, (J,)
    error : array_like, shape (F, J), optional
    ncams : array_like, shape (F, J), optional
    frames : array_like, shape (F,), optional
    status : sequence (F,), optional
    units : str, optional
        The calibration's length unit, recorded in a ``units`` column.
    """
    X, names = _check_joints(joints, joint_names)
    F, J = X.shape[:2]
    err = np.full((F, J), np.nan) if error is None else as_float_array(error, "error").reshape(F, J)
    nc = np.zeros((F, J), dtype=int) if ncams is None else np.asarray(ncams, dtype=int).reshape(F, J)
    fnum = _frames(frames, F)
    header = [f"{n}_{s}" for n in names for s in ("x", "y", "z", "error", "ncams")] + ["fnum"]
    if status is not None:
        header.append("status")
        st = [str(s) for s in status]
        if len(st) != F:
            raise ProblemError(f"status: expected {F} entries (one per frame), got {len(st)}")
    if units is not None:
        header.append("units")
    buf = _io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for f in range(F):
        row = []
        for j in range(J):
            row += [_num(X[f, j, 0]), _num(X[f, j, 1]), _num(X[f, j, 2]), _num(err[f, j]), str(int(nc[f, j]))]
        row.append(str(int(fnum[f])))
        if status is not None:
            row.append(st[f])
        if units is not None:
            row.append(str(units))
        writer.writerow(row)
    with atomic_write(path, "w", newline="") as handle:
        handle.write(buf.getvalue())
    return Path(path)


def _num(value) -> str:
    return "nan" if not np.isfinite(value) else repr(float(value))


def read_csv(path) -> Poses:
    """Read a CSV written by :func:`write_csv` (or by aniposelib: ``_x/_y/_z/_error/_ncams`` columns)."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read the CSV file ({exc})") from None
    if len(rows) < 2:
        raise DataError(f"{path}: expected a header and at least one row, got {len(rows)} line(s)")
    header = rows[0]
    names = [h[:-2] for h in header if h.endswith("_x") and h[:-2] + "_y" in header and h[:-2] + "_z" in header]
    if not names:
        raise DataError(f"{path}: no {{joint}}_x/_y/_z columns; expected an aniposelib-style CSV")
    col = {h: i for i, h in enumerate(header)}
    body = rows[1:]
    try:
        table = lambda key, kind=float: np.array([kind(r[col[key]]) for r in body])  # noqa: E731
        X = np.stack([np.stack([table(f"{n}_{a}") for a in "xyz"], -1) for n in names], 1)
        err = np.stack([table(f"{n}_error") for n in names], 1) if f"{names[0]}_error" in col else None
        nc = np.stack([table(f"{n}_ncams", lambda v: int(float(v))) for n in names], 1) \
            if f"{names[0]}_ncams" in col else None
        frames = table("fnum", lambda v: int(float(v))) if "fnum" in col else np.arange(len(body))
    except (ValueError, IndexError) as exc:
        raise DataError(f"{path}: a row is short or holds a non-number ({exc})") from None
    status = np.array([r[col["status"]] for r in body]) if "status" in col else None
    return Poses(joints=X, joint_names=tuple(names), status=status, frames=frames,
                 extras={"error": err, "ncams": nc})


# -- TRC ------------------------------------------------------------------------------------
def write_trc(path, joints, joint_names, rate: float = 60.0, units: str = "mm", axes: str = "opensim",
              frames=None) -> Path:
    """Write an OpenSim / Pose2Sim ``.trc`` marker file, in metres (atomically).

    Parameters
    ----------
    joints : array_like, shape (F, J, 3)
        In ``units``, in the calibration's world frame.
    joint_names : sequence of str, (J,)
        Marker names.
    rate : float
        Frames per second (``DataRate``); ``Time`` is frame number / rate.
    units : {"mm", "cm", "m"}
        Unit of ``joints``; the file is always in metres.
    axes : {"opensim", "calibration"}
        ``"opensim"``: the calibration world is taken as Z-up and written in OpenSim's Y-up axes,
        ``(X, Y, Z)_opensim = (y, z, x)_world`` (as Pose2Sim does); ``"calibration"``: as is.
    frames : array_like (F,), optional
        Frame numbers (``Frame#``); default 1..F.

    NaN joints are written as empty cells.
    """
    X, names = _check_joints(joints, joint_names)
    if units not in _TO_METRES:
        raise ProblemError(f"units: expected one of {sorted(_TO_METRES)} to convert to metres, got {units!r}")
    _check_rate(rate)
    F, J = X.shape[:2]
    numbers = _frames(frames, F) if frames is not None else np.arange(1, F + 1)
    Y = to_trc_axes(X, axes) * _TO_METRES[units]
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate:g}\t{rate:g}\t{F}\t{J}\tm\t{rate:g}\t{int(numbers[0]) if F else 0}\t{F}",
             "Frame#\tTime\t" + "\t".join(f"{n}\t\t" for n in names),
             "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(J)), ""]
    body = []
    for f in range(F):
        cells = [str(int(numbers[f])), repr(float(numbers[f]) / float(rate))]
        cells += ["" if not np.isfinite(v) else repr(float(v)) for v in Y[f].ravel()]
        body.append("\t".join(cells))
    with atomic_write(path, "w", newline="\n") as handle:
        handle.write("\n".join(lines[:5]) + "\n" + "\n".join(body) + "\n")
    return Path(path)


# -- dispatch -------------------------------------------------------------------------------
def write_result(path, skeleton, joints, status=None, bone_lengths=None, units: str = "mm", frames=None,
                 error=None, ncams=None, rate: float = 60.0, axes: str = "opensim", **extras) -> Path:
    """Write a result in the format given by ``path``'s suffix: ``.npz``, ``.csv``, ``.trc`` or ``.c3d``.

    ``.c3d`` (:func:`~st_opt.io.c3d.write_c3d`) holds the joints in ``units`` with their labels, ``rate``
    and ``frames``; status, lengths, errors and extras go only to ``.npz`` (and partly ``.csv``).
    """
    suffix = Path(path).suffix.lower()
    names = skeleton.names
    if suffix == ".npz":
        if error is not None:
            extras["joint_error"] = error
        if ncams is not None:
            extras["ncams"] = ncams
        return write_npz(path, joints, names, status, bone_lengths, units, frames, **extras)
    if suffix == ".csv":
        return write_csv(path, joints, names, error, ncams, frames, status, units=units)
    if suffix == ".trc":
        return write_trc(path, joints, names, rate=rate, units=units, axes=axes,
                         frames=None if frames is None else np.asarray(frames) + 1)
    if suffix == ".c3d":
        from .c3d import write_c3d
        return write_c3d(path, joints, names, rate=rate, units=units, frames=frames)
    raise DataError(f"{path}: unknown output format {suffix or '(none)'!r}; expected "
                    f"{', '.join(RESULT_FORMATS[:-1])} or {RESULT_FORMATS[-1]}")


__all__ += ["AXES", "TRC", "read_trc"]
