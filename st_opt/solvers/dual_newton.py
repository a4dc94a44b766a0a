r"""``newton``: the exact optimum of Eq. (8)-(9) by maximising the Lagrangian dual.

For multipliers :math:`\lambda` with :math:`A + 2\Lambda \succ 0`, the dual function is

.. math::

    \varphi(\lambda) = \min_b \, l(b, \lambda)
    = -\tfrac12 \beta^T (A + 2\Lambda)^{-1} \beta - \lambda^T L + d,
    \qquad b(\lambda) = (A + 2\Lambda)^{-1} \beta,

with L the squared bone lengths. It is concave, its gradient is
:math:`h(b(\lambda)) - L` (Eq. 11), :math:`\|b_j\|^2 - L_j`, and its Hessian is
:math:`-4 D_b^T (A + 2\Lambda)^{-1} D_b`. The Newton step from :math:`\lambda = 0`
is therefore exactly the ST step of Eq. (14).

By weak duality :math:`\varphi(\lambda) \le f^\star` for every such :math:`\lambda`: a
lower bound on the *global* optimum. When :math:`b(\lambda)` is feasible and
:math:`f(b) - \varphi(\lambda)` is within tolerance, b is certified globally
optimal. We maximise :math:`\varphi` by damped Newton with a backtracking line
search that keeps :math:`A + 2\Lambda` positive definite and does not let
:math:`\varphi` decrease. Everything is computed in joint coordinates with the
tree factorisation of :class:`~st_opt.formulations.reduced.TreeFactorization`
(O(J) per frame), vectorised over frames; :math:`\varphi` is evaluated as
:math:`f(b(\lambda)) + \sum_j \lambda_j (\|b_j\|^2 - L_j)`, which avoids the
cancellation of the closed form.

If the dual optimum lies on the boundary of the positive-definite set (the
"hard case", where the relaxation has a duality gap), Newton cannot reach a
feasible :math:`b(\lambda)`: those frames are ``HARD_CASE`` (or
``MAX_ITERATIONS``) and not usable, unless ``fallback="ipopt"`` (the default)
finishes them with IPOPT from the ST solution, which makes them
``UNCERTIFIED``: a KKT point without a global certificate. Their ``lower_bound``
stays the valid bound :math:`\varphi(\lambda)` of the last iterate.

Frames with joints seen by fewer than two views are solved with the weak prior of
:mod:`st_opt.formulations.reduced`; the bound then holds for the regularised
problem, not Eq. (4), so they get no certificate and no lower bound.
"""

from __future__ import annotations

import numpy as np

from ..exceptions import ProblemError
from ..diagnostics import objective_floor
from ..formulations.constraints import BoneLengths
from ..formulations.reduced import TreeFactorization
from .._warnings import Notice
from ..result import SolverOutput, Status
from .base import Solver, get_solver, register

__all__ = ["DualNewton"]


@register
class DualNewton(Solver):
    """``newton``: certified exact solution through the Lagrangian dual.

    Options
    -------
    tol : float, default 1e-10
        Converged when every bone satisfies :math:`|\\,\\|b_j\\|^2 / L_j^2 - 1| \\le` tol.
    gap_tol : float, default 1e-9
        Certified when, in addition, :math:`f - \\varphi \\le` gap_tol :math:`\\max(|f|, f_0)`, with
        :math:`f_0` the objective of a 1e-3 px error in every observation.
    max_iterations : int, default 50
    fallback : {"ipopt", "none"}, default "ipopt"
        What finishes the frames Newton cannot certify.
    """

    name = "newton"
    supported_constraints = (BoneLengths,)
    kkt_tolerance = {"stationarity": 1e-6, "feasibility": 1e-6}
    requires_bone_lengths = True
    parallel_frames = True

    def run(self, problem, tol=1e-10, gap_tol=1e-9, max_iterations=50, fallback="ipopt") -> SolverOutput:
        if fallback not in ("ipopt", "none"):
            raise ProblemError(f"fallback: expected 'ipopt' or 'none', got {fallback!r}")
        for name, value in (("tol", tol), ("gap_tol", gap_tol)):
            if not (isinstance(value, (int, float)) and 0 < value < 1):
                raise ProblemError(f"{name}: expected a number in (0, 1), got {value!r}")
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
            raise ProblemError(f"max_iterations: expected a positive integer, got {max_iterations!r}")
        red = problem.reduced
        L2 = problem.bone_lengths ** 2
        F = problem.n_frames
        parts = [_maximise_dual(red, L2[sl], tol, int(max_iterations), sl.start)
                 for sl in (slice(a, min(F, a + _CHUNK)) for a in range(0, F, _CHUNK))]
        lam, b, phi, converged, stuck, iterations = (np.concatenate(v) for v in zip(*parts))
        F = problem.n_frames

        # A feasible point: each bone scaled to its exact length (the change is O(tol)).
        b_feasible = b * np.sqrt(L2 / np.einsum("fja,fja->fj", b, b))[..., None]
        f_feasible = red.value(b_feasible)
        scale = np.maximum(np.abs(f_feasible), objective_floor(problem))
        determined = problem.determined_joints().all(axis=1)
        certified = converged & (f_feasible - phi <= gap_tol * scale) & determined
        joints = red.joints(b_feasible)
        F = problem.n_frames
        status = Status.array(np.where(certified, "optimal", np.where(
            converged, "solved", np.where(stuck, "hard_case", "max_iterations"))))
        lower = np.where(determined, phi, np.nan)
        extras = {"dual_value": phi, "duality_gap": f_feasible - phi, "fallback": np.zeros(F, dtype=bool)}

        hard = ~converged
        notices = []
        if hard.any():
            then = "finished with ipopt (status 'uncertified')" if fallback == "ipopt" else "no certificate"
            if stuck.any():
                notices.append(Notice(f"newton: {{count}} frame(s) in the hard case (frames {{frames}}): {then}",
                                      np.flatnonzero(stuck)))
            if (hard & ~stuck).any():
                notices.append(Notice(f"newton: {{count}} frame(s) at the iteration limit (frames {{frames}}): {then}",
                                      np.flatnonzero(hard & ~stuck)))
            if fallback == "ipopt":
                idx = np.flatnonzero(hard)
                solver = get_solver("ipopt")
                out = solver.run(problem.subset(idx), **solver.defaults)
                notices += [n.remapped(idx) for n in out.notices]
                joints[idx] = out.joints
                lam[idx] = out.multipliers
                iterations[idx] += out.iterations
                fallback_status = Status.array(out.status)
                status[idx] = Status.array([Status.UNCERTIFIED if s.ok else s for s in fallback_status])
                extras["fallback"][idx] = True
                extras["duality_gap"][idx] = np.nan           # the gap was Newton's point's, not ipopt's
        message = "; ".join(n.text() for n in notices if n.message.startswith("newton"))
        return SolverOutput(joints=joints, status=status, iterations=iterations, multipliers=lam,
                            lower_bound=lower, certified=certified, extras=extras, message=message,
                            notices=notices)


def _primal(red, fac, frames):
    """b(lambda) and X(lambda) for a factorisation over ``frames``: :math:`M X = H \\hat X`."""
    rhs = np.matmul(red.H[frames], red.joint_minimisers[frames][..., None])
    X = fac.solve(rhs)[..., 0]
    return red.skeleton.bone_vectors(X), X


def _dual_value(red, frames, lam, b, X, L2):
    """:math:`\\varphi(\\lambda) = f(b(\\lambda)) + \\sum_j \\lambda_j (\\|b_j\\|^2 - L_j)`."""
    e = X - red.joint_minimisers[frames]
    He = np.matmul(red.H[frames], e[..., None])[..., 0]
    f = red.minimum[frames] + np.einsum("fja,fja->f", e, He)
    return f + np.einsum("fj,fj->f", lam, np.einsum("fja,fja->fj", b, b) - L2)


#: Frames per block: small enough that the per-iteration arrays stay in cache.
_CHUNK = 1024

#: An accepted step this small (after halving) means the iterates are pinned against the boundary
#: of the positive-definite set: the hard case.
_MIN_STEP = 2.0 ** -30


def _maximise_dual(red, L2, tol, max_iterations, first=0):
    """Damped Newton on the dual for frames ``first .. first + len(L2)`` of ``red``."""
    skel = red.skeleton
    F, nb = L2.shape
    lam = np.zeros((F, nb))
    every = np.arange(first, first + F)
    fac = TreeFactorization(red, lam, every)
    b, X = _primal(red, fac, every)
    phi = _dual_value(red, every, lam, b, X, L2)
    converged = np.zeros(F, dtype=bool)
    stuck = np.zeros(F, dtype=bool)
    iterations = np.zeros(F, dtype=int)
    k = np.arange(nb)
    for _ in range(max_iterations + 1):
        grad = np.einsum("fja,fja->fj", b, b) - L2                          # Eq. (11)
        converged |= np.max(np.abs(grad) / L2, axis=1) <= tol
        active = np.flatnonzero(~converged & ~stuck & (iterations < max_iterations))
        if active.size == 0:
            break
        # Newton direction: 4 D_b^T (A + 2 Lambda)^-1 D_b delta = grad, with
        # D_b^T (A + 2 Lambda)^-1 D_b = 1/2 R^T M^-1 R and R = S^T D_b.
        ba = b[active]
        R = np.zeros((active.size, skel.n_joints, 3, nb))
        R[:, skel.bones[k], :, k] = ba.transpose(1, 0, 2)
        R[:, skel.bone_parents[k], :, k] -= ba.transpose(1, 0, 2)          # (parent, bone) pairs are distinct
        N = 2.0 * fac.subset(active).quadratic_form(R)                     # 4 * 1/2 R^T M^-1 R
        with np.errstate(invalid="ignore"):
            try:
                delta = np.linalg.solve(N, grad[active][..., None])[..., 0]
            except np.linalg.LinAlgError:
                delta = np.stack([np.linalg.lstsq(n, g, rcond=None)[0] for n, g in zip(N, grad[active])])
        # Backtracking: keep A + 2 Lambda positive definite and phi from decreasing.
        step = np.ones(active.size)
        pending = np.arange(active.size)
        while pending.size and step[pending[0]] >= _MIN_STEP:
            frames = active[pending]
            trial = lam[frames] + step[pending, None] * delta[pending]
            fac_t = TreeFactorization(red, trial, first + frames)
            bt, Xt = _primal(red, fac_t, first + frames)
            phit = _dual_value(red, first + frames, trial, bt, Xt, L2[frames])
            slack = 1e-13 * np.abs(phi[frames])
            good = fac_t.positive_definite() & np.isfinite(phit) & (phit >= phi[frames] - slack)
            if good.any():
                ok = frames[good]
                lam[ok], b[ok], X[ok], phi[ok] = trial[good], bt[good], Xt[good], phit[good]
                fac.assign(ok, fac_t.subset(good))
            pending = pending[~good]
            step[pending] *= 0.5
        stuck[active[pending]] = True
        stuck[active[step < 1e-6]] = True                                  # crawling along the boundary
        iterations[active] += 1
    return lam, b, phi, converged, stuck & ~converged, iterations
