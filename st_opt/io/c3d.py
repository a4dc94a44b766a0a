"""C3D marker files (the biomechanics exchange format), written and read with ezc3d.

ezc3d is an optional dependency: ``pip install 'st_opt[c3d]'`` (or ``pip install ezc3d``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..exceptions import DataError, ProblemError
from .._version import __version__
from ._atomic import atomic_path
from ._poses import Poses, _check_joints, _check_rate, _frames

__all__ = ["write_c3d", "read_c3d", "C3D_MAX_FRAME"]

#: The C3D header holds the first and last frame numbers (1-based) in 16-bit words: frames
#: 0..65534 here (0-based). ezc3d wraps or truncates past that without a word, so st_opt refuses.
C3D_MAX_FRAME = 65534


def require_ezc3d(path):
    """The ezc3d module, or a DataError naming ``path`` and the install command."""
    try:
        import ezc3d
    except ImportError:
        raise DataError(f"{path}: .c3d files need the ezc3d package; install it with "
                        f"pip install 'st_opt[c3d]' (or pip install ezc3d)") from None
    return ezc3d


def write_c3d(path, joints, joint_names, rate: float = 60.0, units: str = "mm", frames=None) -> Path:
    """Write 3D joints as a C3D file of points (atomically), with ezc3d.

    Parameters
    ----------
    path : str or Path
    joints : array_like, shape (F, J, 3)
        In ``units``, in the calibration's world frame (written as is: no change of axes).
    joint_names : sequence of str, (J,)
        Point labels (``POINT:LABELS``).
    rate : float
        Frames per second (``POINT:RATE`` and the header's frame rate).
    units : str
        The length unit of ``joints`` (``POINT:UNITS``), the calibration's.
    frames : array_like of int, (F,), optional
        Increasing frame numbers, 0-based (the header's first frame is ``frames[0] + 1``, as C3D
        counts from 1). A C3D file has one record per frame from the first to the last, so frames
        missing from ``frames`` are written as invalid points. Default ``0 .. F-1``.

    Notes
    -----
    C3D stores coordinates as 32-bit floats: they read back as ``np.float32(joints)`` exactly.
    A NaN joint is an invalid point (residual -1, coordinates 0), which ezc3d reads back as NaN;
    every other point has residual 0 (computed, not measured by a marker system).
    ``POINT:DESCRIPTIONS`` is left empty; ``MANUFACTURER`` names st_opt and its version.

    Raises
    ------
    ProblemError
        Wrongly shaped joints or names, a rate that is not a positive number, frame numbers that
        do not increase or fall outside 0..65534 (the C3D header's 16-bit frame words).
    DataError
        The folder is missing or ezc3d is not installed.
    """
    X, names = _check_joints(joints, joint_names)
    rate = _check_rate(rate)
    F, J = X.shape[:2]
    numbers = _frames(frames, F)
    if F == 0:
        raise ProblemError("joints: expected at least one frame, got none")
    if np.any(np.diff(numbers) <= 0):
        raise ProblemError("frames: expected increasing frame numbers, got a repeated or decreasing one")
    if numbers[0] < 0 or numbers[-1] > C3D_MAX_FRAME:
        raise ProblemError(f"frames: a C3D file holds frames 0..{C3D_MAX_FRAME} (16-bit header words), got "
                           f"{int(numbers[0])}..{int(numbers[-1])}; split the recording or write .npz / .trc")
    span = int(numbers[-1] - numbers[0]) + 1
    full = np.full((span, J, 3), np.nan)
    full[numbers - numbers[0]] = X
    valid = np.all(np.isfinite(full), axis=-1)                      # (span, J)
    points = np.ones((4, J, span))
    points[:3] = np.where(valid[..., None], full, 0.0).transpose(2, 1, 0)
    ezc3d = require_ezc3d(path)
    c3d = ezc3d.c3d()
    point = c3d["parameters"]["POINT"]
    point["RATE"]["value"] = [rate]
    point["LABELS"]["value"] = names
    point["UNITS"]["value"] = [str(units)]
    c3d.add_parameter("MANUFACTURER", "COMPANY", ["st_opt"])
    c3d.add_parameter("MANUFACTURER", "SOFTWARE", ["st_opt"])
    c3d.add_parameter("MANUFACTURER", "VERSION_LABEL", [str(__version__)])
    c3d["header"]["points"]["first_frame"] = int(numbers[0])
    c3d["data"]["points"] = points
    c3d["data"]["meta_points"] = {"residuals": np.where(valid, 0.0, -1.0).T[None],
                                  "camera_masks": np.zeros((7, J, span), dtype=bool)}
    with atomic_path(path, suffix=".c3d") as tmp:
        c3d.write(tmp)
    return Path(path)


def read_c3d(path):
    """Read the points of a C3D file with ezc3d (any C3D file, not only st_opt's).

    Returns
    -------
    Poses
        ``joints`` (F, J, 3) in the file's ``POINT:UNITS``, NaN where a point is invalid
        (negative residual); ``joint_names`` from ``POINT:LABELS``; ``frames`` 0-based from the
        header's first frame; ``extras["rate"]``, frames per second.

    Raises
    ------
    DataError
        Missing, unreadable, truncated (fewer frames than the header announces) or non-C3D files
        (the message names the file), or ezc3d not installed.
    """
    path = Path(path)
    ezc3d = require_ezc3d(path)
    if not path.is_file():
        raise DataError(f"{path}: no such C3D file")
    _check_structure(path)
    try:
        c3d = ezc3d.c3d(str(path))
    except (OSError, RuntimeError, ValueError) as exc:
        raise DataError(f"{path}: cannot read the C3D file ({exc})") from None
    point = c3d["parameters"]["POINT"]
    labels = list(point["LABELS"]["value"])
    extra = 2
    while f"LABELS{extra}" in point:                     # C3D splits more than 255 labels over LABELS2, ...
        labels += list(point[f"LABELS{extra}"]["value"])
        extra += 1
    data = np.asarray(c3d["data"]["points"], dtype=float)            # (4, J, F)
    residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=float)
    if data.shape[1] != len(labels):
        raise DataError(f"{path}: {data.shape[1]} points but {len(labels)} labels in POINT:LABELS")
    joints = data[:3].transpose(2, 1, 0).copy()
    if residuals.size:
        joints[(residuals[0] < 0).T] = np.nan
    units = point["UNITS"]["value"][0] if "UNITS" in point and len(point["UNITS"]["value"]) else ""
    header = c3d["header"]["points"]
    return Poses(joints=joints, joint_names=tuple(str(n) for n in labels), units=str(units),
                 frames=int(header["first_frame"]) + np.arange(joints.shape[0]),
                 extras={"rate": float(header["frame_rate"])})



def _check_structure(path: Path) -> None:
    """Refuse a file that is not a C3D file or is shorter than its own header announces.

    ezc3d (C++) reads a cut data section as fewer frames without a word, and can crash the
    interpreter on a file cut inside its parameter section; both are caught here, before ezc3d
    sees the file. The header's 16-bit words (byte order from the processor type, byte 4 of the
    parameter section: 84 Intel, 85 DEC, 86 MIPS): 1 parameter block and the C3D key 0x50,
    2 points, 3 analog samples per frame, 4-5 first and last frame, 7-8 the scale (negative:
    32-bit float data), 9 the first data block.
    """
    import struct
    size = path.stat().st_size
    with open(path, "rb") as handle:
        head = handle.read(512)
        if len(head) < 512 or head[1] != 0x50:
            raise DataError(f"{path}: not a C3D file (no C3D header block with the key 0x50)")
        processor = b""
        if head[0] >= 1:
            handle.seek((head[0] - 1) * 512 + 3)
            processor = handle.read(1)
    if processor not in (b"\x54", b"\x55", b"\x56"):
        raise DataError(f"{path}: not a C3D file, or truncated: no processor type (84-86) in its parameter "
                        f"section")
    order = ">" if processor == b"\x56" else "<"
    points, analog, first, last = struct.unpack(order + "HHHH", head[2:10])
    sign = {b"\x54": head[15], b"\x55": head[13], b"\x56": head[12]}[processor] & 0x80
    data_start = struct.unpack(order + "H", head[16:18])[0]
    frames = last - first + 1 if last != 0xFFFF and last >= first else 0     # 0xFFFF: longer files, not checked
    expected = max(data_start - 1, 0) * 512 + frames * (4 * points + analog) * (4 if sign else 2)
    if size < expected:
        raise DataError(f"{path}: truncated C3D file: its header announces {frames} frames of {points} points "
                        f"({expected} bytes), the file holds {size}")
