"""sdp: Shor's relaxation gives valid lower bounds, and the global optimum where it is tight.

Independent truths: the official vectors, noise-free virtual data (the truth is the global optimum,
objective ~0), feasible points from other methods (the official ST output, SLSQP local optima from
several starts, lagrangian's KKT points, each rescaled to the exact bone lengths), and invariance
to the units of length.

Tolerances, and why they hold:
- bound validity: lower_bound <= f(any feasible point) * (1 + 1e-11). The bound is recomputed in
  float64 from the solver's duals by weak duality, so only rounding separates it from a valid
  bound: two evaluations of objectives of ~1e10-1e12 agree to ~1e-13 relative (measured <= 2.2e-13).
  The solver's own optimum would fail this (Clarabel's is measured up to 6e-8 relative above the
  recovered objective), and so did the corrected dual objective before it accounted for rounding
  (noise-free chains), so the test can fail.
- where a frame is certified, its objective is <= every other feasible objective plus its own
  duality gap, which the certificate bounds by gap_tol = 1e-6 relative (measured <= 6e-9).
- joints where both sdp and lagrangian hold the global optimum: 1e-2 mm. Clarabel's primal Z is
  accurate to ~1e-8, its leading eigenvector to a few micrometres (measured <= 5.4e-3 mm); SCS at
  eps 1e-9 to ~1e-5 mm.
- multipliers against lagrangian's: 1e-2 relative (measured <= 2e-4 with Clarabel).
- units (mm vs m): lower bound 1e-8 relative, joints 1e-2 mm (solver accuracy as above; the
  objective itself is unit-invariant because the projections absorb the factor 1000).
- chordal form (the default) against the dense form (``form="dense"``), the same relaxation by
  Grone's theorem: lower bounds within 1e-6 relative (each is a float64 weak-duality bound within
  its solve's ~1e-8 of the common optimum; measured <= 6.7e-9 on these frames, non-tight ones
  included), the same tightness and certificates, certified points within 5e-2 mm of each other
  (FORMS_JOINT_TOL_MM). The comparison can fail: flipping the sign of the chordal LMI's linear
  terms fails 4 of the 6 cross-checks, dropping its ||u0||^2 corner term all 6 (tried once).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as hst
from scipy.optimize import minimize

import st_opt
from st_opt import Status
from st_opt.solvers import sdp as sdp_module
from conftest import CHAIN, hard_chain_problem, official_cases

BOUND_RTOL = 1e-11
JOINT_TOL_MM = 1e-2
#: The two forms' certified points: each is accurate to its solver's tolerance only, and where the
#: objective is flat (chain, 150 px) the dense form's was measured 2.3e-2 mm from newton's certified
#: optimum (the chordal form's 6.8e-3 mm), so their difference is allowed the sum, rounded up.
FORMS_JOINT_TOL_MM = 5e-2

PARENTS, NAMES, CASES = official_cases()
#: A handful of official cases with noise and at least 3 cameras (the SDP costs seconds per frame).
_SETTINGS = ("c=4 half sigma=2.0", "c=3 round sigma=6.0", "c=6 round sigma=20.0", "c=8 round sigma=10.0")
OFFICIAL_SDP = [next(c for c in CASES if str(c["setting"]) == name) for name in _SETTINGS]


# -- independent feasible points ------------------------------------------------------------------
def rescaled(bones, lengths):
    """Bone vectors scaled to the exact lengths: a feasible point of Eq. (9)."""
    return bones * (lengths / np.linalg.norm(bones, axis=-1))[..., None]


def feasible_objective(problem, joints):
    """Eq. (4) at the joints' bone directions with exact lengths and the optimal root, shape (F,)."""
    red = problem.reduced
    b = rescaled(problem.skeleton.bone_vectors(joints), problem.bone_lengths)
    return problem.objective.value(red.joints(b))


def slsqp_objectives(problem, frame, n_random=3, seed=0):
    """Objectives of SLSQP local optima of Eq. (8)-(9) from b0 and random starts, made exactly feasible."""
    red = problem.reduced
    L = problem.bone_lengths[frame]
    A = red.A[frame]
    mu = np.linalg.eigvalsh(A)[-1]
    s = np.sqrt(np.mean(L**2))
    At, u0, ell2 = A / mu, red.b0[frame].ravel() / s, (L / s) ** 2
    nb = L.size

    def fun(u):
        d = u - u0
        g = At @ d
        return 0.5 * d @ g, g

    def cons(u):
        return np.einsum("ja,ja->j", u.reshape(nb, 3), u.reshape(nb, 3)) - ell2

    def cons_jac(u):
        J = np.zeros((nb, 3 * nb))
        J[np.repeat(np.arange(nb), 3), np.arange(3 * nb)] = 2.0 * u
        return J

    rng = np.random.default_rng(seed)
    starts = [red.b0[frame] / s] + [rng.standard_normal((nb, 3)) for _ in range(n_random)]
    values = []
    for start in starts:
        x0 = rescaled(start[None], (L / s)[None])[0].ravel()
        res = minimize(fun, x0, jac=True, method="SLSQP",
                       constraints=[{"type": "eq", "fun": cons, "jac": cons_jac}],
                       options={"ftol": 1e-15, "maxiter": 1000})
        b = np.broadcast_to(red.b0, red.b0.shape).copy()
        b[frame] = rescaled(res.x.reshape(1, nb, 3) * s, L[None])[0]
        values.append(problem.objective.value(red.joints(b))[frame])
    return np.array(values)


def official_problem(case):
    skel = st_opt.skeletons.get("h36m-root-first")
    return st_opt.Problem(skel, case["projections"][None], case["keypoints_2d"][None], case["confidences"][None],
                          case["bone_lengths"][None])


def chain_problem(seed, n_cameras=3, sigma=5.0):
    """A random 5-joint chain seen by a camera ring, with pixel noise sigma."""
    rng = np.random.default_rng(seed)
    L = rng.uniform(150, 400, size=4)
    dirs = rng.standard_normal((4, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    X = np.concatenate([np.zeros((1, 3)), np.cumsum(L[:, None] * dirs, axis=0)])
    X -= X.mean(axis=0)
    P = st_opt.synthetic.camera_ring(n_cameras, "half")
    x = st_opt.synthetic.project(P, X) + sigma * rng.standard_normal((n_cameras, 5, 2))
    return st_opt.Problem(CHAIN, P, x[None], bone_lengths=L[None]), X


# -- official vectors --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def official_runs():
    runs = []
    for case in OFFICIAL_SDP:
        problem = official_problem(case)
        runs.append((case, problem, st_opt.solve(problem, "sdp"), st_opt.solve(problem, "lagrangian")))
    return runs


def test_official_bound_is_below_every_feasible_point(official_runs):
    assert len(official_runs) == 4
    for case, problem, res, lag in official_runs:
        feasible = [feasible_objective(problem, case["x_st"][None])[0],
                    feasible_objective(problem, lag.joints)[0],
                    feasible_objective(problem, case["x_gt"][None])[0],
                    *slsqp_objectives(problem, 0)]
        assert np.isfinite(res.lower_bound[0])
        for f in feasible:
            assert res.lower_bound[0] <= f * (1 + BOUND_RTOL), (case["setting"], res.lower_bound[0], f)
        assert res.lower_bound[0] <= res.objective[0] * (1 + BOUND_RTOL)


def test_official_tight_and_certified_global_optimum(official_runs):
    """All four cases are tight; the certified point beats every other feasible point up to its gap."""
    for case, problem, res, lag in official_runs:
        assert res.extras["tight"][0] and res.certified[0], case["setting"]
        assert res.status[0] == Status.OPTIMAL
        gap = res.extras["duality_gap"][0]
        assert 0 <= gap <= 1e-6 * abs(res.objective[0]) * (1 + 1e-9)
        others = [feasible_objective(problem, case["x_st"][None])[0], feasible_objective(problem, lag.joints)[0],
                  *slsqp_objectives(problem, 0)]
        assert res.objective[0] <= min(others) + gap + BOUND_RTOL * abs(res.objective[0])
        assert res.kkt.feasibility[0] < 1e-9                    # rescaled to the exact lengths


def test_official_agrees_with_lagrangian_global_points(official_runs):
    """Where lagrangian's KKT point has A + 2 Lambda > 0 it is the global optimum too."""
    for case, problem, res, lag in official_runs:
        assert lag.status[0] == Status.SOLVED and lag.kkt.min_eig[0] > 0, case["setting"]
        assert np.abs(res.joints - lag.joints).max() < JOINT_TOL_MM
        rel = np.abs(res.multipliers - lag.multipliers).max() / np.abs(lag.multipliers).max()
        assert rel < 1e-2, rel
        # the bound matches lagrangian's (feasible-rescaled) objective to the certificate's accuracy
        f_lag = feasible_objective(problem, lag.joints)[0]
        assert abs(f_lag - res.lower_bound[0]) <= 1e-6 * abs(f_lag)


# -- noise-free, units, backends -------------------------------------------------------------------
def test_noise_free_is_tight_at_the_truth(clean_scene):
    problem = clean_scene.problem().subset(slice(0, 1))
    res = st_opt.solve(problem, "sdp")
    assert res.extras["tight"][0]
    assert np.abs(res.joints - clean_scene.joints[:1]).max() < 1e-3       # measured 1.7e-5 mm
    # the truth is feasible with objective ~1e-19: the bound must not exceed it
    truth = problem.objective.value(clean_scene.joints[:1])[0]
    assert res.lower_bound[0] <= truth + 1e-12


@pytest.fixture(scope="module")
def one_noisy_frame():
    scene = st_opt.synthetic.scene(n_cameras=4, layout="round", sigma=10.0, n_frames=1, seed=3)
    return scene, scene.problem(), st_opt.solve(scene.problem(), "sdp")


def test_units_of_length_do_not_matter(one_noisy_frame):
    """Metres instead of mm: A grows by 1e6, lengths shrink by 1e3; the scaling absorbs both."""
    scene, problem_mm, res_mm = one_noisy_frame
    P_m = scene.projections @ np.diag([1000.0, 1000.0, 1000.0, 1.0])      # P_m [X/1000; 1] = P [X; 1]
    problem_m = st_opt.Problem(scene.skeleton, P_m, scene.keypoints, bone_lengths=scene.bone_lengths / 1000.0)
    res_m = st_opt.solve(problem_m, "sdp")
    assert res_m.certified[0] and res_mm.certified[0]
    assert abs(res_m.lower_bound[0] - res_mm.lower_bound[0]) <= 1e-8 * abs(res_mm.lower_bound[0])
    assert np.abs(1000.0 * res_m.joints - res_mm.joints).max() < JOINT_TOL_MM


def test_scs_agrees_with_clarabel(one_noisy_frame):
    scene, problem, clar = one_noisy_frame
    scs = st_opt.solve(problem, "sdp", solver="scs")
    assert scs.extras["solver"] == "scs" and clar.extras["solver"] == "clarabel"
    assert scs.certified[0] and clar.certified[0]
    assert abs(scs.lower_bound[0] - clar.lower_bound[0]) <= 1e-8 * abs(clar.objective[0])
    assert np.abs(scs.joints - clar.joints).max() < JOINT_TOL_MM
    # each bound is below the other's feasible point
    assert scs.lower_bound[0] <= clar.objective[0] * (1 + BOUND_RTOL)
    assert clar.lower_bound[0] <= scs.objective[0] * (1 + BOUND_RTOL)


def test_result_contract(one_noisy_frame):
    scene, problem, res = one_noisy_frame
    assert res.joints.shape == (1, 17, 3) and np.all(np.isfinite(res.joints))
    assert res.multipliers.shape == (1, 16) and np.all(np.isfinite(res.multipliers))
    assert res.iterations[0] > 0
    assert res.lower_bound.shape == (1,) and np.isfinite(res.lower_bound[0])
    assert res.certified.dtype == bool
    for key in ("tight", "rank_ratio", "relaxation_value", "duality_gap", "cvxpy_status", "solve_seconds"):
        assert np.shape(res.extras[key]) == (1,), key
    assert res.extras["rank_ratio"][0] <= 1e-6
    assert res.kkt.multiplier_source == "solver"


# -- small skeletons: properties, the non-tight case, failures ---------------------------------------
@settings(max_examples=12, deadline=None)
@given(seed=hst.integers(0, 2**31 - 1), n_cameras=hst.sampled_from([2, 3]),
       sigma=hst.sampled_from([0.0, 5.0, 40.0, 150.0]))
def test_chain_bound_below_local_optima(seed, n_cameras, sigma):
    problem, X = chain_problem(seed, n_cameras, sigma)
    res = st_opt.solve(problem, "sdp")
    local = slsqp_objectives(problem, 0, n_random=3, seed=seed)
    truth = feasible_objective(problem, X[None])[0]
    assert np.isfinite(res.lower_bound[0])
    # + 1e-9: noise-free chains have f ~ 1e-19, where only an absolute rounding allowance makes sense
    assert res.lower_bound[0] <= min(local.min(), truth, res.objective[0]) * (1 + BOUND_RTOL) + 1e-9
    if res.certified[0]:
        assert res.objective[0] <= local.min() + res.extras["duality_gap"][0] + BOUND_RTOL * abs(local.min())


@pytest.mark.parametrize("trial", [123, 184])
def test_not_tight_is_reported_and_the_bound_still_holds(trial):
    problem = hard_chain_problem(trial)
    res = st_opt.solve(problem, "sdp")
    assert not res.extras["tight"][0] and res.extras["rank_ratio"][0] > 1e-3
    assert not res.certified[0] and res.status[0] == Status.SOLVED
    # here A + 2 Lambda is singular at the optimum: the corrected dual objective carries the bound
    assert np.isfinite(res.extras["dual_objective"][0])
    local = slsqp_objectives(problem, 0, n_random=4, seed=trial)
    assert res.lower_bound[0] <= min(local.min(), res.objective[0]) * (1 + BOUND_RTOL)
    assert res.extras["duality_gap"][0] > 1e-6 * res.objective[0]        # a real gap, not rounding


def test_iteration_limit_is_flagged_and_the_bound_still_holds():
    problem, X = chain_problem(1, 3, 5.0)
    with pytest.warns(RuntimeWarning, match=r"1 of 1 frame\(s\) not solved by clarabel"):
        res = st_opt.solve(problem, "sdp", solver_options={"max_iter": 1})
    assert res.status[0] == Status.MAX_ITERATIONS and not res.success
    assert res.extras["cvxpy_status"][0] == "user_limit"
    assert not res.certified[0]
    assert res.lower_bound[0] <= feasible_objective(problem, X[None])[0]


def test_reduced_accuracy_is_flagged():
    problem, X = chain_problem(1, 3, 5.0)
    with pytest.warns(RuntimeWarning, match="reduced accuracy"):
        res = st_opt.solve(problem, "sdp", solver="scs", solver_options={"max_iters": 5})
    assert res.extras["cvxpy_status"][0] == "optimal_inaccurate"
    assert res.status[0] == Status.UNCERTIFIED and not res.certified[0]
    assert res.lower_bound[0] <= feasible_objective(problem, X[None])[0]


@pytest.mark.parametrize("form", ["chordal", "dense"])
def test_backend_failure_gives_nan_and_failed(form):
    """A real Clarabel failure (a large negative regularisation makes its factorisation fail)."""
    problem, _ = chain_problem(1, 3, 5.0)
    with pytest.warns(RuntimeWarning) as record:
        res = st_opt.solve(problem, "sdp", form=form, solver_options={"static_regularization_constant": -10.0})
    assert any("1 of 1 frame(s) not solved by clarabel" in str(w.message) for w in record)
    assert res.extras["cvxpy_status"][0] == "solver_error"
    assert res.status[0] == Status.FAILED and not res.success
    assert np.all(np.isnan(res.joints)) and np.isnan(res.lower_bound[0]) and not res.certified[0]


def test_problem_is_built_once_per_structure_and_is_dpp():
    problem, _ = chain_problem(2, 3, 5.0)
    st_opt.solve(problem, "sdp", form="dense")
    first = sdp_module._CACHE[4]
    st_opt.solve(chain_problem(3, 2, 5.0)[0], "sdp", form="dense")
    assert sdp_module._CACHE[4] is first
    assert first.problem.is_dcp(dpp=True)


def test_chordal_problem_is_canonicalised_once_per_skeleton():
    """One cvxpy problem per tree; a new frame (other cameras, noise, lengths) only loads parameter
    values: cvxpy's cached parametrised program is the same object after the second solve."""
    problem, _ = chain_problem(2, 3, 5.0)
    st_opt.solve(problem, "sdp")
    first = sdp_module._chordal_relaxation(CHAIN)
    program = first.problem._cache.param_prog
    assert program is not None and first.problem.is_dcp(dpp=True)
    st_opt.solve(chain_problem(3, 2, 40.0)[0], "sdp")
    assert sdp_module._chordal_relaxation(CHAIN) is first
    assert first.problem._cache.param_prog is program


def test_bad_options_raise():
    problem, _ = chain_problem(2, 3, 5.0)
    with pytest.raises(st_opt.UnsupportedError, match="clarabel.*scs"):
        st_opt.solve(problem, "sdp", solver="mosek")
    with pytest.raises(st_opt.UnsupportedError, match="solver_options"):
        st_opt.solve(problem, "sdp", solver_options={"no_such_setting": 1})
    with pytest.raises(st_opt.UnsupportedError, match="form: expected one of"):
        st_opt.solve(problem, "sdp", form="sparse")
    with pytest.raises(st_opt.ProblemError, match="rank_tol"):
        st_opt.solve(problem, "sdp", rank_tol=2.0)
    with pytest.raises(st_opt.UnsupportedError, match="unknown option"):
        st_opt.solve(problem, "sdp", tolerance=1e-3)
    no_lengths = st_opt.Problem(problem.skeleton, problem.projections, problem.keypoints)
    with pytest.raises(st_opt.UnsupportedError, match="bone lengths"):
        st_opt.solve(no_lengths, "sdp")


def test_status_map_covers_cvxpy_statuses():
    import cvxpy.settings as s
    for name in (s.OPTIMAL, s.OPTIMAL_INACCURATE, s.INFEASIBLE, s.INFEASIBLE_INACCURATE, s.UNBOUNDED,
                 s.UNBOUNDED_INACCURATE, s.INFEASIBLE_OR_UNBOUNDED, s.USER_LIMIT, s.SOLVER_ERROR):
        assert isinstance(sdp_module.STATUS_MAP[name], Status)
    assert sdp_module.STATUS_MAP[s.OPTIMAL] is Status.SOLVED
    assert sdp_module.STATUS_MAP[s.INFEASIBLE] is Status.INFEASIBLE
    assert sdp_module.STATUS_MAP[s.SOLVER_ERROR] is Status.FAILED


def test_tight_bound_matches_newtons_certified_value(official_runs):
    """Where the relaxation is tight, its bound and newton's certified optimum are the same number
    up to Clarabel's accuracy (the certificate's gap tolerance, 1e-6 relative)."""
    for case, problem, res, lag in official_runs:
        nw = st_opt.solve(problem, "newton")
        assert nw.certified[0] and res.extras["tight"][0], case["setting"]
        assert abs(res.lower_bound[0] - nw.lower_bound[0]) <= 1e-6 * abs(nw.objective[0])
        assert abs(res.lower_bound[0] - nw.objective[0]) <= 1e-6 * abs(nw.objective[0])
        assert res.lower_bound[0] <= nw.objective[0] * (1 + 1e-12)
        assert np.abs(res.joints - nw.joints).max() < JOINT_TOL_MM


# -- the chordal form against the dense one (the same relaxation: Grone's theorem) --------------------
def both_forms(problem):
    return st_opt.solve(problem, "sdp", form="chordal"), st_opt.solve(problem, "sdp", form="dense")


def assert_same_relaxation(chordal, dense):
    """Equal bounds within 1e-6 relative (both are float64 weak-duality bounds from each form's duals,
    within Clarabel's 1e-8 of the common optimum; measured <= 6.7e-9 on these frames, non-tight ones
    included), the same tightness and certificates, and the same point where certified."""
    assert chordal.extras["form"] == "chordal" and dense.extras["form"] == "dense"
    assert np.all(np.isfinite(chordal.lower_bound)) and np.all(np.isfinite(dense.lower_bound))
    rel = np.abs(chordal.lower_bound - dense.lower_bound) / np.abs(dense.lower_bound)
    assert np.all(rel <= 1e-6), rel
    np.testing.assert_array_equal(chordal.extras["tight"], dense.extras["tight"])
    np.testing.assert_array_equal(chordal.certified, dense.certified)
    both = chordal.certified & dense.certified
    assert np.abs(chordal.joints[both] - dense.joints[both]).max(initial=0.0) < FORMS_JOINT_TOL_MM


@pytest.mark.parametrize("seed,sigma", [(0, 5.0), (1, 40.0), (2, 150.0)])
def test_chordal_equals_dense_on_chains(seed, sigma):
    problem, X = chain_problem(seed, 3, sigma)
    chordal, dense = both_forms(problem)
    assert_same_relaxation(chordal, dense)
    assert chordal.lower_bound[0] <= feasible_objective(problem, X[None])[0] * (1 + BOUND_RTOL)
    nw = st_opt.solve(problem, "newton")
    assert chordal.certified[0] and nw.certified[0]
    assert np.abs(chordal.joints - nw.joints).max() < JOINT_TOL_MM           # measured <= 6.8e-3 mm


@pytest.mark.parametrize("trial", [123, 184])
def test_chordal_equals_dense_where_not_tight(trial):
    chordal, dense = both_forms(hard_chain_problem(trial))
    assert not chordal.extras["tight"][0] and not chordal.certified[0]
    assert_same_relaxation(chordal, dense)


def test_chordal_equals_dense_on_h36m_and_agrees_with_newton(one_noisy_frame):
    """One tight h36m frame: both forms certify, with newton's certified optimum."""
    scene, problem, chordal = one_noisy_frame
    dense = st_opt.solve(problem, "sdp", form="dense")
    assert_same_relaxation(chordal, dense)
    nw = st_opt.solve(problem, "newton")
    assert chordal.certified[0] and nw.certified[0]
    assert abs(chordal.lower_bound[0] - nw.objective[0]) <= 1e-6 * abs(nw.objective[0])
    assert chordal.lower_bound[0] <= nw.objective[0] * (1 + 1e-12)
    assert np.abs(chordal.joints - nw.joints).max() < JOINT_TOL_MM       # measured <= 6e-4 mm


@pytest.mark.filterwarnings("ignore:newton")         # newton's own report on this hard frame
def test_h36m_frame_that_is_not_tight():
    """4 cameras on a circle, sigma 20 px, seed 7, frame 20: the relaxation is not tight (rank ratio
    1e-2 chordal, 3e-3 dense, relative gap ~9e-4). Neither form certifies it, and each bound is below
    ipopt's and newton's objectives (made exactly feasible)."""
    problem = st_opt.synthetic.scene(4, "round", 20.0, 100, seed=7).problem().subset([20])
    chordal, dense = both_forms(problem)
    assert_same_relaxation(chordal, dense)
    assert not chordal.extras["tight"][0] and chordal.extras["rank_ratio"][0] > 1e-4
    assert not chordal.certified[0] and chordal.status[0] == Status.SOLVED
    best = min(feasible_objective(problem, st_opt.solve(problem, "ipopt").joints)[0],
               feasible_objective(problem, st_opt.solve(problem, "newton").joints)[0])
    for res in (chordal, dense):
        assert res.lower_bound[0] <= best * (1 + BOUND_RTOL)
        assert res.extras["duality_gap"][0] > 1e-6 * res.objective[0]        # a real gap, not rounding


def test_frames_with_an_undetermined_joint_get_no_bound():
    """A joint seen by one camera only: the problem's prior places it, but neither form gives a bound
    or a certificate for that frame; the other frame is unaffected."""
    problem, _ = chain_problem(4, 3, 5.0)
    x = np.concatenate([problem.keypoints, problem.keypoints])
    conf = np.ones(x.shape[:-1])
    conf[1, 1:, 4] = 0.0                                   # frame 1: the chain's end seen by camera 0 only
    two = st_opt.Problem(CHAIN, problem.projections[0], x, conf, np.concatenate([problem.bone_lengths] * 2))
    assert not two.determined_joints()[1].all()
    for form in ("chordal", "dense"):
        with pytest.warns(RuntimeWarning, match="fewer than two views"):
            res = st_opt.solve(two, "sdp", form=form)
        assert np.isnan(res.lower_bound[1]) and not res.certified[1], form
        assert np.all(np.isfinite(res.joints[1])), form
        assert np.isfinite(res.lower_bound[0]) and res.certified[0], form



def test_chordal_tightness_reads_only_the_returned_blocks():
    """Without Clarabel's completion of W, the blocks' entries off the problem's pattern come back
    as zeros: the blocks are then not rank one, and the frame is reported not tight and not
    certified (conservative), while its bound, from the multipliers alone, is unchanged."""
    problem, _ = chain_problem(1, 3, 5.0)
    completed = st_opt.solve(problem, "sdp")
    blank = st_opt.solve(problem, "sdp", solver_options={"chordal_decomposition_complete_dual": False})
    assert completed.extras["tight"][0] and completed.certified[0]
    assert not blank.extras["tight"][0] and not blank.certified[0]
    assert abs(blank.lower_bound[0] - completed.lower_bound[0]) <= 1e-9 * abs(completed.lower_bound[0])


def test_chordal_equals_dense_with_scs():
    """SCS has no chordal decomposition: it solves the chordal form's LMI as one dense cone, and
    must still reach the dense form's bound (measured 4e-14 relative on h36m frames)."""
    problem, _ = chain_problem(1, 3, 40.0)
    chordal = st_opt.solve(problem, "sdp", solver="scs")
    dense = st_opt.solve(problem, "sdp", solver="scs", form="dense")
    assert chordal.extras["solver"] == "scs" == dense.extras["solver"]
    assert_same_relaxation(chordal, dense)
