"""The compiled path of one frame, shared by :func:`st_opt.solve` (a single-frame problem) and
:class:`st_opt.FrameSolver`.

A frame of the common case takes three compiled calls and a little Python. (1) The observations must be
plain: finite, non-negative, inside the images, and every joint seen by two views that are not nearly
parallel (:func:`st_opt._kernels.observable_frames`). (2) The method's compiled step runs
(:meth:`st_opt.Solver.frame_step`); it declines a frame that :meth:`~st_opt.Solver.run` would not
simply solve. (3) The diagnostics' measures follow (:func:`st_opt._kernels.solution_measures`): the
joints must be finite and in front of every camera that observes them, and Eq. (4), the re-projection
error and the bone-length violation are computed in the same pass. The KKT record is then built from
them (:func:`st_opt.diagnostics.tree_kkt`). The Result is then what the general path (the solver's
``run``, :func:`~st_opt.solvers.base.diagnose`, the cheirality check, the squeeze) gives for that
frame, field for field and to the last bit. Any frame outside the common case gets None, and the
caller takes the general path, so that frame keeps its flags, re-solves and warnings.
"""

from __future__ import annotations

import time
from functools import lru_cache

import numpy as np

from .. import _kernels, diagnostics
from .._warnings import emit
from ..formulations.problem import Problem
from ..result import JointStatus, Result, Status
from ..solvers.base import assemble_result, beyond_tolerance

_NO_BONES = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))


@lru_cache(maxsize=16)
def _observed(n_joints: int) -> np.ndarray:
    """The joint statuses of a frame whose every joint is observed, (1, J) (a template: results get copies)."""
    out = np.full((1, n_joints), JointStatus.OBSERVED.value, dtype="<U15")
    out.flags.writeable = False
    return out


class CompiledFrame:
    """The compiled one-frame path of ``solver`` with the merged ``options``, for the fixed data of the
    single-frame ``problem`` (cameras, bone lengths, image sizes; its keypoints are not read).

    ``available`` is False when the solver has no compiled step (:meth:`st_opt.Solver.frame_step`) or the
    diagnostics do not measure the problem through the tree (:func:`st_opt.diagnostics.measured_on_the_tree`):
    every frame then takes the general path."""

    def __init__(self, solver, options: dict, problem):
        step = solver.frame_step(problem, options)
        self.available = step is not None and diagnostics.measured_on_the_tree(problem)
        if not self.available:
            return
        self.step, self.solver, self.skeleton = step, solver, problem.skeleton
        C, J = problem.n_cameras, problem.n_joints
        self.projections = _kernels.frame_major(problem.projections)
        self.lengths = problem.bone_lengths
        self.scale = None if self.lengths is None else problem.length_scale
        if self.lengths is None:
            self.bones, self.kernel_lengths = _NO_BONES, np.zeros((1, 0))
        else:
            tree = _kernels.tree(self.skeleton)
            self.bones, self.kernel_lengths = (tree.child, tree.parent), _kernels.frame_major(self.lengths)
        self.size = np.zeros((0, 2)) if problem.image_size is None else problem.image_size
        self.observed = _observed(J)
        self.no_views_dropped = np.zeros((1, C, J), dtype=bool)

    def __call__(self, keypoints, confidences, problem) -> Result | None:
        """The single-frame Result of ``keypoints`` (1, C, J, 2) and ``confidences`` (1, C, J), C-contiguous
        float64 arrays that nothing changes afterwards; ``problem`` is a callable that returns the frame's
        Problem (called only for the measures computed on first access, or a gap). None outside the
        common case."""
        P, J = self.projections, keypoints.shape[2]
        if not _kernels.observable_frames(P, keypoints, confidences, self.size, Problem.ILL_CONDITIONED):
            return None
        start = time.perf_counter()
        out = self.step(keypoints, confidences)
        elapsed = time.perf_counter() - start
        if out is None:
            return None
        joints = np.array(out.joints, dtype=float)
        if joints.shape != (1, J, 3):
            return None                                   # the general path names the solver's error
        clean, objective, reprojection, *violation = _kernels.solution_measures(
            P, keypoints, confidences, joints, self.kernel_lengths, *self.bones)
        if not clean[0]:
            return None                       # the general path flags a non-finite frame, re-solves one behind a camera
        kkt = diagnostics.tree_kkt(self.skeleton, joints, self.lengths, self.scale, problem,
                                   out.multipliers if out.kkt_multipliers else None, violation)
        status = Status.array(out.status)
        if status.shape != (1,) or (self.solver.kkt_tolerance is not None
                                    and beyond_tolerance(self.solver, kkt, status).any()):
            return None
        result = assemble_result(problem, self.solver, out, joints, status, self.observed.copy(), objective,
                                 reprojection, kkt)
        result.solve_time = elapsed
        result.extras["dropped_views"] = self.no_views_dropped.copy()
        if out.notices:
            emit(out.notices, 1)
        return result.squeezed()
