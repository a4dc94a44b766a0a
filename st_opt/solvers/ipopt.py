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

Frames are independent problems unless a term couples them: variables shared by all frames
(``SharedLengths``) or an objective term of several consecutive frames (``Smoothness``). Then
the whole sequence is one NLP. Independent frames are solved ``frames_per_nlp`` at a time (16
by default): the frames of a batch are one separable NLP, the sum of their (separately
scaled) objectives under their own constraints, so each frame has its own minimiser, and
IPOPT's fixed cost of a solve (about 0.5 ms through CasADi for a 3-variable QP solved in one
iteration, ``benchmarks/bench_exact.py``: more than the iterations of a warm-started frame)
is paid once per batch. IPOPT's stopping test is the largest scaled residual over the batch,
so every frame of a converged batch meets the tolerance; a batch that does not converge has
its frames solved again one NLP each, so that a hard frame keeps its own status and does not
cost the others theirs. ``frames_per_nlp=1`` is one NLP per frame throughout. Either NLP is
assembled from per-frame and per-window CasADi functions (SX) and their exact derivatives,
each built once for one frame (or one window) and evaluated for every frame with CasADi's
``map``; the sequence's gradient, Jacobian and Lagrangian Hessian are put together from them
as sparse matrices (a block per frame, the shared variables' border, and the bands of the
window terms), and handed to IPOPT as its derivative functions. Building a sequence NLP
therefore costs about as much as building one frame's (0.1 s for the bundled recording,
against 8 s for differentiating the expanded sequence), and nothing needs caching on disk.

The symbolic NLP is built once per structure, keyed on the structural keys of its terms
(their expression graphs and parameter shapes), the tolerances and (for a sequence) the
frame count; every datum (the warm start, scales, the terms' data, which windows are whole)
is a *parameter*, so compiled solvers are reused for every frame and call. Each frame is
warm-started from ``st`` where lengths are known.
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
    frames_per_nlp : int, default 16
        Independent frames solved as one separable NLP (see the module notes); 1 gives every
        frame its own NLP. A frame's ``iterations`` and ``ipopt_status`` are its batch's, and its
        last bits depend on which frames share its NLP (both runs meet the tolerance); with 1 they
        do not (``frame_independent_options``). Frames coupled by a term are one NLP whatever
        this is.
    """

    name = "ipopt"
    supported_constraints = (Constraint,)
    supported_objectives = (ObjectiveTerm,)
    kkt_tolerance = {"stationarity": 1e-6, "feasibility": 1e-6}
    frame_independent_options = {"frames_per_nlp": 1}

    def run(self, problem, tol=1e-11, max_iterations=200, warm_start="st", frames_per_nlp=16) -> SolverOutput:
        if warm_start not in ("st", "ls"):
            raise ProblemError(f"warm_start: expected 'st' or 'ls', got {warm_start!r}")
        if isinstance(tol, bool) or not (isinstance(tol, (int, float)) and 0 < tol < 1):
            raise ProblemError(f"tol: expected a number in (0, 1), got {tol!r}")
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
            raise ProblemError(f"max_iterations: expected a positive integer, got {max_iterations!r}")
        if isinstance(frames_per_nlp, bool) or not isinstance(frames_per_nlp, (int, np.integer)) or frames_per_nlp < 1:
            raise ProblemError(f"frames_per_nlp: expected a positive integer, got {frames_per_nlp!r}")
        nlp = compiled_nlp(problem, float(tol), int(max_iterations))
        start, shared0 = warm_start_point(problem, warm_start)
        if isinstance(nlp, _FrameNLP):
            return nlp.solve(problem, start, int(frames_per_nlp))
        return nlp.solve(problem, start, shared0)


def _window_terms(problem):
    """The objective terms of several consecutive frames that have at least one window in ``problem``."""
    return [t for t in problem.objective_terms if 1 < t.window <= problem.n_frames]


def _couples_frames(problem) -> bool:
    """Whether a term of ``problem`` couples its frames (shared variables, or windows of frames)."""
    return any(t.shared_size() for t in problem.terms) or bool(_window_terms(problem))


def compiled_nlp(problem, tol: float, max_iterations: int):
    """The cached compiled NLP for the structure of ``problem``."""
    sequence = _couples_frames(problem)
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
    objective term of one frame its per-frame and shared data, then per constraint its per-frame
    data, shared data and row scales. (Terms of several frames are the sequence NLP's.)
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
        for t in _frame_terms(problem):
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
        for t in _frame_terms(problem):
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


def _frame_terms(problem):
    return [t for t in problem.objective_terms if t.window == 1]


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
    """Independent frames: one compiled per-frame NLP, and separable NLPs of several frames (one per batch
    size, built on first use), called batch after batch."""

    def __init__(self, problem, tol, max_iterations):
        import casadi as ca
        self.fun = _FrameFunctions(problem)
        self.tol, self.max_iterations = tol, max_iterations
        none = ca.DM.zeros(0, 1)
        nlp = {"x": self.fun.x, "p": self.fun.p, "f": self.fun.f(self.fun.x, self.fun.p, none),
               "g": self.fun.g(self.fun.x, self.fun.p, none)}
        self.solver = ca.nlpsol("st_opt_frame", "ipopt", nlp, _ipopt_options(tol, max_iterations))
        self._lock = threading.Lock()
        self._batches: dict[int, _SequenceNLP] = {}

    def _batch(self, problem, size: int) -> "_SequenceNLP":
        """The separable NLP of ``size`` frames of ``problem``'s structure (built once per size)."""
        with self._lock:
            nlp = self._batches.get(size)
            if nlp is None:
                nlp = self._batches[size] = _SequenceNLP(problem, self.tol, self.max_iterations, n_frames=size)
        return nlp

    def solve(self, problem, start, frames_per_nlp: int = 1) -> SolverOutput:
        F, J = problem.n_frames, problem.n_joints
        ell, fscale, rows = self.fun.scales(problem, start, None)
        P = self.fun.parameters(problem, start, ell, fscale, rows)
        lbg, ubg = self.fun.bounds(problem, rows)
        joints = np.full((F, J, 3), np.nan)
        status = np.empty(F, dtype=object)
        iterations = np.zeros(F, dtype=int)
        scaled = np.full((F, self.fun.n_g), np.nan)
        native = np.empty(F, dtype=object)
        # frames with no joint that two views see are not determined: not iterated on (the shared
        # diagnostics flag them DEGENERATE), as in sqp
        degenerate = ~problem.determined_joints().any(axis=1)
        native[degenerate], status[degenerate], iterations[degenerate] = "degenerate", Status.DEGENERATE, 0
        joints[degenerate] = start[degenerate]
        todo = np.flatnonzero(~degenerate)
        for first in range(0, todo.size, frames_per_nlp):
            batch = todo[first:first + frames_per_nlp]
            if batch.size > 1:
                nlp = self._batch(problem, batch.size)
                # the window scale (the last parameter) is read by window terms only: independent frames have none
                sol, stats = _call(nlp, f"frames {batch[0]}..{batch[-1]}", np.zeros(3 * J * batch.size),
                                   np.concatenate([P[batch].ravel(), fscale[batch[:1]]]), lbg[batch].ravel(),
                                   ubg[batch].ravel())
                name, st, it = _status(stats)
                if st is Status.SOLVED:
                    x = np.asarray(sol["x"]).reshape(batch.size, J, 3)
                    joints[batch] = start[batch] + ell[batch, None, None] * x
                    scaled[batch] = np.asarray(sol["lam_g"]).reshape(batch.size, self.fun.n_g)
                    native[batch], status[batch], iterations[batch] = name, st, it
                    continue
            for f in batch:                       # one NLP per frame (also a batch that did not converge)
                sol, stats = _call(self, f"frame {f}", np.zeros(3 * J), P[f], lbg[f], ubg[f])
                native[f], status[f], iterations[f] = _status(stats)
                joints[f] = start[f] + ell[f] * np.asarray(sol["x"]).reshape(J, 3)
                scaled[f] = np.asarray(sol["lam_g"]).ravel()
        return _output(self.fun, joints, status, iterations, scaled, fscale, rows, native, None)


class _SequenceNLP:
    """Frames coupled by shared variables or window terms: one NLP over the whole sequence, block-sparse.

    Variables: every frame's joint offsets (in the sequence's length scale), then the shared
    variables over their starting values. The objective, constraints and their derivatives are
    assembled (MX) from per-frame and per-window SX functions evaluated with ``map``: IPOPT gets
    the exact gradient, Jacobian and Lagrangian Hessian without CasADi differentiating the sequence.
    """

    def __init__(self, problem, tol, max_iterations, n_frames=None):
        import casadi as ca
        fun = self.fun = _FrameFunctions(problem)
        F, J = problem.n_frames if n_frames is None else n_frames, problem.n_joints
        n, s, m, n_p = 3 * J, fun.n_shared, fun.n_g, int(fun.p.shape[0])
        self.windows = _window_terms(problem)
        frame = _FrameDerivatives(fun)
        sizes = [n_p * F, s, 1]
        for t in self.windows:
            sizes += [t.frame_parameters().shape[1] * F, t.shared_parameters().size, F - t.window + 1]
        w = ca.MX.sym("w", n * F + s)
        par = ca.MX.sym("par", sum(sizes))
        pieces = ca.vertsplit(par, list(np.cumsum([0] + sizes)))
        X, Z = ca.reshape(w[:n * F], n, F), w[n * F:]
        P, Z0, fseq = ca.reshape(pieces[0], n_p, F), pieces[1], pieces[2]
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", m * F)
        f_all, g_all = frame.fg.map(F)(X, P, Z, Z0)
        f = ca.sum2(f_all)
        gx, gz = frame.grad.map(F)(X, P, Z, Z0)
        hxx, hzx, hzz = frame.hess.map(F)(X, P, Z, Z0, lam_f, ca.reshape(lam_g, m, F))
        Hxx = ca.sparsity_cast(hxx, ca.diagcat(*([frame.hess.sparsity_out(0)] * F)))
        origin, ell = P[:n, :], P[n, :]
        for i, t in enumerate(self.windows):
            k = t.window
            W = F - k + 1
            pf = ca.reshape(pieces[3 + 3 * i], t.frame_parameters().shape[1], F)
            ps, mask = pieces[4 + 3 * i], ca.reshape(pieces[5 + 3 * i], 1, W)
            win = _WindowDerivatives(t, n)
            args = [_stack(X, k, W), _stack(origin, k, W), _stack(ell, k, W), fseq, _stack(pf, k, W), ps, mask]
            f += ca.sum2(win.value.map(W)(*args))
            gw = win.grad.map(W)(*args)
            gx += sum(ca.horzcat(ca.MX(n, a), gw[a * n:(a + 1) * n, :], ca.MX(n, k - 1 - a)) for a in range(k))
            blocks = win.hess.map(W)(*args, lam_f)
            for j, ((a, b), block) in enumerate(zip(win.pairs, blocks)):    # frame a of a window with frame b
                banded = ca.sparsity_cast(block, ca.diagcat(*([win.hess.sparsity_out(j)] * W)))
                Hxx += ca.diagcat(ca.MX(n * a, n * b), banded, ca.MX(n * (k - 1 - a), n * (k - 1 - b)))
        gradient = ca.vertcat(ca.vec(gx), ca.sum2(gz)) if s else ca.vec(gx)
        if m:
            g = ca.vec(g_all)
            jx, jzT = frame.jac.map(F)(X, P, Z, Z0)
            jac = ca.sparsity_cast(jx, ca.diagcat(*([frame.jac.sparsity_out(0)] * F)))
            jac = ca.horzcat(jac, jzT.T) if s else jac
        else:
            g, jac = ca.MX(0, 1), ca.MX(0, n * F + s)
        if s:
            total = ca.mtimes(hzz, ca.DM(np.kron(np.ones((F, 1)), np.eye(s))))       # sum over frames
            H = ca.blockcat([[Hxx, hzx.T], [ca.MX(s, n * F), ca.triu(total)]])
        else:
            H = Hxx
        options = dict(_ipopt_options(tol, max_iterations),
                       grad_f=ca.Function("grad_f", [w, par], [f, gradient]),
                       jac_g=ca.Function("jac_g", [w, par], [g, jac]),
                       hess_lag=ca.Function("hess_lag", [w, par, lam_f, lam_g], [H]))
        self.solver = ca.nlpsol("st_opt_sequence", "ipopt", {"x": w, "p": par, "f": f, "g": g}, options)
        self._lock = threading.Lock()

    def solve(self, problem, start, shared0) -> SolverOutput:
        F, J = problem.n_frames, problem.n_joints
        ell, fscale, rows = self.fun.scales(problem, start, shared0)
        # One objective for the whole sequence: every frame must be divided by the same scale (and moved in
        # the same length unit), or IPOPT would minimise a reweighted sum of the frames' objectives.
        ell, fscale = np.full(F, float(np.median(ell))), np.full(F, float(np.mean(fscale)))
        P = self.fun.parameters(problem, start, ell, fscale, rows)
        lo, hi = self.fun.bounds(problem, rows)
        shared0 = np.zeros(0) if shared0 is None else np.asarray(shared0, dtype=float)
        parts = [P.ravel(), shared0, fscale[:1]]
        for t in _window_terms(problem):
            mask = np.zeros(F - t.window + 1)
            mask[t.window_starts()] = 1.0
            parts += [t.frame_parameters().ravel(), t.shared_parameters(), mask]
        sol, stats = _call(self, "the sequence", np.concatenate([np.zeros(3 * J * F), np.ones(len(shared0))]),
                           np.concatenate(parts), lo.ravel(), hi.ravel())
        native, st, it = _status(stats)
        x = np.asarray(sol["x"]).ravel()
        joints = start + ell[:, None, None] * x[:3 * J * F].reshape(F, J, 3)
        shared = shared0 * x[3 * J * F:] if shared0.size else None
        scaled = np.asarray(sol["lam_g"]).reshape(F, self.fun.n_g)
        # One NLP: every frame shares its status.
        return _output(self.fun, joints, Status.array(st, F), np.full(F, it), scaled, fscale, rows,
                       np.full(F, native, dtype=object), shared)


def _call(nlp, what: str, x0, p, lbg, ubg):
    """IPOPT of the compiled ``nlp`` (a _FrameNLP or _SequenceNLP) from ``x0`` with parameters ``p`` and bounds:
    its solution and stats (``what``: the frames, for the error)."""
    with nlp._lock:                               # a CasADi function is not re-entrant across threads
        try:
            sol = nlp.solver(x0=x0, p=p, lbg=lbg, ubg=ubg)
            return sol, nlp.solver.stats()
        except RuntimeError as exc:               # CasADi raises RuntimeError for evaluation failures
            raise SolverError(f"ipopt: CasADi failed on {what}: {exc}") from None


def _stack(M, k, W):
    """Rows of k consecutive columns of M stacked, one column per window: (k rows(M), W)."""
    import casadi as ca
    return ca.vertcat(*[M[:, a:a + W] for a in range(k)])


class _FrameDerivatives:
    """One frame's objective, constraints and their exact derivatives in the sequence's variables (the
    joint offsets x and the scaled shared variables z, shared = z0 * z): SX functions, mapped over frames."""

    def __init__(self, fun):
        import casadi as ca
        x, p = fun.x, fun.p
        z, z0 = ca.SX.sym("z", fun.n_shared), ca.SX.sym("z0", fun.n_shared)
        f, g = fun.f(x, p, z0 * z), fun.g(x, p, z0 * z)
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", fun.n_g)
        n = x.shape[0]
        H, _ = ca.hessian(lam_f * f + ca.dot(lam_g, g), ca.vertcat(x, z))
        self.fg = ca.Function("frame_fg", [x, p, z, z0], [f, g])
        self.grad = ca.Function("frame_grad", [x, p, z, z0], [ca.gradient(f, x), ca.gradient(f, z)])
        self.jac = ca.Function("frame_jac", [x, p, z, z0], [ca.jacobian(g, x), ca.jacobian(g, z).T])
        self.hess = ca.Function("frame_hess", [x, p, z, z0, lam_f, lam_g],
                                [ca.triu(H[:n, :n]), H[n:, :n], H[n:, n:]])


class _WindowDerivatives:
    """One window of a window term, in the sequence's variables: value, gradient and the Hessian's blocks
    (frame a with frame b >= a of the window; the upper triangle of the diagonal ones), SX functions."""

    def __init__(self, term, n):
        import casadi as ca
        k, comp = term.window, term.compiled()
        x, origin, ell = ca.SX.sym("x", n * k), ca.SX.sym("origin", n * k), ca.SX.sym("ell", k)
        fscale, mask = ca.SX.sym("fscale"), ca.SX.sym("mask")
        pf, ps = ca.SX.sym("pf", term.frame_parameters().shape[1] * k), ca.SX.sym("ps", term.shared_parameters().size)
        X = origin + ca.vertcat(*[ell[a] * x[a * n:(a + 1) * n] for a in range(k)])
        v = mask * comp.symbolic(X, pf, ps, ca.SX(0, 1)) / fscale
        lam_f = ca.SX.sym("lam_f")
        H, _ = ca.hessian(lam_f * v, x)
        self.pairs = [(a, b) for a in range(k) for b in range(a, k)]
        blocks = [H[a * n:(a + 1) * n, b * n:(b + 1) * n] for a, b in self.pairs]
        blocks = [ca.triu(B) if a == b else B for (a, b), B in zip(self.pairs, blocks)]
        inputs = [x, origin, ell, fscale, pf, ps, mask]
        self.value = ca.Function("window_value", inputs, [v])
        self.grad = ca.Function("window_grad", inputs, [ca.gradient(v, x)])
        self.hess = ca.Function("window_hess", inputs + [lam_f], blocks)


def _output(fun, joints, status, iterations, scaled, fscale, rows, native, shared) -> SolverOutput:
    multipliers = fun.multipliers(scaled, fscale, rows)
    status = Status.array(status)
    failed = np.array([not s.ok and s is not Status.DEGENERATE for s in status])     # (diagnose reports those)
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
