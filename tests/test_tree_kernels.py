"""The compiled tree kernels under ``newton`` against their dense definitions (st_opt/_kernels.py).

- The factorisation of the Lagrangian's Hessian in joint coordinates, M = blockdiag(H_i) + lambda-weighted
  tree Laplacian (x) I_3: its positive-definiteness verdict, solves and quadratic forms against the dense
  3J-square matrix.
- Newton-KKT polishing solved along the tree (4x4 pivots, joint and bone multiplier) against the dense
  polishing in bone coordinates, from the same perturbed starts.
- The near-null space by subspace iteration through the tree against a dense eigendecomposition.
- The reduced quadratic's sliced subset, its dense A in closed form and A's diagonal against what they
  replace.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt.formulations.reduced import TreeFactorization
from st_opt.solvers import _hard_case


@pytest.fixture(scope="module")
def problem(virtual_scene):
    sc = virtual_scene(n_cameras=4, layout="half", sigma=15.0, n_frames=12, seed=11)
    return st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints, bone_lengths=sc.bone_lengths)


def _dense_M(red, lam):
    """M = blockdiag(H_i) + (S^T diag(lam) S) (x) I_3 per frame, shape (F, 3J, 3J)."""
    skel = red.skeleton
    F, J = red.H.shape[:2]
    S = skel.incidence()
    lap = np.einsum("kj,fk,kl->fjl", S, lam, S)                          # (F, J, J)
    M = np.einsum("fjl,ab->fjalb", lap, np.eye(3)).reshape(F, 3 * J, 3 * J)
    for j in range(J):
        M[:, 3 * j:3 * j + 3, 3 * j:3 * j + 3] += red.H[:, j]
    return M


def _multipliers(red, problem):
    """Multipliers around 0, from a hundredth to three times the size of H's mean diagonal entry across the
    frames, half of them negative (seeded): small ones keep M positive definite, large ones do not."""
    scale = np.mean(np.einsum("fjaa->f", red.H)) / (3 * red.H.shape[1])
    spread = np.geomspace(0.01, 3.0, problem.n_frames)[:, None]
    return spread * scale * np.random.default_rng(1).uniform(-1.0, 1.0, size=(problem.n_frames, red.n_bones))


def test_tree_factorisation_matches_the_dense_hessian(problem):
    red = problem.reduced
    lam = _multipliers(red, problem)
    M = _dense_M(red, lam)
    eig = np.linalg.eigvalsh(M)
    fac = TreeFactorization(red, lam)
    pd = fac.positive_definite()
    clear = np.abs(eig[:, 0]) > 1e-8 * eig[:, -1]         # the verdict is only meaningful away from 0
    assert clear.all(), "the seeded multipliers put an eigenvalue at 0: change the seed"
    np.testing.assert_array_equal(pd, eig[:, 0] > 0)
    assert pd.any() and not pd.all(), "the test wants both verdicts"
    rng = np.random.default_rng(2)
    R = rng.standard_normal((problem.n_frames, red.H.shape[1], 3, 4))
    X = fac.solve(R)
    Xd = np.linalg.solve(M, R.reshape(problem.n_frames, -1, 4)).reshape(X.shape)
    Q = fac.quadratic_form(R)
    Qd = np.einsum("fia,fib->fab", R.reshape(problem.n_frames, -1, 4), Xd.reshape(problem.n_frames, -1, 4))
    # Both are backward-stable solves of the same system (the tree elimination is block Gaussian elimination
    # without fill): the relative difference is at most a small multiple of cond(M) * eps.
    for f in range(problem.n_frames):
        cond = np.max(np.abs(eig[f])) / np.min(np.abs(eig[f]))
        tol = 1e3 * cond * np.finfo(float).eps
        assert np.linalg.norm(X[f] - Xd[f]) <= tol * np.linalg.norm(Xd[f]), f
        assert np.linalg.norm(Q[f] - Qd[f]) <= tol * np.linalg.norm(Qd[f]), f


def _certified(problem):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = st_opt.solve(problem, "newton")
    ok = np.flatnonzero(np.asarray(res.certified, dtype=bool))
    assert ok.size >= 8, "most frames of this scene are certified"
    return res, ok


def test_kkt_polish_along_the_tree_reaches_the_dense_polish_point(problem):
    res, ok = _certified(problem)
    red = problem.reduced
    skel = problem.skeleton
    b_star = skel.bone_vectors(res.joints[ok])
    lam_star = np.asarray(res.multipliers)[ok]
    L2 = problem.bone_lengths[ok] ** 2
    rng = np.random.default_rng(3)
    b = b_star * (1 + 0.02 * rng.standard_normal(b_star.shape))
    lam = lam_star * (1 + 0.05 * rng.standard_normal(lam_star.shape))
    tb, tl, tok = _hard_case.polish(red, ok, L2, b, lam)
    db, dl, dok = _hard_case._polish_dense(red.A[ok], red.b0[ok], L2, b, lam)
    assert tok.all() and dok.all()
    # Both converge quadratically to the certified KKT point (unique near it): they agree with it, and with
    # each other, to rounding amplified by the KKT system's conditioning (1e-9 relative leaves room for 1e6).
    scale = np.sqrt(L2.mean(axis=1))[:, None, None]
    assert np.max(np.abs(tb - db) / scale) <= 1e-9
    assert np.max(np.abs(tb - b_star) / scale) <= 1e-9
    assert np.max(np.abs(tl - dl) / np.abs(dl).max(axis=1, keepdims=True)) <= 1e-8
    feas = np.abs(np.einsum("fja,fja->fj", tb, tb) - L2) / L2
    assert feas.max() <= 1e-13                                          # POLISH_TOL


def test_near_null_space_through_the_tree_against_eigh(problem):
    """M = A + 2 t I with t chosen so that M's smallest eigenvalue is 1e-9 of its largest: three subspace
    iterations must give that eigenpair to rounding (convergence rate 1e-9 / (next gap) per iteration)."""
    red = problem.reduced
    A = red.A
    F, n = A.shape[:2]
    w, V = np.linalg.eigh(A)
    t = -(w[:, 0] - 1e-9 * w[:, -1]) / 2
    lam = np.repeat(t[:, None], red.n_bones, axis=1)
    M = A + 2 * t[:, None, None] * np.eye(n)
    mu, U = _hard_case.near_null_space(red, np.arange(F), lam, M, 4)
    wm, Vm = np.linalg.eigh(M)
    assert np.all(np.abs(mu[:, 0] - wm[:, 0]) <= 1e-12 * wm[:, -1])
    assert np.all(np.abs(np.einsum("fi,fi->f", U[:, :, 0], Vm[:, :, 0])) >= 1 - 1e-10)
    assert np.all(mu[:, 1:] >= wm[:, 1:4] - 1e-12 * wm[:, -1:])         # Ritz values bound eigenvalues above
    np.testing.assert_allclose(np.einsum("fik,fil->fkl", U, U), np.broadcast_to(np.eye(4), (F, 4, 4)), atol=1e-12)


def test_reduced_subset_dense_A_and_its_diagonal(problem):
    red = problem.reduced
    idx = np.array([7, 2, 2, 9])
    sub, again = red.subset(idx), problem.subset(idx).reduced
    # the per-frame kernels compute a frame's numbers from that frame alone: the slice is bit for bit what a
    # new problem recomputes
    for name in ("H", "joint_minimisers", "root_hessian_inv", "b0", "minimum", "A"):
        np.testing.assert_array_equal(getattr(sub, name), getattr(again, name), err_msg=name)
    # A in closed form (subtree sums) against A applied to the identity through the root map (numpy)
    n = 3 * red.n_bones
    eye = np.ascontiguousarray(np.broadcast_to(np.eye(n).reshape(1, red.n_bones, 3, n), (problem.n_frames,
                                                                                       red.n_bones, 3, n)))
    applied = red.A_apply(eye).reshape(problem.n_frames, n, n)
    np.testing.assert_array_equal(red.A, red.A.transpose(0, 2, 1))
    assert np.max(np.abs(red.A - applied)) <= 1e-13 * np.max(np.abs(applied))     # sums of O(J) terms
    d = np.einsum("fii->fi", red.A)
    # the diagonal blocks 2(S_k - S_k (sum H)^-1 S_k) are sums of O(J) products: rounding of a few eps of the
    # largest entry
    assert np.max(np.abs(red.A_diagonal - d) / np.abs(d).max(axis=1, keepdims=True)) <= 1e-12


def test_small_symmetric_eigensolver_against_eigh():
    """The Jacobi eigensolver of the Rayleigh-Ritz step, on random symmetric matrices with eigenvalues spread
    over 12 decades (as M's are near the boundary): eigenvalues to 1e-15 of the largest, vectors orthonormal
    and M Y = Y diag(w) to the same accuracy."""
    from st_opt import _kernels
    rng = np.random.default_rng(4)
    for k in (1, 2, 4, 5):
        for _ in range(20):
            Q = np.linalg.qr(rng.standard_normal((k, k)))[0]
            mu = np.sort(10.0 ** rng.uniform(-12, 0, size=k) * rng.choice([-1, 1], size=k))
            T = (Q * mu) @ Q.T
            T = 0.5 * (T + T.T)
            w, Y = np.empty(k), np.empty((k, k))
            _kernels._symmetric_eigen(T.copy(), w, Y)
            scale = np.abs(mu).max()
            np.testing.assert_allclose(w, np.linalg.eigvalsh(T), rtol=0, atol=1e-15 * scale * k)
            np.testing.assert_allclose(Y.T @ Y, np.eye(k), rtol=0, atol=1e-14)
            np.testing.assert_allclose(T @ Y, Y * w, rtol=0, atol=1e-15 * scale * k)
