"""lagrangian: the first-order primal-dual baseline converges to KKT points and fails loudly.

Independent truths: the KKT conditions recomputed by st_opt.diagnostics from the returned joints
(a different code path: joints -> bone vectors -> tree-structured A b - beta), the official
vectors (the official ST output, rescaled to exact lengths, is a feasible point, so a certified
global optimum cannot be worse), noise-free data (the truth is the optimum) and invariance to the
units of length (the step sizes come from the problem's scale).

Tolerances, and why they hold:
- stationarity <= 2e-8: the iteration stops at 1e-8 in the same relative measure; recomputing it
  from joints adds rounding of ~1e-13 relative (|A| * eps * |X| against a gradient of noise size).
- feasibility <= 1e-6 mm: the iteration stops at 1e-9 times the RMS bone length (2.5e-7 mm here).
- objective against a feasible point: f(lagrangian, rescaled to exact lengths) <= f(other) *
  (1 + 1e-9). Rescaling moves the point by <= 2.5e-7 mm along its bones, which raises f to first
  order by lambda * 2 L * 2.5e-7, measured <= 2.6e-10 relative; the excess left by the 1e-8
  stationarity is second order (~1e-16). The margin still discriminates: the official ST output
  is worse by 6e-7 to 25 relative on these cases.
- noise-free: 1e-6 mm; b0 is the truth up to rounding (~1e-12 mm) and already feasible, so no
  iteration runs.
- units and batching: 1e-10 relative and equal iteration counts. The steps are defined by the
  problem's scale, so mm and m runs perform the same arithmetic up to the rounding of the inputs
  (measured 4.5e-16, identical counts); frames are independent and matmul applies the same kernel
  to each, so a batch reproduces single frames (measured identical).
"""

from __future__ import annotations

import numpy as np
import pytest

import st_opt
from st_opt import Status
from conftest import official_cases, relative_error

PARENTS, NAMES, CASES = official_cases()


def rescaled_objective(problem, joints):
    """Eq. (4) at the joints' bone directions with the exact lengths and the optimal root, shape (F,)."""
    red = problem.reduced
    b = problem.skeleton.bone_vectors(joints)
    b = b * (problem.bone_lengths / np.linalg.norm(b, axis=-1))[..., None]
    return problem.objective.value(red.joints(b))


def official_groups():
    """The official cases stacked per camera count (each group one batched problem)."""
    groups = {}
    for case in CASES:
        groups.setdefault(case["projections"].shape[0], []).append(case)
    skel = st_opt.skeletons.get("h36m-root-first")
    out = []
    for cases in groups.values():
        stack = lambda name: np.stack([c[name] for c in cases])
        out.append((cases, st_opt.Problem(skel, stack("projections"), stack("keypoints_2d"), stack("confidences"),
                                          stack("bone_lengths"))))
    return out


@pytest.fixture(scope="module")
def official_runs():
    return [(cases, problem, st_opt.solve(problem, "lagrangian")) for cases, problem in official_groups()]


def test_official_vectors_converge_to_kkt_points(official_runs):
    n = 0
    for cases, problem, res in official_runs:
        assert np.all(res.status == Status.SOLVED), res.status_counts()
        assert np.all(res.kkt.stationarity[res.objective > 1e-6] <= 2e-8)
        assert np.all(res.kkt.feasibility <= 1e-6)
        assert res.kkt.multiplier_source == "solver"
        n += len(cases)
    assert n == 40


def test_official_global_points_beat_official_st(official_runs):
    """Where A + 2 Lambda > 0 the KKT point is the global optimum: no worse than the official ST."""
    checked = 0
    for cases, problem, res in official_runs:
        f_lag = rescaled_objective(problem, res.joints)
        f_st = rescaled_objective(problem, np.stack([c["x_st"] for c in cases]))
        glob = res.kkt.min_eig > 0
        assert np.all(f_lag[glob] <= f_st[glob] * (1 + 1e-9) + 1e-9)     # + 1e-9: noise-free f ~ 1e-18
        checked += int(glob.sum())
    assert checked == 40                                     # measured: every case


@pytest.mark.parametrize("n_cameras,layout,sigma", [(4, "round", 2.0), (4, "round", 10.0), (4, "round", 20.0),
                                                    (3, "half", 20.0)])
def test_virtual_data_converge(n_cameras, layout, sigma):
    scene = st_opt.synthetic.scene(n_cameras=n_cameras, layout=layout, sigma=sigma, n_frames=15, seed=4)
    problem = scene.problem()
    res = st_opt.solve(problem, "lagrangian")
    assert np.all(res.status == Status.SOLVED)
    assert np.all(res.kkt.stationarity <= 2e-8)
    assert np.all(res.kkt.feasibility <= 1e-6)
    assert np.all(res.iterations > 100) and np.all(res.iterations < 50000)
    # the multipliers are the KKT ones: the least-squares multipliers at the point agree
    b = problem.skeleton.bone_vectors(res.joints)
    ls = st_opt.diagnostics.bone_length_multipliers(b, problem.reduced.gradient(b))
    assert np.abs(ls - res.multipliers).max() <= 1e-6 * np.abs(res.multipliers).max()
    # and no feasible point from ST (9 steps, rescaled) is better where the point is global
    f_lag = rescaled_objective(problem, res.joints)
    f_st = rescaled_objective(problem, st_opt.solve(problem, "st", n_steps=9).joints)
    glob = res.kkt.min_eig > 0
    assert glob.sum() >= 12
    assert np.all(f_lag[glob] <= f_st[glob] * (1 + 1e-9))


def test_noise_free_stops_at_the_truth(clean_scene):
    res = st_opt.solve(clean_scene.problem(), "lagrangian")
    assert np.all(res.status == Status.SOLVED)
    assert np.abs(res.joints - clean_scene.joints).max() < 1e-6
    assert np.all(res.iterations == 0)


def test_starting_from_st_reaches_the_same_point(noisy_scene):
    problem = noisy_scene.problem().subset(slice(0, 10))
    a = st_opt.solve(problem, "lagrangian")
    b = st_opt.solve(problem, "lagrangian", start="st")
    assert np.all(b.status == Status.SOLVED)
    assert np.abs(a.joints - b.joints).max() < 1e-4         # both within ~1e-6 mm of the same KKT point
    assert np.median(b.iterations) < np.median(a.iterations)


def test_step_sizes_follow_the_units(noisy_scene):
    """Metres instead of mm: A grows by 1e6 and lengths shrink by 1e3; a fixed step would break."""
    problem_mm = noisy_scene.problem().subset(slice(0, 6))
    P_m = noisy_scene.projections @ np.diag([1000.0, 1000.0, 1000.0, 1.0])
    problem_m = st_opt.Problem(noisy_scene.skeleton, P_m, noisy_scene.keypoints[:6],
                               bone_lengths=noisy_scene.bone_lengths[:6] / 1000.0)
    a = st_opt.solve(problem_mm, "lagrangian")
    b = st_opt.solve(problem_m, "lagrangian")
    assert np.all(b.status == Status.SOLVED)
    assert relative_error(1000.0 * b.joints, a.joints) < 1e-10
    assert np.array_equal(a.iterations, b.iterations)


def test_iterations_do_not_depend_on_the_batch(noisy_scene):
    """Each frame stops on its own (the joints: st_opt.testing.check_solver in tests/test_solvers_core.py)."""
    problem = noisy_scene.problem().subset(slice(0, 8))
    batch = st_opt.solve(problem, "lagrangian")
    for f in (0, 5):
        assert st_opt.solve(problem.frame(f), "lagrangian").iterations == batch.iterations[f]


def test_iteration_limit_returns_last_iterate_and_warns(noisy_scene):
    problem = noisy_scene.problem().subset(slice(0, 4))
    with pytest.warns(RuntimeWarning, match=r"4 of 4 frame\(s\) did not converge within max_iterations=20"):
        res = st_opt.solve(problem, "lagrangian", max_iterations=20)
    assert np.all(res.status == Status.MAX_ITERATIONS) and not res.success
    assert np.all(res.iterations == 20)
    assert np.all(np.isfinite(res.joints))
    assert np.all(res.kkt.feasibility > 1e-3)               # the last iterate, visibly not converged
    assert not res.certified.any() and np.all(np.isnan(res.lower_bound))


def test_bad_options_raise(noisy_scene):
    problem = noisy_scene.problem().subset(slice(0, 2))
    for opts, word in (({"max_iterations": 0}, "max_iterations"), ({"dual_step": -1.0}, "dual_step"),
                       ({"primal_step": 2.5}, "primal_step"), ({"tol": 0.0}, "tol"), ({"start": "ls"}, "start")):
        with pytest.raises(st_opt.ProblemError, match=word):
            st_opt.solve(problem, "lagrangian", **opts)
    with pytest.raises(st_opt.UnsupportedError, match="unknown option"):
        st_opt.solve(problem, "lagrangian", alpha=2e-9)
