"""What every reader of 3D results returns (:class:`Poses`), and the checks every writer shares."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import as_float_array
from ..exceptions import ProblemError

__all__ = ["Poses"]


@dataclass
class Poses:
    """3D joint trajectories read back from a result file.

    Attributes
    ----------
    joints : ndarray, shape (F, J, 3), in ``units``; NaN where not solved
    joint_names : tuple of str
    status : ndarray (F,) of str, or None
    bone_lengths : ndarray (J-1,) or (F, J-1), or None
    units : str
    frames : ndarray (F,), int
    extras : dict
        Further columns / arrays (``error`` and ``ncams`` (F, J) from CSV, ...).
    """

    joints: np.ndarray
    joint_names: tuple
    status: np.ndarray | None = None
    bone_lengths: np.ndarray | None = None
    units: str = ""
    frames: np.ndarray | None = None
    extras: dict = field(default_factory=dict)


def _check_joints(joints, joint_names):
    X = as_float_array(joints, "joints")
    if X.ndim == 2:
        X = X[None]
    if X.ndim != 3 or X.shape[-1] != 3:
        raise ProblemError(f"joints: expected shape (F, J, 3), got {np.shape(joints)}")
    names = [str(n) for n in joint_names]
    if len(names) != X.shape[1]:
        raise ProblemError(f"joint_names: expected {X.shape[1]} names (one per joint), got {len(names)}")
    return X, names


def _check_rate(rate) -> float:
    if isinstance(rate, bool) or not isinstance(rate, (int, float, np.integer, np.floating)) or \
            not (np.isfinite(rate) and rate > 0):
        raise ProblemError(f"rate: expected a positive frame rate (a number), got {rate!r}")
    return float(rate)


def _frames(frames, F):
    if frames is None:
        return np.arange(F)
    frames = np.asarray(frames, dtype=int)
    if frames.shape != (F,):
        raise ProblemError(f"frames: expected shape ({F},), got {frames.shape}")
    return frames
