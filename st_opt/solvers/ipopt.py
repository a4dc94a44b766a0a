r"""``ipopt``: an exact local solution with IPOPT through CasADi.

The NLP is stated in joint coordinates for one frame:

* ``objective="algebraic"`` (default): Eq. (4), written around the per-joint
  least-squares points as :math:`f_{\min} + \sum_i (X_i - \hat X_i)^T H_i (X_i - \hat X_i)`
  (the same objective ST approximates, without the cancellation of its expanded form);
* ``objective="reprojection"``: Eq. (1), the true pixel error
  :math:`\sum_{i,k} w_{ik} \|\pi(P_k \tilde X_i) - x_{ik}\|^2` with the perspective division;

subject to every constraint of the problem, each contributing its own CasADi
expression. Variables are joint offsets in units of a length scale and the
objective is divided by a curvature scale, so IPOPT works on O(1) numbers.

The symbolic NLP is built once per structure — (skeleton, number of cameras,
objective, constraint set) — with the data of a frame (blocks, keypoints,
weights, projections, lengths) as *parameters*; compiled solvers are cached and
reused for every frame and call. Each frame is warm-started from ``st``.
"""

from __future__ import annotations

import threading
import warnings

import numpy as np

from ..exceptions import ProblemError, SolverError
from ..formulations.constraints import BoneLengths
from ..result import SolverOutput, Status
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

    Options
    -------
    objective : {"algebraic", "reprojection"}, default "algebraic"
    tol : float, default 1e-11
        IPOPT's convergence tolerance on the scaled NLP.
    max_iterations : int, default 200
    warm_start : {"st", "ls"}, default "st"
    """

    name = "ipopt"
    supported_constraints = (BoneLengths,)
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
        start = _warm_start(problem, warm_start)
        return nlp.solve_frames(problem, start)


def _warm_start(problem, method: str) -> np.ndarray:
    from .closed_form import StructuralTriangulation
    red = problem.reduced
    if method == "st" and problem.bone_lengths is not None:
        X = StructuralTriangulation().run(problem, n_steps=3).joints
    else:
        X = red.joint_minimisers.copy()
    bad = ~np.all(np.isfinite(X), axis=(1, 2))
    X[bad] = red.joint_minimisers[bad]
    return X


def compiled_nlp(problem, objective: str, tol: float, max_iterations: int) -> "_FrameNLP":
    """The cached compiled NLP for the structure of ``problem``."""
    key = (problem.skeleton, problem.n_cameras, objective, tuple(c.key() for c in problem.constraints),
           tol, max_iterations)
    with _CACHE_LOCK:
        nlp = _CACHE.get(key)
        if nlp is None:
            nlp = _CACHE[key] = _FrameNLP(problem, objective, tol, max_iterations)
    return nlp


class _FrameNLP:
    """One frame's NLP, symbolic in its data, compiled once."""

    def __init__(self, problem, objective, tol, max_iterations):
        import casadi as ca
        skel = problem.skeleton
        J, C = skel.n_joints, problem.n_cameras
        self.objective = objective
        x = ca.SX.sym("x", J * 3)                     # joint offsets / length scale
        origin = ca.SX.sym("origin", J, 3)            # reference joints (mm)
        ell = ca.SX.sym("ell")                        # length scale (mm)
        fscale = ca.SX.sym("fscale")                  # objective scale
        X = origin + ell * ca.reshape(x, 3, J).T      # (J, 3) joints
        params = [ca.vec(origin.T), ell, fscale]
        if objective == "algebraic":
            H = ca.SX.sym("H", J * 9)                 # per-joint 3x3 blocks, row-major
            Xhat = ca.SX.sym("Xhat", J, 3)
            params += [H, ca.vec(Xhat.T)]
            f = 0
            for i in range(J):
                e = (X[i, :] - Xhat[i, :]).T
                f += ca.dot(e, ca.reshape(H[9 * i:9 * i + 9], 3, 3).T @ e)
        else:
            P = ca.SX.sym("P", C * 12)
            kp = ca.SX.sym("kp", C * J * 2)
            w = ca.SX.sym("w", C * J)
            params += [P, kp, w]
            f = 0
            Xh = ca.horzcat(X, ca.DM.ones(J, 1))     # (J, 4)
            for k in range(C):
                Pk = ca.reshape(P[12 * k:12 * k + 12], 4, 3).T
                h = Pk @ Xh.T                          # (3, J)
                for i in range(J):
                    u = h[0, i] / h[2, i] - kp[2 * (k * J + i)]
                    v = h[1, i] / h[2, i] - kp[2 * (k * J + i) + 1]
                    f += w[k * J + i] * (u * u + v * v)
        g_parts, lb, ub = [], [], []
        self._param_sizes, self._g_sizes = [], []
        for c in problem.constraints:
            cp = ca.SX.sym(f"c{len(self._param_sizes)}", c.casadi_parameter_count())
            params.append(cp)
            self._param_sizes.append(c.casadi_parameter_count())
            g, lo, hi = c.casadi_expression(X, cp)
            g_parts.append(g)
            self._g_sizes.append(int(g.shape[0]))
            lb.append(lo)
            ub.append(hi)
        g = ca.vertcat(*g_parts) if g_parts else ca.SX(0, 1)
        self.lbg = np.concatenate(lb) if lb else np.zeros(0)
        self.ubg = np.concatenate(ub) if ub else np.zeros(0)
        self.n_g = int(g.shape[0])
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": tol,
                "ipopt.max_iter": max_iterations, "ipopt.acceptable_tol": max(tol * 1e3, 1e-9),
                "ipopt.constr_viol_tol": tol, "error_on_fail": False}
        self.solver = ca.nlpsol("st_opt_frame", "ipopt",
                                {"x": x, "p": ca.vertcat(*params), "f": f / fscale, "g": g}, opts)
        self._lock = threading.Lock()

    def _parameters(self, problem, start, f):
        red = problem.reduced
        origin = start[f]
        L = problem.bone_lengths
        ell = float(np.median(L[f])) if L is not None else 100.0
        parts = [origin.ravel(), [ell]]
        if self.objective == "algebraic":
            fscale = float(np.mean(np.trace(red.H[f], axis1=-2, axis2=-1)) / 3.0) * ell**2
            parts += [[fscale], red.H[f].ravel(), red.joint_minimisers[f].ravel()]
        else:
            w = problem.confidences[f]
            fscale = float(max(w.sum(), 1e-300))
            parts += [[fscale], problem.projections[f].ravel(), problem.keypoints[f].ravel(), w.ravel()]
        for c in problem.constraints:
            parts.append(c.casadi_parameters(np.array([f]))[0])
        return np.concatenate([np.asarray(p, dtype=float).ravel() for p in parts]), ell, fscale

    def solve_frames(self, problem, start: np.ndarray) -> SolverOutput:
        F, J = problem.n_frames, problem.n_joints
        joints = np.full((F, J, 3), np.nan)
        status = np.empty(F, dtype=object)
        iterations = np.zeros(F, dtype=int)
        scaled_multipliers = np.full((F, self.n_g), np.nan)
        fscales = np.ones(F)
        native = np.empty(F, dtype=object)
        for f in range(F):
            p, ell, fscale = self._parameters(problem, start, f)
            fscales[f] = fscale
            with self._lock:                      # a CasADi function is not re-entrant across threads
                try:
                    sol = self.solver(x0=np.zeros(3 * J), p=p, lbg=self.lbg, ubg=self.ubg)
                    stats = self.solver.stats()
                except RuntimeError as exc:       # CasADi raises RuntimeError for evaluation failures
                    raise SolverError(f"ipopt: CasADi failed on frame {f}: {exc}") from None
            native[f] = stats.get("return_status", "unknown")
            status[f] = STATUS_MAP.get(native[f], Status.FAILED)
            iterations[f] = int(stats.get("iter_count", 0))
            x = np.asarray(sol["x"]).ravel()
            joints[f] = start[f] + ell * x.reshape(J, 3)
            scaled_multipliers[f] = np.asarray(sol["lam_g"]).ravel()
        multipliers = None
        offsets = np.cumsum([0] + self._g_sizes)
        for c, offset in zip(problem.constraints, offsets):      # rows of g follow the constraint order
            if isinstance(c, BoneLengths):
                block = scaled_multipliers[:, offset:offset + c.skeleton.n_bones]
                multipliers = block * fscales[:, None] / c.lengths ** 2
        failed = np.array([not s.ok for s in status])
        if failed.any():
            warnings.warn(f"ipopt: {int(failed.sum())} frame(s) did not converge "
                          f"({sorted(set(native[failed]))}); their last iterate is returned and flagged",
                          RuntimeWarning, stacklevel=5)
        return SolverOutput(joints=joints, status=status, iterations=iterations, multipliers=multipliers,
                            kkt_multipliers=self.objective == "algebraic",
                            extras={"ipopt_status": native, "scaled_multipliers": scaled_multipliers})
