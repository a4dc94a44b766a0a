"""From files to a problem: calibration + keypoints + skeleton -> :class:`Recording`."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from .. import detectors, skeletons
from ..cameras import Cameras, check_camera_count
from ..exceptions import DataError, ProblemError
from ..formulations import Problem
from ..skeleton import Skeleton
from .calibration import read_calibration
from .keypoints import Keypoints, read_keypoints_npz, read_openpose

__all__ = ["Recording", "load_recording", "read_keypoints"]


@dataclass
class Recording:
    """A calibrated multi-view recording of one subject, ready to solve.

    Attributes
    ----------
    cameras : Cameras
    skeleton : Skeleton
    keypoints : ndarray, shape (F, C, J, 2)
        Undistorted pixels (consistent with ``cameras.projections``); 0 where missing.
    confidences : ndarray, shape (F, C, J)
        0 marks a missing observation (not detected, below ``min_confidence``, unreadable
        file, or a view where the subject was not found).
    frames : ndarray, shape (F,), int
        Frame numbers.
    raw : Keypoints
        The detections as read.
    candidates : tuple (ndarray (F, C, P, J, 2), ndarray (F, C, P, J)) or None
        With ``load_recording(..., candidates=True)``: every person's keypoints, undistorted and
        mapped onto the skeleton, and their confidences; ``keypoints`` and ``confidences`` are
        then the chosen ones (:attr:`choice`).
    choice : CandidateChoice or None
        Which candidate each view gives each joint in each frame
        (:func:`st_opt.candidates.choose_candidates`; ``choice.chosen`` (F, C, J), -1 = not used).
    """

    cameras: Cameras
    skeleton: Skeleton
    keypoints: np.ndarray
    confidences: np.ndarray
    frames: np.ndarray
    raw: Keypoints
    candidates: tuple | None = None
    choice: object | None = None

    @property
    def n_frames(self) -> int:
        return int(self.keypoints.shape[0])

    @property
    def units(self) -> str:
        return self.cameras.units

    def view_counts(self) -> np.ndarray:
        """Views observing each joint (confidence > 0), shape (F, J)."""
        return np.count_nonzero(self.confidences > 0, axis=1)

    def problem(self, bone_lengths=None, frames=None) -> Problem:
        """The :class:`~st_opt.Problem` of this recording (all frames, or ``frames``: a slice or indices).

        ``bone_lengths``: shape (J-1,) in calibration units, bones ordered by distal joint.
        """
        sl = slice(None) if frames is None else frames
        return Problem(self.skeleton, self.cameras.projections, self.keypoints[sl], self.confidences[sl],
                       bone_lengths=bone_lengths)

    def choose_candidates(self, bone_lengths=None, **options) -> "Recording":
        """This recording with the candidates chosen again, e.g. with given bone lengths.

        Parameters
        ----------
        bone_lengths : array_like, shape (J-1,) or (F, J-1), optional
            Calibration units; default: estimated from the sequence.
        **options
            ``threshold``, ``length_tolerance``, ``switch_cost``, ``max_hypotheses`` of
            :func:`st_opt.candidates.choose_candidates`.

        Raises
        ------
        DataError
            If the recording was not loaded with ``candidates=True``.
        """
        from ..candidates import choose_candidates
        if self.candidates is None:
            raise DataError(f"{self.raw.source or 'recording'}: holds one subject per view; load it with "
                            f"candidates=True to choose among every person")
        choice = choose_candidates(self.skeleton, self.cameras.projections, *self.candidates, bone_lengths, **options)
        return replace(self, keypoints=choice.keypoints, confidences=choice.confidences, choice=choice)


def read_keypoints(path, cameras: Cameras | None = None, n_keypoints: int | None = None,
                   progress: Callable[[int, int], None] | None = None, candidates: bool = False,
                   **association) -> Keypoints:
    """Read keypoints from an OpenPose folder (:func:`read_openpose`) or an ``.npz`` file.

    ``candidates``: keep every person of each view (OpenPose folders only; an npz file holds one
    subject per view).
    """
    path = Path(path)
    if path.is_dir():
        return read_openpose(path, cameras=cameras, n_keypoints=n_keypoints, progress=progress,
                             candidates=candidates, **association)
    if not path.exists():
        raise DataError(f"{path}: no such keypoint folder or file")
    if path.suffix.lower() == ".npz":
        if candidates:
            raise DataError(f"{path}: an .npz keypoint file holds one subject per view; candidates (every "
                            f"person of each view) are read from OpenPose folders")
        return read_keypoints_npz(path)
    raise DataError(f"{path}: expected a folder of per-camera OpenPose JSON folders or an .npz file")


def load_recording(calibration, keypoints, skeleton, min_confidence: float = 0.0,
                   progress: Callable[[int, int], None] | None = None, candidates: bool = False,
                   bone_lengths=None, **association) -> Recording:
    """Read a calibration and keypoints and shape them for ``skeleton``.

    Parameters
    ----------
    calibration : path or Cameras
        Any format :func:`read_calibration` reads.
    keypoints : path or Keypoints
        An OpenPose output folder (one sub-folder per camera, in the calibration's camera
        order) or an ``.npz`` file (:func:`read_keypoints_npz`).
    skeleton : str or Skeleton
        A detector preset (``"body25b"``, ``"coco17"``, ``"halpe26"``): raw detector keypoints are
        mapped onto its joints (derived mid-hip root). Or any skeleton whose joints the keypoint
        file already holds, in order.
    min_confidence : float
        Observations with a smaller confidence are treated as missing (confidence 0).
    candidates : bool
        Keep every detected person of each view (OpenPose folders, or :class:`Keypoints` with a
        candidate axis) and choose, per frame and joint, the candidates most consistent with
        the views and the bones (:func:`st_opt.candidates.choose_candidates`, with
        ``association_threshold`` as its pixel threshold) instead of one subject per view.
        ``Recording.choice`` says which candidate each view gave each joint.
    bone_lengths : array_like, shape (J-1,), optional
        With ``candidates``: the lengths the choice holds the bones to (calibration units);
        default: estimated from the sequence.
    **association
        ``association_threshold`` (pixels) and ``association_min_confidence`` for the subject
        selection of :func:`read_openpose`.

    Returns
    -------
    Recording
        With undistorted keypoints.

    Raises
    ------
    DataError
        Missing or unreadable files, a camera count that differs between the calibration and the
        keypoints, or keypoints that do not fit the skeleton.
    """
    cams = calibration if isinstance(calibration, Cameras) else read_calibration(calibration)
    preset = None
    if isinstance(skeleton, Skeleton):
        skel = skeleton
    else:
        name = str(skeleton).lower()
        preset = detectors.PRESETS.get(name)
        skel = skeletons.get(name)
    if isinstance(keypoints, Keypoints):
        kp = keypoints
        check_camera_count(cams, kp.n_cameras, kp.source or "keypoints")
        if candidates and not kp.has_candidates:
            raise DataError(f"{kp.source or 'keypoints'}: holds one subject per view; expected keypoints with a "
                            f"candidate axis (read_openpose(..., candidates=True))")
    else:
        kp = read_keypoints(keypoints, cameras=cams, n_keypoints=None if preset is None else preset.n_keypoints,
                            progress=progress, candidates=candidates, **association)
        check_camera_count(cams, kp.n_cameras, str(keypoints))
    if not (np.isfinite(min_confidence) and min_confidence >= 0):
        raise ProblemError(f"min_confidence: expected a number >= 0, got {min_confidence!r}")
    if preset is not None and kp.n_keypoints == preset.n_keypoints:
        xy, w = preset.build(kp.keypoints, kp.confidences)
    elif kp.n_keypoints == skel.n_joints:
        xy, w = kp.keypoints, kp.confidences
    else:
        expected = f"{preset.n_keypoints} ({preset.detector}) or {skel.n_joints}" if preset else f"{skel.n_joints}"
        raise DataError(f"{kp.source or 'keypoints'}: holds {kp.n_keypoints} keypoints per person; the skeleton "
                        f"{skel.name or ''!s} expects {expected}")
    w = np.where(w >= min_confidence, w, 0.0) if min_confidence > 0 else w.copy()
    if kp.has_candidates:                   # (F, C, P, J, ...) -> (F, P, C, J, ...): cameras third from the end
        xy, w = np.swapaxes(xy, 1, 2), np.swapaxes(w, 1, 2)
    if cams.image_sizes is not None:        # a detection outside its image is a missing observation
        with np.errstate(invalid="ignore"):
            inside = np.all((xy >= 0) & (xy <= cams.image_sizes[:, None, :]), axis=-1)
        w = np.where(inside, w, 0.0)
    und = cams.undistort(xy)
    usable = np.all(np.isfinite(und), axis=-1)           # OpenCV could undistort the point
    w = np.where(usable, w, 0.0)
    und = np.where(((w > 0) & usable)[..., None], und, 0.0)
    rec = Recording(cameras=cams, skeleton=skel, keypoints=und, confidences=w, frames=np.asarray(kp.frames), raw=kp)
    if not kp.has_candidates:
        return rec
    threshold = association.get("association_threshold", 40.0)
    rec = replace(rec, candidates=(np.swapaxes(und, 1, 2), np.swapaxes(w, 1, 2)))
    return rec.choose_candidates(bone_lengths, threshold=threshold)
