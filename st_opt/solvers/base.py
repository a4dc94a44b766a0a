"""The solver interface, the registry, and the solving of one problem's frames by one solver.

A solver is a :class:`Solver` subclass registered under a lower-case name
(:func:`register`). It declares what it can do (constraint classes, objective terms,
whether it needs fixed lengths, whether frames may be solved in independent blocks),
the accuracy it promises (``kkt_tolerance``), and its options, as the keyword
arguments of :meth:`Solver.run` with their defaults. :func:`run` solves a problem's
frames with one solver and wraps the raw :class:`~st_opt.result.SolverOutput` with the
shared diagnostics (:func:`diagnose`), the same way for every solver, built-in or not.
:func:`st_opt.solve` (in :mod:`st_opt.drivers`) is the public entry point above it.
"""

from __future__ import annotations

import inspect
import numbers
import time
from typing import Any, ClassVar

import numpy as np

from .. import diagnostics
from .._parallel import check_threads, frame_blocks, single_threaded_blas, thread_map
from .._warnings import Notice, emit
from ..exceptions import ProblemError, SolverError, SolverNotFound, StOptError, UnsupportedError
from ..formulations.objectives import Algebraic
from ..result import JointStatus, Result, SolverOutput, Status

__all__ = ["Solver", "SolverOutput", "register", "unregister", "get_solver", "available_solvers", "run", "run_checked",
           "diagnose", "solvers_supporting"]

_REGISTRY: dict[str, type["Solver"]] = {}
_DEFAULTS: dict = {}


class _Defaults:
    """``Solver.defaults``: the options and their defaults, read from the signature of ``run``."""

    def __get__(self, obj, cls):
        return cls.option_defaults()


class Solver:
    """Base class of every solver.

    A subclass sets its ``name`` and capabilities and implements :meth:`run`, which takes a
    batched :class:`~st_opt.Problem` and its options as keyword arguments (each with a default:
    that signature *is* the solver's option list) and returns a
    :class:`~st_opt.result.SolverOutput`. Capabilities are checked before any work starts;
    diagnostics are never a solver's business (:func:`diagnose` computes them).

    Attributes
    ----------
    name : str
        The method name (normalised to lower case by :func:`register`).
    supported_constraints : tuple of classes
        Constraint classes this solver can enforce.
    supported_objectives : tuple of classes
        Objective terms it can minimise (soft terms included); default: the algebraic one only.
    ignores_constraints : bool
        True for the unconstrained baselines, which ignore every constraint and objective term by
        design.
    requires_bone_lengths : bool
        Whether the solver needs ``bone_lengths``.
    parallel_frames : bool
        Whether blocks of frames may be solved independently on several threads.
    frame_independent_options : dict
        Options under which every frame's numbers are independent of the other frames of its call, to
        the last bit (so of chunk sizes and splits), for a solver whose defaults trade that for speed
        (``ipopt``: ``{"frames_per_nlp": 1}``). Empty (the default): the defaults already are.
    kkt_tolerance : dict or None
        ``{"stationarity": s, "feasibility": f}``: the relative KKT residuals the solver promises
        for every frame it reports usable (see :mod:`st_opt.diagnostics`). A frame measured beyond
        them is demoted to ``inaccurate``. None for methods that are not KKT solvers.
    """

    name: ClassVar[str] = ""
    supported_constraints: ClassVar[tuple[type, ...]] = ()
    supported_objectives: ClassVar[tuple[type, ...]] = (Algebraic,)
    ignores_constraints: ClassVar[bool] = False
    requires_bone_lengths: ClassVar[bool] = False
    parallel_frames: ClassVar[bool] = False
    frame_independent_options: ClassVar[dict] = {}
    kkt_tolerance: ClassVar[dict | None] = None
    defaults = _Defaults()

    @classmethod
    def option_defaults(cls) -> dict[str, Any]:
        """The options of :meth:`run` (keyword parameters after ``problem``) and their defaults."""
        key = (cls, cls.run)
        defaults = _DEFAULTS.get(key)
        if defaults is None:                    # read once per class (and per redefinition of run)
            params = list(inspect.signature(cls.run).parameters.values())[2:]
            defaults = _DEFAULTS[key] = {p.name: p.default for p in params if p.default is not p.empty
                                         and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        return dict(defaults)

    def check(self, problem) -> None:
        """Refuse a problem this solver cannot handle, naming the solvers that can."""
        with_lengths = problem.bone_lengths is not None
        constraints = tuple(dict.fromkeys(type(c) for c in problem.constraints))
        objectives = tuple(dict.fromkeys(type(t) for t in problem.objective_terms))
        if self.requires_bone_lengths and not with_lengths:
            raise UnsupportedError(
                f"method {self.name!r}: needs fixed bone lengths (pass bone_lengths=); without them use one of "
                f"{solvers_supporting(constraints, objectives, with_lengths=False)}")
        if self.ignores_constraints:
            return
        for c in problem.constraints:
            if not isinstance(c, self.supported_constraints):
                raise UnsupportedError(
                    f"method {self.name!r}: does not support the constraint {c!r}; use one of "
                    f"{solvers_supporting(constraints, objectives, with_lengths)}")
        for t in problem.objective_terms:
            if not isinstance(t, self.supported_objectives):
                raise UnsupportedError(
                    f"method {self.name!r}: does not support the objective term {t!r}; use one of "
                    f"{solvers_supporting(constraints, objectives, with_lengths)}")

    def options(self, given: dict[str, Any]) -> dict[str, Any]:
        """Merge the given options with the defaults, refusing unknown names."""
        defaults = self.option_defaults()
        unknown = sorted(set(given) - set(defaults))
        if unknown:
            raise UnsupportedError(
                f"method {self.name!r}: unknown option(s) {unknown}; expected some of {sorted(defaults)}")
        opts = dict(defaults)
        opts.update(given)
        return opts

    def run(self, problem, **options) -> SolverOutput:  # pragma: no cover - interface
        raise NotImplementedError

    def frame_step(self, problem, options: dict[str, Any]):
        """A compiled one-frame form of :meth:`run`, for the one-frame path of :func:`st_opt.solve` and
        :class:`st_opt.FrameSolver` (``st_opt.drivers._one_frame``); None (this default) when the solver
        has none: every frame then takes the general path (:meth:`run`, :func:`diagnose`).

        Parameters
        ----------
        problem : Problem
            A single-frame problem of the fixed data (cameras, bone lengths, constraints) that
            :meth:`check` accepted; its keypoints are not read (a FrameSolver's are placeholders).
        options : dict
            The merged options (:meth:`options`). Bad values raise here, as :meth:`run` would.

        Returns
        -------
        callable or None
            ``step(keypoints, confidences)`` for C-contiguous float64 arrays of shape (1, C, J, 2) and
            (1, C, J) of a frame in which two views observe every joint and no joint is ill-conditioned
            (``Problem.joint_conditioning``). It returns the :class:`SolverOutput` that :meth:`run` gives
            for that frame's problem, to the last bit, or None where :meth:`run` would do more than it does
            for such a frame (a fallback, a flag, a notice): the frame then goes through ``solve``.
        """
        return None


def _check_tolerance(cls):
    tol = cls.kkt_tolerance
    if tol is None:
        return
    if not isinstance(tol, dict) or set(tol) != {"stationarity", "feasibility"}:
        raise StOptError(f"register: {cls.__name__}.kkt_tolerance: expected None or a dict with the keys "
                         f"'stationarity' and 'feasibility', got {tol!r}")
    for k, v in tol.items():
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not 0 < v < np.inf:
            raise StOptError(f"register: {cls.__name__}.kkt_tolerance[{k!r}]: expected a positive number, got {v!r}")


def register(cls: type[Solver] | None = None, *, replace: bool = False):
    """Add a solver class to the registry under ``cls.name`` (lower-cased).

    Use as a decorator, ``@register`` or ``@register(replace=True)``. A name already taken by
    another class raises :class:`~st_opt.StOptError` unless ``replace=True``.
    """
    def add(c):
        if not (isinstance(c, type) and issubclass(c, Solver)):
            raise StOptError(f"register: expected a subclass of st_opt.Solver, got {c!r}")
        if not isinstance(c.name, str) or not c.name.strip():
            raise StOptError(f"register: {c.__name__}.name: expected a non-empty method name, got {c.name!r}")
        _check_tolerance(c)
        key = c.name.strip().lower()
        taken = _REGISTRY.get(key)
        if taken is not None and taken is not c and not replace:
            raise StOptError(f"register: the method name {key!r} is taken by {taken.__module__}.{taken.__qualname__}; "
                             f"pass replace=True to replace it")
        c.name = key
        _REGISTRY[key] = c
        return c
    return add(cls) if cls is not None else add


def unregister(name: str) -> None:
    """Remove the method ``name`` from the registry (for example a solver registered in a notebook)."""
    key = str(name).strip().lower()
    if key not in _REGISTRY:
        raise SolverNotFound(f"unregister: unknown method {name!r}; expected one of {available_solvers()}")
    del _REGISTRY[key]


def available_solvers() -> list[str]:
    """Names of the registered methods."""
    return sorted(_REGISTRY)


def get_solver(method: str) -> Solver:
    """An instance of the solver registered as ``method`` (case-insensitive)."""
    key = str(method).strip().lower()
    if key not in _REGISTRY:
        raise SolverNotFound(f"method: unknown method {method!r}; expected one of {available_solvers()}")
    return _REGISTRY[key]()


def solvers_supporting(constraints=(), objectives=(), with_lengths: bool = False) -> list[str]:
    """Methods able to handle every constraint class in ``constraints`` and every objective term class in
    ``objectives`` (and, unless ``with_lengths``, a problem without fixed bone lengths)."""
    out = []
    for name, cls in sorted(_REGISTRY.items()):
        if cls.requires_bone_lengths and not with_lengths:
            continue
        if cls.ignores_constraints:
            if constraints or any(not issubclass(k, Algebraic) for k in objectives):
                continue
        elif not (all(issubclass(k, cls.supported_constraints) for k in constraints)
                  and all(issubclass(k, cls.supported_objectives) for k in objectives)):
            continue
        out.append(name)
    return out


def run(problem, method: str, threads: int | None = None, collect: list | None = None, **options) -> Result:
    """Solve the frames of ``problem`` with one solver and diagnose them (the batched form).

    The solvers-level step under :func:`st_opt.solve`: blocks of frames on threads (for
    solvers with ``parallel_frames``), BLAS on one thread meanwhile, the shared diagnostics,
    and the notices of every block merged and warned once on the calling thread (or, with
    ``collect``, a list, appended to it for the caller to emit).
    """
    from ..formulations.problem import Problem
    if not isinstance(problem, Problem):
        raise ProblemError(f"problem: expected a st_opt.Problem, got {type(problem).__name__}")
    solver = get_solver(method)
    solver.check(problem)
    return run_checked(problem, solver, solver.options(options), threads, collect)


def run_checked(problem, solver: Solver, opts: dict, threads: int | None = None, collect: list | None = None) -> Result:
    """:func:`run` for a problem ``solver`` has checked and options it has merged (``solver.options``)."""
    n_threads = check_threads(threads)
    blocks = frame_blocks(problem.n_frames, n_threads) if solver.parallel_frames else [slice(0, problem.n_frames)]
    parts = [problem] if len(blocks) == 1 else [problem.subset(b) for b in blocks]
    with single_threaded_blas():
        start = time.perf_counter()
        outs = thread_map(lambda p: solver.run(p, **opts), parts, n_threads)
        elapsed = time.perf_counter() - start
        diagnosed = thread_map(lambda po: diagnose(po[0], solver, po[1], with_notices=True),
                               list(zip(parts, outs)), n_threads)
    results = [r for r, _ in diagnosed]
    # Warnings are emitted here, on the caller's thread, once for the whole call (true totals).
    notices = []
    for block, out, (_, diag_notices) in zip(blocks, outs, diagnosed):
        notices += [n.shifted(block.start) for n in list(out.notices) + diag_notices]
    if collect is None:
        emit(notices, problem.n_frames)
    else:
        collect.extend(notices)
    res = results[0] if len(results) == 1 else Result.concatenate(results)
    res.solve_time = elapsed
    return res


def diagnose(problem, solver, out: SolverOutput, with_notices: bool = False):
    """Wrap a solver's raw output with the shared diagnostics (batched form).

    Frames are flagged here, the same way for every solver: a frame with no joint
    that two views observe is ``DEGENERATE`` (unless a temporal term of the objective
    bridges it from the other frames of the sequence: then it is ``PARTIAL``); a frame
    whose well-observed joints are not all finite is ``NUMERICAL_ERROR``; both become NaN. A usable frame with
    under-observed joints becomes ``PARTIAL``, one with a joint whose views are nearly
    parallel ``ILL_CONDITIONED`` (see ``Result.joint_status``). A joint that lies behind a
    camera observing it is ``behind_camera`` and its frame ``INACCURATE`` (``st_opt.solve``
    re-solves such frames without those views). A frame its solver reports usable whose
    measured KKT residuals exceed the solver's ``kkt_tolerance`` becomes ``INACCURATE``.

    Parameters
    ----------
    problem : Problem
    solver : Solver or str
        The solver (or its registered name) that produced ``out``.
    out : SolverOutput
    with_notices : bool
        Return ``(result, notices)``: the warnings about its frames, for the caller to merge
        and emit (see :mod:`st_opt._warnings`). Without it, the notices (the solver's and
        these) are emitted here.
    """
    solver = get_solver(solver) if isinstance(solver, str) else solver
    name = solver.name
    F = problem.n_frames
    joints = np.array(out.joints, dtype=float)
    if joints.shape != (F, problem.n_joints, 3):
        raise SolverError(f"method {name!r}: returned joints of shape {joints.shape}, expected "
                          f"{(F, problem.n_joints, 3)}")
    status = Status.array(out.status)
    if status.shape != (F,):
        raise SolverError(f"method {name!r}: returned {status.shape[0]} statuses for {F} frames")
    counts = problem.view_counts()
    determined = problem.determined_joints()
    ill = determined & (problem.joint_conditioning() < problem.ILL_CONDITIONED)
    ok = Status.usable(status)
    none = np.zeros(F, dtype=bool)
    common = problem.all_determined and not ill.any()   # every joint observed, by good views
    if common:
        joint_status = np.full(determined.shape, JointStatus.OBSERVED.value, dtype="<U15")
        degenerate = bridged = partial = ill_frames = none
        broken = ~np.isfinite(joints).all(axis=(1, 2))
        if broken.any():
            status[broken & ok] = Status.NUMERICAL_ERROR
            joints[broken] = np.nan
    else:
        joint_status = np.where(ill, JointStatus.ILL_CONDITIONED.value, np.where(
            determined, JointStatus.OBSERVED.value,
            np.where(counts == 1, JointStatus.ONE_VIEW.value, JointStatus.UNSEEN.value))).astype("<U15")
        degenerate = ~determined.any(axis=1)
        bridged = degenerate & _bridged(problem, determined)
        degenerate &= ~bridged
        broken = ~np.all(np.isfinite(joints) | ~determined[..., None], axis=(1, 2)) & ~degenerate
        broken |= bridged & ~np.all(np.isfinite(joints), axis=(1, 2))
        status[degenerate] = Status.DEGENERATE
        status[broken & ok] = Status.NUMERICAL_ERROR
        joints[degenerate | broken] = np.nan
        partial = ~determined.all(axis=1) & ~degenerate & ~broken & ok
        status[partial] = Status.PARTIAL
        ill_frames = ill.any(axis=1) & ~degenerate & ~broken & ok
        status[ill_frames] = Status.ILL_CONDITIONED
    behind = diagnostics.behind_cameras(problem, joints).any(axis=1)                # (F, J)
    behind_frames = none
    if behind.any():
        joint_status = np.where(behind, JointStatus.BEHIND_CAMERA.value, joint_status)
        behind_frames = behind.any(axis=1) & (Status.usable(status) | Status.equal(status, Status.ILL_CONDITIONED))
        status[behind_frames] = Status.INACCURATE

    notices = []
    names = problem.skeleton.names
    if not common:
        if (bridged & ~broken).any():
            notices.append(Notice(f"method {name!r}: {{count}} frame(s) have no joint seen by two views (frames "
                                  f"{{frames}}); the temporal term bridges them from the neighbouring frames, and they "
                                  f"are flagged 'partial'", np.flatnonzero(bridged & ~broken)))
        if degenerate.any():
            notices.append(Notice(f"method {name!r}: {{count}} frame(s) have no joint seen by two views (frames "
                                  f"{{frames}}); they are NaN and flagged 'degenerate'", np.flatnonzero(degenerate)))
    if broken.any():
        notices.append(Notice(f"method {name!r}: {{count}} frame(s) have no usable solution (frames {{frames}}); "
                              f"they are NaN and flagged in Result.status", np.flatnonzero(broken)))
    flagged = [] if common else [
        (ill_frames, ill, "have joints whose views are nearly parallel", "ill_conditioned"),
        (partial & ~bridged, ~determined, "have joints seen by fewer than two views", "partial")]
    flagged.append((behind_frames, behind, "place a joint behind a camera that observes it", "inaccurate"))
    for frames, joints_flagged, what, flag in flagged:
        if frames.any():
            rows = np.flatnonzero(frames)
            notices.append(Notice(f"method {name!r}: {{count}} frame(s) {what} (first: joint {{first}}, frame "
                                  f"{{first_frame}}; frames {{frames}}); they are flagged '{flag}', see "
                                  f"Result.joint_status", rows,
                                  labels=[repr(names[int(np.argmax(joints_flagged[f]))]) for f in rows]))

    with np.errstate(invalid="ignore"):
        objective, reproj = diagnostics.objective_and_reprojection(problem, joints)
        kkt = diagnostics.kkt(problem, joints, out.multipliers if out.kkt_multipliers else None,
                              shared=out.extras.get("shared_lengths"))
    inaccurate = beyond_tolerance(solver, kkt, status)
    if inaccurate.any():
        tol = solver.kkt_tolerance
        status[inaccurate] = Status.INACCURATE
        notices.append(Notice(f"method {name!r}: {{count}} of {{total}} frame(s) reported usable have KKT residuals "
                              f"beyond the method's declared tolerance (stationarity {tol['stationarity']:g}, "
                              f"relative feasibility {tol['feasibility']:g}; frames {{frames}}); they are flagged "
                              f"'inaccurate'", np.flatnonzero(inaccurate)))
    result = assemble_result(lambda: problem, solver, out, joints, status, joint_status, objective, reproj, kkt)
    if with_notices:
        return result, notices
    emit(list(out.notices) + notices, F)
    return result


def assemble_result(problem, solver, out: SolverOutput, joints, status, joint_status, objective, reprojection,
                    kkt) -> Result:
    """The :class:`Result` of diagnosed frames (:func:`diagnose`): the solver's bound with its gap, and its
    certificate, which frames the diagnostics demoted lose. ``problem`` is a callable that returns the
    problem (called only for a gap)."""
    F = len(joints)
    if out.lower_bound is None:                          # no bound: no gap (NaN)
        lower, gap = np.full(F, np.nan), np.full(F, np.nan)
    else:
        lower = np.asarray(out.lower_bound, dtype=float)
        gap = diagnostics.optimality_gap(problem(), objective, lower, joints)
    if out.certified is None:
        cert = np.zeros(F, dtype=bool)
    else:
        cert = np.asarray(out.certified, dtype=bool).copy()
        cert &= Status.usable(status) | Status.equal(status, Status.ILL_CONDITIONED)      # demoted frames lose it
    return Result(joints=joints, objective=objective, reprojection_error=reprojection, status=status,
                  solver=solver.name, iterations=_per_frame(out.iterations, F, int), solve_time=0.0,
                  multipliers=out.multipliers, kkt=kkt, lower_bound=lower, certified=cert, joint_status=joint_status,
                  message=out.message, extras=dict(out.extras), optimality_gap=gap)


def _per_frame(values, F, dtype) -> np.ndarray:
    """``values`` (one per frame, or one for all) as a new array of shape (F,)."""
    arr = np.asarray(values, dtype=dtype)
    return arr.copy() if arr.shape == (F,) else np.broadcast_to(arr, (F,)).copy()


def _bridged(problem, determined) -> np.ndarray:
    """Frames (F,) that a temporal term of the objective (a window of several frames) ties to the others,
    in a sequence where some frame has a joint seen by two views: their joints are determined by the term."""
    F = problem.n_frames
    out = np.zeros(F, dtype=bool)
    if not determined.any():
        return out
    for t in problem.objective_terms:
        if t.window > 1:
            for a in range(t.window):
                out[t.window_starts() + a] = True
    return out


def beyond_tolerance(solver, kkt, status) -> np.ndarray:
    """Frames reported usable whose measured residuals exceed the solver's declared ``kkt_tolerance``."""
    F = len(status)
    tol = solver.kkt_tolerance
    if tol is None:
        return np.zeros(F, dtype=bool)
    usable = Status.usable(status)
    if not usable.any():
        return np.zeros(F, dtype=bool)
    with np.errstate(invalid="ignore"):
        stat = np.asarray(kkt.stationarity, dtype=float)
        feas = np.asarray(kkt.relative_feasibility, dtype=float)
        bad = ~(stat <= tol["stationarity"]) | ~(feas <= tol["feasibility"])     # NaN counts as beyond
    return usable & bad
