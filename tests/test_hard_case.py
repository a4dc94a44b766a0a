"""``newton`` in the hard case: constructed frames with a known answer (st_opt/solvers/_hard_case.py).

- One bone, two cameras, placed so that the trust-region subproblem's hard case holds exactly:
  :math:`b_0` orthogonal to the eigenvector of A's smallest eigenvalue and
  :math:`\\|(A - \\mu_{\\min} I)^+ \\beta\\| < L`. The global minimisers are then known in closed form
  (Moré and Sorensen 1983): :math:`\\lambda^\\star = -\\mu_{\\min}/2` and
  :math:`b^\\star = (A - \\mu_{\\min} I)^+\\beta \\pm z v_{\\min}` with
  :math:`z^2 = L^2 - \\|(A - \\mu_{\\min}I)^+\\beta\\|^2`; a dense grid over the sphere checks them too.
- Two cameras with the middle joint of a chain near their baseline (its H block nearly singular
  along it), against IPOPT from many starts.
- A frame whose relaxation is not tight (verified by ``sdp``: the relaxation's value is far below
  the best feasible point), which must not be certified, and whose bound must not exceed the
  relaxation's value (no Lagrangian bound can).
- The dual value itself, against its closed form in extended precision.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt.result import Status
from st_opt.solvers import _hard_case
from st_opt.synthetic import camera_ring, project
from st_opt.testing import multistart_best


def _solve(problem, method="newton", **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return st_opt.solve(problem, method, **options)


def _one_bone_hard_case(L=400.0, delta=80.0):
    """A one-bone frame (noise-free, two cameras) whose bone direction b0 is moved, by a fixed-point
    iteration, until it is orthogonal to the weakest eigenvector of A (A depends on where the joints are)."""
    skel = st_opt.Skeleton([-1, 0])
    P = camera_ring(2, "half")
    X0, u = np.array([150.0, -40.0, 100.0]), np.array([0.0, 1.0, 0.0])
    for _ in range(20):
        problem = st_opt.Problem(skel, P, project(P, np.array([X0, X0 + delta * u])), bone_lengths=[L])
        w, V = np.linalg.eigh(problem.reduced.A[0])
        b0 = problem.reduced.b0[0, 0]
        if abs(V[:, 0] @ b0) <= 1e-14 * np.linalg.norm(b0):
            return problem, w, V
        u = u - (u @ V[:, 0]) * V[:, 0]
        u /= np.linalg.norm(u)
    raise AssertionError("the fixed-point iteration did not make b0 orthogonal to the weak direction")


def test_one_bone_trust_region_hard_case_has_its_closed_form_answer():
    problem, w, V = _one_bone_hard_case()
    red = problem.reduced
    L = problem.bone_lengths[0, 0]
    beta = red.A[0] @ red.b0[0, 0]
    p = V[:, 1:] @ ((V[:, 1:].T @ beta) / (w[1:] - w[0]))           # (A - mu_min I)^+ beta
    assert np.linalg.norm(p) < 0.5 * L                                # the hard case, with a margin
    z = np.sqrt(L ** 2 - p @ p)
    minimisers = np.array([p + z * V[:, 0], p - z * V[:, 0]])
    f_star = red.value(minimisers[:1, None])[0]
    res = _solve(problem)
    assert res.status == Status.OPTIMAL and res.certified
    assert res.extras["hard_case_resolved"][0] and res.extras["certified_by"][0] == "completion"
    # The objective to 1e-12 relative (the closed form and newton's point both rounded once, about 1e-15),
    # the bone to 1e-6 mm of one of the two minimisers (|b| = 400 mm, so 2.5e-9 relative), the multiplier
    # to 1e-9 relative.
    assert abs(res.objective - f_star) <= 1e-12 * f_star
    b = problem.skeleton.bone_vectors(res.joints)[0]
    assert min(np.linalg.norm(b - m) for m in minimisers) <= 1e-6
    assert np.isclose(res.multipliers[0], -w[0] / 2, rtol=1e-9, atol=0)
    # The bound is valid and within the certificate's tolerance.
    assert f_star - 1e-9 * f_star <= res.lower_bound <= f_star
    # Brute force over the sphere (0.25 degree grid): nothing lower than the closed form, and the grid's
    # best within the grid's resolution (a 0.25 deg step moves b by 1.7 mm: f changes by 1e-4 relative).
    th, ph = np.meshgrid(np.linspace(0, np.pi, 721), np.linspace(-np.pi, np.pi, 1441))
    B = L * np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    A = red.A[0]
    f_grid = 0.5 * np.einsum("ni,ij,nj->n", B - red.b0[0, 0], A, B - red.b0[0, 0]) + red.minimum[0]
    assert f_grid.min() >= f_star * (1 - 1e-12)
    assert f_grid.min() <= f_star * (1 + 1e-4)


def test_near_hard_case_one_bone_matches_the_secular_equation():
    """Not exactly hard (b0 tilted off the orthogonal plane by 1e-3): the answer is the root of the
    trust-region secular equation ||(A + 2 lambda)^-1 beta|| = L with A + 2 lambda > 0, found by bisection
    in the eigenbasis (an independent solution), where newton's iterates run close to the boundary."""
    skel = st_opt.Skeleton([-1, 0])
    P = camera_ring(2, "half")
    X = np.array([[150.0, -40.0, 100.0], [150.0, 40.0, 100.0]])
    L = 400.0
    problem = st_opt.Problem(skel, P, project(P, X), bone_lengths=[L])
    red = problem.reduced
    A = red.A[0]
    beta = A @ red.b0[0, 0]
    w, V = np.linalg.eigh(A)
    c = V.T @ beta
    assert 1e-4 < abs(c[0]) / np.linalg.norm(c) < 1e-2                       # nearly, not exactly, hard
    norm = lambda lam: np.linalg.norm(c / (w + 2 * lam))
    lo, hi = -w[0] / 2 * (1 - 1e-15), 1e12                                   # norm(lo) > L > norm(hi)
    assert norm(lo) > L > norm(hi)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if norm(mid) > L else (lo, mid)
    b_star = V @ (c / (w + 2 * hi))
    f_star = red.value(b_star[None, None])[0]
    res = _solve(problem)
    assert res.status == Status.OPTIMAL and res.certified
    # 1e-10 relative: the bisection's lambda is exact to rounding, but b depends on it through
    # 1/(w_0 + 2 lambda), about 1e3 times amplified near the boundary.
    assert abs(res.objective - f_star) <= 1e-10 * f_star
    assert np.linalg.norm(problem.skeleton.bone_vectors(res.joints)[0] - b_star) <= 1e-4      # mm
    assert res.lower_bound <= res.objective


def test_chain_with_a_joint_near_the_baseline_is_certified_and_optimal():
    """Two cameras; the middle joint of a 3-joint chain on the segment between their centres, 5 mm off it,
    so its H block is nearly singular along the baseline (conditioning 4e-6). The truth: IPOPT from 12
    starts (st, and 11 moved by 200 mm)."""
    skel = st_opt.Skeleton([-1, 0, 1])
    P = camera_ring(2, "half")
    centres = np.array([-np.linalg.solve(p[:, :3], p[:, 3]) for p in P])
    mid = centres[0] + 0.3 * (centres[1] - centres[0])
    X = np.array([mid + [0, 300, 0], mid + [5.0, 0, 5.0], mid + [0, -300, 0]])
    x = project(P, X) + np.random.default_rng(0).normal(scale=2.0, size=(2, 3, 2))
    problem = st_opt.Problem(skel, P, x, bone_lengths=1.3 * np.linalg.norm(X[1:] - X[:-1], axis=1))
    assert problem.joint_conditioning()[0, 1] < 1e-5
    res = _solve(problem)
    best = multistart_best(problem, starts=12, spread=200.0)[0]
    assert res.certified
    # A certificate within gap_tol = 1e-9 (relative) of the bound: no start may beat it by more.
    assert res.objective <= best * (1 + 1e-9)
    assert res.lower_bound <= best


@pytest.fixture(scope="module")
def non_tight():
    """Frame 27 of a 4-camera 20 px virtual scene (seed 2): sdp's relaxation has rank ratio 1.5e-3 and a
    value 6e-5 (relative) below the best point found; newton's completion cannot certify it."""
    scene = st_opt.synthetic.scene(4, "round", 20.0, 40, seed=2)
    problem = scene.problem().subset([27])
    return problem, _solve(problem, "sdp")


def test_non_tight_frame_is_not_certified_and_its_bound_is_below_the_relaxation(non_tight):
    problem, sdp = non_tight
    res = _solve(problem)
    best = multistart_best(problem, starts=6)
    # Non-tight, independently: the relaxation's float64 bound is more than 1e-5 below the best feasible point.
    assert not sdp.certified[0] and sdp.lower_bound[0] < best[0] * (1 - 1e-5)
    assert not res.certified[0] and res.status[0] == Status.UNCERTIFIED
    assert res.extras["fallback"][0] and not res.extras["hard_case_resolved"][0]
    # Every Lagrangian bound is at most the relaxation's optimum (Lagrangian dual = Shor relaxation);
    # sdp's reported optimum is accurate to about 1e-8 relative (Clarabel's tolerances).
    assert np.isfinite(res.lower_bound[0])
    assert res.lower_bound[0] <= sdp.extras["relaxation_value"][0] * (1 + 1e-7)
    assert res.lower_bound[0] <= res.objective[0] and res.objective[0] <= best[0] * (1 + 1e-9)


def test_sdp_certifier_raises_the_bound_of_a_non_tight_frame(non_tight):
    problem, sdp = non_tight
    plain = _solve(problem)
    res = _solve(problem, certifier="sdp")
    assert not res.certified[0]                                    # still not tight
    assert res.lower_bound[0] >= max(plain.lower_bound[0], sdp.lower_bound[0])
    assert res.lower_bound[0] <= res.objective[0]
    with pytest.raises(st_opt.ProblemError, match="certifier: expected 'sdp' or 'none'"):
        _solve(problem, certifier="mosek")


def test_dual_bound_is_the_dual_function_and_never_above_a_feasible_point():
    """dual_bound against the closed form d - 1/2 beta^T (A + 2 Lambda)^-1 beta - lambda^T L in extended
    precision (long double), at random positive-definite multipliers, and against feasible points."""
    scene = st_opt.synthetic.scene(4, "round", 20.0, 5, seed=3)
    problem = scene.problem()
    red = problem.reduced
    F, nb = problem.n_frames, problem.skeleton.n_bones
    L2 = problem.bone_lengths ** 2
    rng = np.random.default_rng(1)
    A = red.A
    w_min = np.linalg.eigvalsh(A)[:, 0]
    lam = rng.uniform(-0.4, 3.0, size=(F, nb)) * (w_min / 2)[:, None]        # M >= A - 0.4 w_min I > 0
    phi = _hard_case.dual_bound(red, np.arange(F), lam, L2)
    assert np.all(np.isfinite(phi))
    for f in range(F):
        M = (A[f] + np.diag(2 * np.repeat(lam[f], 3))).astype(np.longdouble)
        beta = (A[f] @ red.b0[f].reshape(-1)).astype(np.longdouble)
        d = np.longdouble(red.minimum[f]) + beta @ red.b0[f].reshape(-1).astype(np.longdouble) / 2
        x = np.linalg.solve(M.astype(float), beta.astype(float)).astype(np.longdouble)
        for _ in range(3):                                          # refinement in long double
            x += np.linalg.solve(M.astype(float), (beta - M @ x).astype(float))
        exact = d - beta @ x / 2 - lam[f].astype(np.longdouble) @ L2[f].astype(np.longdouble)
        # The closed form cancels d (about 1e3 times f here), so long double's 1e-19 leaves 1e-16 of f;
        # the bound sits below it by its rounding margin (about 1e-14 of f), never above.
        assert float(exact) - 1e-12 * abs(float(exact)) <= phi[f] <= float(exact) + 1e-15 * abs(float(exact))
    # Weak duality against feasible points: the st solution, scaled onto the lengths.
    st = _solve(problem, "st")
    assert np.all(phi <= st.objective)


def test_bound_is_minus_infinity_where_the_multipliers_are_not_positive_definite():
    scene = st_opt.synthetic.scene(4, "round", 5.0, 3, seed=0)
    problem = scene.problem()
    red = problem.reduced
    w = np.linalg.eigvalsh(red.A)[:, 0]
    lam = np.repeat((-w / 2 * 1.01)[:, None], problem.skeleton.n_bones, axis=1)    # M has a negative eigenvalue
    assert np.all(_hard_case.dual_bound(red, np.arange(3), lam, problem.bone_lengths ** 2) == -np.inf)
