"""Calibration files -> :class:`~st_opt.cameras.Cameras`.

Formats:

- TOML in the aniposelib / Pose2Sim layout (:func:`read_toml`, :func:`write_toml`);
- Qualisys ``.qca.txt`` XML (:func:`read_qca`);
- plain projection matrices in ``.npz`` or ``.json`` (:func:`read_projections`,
  :func:`write_projections`).

:func:`read_calibration` picks the reader from the file name.
"""

from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..cameras import Cameras
from ..exceptions import DataError, StOptError
from ._atomic import atomic_write, read_json, read_npz_arrays

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = ["read_calibration", "read_toml", "write_toml", "read_qca", "read_projections", "write_projections"]

_TOML_KEYS = ("name", "size", "matrix", "distortions", "rotation", "translation")


def read_calibration(path, units: str | None = None) -> Cameras:
    """Read a calibration file, choosing the format from its name.

    ``*.toml`` -> :func:`read_toml`; ``*.qca.txt``, ``*.qca``, ``*.xml`` -> :func:`read_qca`;
    ``*.npz``, ``*.json`` -> :func:`read_projections`.

    Parameters
    ----------
    path : str or Path
    units : str, optional
        Override the length unit the file is taken to be in (see each reader).

    Raises
    ------
    DataError
        Missing, unreadable, truncated or unknown files; the message names the file.
    """
    path = Path(path)
    name = path.name.lower()
    if name.endswith(".toml"):
        return read_toml(path, units=units)
    if name.endswith((".qca.txt", ".qca", ".xml")):
        return read_qca(path)
    if name.endswith((".npz", ".json")):
        return read_projections(path, units=units)
    raise DataError(f"{path}: unknown calibration format; expected .toml (aniposelib/Pose2Sim), "
                    f".qca.txt (Qualisys), .npz or .json (projection matrices)")


# -- TOML (aniposelib / Pose2Sim) ---------------------------------------------------------
def read_toml(path, units: str | None = None) -> Cameras:
    """Read an aniposelib / Pose2Sim TOML calibration.

    One table per camera with keys ``name``, ``size`` (width, height in pixels; ``[0, 0]``, as
    :func:`write_toml` writes an unknown size, makes every camera's size unknown),
    ``matrix`` (3x3 K), ``distortions`` (OpenCV k1, k2, p1, p2[, k3]), ``rotation`` (an
    OpenCV Rodrigues vector, world to camera) and ``translation``. Tables without those
    keys (``metadata`` and the like) are ignored. A table with ``fisheye = true`` (aniposelib's
    ``CameraFisheye``) is a camera of OpenCV's fisheye model, ``distortions`` holding its four
    coefficients k1..k4; keypoints of it are undistorted with ``cv2.fisheye``
    (:meth:`~st_opt.cameras.Cameras.undistort`).

    Parameters
    ----------
    path : str or Path
    units : str, optional
        Length unit of ``translation``. Default: the ``units`` key of a ``[metadata]``
        table if there is one (st_opt writes it), else ``"m"``, the unit Pose2Sim writes.

    Raises
    ------
    DataError
        Missing or unreadable file, invalid TOML (e.g. truncated), a camera table missing a
        key or holding a wrongly shaped value (a fisheye camera with other than 4 coefficients, a
        ``fisheye`` that is not true or false), or no camera at all.
    """
    path = Path(path)
    data = _load_toml(path)
    names, sizes, Ks, dists, rvecs, ts, fisheye = [], [], [], [], [], [], []
    for key, table in data.items():
        if not isinstance(table, dict) or not any(k in table for k in ("matrix", "rotation", "translation")):
            continue
        missing = [k for k in _TOML_KEYS if k not in table]
        if missing:
            raise DataError(f"{path}: camera table [{key}] lacks {missing}; expected keys {list(_TOML_KEYS)}")
        is_fisheye = table.get("fisheye", False)
        if not isinstance(is_fisheye, bool):
            raise DataError(f"{path}: camera table [{key}]: 'fisheye' should be true or false, got {is_fisheye!r}")
        names.append(str(table["name"]))
        sizes.append(_array(path, key, "size", table["size"], (2,)))
        Ks.append(_array(path, key, "matrix", table["matrix"], (3, 3)))
        d = np.asarray(table["distortions"], dtype=float).ravel() if _numeric(table["distortions"]) else None
        if is_fisheye and (d is None or d.size != 4):
            raise DataError(f"{path}: camera table [{key}] is a fisheye camera: 'distortions' should hold its 4 "
                            f"coefficients k1..k4, got {table['distortions']!r}")
        if d is None or d.size not in (4, 5, 8, 12, 14):
            raise DataError(f"{path}: camera table [{key}]: 'distortions' should hold 4, 5, 8, 12 or 14 numbers, "
                            f"got {table['distortions']!r}")
        dists.append(d)
        fisheye.append(is_fisheye)
        rvecs.append(_array(path, key, "rotation", table["rotation"], (3,)))
        ts.append(_array(path, key, "translation", table["translation"], (3,)))
    if not names:
        raise DataError(f"{path}: no camera table found; expected tables with keys {list(_TOML_KEYS)}")
    width = max(d.size for d in dists)
    dist = np.zeros((len(dists), width))
    for i, d in enumerate(dists):
        dist[i, :d.size] = d
    if units is None:
        meta = data.get("metadata")
        units = str(meta["units"]) if isinstance(meta, dict) and "units" in meta else "m"
    try:
        sizes = np.array(sizes)         # write_toml writes [0, 0] for an unknown size: no size, not an empty image
        return Cameras.from_rotation_vectors(names, np.array(Ks), np.array(rvecs), np.array(ts), distortion=dist,
                                             image_sizes=sizes if np.all(sizes > 0) else None, units=units,
                                             fisheye=fisheye)
    except StOptError as exc:
        raise DataError(f"{path}: invalid calibration ({exc})") from None


def write_toml(cameras: Cameras, path) -> Path:
    """Write ``cameras`` as an aniposelib / Pose2Sim TOML calibration (atomically).

    Tables ``[cam_0]``, ``[cam_1]``, ... then ``[metadata]`` with ``units`` (the unit of
    ``translation``, that of ``cameras.units``). Rotations are OpenCV Rodrigues vectors,
    world to camera. An unknown image size is written ``[0, 0]``. Fisheye cameras get ``fisheye = true`` and
    their four coefficients, as
    aniposelib writes them. Numbers are written with full precision (they read back exactly).
    """
    import tomli_w
    path = Path(path)
    sizes = cameras.image_sizes if cameras.image_sizes is not None else np.zeros((cameras.n_cameras, 2))
    doc = {}
    rv = cameras.rotation_vectors
    for c, name in enumerate(cameras.names):
        doc[f"cam_{c}"] = {
            "name": name, "size": [float(v) for v in sizes[c]], "matrix": cameras.K[c].tolist(),
            "distortions": cameras.distortion[c, :4 if cameras.fisheye[c] else None].tolist(),
            "rotation": rv[c].tolist(), "translation": cameras.t[c].tolist(), "fisheye": bool(cameras.fisheye[c]),
        }
    doc["metadata"] = {"adjusted": False, "error": 0.0, "units": cameras.units}
    with atomic_write(path, "wb") as handle:
        tomli_w.dump(doc, handle)
    return path


def _load_toml(path: Path) -> dict:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: cannot read the calibration ({exc.strerror or exc})") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise DataError(f"{path}: not a valid TOML calibration (truncated or corrupt?): {exc}") from None


def _numeric(value) -> bool:
    """Whether ``value`` is finite numbers (nested lists or an array); booleans (JSON/TOML ``true``) are not."""
    if _holds_bool(value):
        return False
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return bool(np.all(np.isfinite(arr)))


def _what(value) -> str:
    """What a value that should have been numbers holds, for messages."""
    if _holds_bool(value):
        return "booleans (true/false)"
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return "ragged or non-numeric values"
    return f"non-finite values (shape {arr.shape})" if not np.all(np.isfinite(arr)) else f"shape {arr.shape}"


def _holds_bool(value) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype == bool or (value.dtype == object and any(_holds_bool(v) for v in value.ravel()))
    if isinstance(value, (list, tuple)):
        return any(_holds_bool(v) for v in value)
    return False


def _array(path, table, key, value, shape) -> np.ndarray:
    if not _numeric(value) or np.shape(value) != shape:
        raise DataError(f"{path}: camera table [{table}]: {key!r} should be numbers of shape {shape}, got {value!r}")
    return np.asarray(value, dtype=float)


# -- Qualisys ----------------------------------------------------------------------------
def read_qca(path) -> Cameras:
    """Read a Qualisys ``.qca.txt`` calibration, converted to OpenCV conventions.

    The conversion is that of Pose2Sim:

    - ``transform``: ``x, y, z`` is the camera centre in mm and ``r11 .. r33`` the
      camera-to-world rotation given by column (``r11, r12, r13`` is the first column of
      ``Rq``); world to camera is ``R = Rq^T``, ``t = -Rq^T x``, then the camera frame is
      rotated by pi about x: ``R <- diag(1, -1, -1) R``, ``t <- diag(1, -1, -1) t``;
    - ``intrinsic``: focal lengths and centre are in sensor sub-pixels (divide by 64), the
      centre relative to the ``fov_video`` left/top corner; distortion
      ``k1, k2, p1, p2, k3`` = ``radialDistortion1, radialDistortion2, tangentalDistortion1,
      tangentalDistortion2, radialDistortion3`` (dimensionless); ``skew`` is in sub-pixels too
      (0 in the files Pose2Sim handles, which ignores it);
    - image size ``(right - left + 1, bottom - top + 1)`` of ``fov_video``.

    Units: millimetres (``Cameras.units == "mm"``).

    Raises
    ------
    DataError
        Missing, unreadable or truncated files, or a camera lacking an attribute.
    """
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: cannot read the calibration ({exc.strerror or exc})") from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise DataError(f"{path}: not a valid Qualisys XML calibration (truncated or corrupt?): {exc}") from None
    cams = root.findall("cameras/camera")
    if not cams:
        raise DataError(f"{path}: no <camera> element under <cameras>; expected a Qualisys calibration")
    flip = np.diag([1.0, -1.0, -1.0])
    names, sizes, Ks, dists, Rs, ts = [], [], [], [], [], []
    for i, cam in enumerate(cams):
        label = cam.get("serial") or f"camera {i + 1}"
        fov, tr, intr = cam.find("fov_video"), cam.find("transform"), cam.find("intrinsic")
        if fov is None or tr is None or intr is None:
            raise DataError(f"{path}: camera {label!r} lacks a fov_video, transform or intrinsic element")

        def num(el, key):
            try:
                return float(el.attrib[key])
            except KeyError:
                raise DataError(f"{path}: camera {label!r}: <{el.tag}> lacks the attribute {key!r}") from None
            except ValueError:
                raise DataError(f"{path}: camera {label!r}: <{el.tag}> {key}={el.attrib[key]!r} is not a number") from None

        left, top = num(fov, "left"), num(fov, "top")
        sizes.append([num(fov, "right") - left + 1, num(fov, "bottom") - top + 1])
        Ks.append([[num(intr, "focalLengthU") / 64, num(intr, "skew") / 64, num(intr, "centerPointU") / 64 - left],
                   [0.0, num(intr, "focalLengthV") / 64, num(intr, "centerPointV") / 64 - top],
                   [0.0, 0.0, 1.0]])
        dists.append([num(intr, "radialDistortion1"), num(intr, "radialDistortion2"),
                      num(intr, "tangentalDistortion1"), num(intr, "tangentalDistortion2"),
                      num(intr, "radialDistortion3")])
        Rq = np.array([[num(tr, f"r{i}{j}") for j in (1, 2, 3)] for i in (1, 2, 3)]).T   # given by column
        x = np.array([num(tr, k) for k in "xyz"])
        Rs.append(flip @ Rq.T)
        ts.append(flip @ (-Rq.T @ x))
        names.append(label)
    try:
        return Cameras(names, np.array(Ks), np.array(Rs), np.array(ts), np.array(dists), np.array(sizes), units="mm")
    except StOptError as exc:
        raise DataError(f"{path}: invalid calibration ({exc})") from None


# -- projection matrices -------------------------------------------------------------------
def read_projections(path, units: str | None = None) -> Cameras:
    """Read projection matrices from ``.npz`` or ``.json`` (no distortion).

    ``.npz``: key ``projections`` (C, 3, 4), optional ``names`` (C,), ``image_sizes``
    (C, 2) and ``units``. ``.json``: an object with the same keys (nested lists), a bare
    list of 3x4 matrices, or an object mapping camera names to 3x4 matrices.
    The matrices are decomposed into K, R, t (:meth:`Cameras.from_projections`).

    Parameters
    ----------
    units : str, optional
        Length unit of the world frame; default the file's ``units``, else ``"mm"``.
    """
    path = Path(path)
    names = sizes = file_units = None
    if path.name.lower().endswith(".npz"):
        data = read_npz_arrays(path, "projection matrices")
        if "projections" not in data:
            raise DataError(f"{path}: no 'projections' array; expected (C, 3, 4) projection matrices")
        P = data["projections"]
        names = data["names"].tolist() if "names" in data else None
        sizes = data["image_sizes"] if "image_sizes" in data else None
        file_units = str(data["units"]) if "units" in data else None
    else:
        doc = read_json(path, "calibration")
        if isinstance(doc, dict) and "projections" in doc:
            P, names, sizes, file_units = doc["projections"], doc.get("names"), doc.get("image_sizes"), doc.get("units")
        elif isinstance(doc, dict):
            names, P = list(doc), list(doc.values())
        else:
            P = doc
    if not _numeric(P) or np.ndim(P) != 3 or np.shape(P)[1:] != (3, 4):
        raise DataError(f"{path}: expected projection matrices, finite numbers of shape (C, 3, 4), got {_what(P)}")
    if sizes is not None and not _numeric(sizes):
        raise DataError(f"{path}: 'image_sizes' should be finite numbers (C, 2), got {_what(sizes)}")
    try:
        return Cameras.from_projections(np.asarray(P, dtype=float), names=names,
                                        image_sizes=None if sizes is None else np.asarray(sizes, dtype=float),
                                        units=units or file_units or "mm")
    except StOptError as exc:
        raise DataError(f"{path}: invalid projection matrices ({exc})") from None
    except (TypeError, ValueError) as exc:
        raise DataError(f"{path}: invalid calibration content ({exc})") from None


def write_projections(cameras: Cameras, path) -> Path:
    """Write the projection matrices (and names, image sizes, units) to ``.npz`` or ``.json``, atomically.

    Distortion is not part of this format: write undistorted keypoints with it, or use TOML.
    """
    path = Path(path)
    if path.name.lower().endswith(".npz"):
        arrays = {"projections": cameras.projections, "names": np.array(cameras.names), "units": np.array(cameras.units)}
        if cameras.image_sizes is not None:
            arrays["image_sizes"] = cameras.image_sizes
        with atomic_write(path, "wb") as handle:
            np.savez(handle, **arrays)
    elif path.name.lower().endswith(".json"):
        doc = {"projections": cameras.projections.tolist(), "names": list(cameras.names), "units": cameras.units}
        if cameras.image_sizes is not None:
            doc["image_sizes"] = cameras.image_sizes.tolist()
        with atomic_write(path, "w") as handle:
            json.dump(doc, handle, indent=1)
    else:
        raise DataError(f"{path}: expected a .npz or .json file name for projection matrices")
    return path
