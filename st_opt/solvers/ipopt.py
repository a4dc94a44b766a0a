r"""``ipopt``: an exact local solution with IPOPT through CasADi, for any objective and constraints.

The NLP is stated in joint coordinates for one frame, built from the problem's terms:

.. math::

    \min_X \; \sum_t f_t(X) \quad \text{s.t.} \quad \ell_c \le c(X) \le u_c \;\; \text{for every constraint } c,

with every objective term :math:`f_t` (the problem's objective, Eq. 4 by default, and its
soft terms) and every constraint contributing the CasADi expression it is defined by
(:mod:`st_opt.formulations.terms`): nothing here knows a class. Variables are joint
offsets from the warm start in units of a length scale, the objective is divided by a
curvature scale and each constraint row by a row scale (:mod:`st_opt.solvers._shared`),
so IPOPT works on O(1) numbers.

Frames are independent NLPs, solved one after the other with the same compiled solver,
unless a term has variables shared by all frames (``SharedLengths``): then the whole
sequence is one NLP, built with CasADi's ``map`` from the per-frame functions, so its
Hessian stays block-sparse (one block per frame plus the shared variables).

The symbolic NLP is built once per structure, keyed on the structural keys of its terms
(their expression graphs and parameter shapes), the tolerances and (for a sequence) the
frame count; every datum (the warm start, scales, the terms' data) is a *parameter*, so
compiled solvers are reused for every frame and call. Each frame is warm-started from
``st`` where lengths are known.
"""

from __future__ import annotations

import threading

import numpy as np

from .._warnings import Notice
from ..exceptions import ProblemError, SolverError
from ..formulations.constraints import Constraint
from ..formulations.terms import ObjectiveTerm
from ..result import SolverOutput, Status
from ._shared import length_scales, objective_scales, row_scales, warm_start_point
from .base import Solver, register

__all__ = ["IpoptSolver", "STATUS_MAP"]

#: IPOPT's return statuses (``solver.stats()["return_status"]``) on the shared vocabulary.
STATUS_MAP = {
    "Solve_Succeeded": Status.SOLVED,                      # converged to tol
    "Solved_To_Acceptable_Level": Status.SOLVED,           # converged to acceptable_tol (noted in extras)
    "Feasible_Point_Found": Status.SOLVED,
    "Maximum_Iterations_Exceeded": Status.MAX_ITERATIONS,
    "Maximum_CpuTime_Exceeded": Status.MAX_ITERATIONS,
    "Maximum_WallTime_Exceeded": Status.MAX_ITERATIONS,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Restoration_Failed": Status.NUMERICAL_ERROR,
    "Error_In_Step_Computation": Status.NUMERICAL_ERROR,
    "Invalid_Number_Detected": Status.NUMERICAL_ERROR,
    "Search_Direction_Becomes_Too_Small": Status.NUMERICAL_ERROR,
    "Diverging_Iterates": Status.NUMERICAL_ERROR,
    "Not_Enough_Degrees_Of_Freedom": Status.DEGENERATE,
}

_CACHE: dict = {}
_CACHE_LOCK = threading.Lock()


@register
class IpoptSolver(Solver):
    """``ipopt``: IPOPT on the constrained problem, warm-started from ``st``.

    Supports every constraint and every objective term, single-frame and multi-frame.

    Options
    -------
    tol : float, default 1e-11
        IPOPT's convergence tolerance on the scaled NLP.
    max_iterations : int, default 200
    warm_start : {"st", "ls"}, default "st"
        ``st`` needs fixed lengths; without them (or with ``SharedLengths``, which uses the
        per-bone median of the ``ls`` lengths as ST's lengths) ``ls`` is used.
    """

    name = "ipopt"
    supported_constraints = (Constraint,)
    supported_objectives = (ObjectiveTerm,)
    kkt_tolerance = {"stationarity": 1e-6, "feasibility": 1e-6}

    def run(self, problem, tol=1e-11, max_iterations=200, warm_start="st") -> SolverOutput:
        if warm_start not in ("st", "ls"):
            raise ProblemError(f"warm_start: expected 'st' or 'ls', got {warm_start!r}")
        if isinstance(tol, bool) or not (isinstance(tol, (int, float)) and 0 < tol < 1):
            raise ProblemError(f"tol: expected a number in (0, 1), got {tol!r}")
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
            raise ProblemError(f"max_iterations: expected a positive integer, got {max_iterations!r}")
        nlp = compiled_nlp(problem, float(tol), int(max_iterations))
        start, shared0 = warm_start_point(problem, warm_start)
        return nlp.solve(problem, start, shared0)


def compiled_nlp(problem, tol: float, max_iterations: int):
    """The cached compiled NLP for the structure of ``problem``."""
    sequence = any(t.shared_size() for t in problem.terms)
    key = (problem.n_joints, tuple(t.key() for t in problem.objective_terms),
           tuple(c.key() for c in problem.constraints), tol, max_iterations, problem.n_frames if sequence else None)
    with _CACHE_LOCK:
        nlp = _CACHE.get(key)
        if nlp is None:
            nlp = _CACHE[key] = (_SequenceNLP if sequence else _FrameNLP)(problem, tol, max_iterations)
    return nlp


class _FrameFunctions:
    """The CasADi functions of one frame, symbolic in everything that is data.

    Parameters, in order: the start (3J), the length scale, the objective scale, then per
    objective term its per-frame and shared data, then per constraint its per-frame data,
    shared data and row scales.
    """

    def __init__(self, problem):
        import casadi as ca
        J = problem.n_joints
        x = ca.SX.sym("x", 3 * J)                     # joint offsets / length scale
        origin = ca.SX.sym("origin", 3 * J)           # the start (calibration units), joint-major
        ell = ca.SX.sym("ell")
        fscale = ca.SX.sym("fscale")
        self.n_shared = sum(t.shared_size() for t in problem.terms)
        shared = ca.SX.sym("shared", self.n_shared)   # shared variables, physical units
        X = origin + ell * x
        params = [origin, ell, fscale]
        f = 0
        for t in problem.objective_terms:
            pf, ps = ca.SX.sym("pf", t.frame_parameters().shape[1]), ca.SX.sym("ps", t.shared_parameters().size)
            params += [pf, ps]
            f += t.compiled().symbolic(X, pf, ps, shared if t.shared_size() else ca.SX(0, 1))
        g_parts, self.sizes = [], []
        for c in problem.constraints:
            m = c.size()
            pf, ps = ca.SX.sym("pf", c.frame_parameters().shape[1]), ca.SX.sym("ps", c.shared_parameters().size)
            r = ca.SX.sym("r", m)
            params += [pf, ps, r]
            g_parts.append(r * c.compiled().symbolic(X, pf, ps, shared if c.shared_size() else ca.SX(0, 1)))
            self.sizes.append(m)
        g = ca.vertcat(*g_parts) if g_parts else ca.SX(0, 1)
        self.n_g = int(g.shape[0])
        self.p = ca.vertcat(*params)
        self.x, self.shared = x, shared
        self.f = ca.Function("frame_f", [x, self.p, shared], [f / fscale])
        self.g = ca.Function("frame_g", [x, self.p, shared], [g])

    @staticmethod
    def scales(problem, start, shared0):
        """Per frame: length scales (F,), objective scales (F,) and the constraints' row scales."""
        ell = length_scales(problem, start)
        return ell, objective_scales(problem, start, ell), row_scales(problem, start, shared0, ell)

    @staticmethod
    def parameters(problem, start, ell, fscale, rows):
        """The parameter vectors of every frame, shape (F, n_p)."""
        F = problem.n_frames
        parts = [start.reshape(F, -1), ell[:, None], fscale[:, None]]
        for t in problem.objective_terms:
            parts += [t.frame_parameters(), np.broadcast_to(t.shared_parameters(), (F, t.shared_parameters().size))]
        for c, r in zip(problem.constraints, rows):
            parts += [c.frame_parameters(), np.broadcast_to(c.shared_parameters(), (F, c.shared_parameters().size)), r]
        return np.concatenate([np.asarray(p, dtype=float) for p in parts], axis=1)

    @staticmethod
    def bounds(problem, rows):
        """Scaled bounds of the stacked constraints per frame, each (F, m): limits are data (the compiled NLP
        is shared by problems of the same structure)."""
        lo = [r * c.bounds()[0] for c, r in zip(problem.constraints, rows)]
        hi = [r * c.bounds()[1] for c, r in zip(problem.constraints, rows)]
        F = problem.n_frames
        return (np.concatenate(lo, axis=1), np.concatenate(hi, axis=1)) if lo else (np.zeros((F, 0)),) * 2

    @staticmethod
    def multipliers(scaled, fscale, rows):
        """Multipliers of the constraints' residual forms, (F, m) in constraint order (None without any)."""
        if not rows:
            return None
        return scaled * fscale[:, None] * np.concatenate(rows, axis=1)


def _ipopt_options(tol, max_iterations):
    return {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": tol,
            "ipopt.max_iter": max_iterations, "ipopt.acceptable_tol": max(tol * 1e3, 1e-9),
            # rows are first-order distances in length scales, about 3x looser than the relative squared
            # lengths |b|^2 / L^2 - 1 for bones: tol / 3 keeps feasibility to ~1e-9 mm on human data
            "ipopt.constr_viol_tol": tol / 3.0, "error_on_fail": False}


def _status(stats):
    native = stats.get("return_status", "unknown")
    return native, STATUS_MAP.get(native, Status.FAILED), int(stats.get("iter_count", 0))


class _FrameNLP:
    """Independent frames: one compiled per-frame NLP, called frame after frame."""

    def __init__(self, problem, tol, max_iterations):
        import casadi as ca
        self.fun = _FrameFunctions(problem)
        none = ca.DM.zeros(0, 1)
        nlp = {"x": self.fun.x, "p": self.fun.p, "f": self.fun.f(self.fun.x, self.fun.p, none),
               "g": self.fun.g(self.fun.x, self.fun.p, none)}
        self.solver = ca.nlpsol("st_opt_frame", "ipopt", nlp, _ipopt_options(tol, max_iterations))
        self._lock = threading.Lock()

    def solve(self, problem, start, shared0=None) -> SolverOutput:
        F, J = problem.n_frames, problem.n_joints
        ell, fscale, rows = self.fun.scales(problem, start, None)
        P = self.fun.parameters(problem, start, ell, fscale, rows)
        lbg, ubg = self.fun.bounds(problem, rows)
        joints = np.full((F, J, 3), np.nan)
        status = np.empty(F, dtype=object)
        iterations = np.zeros(F, dtype=int)
        scaled = np.full((F, self.fun.n_g), np.nan)
        native = np.empty(F, dtype=object)
        for f in range(F):
            with self._lock:                      # a CasADi function is not re-entrant across threads
                try:
                    sol = self.solver(x0=np.zeros(3 * J), p=P[f], lbg=lbg[f], ubg=ubg[f])
                    stats = self.solver.stats()
                except RuntimeError as exc:       # CasADi raises RuntimeError for evaluation failures
                    raise SolverError(f"ipopt: CasADi failed on frame {f}: {exc}") from None
            native[f], status[f], iterations[f] = _status(stats)
            joints[f] = start[f] + ell[f] * np.asarray(sol["x"]).reshape(J, 3)
            scaled[f] = np.asarray(sol["lam_g"]).ravel()
        return _output(self.fun, joints, status, iterations, scaled, fscale, rows, native, None)


class _SequenceNLP:
    """Frames coupled by shared variables: one NLP over the whole sequence, block-sparse."""

    def __init__(self, problem, tol, max_iterations):
        import casadi as ca
        fun = self.fun = _FrameFunctions(problem)
        F, J = problem.n_frames, problem.n_joints
        X = ca.SX.sym("X", 3 * J, F)
        P = ca.SX.sym("P", fun.p.shape[0], F)
        z = ca.SX.sym("z", fun.n_shared)            # shared variables / their starting values
        z0 = ca.SX.sym("z0", fun.n_shared)
        shared = z0 * z
        f = ca.sum2(fun.f.map(F)(X, P, shared))
        g = ca.vec(fun.g.map(F)(X, P, shared))      # frame-major: frame 0's constraints first
        nlp = {"x": ca.vertcat(ca.vec(X), z), "p": ca.vertcat(ca.vec(P), z0), "f": f, "g": g}
        self.solver = ca.nlpsol("st_opt_sequence", "ipopt", nlp, _ipopt_options(tol, max_iterations))
        self._lock = threading.Lock()

    def solve(self, problem, start, shared0) -> SolverOutput:
        F, J = problem.n_frames, problem.n_joints
        ell, fscale, rows = self.fun.scales(problem, start, shared0)
        # One objective for the whole sequence: every frame must be divided by the same scale (and moved in
        # the same length unit), or IPOPT would minimise a reweighted sum of the frames' objectives.
        ell, fscale = np.full(F, float(np.median(ell))), np.full(F, float(np.mean(fscale)))
        P = self.fun.parameters(problem, start, ell, fscale, rows)
        lo, hi = self.fun.bounds(problem, rows)
        with self._lock:
            try:
                sol = self.solver(x0=np.concatenate([np.zeros(3 * J * F), np.ones(len(shared0))]),
                                  p=np.concatenate([P.ravel(), shared0]), lbg=lo.ravel(), ubg=hi.ravel())
                stats = self.solver.stats()
            except RuntimeError as exc:
                raise SolverError(f"ipopt: CasADi failed on the sequence: {exc}") from None
        native, st, it = _status(stats)
        x = np.asarray(sol["x"]).ravel()
        joints = start + ell[:, None, None] * x[:3 * J * F].reshape(F, J, 3)
        shared = shared0 * x[3 * J * F:]
        scaled = np.asarray(sol["lam_g"]).reshape(F, self.fun.n_g)
        # One NLP: every frame shares its status.
        return _output(self.fun, joints, Status.array(st, F), np.full(F, it), scaled, fscale, rows,
                       np.full(F, native, dtype=object), shared)


def _output(fun, joints, status, iterations, scaled, fscale, rows, native, shared) -> SolverOutput:
    multipliers = fun.multipliers(scaled, fscale, rows)
    status = Status.array(status)
    failed = np.array([not s.ok for s in status])
    notices = []
    if failed.any():
        notices.append(Notice(f"ipopt: {{count}} of {{total}} frame(s) did not converge ({sorted(set(native[failed]))}; "
                              f"frames {{frames}}); their last iterate is returned and flagged",
                              np.flatnonzero(failed)))
    extras = {"ipopt_status": native}
    if shared is not None:
        extras["shared_lengths"] = shared
    return SolverOutput(joints=joints, status=status, iterations=iterations, multipliers=multipliers,
                        kkt_multipliers=multipliers is not None, extras=extras, notices=notices)
