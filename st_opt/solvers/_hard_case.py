r"""The hard case of ``newton``: completing the primal on the boundary, and valid dual bounds.

Used by :mod:`st_opt.solvers.dual_newton` for the few frames whose dual iterate is pinned
against the boundary of :math:`\{\lambda : A + 2\Lambda \succ 0\}`; the mathematics (what is
proven, what is not) is stated in that module's docstring. The dual bounds, the near-null
space's subspace iteration and the Newton-KKT polishing run along the tree in compiled per-frame
kernels (:mod:`st_opt._kernels`: O(J) per step); only the completion's projected solve, the
Rayleigh-Ritz step and the polishing of a row whose tree elimination meets a singular pivot
use the dense A of Eq. (8) (:math:`n = 3(J-1)`, 63 for body25b).

The symbols are those of Eq. (8)-(11): A, :math:`\beta`, :math:`b_0 = A^{-1}\beta`,
:math:`\lambda` (one multiplier per bone, of :math:`\|b_j\|^2 - L_j^2`), and
:math:`M(\lambda) = A + 2\Lambda` with :math:`\Lambda = \mathrm{diag}(\lambda) \otimes I_3`.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["HardFrames", "dual_bound", "rounding_margin", "complete_frames", "kkt_multipliers"]

#: Relative size (to the largest diagonal entry of M, within a factor 3(J-1) of its largest eigenvalue)
#: below which an eigenvalue of M at the stuck dual iterate spans the near-null space N. On the real
#: recording the smallest eigenvalue is 1e-13..2e-9 of the largest and the next one 2e-6..6e-3
#: (measured at the stuck iterates), so 1e-5 separates them.
NULL_SPACE_TOL = 1e-5
#: At most this many near-null directions are completed (the hard case generically has one).
MAX_NULL_DIM = 3
#: Newton-KKT polishing steps, and the relative feasibility at which they stop.
POLISH_STEPS = 12
POLISH_TOL = 1e-13
#: Shifts tried, lambda_hat + t m 1 with m the largest diagonal entry of M (``shifted_candidates``): the
#: bound is the best value of the dual function at those where M is positive definite (the tree
#: factorisation decides). Certifiable frames need 1e-16..1e-12 (M is singular to rounding in the exact
#: hard case); the larger ones only give looser bounds.
SHIFTS = np.array([1e-16, 1e-15, 1e-14, 1e-12, 1e-10, 1e-8, 1e-6])


@lru_cache(maxsize=16)
def _subspace_start(n, k):
    """The fixed random start of the subspace iteration, (n, k) (read-only, cached)."""
    start = np.random.default_rng(0).standard_normal((n, k))
    start.flags.writeable = False
    return start


def near_null_space(red, frames, lam, M, k, iterations=3):
    r"""The k smallest eigenpairs of :math:`M = A + 2\Lambda` (m, n, n), positive definite at ``lam``
    (the accepted dual iterates are), by subspace iteration with :math:`M^{-1}` through the tree
    factorisation, :math:`(A + 2\Lambda)^{-1} = \tfrac12 S M_J^{-1} S^T`, then Rayleigh-Ritz. The
    near-null directions converge at the rate :math:`\mu_i / \mu_{k+1}` per iteration, about 1e-6
    in the hard case (measured gaps of 1e-9 against 1e-3 relative), so three iterations leave them
    exact to rounding; the larger Ritz values are only upper bounds, which is all the threshold needs.
    Returns eigenvalues (m, k) ascending and orthonormal eigenvectors (m, n, k)."""
    from .. import _kernels
    t = red._tree
    n = M.shape[1]
    start = _subspace_start(n, k)                                  # the same start for every frame
    return _kernels.near_null_space(red.H, np.asarray(frames, dtype=np.int64), np.ascontiguousarray(lam, dtype=float),
                                    np.ascontiguousarray(M, dtype=float), start, int(iterations), t.child, t.parent,
                                    t.order, t.up)


def dual_bound(red, frames, lam, L2):
    r"""Valid values of the dual function :math:`\varphi(\lambda)` of Eq. (10), per candidate.

    Parameters
    ----------
    red : ReducedQuadratic
    frames : ndarray of int, shape (n,)
        Frames of ``red`` (repeats allowed).
    lam : ndarray, shape (n, J-1)
        Candidate multipliers.
    L2 : ndarray, shape (n, J-1)
        Squared bone lengths.

    Returns
    -------
    ndarray, shape (n,)
        :math:`\varphi(\lambda)` where :math:`A + 2\Lambda` is positive definite (the tree
        factorisation's pivots decide), -inf elsewhere. With :math:`\tilde X` the solution of the
        factorised system and :math:`\rho = M \tilde X - H \hat X` its residual, the Lagrangian in joint
        coordinates has Hessian 2M and gradient :math:`2\rho`, so
        :math:`\varphi(\lambda) = l(\tilde X, \lambda) - \rho^T M^{-1} \rho` exactly; both terms are
        evaluated without cancellation. The correction is subtracted twice (it is itself computed with
        the factorisation, from a residual that carries rounding; both effects are second order, about
        1e-20 of the objective where it matters), and so is :func:`rounding_margin`, the rounding of
        the first term, so that rounding cannot lift the value above the true :math:`\varphi(\lambda)`
        (up to those second-order terms).
    """
    from .. import _kernels
    t = red._tree
    with np.errstate(all="ignore"):
        return _kernels.dual_bounds(red.H, red.joint_minimisers, np.ascontiguousarray(red.minimum, dtype=float),
                                    np.asarray(frames, dtype=np.int64), np.ascontiguousarray(lam, dtype=float),
                                    np.ascontiguousarray(L2, dtype=float), t.child, t.parent, t.order, t.up)


def rounding_margin(red, frames, lam, X, L2):
    r"""A bound on the rounding error of the dual value :math:`f(X) + \sum_j \lambda_j (\|b_j\|^2 - L_j)` at
    joints X, shape (n,) (compiled: :func:`st_opt._kernels.rounding_margins`).

    The value is :math:`f_{\min} + \sum_i q_i + \sum_j \lambda_j r_j` with :math:`q_i = e_i^T H_i e_i`,
    :math:`e_i = X_i - \hat X_i`, :math:`r_j = \|b_j\|^2 - L_j` and :math:`b_j = X_j - X_{p(j)}`. The
    differences of stored numbers are correctly rounded (relative error at most the unit roundoff u *of
    the difference*); each :math:`q_i` is two dot products of three terms (:math:`\gamma_6`, relative to
    :math:`|e_i|^T |H_i| |e_i|`, which is far above :math:`q_i` when :math:`e_i` lies along a weak
    direction of an ill-conditioned :math:`H_i`); each :math:`r_j` errs by at most
    :math:`4u(\|b_j\|^2 + L_j)`; the final sum has at most 64 terms (:math:`\gamma_{64}`). Hence

    .. math::

        8u \sum_i |e_i|^T |H_i| |e_i| + 4u \sum_j |\lambda_j| (\|b_j\|^2 + L_j)
        + 64u \,\bigl(|f_{\min}| + \sum_i q_i + \sum_j |\lambda_j r_j|\bigr)

    (first order in u). On the real recording it is about 1e-14 of the objective.
    """
    from .. import _kernels
    t = red._tree
    return _kernels.rounding_margins(red.H, red.joint_minimisers, np.ascontiguousarray(red.minimum, dtype=float),
                                     np.asarray(frames, dtype=np.int64), np.ascontiguousarray(X, dtype=float),
                                     np.ascontiguousarray(lam, dtype=float), np.ascontiguousarray(L2, dtype=float),
                                     t.child, t.parent)


def kkt_multipliers(red, frames, b):
    r"""Least-squares multipliers of stationarity, :math:`A(b - b_0) + 2\Lambda b = 0` (Eq. 10), per bone:
    :math:`\lambda_j = -b_j^T g_j / (2\|b_j\|^2)`, g = A (b - b0), for bone vectors b (n, J-1, 3) of frames
    ``frames`` (n,) of ``red`` (repeats allowed); A is applied along the tree. Shape (n, J-1)."""
    from .. import _kernels
    t = red._tree
    g = _kernels.tree_hessian_apply(red.H[frames], red.root_hessian_inv[frames],
                                    np.ascontiguousarray(b - red.b0[frames], dtype=float), t.order, t.up, t.joint_bone)
    return -np.einsum("fja,fja->fj", b, g) / (2.0 * np.einsum("fja,fja->fj", b, b))


def shifted_candidates(A_diagonal, lam):
    r"""Candidate multipliers :math:`\lambda + t\,m\,\mathbf 1` for t in ``SHIFTS``, shape (n, K, J-1), with m the
    largest diagonal entry of M = A + 2 Lambda (Eq. 10; within a factor 3(J-1) of its largest eigenvalue:
    a scale), from the diagonal of A (n, 3(J-1)). A shift of t m raises every eigenvalue of M by 2 t m: where
    M is indefinite by more than the largest shift, no candidate is positive definite (and no such bound could
    be close: it misses the objective by about t m times a squared bone length)."""
    m = np.max(A_diagonal + 2.0 * np.repeat(lam, 3, axis=1), axis=1)
    return lam[:, None, :] + (SHIFTS[None, :] * np.abs(m)[:, None])[..., None]


def best_bound(red, frames, lam, L2, target=None):
    """Valid dual values at candidate multipliers ``lam`` (m, J-1) of ``frames`` (m,) (repeats allowed; rows
    with non-finite entries give -inf): each taken as it is, and the best of its shifts
    (``shifted_candidates``) where A + 2 Lambda is not positive definite or the value is below ``target``
    (m,) (near a singular A + 2 Lambda the unshifted value is poor: the correction of ``dual_bound`` grows
    like the inverse of the smallest eigenvalue). Shape (m,); -inf where no candidate is positive definite."""
    frames = np.asarray(frames, dtype=np.intp)
    m, nb = lam.shape
    best = np.full(m, -np.inf)
    ok = np.flatnonzero(np.all(np.isfinite(lam), axis=1))
    if not ok.size:
        return best
    best[ok] = dual_bound(red, frames[ok], lam[ok], L2[ok])
    poor = ~np.isfinite(best[ok]) if target is None else ~(best[ok] >= target[ok])
    shift = ok[poor]                                  # not positive definite, or a poor value: shift along 1
    if shift.size:
        cands = shifted_candidates(red.A_diagonal[frames[shift]], lam[shift])        # (s, K, nb)
        K = cands.shape[1]
        phi = dual_bound(red, np.repeat(frames[shift], K), cands.reshape(-1, nb),
                         np.repeat(L2[shift], K, axis=0)).reshape(-1, K)
        best[shift] = np.maximum(best[shift], phi.max(axis=1))
    return best


def _quartic_minimisers(p, v, L2):
    r"""Real local minimisers z of :math:`\sum_j ((\|p_j + z v_j\|^2 - L_j)/L_j)^2` (one near-null direction v),
    for m frames at once: p, v (m, J-1, 3), L2 (m, J-1). The derivative is a cubic; its roots are the
    eigenvalues of its companion matrix (compiled: :func:`st_opt._kernels.quartic_minimisers`). Returns a
    list of m arrays."""
    from .. import _kernels
    z = _kernels.quartic_minimisers(np.ascontiguousarray(p, dtype=float), np.ascontiguousarray(v, dtype=float),
                                    np.ascontiguousarray(L2, dtype=float))
    return [row[np.isfinite(row)] for row in z]


def _least_squares_z(p, V, L2, rng, steps=50):
    r"""Local minimisers over z of the lengths' residual :math:`(\|p_j + (Vz)_j\|^2 - L_j)/L_j` for several
    near-null directions: Levenberg-Marquardt from z = 0 and four random starts."""
    nb, k = L2.size, V.shape[-1]
    Vb = V.reshape(nb, 3, k)
    scale = np.sqrt(np.sum(L2))
    out = []
    for z in [np.zeros(k)] + [scale * rng.standard_normal(k) for _ in range(4)]:
        mu = 1e-3
        for _ in range(steps):
            b = p + np.einsum("jak,k->ja", Vb, z)
            r = (np.einsum("ja,ja->j", b, b) - L2) / L2
            Jz = 2.0 * np.einsum("ja,jak->jk", b, Vb) / L2[:, None]
            JtJ = Jz.T @ Jz
            step = np.linalg.solve(JtJ + mu * np.diag(np.diag(JtJ) + 1e-300), -Jz.T @ r)
            bt = p + np.einsum("jak,k->ja", Vb, z + step)
            rt = (np.einsum("ja,ja->j", bt, bt) - L2) / L2
            if rt @ rt < r @ r:
                z, mu = z + step, mu / 3
                if np.max(np.abs(step)) <= 1e-12 * scale:
                    break
            else:
                mu *= 4
        out.append(z)
    return out


def _solve_or_lstsq(K, r):
    try:
        return np.linalg.solve(K, r)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(K, r, rcond=None)[0]


def polish(red, frames, L2, b, lam, A=None):
    r"""Newton's method on the KKT system of Eq. (8)-(9) from (b, lam) for frames ``frames`` (m,) of ``red``
    (repeats allowed): b (m, J-1, 3), L2 and lam (m, J-1).

    Each step is solved along the tree in joint coordinates (compiled: :func:`st_opt._kernels.kkt_polish`,
    O(J) per step); rows where that elimination meets a singular pivot are polished by the dense system in
    bone coordinates instead (``_polish_dense``, with the dense A of Eq. (8): ``A`` (m, n, n) if given).
    Returns the polished (b, lam) and, per row, whether it succeeded (rows that failed keep NaN).
    """
    from .. import _kernels
    frames = np.asarray(frames, dtype=np.int64)
    t = red._tree
    with np.errstate(all="ignore"):
        pb, pl, ok, singular = _kernels.kkt_polish(
            red.H, red.joint_minimisers, red.root_hessian_inv, frames, np.ascontiguousarray(b, dtype=float),
            np.ascontiguousarray(lam, dtype=float), np.ascontiguousarray(L2, dtype=float), POLISH_STEPS, POLISH_TOL,
            t.child, t.parent, t.order, t.up, t.joint_bone)
    if singular.any():
        rows = np.flatnonzero(singular)
        dense = red.A_of(frames[rows]) if A is None else A[rows]
        pb[rows], pl[rows], ok[rows] = _polish_dense(dense, red.b0[frames[rows]], L2[rows], b[rows], lam[rows])
    return pb, pl, ok


def _polish_dense(A, b0, L2, b, lam):
    r"""Newton's method on the KKT system of Eq. (8)-(9), :math:`A(b-b_0) + 2\Lambda b = 0`,
    :math:`\|b_j\|^2 = L_j`, from (b, lam), batched and dense: A (m, n, n), b0 and b (m, J-1, 3), L2 and
    lam (m, J-1).

    Returns the polished (b, lam) and, per row, whether every step was finite (rows that failed keep NaN).
    The unknowns are scaled (b by the RMS bone length, lambda by A's mean diagonal) so that the KKT
    matrix is well balanced.
    """
    m, nb = L2.shape
    n = 3 * nb
    b, lam = b.copy(), lam.copy()
    sb = np.sqrt(np.mean(L2, axis=1))                                    # (m,)
    sl = np.mean(np.abs(np.einsum("fii->fi", A)), axis=1) + np.max(np.abs(lam), axis=1)
    D = np.concatenate([np.repeat(sb[:, None], n, axis=1), np.repeat(sl[:, None], nb, axis=1)], axis=1)
    rows, cols = np.arange(n), np.arange(n) // 3
    ok = np.all(np.isfinite(b), axis=(1, 2)) & np.all(np.isfinite(lam), axis=1)
    active = ok.copy()
    for it in range(POLISH_STEPS):
        a = np.flatnonzero(active)
        if not a.size:
            break
        bf = b[a].reshape(a.size, n)
        g = np.matmul(A[a], (bf - b0[a].reshape(a.size, n))[..., None])[..., 0]
        g += 2.0 * np.repeat(lam[a], 3, axis=1) * bf
        h = np.einsum("fja,fja->fj", b[a], b[a]) - L2[a]
        K = np.zeros((a.size, n + nb, n + nb))
        K[:, :n, :n] = A[a]
        K[:, rows, rows] += 2.0 * np.repeat(lam[a], 3, axis=1)
        K[:, rows, n + cols] = 2.0 * bf
        K[:, n + cols, rows] = 2.0 * bf
        Da = D[a]
        rhs = -np.concatenate([g, h], axis=1)
        with np.errstate(all="ignore"):
            try:
                step = Da * np.linalg.solve(K * Da[:, None, :], rhs[..., None])[..., 0]
            except np.linalg.LinAlgError:            # row by row, so that no row depends on the others
                step = np.stack([Da[i] * _solve_or_lstsq(K[i] * Da[i], rhs[i]) for i in range(a.size)])
        bad = ~np.all(np.isfinite(step), axis=1)
        ok[a[bad]] = active[a[bad]] = False
        good = a[~bad]
        step = step[~bad]
        b[good] += step[:, :n].reshape(-1, nb, 3)
        lam[good] += step[:, n:]
        feas = np.max(np.abs(np.einsum("fja,fja->fj", b[good], b[good]) - L2[good]) / L2[good], axis=1)
        # quadratic convergence: after a step of 1e-8 (relative) the point is exact to rounding
        done = (feas <= POLISH_TOL) & (np.max(np.abs(step[:, :n]), axis=1) <= 1e-8 * sb[good])
        active[good[done]] = False
        lost = ~(feas <= 1.0) & (it >= 5)                 # a bone still off by 100% after 6 steps: diverging
        ok[good[lost]] = active[good[lost]] = False
    b[~ok], lam[~ok] = np.nan, np.nan
    return b, lam, ok


def complete_frames(red, frames, lam, L2, A_all=None):
    r"""Hard-case completions for frames whose dual iterate ``lam`` is near the boundary.

    Per frame: the eigendecomposition :math:`M(\lambda) = V \mathrm{diag}(\mu) V^T`; the near-null space N
    (eigenvalues below ``NULL_SPACE_TOL`` of the largest); :math:`p = M^+\beta` on the rest; the z making
    :math:`b = p + N z` closest to every bone length (the exact minimisers of a quartic for one direction,
    Levenberg-Marquardt from several starts otherwise); then Newton-KKT polishing from (b, lambda).

    Returns
    -------
    list (per frame) of lists of (b (J-1, 3), lam (J-1,)) candidate KKT points, the polished ones only.
    """
    frames = np.asarray(frames, dtype=np.intp)
    A_all = red.A_of(frames) if A_all is None else A_all          # the dense A of Eq. (8)
    out = [[] for _ in frames]
    starts = []
    nb = L2.shape[1]
    n = 3 * nb
    M_all = A_all.copy()
    M_all[:, np.arange(n), np.arange(n)] += 2.0 * np.repeat(lam, 3, axis=1)
    kmax = min(MAX_NULL_DIM, n - 1)
    mu_all, V_all = near_null_space(red, frames, lam, M_all, kmax + 1)
    scale = np.max(np.einsum("fii->fi", M_all), axis=1)          # within a factor n of the largest eigenvalue
    beta_all = np.matmul(A_all, red.b0[frames].reshape(-1, n, 1))[..., 0]             # beta = A b0
    dims = np.clip(np.sum(mu_all[:, :kmax] < NULL_SPACE_TOL * scale[:, None], axis=1), 1, kmax)
    # p = M^+ beta on the complement of N: (M + s N N^T)^-1 (beta - N N^T beta), well conditioned
    N_all = V_all * (np.arange(kmax + 1) < dims[:, None])[:, None, :]              # (m, n, k), unused columns 0
    coef = np.matmul(N_all.transpose(0, 2, 1), beta_all[..., None])                  # (m, k, 1)
    shifted = M_all + scale[:, None, None] * np.matmul(N_all, N_all.transpose(0, 2, 1))
    P_all = np.linalg.solve(shifted, beta_all[..., None] - np.matmul(N_all, coef))[..., 0]
    one = np.flatnonzero(dims == 1)
    quartic = dict(zip(one, _quartic_minimisers(P_all[one].reshape(-1, nb, 3), V_all[one][:, :, 0].reshape(-1, nb, 3),
                                                L2[one]))) if one.size else {}
    for i in range(len(frames)):
        k = int(dims[i])
        N = V_all[i][:, :k]
        p = P_all[i].reshape(nb, 3)
        if k == 1:
            zs = [np.array([z]) for z in quartic[i]]
        else:
            zs = _least_squares_z(p, N, L2[i], np.random.default_rng(0))    # the same starts for every frame
        starts.extend((i, p + (N @ z).reshape(nb, 3)) for z in zs)
    if starts:
        who = np.array([i for i, _ in starts])
        pb, pl, ok = polish(red, frames[who], L2[who], np.stack([b for _, b in starts]), lam[who], A_all[who])
        for k in np.flatnonzero(ok):
            out[who[k]].append((pb[k], pl[k]))
    return out, A_all


class HardFrames:
    """The best feasible point and the best valid bound found so far for the hard frames of a problem.

    Parameters
    ----------
    red : ReducedQuadratic
        The hard frames only (``ReducedQuadratic.subset``); all of their joints determined.
    L2 : ndarray, shape (n, J-1)
        Their squared bone lengths.
    floor : ndarray, shape (n,)
        Their objective floors (:func:`st_opt.diagnostics.objective_floor`).
    bound : ndarray, shape (n,)
        Valid bounds already known (the dual iterates' values), -inf where none.
    gap_tol : float
        The certificate's tolerance (``newton``'s option): candidates whose bound misses it try the shifts.
    """

    def __init__(self, red, L2, floor, bound, gap_tol):
        self.red = red
        self.L2 = np.ascontiguousarray(L2, dtype=float)
        n, nb = self.L2.shape
        self.n = n
        self.b = np.full((n, nb, 3), np.nan)
        self.f = np.full(n, np.inf)
        self.lam = np.full((n, nb), np.nan)
        self.bound = np.asarray(bound, dtype=float).copy()
        self.source = np.full(n, "", dtype="<U10")
        self.floor = np.asarray(floor, dtype=float)
        self.gap_tol = gap_tol

    def gap(self) -> np.ndarray:
        """f - bound over max(|f|, f_0), shape (n,) (inf where no point)."""
        with np.errstate(invalid="ignore"):
            return np.where(np.isfinite(self.f), (self.f - self.bound) / np.maximum(np.abs(self.f), self.floor), np.inf)

    def certified(self, gap_tol) -> np.ndarray:
        return self.gap() <= gap_tol

    def _value(self, rows, b):
        """f(b) of Eq. (8) for bone vectors b (m, J-1, 3) of frames ``rows`` (repeats allowed), in joint
        coordinates with the optimal root, as ``ReducedQuadratic.value``."""
        from .. import _kernels
        red, t = self.red, self.red._tree
        X = _kernels.joints_from_bones(red.joint_minimisers[rows], red.H[rows], red.root_hessian_inv[rows],
                                       np.ascontiguousarray(b, dtype=float), t.order, t.up, t.joint_bone)
        e = X - red.joint_minimisers[rows]
        return red.minimum[rows] + np.einsum("fja,fja->f", e, np.matmul(red.H[rows], e[..., None])[..., 0])

    def offer(self, rows, b, source, lam=None):
        """Consider candidate bone vectors b (m, J-1, 3) for frames ``rows`` (m,), repeats allowed, with
        optional multipliers ``lam`` (m, J-1) of each: each candidate, scaled to the exact lengths, replaces
        its frame's point where its objective is lower; its least-squares multipliers and ``lam`` (shifted
        where needed, ``best_bound``) raise the frame's bound where they can."""
        rows = np.asarray(rows, dtype=np.intp)
        if not rows.size:
            return
        L2 = self.L2[rows]
        with np.errstate(all="ignore"):
            bf = b * np.sqrt(L2 / np.einsum("fja,fja->fj", b, b))[..., None]
            finite = np.all(np.isfinite(bf), axis=(1, 2))
            rows, bf, L2 = rows[finite], bf[finite], L2[finite]
            lam = None if lam is None else lam[finite]
            if not rows.size:
                return
            f = self._value(rows, bf)
            lam_hat = kkt_multipliers(self.red, rows, bf)
            sets = [lam_hat] if lam is None else [lam_hat, lam]
            target = f - self.gap_tol * np.maximum(np.abs(f), self.floor[rows])
            bound = best_bound(self.red, np.tile(rows, len(sets)), np.concatenate(sets), np.tile(L2, (len(sets), 1)),
                               np.tile(target, len(sets)))
        np.maximum.at(self.bound, np.tile(rows, len(sets)), bound)
        for k in np.argsort(f):                              # lowest objective first
            r = rows[k]
            if np.isfinite(f[k]) and f[k] < self.f[r]:
                self.b[r], self.f[r], self.lam[r], self.source[r] = bf[k], f[k], lam_hat[k], source

    def complete(self, lam, rows):
        """Offer the polished hard-case completions of frames ``rows`` at their dual iterates ``lam[rows]``."""
        rows = np.asarray(rows, dtype=np.intp)
        cands, _ = complete_frames(self.red, rows, lam[rows], self.L2[rows], self.red.A_of(rows))
        rows = np.array([r for r, x in zip(rows, cands) for _ in x], dtype=np.intp)
        if rows.size:
            self.offer(rows, np.stack([b for x in cands for b, _ in x]), "completion")

    def offer_points(self, rows, b, source, lam=None):
        """Offer points from elsewhere (ipopt, sdp) for frames ``rows``: Newton-KKT polished from their
        least-squares multipliers where that succeeds, as they are elsewhere."""
        rows = np.asarray(rows, dtype=np.intp)
        with np.errstate(all="ignore"):
            bf = b * np.sqrt(self.L2[rows] / np.einsum("fja,fja->fj", b, b))[..., None]
        keep = np.all(np.isfinite(bf), axis=(1, 2))
        rows, bf = rows[keep], bf[keep]
        lam = None if lam is None else lam[keep]
        if not rows.size:
            return
        lam0 = kkt_multipliers(self.red, rows, bf)
        pb, pl, ok = polish(self.red, rows, self.L2[rows], bf, lam0)
        self.offer(rows, np.where(ok[:, None, None], pb, bf), source, np.where(ok[:, None], pl, lam0))
        if lam is not None:
            with np.errstate(all="ignore"):
                bound = best_bound(self.red, rows, lam, self.L2[rows])
            np.maximum.at(self.bound, rows, bound)
