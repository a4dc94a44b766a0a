"""The solver interface and the registry that ``st_opt.solve`` dispatches through."""

from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np

from .. import diagnostics
from .._warnings import Notice, emit
from .._parallel import check_threads, frame_blocks, single_threaded_blas, thread_map
from ..exceptions import SolverError, SolverNotFound, UnsupportedError
from ..formulations.constraints import BoneLengths
from ..result import JointStatus, Result, SolverOutput, Status

__all__ = ["Solver", "register", "get_solver", "available_solvers", "solve", "solvers_supporting"]

_REGISTRY: dict[str, type["Solver"]] = {}


class Solver:
    """Base class of every solver.

    A subclass sets its ``name``, the constraint classes it supports, whether
    it needs fixed bone lengths, and its options with their defaults; it
    implements :meth:`run`, which returns a :class:`~st_opt.result.SolverOutput`
    for a batched problem. Capabilities are checked before any work starts.
    """

    name: ClassVar[str] = ""
    #: Constraint classes this solver can enforce.
    supported_constraints: ClassVar[tuple[type, ...]] = ()
    #: True for the unconstrained baselines, which ignore every constraint by design.
    ignores_constraints: ClassVar[bool] = False
    #: Whether the solver needs ``bone_lengths``.
    requires_bone_lengths: ClassVar[bool] = False
    #: Whether blocks of frames may be solved independently on several threads.
    parallel_frames: ClassVar[bool] = False
    #: Options and their defaults.
    defaults: ClassVar[dict[str, Any]] = {}

    def check(self, problem) -> None:
        """Refuse a problem this solver cannot handle, naming the solvers that can."""
        if self.requires_bone_lengths and problem.bone_lengths is None:
            raise UnsupportedError(
                f"method {self.name!r}: needs fixed bone lengths (pass bone_lengths=); "
                f"without them use one of {solvers_supporting(())}")
        for c in problem.constraints:
            if not self.ignores_constraints and not isinstance(c, self.supported_constraints):
                kinds = tuple({type(k) for k in problem.constraints})
                raise UnsupportedError(
                    f"method {self.name!r}: does not support the constraint {type(c).__name__}; "
                    f"use one of {solvers_supporting(kinds)}")

    def options(self, given: dict[str, Any]) -> dict[str, Any]:
        """Merge the given options with the defaults, refusing unknown names."""
        unknown = sorted(set(given) - set(self.defaults))
        if unknown:
            raise UnsupportedError(
                f"method {self.name!r}: unknown option(s) {unknown}; expected some of {sorted(self.defaults)}")
        opts = dict(self.defaults)
        opts.update(given)
        return opts

    def run(self, problem, **options) -> SolverOutput:  # pragma: no cover - interface
        raise NotImplementedError


def register(cls: type[Solver]) -> type[Solver]:
    """Class decorator adding a solver to the registry under ``cls.name``."""
    _REGISTRY[cls.name] = cls
    return cls


def available_solvers() -> list[str]:
    """Names of the registered methods."""
    return sorted(_REGISTRY)


def get_solver(method: str) -> Solver:
    """An instance of the solver registered as ``method`` (case-insensitive)."""
    key = str(method).lower()
    if key not in _REGISTRY:
        raise SolverNotFound(f"method: unknown method {method!r}; expected one of {available_solvers()}")
    return _REGISTRY[key]()


def solvers_supporting(kinds: tuple[type, ...]) -> list[str]:
    """Methods able to handle every constraint class in ``kinds``."""
    out = []
    for name, cls in sorted(_REGISTRY.items()):
        if cls.ignores_constraints and kinds:
            continue
        if all(issubclass(k, cls.supported_constraints) for k in kinds) and not cls.requires_bone_lengths:
            out.append(name)
    return out


def solve(problem, method: str = "st", threads: int | None = None, robust=None, **options) -> Result:
    """Solve ``problem`` with ``method``.

    Parameters
    ----------
    problem : Problem
    method : str
        One of :func:`available_solvers` (``"dlt"``, ``"ls"``, ``"st"``, ...).
    threads : int, optional
        Threads for blocks of frames (vectorised methods only); default: the
        core count, or ``ST_OPT_THREADS``. Results do not depend on it.
    robust : bool or float, optional
        Reject outlier observations by re-projection gating and re-solve
        (:mod:`st_opt.robust`); a number sets the threshold in pixels.
    **options
        Method options; an unknown option raises :class:`~st_opt.UnsupportedError`.

    Returns
    -------
    Result
        With the frame axis when the problem is batched.
    """
    from ..formulations.problem import Problem
    from ..exceptions import ProblemError
    if not isinstance(problem, Problem):
        raise ProblemError(f"problem: expected a st_opt.Problem, got {type(problem).__name__}")
    solver = get_solver(method)
    solver.check(problem)
    opts = solver.options(options)
    n_threads = check_threads(threads)
    if robust is not None and robust is not False:
        from ..robust import solve_robust
        return solve_robust(problem, method, threshold=None if robust is True else robust, threads=threads, **opts)
    blocks = frame_blocks(problem.n_frames, n_threads) if solver.parallel_frames else [slice(0, problem.n_frames)]
    parts = [problem] if len(blocks) == 1 else [problem.subset(b) for b in blocks]
    with single_threaded_blas(len(parts)):
        start = time.perf_counter()
        outs = thread_map(lambda p: solver.run(p, **opts), parts, n_threads)
        elapsed = time.perf_counter() - start
        diagnosed = thread_map(lambda po: diagnose(po[0], solver.name, po[1], with_notices=True),
                               list(zip(parts, outs)), n_threads)
    results = [r for r, _ in diagnosed]
    # Warnings are emitted here, on the caller's thread, once for the whole call (true totals).
    notices = []
    for block, out, (_, diag_notices) in zip(blocks, outs, diagnosed):
        notices += [n.shifted(block.start) for n in list(out.notices) + diag_notices]
    emit(notices, problem.n_frames)
    res = results[0] if len(results) == 1 else Result.concatenate(results)
    res.solve_time = elapsed
    return res if problem.batched else res.squeezed()


def diagnose(problem, name: str, out: SolverOutput, with_notices: bool = False):
    """Wrap a solver's raw output with the shared diagnostics (batched form).

    Frames are flagged here, the same way for every solver: a frame with no joint
    that two views observe is ``DEGENERATE``; a frame whose well-observed joints are
    not all finite is ``NUMERICAL_ERROR``; both become NaN. A usable frame with
    under-observed joints becomes ``PARTIAL``, one with a joint whose views are nearly
    parallel ``ILL_CONDITIONED`` (see ``Result.joint_status``).

    Returns the :class:`Result`; with ``with_notices``, ``(result, notices)``: the warnings
    about its frames, for the caller to merge and emit (see :mod:`st_opt._warnings`).
    Without it, the notices (the solver's and these) are emitted here.
    """
    F = problem.n_frames
    joints = np.array(out.joints, dtype=float)
    status = Status.array(out.status)
    if status.shape != (F,):
        raise SolverError(f"method {name!r}: returned {status.shape[0]} statuses for {F} frames")
    counts = problem.view_counts()
    determined = counts >= 2
    ill = determined & (problem.joint_conditioning() < problem.ILL_CONDITIONED)
    joint_status = np.where(ill, JointStatus.ILL_CONDITIONED.value, np.where(
        determined, JointStatus.OBSERVED.value,
        np.where(counts == 1, JointStatus.ONE_VIEW.value, JointStatus.UNSEEN.value)))
    ok = np.array([s.ok for s in status], dtype=bool)
    degenerate = ~determined.any(axis=1)
    broken = ~np.all(np.isfinite(joints) | ~determined[..., None], axis=(1, 2)) & ~degenerate
    status[degenerate] = Status.DEGENERATE
    status[broken & ok] = Status.NUMERICAL_ERROR
    joints[degenerate | broken] = np.nan
    partial = ~determined.all(axis=1) & ~degenerate & ~broken & ok
    status[partial] = Status.PARTIAL
    ill_frames = ill.any(axis=1) & ~degenerate & ~broken & ok
    status[ill_frames] = Status.ILL_CONDITIONED
    notices = []
    if degenerate.any():
        notices.append(Notice(f"method {name!r}: {{count}} frame(s) have no joint seen by two views (frames "
                              f"{{frames}}); they are NaN and flagged 'degenerate'", np.flatnonzero(degenerate)))
    if broken.any():
        notices.append(Notice(f"method {name!r}: {{count}} frame(s) have no usable solution (frames {{frames}}); "
                              f"they are NaN and flagged in Result.status", np.flatnonzero(broken)))
    names = problem.skeleton.names
    if ill_frames.any():
        rows = np.flatnonzero(ill_frames)
        notices.append(Notice(f"method {name!r}: {{count}} frame(s) have joints whose views are nearly parallel "
                              f"(first: joint {{first}}, frame {{first_frame}}; frames {{frames}}); they are flagged "
                              f"'ill_conditioned', see Result.joint_status", rows,
                              labels=[repr(names[int(np.argmax(ill[f]))]) for f in rows]))
    if partial.any():
        rows = np.flatnonzero(partial)
        notices.append(Notice(f"method {name!r}: {{count}} frame(s) have joints seen by fewer than two views "
                              f"(first: joint {{first}}, frame {{first_frame}}; frames {{frames}}); they are flagged "
                              f"'partial', see Result.joint_status", rows,
                              labels=[repr(names[int(np.argmax(~determined[f]))]) for f in rows]))
    with np.errstate(invalid="ignore"):
        objective, reproj = diagnostics.objective_and_reprojection(problem, joints)
        kkt = diagnostics.kkt(problem, joints, out.multipliers if out.kkt_multipliers else None,
                              shared=out.extras.get("shared_lengths"))
    lower = np.full(F, np.nan) if out.lower_bound is None else np.asarray(out.lower_bound, dtype=float)
    cert = np.zeros(F, dtype=bool) if out.certified is None else np.asarray(out.certified, dtype=bool)
    result = Result(joints=joints, objective=objective, reprojection_error=reproj, status=status, solver=name,
                    iterations=np.broadcast_to(np.asarray(out.iterations, dtype=int), (F,)).copy(),
                    solve_time=0.0, multipliers=out.multipliers, kkt=kkt, lower_bound=lower,
                    certified=cert, joint_status=joint_status, message=out.message, extras=dict(out.extras))
    if with_notices:
        return result, notices
    emit(list(out.notices) + notices, F)
    return result
