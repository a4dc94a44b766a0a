"""Linear triangulation baselines: ``dlt`` and ``ls``. They ignore every constraint."""

from __future__ import annotations

import numpy as np

from ..result import SolverOutput, Status
from .base import Solver, register

__all__ = ["DLT", "LeastSquares"]


def _output(problem, joints: np.ndarray) -> SolverOutput:
    """Joints a baseline cannot determine (fewer than two views) are NaN; ``solve`` flags them."""
    joints[~problem.determined_joints()] = np.nan
    return _solved(joints)


def _solved(joints: np.ndarray) -> SolverOutput:
    F = joints.shape[0]
    return SolverOutput(joints=joints, status=Status.array(Status.SOLVED, F), iterations=np.zeros(F, dtype=int))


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
        # Compiled, frame by frame (st_opt._kernels.dlt): the normalising transform from the camera
        # centres (once when the cameras are shared), then per joint a Householder QR of the
        # stacked rows and inverse iteration on its R for the smallest right singular vector
        # (one-sided Jacobi where that singular value is not well separated).
        from .. import _kernels
        fm = _kernels.frame_major
        X = _kernels.dlt(fm(problem.projections), fm(problem.keypoints), fm(problem.confidences), bool(normalize))
        return _output(problem, X)

    def frame_step(self, problem, options):
        """The compiled one-frame DLT (see :meth:`Solver.frame_step`): every joint of the frames it is given is
        determined, so nothing is set to NaN."""
        from .. import _kernels
        P, normalize = _kernels.frame_major(problem.projections), bool(options["normalize"])

        def step(keypoints, confidences):
            return _solved(_kernels.dlt(P, keypoints, confidences, normalize))
        return step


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
