"""2D keypoint readers: OpenPose JSON folders (with subject selection) and npz arrays.

Both return a :class:`Keypoints` record holding the detections as the detector
gave them (distorted pixels, the detector's own keypoint layout).
:func:`st_opt.io.load_recording` turns it into skeleton keypoints, undistorted.
"""

from __future__ import annotations

import itertools
import json
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..cameras import Cameras, check_camera_count
from .._validation import check_number
from .._warnings import warn
from ..exceptions import DataError
from ._atomic import atomic_write, read_npz_arrays

__all__ = ["Keypoints", "DataWarning", "read_openpose", "read_keypoints_npz", "write_keypoints_npz",
           "select_subject", "camera_folders"]


class DataWarning(UserWarning):
    """A part of the input could not be used (a corrupt frame file, an unidentified subject)."""


@dataclass
class Keypoints:
    """2D detections of one subject in C views over F frames (or of every person: candidates).

    Attributes
    ----------
    keypoints : ndarray, shape (F, C, K, 2), or (F, C, P, K, 2) with candidates
        Pixel coordinates as detected (lens distortion not removed); 0 where missing. With
        candidates (``read_openpose(..., candidates=True)``) every person of a view is kept,
        in the order of the frame file, on an axis of P = the most people in any view.
    confidences : ndarray, shape (F, C, K), or (F, C, P, K) with candidates
        Detector confidences; 0 marks a missing observation (not detected, unreadable file,
        a view where the subject was not found, or a person slot the view does not fill).
    camera_names : tuple of str, (C,)
        The folders (or the names stored in the npz file).
    frames : ndarray, shape (F,), int
        Frame numbers (from the file names).
    n_people : ndarray, shape (F, C), int
        People detected in each view (-1 where the frame file is missing or unreadable).
    subject : ndarray, shape (F, C), int
        Index, in the frame file, of the person taken as the subject (-1: none used; -1
        everywhere with candidates, which are chosen later, per joint).
    joint_names : tuple of str or None
        Names of the K keypoints when known.
    source : str
        Where the data came from.
    """

    keypoints: np.ndarray
    confidences: np.ndarray
    camera_names: tuple
    frames: np.ndarray
    n_people: np.ndarray
    subject: np.ndarray
    joint_names: tuple | None = None
    source: str = ""
    extras: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.keypoints.shape[0])

    @property
    def n_cameras(self) -> int:
        return int(self.keypoints.shape[1])

    @property
    def n_keypoints(self) -> int:
        return int(self.keypoints.shape[-2])

    @property
    def has_candidates(self) -> bool:
        """True when every person of each view is kept (a candidate axis after the cameras)."""
        return self.keypoints.ndim == 5


# -- OpenPose ------------------------------------------------------------------------------
_NUMBER = re.compile(r"(\d+)(?!.*\d)")


def _natural_key(text: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text)]


def camera_folders(path) -> list[Path]:
    """The per-camera folders of an OpenPose output folder, in natural order.

    ``path`` is either a folder holding one sub-folder per camera (each with ``*.json``
    files), or itself a folder of ``*.json`` files (a single camera).

    Raises
    ------
    DataError
        If ``path`` does not exist, is not a folder, or holds no JSON file at all.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such keypoint folder")
    if not path.is_dir():
        raise DataError(f"{path}: expected a folder of per-camera OpenPose JSON folders, got a file")
    subs = sorted((p for p in path.iterdir() if p.is_dir()), key=lambda p: _natural_key(p.name))
    if subs:
        return subs
    if any(path.glob("*.json")):
        return [path]
    raise DataError(f"{path}: empty keypoint folder; expected one sub-folder of OpenPose *.json files per camera")


def read_openpose(folders, cameras: Cameras | None = None, n_keypoints: int | None = None,
                  association_threshold: float = 40.0, association_min_confidence: float = 0.3,
                  progress: Callable[[int, int], None] | None = None, candidates: bool = False) -> Keypoints:
    """Read OpenPose JSON output: one folder per camera, one file per frame.

    Parameters
    ----------
    folders : path or sequence of paths
        A folder of per-camera folders (taken in natural order: ``cam1_json``, ``cam2_json``,
        ...), or the list of per-camera folders. Files are matched across cameras by the last
        number in their name (``cam01.0042.json`` and ``..._000000000042_keypoints.json`` are
        frame 42); a frame missing in some view is a missing observation there.
    cameras : Cameras, optional
        The calibration, in the same camera order. With it, the subject is chosen in each
        frame by agreement across views (:func:`select_subject`); without it, the most
        confident person of each view is taken (a :class:`DataWarning` says so when a view
        holds several people).
    n_keypoints : int, optional
        K, the keypoints per person (25 for BODY_25B); default: from the first readable person.
    association_threshold : float
        Pixels: a view whose person reprojects further than this (median over its keypoints)
        from the subject triangulated across views is not used in that frame.
    association_min_confidence : float
        Keypoints used to decide the association need at least this confidence.
    progress : callable(done, total), optional
        Called as frame files are read.
    candidates : bool
        Keep every person of each view instead of selecting a subject: keypoints
        (F, C, P, K, 2) in the order of the frame files, for :func:`st_opt.candidates.choose_candidates`
        (``load_recording(..., candidates=True)`` does it). ``cameras`` and the association
        options are then not used.

    Returns
    -------
    Keypoints
        Raw detections (distorted pixels), shape (F, C, K, 2), of the chosen subject, or
        (F, C, P, K, 2) of every person with ``candidates``.

    Raises
    ------
    DataError
        A missing or empty folder, no readable frame at all, or a camera count that differs
        from ``cameras``.

    Warns
    -----
    DataWarning
        For every corrupt or unreadable frame file (named): that observation is missing and the
        other frames carry on. Once for all the keypoints whose confidence is negative or not
        finite, or whose coordinates are not finite (counted): they are missing observations.
    """
    check_number(association_threshold, "association_threshold", 0, exclusive=True, what="a distance in pixels")
    check_number(association_min_confidence, "association_min_confidence", 0, what="a confidence")
    if isinstance(folders, (str, Path)):
        root = Path(folders)
        dirs = camera_folders(root)
    else:
        dirs = [Path(f) for f in folders]
        if not dirs:
            raise DataError("keypoints: expected at least one camera folder, got none")
        root = dirs[0].parent
    for d in dirs:
        if not d.is_dir():
            raise DataError(f"{d}: no such keypoint folder")
    if cameras is not None:
        check_camera_count(cameras, len(dirs), f"{root} (keypoint folders)")
    per_camera = []
    for d in dirs:
        files = sorted(d.glob("*.json"), key=lambda p: _natural_key(p.name))
        if not files:
            raise DataError(f"{d}: empty keypoint folder; expected OpenPose *.json frame files")
        numbered = {}
        for i, f in enumerate(files):
            m = _NUMBER.search(f.stem)
            number = int(m.group(1)) if m else i
            if number in numbered:
                raise DataError(f"{f}: frame number {number} also used by {numbered[number].name}")
            numbered[number] = f
        per_camera.append(numbered)
    frames = np.array(sorted(set().union(*per_camera)), dtype=int)
    F, C = frames.size, len(dirs)
    total, done = F * C, 0
    people: list[list] = [[None] * C for _ in range(F)]          # per frame, per view: (P, K, 3) or None
    K = n_keypoints
    row = {n: i for i, n in enumerate(frames.tolist())}
    invalid = _InvalidValues()
    for c, numbered in enumerate(per_camera):
        for number, f in numbered.items():
            arr = _read_openpose_file(f, K)
            if arr is not None:
                arr[invalid.flag(arr[..., 2], f, arr[..., :2])] = 0.0
                if K is None and arr.shape[0]:
                    K = arr.shape[1]
                people[row[number]][c] = arr
            done += 1
            if progress is not None:
                progress(done, total)
    invalid.report(root)
    if K is None:
        raise DataError(f"{root}: no person in any readable frame file; expected OpenPose pose_keypoints_2d")
    n_people = np.full((F, C), -1, dtype=int)
    for f in range(F):
        for c in range(C):
            arr = people[f][c]
            if arr is not None and arr.shape[0] and arr.shape[1] != K:
                warn(f"{per_camera[c][int(frames[f])]}: people with {arr.shape[1]} keypoints, expected {K}; "
                              f"frame {int(frames[f])} of this view is treated as missing", DataWarning)
                arr = people[f][c] = None
            n_people[f, c] = -1 if arr is None else arr.shape[0]
    if candidates:
        xy, conf = _every_person(people, K, max(1, int(n_people.max(initial=0))))
        return Keypoints(keypoints=xy, confidences=conf, camera_names=tuple(d.name for d in dirs), frames=frames,
                         n_people=n_people, subject=np.full((F, C), -1, dtype=int), source=str(root))
    xy, conf, subject = select_subject(people, K, cameras, association_threshold, association_min_confidence)
    many = np.flatnonzero((n_people > 1).any(axis=1))
    if cameras is None and many.size:
        warn(f"{root}: {many.size} frame(s) hold several people in a view and no calibration was given; "
                      f"the most confident person of each view was taken", DataWarning)
    return Keypoints(keypoints=xy, confidences=conf, camera_names=tuple(d.name for d in dirs), frames=frames,
                     n_people=n_people, subject=subject, source=str(root))


def _every_person(people, K: int, P: int):
    """Every person of every view, padded: keypoints (F, C, P, K, 2) and confidences (F, C, P, K)."""
    F = len(people)
    C = len(people[0]) if F else 0
    xy = np.zeros((F, C, P, K, 2))
    conf = np.zeros((F, C, P, K))
    for f, frame in enumerate(people):
        for c, arr in enumerate(frame):
            if arr is not None and arr.shape[0]:
                xy[f, c, :arr.shape[0]] = arr[:, :, :2]
                conf[f, c, :arr.shape[0]] = arr[:, :, 2]
    return xy, conf


def _read_openpose_file(path: Path, K: int | None):
    """People of one frame file, shape (P, K, 3), or None (with a warning) if it cannot be used."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        persons = doc["people"]
        rows = []
        for person in persons:
            values = person["pose_keypoints_2d"]
            if not isinstance(values, list) or any(isinstance(v, bool) or not isinstance(v, (int, float))
                                                   for v in values):
                raise ValueError("pose_keypoints_2d should be a list of numbers (x, y, confidence triples)")
            flat = np.asarray(values, dtype=float)
            if flat.size % 3:
                raise ValueError(f"pose_keypoints_2d of {flat.size} values is not x, y, confidence triples")
            rows.append(flat.reshape(-1, 3))
        if rows and len({r.shape[0] for r in rows}) > 1:
            raise ValueError("people with different keypoint counts")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        warn(f"{path}: unreadable OpenPose frame file ({type(exc).__name__}: {exc}); "
                      f"its observations are treated as missing", DataWarning)
        return None
    if not rows:
        return np.zeros((0, K or 0, 3))
    return np.stack(rows)


class _InvalidValues:
    """Observations inside keypoint files whose confidence is negative or not finite (or, for files
    that give coordinates with a confidence, whose coordinates are not finite while the confidence is
    not 0): they become missing observations, and :meth:`report` warns once, counting them."""

    def __init__(self):
        self.count, self.files, self.first = 0, 0, None

    def flag(self, confidences: np.ndarray, where, xy: np.ndarray | None = None) -> np.ndarray:
        """The invalid observations (bool, the shape of ``confidences``), counted."""
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(confidences) | (confidences < 0)
        if xy is not None:
            bad |= ~np.all(np.isfinite(xy), axis=-1) & (confidences != 0)
        if bad.any():
            self.count += int(bad.sum())
            self.files += 1
            self.first = self.first or str(where)
        return bad

    def report(self, source) -> None:
        if not self.count:
            return
        files = f" in {self.files} frame file(s) (first: {self.first})" if self.first != str(source) else ""
        warn(f"{source}: {self.count} observation(s) with a negative or non-finite confidence or coordinate"
             f"{files}; they are treated as missing observations", DataWarning)


def select_subject(people, n_keypoints: int, cameras: Cameras | None = None, threshold: float = 40.0,
                   min_confidence: float = 0.3):
    """Choose the subject in every frame by agreement across views.

    In each frame every combination of one person (or none) per view is tried: its keypoints
    are triangulated (confidence-weighted DLT on undistorted points, keypoints with
    confidence >= ``min_confidence``), and each used view gets the median pixel distance
    between its keypoints and their reprojections. A combination is acceptable when at least
    two views are used and every used view is within ``threshold`` pixels; among those, the
    one using the most views wins, then the one with the smallest mean error. A view holding
    only bystanders therefore ends up unused, and so does every view of a frame where no
    combination is acceptable (the frame's joints are then missing, never guessed).

    Frames with the same number of people per view are processed together (vectorised).

    Parameters
    ----------
    people : list (F) of list (C) of ndarray (P, K, 3) or None
        Detections per frame and view (x, y, confidence); None for a missing file.
    n_keypoints : int
    cameras : Cameras, optional
        Without it the most confident person of each view is taken.

    Returns
    -------
    keypoints : ndarray (F, C, K, 2), pixels as detected
    confidences : ndarray (F, C, K), 0 where not used
    subject : ndarray (F, C), int, -1 where no person is used
    """
    F = len(people)
    C = len(people[0]) if F else 0
    K = int(n_keypoints)
    xy = np.zeros((F, C, K, 2))
    conf = np.zeros((F, C, K))
    subject = np.full((F, C), -1, dtype=int)
    counts = np.array([[0 if p is None else p.shape[0] for p in frame] for frame in people], dtype=int).reshape(F, C)
    if cameras is None:
        for f in range(F):
            for c in range(C):
                if counts[f, c]:
                    best = int(np.argmax(people[f][c][:, :, 2].mean(axis=1)))
                    subject[f, c] = best
                    xy[f, c] = people[f][c][best, :, :2]
                    conf[f, c] = people[f][c][best, :, 2]
        return xy, conf, subject
    # DLT in a world frame centred on the cameras and scaled by their spread (Hartley-style),
    # so that the homogeneous solution does not depend on the calibration's origin and units
    centres = cameras.centres
    centre = centres.mean(axis=0)
    spread = float(np.linalg.norm(centres - centre, axis=1).mean()) or 1.0
    N = np.eye(4)
    N[:3, :3] *= spread
    N[:3, 3] = centre
    P = cameras.projections @ N
    signatures: dict[tuple, list[int]] = {}
    for f in range(F):
        signatures.setdefault(tuple(counts[f]), []).append(f)
    for signature, rows in signatures.items():
        if sum(1 for n in signature if n) < 2:
            continue                                             # fewer than two views with anybody
        choices = [list(range(n)) + [-1] for n in signature]     # -1: this view not used
        combos = np.array(list(itertools.product(*choices)), dtype=int)          # (N, C)
        combos = combos[np.count_nonzero(combos >= 0, axis=1) >= 2]
        rows = np.asarray(rows)
        # stacked detections (Fg, C, Pmax + 1, K, 3); the extra slot is the empty "not used" person
        Pmax = max(signature)
        stack = np.zeros((rows.size, C, Pmax + 1, K, 3))
        for i, f in enumerate(rows):
            for c in range(C):
                if signature[c]:
                    stack[i, c, :signature[c]] = people[f][c]
        pts = cameras.undistort(stack[..., :2].transpose(0, 2, 1, 3, 4)).transpose(0, 2, 1, 3, 4)
        best = np.full((rows.size, C), -1, dtype=int)
        step = max(1, int(2e6 // max(1, combos.shape[0] * C * K)))
        for start in range(0, rows.size, step):
            sl = slice(start, start + step)
            best[sl] = _best_combination(P, pts[sl], stack[sl, ..., 2], combos, threshold, min_confidence)
        for i, f in enumerate(rows):
            for c in range(C):
                k = best[i, c]
                if k >= 0:
                    subject[f, c] = k
                    xy[f, c] = people[f][c][k, :, :2]
                    conf[f, c] = people[f][c][k, :, 2]
    return xy, conf, subject


def _best_combination(P, pts, w, combos, threshold, min_confidence):
    """Best person per view for a block of frames: (Fg, C) indices, -1 = view not used."""
    Fg, C = pts.shape[:2]
    N = combos.shape[0]                                                        # combinations
    take = np.where(combos < 0, pts.shape[2] - 1, combos)                       # (N, C) slot per view
    cam = np.arange(C)
    x = pts[:, cam[None, :], take]                                             # (Fg, N, C, K, 2)
    wt = w[:, cam[None, :], take]                                              # (Fg, N, C, K)
    wt = np.where(wt >= min_confidence, wt, 0.0)
    # weighted DLT rows: w (x p3 - p1), w (y p3 - p2)
    rows = np.stack([x[..., 0, None] * P[:, None, 2] - P[:, None, 0],
                     x[..., 1, None] * P[:, None, 2] - P[:, None, 1]], axis=-2)   # (Fg, N, C, K, 2, 4)
    rows = rows * wt[..., None, None]
    seen = np.count_nonzero(wt > 0, axis=2)                                    # (Fg, N, K)
    M = np.moveaxis(rows, 2, 3).reshape(Fg, N, -1, 2 * C, 4)                   # (Fg, N, K, 2C, 4)
    M = M / np.where(np.abs(M).max(axis=(-1, -2), keepdims=True) > 0, np.abs(M).max(axis=(-1, -2), keepdims=True), 1)
    _, vecs = np.linalg.eigh(np.einsum("...ra,...rb->...ab", M, M))          # smallest right singular vector
    h = vecs[..., :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = h[..., :3] / h[..., 3:4]                                           # (Fg, N, K, 3)
        proj = np.einsum("cab,fnkb->fncka", P, np.concatenate([X, np.ones(X.shape[:-1] + (1,))], -1))
        proj = proj[..., :2] / proj[..., 2:3]
    err = np.linalg.norm(proj - x, axis=-1)                                    # (Fg, N, C, K)
    valid = (wt > 0) & (seen[:, :, None, :] >= 2) & np.isfinite(err)
    err = np.where(valid, err, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        view_err = np.nanmedian(err, axis=-1)                                  # (Fg, N, C)
    used = (combos >= 0)[None] & np.isfinite(view_err)
    n_used = used.sum(axis=-1)
    ok = (n_used >= 2) & np.all(~used | (view_err <= threshold), axis=-1) & np.all(used | (combos < 0)[None], axis=-1)
    mean_err = np.where(used, view_err, 0).sum(-1) / np.maximum(n_used, 1)
    score = np.where(ok, n_used * (10 * threshold + 1.0) - mean_err, -np.inf)    # more views first, then error
    pick = np.argmax(score, axis=1)
    out = combos[pick].copy()
    out[~np.isfinite(score[np.arange(Fg), pick])] = -1
    return out


# -- npz -----------------------------------------------------------------------------------
def read_keypoints_npz(path) -> Keypoints:
    """Read keypoints from an ``.npz`` file.

    Keys: ``keypoints`` (F, C, J, 2) pixels, or (F, C, J, 3) with the confidence last;
    optional ``confidences`` (F, C, J) (default: the third channel, else ones where the
    keypoints are finite), ``camera_names`` (C,), ``frames`` (F,), ``joint_names`` (J,).
    Non-finite keypoints are missing observations (confidence 0). So are negative or non-finite
    confidences of finite keypoints, with one :class:`DataWarning` that counts them.

    Raises
    ------
    DataError
        Missing, unreadable or malformed files; the message names the file and the key.
    """
    path = Path(path)
    arrays = read_npz_arrays(path, "keypoint file")
    if "keypoints" not in arrays:
        raise DataError(f"{path}: no 'keypoints' array; expected keys keypoints (F, C, J, 2|3) [, confidences]")
    x = _numbers(arrays["keypoints"], path, "keypoints")
    if x.ndim != 4 or x.shape[-1] not in (2, 3):
        raise DataError(f"{path}: 'keypoints' should have shape (F, C, J, 2) or (F, C, J, 3), got {x.shape}")
    F, C, J = x.shape[:3]
    if "confidences" in arrays:
        w = _numbers(arrays["confidences"], path, "confidences")
        if w.shape != (F, C, J):
            raise DataError(f"{path}: 'confidences' should have shape {(F, C, J)}, got {w.shape}")
    elif x.shape[-1] == 3:
        w = x[..., 2].copy()
    else:
        w = np.ones((F, C, J))
    xy = x[..., :2].copy()
    finite = np.all(np.isfinite(xy), axis=-1)            # a non-finite keypoint is missing, whatever its weight
    invalid = _InvalidValues()
    missing = ~finite | invalid.flag(np.where(finite, w, 0.0), path)
    invalid.report(path)
    w = np.where(missing, 0.0, w)
    xy[missing] = 0.0
    names = tuple(str(n) for n in arrays["camera_names"]) if "camera_names" in arrays else tuple(
        f"cam{i + 1}" for i in range(C))
    if len(names) != C:
        raise DataError(f"{path}: 'camera_names' holds {len(names)} names for {C} cameras")
    frames = np.asarray(arrays.get("frames", np.arange(F)), dtype=int)
    joint_names = tuple(str(n) for n in arrays["joint_names"]) if "joint_names" in arrays else None
    seen = (w > 0).any(axis=-1)
    return Keypoints(keypoints=xy, confidences=w, camera_names=names, frames=frames,
                     n_people=seen.astype(int), subject=np.where(seen, 0, -1), joint_names=joint_names,
                     source=str(path))


def _numbers(array: np.ndarray, path, key: str) -> np.ndarray:
    """A float copy of a numeric npz array; text, booleans and objects are a :class:`DataError` naming the key."""
    if array.dtype.kind not in "iuf":
        raise DataError(f"{path}: {key!r} should hold numbers, got dtype {array.dtype}")
    return np.asarray(array, dtype=float)


def write_keypoints_npz(keypoints: Keypoints, path, compress: bool = True, dtype=np.float64) -> Path:
    """Write a :class:`Keypoints` record as ``.npz`` (atomically), readable by :func:`read_keypoints_npz`.

    ``keypoints`` (F, C, K, 3): pixels and confidence; ``camera_names``, ``frames`` and, when
    known, ``joint_names``. ``dtype=np.float32`` halves the size (about 1e-4 px precision).
    """
    arrays = {"keypoints": np.concatenate([keypoints.keypoints, keypoints.confidences[..., None]], -1).astype(dtype),
              "camera_names": np.array(keypoints.camera_names), "frames": np.asarray(keypoints.frames)}
    if keypoints.joint_names is not None:
        arrays["joint_names"] = np.array(keypoints.joint_names)
    with atomic_write(path, "wb") as handle:
        (np.savez_compressed if compress else np.savez)(handle, **arrays)
    return Path(path)

