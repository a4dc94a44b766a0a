r"""``lagrangian``: the paper's first-order primal-dual baseline on Eq. (8)-(9).

The Lagrangian algorithm of Chong & Zak (*An Introduction to Optimization*, the
Lagrangian algorithms for equality constraints) for

.. math::

    \min_b f(b) = \tfrac12 b^T A b - \beta^T b + d \quad (8)
    \qquad \text{s.t.} \quad h_j(b) = \|b_j\|^2 - L_j^2 = 0 \quad (9),

with the Lagrangian :math:`l(b, \lambda) = f(b) + \sum_j \lambda_j h_j(b)`, is a
gradient descent in b and a gradient ascent in :math:`\lambda`:

.. math::

    b \leftarrow b - \alpha\,(A b - \beta + 2 \Lambda b), \qquad
    \lambda_j \leftarrow \lambda_j + \rho_j\,(\|b_j\|^2 - L_j^2),

where :math:`\Lambda` repeats :math:`\lambda_j` on bone j's three coordinates.

Step sizes
----------
The official code's fixed :math:`\alpha = 2\cdot10^{-9}` suits only its own
units: A scales with the square of the pixel-per-length ratio and with the
weights, the lengths with the units of the calibration. Here both steps come
from the problem, per frame, so the iteration is invariant to the units:

* :math:`\alpha = \texttt{primal\_step} / \bar\mu`, with
  :math:`\bar\mu = \mu_{\max}(A) + 2 \max(0, \max_j \lambda_j)` an upper bound
  (Weyl) on the largest eigenvalue of the Lagrangian's Hessian
  :math:`A + 2\Lambda`, recomputed each iteration. A gradient step of
  :math:`1/\bar\mu` is the classical safe step of a quadratic of that curvature.
* :math:`\rho_j = \texttt{dual\_step} / (4 L_j^2\, u_j^T (A^{-1})_{jj} u_j)`,
  with :math:`u_j` the direction of bone j at the start. The denominator is the
  diagonal of :math:`-\nabla^2 \varphi = 4 D_b^T (A + 2\Lambda)^{-1} D_b`, the
  curvature of the dual function at :math:`\lambda = 0` with the bones at their
  target lengths: :math:`\rho` is a Jacobi-scaled dual ascent step, with units
  of A per squared length as it must be.

Why ``dual_step = 0.1``: in a linearised one-bone model the multiplier and the
bone's length form a damped oscillator, stable only for ``dual_step < 1``; the
coupling between bones and the spread of the eigenvalues of A (condition
numbers near 135 for the h36m skeleton) make larger values slow or unstable.
On virtual data (4 cameras, sigma 2-20 px) and the official vectors, 0.05-0.1
converge in the fewest iterations and 0.5 can fail. The method converges
linearly, at a rate set by the condition number of A. Measured iterations to
convergence (4 cameras on a circle, 100 frames per setting, seed 7): median 2398
/ max 3158 at sigma 2 px, 2516 / 4482 at 10 px, 2344 / 8695 at 20 px; 1816-3873
on the official vectors with noise (0 on the noise-free ones, whose :math:`b_0`
is already feasible). That is 10-20 ms per frame on the 2-core development
machine (measured while it was shared with other work): a baseline, not a
production method. Badly conditioned frames converge far more slowly and may
stop at ``max_iterations`` (flagged, with a warning).

Start and stopping
------------------
The iteration starts from the unconstrained minimiser :math:`b_0 = A^{-1}\beta`
with :math:`\lambda = 0` (``start="b0"``, the paper's setting and a start that
does not depend on ST), or from the ST solution with least-squares multipliers
(``start="st"``, about a third fewer iterations on virtual data).
A frame stops at the first iterate with

* stationarity :math:`\|A b - \beta + 2\Lambda b\|_\infty \le
  \max(\texttt{tol}\,\|A b - \beta\|_\infty, \epsilon)`: the relative measure
  that :attr:`st_opt.Result.kkt` reports, or the rounding level
  :math:`\epsilon = 3(J-1)\,\varepsilon_{\mathrm{mach}}\,\mu_{\max}(A)\,\bar L`
  of a gradient (one rounding of b moves :math:`A b` by about that much), which
  only matters where the gradient vanishes, for noise-free data; and
* feasibility :math:`\max_j |\|b_j\| - L_j| \le \texttt{feasibility\_tol}\,\bar L`,
  with :math:`\bar L` the frame's RMS bone length.

Converged frames are ``SOLVED`` with their iteration count and multipliers.
Frames that reach ``max_iterations`` return their last iterate as
``MAX_ITERATIONS`` (with a warning); frames whose iterates stop being finite
return the last finite iterate as ``NUMERICAL_ERROR``. The method proves no
global optimality (``lower_bound`` NaN, ``certified`` False); ``Result.kkt.min_eig``
tells whether the KKT point it found is the global optimum
(:math:`A + 2\Lambda \succeq 0`).
"""

from __future__ import annotations

import numpy as np

from ..exceptions import ProblemError
from ..formulations.constraints import BoneLengths
from .._warnings import Notice
from ..diagnostics import bone_length_multipliers
from ..result import SolverOutput, Status
from .base import Solver, register

__all__ = ["LagrangianIteration"]

_CHUNK = 1024   # frames per block: bounds the dense work arrays (1024 * 48 * 48 * 8 B = 19 MB for h36m)


@register
class LagrangianIteration(Solver):
    """``lagrangian``: first-order primal-dual iteration of Chong & Zak (the paper's baseline).

    Options
    -------
    max_iterations : int, default 50000
        Iterations per frame before giving up (status ``MAX_ITERATIONS``).
    tol : float, default 1e-8
        Relative stationarity at which a frame stops (see the module notes).
    feasibility_tol : float, default 1e-9
        Largest bone-length error at which a frame stops, relative to the frame's RMS
        bone length (2.5e-7 mm for a human skeleton in mm).
    primal_step : float, default 1.0
        :math:`\\alpha` times the bound on the largest eigenvalue of :math:`A + 2\\Lambda`; in (0, 2).
    dual_step : float, default 0.1
        :math:`\\rho_j` times the dual curvature of bone j (see the module notes); positive.
    start : {"b0", "st"}, default "b0"
        The unconstrained minimiser with zero multipliers, or the ST solution (3 steps)
        with least-squares multipliers.
    """

    name = "lagrangian"
    supported_constraints = (BoneLengths,)
    requires_bone_lengths = True
    parallel_frames = True
    kkt_tolerance = {"stationarity": 1e-6, "feasibility": 1e-6}

    def run(self, problem, max_iterations=50000, tol=1e-8, feasibility_tol=1e-9, primal_step=1.0,
            dual_step=0.1, start="b0") -> SolverOutput:
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
            raise ProblemError(f"max_iterations: expected a positive integer, got {max_iterations!r}")
        for name, value, lo, hi in (("tol", tol, 0.0, 1.0), ("feasibility_tol", feasibility_tol, 0.0, 1.0),
                                    ("primal_step", primal_step, 0.0, 2.0), ("dual_step", dual_step, 0.0, np.inf)):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not lo < value < hi:
                raise ProblemError(f"{name}: expected a number in ({lo:g}, {hi:g}), got {value!r}")
        if start not in ("b0", "st"):
            raise ProblemError(f"start: expected 'b0' or 'st', got {start!r}")

        red = problem.reduced
        L = problem.bone_lengths
        F, nb = L.shape
        if start == "b0":
            b_start = red.b0
            lam_start = np.zeros((F, nb))
        else:
            from .base import get_solver
            st = get_solver("st").run(problem, n_steps=3)
            b_start = problem.skeleton.bone_vectors(st.joints)
            lam_start = bone_length_multipliers(b_start, red.gradient(b_start))

        bones = np.empty((F, nb, 3))
        lam = np.empty((F, nb))
        iterations = np.empty(F, dtype=int)
        code = np.empty(F, dtype=int)
        for lo in range(0, F, _CHUNK):
            sl = slice(lo, min(F, lo + _CHUNK))
            bones[sl], lam[sl], iterations[sl], code[sl] = _iterate(
                red, sl, L[sl], b_start[sl], lam_start[sl], int(max_iterations), float(tol),
                float(feasibility_tol), float(primal_step), float(dual_step))

        status = np.array([_CODES[c] for c in code], dtype=object)
        messages, notices = [], []
        for c, what in ((1, f"did not converge within max_iterations={int(max_iterations)}; their last iterate "
                            f"is returned with status max_iterations"),
                        (2, "stopped on non-finite iterates; their last finite iterate is returned with status "
                            "numerical_error")):
            n_bad = int(np.count_nonzero(code == c))
            if n_bad:
                messages.append(f"method 'lagrangian': {n_bad} of {F} frame(s) {what}")
                notices.append(Notice(f"method 'lagrangian': {{count}} of {{total}} frame(s) {what} (frames {{frames}})",
                                      np.flatnonzero(code == c)))
        return SolverOutput(joints=red.joints(bones), status=status, iterations=iterations, multipliers=lam,
                            kkt_multipliers=True, message="; ".join(messages),
                            extras={"start": start}, notices=notices)


_CODES = {0: Status.SOLVED, 1: Status.MAX_ITERATIONS, 2: Status.NUMERICAL_ERROR}


def _dual_curvature(red, sl: slice, L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:math:`4 L_j^2 u_j^T (A^{-1})_{jj} u_j` per frame and bone, u_j the direction of b_j; (F, J-1)."""
    F, nb, _ = b.shape
    Ainv = red.dense_A_inv(sl).reshape(F, nb, 3, nb, 3)
    diag = np.arange(nb)
    blocks = Ainv[:, diag, :, diag, :].transpose(1, 0, 2, 3)          # (F, nb, 3, 3)
    norm = np.linalg.norm(b, axis=-1, keepdims=True)
    u = np.where(norm > 0, b / np.where(norm > 0, norm, 1.0), 1.0 / np.sqrt(3.0))
    return 4.0 * L**2 * np.einsum("fja,fjab,fjb->fj", u, blocks, u)


def _iterate(red, sl, L, b, lam, max_iterations, tol, feasibility_tol, primal_step, dual_step):
    """Run the iteration on the frames ``sl``; returns bones, multipliers, iterations and a code per frame.

    Codes: 0 converged, 1 iteration limit, 2 non-finite iterate (the last finite one is returned).
    """
    A = red.A[sl]
    F, n, _ = A.shape
    nb = n // 3
    b0 = red.b0[sl].reshape(F, n)
    b = np.array(b, dtype=float).reshape(F, n)
    lam = np.array(lam, dtype=float)
    mu_max = np.linalg.eigvalsh(A)[:, -1]                                  # largest eigenvalue of A
    scale = np.sqrt(np.mean(L**2, axis=1))                                 # RMS bone length
    rho = dual_step / _dual_curvature(red, sl, L, b.reshape(F, nb, 3))
    grad_floor = n * np.finfo(float).eps * mu_max * scale
    feas_tol = feasibility_tol * scale

    out_b, out_lam = b.copy(), lam.copy()
    out_it = np.full(F, max_iterations)
    out_code = np.ones(F, dtype=int)
    active = np.arange(F)                       # frames still iterating, and their data
    A_, b0_, L_, rho_, mu_, gf_, ft_ = A, b0, L, rho, mu_max, grad_floor, feas_tol
    prev_b, prev_lam = b, lam
    for k in range(max_iterations + 1):
        grad = np.matmul(A_, (b - b0_)[..., None])[..., 0]                # A b - beta, exactly A (b - b0)
        resid = grad + 2.0 * np.repeat(lam, 3, axis=1) * b                 # gradient of the Lagrangian in b
        sq = np.einsum("fja,fja->fj", b.reshape(-1, nb, 3), b.reshape(-1, nb, 3))
        h = sq - L_**2                                                     # Eq. (9) residuals
        feas = np.max(np.abs(np.sqrt(sq) - L_), axis=1)
        stat = np.max(np.abs(resid), axis=1)
        finite = np.isfinite(stat) & np.isfinite(feas) & np.all(np.isfinite(lam), axis=1)
        converged = finite & (feas <= ft_) & (stat <= np.maximum(tol * np.max(np.abs(grad), axis=1), gf_))
        stop = converged | ~finite | (k == max_iterations)
        if stop.any():
            ok = stop & finite
            out_b[active[ok]], out_lam[active[ok]] = b[ok], lam[ok]
            out_it[active[ok]] = k
            out_code[active[converged]] = 0
            nonfinite = ~finite
            out_b[active[nonfinite]], out_lam[active[nonfinite]] = prev_b[nonfinite], prev_lam[nonfinite]
            out_it[active[nonfinite]] = max(k - 1, 0)
            out_code[active[nonfinite]] = 2
            keep = ~stop
            if not keep.any():
                break
            active = active[keep]
            A_, b0_, L_, rho_, mu_, gf_, ft_ = A_[keep], b0_[keep], L_[keep], rho_[keep], mu_[keep], gf_[keep], ft_[keep]
            b, lam, resid, h = b[keep], lam[keep], resid[keep], h[keep]
        alpha = primal_step / (mu_ + 2.0 * np.maximum(np.max(lam, axis=1), 0.0))
        prev_b, prev_lam = b, lam
        b = b - alpha[:, None] * resid
        lam = lam + rho_ * h
    return out_b.reshape(F, nb, 3), out_lam, out_it, out_code
