"""Exact solvers (ipopt, newton) and their optimality certificates.

Tolerances, per solver:
- ipopt vs certified newton: joints agree to <= 1e-4 mm, objectives to 1e-8 relative (assert_agree).
  Both solve the same problem to tolerances (IPOPT tol 1e-11 on the scaled NLP, Newton 1e-10 on
  relative squared lengths) that put the solutions within ~1e-8 mm of each other; 1e-4 mm is the
  issue's bar.
- KKT stationarity <= 1e-8 (relative to ||grad f||) and feasibility <= 1e-6 mm for both.
- Lower bounds: phi(lambda) <= any feasible objective up to 1e-12 relative (rounding of
  objective values of order 1e10), plus 1e-12 of the objective of a 1e-3 px error in every
  observation (noise-free optima are rounding noise, ~1e-18, on either side of zero).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt import Status
from conftest import official_cases
from st_opt.diagnostics import objective_floor
from st_opt.testing import assert_agree, assert_kkt, multistart_best

PARENTS, NAMES, CASES = official_cases()
EXACT = {"ipopt": {}, "newton": {}}


def _official_problem(case):
    skel = st_opt.skeletons.get("h36m-root-first")
    return st_opt.Problem(skel, case["projections"], case["keypoints_2d"], case["confidences"], case["bone_lengths"])


@pytest.fixture(scope="module")
def official_results():
    out = []
    for case in CASES:
        problem = _official_problem(case)
        out.append((case, problem, st_opt.solve(problem, "ipopt"), st_opt.solve(problem, "newton")))
    return out


def test_official_vectors_exact_agreement(official_results):
    for case, problem, ip, nw in official_results:
        assert ip.status == Status.SOLVED, case["name"]
        assert nw.certified and nw.status == Status.OPTIMAL, case["name"]
        assert_agree(ip, nw, atol=1e-4, objective_rtol=1e-8, problem=problem)
        for res in (ip, nw):
            assert_kkt(res, stationarity=1e-8)                     # and the declared relative feasibility
            assert res.kkt.feasibility <= 1e-6, (case["name"], res.solver)
        floor = objective_floor(problem)[0]
        assert nw.lower_bound <= ip.objective * (1 + 1e-12) + 1e-12 * floor


@pytest.fixture(scope="module")
def virtual_results():
    out = []
    for c, layout, sigma in [(3, "half", 4.0), (4, "round", 10.0), (6, "round", 20.0), (8, "half", 2.0)]:
        scene = st_opt.synthetic.scene(c, layout, sigma, 40, seed=c)
        problem = scene.problem()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out.append((problem, st_opt.solve(problem, "ipopt"), st_opt.solve(problem, "newton")))
    return out


def test_virtual_exact_agreement(virtual_results):
    for problem, ip, nw in virtual_results:
        cert = nw.certified
        # Up to 20 px the gap study certifies 94-100% of frames (python -m st_opt.experiments.gap);
        # below 90% here would mean certificates are being lost, not that the data got harder.
        assert cert.mean() > 0.9
        assert_agree(ip, nw, atol=1e-4, objective_rtol=1e-8, problem=problem, frames=cert)
        for res, frames in ((ip, np.ones(problem.n_frames, bool)), (nw, cert)):
            assert_kkt(res, stationarity=1e-8, frames=frames)
            assert np.all(res.kkt.feasibility[frames] <= 1e-6), res.solver
        assert all(s.ok for s in ip.status)


def test_newton_first_step_is_the_st_step(noisy_scene):
    problem = noisy_scene.problem()
    st = st_opt.solve(problem, "st", n_steps=1, max_violation=np.inf)       # the ST step, never re-solved
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        nw = st_opt.solve(problem, "newton", max_iterations=1, fallback="none")
    assert np.allclose(nw.multipliers, st.multipliers, rtol=1e-9, atol=0)
    assert all(s == Status.MAX_ITERATIONS for s in nw.status if s != Status.OPTIMAL)


def test_certificates_and_bounds_hold_against_multistart_ipopt():
    """newton never certifies a point that a feasible point beats; every bound is below the best."""
    scene = st_opt.synthetic.scene(4, "round", 20.0, 40, seed=2)       # noisy: hard cases, resolved and not
    problem = scene.problem()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        nw = st_opt.solve(problem, "newton")
    best = multistart_best(problem)
    rtol = 1e-9
    assert np.all(nw.objective[nw.certified] <= best[nw.certified] * (1 + rtol))
    bounded = np.isfinite(nw.lower_bound)
    floor = objective_floor(problem)
    assert np.all(nw.lower_bound[bounded] <= (np.minimum(best, nw.objective) * (1 + 1e-12) + 1e-12 * floor)[bounded])
    assert (~nw.certified).any(), "this seed is chosen to contain non-tight frames"
    assert nw.extras["hard_case_resolved"].any(), "and hard cases the completion certifies"
    assert np.all(nw.status[~nw.certified] == Status.UNCERTIFIED)      # finished by the ipopt fallback


def test_hard_case_without_fallback_is_flagged_not_ok():
    scene = st_opt.synthetic.scene(4, "round", 20.0, 40, seed=2)       # 2 frames no completion certifies
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        nw = st_opt.solve(scene.problem(), "newton", fallback="none")
    hard = ~nw.certified
    assert hard.any() and not nw.success
    assert set(nw.status[hard]) <= {Status.HARD_CASE, Status.MAX_ITERATIONS}
    assert np.all(np.isfinite(nw.lower_bound[hard]))          # the bound of the last iterate stays valid


def test_ipopt_reprojection_objective(noisy_scene):
    problem = noisy_scene.problem()
    alg = st_opt.solve(problem, "ipopt")
    pixels = st_opt.Problem(noisy_scene.skeleton, noisy_scene.projections, noisy_scene.keypoints,
                            bone_lengths=noisy_scene.bone_lengths, objective="reprojection")
    rep = st_opt.solve(pixels, "ipopt")
    assert np.all(rep.kkt.feasibility <= 1e-6)
    from st_opt.formulations.objectives import pixel_residuals
    sq = lambda res: np.einsum("fcj,fcj->f", problem.confidences,
                               pixel_residuals(problem.projections, problem.keypoints, res.joints) ** 2)
    assert np.all(sq(rep) <= sq(alg) * (1 + 1e-9))          # it minimises the weighted squared pixel error
    assert np.all(problem.objective.value(alg.joints) <= problem.objective.value(rep.joints) * (1 + 1e-9))
    assert np.allclose(rep.objective, sq(rep), rtol=1e-12)                   # Result.objective is Eq. (1) there
    assert rep.kkt.multiplier_source == "solver" and np.all(rep.kkt.stationarity <= 1e-8)   # KKT of Eq. (1)


def test_ipopt_cache_reuses_the_compiled_solver(noisy_scene):
    from st_opt.solvers import ipopt
    st_opt.solve(noisy_scene.problem().frame(0), "ipopt")
    n = len(ipopt._CACHE)
    st_opt.solve(noisy_scene.problem().frame(1), "ipopt")
    st_opt.solve(noisy_scene.problem(), "ipopt")
    assert len(ipopt._CACHE) == n


def test_ipopt_batches_of_frames_reach_each_frames_own_optimum(noisy_scene):
    """Frames 16 to an NLP (the default; 30 frames: batches of 16 and 14) against one NLP per frame. The
    batch NLP is separable, so each frame's minimiser is its own; both runs stop at IPOPT's tol 1e-11 on
    scaled residuals (measured apart by ~2e-9 mm), so 1e-6 mm and 1e-9 relative leave a wide margin and
    still catch a frame that converged to another point or was mixed up with its neighbour."""
    problem = noisy_scene.problem()
    one = st_opt.solve(problem, "ipopt", frames_per_nlp=1)
    batched = st_opt.solve(problem, "ipopt")
    assert batched.success and one.success
    assert_agree(batched, one, atol=1e-6, objective_rtol=1e-9, problem=problem)
    assert_kkt(batched, stationarity=1e-8)
    assert np.all(batched.kkt.feasibility <= 1e-6)
    for frames in (slice(0, 16), slice(16, 30)):             # a frame's iterations are its batch's
        assert len(set(batched.iterations[frames])) == 1
    assert len(set(one.iterations)) > 1                      # (frame by frame they differ: 2 or 3)


def test_ipopt_batch_that_does_not_converge_is_solved_frame_by_frame(noisy_scene):
    """With 2 iterations allowed, some frames converge alone and others do not; a batch of all of them needs
    its hardest frame's iterations, fails, and is solved again one NLP a frame: the per-frame results to the
    last bit, each frame with its own status (the converged ones are not flagged because of the others)."""
    problem = noisy_scene.problem().subset(slice(0, 8))
    with pytest.warns(RuntimeWarning, match="did not converge"):
        one = st_opt.solve(problem, "ipopt", frames_per_nlp=1, max_iterations=2)
    assert {Status.SOLVED, Status.MAX_ITERATIONS} <= set(one.status)
    with pytest.warns(RuntimeWarning, match="did not converge"):
        batched = st_opt.solve(problem, "ipopt", frames_per_nlp=8, max_iterations=2)
    assert list(batched.status) == list(one.status)
    assert np.array_equal(batched.joints, one.joints) and np.array_equal(batched.iterations, one.iterations)
    assert np.array_equal(batched.multipliers, one.multipliers)


def test_ipopt_batches_skip_undetermined_frames(noisy_scene):
    """A frame no two views see is not iterated on (DEGENERATE, NaN); the batches are made of the others,
    which agree with their one-NLP solutions (tolerances as above)."""
    base = noisy_scene.problem().subset(slice(0, 6))
    w = np.array(base.confidences, dtype=float)
    w[2] = 0.0
    problem = st_opt.Problem(base.skeleton, base.projections, base.keypoints, w, base.bone_lengths)
    with pytest.warns(RuntimeWarning, match="no joint seen by two views"):
        one = st_opt.solve(problem, "ipopt", frames_per_nlp=1)
    with pytest.warns(RuntimeWarning, match="no joint seen by two views"):
        batched = st_opt.solve(problem, "ipopt", frames_per_nlp=4)
    assert batched.status[2] == Status.DEGENERATE and np.isnan(batched.joints[2]).all()
    others = [0, 1, 3, 4, 5]
    assert all(batched.status[f] == Status.SOLVED for f in others)
    assert_agree(batched, one, atol=1e-6, objective_rtol=1e-9, problem=problem, frames=others)
    assert len(set(batched.iterations[[0, 1, 3, 4]])) == 1   # frames 0, 1, 3, 4: one batch (2 is skipped)


def test_ipopt_frame_independent_options_make_each_frames_numbers_its_own(noisy_scene):
    """With ``frame_independent_options`` (one NLP per frame) a frame's result is the same to the last bit
    whichever frames share the call: the whole problem against pieces of 3 frames."""
    opts = st_opt.solvers.get_solver("ipopt").frame_independent_options
    problem = noisy_scene.problem().subset(slice(0, 10))
    whole = st_opt.solve(problem, "ipopt", **opts)
    pieces = [st_opt.solve(problem.subset(slice(a, a + 3)), "ipopt", **opts) for a in range(0, 10, 3)]
    assert np.array_equal(whole.joints, np.concatenate([p.joints for p in pieces]))
    assert np.array_equal(whole.multipliers, np.concatenate([p.multipliers for p in pieces]))


@pytest.mark.parametrize("value", [0, -3, 1.5, True, "16"])
def test_ipopt_frames_per_nlp_must_be_a_positive_integer(noisy_scene, value):
    with pytest.raises(st_opt.ProblemError, match="frames_per_nlp: expected a positive integer"):
        st_opt.solve(noisy_scene.problem().subset(slice(0, 2)), "ipopt", frames_per_nlp=value)


def test_non_convergence_is_flagged_with_a_warning(noisy_scene):
    problem = noisy_scene.problem().subset(slice(0, 5))
    with pytest.warns(RuntimeWarning, match="did not converge"):
        res = st_opt.solve(problem, "ipopt", max_iterations=1, warm_start="ls")
    assert not res.success and all(s == Status.MAX_ITERATIONS for s in res.status)
    assert np.all(np.isfinite(res.joints))                   # the last iterate is returned


def test_solver_that_cannot_do_it_names_alternatives(noisy_scene):
    problem = st_opt.Problem(noisy_scene.skeleton, noisy_scene.projections, noisy_scene.keypoints)
    with pytest.raises(st_opt.UnsupportedError, match=r"method 'newton': needs fixed bone lengths.*'ls'"):
        st_opt.solve(problem, "newton")
    with pytest.raises(st_opt.ProblemError, match="objective: expected 'algebraic', 'reprojection'"):
        st_opt.Problem(noisy_scene.skeleton, noisy_scene.projections, noisy_scene.keypoints, objective="pixels")
    with pytest.raises(st_opt.UnsupportedError, match=r"unknown option\(s\) \['objective'\]"):
        st_opt.solve(noisy_scene.problem(), "ipopt", objective="reprojection")     # an objective is the problem's
    with pytest.raises(st_opt.ProblemError, match="fallback"):
        st_opt.solve(noisy_scene.problem(), "newton", fallback="sdp")


def test_compare_reports_the_gap_exactly(noisy_scene):
    problem = noisy_scene.problem()
    rows = st_opt.compare(problem, ["dlt", "st", "newton"], reference="ipopt")
    by = {r["method"]: r for r in rows}
    ip = st_opt.solve(problem, "ipopt")
    st = by["st"]["result"]
    assert np.array_equal(by["st"]["gap"], (st.objective - ip.objective) / np.abs(ip.objective))
    assert np.allclose(by["st"]["distance"], np.linalg.norm(st.joints - ip.joints, axis=-1).max(axis=-1))
    for key in ("method", "objective", "gap", "distance", "feasibility", "stationarity", "lower_bound",
                "certified", "time"):
        assert key in by["newton"]
    text = str(rows)
    assert "newton" in text and "reference: ipopt" in text
