r"""Robust solving: reject outlier observations by re-projection gating, then re-solve.

Real detector output has gross errors: a view that sees a bystander, a left/right
swap, a keypoint on the background. st_opt handles them as Pose2Sim does, by
excluding observations whose re-projection error is too large, in three stages:

1. **Per-joint consensus.** For every frame and joint, each pair of views that
   see the joint gives a two-view least-squares point; the point that the most
   views re-project within the threshold wins, re-ranked by the bone lengths when
   they are known (views with the same left/right swap agree with each other, but
   put the joint off its bones). Its inliers are kept; a joint with fewer than two
   agreeing views becomes under-observed rather than keeping a wrong view.
2. **Per-view gating.** A view whose median re-projection error over the frame's
   consensus points exceeds the threshold is dropped for that frame (a bystander,
   a mirrored view), as Pose2Sim excludes cameras.
3. **Solve, and optionally re-gate.** The method solves the problem with the kept
   observations. With ``iterations > 0``, observations the solution re-projects
   beyond the threshold are dropped (and others within it restored) and the
   problem re-solved, until the kept set no longer changes. Off by default: a
   wrong joint pulls its neighbours through the constraints, and re-gating on the
   constrained solution then rejects their good views.

Dropped observations get confidence 0 (the original confidences are otherwise
untouched), so every method and every constraint works unchanged. The kept mask
is returned in ``Result.extras["inliers"]`` (F, C, J), and the result's
objective and re-projection error are those of the kept observations.

This module holds the rejection itself (pure functions of a problem and joints); the
solving around it is ``st_opt.solve(problem, method, robust=True)`` (or a threshold in
pixels), in :mod:`st_opt.drivers.solve`.
"""

from __future__ import annotations

import warnings

import numpy as np

from ._linalg import inv3
from .exceptions import ProblemError
from .formulations.objectives import pixel_residuals

__all__ = ["DEFAULT_THRESHOLD", "consensus_inliers", "gate_views"]

#: Default re-projection threshold in pixels.
DEFAULT_THRESHOLD = 20.0
#: Relative bone-length error beyond which a candidate point is implausible (with known lengths).
BONE_TOLERANCE = 0.3


def _observation_blocks(problem):
    """Per view, frame and joint, the 4x4 normal block of Eq. (4), shape (F, C, J, 4, 4)."""
    from .formulations.objectives import observation_rows
    rows = observation_rows(problem.projections, problem.keypoints)              # (F, C, J, 2, 4)
    return np.einsum("fcj,fcjra,fcjrb->fcjab", problem.confidences, rows, rows, optimize=True)


def consensus_inliers(problem, threshold: float, with_points: bool = False):
    """Stage 1: the inliers of the best-supported two-view point of each joint, (F, C, J) bool
    (and the points, (F, J, 3), with ``with_points``).

    Candidates are ranked by their number of inliers. When the bone lengths are known, the
    bones re-rank them (see :func:`_break_ties_with_bones`): views with a left/right swap agree
    with each other, but place the joint where its mirror is, off its bones.
    """
    N = _observation_blocks(problem)
    F, C, J = N.shape[:3]
    seen = problem.confidences > 0
    counts, costs, points, masks = [], [], [], []
    for a in range(C):
        for b in range(a + 1, C):
            pair = N[:, a] + N[:, b]                                                 # (F, J, 4, 4)
            Hinv, det = inv3(pair[..., :3, :3], with_det=True)
            with np.errstate(invalid="ignore", divide="ignore"):
                X = -np.einsum("fjab,fjb->fja", Hinv, pair[..., :3, 3])
            usable = seen[:, a] & seen[:, b] & np.all(np.isfinite(X), axis=-1) & (np.abs(det) > 0)
            X = np.where(usable[..., None], X, 0.0)
            with np.errstate(invalid="ignore"):
                err = pixel_residuals(problem.projections, problem.keypoints, X)      # (F, C, J)
                ok = seen & (err < threshold)
            counts.append(np.where(usable, ok.sum(axis=1), -1))
            costs.append(np.where(ok, err, 0.0).sum(axis=1))
            points.append(X)
            masks.append(ok)
    if not counts:
        return (seen.copy(), problem.reduced.joint_minimisers) if with_points else seen.copy()
    counts, costs = np.stack(counts, axis=-1), np.stack(costs, axis=-1)              # (F, J, P)
    points, masks = np.stack(points, axis=-2), np.stack(masks, axis=-1)              # (F, J, P, 3), (F, C, J, P)
    score = counts - 1e-6 * costs / max(threshold, 1e-300) / C                      # inliers, then error
    best = np.argmax(score, axis=-1)                                                 # (F, J)
    if problem.bone_lengths is not None:
        best = _break_ties_with_bones(problem, counts, score, points, best)
    inliers = np.take_along_axis(masks, best[:, None, :, None], axis=-1)[..., 0]
    if with_points:
        return inliers, np.take_along_axis(points, best[..., None, None], axis=-2)[..., 0, :]
    return inliers                              # fewer than two agreeing views: the joint is under-observed


def _break_ties_with_bones(problem, counts, score, points, best, passes: int = 3):
    """Re-rank candidates with the bones. A candidate that is off its bone length by more than
    :data:`BONE_TOLERANCE` (relative) to *every* neighbouring joint's point is implausible: any
    plausible candidate with two inliers beats it, whatever its support (views with the same
    left/right swap outvote the good ones). Among candidates of equal support, the most
    bone-consistent one wins."""
    skel = problem.skeleton
    L = problem.bone_lengths                                                          # (F, nb)
    C = problem.n_cameras
    usable = counts >= 2
    for _ in range(passes):
        chosen = np.take_along_axis(points, best[..., None, None], axis=-2)[..., 0, :]   # (F, J, 3)
        nearest = np.full(counts.shape, np.inf)
        total = np.zeros(counts.shape)
        for k, (child, parent) in enumerate(zip(skel.bones, skel.bone_parents)):
            for j, other in ((child, parent), (parent, child)):
                d = np.linalg.norm(points[:, j] - chosen[:, other, None, :], axis=-1)    # (F, P)
                rel = np.abs(d - L[:, k, None]) / L[:, k, None]
                nearest[:, j] = np.minimum(nearest[:, j], rel)
                total[:, j] += rel
        implausible = nearest > BONE_TOLERANCE
        ranked = np.where(usable, counts - C * implausible - 1e-3 * np.minimum(total, 100.0), -np.inf)
        best = np.where(usable.any(axis=-1), np.argmax(ranked, axis=-1), best)
    return best


def gate_views(problem, joints: np.ndarray, keep: np.ndarray, threshold: float) -> np.ndarray:
    """Drop whole views whose median error over the kept joints of ``joints`` exceeds ``threshold``,
    and single observations beyond it. A joint left with fewer than two views is under-observed
    (see ``Result.joint_status``) rather than kept with an inconsistent view."""
    err = pixel_residuals(problem.projections, problem.keypoints, np.nan_to_num(joints))
    err = np.where(np.isfinite(err), err, np.inf)
    seen = problem.confidences > 0
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)          # all-NaN views: nothing kept there
        view_median = np.nanmedian(np.where(keep, err, np.nan), axis=2)                # (F, C)
    view_ok = ~(view_median > threshold)
    return seen & view_ok[..., None] & (err < threshold)
