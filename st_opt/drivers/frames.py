"""``FrameSolver``: one frame at a time, with the cameras, lengths and method fixed once.

Live capture and interactive work solve one frame at a time, with cameras, bone lengths and method
that do not change. ``solve(Problem(...), method)`` for one frame validates the cameras and lengths,
binds the constraints, and runs the general diagnostics each time: a few hundred microseconds of
Python around a compiled solve of about fifteen. A :class:`FrameSolver` does that work once, when it
is built. CasADi's Opti does the same when it builds an NLP once, with the data as parameters. Each
call then takes one frame's keypoints through four steps:

1. the keypoints and confidences are checked (shape and dtype; finite, non-negative, inside the
   images: :func:`st_opt._kernels.plain_observations`);
2. the joints' observation, the same as ``Problem.view_counts`` and ``Problem.joint_conditioning``
   (:func:`st_opt._kernels.well_observed`): every joint must be seen by two views, none of them nearly
   parallel;
3. the method's compiled one-frame step (:meth:`st_opt.Solver.frame_step`);
4. the shared diagnostics' kernels: depths in front of the cameras, Eq. (4), the re-projection error
   (:func:`st_opt._kernels.solution_measures`), and the KKT record (:func:`st_opt.diagnostics.tree_kkt`).

The answer is the one ``solve`` gives for that frame's problem, field for field and to the last bit.
Any frame outside that common case goes to ``solve`` itself: a missing or out-of-image keypoint, a
joint not seen by two good views, a joint behind a camera, a frame the method would not report solved,
and input that ``Problem`` refuses (its error is raised). A method without a compiled step
(``newton``, ``ipopt``, ...) sends every frame there too. The KKT record's stationarity,
least-squares multipliers and ``min_eig`` are computed on first access, from the frame's
:class:`~st_opt.Problem`, which is built only then.
"""

from __future__ import annotations

import time

import numpy as np

from .. import _kernels, diagnostics
from .._validation import as_float_array, check_shape
from .._warnings import emit
from ..formulations.problem import Problem
from ..formulations.terms import Term
from ..result import JointStatus, Result, Status
from ..skeleton import Skeleton
from ..solvers.base import assemble_result, beyond_tolerance, get_solver
from .solve import solve

__all__ = ["FrameSolver"]


class FrameSolver:
    """Solve single frames with fixed cameras, bone lengths and method: ``solver(keypoints)``.

    Parameters
    ----------
    skeleton : Skeleton
    projections : array_like, shape (C, 3, 4)
        The cameras' projection matrices, mapping world points (calibration units) to pixels.
    bone_lengths : array_like, shape (J-1,), optional
        Bone lengths in calibration units, bones ordered by distal joint.
    method : str, default "st"
        Any of :func:`st_opt.available_solvers`. ``st`` and ``dlt`` have a compiled one-frame step.
        The other methods solve every frame through :func:`st_opt.solve`, with the same answers.
    constraints, image_size, objective
        As for :class:`~st_opt.Problem`.
    **options
        The method's options, checked here (an unknown name raises
        :class:`~st_opt.UnsupportedError`).

    Notes
    -----
    ``FrameSolver(skeleton, P, L, "st", n_steps=3)(x, w)`` returns what
    ``solve(Problem(skeleton, P, x, w, L), "st", n_steps=3)`` returns, for every frame: the same
    numbers, statuses, flags, extras and warnings. See the module notes for how it gets there.
    Keypoints and confidences are copied, so arrays you reuse for the next frame do not change a
    result.

    Examples
    --------
    >>> import st_opt
    >>> scene = st_opt.synthetic.scene(n_cameras=4, n_frames=2, seed=0)
    >>> solver = st_opt.FrameSolver(scene.skeleton, scene.projections, scene.bone_lengths[0], "st")
    >>> result = solver(scene.keypoints[0])
    >>> result.status, result.joints.shape
    (<Status.SOLVED: 'solved'>, (17, 3))
    """

    def __init__(self, skeleton: Skeleton, projections, bone_lengths=None, method: str = "st", constraints=(),
                 image_size=None, objective="algebraic", **options):
        P = as_float_array(projections, "projections")
        check_shape(P, "projections", [(None, 3, 4)], "(C, 3, 4): one set of cameras for every frame")
        J = skeleton.n_joints if isinstance(skeleton, Skeleton) else 0     # Problem names a wrong skeleton
        if not isinstance(constraints, Term):
            try:
                constraints = tuple(constraints)          # kept for every frame (an iterator would be spent)
            except TypeError:
                pass                                      # Problem refuses it, with its message
        given = dict(skeleton=skeleton, projections=P, bone_lengths=bone_lengths, constraints=constraints,
                     image_size=image_size, objective=objective)
        template = Problem(keypoints=np.zeros((P.shape[0], J, 2)), **given)     # the fixed data, checked once
        solver = get_solver(method)
        solver.check(template)
        self._given = given
        self._solver = solver
        self.method = solver.name
        self.options = solver.options(options)
        self.skeleton = template.skeleton
        self.n_cameras, self.n_joints = P.shape[0], J
        step = solver.frame_step(template, self.options)
        self._step = step if diagnostics.measured_on_the_tree(template) else None
        # what the kernels read: the frame-major cameras and lengths, the length scale, the image sizes
        self._projections = _kernels.frame_major(template.projections)
        self._lengths = template.bone_lengths
        self._scale = None if self._lengths is None else template.length_scale
        tree = _kernels.tree(self.skeleton)
        self._bones = (tree.child, tree.parent) if self._lengths is not None else (np.zeros(0, np.int64),) * 2
        self._kernel_lengths = _kernels.frame_major(self._lengths if self._lengths is not None else np.zeros((1, 0)))
        self._size = np.zeros((0, 2)) if template.image_size is None else template.image_size
        self._ones = np.ones((self.n_cameras, J))
        self._observed = np.full((1, J), JointStatus.OBSERVED.value, dtype="<U15")
        self._no_views_dropped = np.zeros((1, self.n_cameras, J), dtype=bool)

    def problem(self, keypoints, confidences=None) -> Problem:
        """The single-frame :class:`~st_opt.Problem` of ``keypoints`` (C, J, 2), in pixels, and
        ``confidences`` (C, J): what this solver solves."""
        return Problem(keypoints=keypoints, confidences=confidences, **self._given)

    def __call__(self, keypoints, confidences=None) -> Result:
        """Solve one frame: ``keypoints`` (C, J, 2) in pixels, ``confidences`` (C, J) (None: all ones)."""
        if self._step is not None:
            result = self._compiled(keypoints, confidences)
            if result is not None:
                return result
        return solve(self.problem(keypoints, confidences), self.method, **self.options)

    def _compiled(self, keypoints, confidences) -> Result | None:
        """The frame through the compiled step and the diagnostics' kernels, or None outside the common case."""
        x = np.asarray(keypoints)
        w = self._ones if confidences is None else np.asarray(confidences)
        C, J = self.n_cameras, self.n_joints
        if x.dtype != np.float64 or w.dtype != np.float64 or x.shape != (C, J, 2) or w.shape != (C, J):
            return None                                   # Problem converts, or refuses
        x, w = x[None].copy(), w[None].copy()             # contiguous copies, (1, C, J, 2) and (1, C, J)
        P = self._projections
        if not _kernels.observable_frames(P, x, w, self._size, Problem.ILL_CONDITIONED):
            return None
        start = time.perf_counter()
        out = self._step(x, w)
        elapsed = time.perf_counter() - start
        if out is None:
            return None
        joints = np.array(out.joints, dtype=float)
        if joints.shape != (1, J, 3):
            return None                                   # solve names the solver's error
        clean, objective, reprojection, *violation = _kernels.solution_measures(P, x, w, joints, self._kernel_lengths,
                                                                              *self._bones)
        if not clean[0]:
            return None                                   # solve flags a non-finite frame, re-solves one behind a camera
        built = []

        def problem():
            if not built:
                built.append(self.problem(x[0], w[0]))
            return built[0]
        kkt = diagnostics.tree_kkt(self.skeleton, joints, self._lengths, self._scale, problem,
                                   out.multipliers if out.kkt_multipliers else None, violation)
        status = Status.array(out.status)
        if status.shape != (1,) or (self._solver.kkt_tolerance is not None
                                    and beyond_tolerance(self._solver, kkt, status).any()):
            return None
        result = assemble_result(problem, self._solver, out, joints, status, self._observed.copy(), objective,
                                 reprojection, kkt)
        result.solve_time = elapsed
        result.extras["dropped_views"] = self._no_views_dropped.copy()
        if out.notices:
            emit(out.notices, 1)
        return result.squeezed()

    def __repr__(self) -> str:
        return (f"FrameSolver({self.method!r}, {self.n_cameras} cameras, {self.n_joints} joints, "
                f"{'compiled' if self._step is not None else 'through solve'})")
