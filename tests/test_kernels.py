"""The compiled kernels against independent dense numpy implementations, and their frame independence.

Tolerances: the kernels and the references solve the same small systems in float64 by different
routes (sparse Cholesky in a fill-reducing order against dense inverses, QR + inverse iteration or
Jacobi against LAPACK's SVD), so they agree to rounding amplified by the systems' conditioning: 1e-9
relative on these well-posed scenes (measured: 1e-13 to 1e-11), far below any change of algorithm (using
T^(0) in every SCA step moves joints by ~1e-2 relative, test_official.py). Frame independence is
exact: a frame's numbers must be bitwise the same alone and inside any batch.
"""

from __future__ import annotations

import numpy as np
import pytest

import st_opt
from st_opt import _kernels
from st_opt.experiments.timing import DenseST, chain_skeleton, tree_scene, wholebody_skeleton
from conftest import relative_error

TOL = 1e-9


def _skeletons():
    """Trees whose SCA levels take every code path: small ones couple all joints after one update
    (full levels from q = 1), h36m and the 65-joint tree stay sparse for several, a long chain longer."""
    return [chain_skeleton(3), st_opt.Skeleton([-1, 0, 0, 0], name="star"), st_opt.skeletons.get("h36m"),
            wholebody_skeleton(face=False), chain_skeleton(40)]


@pytest.mark.parametrize("skeleton", _skeletons(), ids=lambda s: f"{s.name}-{s.n_joints}")
@pytest.mark.parametrize("n_steps,squared", [(1, False), (3, False), (5, False), (9, False), (3, True)])
def test_sca_through_the_tree_matches_dense_sca(skeleton, n_steps, squared):
    """Every step through the tree (sparse K updates, full levels, sparse Cholesky) equals dense SCA."""
    P, x, L = tree_scene(skeleton, 4, sigma=2.0, seed=n_steps)
    problem = st_opt.Problem(skeleton, P, x, bone_lengths=L)
    res = st_opt.solve(problem, "st", n_steps=n_steps, interpolation="squared" if squared else "length",
                       fallback="none")
    dense = DenseST(skeleton)
    w = np.ones(x.shape[:-1])
    for f in range(len(x)):
        assert relative_error(res.joints[f], dense(P, x[f], w[f], L[f], n_steps, squared)) < TOL


def test_step_systems_fall_back_to_lu_when_not_positive_definite():
    """The sparse Cholesky solve refuses an indefinite system (leaving the answer untouched) and LU with
    partial pivoting solves it; a singular system gives NaN. (Two opposite cameras make most frames'
    step systems indefinite, but those frames are too ill-conditioned to compare implementations on.)"""
    skel = st_opt.skeletons.get("h36m")
    plan = _kernels.sca_plan(tuple(skel.parents.tolist()), 3)
    nb, i = skel.n_bones, 2
    rng = np.random.default_rng(1)
    rhs = rng.standard_normal(nb)
    pattern = _step_pattern(plan, i, nb)
    for spd in (True, False):
        B = np.where(pattern, rng.standard_normal((nb, nb)), 0.0)
        M = B + B.T + (2 * nb * np.eye(nb) if spd else 0)           # zero off the step's pattern
        Lb = np.tril(M[np.ix_(plan.perm[i], plan.perm[i])]).ravel()
        out = np.full(nb, 7.0)
        ok = _kernels._sparse_cholesky_solve(Lb, plan.lcol_ptr, plan.lcol_idx, plan.upd_ptr, plan.upd_pos, i,
                                             plan.perm[i], rhs, np.empty(nb), np.empty(nb), out)
        assert ok == spd
        if spd:
            assert relative_error(out, np.linalg.solve(M, rhs)) < TOL
        else:
            assert np.all(out == 7.0)
            _kernels._lu_solve(M.copy(), rhs, out)
            assert relative_error(out, np.linalg.solve(M, rhs)) < TOL
    M[:, 3] = 0.0                                               # exactly singular: a zero pivot
    _kernels._lu_solve(M, rhs, out)
    assert np.isnan(out).all()


def test_dlt_matches_the_svd():
    """QR + one-sided Jacobi gives LAPACK's smallest right singular vector."""
    scene = st_opt.synthetic.scene(4, "half", 6.0, 20, seed=2)
    problem = scene.problem()
    fm = _kernels.frame_major
    for normalize in (True, False):
        # the kernel itself: solve() would re-solve a joint the raw variant puts behind a camera
        got = _kernels.dlt(fm(problem.projections), fm(problem.keypoints), fm(problem.confidences), normalize)
        P = problem.projections
        if normalize:
            N = np.stack([_kernels_normalising(P[f, :, :, :]) for f in range(len(P))])
            P = np.matmul(P, N[:, None])
        rows = (problem.keypoints[..., None] * P[:, :, None, 2:3, :] - P[:, :, None, :2, :])
        rows = rows * problem.confidences[..., None, None]
        F, C, J = rows.shape[:3]
        _, _, vt = np.linalg.svd(rows.transpose(0, 2, 1, 3, 4).reshape(F, J, 2 * C, 4))
        h = vt[..., -1, :]
        if normalize:
            h = np.einsum("fab,fjb->fja", N, h)
        assert relative_error(got, h[..., :3] / h[..., 3:4]) < TOL


@pytest.mark.parametrize("case", ["noisy", "rank3", "double", "rank2", "zero"])
def test_null_vector_paths(case):
    """The null vector by inverse iteration (one small singular value) and by the Jacobi fallback (an exactly
    singular R, two equal small singular values, rank 2, zero) against LAPACK: unit norm, the same direction,
    and ||A h|| the smallest singular value. Where the smallest singular value is not simple (rank 2, zero),
    only the residual is defined."""
    rng = np.random.default_rng(4)
    U, _ = np.linalg.qr(rng.standard_normal((8, 8)))
    V, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    sigma = {"noisy": [3.0, 1.0, 0.5, 1e-3], "rank3": [3.0, 1.0, 0.5, 0.0], "double": [3.0, 1.0, 1e-3, 1e-3],
             "rank2": [3.0, 1.0, 0.0, 0.0], "zero": [0.0, 0.0, 0.0, 0.0]}[case]
    A = U[:, :4] @ np.diag(sigma) @ V.T
    h = np.empty(4)
    _kernels._null_vector(A.copy(), h)
    assert abs(np.linalg.norm(h) - 1.0) < 1e-14 or case == "zero"
    s_min = np.linalg.svd(A, compute_uv=False)[-1]
    assert np.linalg.norm(A @ h) <= s_min + 1e-13 * sigma[0] + 1e-300
    if case in ("noisy", "rank3", "double"):
        ref = np.linalg.svd(A)[2][-1]
        if case != "double":                 # a double singular value: any unit vector of its plane
            assert min(np.abs(h - ref).max(), np.abs(h + ref).max()) < 1e-12


def _kernels_normalising(P):
    """The camera-centroid normalisation, computed with LAPACK (the centres as SVD null vectors)."""
    h = np.linalg.svd(P)[2][:, -1, :]
    centres = h[:, :3] / h[:, 3:4]
    c = centres.mean(axis=0)
    N = np.eye(4)
    N[:3, :3] *= np.linalg.norm(centres - c, axis=1).mean()
    N[:3, 3] = c
    return N


def test_diagnostics_match_numpy():
    """Objective, re-projection error, feasibility and stationarity against their numpy definitions."""
    scene = st_opt.synthetic.scene(4, "round", 6.0, 15, seed=4)
    problem = scene.problem()
    res = st_opt.solve(problem, "st")
    X = res.joints
    h = np.einsum("fcab,fjb->fcja", problem.projections[..., :3], X) + problem.projections[:, :, None, :, 3]
    r = problem.keypoints * h[..., 2:3] - h[..., :2]
    w = problem.confidences
    assert np.allclose(res.objective, np.einsum("fcj,fcjr,fcjr->f", w, r, r), rtol=1e-12)
    assert np.allclose(res.reprojection_error, (np.linalg.norm(r, axis=-1) / np.abs(h[..., 2])).mean(axis=(1, 2)),
                       rtol=1e-12)
    b = scene.skeleton.bone_vectors(X)
    assert np.allclose(res.kkt.feasibility, np.abs(np.linalg.norm(b, axis=-1) - scene.bone_lengths).max(axis=1),
                       rtol=1e-12, atol=1e-12)
    red = problem.reduced
    grad = red.A_apply((b - red.b0)[..., None])[..., 0]                # the dense numpy operator
    lam = -np.einsum("fja,fja->fj", b, grad) / (2 * np.einsum("fja,fja->fj", b, b))
    assert np.allclose(res.kkt.multipliers, lam, rtol=1e-9, atol=1e-9 * np.abs(lam).max())
    stat = np.abs(grad + 2 * lam[..., None] * b).max(axis=(1, 2))
    root = np.abs(2 * np.einsum("fjab,fjb->fa", red.H, X - red.joint_minimisers)).max(axis=1)
    scale = np.maximum(np.abs(grad).max(axis=(1, 2)), np.abs(red.beta).max(axis=(1, 2)))
    assert np.allclose(res.kkt.stationarity, np.maximum(stat, root) / scale, rtol=1e-6)


def test_reduced_form_matches_its_definition():
    """H, the per-joint points, b0 and the prior of under-observed joints, from the normal blocks."""
    scene = st_opt.synthetic.scene(4, "round", 6.0, 6, seed=6)
    w = np.ones(scene.keypoints.shape[:-1])
    w[2, 1:, 5] = 0.0                                            # joint 5 of frame 2: one view
    w[4, :, 7] = 0.0                                             # joint 7 of frame 4: no view
    problem = scene.problem(confidences=w)
    red = problem.reduced
    N = problem.algebraic.normal
    H, g = N[..., :3, :3].copy(), N[..., :3, 3].copy()
    for f, j in ((2, 5), (4, 7)):
        others = [k for k in range(17) if k != j]
        mu = 1e-6 * np.mean(np.trace(H[f, others], axis1=1, axis2=2) / 3)
        c = np.mean([-np.linalg.solve(H[f, k], g[f, k]) for k in others], axis=0)
        H[f, j] += mu * np.eye(3)
        g[f, j] -= mu * c
    assert np.allclose(red.H, H, rtol=1e-14, atol=0)
    Xhat = -np.linalg.solve(H, g[..., None])[..., 0]
    assert relative_error(red.joint_minimisers, Xhat) < TOL      # the prior's blocks have condition ~1e6
    assert np.array_equal(red.b0, scene.skeleton.bone_vectors(red.joint_minimisers))


@pytest.mark.parametrize("skeleton", [None, chain_skeleton(3)], ids=["h36m", "chain-3"])
def test_a_frame_is_the_same_alone_and_in_any_batch(skeleton):
    """Bitwise: the per-frame kernels make the batch (and so the split into blocks) irrelevant; the
    kernels' scratch carries nothing from one frame to the next."""
    if skeleton is None:
        problem = st_opt.synthetic.scene(3, "half", 6.0, 30, seed=8).problem()
    else:
        P, x, L = tree_scene(skeleton, 30, cameras=3, sigma=6.0, seed=8)
        problem = st_opt.Problem(skeleton, P, x, bone_lengths=L)
    for method, opts in (("st", {"n_steps": 3}), ("st", {"n_steps": 9, "fallback": "none"}), ("dlt", {}), ("ls", {})):
        whole = st_opt.solve(problem, method, **opts)
        for sl in (slice(0, 1), slice(7, 8), slice(3, 20), slice(29, 30)):
            part = st_opt.solve(problem.subset(sl), method, **opts)
            assert np.array_equal(part.joints, whole.joints[sl], equal_nan=True), (method, sl)
            assert np.array_equal(part.objective, whole.objective[sl], equal_nan=True)
            assert np.array_equal(part.kkt.feasibility, whole.kkt.feasibility[sl], equal_nan=True)
        one = st_opt.solve(problem.frame(7), method, **opts)
        assert np.array_equal(one.joints, whole.joints[7], equal_nan=True)


def test_sca_plan_patterns_cover_the_factor():
    """The symbolic factor holds the step's pattern and elimination fill: a dense Cholesky of a random
    positive definite matrix on the pattern has no non-zero outside the plan's columns."""
    skel = wholebody_skeleton(face=False)
    plan = _kernels.sca_plan(tuple(skel.parents.tolist()), 4)
    rng = np.random.default_rng(0)
    nb = skel.n_bones
    for i in range(4):
        cols = [plan.lcol_idx[plan.lcol_ptr[i, k]:plan.lcol_ptr[i, k + 1]] for k in range(nb)]
        allowed = np.eye(nb, dtype=bool)
        for k, c in enumerate(cols):
            allowed[c, k] = True
        pattern = _step_pattern(plan, i, nb)
        M = np.where(pattern, rng.uniform(0.1, 1.0, (nb, nb)), 0.0)
        M = 0.5 * (M + M.T) + nb * np.eye(nb)                  # positive definite, non-zero on the pattern
        perm = plan.perm[i]
        Lf = np.linalg.cholesky(M[np.ix_(perm, perm)])
        assert not np.any((np.abs(Lf) > 1e-300) & ~allowed), i


@pytest.mark.parametrize("skeleton", [st_opt.skeletons.get("h36m"), wholebody_skeleton(face=False), chain_skeleton(6)],
                         ids=["h36m", "wholebody", "chain"])
def test_first_K_update_by_blocks_is_the_general_update(skeleton):
    """The first update of SCA's K (from block-diagonal K^(0)) by 3x3 block products gives exactly the
    numbers of the general sparse update, on the whole pattern of K^(1) (bit for bit: same sums, same
    order), whether K^(1) is kept sparse or full."""
    plan = _kernels.sca_plan(skeleton.parent_tuple, 3)
    J, nb = skeleton.n_joints, skeleton.n_bones
    rng = np.random.default_rng(3)
    K0 = np.full((3 * J, 3 * J), np.nan)                    # off its blocks K^(0) is never read
    for a in range(J):
        B = rng.standard_normal((3, 3))
        K0[3 * a:3 * a + 3, 3 * a:3 * a + 3] = B @ B.T + np.eye(3)
    lam = rng.standard_normal(nb)
    near = np.zeros((J, J), dtype=bool)                      # joints at most one edge apart
    near[np.arange(J), np.arange(J)] = True
    near[plan.child, plan.parent] = near[plan.parent, plan.child] = True
    pattern = np.kron(near, np.ones((3, 3), dtype=bool))
    for full in (False, True):
        general, blocks = np.zeros((3 * J, 3 * J)), np.full((3 * J, 3 * J), np.nan)
        V = np.zeros((3, 3 * J))
        _kernels._update_K(K0, general, 0, False, full, lam, plan.uchild, plan.uparent, plan.nbr_ptr, plan.nbr_idx,
                           plan.reach_ptr, plan.reach_idx, V)
        assert not V.any()
        _kernels._update_K_first(K0, blocks, full, lam, plan.uchild, plan.uparent, V)
        assert not V.any()
        assert np.array_equal(blocks[pattern], general[pattern])
        assert np.all(np.isfinite(general[pattern]))
        if full:
            assert np.array_equal(blocks, general)           # zero off the pattern


def _step_pattern(plan, i, nb):
    """The non-zeros of step i's system: bones coupled through T^(i) (from the plan's row lists)."""
    q = max(i - 1, 0)
    E = np.zeros((nb, nb), dtype=bool)
    for j in range(nb):
        E[plan.rows_idx[plan.rows_ptr[q, j]:plan.rows_ptr[q, j + 1]], j] = True
    return E if i == 0 else (E.astype(int) @ E.astype(int)) > 0


def test_divergence_flags_match_their_definition():
    """The compiled SCA watch equals its numpy statement, NaN, inf and ties included."""
    from st_opt.solvers.closed_form import _diverged
    rng = np.random.default_rng(0)
    v = rng.uniform(0, 1, (4, 5000)) * rng.choice([1e-12, 1.0, 10.0], size=(4, 5000))
    v[:, ::97] = np.nan
    v[2, ::89] = np.inf
    v[1, ::7] = v[0, ::7] * 1.5
    v[3, ::11] = v[0, ::11]
    with np.errstate(invalid="ignore"):
        grew = np.any(v[1:] > 1.5 * np.maximum(v[:-1], 1e-9), axis=0)
        expected = grew | (v[-1] > v[0]) | ~np.all(np.isfinite(v), axis=0)
    assert np.array_equal(_diverged(np.ascontiguousarray(v.T)), expected)      # (frames, steps + 1)


def test_small_diagnostic_kernels_match_numpy():
    """The compiled helpers of the diagnostics against their numpy definitions, exactly (they compute the same
    values by the same operations: a sort, a norm, a sign): the median of each row, the largest relative
    bone-length error (NaN propagating), and which observed joints lie behind a camera (with the sign of det M)."""
    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 16, 24):
        a = rng.random((40, n)) * 1000
        assert np.array_equal(_kernels.median_rows(a), np.median(a, axis=1))
    b = rng.standard_normal((30, 16, 3))
    L = rng.random((30, 16)) + 0.5
    b[3, 5, 1] = np.nan
    want = np.max(np.abs(np.linalg.norm(b, axis=-1) - L) / L, axis=-1)
    got = _kernels.relative_length_errors(b, L)
    assert np.isnan(got[3]) and np.array_equal(np.isnan(got), np.isnan(want))
    assert np.allclose(got, want, rtol=1e-15, atol=0, equal_nan=True)
    scene = st_opt.synthetic.scene(4, "round", 4.0, 6, seed=3)
    problem = scene.problem()
    P = np.array(problem.projections)
    P[:, 1] *= -1.0                                          # a camera given with the opposite sign: same depths
    X = scene.joints.copy()
    centre = -np.linalg.solve(P[0, 0, :, :3], P[0, 0, :, 3])          # camera 0's centre
    X[1, 4] = centre + 2.0 * (centre - X[1, 4])                       # behind camera 0 (and maybe others)
    X[2, 0] = np.nan
    w = np.array(problem.confidences)
    w[1, 2, 4] = 0.0                                                  # camera 2 does not observe it
    got = _kernels.behind_cameras(P, w, X)
    M = P[..., :3]
    depth = np.einsum("fca,fja->fcj", P[:, :, 2, :3], np.nan_to_num(X)) + P[:, :, 2, 3][..., None]
    want = (w > 0) & np.isfinite(X).all(axis=-1)[:, None, :] & (depth * np.sign(np.linalg.det(M))[..., None] < 0)
    assert got[1, 0, 4] and not got[1, 2, 4] and not got[2, :, 0].any()
    assert np.array_equal(got, want)


def test_joint_observation_matches_numpy():
    """View counts and the conditioning det(H_i) / (tr(H_i) / 3)^3 of each joint against numpy from the normal blocks
    of Eq. (4) (to 1e-12 relative: the blocks are summed in another order); zero below two views."""
    scene = st_opt.synthetic.scene(4, "half", 4.0, 12, seed=5)
    problem = scene.problem()
    w = np.array(problem.confidences)
    w[0, :3, 2] = 0.0                  # one view
    w[1, :, 5] = 0.0                   # none
    w[2, 1, 7] = 0.0                   # three views
    fm = _kernels.frame_major
    counts, conditioning = _kernels.joint_observation(fm(problem.projections), fm(problem.keypoints), w)
    assert np.array_equal(counts, np.count_nonzero(w > 0, axis=1))
    P, x = problem.projections, problem.keypoints
    rows = x[..., None] * P[:, :, None, 2:3, :] - P[:, :, None, :2, :]             # (F, C, J, 2, 4)
    N = np.einsum("fcj,fcjrk,fcjrl->fjkl", w, rows, rows)
    H = N[..., :3, :3]
    want = np.clip(np.linalg.det(H) / (np.trace(H, axis1=-2, axis2=-1) / 3.0) ** 3, 0.0, 1.0)
    want[counts < 2] = 0.0
    assert conditioning[0, 2] == 0.0 and conditioning[1, 5] == 0.0 and conditioning[2, 7] > 0.0
    assert np.allclose(conditioning, want, rtol=1e-12, atol=1e-15)
