"""``check_solver``: does a solver fill the contract every st_opt solver shares?

Like scikit-learn's ``check_estimator``: small generated problems (a seeded virtual scene:
4 cameras on a circle, 6 px noise, true bone lengths), solved through the solvers-level path of
:func:`st_opt.solve` (:func:`st_opt.solve` on one thread; its warnings recorded, not shown), and one
assertion per clause of the contract. :func:`check_solver` raises ``AssertionError`` naming the
first clause that breaks.

Clauses, in the order they are checked
--------------------------------------
``fields``
    ``run`` returns a :class:`~st_opt.SolverOutput` whose every field is filled with the right
    shape and type, and the :class:`~st_opt.Result` (batched and single-frame) has every field with
    the right shape and dtype: joints finite on the well-posed problem, per-frame arrays of F values,
    integer iterations, boolean certificates, a positive solve time, multipliers of the stacked
    constraints.
``statuses``
    Every status is a member (or a name) of the shared vocabulary :class:`~st_opt.Status`, and a
    certified frame is ``optimal``.
``bounds``
    A finite ``lower_bound`` is a bound: at most the frame's objective (up to 1e-9 relative, plus the
    floor of a 1e-3 px error in every observation), and every certified frame has one.
``deterministic``
    A repeated solve returns bit-identical joints, statuses, iterations, multipliers and bounds.
``batched``
    Solving frames one by one gives the batch's answer: the same status, and joints within ``batch_tol``
    (default 1e-7) of the frame's length scale, 2.5e-5 mm for 250 mm bones. Measured differences: the
    batched linear algebra of dlt, ls, st, newton, lagrangian and sqp differs by rounding (<= 3e-13 mm);
    ``sdp``, an interior-point solve whose answer is accurate to ~1e-3 mm (against certified newton),
    gives answers that differ by up to 6e-7 mm with the frames solved before it in the same call; a
    frame mixed with another differs by millimetres.
``independent``
    A frame's answer does not depend on the other frames of the batch: the frames in reverse order,
    next to a frame with missing and under-observed joints and a frame of garbage (keypoints of order
    1e7 px, some NaN), give the same answers (same tolerance); the garbage frame gets a status (whatever
    it is) and a row of its own, never an exception.
``missing``
    In that frame, a joint seen by one view is flagged ``one_view``, a joint seen by none (a NaN
    keypoint and zero confidences) ``unseen``, and the frame is not reported ``solved``, ``optimal`` or
    ``uncertified`` (``partial``, or a failure status).
``refuses``
    A constraint, an objective or a problem without bone lengths that the solver does not support,
    and an unknown option, raise :class:`~st_opt.StOptError` before any work, naming the solvers
    that can (the valid options).
``kkt``
    For a solver that declares ``kkt_tolerance``: :func:`~st_opt.testing.assert_kkt` holds on every
    frame of the well-posed problem.
``usable``
    Every frame of the well-posed problem is reported usable.

Why a solver claiming success on a non-KKT point fails: the shared safety net of
:func:`st_opt.solve` catches such frames at run time and demotes them to ``inaccurate`` (so a user
never reads a wrong number as solved), but a solver whose declared tolerance does not hold on
small, well-posed problems breaks its promise: check_solver fails it under ``kkt``, with the
residuals, rather than accepting the demotion.
"""

from __future__ import annotations

import numbers
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from .._parallel import single_threaded_blas
from .._warnings import Notice
from ..exceptions import StOptError
from ..result import JointStatus, Result, SolverOutput, Status
from ..solvers import Solver, available_solvers, get_solver, register, solvers_supporting, unregister
from ..solvers.base import diagnose

__all__ = ["check_solver", "SolverCheck", "CLAUSES"]

CLAUSES = ("fields", "statuses", "bounds", "deterministic", "batched", "independent", "missing", "refuses", "kkt",
           "usable")
#: Batched vs frame-by-frame and other-frames tolerance, in units of the frame's length scale (see above).
BATCH_TOL = 1e-7
#: A lower bound may exceed the objective by this much, relative (rounding of two objective evaluations).
BOUND_RTOL = 1e-9
_UNKNOWN_OPTION = "check_solver_unknown_option"
#: The frame with missing observations: LWrist seen by camera 0 only, RWrist by no camera.
_ONE_VIEW, _UNSEEN = "LWrist", "RWrist"


class ContractError(AssertionError):
    """A clause of the solver contract is broken (an ``AssertionError``)."""


@dataclass
class SolverCheck:
    """What :func:`check_solver` ran: each clause and whether it passed or did not apply.

    Attributes
    ----------
    method : str
    options : dict
    clauses : dict
        Clause name -> ``"passed"`` or ``"not applicable: <why>"``.
    result : Result
        The batched result of the well-posed problem (for further checks of your own).
    problem : Problem
        That problem.
    """

    method: str
    options: dict
    clauses: dict = field(default_factory=dict)
    result: Result | None = None
    problem: object = None

    def __repr__(self) -> str:
        passed = sum(v == "passed" for v in self.clauses.values())
        return f"SolverCheck({self.method!r}: {passed} clauses passed, {len(self.clauses) - passed} not applicable)"


def _fail(method, clause, text):
    raise ContractError(f"check_solver({method!r}): clause {clause!r} broken: {text}")


@contextmanager
def _registered(name_or_class):
    """The registered name of ``name_or_class``; a class not yet registered under its name is registered for
    the duration (and whatever held the name before is put back)."""
    if isinstance(name_or_class, str):
        get_solver(name_or_class)                       # SolverNotFound lists the registered ones
        yield name_or_class.strip().lower()
        return
    if not (isinstance(name_or_class, type) and issubclass(name_or_class, Solver)):
        raise StOptError(f"name_or_class: expected a registered method name or a st_opt.Solver subclass, got "
                         f"{name_or_class!r}")
    key = str(name_or_class.name).strip().lower()
    previous = type(get_solver(key)) if key and key in available_solvers() else None
    if previous is name_or_class:
        yield key
        return
    register(name_or_class, replace=True)
    try:
        yield name_or_class.name
    finally:
        if previous is None:
            unregister(name_or_class.name)
        else:
            register(previous, replace=True)


def _scene_problems(solver, n_frames, seed):
    """The well-posed problem the solver supports (bone lengths fixed if it can use them, else none), and
    the problem of the ``independent``/``missing`` clauses: its frames reversed, then a frame with missing
    observations, then a frame of garbage (keypoints of order 1e7 px, some NaN)."""
    from .. import synthetic
    from ..formulations.problem import Problem
    scene = synthetic.scene(4, "round", 6.0, n_frames, seed=seed)
    skel = scene.skeleton
    candidates = [scene.bone_lengths, None]
    for lengths in candidates:
        problem = Problem(skel, scene.projections, scene.keypoints, bone_lengths=lengths)
        try:
            solver.check(problem)
        except StOptError:
            continue
        x = np.concatenate([scene.keypoints[::-1], scene.keypoints[:2]]).copy()
        w = np.ones(x.shape[:-1])
        one, unseen = skel.joint_index(_ONE_VIEW), skel.joint_index(_UNSEEN)
        w[-2, 1:, one] = 0.0                          # one view left
        w[-2, :, unseen] = 0.0                        # no view left ...
        x[-2, 1, unseen] = np.nan                     # ... and a NaN keypoint
        x[-1] = 1e7 * np.random.default_rng(seed).normal(size=x[-1].shape)      # garbage: far off every image,
        x[-1, 0, :4] = np.nan                                                   # partly missing
        L = None if lengths is None else np.concatenate([lengths[::-1], lengths[:2]])
        mixed = Problem(skel, scene.projections, x, w, bone_lengths=L)
        return problem, mixed
    return None, None


def check_solver(name_or_class, options: dict | None = None, *, n_frames: int = 3, seed: int = 0,
                 batch_tol: float = BATCH_TOL) -> SolverCheck:
    """Check that a solver fills the shared contract (see the module documentation for each clause).

    Parameters
    ----------
    name_or_class : str or Solver subclass
        A registered method, or a solver class (registered under its ``name`` for the duration of the check
        if it is not already).
    options : dict, optional
        Options to solve with (the keyword arguments of its ``run``).
    n_frames : int, default 3
        Frames of the well-posed problem (the check solves ``3 * n_frames + 4`` frames in all, plus those of
    the refusals when a solver does not refuse).
    seed : int, default 0
        Seed of the virtual scene.
    batch_tol : float, default 1e-7
        Clauses ``batched`` and ``independent``: the largest joint difference, in units of the frame's
        length scale (median bone length), between a frame's answer in two batches.

    Returns
    -------
    SolverCheck
        The clauses run, and the batched result of the well-posed problem.

    Raises
    ------
    AssertionError
        Naming the first broken clause and what was found.
    """
    options = dict(options or {})
    if isinstance(n_frames, bool) or not isinstance(n_frames, numbers.Integral) or n_frames < 2:
        raise StOptError(f"n_frames: expected an integer >= 2, got {n_frames!r}")
    if isinstance(batch_tol, bool) or not isinstance(batch_tol, numbers.Real) or not batch_tol >= 0:
        raise StOptError(f"batch_tol: expected a non-negative number, got {batch_tol!r}")
    with _registered(name_or_class) as method:
        return _check(method, options, int(n_frames), int(seed), float(batch_tol))


def _solve(problem, method, options, notices, threads=1):
    """``st_opt.solve`` on one thread (one block: the raw run and the solve see the same arithmetic), its
    warnings recorded in ``notices`` rather than shown (the frame with missing joints warns by design)."""
    from ..drivers import solve
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = solve(problem, method, threads=threads, **options)
    notices.extend(str(w.message) for w in caught)
    return out


def _check(method, options, n_frames, seed, batch_tol):
    solver = get_solver(method)
    report = SolverCheck(method, options)
    problem, mixed = _scene_problems(solver, n_frames, seed)
    if problem is None:
        _fail(method, "fields", "the solver accepts neither generated problem (Eq. 4 with fixed bone lengths, Eq. 4 "
                                "without constraints), so the contract cannot be checked")
    report.problem = problem
    notices = []
    opts = solver.options(options)

    # fields (raw output, then the Result) and statuses
    with single_threaded_blas():
        try:
            raw = solver.run(problem, **opts)
        except Exception as exc:  # noqa: BLE001 - a crash on a well-posed problem breaks the contract
            _fail(method, "fields", f"run() raised {type(exc).__name__}: {exc}")
    m = sum(c.size() for c in problem.constraints)
    _check_output(method, raw, problem, m)
    first = _diagnosed(method, problem, solver, raw)
    try:
        res = _solve(problem, method, options, notices)
    except Exception as exc:  # noqa: BLE001
        _fail(method, "fields", f"solving {problem!r} raised {type(exc).__name__}: {exc}")
    _check_result(method, res, problem, m)
    report.clauses["fields"] = "passed"
    _check_statuses(method, res)
    report.clauses["statuses"] = "passed"
    _check_bounds(method, res, problem)
    report.clauses["bounds"] = "passed"

    # deterministic: the raw run (diagnosed the same way) against the solve
    for name in ("joints", "status", "iterations", "multipliers", "lower_bound", "certified"):
        a, b = getattr(first, name), getattr(res, name)
        same = (a is None and b is None) or (a is not None and b is not None and np.shape(a) == np.shape(b) and
                                             _identical(a, b))
        if not same:
            _fail(method, "deterministic", f"two solves of the same problem returned different {name}")
    report.clauses["deterministic"] = "passed"

    # batched against frame-by-frame
    ell = _length_scale(problem)
    for f in sorted({0, n_frames - 1}):
        try:
            single = _solve(problem.frame(f), method, options, notices)
        except Exception as exc:  # noqa: BLE001
            _fail(method, "batched", f"solving frame {f} alone raised {type(exc).__name__}: {exc}")
        _check_single(method, single, problem)
        _same_frame(method, "batched", f"frame {f} solved alone", single.joints, Status(single.status),
                    res.joints[f], res.status[f], ell[f], batch_tol)
    report.clauses["batched"] = "passed"

    # independent of the other frames, and missing joints flagged
    try:
        other = _solve(mixed, method, options, notices)
    except Exception as exc:  # noqa: BLE001
        _fail(method, "independent", f"solving the frames reversed, next to a frame with missing joints and one "
                                     f"of garbage, raised "
                                     f"{type(exc).__name__}: {exc}")
    if np.shape(other.joints) != (mixed.n_frames, mixed.n_joints, 3) or np.shape(other.status) != (mixed.n_frames,):
        _fail(method, "independent", f"a batch of {mixed.n_frames} frames (one of garbage) returned joints of shape "
                                     f"{np.shape(other.joints)}: every frame must keep its row")
    for k in range(n_frames):
        f = n_frames - 1 - k
        _same_frame(method, "independent", f"frame {f} solved in another batch (the frames reversed, next to a "
                    f"frame with missing joints and one of garbage)", other.joints[k], other.status[k], res.joints[f],
                    res.status[f], ell[f], batch_tol)
    report.clauses["independent"] = "passed"
    _check_missing(method, other, mixed)
    report.clauses["missing"] = "passed"

    report.clauses["refuses"] = _check_refusals(method, solver, problem, options, notices)

    tol = type(solver).kkt_tolerance
    if tol is None:
        report.clauses["kkt"] = "not applicable: the solver declares no kkt_tolerance"
    else:
        from .assertions import assert_kkt
        try:
            assert_kkt(res)
        except AssertionError as exc:
            demoted = int(np.sum(res.status == Status.INACCURATE))
            note = (f" ({demoted} frame(s) demoted to 'inaccurate' by the shared safety net: the solver reported "
                    f"them solved)") if demoted else ""
            _fail(method, "kkt", f"the declared kkt_tolerance does not hold on a well-posed problem{note}:\n{exc}")
        report.clauses["kkt"] = "passed"
    bad = [f for f, s in enumerate(res.status) if not Status(s).ok]
    if bad:
        _fail(method, "usable", f"frames {bad} of a well-posed problem (4 cameras, 6 px, every joint seen) are "
                                f"reported {[str(res.status[f]) for f in bad]}")
    report.clauses["usable"] = "passed"
    report.result = res
    return report


def _diagnosed(method, problem, solver, raw):
    try:
        return diagnose(problem, solver, raw, with_notices=True)[0]
    except Exception as exc:  # noqa: BLE001
        _fail(method, "fields", f"the shared diagnostics cannot read the output of run(): {type(exc).__name__}: {exc}")


def _identical(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype == object or b.dtype == object:
        return [str(v) for v in a.ravel()] == [str(v) for v in b.ravel()]
    return bool(np.array_equal(a, b, equal_nan=np.issubdtype(a.dtype, np.inexact)))


def _length_scale(problem):
    from ..diagnostics import length_scale
    return length_scale(problem, problem.reduced.joint_minimisers)


def _same_frame(method, clause, what, joints, status, ref_joints, ref_status, ell, tol):
    d = float(np.max(np.linalg.norm(np.asarray(joints, dtype=float) - np.asarray(ref_joints, dtype=float), axis=-1)))
    if not d <= tol * ell:
        _fail(method, clause, f"{what} differs from the batch's answer by {d:.3g} (calibration units; tolerance "
                              f"{tol:g} of the length scale, {tol * ell:.3g})")
    if Status(status) is not Status(ref_status):
        _fail(method, clause, f"{what} has status {str(status)!r}, in the batch {str(ref_status)!r}")


def _shape(method, clause, name, value, shape, kind=None):
    if np.shape(value) != shape:
        _fail(method, clause, f"{name} has shape {np.shape(value)}, expected {shape}")
    if kind is not None:
        dtype = np.asarray(value).dtype
        if not np.issubdtype(dtype, kind):
            _fail(method, clause, f"{name} has dtype {dtype}, expected {np.dtype(kind).name if kind is not np.integer else 'an integer'}")


def _check_output(method, out, problem, m):
    """Clauses fields and statuses on the raw SolverOutput."""
    F, J = problem.n_frames, problem.n_joints
    where = "run() returned"
    if not isinstance(out, SolverOutput):
        _fail(method, "fields", f"{where} a {type(out).__name__}, expected a st_opt.SolverOutput")
    _shape(method, "fields", "SolverOutput.joints", out.joints, (F, J, 3))
    statuses = np.atleast_1d(np.asarray(out.status, dtype=object))
    if statuses.shape != (F,):
        _fail(method, "fields", f"SolverOutput.status has shape {statuses.shape}, expected ({F},): one status per frame")
    names = {s.value for s in Status}
    for f, s in enumerate(statuses):
        if not (isinstance(s, Status) or (isinstance(s, str) and s in names)):
            _fail(method, "statuses", f"frame {f} has status {s!r}, which is not in the shared vocabulary "
                                      f"{sorted(names)} (map the backend's codes onto st_opt.Status)")
    it = np.asarray(out.iterations)
    if it.shape not in ((), (F,)):
        _fail(method, "fields", f"SolverOutput.iterations has shape {it.shape}, expected ({F},) or a single number")
    if it.dtype == object or not np.all(np.isfinite(it.astype(float))) or np.any(it.astype(float) < 0) or \
            np.any(it.astype(float) != np.round(it.astype(float))):
        _fail(method, "fields", f"SolverOutput.iterations must be non-negative integers, got {it!r}")
    for name, shape in (("multipliers", (F, m)), ("lower_bound", (F,)), ("certified", (F,))):
        value = getattr(out, name)
        if value is not None:
            _shape(method, "fields", f"SolverOutput.{name}", value, shape)
    if out.certified is not None and np.asarray(out.certified).dtype != bool:
        _fail(method, "fields", f"SolverOutput.certified has dtype {np.asarray(out.certified).dtype}, expected bool")
    for name, kind in (("message", str), ("extras", dict), ("notices", list), ("kkt_multipliers", bool)):
        if not isinstance(getattr(out, name), kind):
            _fail(method, "fields", f"SolverOutput.{name} is a {type(getattr(out, name)).__name__}, expected "
                                    f"{kind.__name__}")
    if not all(isinstance(n, Notice) for n in out.notices):
        _fail(method, "fields", "SolverOutput.notices must hold st_opt._warnings.Notice objects (solvers never warn)")


def _check_result(method, res, problem, m):
    F, J = problem.n_frames, problem.n_joints
    if not isinstance(res, Result):
        _fail(method, "fields", f"solving returned a {type(res).__name__}, expected a st_opt.Result")
    if res.solver != method:
        _fail(method, "fields", f"Result.solver is {res.solver!r}, expected {method!r}")
    _shape(method, "fields", "Result.joints", res.joints, (F, J, 3), np.floating)
    if not np.all(np.isfinite(res.joints)):
        _fail(method, "fields", f"Result.joints has non-finite values on a well-posed problem (frames "
                                f"{np.flatnonzero(~np.isfinite(res.joints).all(axis=(1, 2))).tolist()})")
    for name, kind in (("objective", np.floating), ("reprojection_error", np.floating), ("lower_bound", np.floating),
                       ("iterations", np.integer), ("certified", np.bool_)):
        _shape(method, "fields", f"Result.{name}", getattr(res, name), (F,), kind)
    for name in ("objective", "reprojection_error"):
        v = getattr(res, name)
        if not (np.all(np.isfinite(v)) and np.all(v >= 0)):
            _fail(method, "fields", f"Result.{name} must be finite and >= 0 on a well-posed problem, got {v}")
    _shape(method, "fields", "Result.status", res.status, (F,))
    _shape(method, "fields", "Result.joint_status", res.joint_status, (F, J))
    if not np.all(res.joint_status == JointStatus.OBSERVED.value):
        _fail(method, "fields", "Result.joint_status must be 'observed' for every joint of the well-posed problem")
    if not (isinstance(res.solve_time, float) and np.isfinite(res.solve_time) and res.solve_time > 0):
        _fail(method, "fields", f"Result.solve_time must be a positive number of seconds, got {res.solve_time!r}")
    if res.multipliers is not None:
        _shape(method, "fields", "Result.multipliers", res.multipliers, (F, m))
    kkt = res.kkt
    for name in ("feasibility", "relative_feasibility", "stationarity", "min_eig"):
        _shape(method, "fields", f"Result.kkt.{name}", getattr(kkt, name), (F,))
    if not np.all(np.isfinite(kkt.stationarity)) or not np.all(np.isfinite(kkt.feasibility)):
        _fail(method, "fields", "Result.kkt.stationarity and feasibility must be finite on a well-posed problem")
    if m:
        _shape(method, "fields", "Result.kkt.multipliers", kkt.multipliers, (F, m))
    if kkt.multiplier_source not in ("solver", "least_squares", "none"):
        _fail(method, "fields", f"Result.kkt.multiplier_source is {kkt.multiplier_source!r}")
    if not isinstance(res.message, str) or not isinstance(res.extras, dict):
        _fail(method, "fields", "Result.message must be a str and Result.extras a dict")


def _check_single(method, single, problem):
    """The single-frame Result: the frame axis removed, scalars as Python numbers."""
    J = problem.n_joints
    _shape(method, "fields", "the single-frame Result.joints", single.joints, (J, 3))
    _shape(method, "fields", "the single-frame Result.joint_status", single.joint_status, (J,))
    for name in ("objective", "reprojection_error", "lower_bound"):
        if not isinstance(getattr(single, name), float):
            _fail(method, "fields", f"the single-frame Result.{name} is a {type(getattr(single, name)).__name__}, "
                                    f"expected float")
    if not isinstance(single.status, Status):
        _fail(method, "fields", f"the single-frame Result.status is a {type(single.status).__name__}, expected Status")
    if not isinstance(single.certified, bool) or not isinstance(single.iterations, int):
        _fail(method, "fields", "the single-frame Result.certified must be a bool and iterations an int")
    if not isinstance(single.kkt.feasibility, float) or not isinstance(single.kkt.stationarity, float):
        _fail(method, "fields", "the single-frame Result.kkt.feasibility and stationarity must be floats")


def _check_statuses(method, res):
    for f, s in enumerate(res.status):
        if not isinstance(s, Status):
            _fail(method, "statuses", f"Result.status[{f}] is {s!r}, not a st_opt.Status")
    cert = np.asarray(res.certified, dtype=bool)
    wrong = [f for f in np.flatnonzero(cert) if res.status[f] is not Status.OPTIMAL]
    if wrong:
        _fail(method, "statuses", f"frames {wrong} are certified but have status "
                                  f"{[str(res.status[f]) for f in wrong]}; a certified frame is 'optimal'")


def _check_bounds(method, res, problem):
    from .assertions import objective_floor
    lb, f = np.asarray(res.lower_bound, dtype=float), np.asarray(res.objective, dtype=float)
    slack = BOUND_RTOL * np.maximum(np.abs(f), objective_floor(problem))
    with np.errstate(invalid="ignore"):
        above = np.isfinite(lb) & ~(lb <= f + slack)
    if above.any():
        k = int(np.flatnonzero(above)[0])
        _fail(method, "bounds", f"frame {k}: lower_bound {lb[k]:.12g} exceeds the frame's objective {f[k]:.12g} "
                                f"(a lower bound on the optimum cannot)")
    missing = np.asarray(res.certified, dtype=bool) & ~np.isfinite(lb)
    if missing.any():
        _fail(method, "bounds", f"frames {np.flatnonzero(missing).tolist()} are certified without a finite "
                                f"lower_bound")


def _check_missing(method, res, problem):
    skel = problem.skeleton
    f = problem.n_frames - 2
    one, unseen = skel.joint_index(_ONE_VIEW), skel.joint_index(_UNSEEN)
    js = np.asarray(res.joint_status)[f]
    expected = {one: JointStatus.ONE_VIEW.value, unseen: JointStatus.UNSEEN.value}
    for j, want in expected.items():
        if js[j] != want:
            _fail(method, "missing", f"joint {skel.names[j]!r} (seen by {problem.view_counts()[f, j]} view(s)) is "
                                     f"flagged {js[j]!r}, expected {want!r}")
    status = Status(res.status[f])
    if status in (Status.SOLVED, Status.OPTIMAL, Status.UNCERTIFIED):
        _fail(method, "missing", f"a frame with a joint seen by one view and one seen by none is reported "
                                 f"{str(status)!r}; expected 'partial' (or a failure status)")
    if status.ok:
        observed = problem.view_counts()[f] >= 2
        if not np.all(np.isfinite(res.joints[f][observed])):
            _fail(method, "missing", "the observed joints of the frame with missing joints are not finite")


def _check_refusals(method, solver, problem, options, notices):
    """An unsupported constraint, objective, missing lengths and an unknown option raise StOptError naming
    the way out, before any work."""
    from ..constraints import Expression
    from ..formulations.objectives import Algebraic, Reprojection
    from ..formulations.problem import Problem
    cls = type(solver)
    skel = problem.skeleton
    lengths = problem.bone_lengths
    trials = []
    if not cls.ignores_constraints:
        if not issubclass(Expression, cls.supported_constraints):
            c = Expression(lambda X: X[skel.root, 1], name="check_solver's constraint")
            trials.append(("an unsupported constraint (an Expression)",
                           Problem(skel, problem.projections, problem.keypoints, bone_lengths=lengths, constraints=[c]),
                           {}, solvers_supporting((type(c),) + tuple(type(x) for x in problem.constraints),
                                                  (Algebraic,), lengths is not None)))
        if not issubclass(Reprojection, cls.supported_objectives):
            trials.append(("an unsupported objective (Reprojection)",
                           Problem(skel, problem.projections, problem.keypoints, bone_lengths=lengths,
                                   objective="reprojection"), {},
                           solvers_supporting(tuple(type(x) for x in problem.constraints), (Reprojection,),
                                              lengths is not None)))
    if cls.requires_bone_lengths:
        trials.append(("a problem without bone lengths", Problem(skel, problem.projections, problem.keypoints), {},
                       solvers_supporting((), (Algebraic,), False)))
    trials.append(("an unknown option", problem, {_UNKNOWN_OPTION: 1}, sorted(cls.option_defaults())))
    for what, p, extra, names in trials:
        try:
            _solve(p, method, {**options, **extra}, notices)
        except StOptError as exc:
            text = str(exc)
            absent = [n for n in names if repr(n) not in text and n not in text]
            if absent:
                _fail(method, "refuses", f"refusing {what}, the message does not name {absent}: {text}")
            continue
        except Exception as exc:  # noqa: BLE001
            _fail(method, "refuses", f"{what} raised {type(exc).__name__} ({exc}), expected a st_opt.StOptError "
                                     f"naming {names}")
        _fail(method, "refuses", f"{what} was accepted, expected a st_opt.StOptError naming {names}")
    return "passed"
