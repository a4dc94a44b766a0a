"""dlt, ls and st: exact recovery, invariances; every solver: the shared contract (st_opt.testing.check_solver).

Tolerances (all in mm or relative, float64):
- noise-free recovery: 1e-6 mm. Exact data make the true pose the exact minimiser of every
  method; what is left is rounding in 3x3/16x16 solves with condition numbers below 1e6,
  about 1e-9 mm.
- invariances: 1e-8 relative. Permuting cameras reorders sums; a rigid motion changes the
  rounding of the projection matrices; both perturb at ~1e-13 relative.
- batch vs frame: 1e-12 of the length scale (check_solver's batch_tol, tests/solver_table.py); the same
  arithmetic runs, only grouped differently.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as hst
from scipy.spatial.transform import Rotation

import st_opt
from st_opt import Status
from st_opt.testing import assert_kkt, check_solver
from conftest import relative_error
from solver_table import SOLVERS

METHODS = [("dlt", {}), ("ls", {}), ("st", {"n_steps": 1}), ("st", {"n_steps": 3}), ("st", {"n_steps": 9}),
           ("st", {"n_steps": 3, "interpolation": "squared"})]
IDS = ["dlt", "ls", "st1", "st3", "st9", "st3-squared"]


@pytest.mark.parametrize("method,opts", METHODS, ids=IDS)
def test_noise_free_recovery(clean_scene, method, opts):
    res = st_opt.solve(clean_scene.problem(), method, **opts)
    err = np.abs(res.joints - clean_scene.joints).max()
    assert err < 1e-6, err
    assert np.all(res.status == Status.SOLVED)


@pytest.mark.parametrize("method,opts", METHODS, ids=IDS)
def test_every_variant_fills_the_contract(method, opts):
    """Batched = frame by frame, other frames change nothing, missing joints flagged, ...: check_solver."""
    check_solver(method, opts, batch_tol=SOLVERS[method]["batch_tol"])


def test_threads_and_blocks_do_not_change_results():
    scene = st_opt.synthetic.scene(n_cameras=3, layout="round", sigma=5.0, n_frames=1300, seed=11)
    problem = scene.problem()
    one = st_opt.solve(problem, "st", threads=1)
    many = st_opt.solve(problem, "st", threads=3)          # several blocks of frames
    assert np.array_equal(one.joints, many.joints)
    assert np.array_equal(one.extras["step_multipliers"], many.extras["step_multipliers"])
    assert np.array_equal(one.kkt.stationarity, many.kkt.stationarity)


def _perturbed(scene, frames=5):
    return scene.projections, scene.keypoints[:frames], scene.bone_lengths[:frames]


@settings(max_examples=15, deadline=None)
@given(perm_seed=hst.integers(0, 2**32 - 1))
def test_camera_permutation_invariance(noisy_scene, perm_seed):
    P, x, L = _perturbed(noisy_scene)
    w = np.random.default_rng(perm_seed).uniform(0.2, 1.0, size=x.shape[:-1])
    perm = np.random.default_rng(perm_seed).permutation(P.shape[0])
    skel = noisy_scene.skeleton
    for method, opts in METHODS:
        a = st_opt.solve(st_opt.Problem(skel, P, x, w, L), method, **opts)
        b = st_opt.solve(st_opt.Problem(skel, P[perm], x[:, perm], w[:, perm], L), method, **opts)
        assert relative_error(b.joints, a.joints) < 1e-8, method


@settings(max_examples=15, deadline=None)
@given(rotvec=hst.lists(hst.floats(-3, 3), min_size=3, max_size=3),
       shift=hst.lists(hst.floats(-3000, 3000), min_size=3, max_size=3))
def test_rigid_transform_equivariance(noisy_scene, rotvec, shift):
    P, x, L = _perturbed(noisy_scene)
    R = Rotation.from_rotvec(rotvec).as_matrix()
    t = np.asarray(shift)
    # World X' = R X + t: the same images come from P' = P [R^T, -R^T t; 0, 1].
    back = np.eye(4)
    back[:3, :3], back[:3, 3] = R.T, -R.T @ t
    P2 = P @ back
    skel = noisy_scene.skeleton
    for method, opts in METHODS:       # (the raw DLT, normalize=False, is not: see the next test)
        a = st_opt.solve(st_opt.Problem(skel, P, x, bone_lengths=L), method, **opts)
        b = st_opt.solve(st_opt.Problem(skel, P2, x, bone_lengths=L), method, **opts)
        expected = a.joints @ R.T + t
        assert relative_error(b.joints - t, expected - t) < 1e-8, method


def test_raw_dlt_is_rotation_equivariant_only(noisy_scene):
    P, x, L = _perturbed(noisy_scene)
    R = Rotation.from_rotvec([0.3, -1.0, 2.0]).as_matrix()
    back = np.eye(4)
    back[:3, :3] = R.T
    a = st_opt.solve(st_opt.Problem(noisy_scene.skeleton, P, x), "dlt", normalize=False)
    b = st_opt.solve(st_opt.Problem(noisy_scene.skeleton, P @ back, x), "dlt", normalize=False)
    assert relative_error(b.joints, a.joints @ R.T) < 1e-8
    back[:3, 3] = [-500.0, 200.0, 300.0]
    c = st_opt.solve(st_opt.Problem(noisy_scene.skeleton, P @ back, x), "dlt", normalize=False)
    assert relative_error(c.joints - [500.0, -200.0, -300.0], a.joints @ R.T) > 1e-6


def test_normalized_dlt_fixes_the_joint_at_the_origin():
    """The study frame puts the pelvis at the world origin, where raw DLT breaks down."""
    scene = st_opt.synthetic.scene(4, "round", 8.0, 300, seed=1)
    root = scene.skeleton.root
    err = {}
    for normalize in (True, False):
        res = st_opt.solve(scene.problem(), "dlt", normalize=normalize)
        err[normalize] = np.linalg.norm(res.joints[:, root] - scene.joints[:, root], axis=-1)
    ls = st_opt.solve(scene.problem(), "ls").joints[:, root]
    ls_err = np.linalg.norm(ls - scene.joints[:, root], axis=-1)
    assert np.percentile(err[False], 99) > 10 * np.percentile(ls_err, 99)
    assert np.percentile(err[True], 99) < 1.5 * np.percentile(ls_err, 99)


def test_weight_scale_invariance(noisy_scene):
    P, x, L = _perturbed(noisy_scene)
    w = np.random.default_rng(1).uniform(0.1, 1.0, size=x.shape[:-1])
    for method, opts in METHODS:
        a = st_opt.solve(st_opt.Problem(noisy_scene.skeleton, P, x, w, L), method, **opts)
        b = st_opt.solve(st_opt.Problem(noisy_scene.skeleton, P, x, 37.0 * w, L), method, **opts)
        assert relative_error(b.joints, a.joints) < 1e-8, method


def test_st_beats_ls_on_bone_lengths(noisy_scene):
    problem = noisy_scene.problem()
    st = st_opt.solve(problem, "st", n_steps=3)
    ls = st_opt.solve(problem, "ls")
    assert np.all(st.kkt.feasibility < ls.kkt.feasibility)
    assert np.all(st.objective >= ls.objective)       # ls is the unconstrained minimum


def test_feasibility_is_the_bone_length_error(noisy_scene):
    problem = noisy_scene.problem()
    for method, opts in METHODS:
        res = st_opt.solve(problem, method, **opts)
        lengths = np.linalg.norm(res.joints[:, problem.skeleton.bones] - res.joints[:, problem.skeleton.bone_parents], axis=-1)
        assert np.allclose(res.kkt.feasibility, np.abs(lengths - noisy_scene.bone_lengths).max(axis=1), rtol=0, atol=1e-12)


def test_sca_converges_towards_the_lengths(noisy_scene):
    problem = noisy_scene.problem()
    feas = [np.median(st_opt.solve(problem, "st", n_steps=n).kkt.feasibility) for n in (1, 3, 9)]
    assert feas[0] > feas[1] > feas[2]


def test_every_registered_solver_is_in_the_table():
    assert sorted(SOLVERS) == st_opt.available_solvers()


@pytest.mark.parametrize("method", sorted(SOLVERS))
def test_every_registered_solver_fills_the_contract(method):
    """st_opt.testing.check_solver for every solver (fields, statuses, bounds, determinism, batching, independence
    of the other frames, missing joints, refusals, the declared KKT residuals), then the project's stricter pins
    of the exact methods (solver_table.py): stationarity, mm feasibility, and a certificate needs A + 2 Lambda > 0."""
    spec = SOLVERS[method]
    report = check_solver(method, spec["options"], n_frames=min(3, spec["frames"]), batch_tol=spec["batch_tol"])
    res = report.result
    assert all(v == "passed" or v.startswith("not applicable") for v in report.clauses.values())
    assert np.all(res.reprojection_error < 50)     # 6 px noise: a sound solution is ~7-10 px, a broken one far off
    if spec["exact"]:
        assert_kkt(res, stationarity=spec["exact"]["stationarity"])
        assert np.all(res.kkt.feasibility <= spec["exact"]["feasibility_mm"])
        assert np.all(res.kkt.min_eig[res.certified] > 0)


@pytest.mark.parametrize("method", sorted(SOLVERS))
def test_every_solver_recovers_noise_free_data(clean_scene, method):
    spec = SOLVERS[method]
    problem = clean_scene.problem().subset(slice(0, spec["frames"]))
    res = st_opt.solve(problem, method, **spec["options"])
    assert np.abs(res.joints - clean_scene.joints[:spec["frames"]]).max() < spec["recovery_mm"]


def test_reprojection_error_of_the_truth_is_the_noise(noisy_scene):
    from st_opt.diagnostics import reprojection_error
    err = reprojection_error(noisy_scene.problem(), noisy_scene.joints)
    # For 2D Gaussian noise the mean distance is sigma * sqrt(pi / 2). The mean over the 2040
    # observations has a sampling spread of about 1.2%, so 5% is about four standard deviations.
    assert np.mean(err) == pytest.approx(6.0 * np.sqrt(np.pi / 2), rel=0.05)


def test_st_fallback_keeps_the_sca_steps_in_extras():
    """Frames re-solved by newton report newton's multipliers; the SCA steps in extras stay SCA's."""
    scene = st_opt.synthetic.scene(2, "round", 8.0, 40, seed=3)          # opposite cameras: SCA diverges
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        raw = st_opt.solve(scene.problem(), "st", n_steps=9, fallback="none")
        fixed = st_opt.solve(scene.problem(), "st", n_steps=9)
    assert fixed.extras["fallback"].any()
    assert np.array_equal(raw.extras["step_multipliers"], fixed.extras["step_multipliers"])
    done = fixed.extras["fallback"]
    assert not np.array_equal(fixed.multipliers[done], raw.multipliers[done])


def test_a_single_frame_result_squeezes_to_itself(noisy_scene):
    """``Result.squeezed()`` of a one-frame result gives the single-frame form; of that form, itself (it used to
    fail on the KKT record's scalar feasibility); the single-frame numbers are the batched result's frame 0."""
    problem = noisy_scene.problem()
    frame = st_opt.Problem(problem.skeleton, problem.projections[0], problem.keypoints[0],
                           problem.confidences[0], problem.bone_lengths[0])
    single = st_opt.solve(frame, "st")
    batched = st_opt.solve(problem.subset([0]), "st")
    assert single.squeezed() is single and single.kkt.squeezed() is single.kkt
    again = batched.squeezed()
    assert isinstance(again.status, st_opt.Status) and again.status == single.status
    assert np.array_equal(again.joints, single.joints) and again.objective == single.objective
    assert again.kkt.feasibility == single.kkt.feasibility
    assert again.kkt.stationarity == single.kkt.stationarity


@settings(max_examples=200, deadline=None)
@given(hst.lists(hst.sampled_from(list(Status)), min_size=0, max_size=40), hst.booleans())
def test_status_arrays_match_a_comparison_per_entry(statuses, as_names):
    """Status.array, usable and equal (with their one-value shortcuts) give, per entry, what comparing that entry
    gives, for members and for their names, for one status, several and none."""
    values = [s.value for s in statuses] if as_names else statuses
    arr = Status.array(values)
    assert arr.shape == (len(values),) and all(a is s for a, s in zip(arr, statuses))
    for given_ in (arr, np.array(values, dtype=object)):
        assert Status.usable(given_).tolist() == [s.ok for s in statuses]
        for member in Status:
            assert Status.equal(given_, member).tolist() == [s is member for s in statuses]
            assert Status.equal(given_, member.value).tolist() == [s is member for s in statuses]
