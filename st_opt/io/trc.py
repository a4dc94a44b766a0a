"""OpenSim / Pose2Sim ``.trc`` marker files."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..exceptions import DataError

__all__ = ["TRC", "read_trc", "to_trc_axes", "from_trc_axes", "AXES"]

#: Axis conventions of :func:`st_opt.io.write_trc` and :meth:`TRC.world`.
AXES = ("opensim", "calibration")


@dataclass
class TRC:
    """The content of a ``.trc`` file.

    Attributes
    ----------
    markers : list of str
    positions : ndarray, shape (F, M, 3), in ``units``
    times : ndarray, shape (F,), seconds
    frame_numbers : ndarray, shape (F,)
    rate : float, frames per second
    units : str, as written in the header (``"m"`` or ``"mm"``)
    """

    markers: list
    positions: np.ndarray
    times: np.ndarray
    frame_numbers: np.ndarray
    rate: float
    units: str

    def world(self, units: str = "mm", axes: str = "opensim") -> np.ndarray:
        """Marker positions in a calibration world frame, shape (F, M, 3), in ``units``.

        ``axes`` undoes :func:`to_trc_axes`: ``"opensim"`` maps OpenSim's Y-up axes back to a
        Z-up world, ``(x, y, z)_world = (Z, X, Y)_opensim``; ``"calibration"`` keeps them.
        """
        scale = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}
        if self.units not in scale or units not in scale:
            raise DataError(f"units: cannot convert {self.units!r} to {units!r}; expected m, cm or mm")
        return from_trc_axes(self.positions, axes) * (scale[self.units] / scale[units])


def to_trc_axes(points: np.ndarray, axes: str = "opensim") -> np.ndarray:
    """World points (..., 3) in the TRC axis convention ``axes`` (see :func:`st_opt.io.write_trc`)."""
    points = np.asarray(points, dtype=float)
    if axes == "opensim":
        return points[..., [1, 2, 0]]
    if axes == "calibration":
        return points.copy()
    raise DataError(f"axes: expected one of {list(AXES)}, got {axes!r}")


def from_trc_axes(points: np.ndarray, axes: str = "opensim") -> np.ndarray:
    """The inverse of :func:`to_trc_axes`."""
    points = np.asarray(points, dtype=float)
    if axes == "opensim":
        return points[..., [2, 0, 1]]
    if axes == "calibration":
        return points.copy()
    raise DataError(f"axes: expected one of {list(AXES)}, got {axes!r}")


def read_trc(path) -> TRC:
    """Read a ``.trc`` file (tab-separated, five header lines).

    Raises
    ------
    DataError
        If the file is missing or does not follow the format; the message names the file.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="strict").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read the TRC file ({exc})") from None
    if len(lines) < 5:
        raise DataError(f"{path}: expected a TRC header of 5 lines, got {len(lines)} line(s)")
    keys = lines[1].split("\t")
    values = lines[2].split("\t")
    meta = dict(zip(keys, values))
    try:
        rate = float(meta["DataRate"])
        units = meta["Units"].strip()
        n_markers = int(meta["NumMarkers"])
    except (KeyError, ValueError):
        raise DataError(f"{path}: expected DataRate, NumMarkers and Units in the TRC header line 2-3") from None
    names = [m for m in lines[3].split("\t")[2:] if m.strip()]
    if len(names) != n_markers:
        raise DataError(f"{path}: header says {n_markers} markers, the name line holds {len(names)}")
    rows = []
    for number, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.split("\t")
        if len(cells) < 2 + 3 * n_markers:
            raise DataError(f"{path}: line {number}: expected {2 + 3 * n_markers} columns, got {len(cells)}")
        try:
            rows.append([float(c) if c.strip() else np.nan for c in cells[:2 + 3 * n_markers]])
        except ValueError:
            raise DataError(f"{path}: line {number}: expected numbers") from None
    if not rows:
        raise DataError(f"{path}: no data rows")
    data = np.asarray(rows)
    return TRC(markers=names, positions=data[:, 2:].reshape(len(rows), n_markers, 3), times=data[:, 1],
               frame_numbers=data[:, 0].astype(int), rate=rate, units=units)
