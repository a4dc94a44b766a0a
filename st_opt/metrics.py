"""Accuracy metrics of estimated poses against ground truth.

All take joints of shape (F, J, 3) (or (J, 3) for one frame) in the units of
the calibration and return values in those units, except :func:`pib`, a percentage.
"""

from __future__ import annotations

import numpy as np

from ._validation import as_float_array
from .exceptions import ProblemError

__all__ = ["mpjpe", "mpjpe_relative", "per_frame_mpjpe", "not_worse_than", "mpble", "mbls", "pib",
           "relative_bone_errors"]


def _pair(estimate, truth):
    X = as_float_array(estimate, "estimate")
    Y = as_float_array(truth, "truth")
    if X.ndim == 2:
        X = X[None]
    if Y.ndim == 2:
        Y = Y[None]
    if X.ndim != 3 or X.shape[-1] != 3:
        raise ProblemError(f"estimate: expected shape (F, J, 3) or (J, 3), got {np.shape(estimate)}")
    if Y.shape[1:] != X.shape[1:] or Y.shape[0] not in (1, X.shape[0]):
        raise ProblemError(f"truth: expected shape {X.shape} (or one frame), got {np.shape(truth)}")
    return X, np.broadcast_to(Y, X.shape)


def not_worse_than(error, reference_error, usable=None) -> np.ndarray:
    """Per frame, whether a method's error (e.g. :func:`per_frame_mpjpe`, NaN where it gave no answer) is not
    worse than a reference method's: ``error <= reference_error``, or the reference gave no answer (NaN)
    where the method gave one that is ``usable`` (per-frame bool, e.g. ``Result.frame_ok``; default: any
    finite one). A frame without an answer is never counted as not worse."""
    error = np.asarray(error, dtype=float)
    reference_error = np.asarray(reference_error, dtype=float)
    usable = np.isfinite(error) if usable is None else np.asarray(usable, dtype=bool) & np.isfinite(error)
    with np.errstate(invalid="ignore"):
        return (error <= reference_error) | (np.isnan(reference_error) & usable)


def per_frame_mpjpe(estimate, truth, root: int | None = None) -> np.ndarray:
    """Mean per-joint position error of each frame, shape (F,).

    With ``root`` given, both poses are first translated so that that joint is at
    the origin (Protocol #1, "relative" MPJPE).
    """
    X, Y = _pair(estimate, truth)
    if root is not None:
        if isinstance(root, bool) or not isinstance(root, (int, np.integer)) or not 0 <= root < X.shape[1]:
            raise ProblemError(f"root: expected a joint index in [0, {X.shape[1] - 1}], got {root!r}")
        X = X - X[:, root:root + 1]
        Y = Y - Y[:, root:root + 1]
    return np.linalg.norm(X - Y, axis=-1).mean(axis=-1)


def mpjpe(estimate, truth) -> float:
    """Absolute mean per-joint position error over all frames and joints."""
    return float(per_frame_mpjpe(estimate, truth).mean())


def mpjpe_relative(estimate, truth, root: int) -> float:
    """Root-aligned MPJPE (Protocol #1): both poses translated to put ``root`` at the origin."""
    return float(per_frame_mpjpe(estimate, truth, root=root).mean())


def _lengths(skeleton, joints) -> np.ndarray:
    X = as_float_array(joints, "estimate")
    return skeleton.bone_lengths(X if X.ndim == 3 else X[None])


def mpble(skeleton, estimate, true_lengths) -> float:
    """Mean per-bone length error: mean over frames and bones of ``| |b_j| - L_j |``.

    ``true_lengths`` has shape (J-1,) or (F, J-1).
    """
    est = _lengths(skeleton, estimate)
    L = np.broadcast_to(as_float_array(true_lengths, "true_lengths"), est.shape)
    return float(np.abs(est - L).mean())


def mbls(skeleton, estimate, true_lengths=None) -> float:
    """Mean bone-length stability: the square root of the mean over bones of each bone's length
    variance across frames.

    With ``true_lengths`` of shape (F, J-1) (a subject whose true lengths vary by frame, such
    as mirrored virtual poses), the variance is that of the length *error*; for constant true
    lengths the two definitions agree.
    """
    est = _lengths(skeleton, estimate)
    if true_lengths is not None:
        est = est - np.broadcast_to(as_float_array(true_lengths, "true_lengths"), est.shape)
    return float(np.sqrt(est.var(axis=0).mean()))


def pib(skeleton, estimate, true_lengths, low: float = 0.8, high: float = 1.2) -> float:
    """Percentage of inlier bones (0-100): the percentage of (frame, bone) pairs whose length is within
    [low, high] x the truth. ``true_lengths`` has shape (J-1,) or (F, J-1)."""
    est = _lengths(skeleton, estimate)
    L = np.broadcast_to(as_float_array(true_lengths, "true_lengths"), est.shape)
    ratio = est / L
    return 100.0 * float(np.mean((ratio >= low) & (ratio <= high)))


def relative_bone_errors(skeleton, estimate, lengths) -> np.ndarray:
    """Each bone's relative length error ``| |b_j| - L_j | / L_j`` (a share: 0.05 is 5%), shape (F, J-1).

    ``lengths`` has shape (J-1,) or (F, J-1), positive, in the units of ``estimate``.
    """
    est = _lengths(skeleton, estimate)
    L = np.broadcast_to(as_float_array(lengths, "lengths"), est.shape)
    if not np.all(L > 0):
        raise ProblemError("lengths: expected positive bone lengths, got a length <= 0 or NaN")
    return np.abs(est - L) / L
