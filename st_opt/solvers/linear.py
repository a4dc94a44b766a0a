"""Linear triangulation baselines: ``dlt`` and ``ls``. They ignore every constraint."""

from __future__ import annotations

import numpy as np

from ..formulations.objectives import observation_rows
from ..result import SolverOutput, Status
from .base import Solver, register

__all__ = ["DLT", "LeastSquares"]


def _output(problem, joints: np.ndarray) -> SolverOutput:
    """Joints a baseline cannot determine (fewer than two views) are NaN; ``solve`` flags them."""
    F = joints.shape[0]
    joints[~problem.determined_joints()] = np.nan
    return SolverOutput(joints=joints, status=Status.array(Status.SOLVED, F),
                        iterations=np.zeros(F, dtype=int))


@register
class DLT(Solver):
    r"""Per-joint weighted linear-eigen triangulation (homogeneous SVD).

    For joint i, the rows :math:`w_{ik} (x_{ik} p_k^T - P_k^u)` of every view are
    stacked into :math:`M_i` (2C x 4) and :math:`\tilde X_i` is the right
    singular vector of its smallest singular value. The rows are scaled by the
    confidence itself, as in learnable-triangulation and the official ST code.
    Constraints are ignored: this is the unconstrained baseline. A joint seen by
    fewer than two views is NaN.

    Options
    -------
    normalize : bool, default True
        Solve in a world frame centred on the camera centres' centroid and scaled by
        their mean distance to it (Hartley-style normalisation of the 3D space), then
        map back. The unit-norm constraint of the homogeneous solution then no longer
        depends on the calibration's origin and units: without it, a joint near the
        world origin in millimetres is poorly determined (the constraint is dominated
        by the homogeneous coordinate), and the result is not translation-equivariant.
        ``False`` reproduces the raw linear-eigen method of the official code.
    """

    name = "dlt"
    ignores_constraints = True
    parallel_frames = True

    def run(self, problem, normalize=True) -> SolverOutput:
        P = problem.projections
        if normalize:
            N = _normalising_transform(P)                                          # (F, 4, 4)
            P = np.matmul(P, N[:, None])
        rows = observation_rows(P, problem.keypoints)                              # (F, C, J, 2, 4)
        rows = rows * problem.confidences[..., None, None]
        F, C, J = rows.shape[:3]
        M = rows.transpose(0, 2, 1, 3, 4).reshape(F, J, 2 * C, 4)
        _, _, vt = np.linalg.svd(M, full_matrices=False)
        h = vt[..., -1, :]                                                         # (F, J, 4)
        if normalize:
            h = np.einsum("fab,fjb->fja", N, h)
        with np.errstate(divide="ignore", invalid="ignore"):
            X = h[..., :3] / h[..., 3:4]
        return _output(problem, X)


def _normalising_transform(projections: np.ndarray) -> np.ndarray:
    """Per frame, ``N`` with ``X~ = N Y~``: Y is the world seen from the camera centroid, in units
    of the cameras' mean distance to it. Falls back to the identity for affine or coincident cameras."""
    _, _, vt = np.linalg.svd(projections)                  # camera centres: null vectors of P
    h = vt[..., -1, :]                                     # (F, C, 4)
    F = projections.shape[0]
    N = np.broadcast_to(np.eye(4), (F, 4, 4)).copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        centres = h[..., :3] / h[..., 3:4]
    finite = np.all(np.isfinite(centres), axis=(1, 2)) & np.all(np.abs(h[..., 3]) > 1e-12, axis=1)
    if finite.any():
        c = centres[finite].mean(axis=1)
        scale = np.linalg.norm(centres[finite] - c[:, None], axis=-1).mean(axis=1)
        ok = scale > 0
        idx = np.flatnonzero(finite)[ok]
        N[idx, :3, :3] *= scale[ok, None, None]
        N[idx, :3, 3] = c[ok]
    return N


@register
class LeastSquares(Solver):
    r"""The unconstrained minimiser of Eq. (4), the official "LS".

    The objective separates over joints, so each joint is
    :math:`X_i = -H_i^{-1} g_i`, the weighted linear least-squares point. A joint
    seen by fewer than two views is NaN.
    """

    name = "ls"
    ignores_constraints = True
    parallel_frames = True

    def run(self, problem) -> SolverOutput:
        return _output(problem, problem.reduced.joint_minimisers.copy())
