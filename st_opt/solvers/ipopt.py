r"""``ipopt``: an exact local solution with IPOPT through CasADi.

The NLP is stated in joint coordinates for one frame:

* ``objective="algebraic"`` (default): Eq. (4), written around the per-joint
  least-squares points as :math:`f_{\min} + \sum_i (X_i - \hat X_i)^T H_i (X_i - \hat X_i)`
  (the same objective ST approximates, without the cancellation of its expanded form);
* ``objective="reprojection"``: Eq. (1), the true pixel error
  :math:`\sum_{i,k} w_{ik} \|\pi(P_k \tilde X_i) - x_{ik}\|^2` with the perspective division;

subject to every constraint of the problem, each contributing its own CasADi
expression (soft terms such as ``BoneLengthPrior`` add theirs to the objective).
Variables are joint offsets in units of a length scale and the objective is
divided by a curvature scale, so IPOPT works on O(1) numbers.

Frames are independent NLPs, solved one after the other with the same compiled
solver, unless a constraint has variables shared by all frames
(``SharedLengths``): then the whole sequence is one NLP, built with CasADi's
``map`` from the per-frame functions, so its Hessian stays block-sparse (one
block per frame plus the shared lengths) rather than dense.

The symbolic NLP is built once per structure — (skeleton, number of cameras,
objective, constraint set) — with the data of a frame (blocks, keypoints,
weights, projections, lengths) as *parameters*; compiled solvers are cached and
reused for every frame and call. Each frame is warm-started from ``st``.
"""

from __future__ import annotations

import threading

import numpy as np

from ..exceptions import ProblemError, SolverError
from ..formulations.constraints import Constraint
from .._warnings import Notice
from ..result import SolverOutput, Status
from .base import Solver, get_solver, register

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

    Supports every constraint class, single-frame and multi-frame.

    Options
    -------
    objective : {"algebraic", "reprojection"}, default "algebraic"
    tol : float, default 1e-11
        IPOPT's convergence tolerance on the scaled NLP.
    max_iterations : int, default 200
    warm_start : {"st", "ls"}, default "st"
        ``st`` needs fixed lengths; without them (or with ``SharedLengths``, which uses the
        per-bone median of the ``ls`` lengths as ST's lengths) ``ls`` is used.
    """

    name = "ipopt"
    supported_constraints = (Constraint,)
    requires_bone_lengths = False
    defaults = {"objective": "algebraic", "tol": 1e-11, "max_iterations": 200, "warm_start": "st"}

    def run(self, problem, objective="algebraic", tol=1e-11, max_iterations=200, warm_start="st") -> SolverOutput:
        if objective not in ("algebraic", "reprojection"):
            raise ProblemError(f"objective: expected 'algebraic' or 'reprojection', got {objective!r}")
        if warm_start not in ("st", "ls"):
            raise ProblemError(f"warm_start: expected 'st' or 'ls', got {warm_start!r}")
        if not (isinstance(tol, (int, float)) and 0 < tol < 1):
            raise ProblemError(f"tol: expected a number in (0, 1), got {tol!r}")
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
            raise ProblemError(f"max_iterations: expected a positive integer, got {max_iterations!r}")
        nlp = compiled_nlp(problem, objective, float(tol), int(max_iterations))
        start, shared0 = warm_start_point(problem, warm_start)
        return nlp.solve(problem, start, shared0)


def warm_start_point(problem, method: str = "st"):
    """Starting joints (F, J, 3) and shared variables: ST (3 steps) where lengths are known, else LS."""
    red = problem.reduced
    X = red.joint_minimisers.copy()
    n_shared = sum(c.shared_size() for c in problem.constraints)
    shared = None
    lengths = problem.bone_lengths
    if n_shared:
        lengths = np.broadcast_to(np.median(problem.skeleton.bone_lengths(X), axis=0), (problem.n_frames, n_shared))
        shared = lengths[0].copy()
    if method == "st" and lengths is not None:
        from ..formulations.problem import Problem
        fixed = Problem(problem.skeleton, problem.projections, problem.keypoints, problem.confidences, lengths)
        X = get_solver("st").run(fixed, n_steps=3, fallback="none").joints   # a diverged start is still a start
    bad = ~np.all(np.isfinite(X), axis=(1, 2))
    X[bad] = red.joint_minimisers[bad]
    return X, shared


def compiled_nlp(problem, objective: str, tol: float, max_iterations: int):
    """The cached compiled NLP for the structure of ``problem``."""
    shared = any(c.shared_size() for c in problem.constraints)
    key = (problem.skeleton, problem.n_cameras, objective, tuple(c.key() for c in problem.constraints),
           tol, max_iterations, problem.n_frames if shared else None)
    with _CACHE_LOCK:
        nlp = _CACHE.get(key)
        if nlp is None:
            nlp = _CACHE[key] = (_SequenceNLP if shared else _FrameNLP)(problem, objective, tol, max_iterations)
    return nlp


class _FrameFunctions:
    """The CasADi functions of one frame: objective and constraints, symbolic in the frame's data."""

    def __init__(self, problem, objective):
        import casadi as ca
        skel = problem.skeleton
        J, C = skel.n_joints, problem.n_cameras
        self.objective, self.J = objective, J
        x = ca.SX.sym("x", J * 3)                     # joint offsets / length scale
        origin = ca.SX.sym("origin", J * 3)           # reference joints (calibration units)
        ell = ca.SX.sym("ell")                        # length scale
        fscale = ca.SX.sym("fscale")                  # objective scale
        X = ca.reshape(origin + ell * x, 3, J).T      # (J, 3) joints
        params = [origin, ell, fscale]
        if objective == "algebraic":
            H = ca.SX.sym("H", J * 9)                 # per-joint 3x3 blocks, row-major
            Xhat = ca.SX.sym("Xhat", J * 3)
            params += [H, Xhat]
            f = 0
            for i in range(J):
                e = X[i, :].T - Xhat[3 * i:3 * i + 3]
                f += ca.dot(e, ca.reshape(H[9 * i:9 * i + 9], 3, 3).T @ e)
        else:
            P = ca.SX.sym("P", C * 12)
            kp = ca.SX.sym("kp", C * J * 2)
            w = ca.SX.sym("w", C * J)
            params += [P, kp, w]
            f = 0
            Xh = ca.horzcat(X, ca.DM.ones(J, 1))     # (J, 4)
            for k in range(C):
                h = ca.reshape(P[12 * k:12 * k + 12], 4, 3).T @ Xh.T      # (3, J)
                for i in range(J):
                    u = h[0, i] / h[2, i] - kp[2 * (k * J + i)]
                    v = h[1, i] / h[2, i] - kp[2 * (k * J + i) + 1]
                    f += w[k * J + i] * (u * u + v * v)
        self.n_shared = sum(c.shared_size() for c in problem.constraints)
        shared = ca.SX.sym("shared", self.n_shared)   # shared variables, physical units
        g_parts, self.g_sizes = [], []
        for n, c in enumerate(problem.constraints):
            cp = ca.SX.sym(f"c{n}", c.casadi_parameter_count())
            params.append(cp)
            if c.soft:
                f += c.casadi_objective(X, cp)
                self.g_sizes.append(0)
                continue
            g, _, _ = c.casadi_expression(X, cp, shared if c.shared_size() else None)
            g_parts.append(g)
            self.g_sizes.append(int(g.shape[0]))
        g = ca.vertcat(*g_parts) if g_parts else ca.SX(0, 1)
        self.n_g = int(g.shape[0])
        self.p = ca.vertcat(*params)
        self.x, self.shared = x, shared
        self.f = ca.Function("frame_f", [x, self.p], [f / fscale])
        self.g = ca.Function("frame_g", [x, self.p, shared], [g])

    def parameters(self, problem, start, f):
        """The parameter vector of frame ``f`` and its length and objective scales."""
        red = problem.reduced
        L = problem.bone_lengths
        lengths = L[f] if L is not None else problem.skeleton.bone_lengths(start[f:f + 1])[0]
        ell = float(np.median(lengths)) if np.all(np.isfinite(lengths)) and np.median(lengths) > 0 else 100.0
        parts = [start[f].ravel(), [ell]]
        if self.objective == "algebraic":
            fscale = float(np.mean(np.trace(red.H[f], axis1=-2, axis2=-1)) / 3.0) * ell**2
            parts += [[fscale], red.H[f].ravel(), red.joint_minimisers[f].ravel()]
        else:
            w = problem.confidences[f]
            fscale = float(max(w.sum(), 1e-300))
            parts += [[fscale], problem.projections[f].ravel(), problem.keypoints[f].ravel(), w.ravel()]
        for c in problem.constraints:
            parts.append(np.ravel(c.casadi_parameters(np.array([f]))[0]))
        return np.concatenate([np.asarray(v, dtype=float).ravel() for v in parts]), ell, fscale

    @staticmethod
    def bounds(problem):
        """Bounds of the stacked constraints, from the problem's own constraints (not the compiled
        ones: limits are data, and the compiled NLP is shared by problems of the same structure)."""
        lo = [c.bounds()[0] for c in problem.constraints if not c.soft]
        hi = [c.bounds()[1] for c in problem.constraints if not c.soft]
        return (np.concatenate(lo), np.concatenate(hi)) if lo else (np.zeros(0), np.zeros(0))

    def multipliers(self, problem, scaled, joints, shared, fscales):
        """Multipliers of the constraints' :meth:`residual` forms, (F, m_total) in constraint order."""
        out, offset = [], 0
        for c, size in zip(problem.constraints, self.g_sizes):
            if size:
                block = scaled[:, offset:offset + size]
                out.append(block * fscales[:, None] * c.casadi_multiplier_scale(joints, shared))
            offset += size
        return np.concatenate(out, axis=1) if out else None


def _ipopt_options(tol, max_iterations):
    return {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": tol,
            "ipopt.max_iter": max_iterations, "ipopt.acceptable_tol": max(tol * 1e3, 1e-9),
            "ipopt.constr_viol_tol": tol, "error_on_fail": False}


def _status(stats):
    native = stats.get("return_status", "unknown")
    return native, STATUS_MAP.get(native, Status.FAILED), int(stats.get("iter_count", 0))


class _FrameNLP:
    """Independent frames: one compiled per-frame NLP, called frame after frame."""

    def __init__(self, problem, objective, tol, max_iterations):
        import casadi as ca
        self.fun = _FrameFunctions(problem, objective)
        nlp = {"x": self.fun.x, "p": self.fun.p, "f": self.fun.f(self.fun.x, self.fun.p),
               "g": self.fun.g(self.fun.x, self.fun.p, ca.DM.zeros(0, 1))}
        self.solver = ca.nlpsol("st_opt_frame", "ipopt", nlp, _ipopt_options(tol, max_iterations))
        self.objective = objective
        self._lock = threading.Lock()

    def solve(self, problem, start, shared0=None) -> SolverOutput:
        F, J = problem.n_frames, problem.n_joints
        n_g = self.fun.n_g
        lbg, ubg = self.fun.bounds(problem)
        joints = np.full((F, J, 3), np.nan)
        status = np.empty(F, dtype=object)
        iterations = np.zeros(F, dtype=int)
        scaled = np.full((F, n_g), np.nan)
        fscales = np.ones(F)
        native = np.empty(F, dtype=object)
        for f in range(F):
            p, ell, fscales[f] = self.fun.parameters(problem, start, f)
            with self._lock:                      # a CasADi function is not re-entrant across threads
                try:
                    sol = self.solver(x0=np.zeros(3 * J), p=p, lbg=lbg, ubg=ubg)
                    stats = self.solver.stats()
                except RuntimeError as exc:       # CasADi raises RuntimeError for evaluation failures
                    raise SolverError(f"ipopt: CasADi failed on frame {f}: {exc}") from None
            native[f], status[f], iterations[f] = _status(stats)
            joints[f] = start[f] + ell * np.asarray(sol["x"]).reshape(J, 3)
            scaled[f] = np.asarray(sol["lam_g"]).ravel()
        return _output(self, problem, joints, status, iterations, scaled, fscales, native, None)


class _SequenceNLP:
    """Frames coupled by shared variables: one NLP over the whole sequence, block-sparse."""

    def __init__(self, problem, objective, tol, max_iterations):
        import casadi as ca
        fun = self.fun = _FrameFunctions(problem, objective)
        F, J = problem.n_frames, problem.n_joints
        X = ca.SX.sym("X", 3 * J, F)
        P = ca.SX.sym("P", fun.p.shape[0], F)
        z = ca.SX.sym("z", fun.n_shared)            # shared variables / their starting values
        z0 = ca.SX.sym("z0", fun.n_shared)
        shared = z0 * z
        f = ca.sum2(fun.f.map(F)(X, P))
        g = ca.vec(fun.g.map(F)(X, P, shared))      # frame-major: frame 0's constraints first
        nlp = {"x": ca.vertcat(ca.vec(X), z), "p": ca.vertcat(ca.vec(P), z0), "f": f, "g": g}
        self.solver = ca.nlpsol("st_opt_sequence", "ipopt", nlp, _ipopt_options(tol, max_iterations))
        self.n_frames = F
        self.objective = objective
        self._lock = threading.Lock()

    def solve(self, problem, start, shared0) -> SolverOutput:
        F, J = problem.n_frames, problem.n_joints
        params, ells, fscales = zip(*(self.fun.parameters(problem, start, f) for f in range(F)))
        # One objective for the whole sequence: every frame must be divided by the same scale,
        # or IPOPT would minimise a reweighted sum of the frames' objectives.
        fscale = float(np.mean(fscales))
        params = [np.concatenate([p[:3 * J + 1], [fscale], p[3 * J + 2:]]) for p in params]
        fscales = np.full(F, fscale)
        p = np.concatenate([np.concatenate(params), shared0])
        lo, hi = self.fun.bounds(problem)
        with self._lock:
            try:
                sol = self.solver(x0=np.concatenate([np.zeros(3 * J * F), np.ones(len(shared0))]), p=p,
                                  lbg=np.tile(lo, F), ubg=np.tile(hi, F))
                stats = self.solver.stats()
            except RuntimeError as exc:
                raise SolverError(f"ipopt: CasADi failed on the sequence: {exc}") from None
        native, st, it = _status(stats)
        x = np.asarray(sol["x"]).ravel()
        joints = start + np.asarray(ells)[:, None, None] * x[:3 * J * F].reshape(F, J, 3)
        shared = shared0 * x[3 * J * F:]
        scaled = np.asarray(sol["lam_g"]).reshape(F, self.fun.n_g)
        # One NLP: every frame shares its status; the objective scales differ per frame.
        return _output(self, problem, joints, Status.array(st, F), np.full(F, it), scaled,
                       fscales, np.full(F, native, dtype=object), shared)


def _output(nlp, problem, joints, status, iterations, scaled, fscales, native, shared) -> SolverOutput:
    multipliers = nlp.fun.multipliers(problem, scaled, joints, shared, fscales)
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
                        kkt_multipliers=nlp.objective == "algebraic" and multipliers is not None,
                        extras=extras, notices=notices)
