r"""``sqp``: sequential quadratic programming, each QP solved by OSQP.

The problem is stated in joint coordinates, as for ``ipopt``:

.. math::

    \min_X \; f(X) + s(X) \quad \text{s.t.} \quad \ell \le c(X) \le u,

with :math:`f` the problem's objective (Eq. 4 by default, any objective term), :math:`s` its soft
terms (``BoneLengthPrior``, ...) and :math:`c` every constraint's
:meth:`~st_opt.constraints.Constraint.residual`, stacked in constraint order (equalities have
:math:`\ell = u`). The Lagrangian is :math:`\mathcal L = f + s + \mu^T c`.

Iteration k linearises the constraints at :math:`X_k` and solves, with OSQP,

.. math::

    \min_d \; \tfrac12 d^T W_k d + \nabla (f + s)(X_k)^T d \quad
    \text{s.t.} \quad \ell \le c(X_k) + J_c(X_k)\, d \le u,

where :math:`W_k = \nabla^2_{XX} \mathcal L(X_k, \mu_k)` is the exact Hessian of the Lagrangian:
the objective's Hessian (the 2H blocks of Eq. 4) plus each constraint's and soft term's curvature,
all derived from the terms' expressions (:mod:`st_opt.formulations.terms`), with their exact
sparsity patterns: nothing here knows a constraint class. The QP's multipliers are the next :math:`\mu_{k+1}`; they are
multipliers of the residual forms, with OSQP's sign convention (positive at an upper bound).

Regularisation
--------------
OSQP needs a convex QP, but :math:`W_k` can be indefinite (negative bone multipliers, the
curvature of a joint-angle constraint). Where the smallest eigenvalue of the (scaled) QP
Hessian is below :math:`10^{-8}` of its mean diagonal, :math:`\rho A_\mathcal{A}^T A_\mathcal{A}`
is added, with :math:`A_\mathcal{A}` the scaled rows of the equalities, of the inequalities
active in the previous QP and of the violated ones, and :math:`\rho` the smallest of 1, 10, 100
that makes it positive definite. On the rows the QP holds at a bound this term is constant, so
the step is that of the exact QP and its multipliers are recovered as
:math:`y + \rho A_\mathcal{A} d`. Near a minimiser that satisfies the second-order sufficient
conditions a large enough :math:`\rho` works (Finsler's lemma), so the iteration keeps Newton's
fast local convergence; the ladder stops at 100 to keep the QP well conditioned. Where no
:math:`\rho` suffices (far from a minimiser, with poor multipliers), the Hessian is shifted by a
multiple of the identity instead, lifting its smallest eigenvalue to :math:`10^{-2}` of its mean
diagonal: a damped, Levenberg-Marquardt-like step. Each QP is solved in scaled units: joint
offsets in units of a length scale (the median bone length), the objective over a curvature
scale, each constraint row by its CasADi scale (``casadi_multiplier_scale``, e.g.
:math:`1/L_j^2` for bone lengths).

Globalisation
-------------
A backtracking line search on the weighted :math:`\ell_1` exact penalty
:math:`\phi(X) = (f + s)(X) / f_s + \sum_i \nu_i r_i \,\mathrm{viol}_i(X)` (curvature scale
:math:`f_s`, row scales :math:`r_i`), with one penalty per row: at least 1.1 times that row's
scaled QP multiplier, which makes every QP step a descent direction of :math:`\phi`, and
otherwise halfway back to it from its previous value (Powell's rule), so that one large early
multiplier (a strongly active joint-angle limit) does not dominate every later line search.
When the full step is refused, a second-order correction (the same QP with its bounds shifted by
the constraints' curvature along the step, solved by the same OSQP object) is tried before
backtracking, against the Maratos effect. After a refused full step the next QP Hessian is
damped by :math:`10^{-2}` of its mean diagonal times the identity, ten times more after each
further refusal and ten times less after each accepted full step (gone below :math:`10^{-2}`):
near a solution full steps are taken and the exact Newton step returns.

Warm starts and OSQP
--------------------
The iteration starts from ``st`` where lengths are known (else ``ls``), via
:func:`~st_opt.solvers.ipopt.warm_start_point`, with least-squares multipliers there. Every QP
of a problem has the same sparsity pattern (fixed by the constraint structure), so one OSQP
object is set up once per call and reused: each QP only updates its values (``update``), and is
warm-started (``warm_start``) from the previous QP of the same frame: its duals, which carry
the active set, and its solution point re-expressed at the new iterate (zero after a full
step). OSQP runs to :math:`10^{-6}` and then polishes the solution on its active set, which
makes the steps exact enough for the tight KKT tolerances. (A zero row with bounds 0 = 0 is
appended to every QP so that OSQP always polishes: without an active row it skips polishing.)

Frames are independent QP sequences, evaluated together with numpy (one OSQP solve per frame
and iteration). With ``SharedLengths`` the whole sequence is one problem: the QP has every
frame's joints and the shared lengths, block-sparse (a block per frame plus the lengths), and
one line search. Frames with no joint seen by two views are not iterated on (the shared
diagnostics flag them ``DEGENERATE``).

Stopping
--------
A frame (or the sequence) has converged when, at :math:`(X_k, \mu_k)`:

* stationarity :math:`\|\nabla(f+s) + J_c^T \mu\|_\infty` relative to
  :math:`\max(\|\nabla (f+s)\|_\infty, 10^{-6}\|\beta\|_\infty)` (the measure of
  :func:`st_opt.diagnostics.general_kkt`) is at most ``tol``; with shared lengths also the
  gradient with respect to them, on the same scale;
* every scaled constraint violation :math:`r_i\,\mathrm{viol}_i` is at most ``tol``;
* complementarity: for each inequality, multiplier times scaled slack at most ``tol``
  (relative to the largest multiplier, at least 1).

The iterations reported are the QPs solved (second-order corrections are counted apart).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..exceptions import ProblemError
from ..formulations.constraints import Constraint
from ..formulations.terms import ObjectiveTerm
from .._warnings import Notice
from ..result import SolverOutput, Status
from ._shared import length_scales, objective_scales, row_scales, warm_start_point
from .base import Solver, register

__all__ = ["SQPSolver", "QP_STATUS_MAP"]

#: OSQP's statuses on what the SQP iteration does with the QP. ``None``: the step is used (an
#: inaccurate or unfinished QP solution still gives a step that the line search and the KKT test
#: judge); a Status: the frame stops there with that status.
QP_STATUS_MAP = {
    "solved": None,
    "solved inaccurate": None,
    "maximum iterations reached": None,
    "primal infeasible": Status.FAILED,            # linearised constraints inconsistent here (no proof
    "primal infeasible inaccurate": Status.FAILED,  # that the problem is infeasible)
    "dual infeasible": Status.NUMERICAL_ERROR,     # unbounded QP: impossible with a positive definite P
    "dual infeasible inaccurate": Status.NUMERICAL_ERROR,
    "problem non convex": Status.NUMERICAL_ERROR,  # the regularisation failed
    "run time limit reached": Status.MAX_ITERATIONS,
    "interrupted": Status.FAILED,
    "unsolved": Status.FAILED,
}

_OSQP_SETTINGS = dict(verbose=False, polishing=True, warm_starting=True, eps_abs=1e-6, eps_rel=1e-6,
                      eps_prim_inf=1e-9, eps_dual_inf=1e-9, check_termination=5, polish_refine_iter=5)
_RHO_LADDER = (1.0, 10.0, 100.0)   # augmentation weights tried on the scaled QP
_DAMPING = 1e-2                    # smallest eigenvalue of a damped QP Hessian, relative to its mean diagonal
_PD_TOL = 1e-8                     # smallest eigenvalue accepted, relative to the mean diagonal
_ARMIJO = 1e-4
_LM_MIN, _LM_UP, _LM_DOWN = 1e-2, 10.0, 0.1   # adaptive damping: first value, growth on a cut step, decay
_MIN_STEP = 1e-10


@register
class SQPSolver(Solver):
    """``sqp``: SQP with exact Hessians, an l1-merit line search and OSQP for the QPs.

    Supports every constraint and every objective term (their derivatives and Lagrangian Hessians
    come from their expressions), single-frame and multi-frame; terms with variables shared by all
    frames (``SharedLengths``) make one QP over the whole sequence. See the module documentation
    for the method.

    Options
    -------
    max_iterations : int, default 50
        QPs per frame (per sequence with ``SharedLengths``).
    tol : float, default 1e-9
        KKT tolerance: relative stationarity, scaled feasibility and complementarity.
    warm_start : {"st", "ls"}, default "st"
        Starting point: ``st`` (3 steps) where lengths are fixed, else ``ls`` (as for ``ipopt``).
    qp_max_iterations : int, default 4000
        OSQP's iteration limit per QP.
    """

    name = "sqp"
    supported_constraints = (Constraint,)
    supported_objectives = (ObjectiveTerm,)
    kkt_tolerance = {"stationarity": 1e-6, "feasibility": 1e-6}

    def run(self, problem, max_iterations=50, tol=1e-9, warm_start="st", qp_max_iterations=4000) -> SolverOutput:
        _check_count(max_iterations, "max_iterations")
        _check_count(qp_max_iterations, "qp_max_iterations")
        if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating)) or not 0 < tol < 1:
            raise ProblemError(f"tol: expected a number in (0, 1), got {tol!r}")
        if warm_start not in ("st", "ls"):
            raise ProblemError(f"warm_start: expected 'st' or 'ls', got {warm_start!r}")
        start, shared0 = warm_start_point(problem, warm_start)
        model = _Model(problem, start, shared0)
        iteration = _SQP(model, float(tol), int(max_iterations), int(qp_max_iterations))
        return iteration.run(start, shared0)


def _check_count(value, name):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ProblemError(f"{name}: expected a positive integer, got {value!r}")


# -- the model: values, derivatives and Hessians in joint coordinates ----------------------------

class _Model:
    """Objective, constraints and their derivatives for any subset of a problem's frames, all derived
    from the problem's terms (nothing here knows a constraint class).

    Joint arrays are (F', J, 3); stacked residuals (F', m) in constraint order; Jacobians
    (F', m, 3J) with joint-major columns ``3*i + axis``; shared variables (s,).
    """

    def __init__(self, problem, start, shared0):
        from ..diagnostics import gradient_scale
        self.problem = problem
        self.skeleton = problem.skeleton
        self.constraints = list(problem.constraints)
        self.objective_terms = list(problem.objective_terms)
        sizes = [c.size() for c in self.constraints]
        self.slices = []
        offset = 0
        for size in sizes:
            self.slices.append(slice(offset, offset + size))
            offset += size
        self.m = offset
        self.J = problem.n_joints
        self.n = 3 * self.J
        self.n_shared = sum(t.shared_size() for t in problem.terms)
        lo = [c.bounds()[0] for c in self.constraints]
        hi = [c.bounds()[1] for c in self.constraints]
        self.lower = np.concatenate(lo) if lo else np.zeros(0)
        self.upper = np.concatenate(hi) if hi else np.zeros(0)
        self.equality = self.lower == self.upper
        self.gradient_scale = gradient_scale(problem, start)               # (F,) of relative stationarity
        # Scales (shared with ipopt): a length scale and a curvature scale per frame, row scales per row.
        self.ell = length_scales(problem, start)
        self.fscale = objective_scales(problem, start, self.ell)
        rows = row_scales(problem, start, shared0, self.ell)
        self.row_scale = np.concatenate(rows, axis=1) if rows else np.zeros((problem.n_frames, 0))

    def _terms(self, idx, which):
        return which if idx is None else [t.subset(idx) for t in which]

    def objective(self, X, idx=None):
        """The objective up to a constant per frame (each term's ``relative_value``), shape (F',)."""
        return sum(t.relative_value(X) for t in self._terms(idx, self.objective_terms))

    def gradient(self, X, idx=None):
        """Gradient of the objective, shape (F', 3J)."""
        return sum(t.gradient(X) for t in self._terms(idx, self.objective_terms)).reshape(X.shape[0], self.n)

    def residual(self, X, idx=None, shared=None):
        F = X.shape[0]
        parts = [c.residual(X, shared if c.shared_size() else None) for c in self._terms(idx, self.constraints)]
        return np.concatenate(parts, axis=1) if parts else np.zeros((F, 0))

    def jacobian(self, X, idx=None, shared=None):
        """Jacobians with respect to the joints (F', m, 3J) and the shared variables (F', m, s)."""
        F = X.shape[0]
        jx, js = [], []
        for c in self._terms(idx, self.constraints):
            sh = shared if c.shared_size() else None
            jx.append(c.jacobian(X, sh).reshape(F, c.size(), self.n))
            js.append(c.shared_jacobian(X, sh) if c.shared_size() else np.zeros((F, c.size(), self.n_shared)))
        jx = np.concatenate(jx, axis=1) if jx else np.zeros((F, 0, self.n))
        js = np.concatenate(js, axis=1) if js else np.zeros((F, self.m, self.n_shared))
        return jx, js

    def violation(self, c):
        """Per-row violation of the bounds (>= 0), shape like ``c``."""
        return np.maximum(np.maximum(self.lower - c, c - self.upper), 0.0)

    def hessian(self, X, mu, idx=None, shared=None):
        """The Hessian of the Lagrangian :math:`f + \\mu^T c`: blocks ``xx`` (F', 3J, 3J), ``xs``
        (F', 3J, s) and ``ss`` (F', s, s), for multipliers ``mu`` (F', m)."""
        F = X.shape[0]
        W = sum(t.hessian(X) for t in self._terms(idx, self.objective_terms))
        Wxs, Wss = np.zeros((F, self.n, self.n_shared)), np.zeros((F, self.n_shared, self.n_shared))
        for c, sl in zip(self._terms(idx, self.constraints), self.slices):
            xx, xs, ss = c.lagrangian_hessian(X, mu[:, sl], shared if c.shared_size() else None)
            W = W + xx
            if c.shared_size():
                Wxs, Wss = Wxs + xs, Wss + ss
        return 0.5 * (W + W.transpose(0, 2, 1)), Wxs, Wss

    def patterns(self):
        """Structural non-zeros, from the terms' derived sparsity: which coordinates (m, 3J) and shared
        variables (m, s) each row depends on, and the Lagrangian Hessian's blocks (3J, 3J), (3J, s), (s, s)."""
        n, s = self.n, self.n_shared
        ax, ash = np.zeros((self.m, n), dtype=bool), np.zeros((self.m, s), dtype=bool)
        hxx, hxs, hss = np.zeros((n, n), dtype=bool), np.zeros((n, s), dtype=bool), np.zeros((s, s), dtype=bool)

        def mark(target, pattern):
            rows, cols, _ = pattern
            target[rows, cols] = True
        for t in self.objective_terms:
            hess = t.compiled().hessians.patterns
            mark(hxx, hess[0])
            if t.shared_size():
                mark(hxs, hess[1])
                mark(hss, hess[2])
        for c, sl in zip(self.constraints, self.slices):
            jac, hess = c.compiled().jacobians.patterns, c.compiled().hessians.patterns
            mark(ax[sl], jac[0])
            mark(hxx, hess[0])
            if c.shared_size():
                mark(ash[sl], jac[1])
                mark(hxs, hess[1])
                mark(hss, hess[2])
        return ax, ash, hxx, hxs, hss

    def least_squares_multipliers(self, X, g, jx, c, idx=None):
        """Multipliers minimising the stationarity residual over the equalities and the inequalities
        within 1e-6 (scaled) of a bound or beyond it (:func:`st_opt.diagnostics.least_squares_multipliers`);
        wrong-signed inequality ones are set to 0."""
        from ..diagnostics import least_squares_multipliers
        r = self.row_scale if idx is None else self.row_scale[idx]
        sc = r * c
        at_hi = sc >= r * self.upper - 1e-6
        at_lo = sc <= r * self.lower + 1e-6
        equality = np.broadcast_to(self.equality, c.shape)
        sign = np.where(equality | (at_hi & at_lo), 0.0, np.where(at_hi, 1.0, -1.0))
        return least_squares_multipliers(g, jx, equality | at_hi | at_lo, sign)


# -- sparsity patterns -----------------------------------------------------------------------------

class _Pattern:
    """A fixed sparsity pattern: entries (rows, cols) in a chosen order, and their CSC order."""

    def __init__(self, rows, cols, shape):
        self.rows, self.cols, self.shape = np.asarray(rows), np.asarray(cols), shape
        self.order = np.lexsort((self.rows, self.cols))
        counts = np.bincount(self.cols, minlength=shape[1])
        self.indptr = np.concatenate([[0], np.cumsum(counts)])
        self.indices = self.rows[self.order]

    def data(self, values):
        """Values given in entry order, in CSC order."""
        return np.ascontiguousarray(values[..., self.order])

    def matrix(self, values):
        return sp.csc_matrix((self.data(values), self.indices.copy(), self.indptr.copy()), shape=self.shape)


def _frame_patterns(model):
    """Per-frame patterns: the upper triangle of W (the Lagrangian Hessian, plus the augmentation's
    J^T J of every row) and the Jacobian's entries; from the terms' derived sparsity."""
    ax, _, hxx, _, _ = model.patterns()
    coord = hxx | np.eye(model.n, dtype=bool)
    for row in ax:                                     # each row's J^T J term
        coord |= np.outer(row, row)
    pr, pc = np.nonzero(np.triu(coord))
    ar, ac = np.nonzero(ax)
    return (pr, pc), (ar, ac)


# -- QPs -------------------------------------------------------------------------------------------

class _QP:
    """One OSQP object for every QP of a fixed sparsity pattern; values are updated between solves.

    A zero row with bounds 0 = 0 is appended to the constraints. OSQP counts it as active, so it
    always polishes the solution on its active set (it otherwise skips polishing, and prints a
    notice to stdout, whenever no constraint is active, leaving only the ADMM accuracy).
    """

    def __init__(self, p_entries, a_entries, n, m, settings):
        self.P = _Pattern(p_entries[0], p_entries[1], (n, n))
        self.A = _Pattern(np.append(a_entries[0], m), np.append(a_entries[1], 0), (m + 1, n))
        self.m, self.settings = m, settings
        self.solver = None

    def load(self, Pvals, Avals, q, l, u):
        """Set the QP's values (the first call sets OSQP up, later ones update it)."""
        import osqp
        Avals, l, u = np.append(Avals, 0.0), np.append(l, 0.0), np.append(u, 0.0)
        if self.solver is None:
            self.solver = osqp.OSQP()
            self.solver.setup(self.P.matrix(Pvals), q, self.A.matrix(Avals), l, u, **self.settings)
        else:
            self.solver.update(Px=self.P.data(Pvals), Ax=self.A.data(Avals), q=q, l=l, u=u)

    def bounds(self, l, u):
        """Change only the bounds (the factorisation is kept)."""
        self.solver.update(l=np.append(l, 0.0), u=np.append(u, 0.0))

    def solve(self, x0, y0):
        """Solve from the primal and dual warm start ``x0``, ``y0``; returns (x, y, status, info)
        with status None when the step may be used (see QP_STATUS_MAP)."""
        self.solver.warm_start(x=x0, y=np.append(y0, 0.0))
        res = self.solver.solve(raise_error=False)
        x, y = np.array(res.x), np.array(res.y)[:self.m]
        status = QP_STATUS_MAP.get(res.info.status, Status.FAILED)
        if status is None and not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            status = Status.NUMERICAL_ERROR
        return x, y, status, res.info


def _positive_definite(M, floor):
    """Per matrix of the stack M (F, n, n): whether its smallest eigenvalue is at least ``floor`` (F,).
    One batched Cholesky of M - floor I when all pass (the common case), eigenvalues otherwise."""
    n = M.shape[-1]
    shifted = M - floor[:, None, None] * np.eye(n)
    try:
        np.linalg.cholesky(shifted)
        return np.ones(len(M), dtype=bool)
    except np.linalg.LinAlgError:
        return np.linalg.eigvalsh(shifted)[:, 0] > 0


def _regularise(P, A, aug):
    """Make the scaled QP Hessians (F, n, n) positive definite (see the module notes).

    Returns the matrices used, the augmentation weight rho per frame (0 where none was needed)
    and the identity shift delta per frame (0 unless no augmentation sufficed).
    """
    F, n, _ = P.shape
    rho, delta = np.zeros(F), np.zeros(F)
    floor = _PD_TOL * np.einsum("fii->f", P) / n
    todo = np.nonzero(~_positive_definite(P, floor))[0]
    if not todo.size:
        return P, rho, delta
    P = P.copy()
    Aa = A[todo] * aug[todo, :, None]
    AtA = np.matmul(Aa.transpose(0, 2, 1), Aa)
    left = np.arange(len(todo))
    for weight in _RHO_LADDER:
        trial = P[todo[left]] + weight * AtA[left]
        ok = _positive_definite(trial, floor[todo[left]])
        P[todo[left[ok]]] = trial[ok]
        rho[todo[left[ok]]] = weight
        left = left[~ok]
        if not left.size:
            return P, rho, delta
    # W is not positive definite on the null space of the active rows: a damped step, P + delta I
    # with the smallest eigenvalue lifted to _DAMPING times the mean diagonal (no augmentation).
    rest = todo[left]
    lam = np.linalg.eigvalsh(P[rest])[:, 0]
    delta[rest] = _DAMPING * floor[rest] / _PD_TOL - lam
    diag = np.arange(n)
    P[rest[:, None], diag, diag] += delta[rest, None]
    return P, rho, delta


def _penalties(previous, y, y_true):
    """Per-row l1 penalties: at least 1.1 times the QP multipliers (which makes the QP step a
    descent direction of the merit), otherwise halfway back from their previous value (Powell's
    rule, so that one large early multiplier does not dominate every later line search)."""
    need = 1.1 * np.maximum(np.abs(y), np.abs(y_true)) + 1e-12
    return np.maximum(need, 0.5 * (previous + need))


def _augmented_rows(model, y_prev, cs, r):
    """Rows that the augmentation may use: equalities, inequalities with a multiplier in the
    previous QP, and violated inequalities (F, m)."""
    return model.equality[None] | (np.abs(y_prev) > 0) | (cs > r * model.upper) | (cs < r * model.lower)


# -- the iteration ---------------------------------------------------------------------------------

class _SQP:
    """Options, patterns and KKT measures shared by both loops (frames alone, or the sequence)."""

    def __init__(self, model, tol, max_iterations, qp_max_iterations):
        self.model, self.tol, self.max_iterations = model, tol, max_iterations
        self.settings = dict(_OSQP_SETTINGS, max_iter=qp_max_iterations)
        (self.pr, self.pc), (self.ar, self.ac) = _frame_patterns(model)

    def measures(self, mu, idx, g, jx, js, c):
        """Relative stationarity, scaled feasibility and complementarity per frame (see the module
        notes), and the relative stationarity in the shared variables (None without them)."""
        model = self.model
        F = len(idx)
        r = model.row_scale[idx]
        grad_scale = np.maximum(np.max(np.abs(g), axis=1), model.gradient_scale[idx])
        resid = g + np.matmul(jx.transpose(0, 2, 1), mu[..., None])[..., 0]
        stat = np.max(np.abs(resid), axis=1) / grad_scale
        if not model.m:
            return stat, np.zeros(F), np.zeros(F), None
        feas = (r * model.violation(c)).max(axis=1)
        y = mu / (model.fscale[idx, None] * r)                                   # scaled multipliers
        with np.errstate(invalid="ignore"):                                      # infinite bounds: no slack term
            comp_rows = np.maximum(np.nan_to_num(np.maximum(y, 0.0) * np.abs(r * (model.upper - c))),
                                   np.nan_to_num(np.maximum(-y, 0.0) * np.abs(r * (c - model.lower))))
        comp = (comp_rows * ~model.equality).max(axis=1) / np.maximum(np.abs(y).max(axis=1), 1.0)
        shared_stat = None
        if model.n_shared:
            gs = np.einsum("fms,fm->s", js, mu)                                  # dL / d(shared)
            shared_stat = float(np.max(np.abs(gs)) / np.max(grad_scale))
        return stat, feas, comp, shared_stat

    def run(self, start, shared0) -> SolverOutput:
        return (_Sequence if self.model.n_shared else _Frames)(self).run(start, shared0)


def _finite(*arrays):
    """Per frame, whether every array (leading frame axis) is finite."""
    out = None
    for a in arrays:
        ok = np.all(np.isfinite(a.reshape(a.shape[0], int(np.prod(a.shape[1:])))), axis=1)
        out = ok if out is None else out & ok
    return out


class _Frames:
    """Independent frames: a QP sequence per frame, one OSQP object for every frame's QPs."""

    def __init__(self, sqp):
        self.sqp, self.model = sqp, sqp.model
        self.qp = _QP((sqp.pr, sqp.pc), (sqp.ar, sqp.ac), self.model.n, self.model.m, sqp.settings)

    def run(self, start, shared0) -> SolverOutput:
        sqp, model, qp = self.sqp, self.model, self.qp
        F, J, n, m = model.problem.n_frames, model.J, model.n, model.m
        tol = sqp.tol
        X = np.array(start, dtype=float)
        g, (jx, _), c = model.gradient(X), model.jacobian(X), model.residual(X)
        mu = model.least_squares_multipliers(X, g, jx, c) if m else np.zeros((F, 0))
        status = Status.array(Status.MAX_ITERATIONS, F)
        native = np.full(F, "max_iterations", dtype=object)
        iterations, qp_iterations = np.zeros(F, dtype=int), np.zeros(F, dtype=int)
        soc_steps, augmented, damped = np.zeros(F, dtype=int), np.zeros(F, dtype=int), np.zeros(F, dtype=int)
        nu = np.zeros((F, m))                              # merit penalties per row (scaled units)
        levenberg = np.zeros(F)                            # damping, relative to the mean diagonal
        x_warm = np.zeros((F, n))                          # previous QP's solution point, relative to X
        y_warm = mu / (model.fscale[:, None] * model.row_scale) if m else np.zeros((F, 0))
        # frames with no joint that two views observe are not determined: left to the shared
        # diagnostics, which flag them DEGENERATE, and not iterated on
        degenerate = ~model.problem.determined_joints().any(axis=1)
        status[degenerate], native[degenerate] = Status.DEGENERATE, "degenerate"
        active = np.nonzero(~degenerate)[0]
        for k in range(sqp.max_iterations + 1):
            idx = active
            Xa = X[idx]
            g, (jx, _), c = model.gradient(Xa, idx), model.jacobian(Xa, idx), model.residual(Xa, idx)
            bad = ~_finite(Xa, g, jx, c, mu[idx])
            stat, feas, comp, _ = sqp.measures(mu[idx], idx, g, jx, None, c)
            done = (stat <= tol) & (feas <= tol) & (comp <= tol) & ~bad
            status[idx[done]], native[idx[done]] = Status.SOLVED, "converged"
            status[idx[bad]], native[idx[bad]] = Status.NUMERICAL_ERROR, "non-finite values"
            keep = ~done & ~bad
            idx, Xa, g, jx, c = idx[keep], Xa[keep], g[keep], jx[keep], c[keep]
            if idx.size == 0 or k == sqp.max_iterations:
                break
            # the scaled QP of every frame
            r, ell, fs = model.row_scale[idx], model.ell[idx], model.fscale[idx]
            W = model.hessian(Xa, mu[idx], idx)[0]
            P = W * (ell**2 / fs)[:, None, None]
            q = g * (ell / fs)[:, None]
            A = jx * (r * ell[:, None])[..., None]
            cs = r * c
            l, u = r * model.lower - cs, r * model.upper - cs
            aug = _augmented_rows(model, y_warm[idx], cs, r)
            P, rho, delta = _regularise(P, A, aug)
            if levenberg[idx].any():               # adaptive damping after refused steps
                scale = np.einsum("fii->f", P) / n
                P = P + (levenberg[idx] * scale)[:, None, None] * np.eye(n)
                delta = delta + levenberg[idx] * scale
            augmented[idx] += rho > 0
            damped[idx] += delta > 0
            Pv, Av = P[:, sqp.pr, sqp.pc], A[:, sqp.ar, sqp.ac]
            step, y = np.zeros((len(idx), n)), np.zeros((len(idx), m))
            stopped = np.zeros(len(idx), dtype=bool)
            for t, f in enumerate(idx):
                qp.load(Pv[t], Av[t], q[t], l[t], u[t])
                step[t], y[t], st, info = qp.solve(x_warm[f], y_warm[f])
                qp_iterations[f] += info.iter
                if st is not None:
                    status[f], native[f], stopped[t] = st, f"qp: {info.status}", True
            iterations[idx] += 1
            # multipliers of the unaugmented QP: y + rho A d on the rows held at a bound
            Ad = np.einsum("fmn,fn->fm", A, step)
            y_true = y + (rho[:, None] * Ad) * (aug & (model.equality[None] | (y != 0)))
            nu[idx] = _penalties(nu[idx], y, y_true)
            go = ~stopped
            idx = idx[go]
            if not idx.size:                       # every remaining frame stopped on its QP
                active = idx
                continue
            alpha, X_new, soc = self._line_search(X[idx], idx, step[go], q[go], cs[go], Ad[go], l[go], u[go],
                                                  nu[idx], Pv[go], Av[go], y[go])
            soc_steps[idx] += soc
            levenberg[idx] = np.where(alpha == 1.0, levenberg[idx] * _LM_DOWN,
                                      np.maximum(levenberg[idx] * _LM_UP, _LM_MIN))
            levenberg[idx] = np.where(levenberg[idx] < _LM_MIN, 0.0, levenberg[idx])
            failed = alpha == 0
            status[idx[failed]], native[idx[failed]] = Status.FAILED, "line search failed"
            ok = ~failed
            moved = idx[ok]
            x_warm[moved] = step[go][ok] - (X_new[ok] - X[moved]).reshape(len(moved), n) / model.ell[moved, None]
            X[moved] = X_new[ok]
            target = y_true[go][ok] * (model.fscale[moved, None] * model.row_scale[moved])
            mu[moved] += alpha[ok, None] * (target - mu[moved])
            y_warm[moved] = y_true[go][ok]
            active = moved
        bad = np.array([not s.ok for s in status]) & ~degenerate
        notices = []
        if bad.any():
            notices.append(Notice(f"sqp: {{count}} of {{total}} frame(s) did not converge ({sorted(set(native[bad]))}; frames "
                                  f"{{frames}}); their last iterate is returned and flagged", np.flatnonzero(bad)))
        extras = {"sqp_status": native, "qp_iterations": qp_iterations, "second_order_corrections": soc_steps,
                  "augmented_iterations": augmented, "damped_iterations": damped}
        return SolverOutput(joints=X, status=status, iterations=iterations, multipliers=mu if m else None,
                            kkt_multipliers=True, extras=extras, notices=notices)

    def _merit(self, Xt, frames, nu):
        """Objective (scaled) and weighted l1 violation per frame, and the residuals."""
        model = self.model
        ct = model.residual(Xt, frames)
        theta = (nu * model.row_scale[frames] * model.violation(ct)).sum(axis=1)
        return model.objective(Xt, frames) / model.fscale[frames], theta, ct

    def _line_search(self, X0, idx, step, q, cs, Ad, l, u, nu, Pv, Av, y):
        """Backtracking on the l1 merit, per frame, with a second-order correction tried before the
        first cut. Returns the step lengths (0: failed), the new joints and the corrections used."""
        model = self.model
        F = len(idx)
        ell, r = model.ell[idx], model.row_scale[idx]
        d = step.reshape(F, model.J, 3) * ell[:, None, None]
        f0, th0, _ = self._merit(X0, idx, nu)
        phi0 = f0 + th0
        slope = np.minimum(np.einsum("fn,fn->f", q, step) - th0, 0.0)
        slack = 10.0 * np.finfo(float).eps * np.maximum(np.abs(f0), 1.0)     # rounding of the merit
        alpha, soc = np.ones(F), np.zeros(F, dtype=int)
        X_new = X0 + d
        ft, tht, ct = self._merit(X_new, idx, nu)
        accepted = ft + tht <= phi0 + _ARMIJO * slope + slack
        for t in np.nonzero(~accepted)[0]:        # second-order correction: bounds shifted by the
            e = r[t] * ct[t] - cs[t] - Ad[t]      # constraints' curvature along the step
            self.qp.load(Pv[t], Av[t], q[t], l[t] - e, u[t] - e)
            xs, _, st, _ = self.qp.solve(step[t], y[t])
            if st is not None:
                continue
            Xs = X0[t] + xs.reshape(model.J, 3) * ell[t]
            fs_, ths, _ = self._merit(Xs[None], idx[t:t + 1], nu[t:t + 1])
            if fs_[0] + ths[0] <= phi0[t] + _ARMIJO * slope[t] + slack[t]:
                X_new[t], accepted[t], soc[t] = Xs, True, 1
        pending = np.nonzero(~accepted)[0]
        while pending.size:
            alpha[pending] *= 0.5
            low = alpha[pending] < _MIN_STEP
            alpha[pending[low]] = 0.0
            X_new[pending[low]] = X0[pending[low]]
            pending = pending[~low]
            if not pending.size:
                break
            Xt = X0[pending] + alpha[pending, None, None] * d[pending]
            ft, tht, _ = self._merit(Xt, idx[pending], nu[pending])
            good = ft + tht <= phi0[pending] + _ARMIJO * alpha[pending] * slope[pending] + slack[pending]
            X_new[pending[good]] = Xt[good]
            pending = pending[~good]
        return alpha, X_new, soc


class _Sequence:
    """Frames coupled by shared variables: one QP over the whole sequence per iteration.

    Its variables are every frame's joint offsets and the shared lengths, in one length unit; the
    objective is the sum over frames over one curvature scale. The QP Hessian is block-diagonal (a
    block per frame), plus the shared block and, when augmented, the frame-shared couplings of
    :math:`\\rho A^T A`; positive definiteness is checked block-wise (each frame's block, then the
    Schur complement of the shared block).
    """

    def __init__(self, sqp):
        self.sqp = sqp
        model = self.model = sqp.model
        F, n, m, s = model.problem.n_frames, model.n, model.m, model.n_shared
        model.ell = np.full(F, float(np.median(model.ell)))
        model.fscale = np.full(F, float(np.mean(model.fscale)))
        ax, ash, _, hxs, hss = model.patterns()
        cross = hxs | ((ax.T.astype(int) @ ash.astype(int)) > 0)                  # (3J, s): Hessian and J^T J
        shared_pat = np.eye(s, dtype=bool) | hss | ((ash.T.astype(int) @ ash.astype(int)) > 0)
        self.cr, self.cc = np.nonzero(cross)
        self.dr, self.dc = np.nonzero(np.triu(shared_pat))
        self.sr, self.sc = np.nonzero(ash)
        fr = np.arange(F)[:, None]
        base = n * F
        rows = np.concatenate([(sqp.pr + n * fr).ravel(), (self.cr + n * fr).ravel(), base + self.dr])
        cols = np.concatenate([(sqp.pc + n * fr).ravel(), np.broadcast_to(base + self.cc, (F, len(self.cc))).ravel(),
                               base + self.dc])
        arows = np.concatenate([(sqp.ar + m * fr).ravel(), (self.sr + m * fr).ravel()])
        acols = np.concatenate([(sqp.ac + n * fr).ravel(), np.broadcast_to(base + self.sc, (F, len(self.sc))).ravel()])
        self.qp = _QP((rows, cols), (arows, acols), base + s, m * F, sqp.settings)

    def _merit(self, X, sh, nu):
        model = self.model
        c = model.residual(X, None, sh)
        theta = float((nu * model.row_scale * model.violation(c)).sum())
        return float(model.objective(X).sum() / model.fscale[0]), theta, c

    def run(self, start, shared0) -> SolverOutput:
        sqp, model, qp = self.sqp, self.model, self.qp
        F, J, n, m, s = model.problem.n_frames, model.J, model.n, model.m, model.n_shared
        tol, ell, fs, r = sqp.tol, model.ell[0], model.fscale[0], model.row_scale
        base = n * F
        X, sh = np.array(start, dtype=float), np.array(shared0, dtype=float)
        g, (jx, js), c = model.gradient(X), model.jacobian(X, None, sh), model.residual(X, None, sh)
        mu = model.least_squares_multipliers(X, g, jx, c)
        x_warm, y_warm = np.zeros(base + s), mu / (fs * r)
        st, native = Status.MAX_ITERATIONS, "max_iterations"
        it = qp_it = soc_steps = augmented = damped = 0
        nu = np.zeros((F, m))                              # merit penalties per row (scaled units)
        levenberg = 0.0                                    # damping, relative to the mean diagonal
        for k in range(sqp.max_iterations + 1):
            g, (jx, js), c = model.gradient(X), model.jacobian(X, None, sh), model.residual(X, None, sh)
            if not (_finite(X, g, jx, js, c, mu).all() and np.all(np.isfinite(sh))):
                st, native = Status.NUMERICAL_ERROR, "non-finite values"
                break
            stat, feas, comp, shared_stat = sqp.measures(mu, np.arange(F), g, jx, js, c)
            if max(stat.max(), feas.max(), comp.max(), shared_stat) <= tol:
                st, native = Status.SOLVED, "converged"
                break
            if k == sqp.max_iterations:
                break
            W, Wxs, Wss = model.hessian(X, mu, shared=sh)
            P, Pxs, Pss = W * (ell**2 / fs), Wxs * (ell**2 / fs), Wss.sum(axis=0) * (ell**2 / fs)
            q = np.concatenate([(g * (ell / fs)).ravel(), np.zeros(s)])
            A, As = jx * (r * ell)[..., None], js * (r * ell)[..., None]
            cs = r * c
            l, u = (r * model.lower - cs).ravel(), (r * model.upper - cs).ravel()
            aug = _augmented_rows(model, y_warm, cs, r)
            B, C, D, rho, delta = _regularise_sequence(P, Pxs, Pss, A, As, aug)
            if levenberg:                           # adaptive damping after refused steps
                scale = (np.einsum("fii->", P) + np.trace(Pss)) / (F * n + s)
                B, D = B + levenberg * scale * np.eye(n), D + levenberg * scale * np.eye(s)
                delta += levenberg * scale
            augmented += rho > 0
            damped += delta > 0
            qp.load(np.concatenate([B[:, sqp.pr, sqp.pc].ravel(), C[:, self.cr, self.cc].ravel(), D[self.dr, self.dc]]),
                    np.concatenate([A[:, sqp.ar, sqp.ac].ravel(), As[:, self.sr, self.sc].ravel()]), q, l, u)
            x, y, fail, info = qp.solve(x_warm, y_warm.ravel())
            it += 1
            qp_it += info.iter
            if fail is not None:
                st, native = fail, f"qp: {info.status}"
                break
            y = y.reshape(F, m)
            Ad = np.einsum("fmn,fn->fm", A, x[:base].reshape(F, n)) + np.einsum("fms,s->fm", As, x[base:])
            y_true = y + rho * Ad * (aug & (model.equality[None] | (y != 0)))
            nu = _penalties(nu, y, y_true)
            # line search on the l1 merit of the whole sequence
            f0, th0, _ = self._merit(X, sh, nu)
            phi0 = f0 + th0
            slope = min(float(q @ x) - th0, 0.0)
            slack = 10.0 * np.finfo(float).eps * max(abs(f0), 1.0)
            d, ds = x[:base].reshape(F, J, 3) * ell, x[base:] * ell
            alpha, new = 1.0, None
            ft, tht, ct = self._merit(X + d, sh + ds, nu)
            if ft + tht <= phi0 + _ARMIJO * slope + slack:
                new = (X + d, sh + ds)
            else:                                   # second-order correction
                e = (r * ct - cs - Ad).ravel()
                qp.bounds(l - e, u - e)
                xs, _, fail_s, _ = qp.solve(x, y.ravel())
                if fail_s is None:
                    cand = (X + xs[:base].reshape(F, J, 3) * ell, sh + xs[base:] * ell)
                    fs_, ths, _ = self._merit(*cand, nu)
                    if fs_ + ths <= phi0 + _ARMIJO * slope + slack:
                        new, x = cand, xs
                        soc_steps += 1
                while new is None and alpha >= _MIN_STEP:
                    alpha *= 0.5
                    cand = (X + alpha * d, sh + alpha * ds)
                    ft, tht, _ = self._merit(*cand, nu)
                    if ft + tht <= phi0 + _ARMIJO * alpha * slope + slack:
                        new = cand
            if new is None:
                st, native = Status.FAILED, "line search failed"
                break
            levenberg = levenberg * _LM_DOWN if alpha == 1.0 else max(levenberg * _LM_UP, _LM_MIN)
            levenberg = 0.0 if levenberg < _LM_MIN else levenberg
            x_warm = (1.0 - alpha) * x
            X, sh = new
            mu = mu + alpha * (y_true * (fs * r) - mu)
            y_warm = y_true
        notices = []
        if not st.ok:
            notices.append(Notice(f"sqp: the sequence of {{count}} frames did not converge ({native}); its last "
                                  f"iterate is returned and every frame flagged", np.arange(F)))
        extras = {"sqp_status": np.full(F, native, dtype=object), "qp_iterations": np.full(F, qp_it),
                  "second_order_corrections": np.full(F, soc_steps), "augmented_iterations": np.full(F, augmented),
                  "damped_iterations": np.full(F, damped), "shared_lengths": sh}
        return SolverOutput(joints=X, status=Status.array(st, F), iterations=np.full(F, it), multipliers=mu,
                            kkt_multipliers=True, extras=extras, notices=notices)


def _regularise_sequence(P, Pxs, Pss, A, As, aug):
    """The sequence QP's Hessian blocks, positive definite: frame blocks B (F, n, n), frame-shared
    couplings C (F, n, s) and the shared block D (s, s); with rho and delta as in :func:`_regularise`
    (here one rho for the sequence). Positive definiteness is checked block-wise: every frame block,
    then the Schur complement of the shared block."""
    F, n, _ = P.shape
    s = Pss.shape[0]
    scale = (np.einsum("fii->", P) + np.trace(Pss)) / (F * n + s)
    floor = _PD_TOL * scale
    Aa, Asa = A * aug[..., None], As * aug[..., None]
    XtX = np.matmul(Aa.transpose(0, 2, 1), Aa)
    Xts = np.matmul(Aa.transpose(0, 2, 1), Asa)
    sts = np.einsum("fmi,fmj->ij", Asa, Asa)

    def positive(B, C, D):
        if not _positive_definite(B, np.full(F, floor)).all():
            return False
        schur = D - np.einsum("fni,fnj->ij", C, np.linalg.solve(B, C))
        return np.linalg.eigvalsh(0.5 * (schur + schur.T))[0] >= floor
    for rho in (0.0,) + _RHO_LADDER:
        B, C, D = P + rho * XtX, Pxs + rho * Xts, Pss + rho * sts
        if positive(B, C, D):
            return B, C, D, rho, 0.0
    # damped, without augmentation: lift the smallest eigenvalue of the blocks (exact when the frames and
    # the shared variables are not coupled by the Hessian, as for SharedLengths; grown until positive otherwise)
    delta = _DAMPING * scale - min(np.linalg.eigvalsh(P)[:, 0].min(), np.linalg.eigvalsh(Pss)[0] if s else np.inf)
    for _ in range(30):
        B, D = P + delta * np.eye(n), Pss + delta * np.eye(s)
        if positive(B, Pxs, D):
            break
        delta *= 2.0
    return B, Pxs, D, 0.0, delta
