"""``FrameSolver``: one frame at a time, with the cameras, lengths and method fixed once.

Live capture and interactive work solve one frame at a time, with cameras, bone lengths and a method
that do not change. ``solve(Problem(...), method)`` for one frame validates the cameras and lengths
and binds the constraints each time: the ``Problem`` alone costs several times the compiled solve.
A :class:`FrameSolver` does that work once, when it is built, as CasADi's Opti builds an NLP once with
the data as parameters. Each call checks the frame's shapes and dtypes, copies it, and takes it
through the compiled one-frame path that ``solve`` also uses for a single-frame problem
(:mod:`._one_frame`): the observation check, the method's compiled step, the diagnostics' measures.

The answer is the one ``solve`` gives for that frame's problem, field for field and to the last bit.
Any frame outside the common case goes to ``solve`` itself: a missing or out-of-image keypoint, a
joint not seen by two good views, a joint behind a camera, a frame the method would not report solved,
and input that ``Problem`` refuses (its error is raised). A method without a compiled step
(``newton``, ``ipopt``, ...) sends every frame there too. The KKT record's stationarity,
least-squares multipliers and ``min_eig`` are computed on first access, from the frame's
:class:`~st_opt.Problem`, which is built only then.
"""

from __future__ import annotations

import numpy as np

from .._validation import as_float_array, check_shape
from ..formulations.problem import Problem
from ..formulations.terms import Term
from ..result import Result
from ..skeleton import Skeleton
from ..solvers.base import get_solver
from ._one_frame import CompiledFrame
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
        self.method = solver.name
        self.options = solver.options(options)
        self.skeleton = template.skeleton
        self.n_cameras, self.n_joints = P.shape[0], J
        self._compiled_frame = CompiledFrame(solver, self.options, template)
        self._ones = np.ones((self.n_cameras, J))

    def __reduce__(self):
        # rebuilt from what it was given (its compiled path holds closures): pickles, e.g. to worker processes
        return _rebuilt, (self._given, self.method, self.options)

    def problem(self, keypoints, confidences=None) -> Problem:
        """The single-frame :class:`~st_opt.Problem` of ``keypoints`` (C, J, 2), in pixels, and
        ``confidences`` (C, J): what this solver solves."""
        return Problem(keypoints=keypoints, confidences=confidences, **self._given)

    def __call__(self, keypoints, confidences=None) -> Result:
        """Solve one frame: ``keypoints`` (C, J, 2) in pixels, ``confidences`` (C, J) (None: all ones)."""
        if self._compiled_frame.available:
            result = self._compiled(keypoints, confidences)
            if result is not None:
                return result
        return solve(self.problem(keypoints, confidences), self.method, **self.options)

    def _compiled(self, keypoints, confidences) -> Result | None:
        """The frame through the compiled path (:mod:`._one_frame`), or None outside the common case."""
        x = np.asarray(keypoints)
        w = self._ones if confidences is None else np.asarray(confidences)
        if x.dtype != np.float64 or w.dtype != np.float64 or x.shape != (self.n_cameras, self.n_joints, 2) \
                or w.shape != (self.n_cameras, self.n_joints):
            return None                                   # Problem converts, or refuses
        x, w = x[None].copy(), w[None].copy()             # contiguous copies, (1, C, J, 2) and (1, C, J),
        x.flags.writeable = w.flags.writeable = False     # read-only as a Problem's (the kernels' same types)
        built = []

        def problem():
            if not built:
                built.append(self.problem(x[0], w[0]))
            return built[0]
        return self._compiled_frame(x, w, problem)

    def __repr__(self) -> str:
        return (f"FrameSolver({self.method!r}, {self.n_cameras} cameras, {self.n_joints} joints, "
                f"{'compiled' if self._compiled_frame.available else 'through solve'})")


def _rebuilt(given: dict, method: str, options: dict) -> FrameSolver:
    return FrameSolver(given["skeleton"], given["projections"], given["bone_lengths"], method,
                       given["constraints"], given["image_size"], given["objective"], **options)
