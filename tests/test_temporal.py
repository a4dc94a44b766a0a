"""Temporal terms: objective terms over windows of consecutive frames (``Smoothness``), through the term
mechanism into ipopt, sqp and the shared diagnostics.

Independent truths: the finite differences written out in numpy; the exact minimiser of a quadratic
(the algebraic objective plus the smoothness term, no constraint) from one dense linear solve; a
smooth virtual motion with known joints. Tolerances are stated where used.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt import Status
from st_opt.constraints import SharedLengths
from st_opt.exceptions import ProblemError, UnsupportedError
from st_opt.objectives import Reprojection, Smoothness


@pytest.fixture(scope="module")
def smooth():
    """A smooth motion, 3 cameras, 2 px, 12 frames: small enough for dense checks."""
    return st_opt.synthetic.smooth_scene(n_cameras=3, sigma=2.0, n_frames=12, seed=4)


def _difference(X, order):
    return np.diff(X, n=order, axis=0)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_value_gradient_and_hessian_are_those_of_the_finite_differences(smooth, order):
    w = 0.7
    problem = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, constraints=[Smoothness(order, w)])
    term = problem.soft_terms[0]
    X = smooth.joints + np.random.default_rng(order).normal(scale=5.0, size=smooth.joints.shape)
    kappa = np.median(problem.pixel_scale())                   # the objective's value of 1 px in one view
    F, J = X.shape[:2]
    n = 3 * J
    # value: kappa w^2 sum ||Delta^k X||^2, each window's at its first frame
    per_window = kappa * w**2 * np.einsum("fja,fja->f", _difference(X, order), _difference(X, order))
    assert np.allclose(term.value(X)[:F - order], per_window, rtol=1e-12)
    assert np.all(term.value(X)[F - order:] == 0)
    # Hessian: 2 kappa w^2 (D^T D) kron I, D the difference matrix; gradient = H x (a quadratic)
    D = np.diff(np.eye(F), n=order, axis=0)
    H = 2 * kappa * w**2 * np.kron(D.T @ D, np.eye(n))
    assert np.allclose(term.gradient(X).ravel(), H @ X.ravel(), rtol=1e-10, atol=1e-9 * np.abs(H).max())
    full = np.zeros((F * n, F * n))
    for d, band in enumerate(term.hessian_band(X)):
        for f in range(F - d):
            full[f * n:(f + 1) * n, (f + d) * n:(f + d + 1) * n] = band[f]
            full[(f + d) * n:(f + d + 1) * n, f * n:(f + 1) * n] = band[f].T
    assert np.allclose(full, H, rtol=0, atol=1e-12 * np.abs(H).max())
    assert np.allclose(term.hessian(X), [H[f * n:(f + 1) * n, f * n:(f + 1) * n] for f in range(F)])
    patterns = term.hessian_patterns()
    assert len(patterns) == order + 1 and all(np.array_equal(p, np.eye(n, dtype=bool)) for p in patterns)


def test_weight_units_and_rate(smooth):
    """weight is in pixels per unit of difference: a difference of 1 mm/frame of one joint costs kappa w^2,
    what a w-pixel error in one view costs; with rate, the derivative (r^k Delta^k) is weighed instead."""
    F, J = smooth.joints.shape[:2]
    X = np.zeros((F, J, 3))
    X[:, 0, 0] = np.arange(F)                                   # joint 0 moves 1 mm per frame
    make = lambda term: st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, constraints=[term])
    problem = make(Smoothness(1, 3.0))
    kappa = np.median(problem.pixel_scale())
    assert np.allclose(problem.soft_terms[0].value(X)[:F - 1], kappa * 3.0**2)
    per_second = make(Smoothness(2, 0.01, rate=50.0)).soft_terms[0]
    per_frame = make(Smoothness(2, 0.01 * 50.0**2)).soft_terms[0]
    Y = smooth.joints
    assert np.allclose(per_second.value(Y), per_frame.value(Y), rtol=1e-12)
    # the weight is a parameter: the same compiled form for any weight, another one for another order
    assert per_second.key() == per_frame.key() != make(Smoothness(1, 0.01)).soft_terms[0].key()


def test_kappa_follows_the_objective(smooth):
    """With the pixel objective the term is in pixels^2 (kappa: the mean confidence), not in Eq. 4's units."""
    P = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, 0.5 * np.ones(smooth.keypoints.shape[:3]),
                       constraints=[Smoothness(1, 2.0)], objective=Reprojection())
    assert np.allclose(P.soft_terms[0].frame_parameters(), 0.5)


def test_subsets_keep_only_whole_windows(smooth):
    problem = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, constraints=[Smoothness(2, 1.0)])
    term = problem.soft_terms[0]
    assert term.window_starts().tolist() == list(range(10))
    sub = problem.subset(np.array([0, 1, 2, 3, 5, 6, 7, 8]))
    assert sub.soft_terms[0].window_starts().tolist() == [0, 1, 4, 5]          # 0-1-2, 1-2-3, 5-6-7, 6-7-8
    assert problem.frame(3).soft_terms[0].window_starts().size == 0


def _quadratic_minimiser(problem):
    """The exact minimiser of Eq. 4 plus the temporal terms (no constraint): one dense linear solve."""
    red = problem.reduced
    F, J = problem.n_frames, problem.n_joints
    n = 3 * J
    H = np.zeros((F * n, F * n))
    g = np.zeros(F * n)
    for f in range(F):
        block = np.zeros((n, n))
        for j in range(J):
            block[3 * j:3 * j + 3, 3 * j:3 * j + 3] = 2.0 * red.H[f, j]
        H[f * n:(f + 1) * n, f * n:(f + 1) * n] += block
        g[f * n:(f + 1) * n] -= block @ red.joint_minimisers[f].ravel()
    X0 = np.zeros((F, J, 3))
    for t in problem.soft_terms:                       # quadratic: Hessian constant, gradient at 0
        for d, band in enumerate(t.hessian_band(X0)):
            for f in range(F - d):
                H[f * n:(f + 1) * n, (f + d) * n:(f + d + 1) * n] += band[f]
                if d:
                    H[(f + d) * n:(f + d + 1) * n, f * n:(f + 1) * n] += band[f].T
        g += t.gradient(X0).ravel()
    return np.linalg.solve(H, -g).reshape(F, J, 3)


@pytest.mark.parametrize("method", ["ipopt", "sqp"])
def test_unconstrained_smoothing_is_the_exact_quadratic_minimiser(smooth, method):
    problem = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, constraints=[Smoothness(2, 2.0)])
    truth = _quadratic_minimiser(problem)
    res = st_opt.solve(problem, method)
    assert res.success
    # both solvers stop at relative stationarity <= 1e-9..1e-11 of a well-conditioned quadratic: 1e-6 mm
    assert np.abs(res.joints - truth).max() < 1e-6
    assert res.kkt.stationarity.max() < 1e-6


@pytest.mark.parametrize("lengths", ["fixed", "shared"])
def test_ipopt_and_sqp_agree_with_bones_and_the_diagnostics_measure_the_term(smooth, lengths):
    fixed = smooth.bone_lengths[0] if lengths == "fixed" else None
    cons = [Smoothness(2, 3.0)] + ([SharedLengths()] if lengths == "shared" else [])
    problem = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, bone_lengths=fixed,
                             constraints=cons, objective=Reprojection("huber", 5.0))
    a, b = st_opt.solve(problem, "ipopt"), st_opt.solve(problem, "sqp")
    assert a.success and b.success
    # two exact solvers at their KKT tolerances (1e-6 relative) on a well-posed problem: 1e-4 mm apart
    assert np.abs(a.joints - b.joints).max() < 1e-4
    for r in (a, b):
        assert r.kkt.stationarity.max() < 1e-6 and r.kkt.relative_feasibility.max() < 1e-6
    if lengths == "shared":
        assert np.allclose(np.abs(a.extras["shared_lengths"]), np.abs(b.extras["shared_lengths"]), atol=1e-4)
    # the shared diagnostics include the term's gradient: the per-frame optimum is far from stationary here
    plain = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, bone_lengths=smooth.bone_lengths[0],
                           objective=Reprojection("huber", 5.0))
    per_frame = st_opt.solve(plain, "ipopt").joints
    shared = None if lengths == "fixed" else smooth.bone_lengths[0]
    assert st_opt.diagnostics.kkt(problem, per_frame, shared=shared).stationarity.max() > 1e-3


def test_smoothing_lowers_mpjpe_on_a_smooth_motion_at_10px():
    """The must-show figure in small (40 frames; benchmarks/bench_real_pipeline.py gives it on 100 frames).
    Per-frame ipopt with the true lengths against the same with the term: the smoothed MPJPE must be below
    60% of the per-frame one (measured here: 18.8 and 9.4 mm)."""
    sc = st_opt.synthetic.smooth_scene(n_cameras=4, sigma=10.0, n_frames=40, seed=0)
    L = sc.bone_lengths[0]
    per_frame = st_opt.solve(st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints, bone_lengths=L), "ipopt")
    smooth = st_opt.solve(st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints, bone_lengths=L,
                                         constraints=[Smoothness(2, 1.0)]), "ipopt")
    a, b = st_opt.metrics.mpjpe(per_frame.joints, sc.joints), st_opt.metrics.mpjpe(smooth.joints, sc.joints)
    assert smooth.success and b < 0.6 * a


@pytest.mark.parametrize("method", ["ipopt", "sqp"])
def test_missing_frames_are_bridged(method):
    """Frames with no observation (a gap of 4) are determined by the term: finite, near the truth, flagged
    'partial'; without the term they are 'degenerate' and NaN. Noise-free data and a light weight: the bridged
    poses are the smoothest path through the gap, within 5 mm of the true motion (measured 0.3 mm); observed
    frames stay within 1 mm (measured 0.2 mm: the term pulls the noise-free data that little)."""
    sc = st_opt.synthetic.smooth_scene(n_cameras=3, sigma=0.0, n_frames=24, seed=2)
    w = np.ones(sc.keypoints.shape[:3])
    w[10:14] = 0.0
    L = sc.bone_lengths[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = st_opt.solve(st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints, w, bone_lengths=L), method)
    assert all(s == Status.DEGENERATE for s in plain.status[10:14]) and np.isnan(plain.joints[10:14]).all()
    problem = st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints, w, bone_lengths=L,
                             constraints=[Smoothness(2, 0.1)])
    with pytest.warns(RuntimeWarning, match="bridges them"):
        res = st_opt.solve(problem, method)
    assert all(s == Status.PARTIAL for s in res.status[10:14])
    assert all(s == Status.SOLVED for f, s in enumerate(res.status) if not 10 <= f < 14)
    assert np.isfinite(res.joints).all()
    assert np.linalg.norm(res.joints[10:14] - sc.joints[10:14], axis=-1).max() < 5.0
    assert np.linalg.norm(np.delete(res.joints - sc.joints, range(10, 14), axis=0), axis=-1).max() < 1.0
    assert set(res.joint_status[10:14].ravel()) == {"unseen"}


def test_bad_arguments_and_what_cannot_use_the_term(smooth):
    for bad in (dict(order=4), dict(order=0), dict(weight=0.0), dict(weight=-1.0), dict(weight=np.nan),
                dict(rate=0.0), dict(order=True)):
        with pytest.raises(ProblemError):
            Smoothness(**{"order": 2, **bad})
    with pytest.raises(ProblemError, match="at least 3 frames"):
        st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints[:2], constraints=[Smoothness(2)])
    with pytest.raises(ProblemError, match="batched"):
        st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints[0], constraints=[Smoothness(1)])
    problem = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints,
                             bone_lengths=smooth.bone_lengths[0], constraints=[Smoothness(1)])
    with pytest.raises(UnsupportedError, match="ipopt"):
        st_opt.solve(problem, "st")
    with pytest.raises(UnsupportedError, match="Smoothness couples"):
        st_opt.solve(problem, "ipopt", chunk_frames=4)


def test_bone_length_prior_is_weighed_in_the_objective_s_units(smooth):
    """kappa of the soft length prior follows the objective too: with the pixel objective a length off by
    sigma costs kappa = the mean confidence (one squared pixel), not Eq. 4's depth-weighted scale."""
    from st_opt.constraints import BoneLengthPrior
    w = 0.5 * np.ones(smooth.keypoints.shape[:3])
    prior = BoneLengthPrior(smooth.bone_lengths[0], sigma=10.0)
    pix = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, w, constraints=[prior],
                         objective=Reprojection())
    alg = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, w, constraints=[prior])
    assert np.allclose(pix.soft_terms[0].kappa, 0.5)
    assert np.allclose(alg.soft_terms[0].kappa, alg.pixel_scale())


@pytest.mark.parametrize("method", ["ipopt", "sqp"])
def test_a_frame_or_subset_with_no_whole_window_solves_without_the_term(smooth, method):
    L = smooth.bone_lengths[0]
    problem = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, bone_lengths=L,
                             constraints=[Smoothness(2, 3.0)])
    plain = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, bone_lengths=L)
    for part, reference in ((problem.frame(3), plain.frame(3)), (problem.subset([2, 3]), plain.subset([2, 3]))):
        a, b = st_opt.solve(part, method), st_opt.solve(reference, method)
        assert a.success and np.abs(a.joints - b.joints).max() < 1e-6       # both at their KKT tolerances


def test_a_window_term_of_your_own(smooth):
    """The mechanism is general: a subclass with window = 2 (here the speed of one wrist only, its weight a
    per-frame parameter) reaches ipopt and sqp and the diagnostics like Smoothness; the two solvers agree
    to their tolerances and the wrist's trajectory gets slower than without the term."""
    import casadi as ca
    from st_opt.objectives import ObjectiveTerm

    wrist = smooth.skeleton.joint_index("RWrist")

    class WristSpeed(ObjectiveTerm):
        window = 2

        def _declare(self, problem):
            return {"frame_params": {"w": np.full(problem.n_frames, 1e6)}}

        def expression(self, X, p):
            return p.w[0] * ca.sumsqr(X[1][wrist, :] - X[0][wrist, :])

    L = smooth.bone_lengths[0]
    problem = st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, bone_lengths=L,
                             constraints=[WristSpeed()])
    a, b = st_opt.solve(problem, "ipopt"), st_opt.solve(problem, "sqp")
    assert a.success and b.success and np.abs(a.joints - b.joints).max() < 1e-4
    assert a.kkt.stationarity.max() < 1e-6
    plain = st_opt.solve(st_opt.Problem(smooth.skeleton, smooth.projections, smooth.keypoints, bone_lengths=L), "ipopt")
    speed = lambda J: np.linalg.norm(np.diff(J[:, wrist], axis=0), axis=-1).sum()
    assert speed(a.joints) < speed(plain.joints)
