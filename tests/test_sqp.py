"""``sqp`` (SQP on OSQP) against IPOPT, measured through the shared diagnostics.

Tolerances (float64; mm, degrees or relative):
- sqp vs ipopt <= 0.1 mm with a joint-angle limit and on the official vectors (the issue's bar).
  Both converge to the same local KKT point, each to its own tolerance (IPOPT: tol 1e-11 on its
  scaled NLP; sqp: 1e-9 on relative stationarity and scaled feasibility), which puts them within
  ~1e-7 mm of each other (measured <= 7e-8 mm with the knee limits, ~1e-8 mm on the official
  vectors). The limited frames have bent knees: for a nearly straight knee the direction of a
  forced bend is barely determined by the data, and two local solvers may then find different
  local minima (the benchmark shows such frames).
- the joint-angle limit holds to 0.01 degrees (the issue's bar); sqp's feasibility test (cosine
  violation <= 1e-9) means about 1e-7 degrees.
- KKT through ``Result.kkt``: stationarity <= 1e-8 (relative) and feasibility <= 1e-6 mm, the
  bars of ipopt and newton. sqp stops at stationarity <= 1e-9 in joint coordinates and hands its
  multipliers to the diagnostics, which use them as given. For bone lengths alone the diagnostics
  measure in bone coordinates (sums of the joint residuals over subtrees), measured <= 1e-9;
  the feasibility test |b|^2/L^2 - 1 <= 1e-9 means |b| - L <= 5e-10 L, about 2e-7 mm.
- unknown lengths (Symmetry, BoneLengthPrior): sqp vs ipopt <= 1e-4 mm (both exact; measured
  ~1e-8 mm); mirrored lengths equal to 1e-6 relative (the issue's bar; measured ~1e-11).
- Hessians: the analytic Hessian of each constraint's and soft term's curvature against central
  differences (step 1e-3 mm) of the constraints' own Jacobians and the terms' own gradients,
  1e-6 relative to the largest entry of that contribution (truncation error ~1e-9 of it).
- iteration counts from ``st``: <= 4 (measured <= 3); a Hessian without the constraints'
  curvature needs 7 to 19 on the same frames (measured), so the bound detects a wrong Hessian.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt import Status
from st_opt.constraints import Constraint
from st_opt.solvers.sqp import _Model
from conftest import official_cases

KNEE = ("RHip", "RKnee", "RAnkle")


# -- the Hessian of the Lagrangian ---------------------------------------------------------------

def _differenced(fun, X, h=1e-3):
    """Central differences of fun (F, n) -> (F, n) over the joint coordinates: (F, n, n)."""
    F, J, _ = X.shape
    out = np.zeros((F, 3 * J, 3 * J))
    for k in range(3 * J):
        e = np.zeros(3 * J)
        e[k] = h
        e = e.reshape(J, 3)
        out[:, :, k] = (fun(X + e) - fun(X - e)) / (2 * h)
    return out


def _hessian_problems():
    scene = st_opt.synthetic.scene(4, "round", 5.0, 3, seed=9)
    skel = scene.skeleton
    fixed = st_opt.Problem(skel, scene.projections, scene.keypoints, bone_lengths=scene.bone_lengths,
                           constraints=[st_opt.JointAngle(*KNEE, 10, 150),
                                        st_opt.JointAngle("LShoulder", "LElbow", "LWrist", 30, 160),
                                        st_opt.BoneLengthPrior(scene.bone_lengths[0] * 1.05, 8.0)])
    free = st_opt.Problem(skel, scene.projections, scene.keypoints,
                          constraints=[st_opt.Symmetry(), st_opt.SharedLengths()])
    return [(fixed, scene.joints), (free, scene.joints)]


@pytest.mark.parametrize("case", [0, 1], ids=["lengths+angles+prior", "symmetry+shared"])
def test_lagrangian_hessian_matches_differences_of_the_jacobians(case):
    problem, truth = _hessian_problems()[case]
    rng = np.random.default_rng(case)
    X = truth + rng.normal(scale=20.0, size=truth.shape)          # off the truth: nothing vanishes
    shared = np.median(problem.skeleton.bone_lengths(X), axis=0) if case else None
    model = _Model(problem, X, shared)
    F = problem.n_frames
    base = model.hessian(X, np.zeros((F, model.m)), shared=shared)[0]
    for c, sl in zip(model.constraints, model.slices):
        mu = np.zeros((F, model.m))
        mu[:, sl] = rng.normal(size=(F, sl.stop - sl.start)) * 1e6
        W, Wxs, Wss = model.hessian(X, mu, shared=shared)
        mine = W - base
        fd = _differenced(lambda Y: np.einsum("fmn,fm->fn", model.jacobian(Y, None, shared)[0], mu), X)
        assert np.abs(mine - fd).max() <= 1e-6 * np.abs(mine).max(), type(c).__name__
        if c.shared_size():                                          # d2 L / d(shared)^2: diagonal here
            h = 1e-3
            assert np.abs(Wxs).max() == 0.0                          # no mixed term for SharedLengths
            for j in range(model.n_shared):
                e = np.zeros(model.n_shared)
                e[j] = h
                js = lambda s: np.einsum("fms,fm->s", model.jacobian(X, None, s)[1], mu)
                col = (js(shared + e) - js(shared - e)) / (2 * h)
                assert col[j] == pytest.approx(Wss[:, j, j].sum(), rel=1e-6)
                assert np.abs(np.delete(col, j)).max() <= 1e-9 * abs(col[j])
                assert np.abs(np.delete(Wss.sum(axis=0)[j], j)).max() == 0.0
    # the objective's 2H blocks plus the soft terms' curvature, against differences of their gradient
    fd = _differenced(lambda Y: model.gradient(Y), X)
    assert np.abs(base - fd).max() <= 1e-6 * np.abs(base).max()
    if problem.soft_terms:
        H = np.zeros_like(base)
        for j in range(problem.n_joints):
            H[:, 3 * j:3 * j + 3, 3 * j:3 * j + 3] = 2 * problem.reduced.H[:, j]
        prior = base - H
        assert np.abs(prior - (fd - H)).max() <= 1e-6 * np.abs(prior).max()


# -- joint-angle limits --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bent_knees():
    """30 frames whose unconstrained knee angle (IPOPT, bone lengths) is in (135, 165) degrees."""
    scene = st_opt.synthetic.scene(4, "round", 4.0, 120, seed=0)
    skel, P, x, L = scene.skeleton, scene.projections, scene.keypoints, scene.bone_lengths
    plain = st_opt.solve(st_opt.Problem(skel, P, x, bone_lengths=L), "ipopt")
    angle = st_opt.JointAngle(*KNEE).bind(st_opt.Problem(skel, P, x, bone_lengths=L)).angle(plain.joints)
    sel = np.nonzero((angle > 135) & (angle < 165))[0][:30]
    assert len(sel) == 30
    return skel, P, x[sel], L[sel], angle[sel]


@pytest.mark.parametrize("side", ["max", "min"])
def test_joint_angle_limit_is_met_and_ipopt_and_sqp_agree(bent_knees, side):
    skel, P, x, L, angle = bent_knees
    if side == "max":       # the knee must bend more than the data say: 5 degrees below the smallest angle
        limit = st_opt.JointAngle(*KNEE, max_deg=float(angle.min() - 5.0))
        assert np.all(angle > limit.max_deg + 5.0 - 1e-9)            # every unconstrained optimum violates it
    else:                   # straighter than the data: 5 degrees above the largest
        limit = st_opt.JointAngle(*KNEE, min_deg=float(angle.max() + 5.0))
        assert np.all(angle < limit.min_deg - 5.0 + 1e-9)
    problem = st_opt.Problem(skel, P, x, bone_lengths=L, constraints=[limit])
    ip, sq = st_opt.solve(problem, "ipopt"), st_opt.solve(problem, "sqp")
    bound = problem.constraints[1]
    for res in (ip, sq):
        assert all(s == Status.SOLVED for s in res.status), res.solver
        assert np.all(bound.violation(res.joints) <= 0.01), res.solver
        assert np.all(res.kkt.violations[repr(bound)] <= 0.01)
        assert np.all(res.kkt.feasibility <= 1e-6)
    assert np.abs(sq.joints - ip.joints).max() <= 0.1
    # the limit is active, with a multiplier of the right sign (L = f + mu c, c = cos(angle))
    theta = bound.angle(sq.joints)
    assert np.allclose(theta, limit.max_deg if side == "max" else limit.min_deg, atol=0.01)
    mu = sq.multipliers[:, -1]
    assert np.all(mu < 0) if side == "max" else np.all(mu > 0)
    assert sq.kkt.multiplier_source == "solver" and np.all(sq.kkt.stationarity <= 1e-8)


def test_st_refuses_a_joint_angle_and_names_ipopt_and_sqp(bent_knees):
    skel, P, x, L, _ = bent_knees
    problem = st_opt.Problem(skel, P, x, bone_lengths=L, constraints=[st_opt.JointAngle(*KNEE, max_deg=120)])
    with pytest.raises(st_opt.StOptError, match=r"method 'st'.*JointAngle.*\['ipopt', 'sqp'\]"):
        st_opt.solve(problem, "st")


# -- bone equalities alone -----------------------------------------------------------------------

PARENTS, NAMES, CASES = official_cases()


def test_official_vectors_sqp_reaches_ipopt():
    skel = st_opt.skeletons.get("h36m-root-first")
    worst = 0.0
    for case in CASES:
        problem = st_opt.Problem(skel, case["projections"], case["keypoints_2d"], case["confidences"],
                                 case["bone_lengths"])
        ip, sq = st_opt.solve(problem, "ipopt"), st_opt.solve(problem, "sqp")
        assert sq.status == Status.SOLVED, case["name"]
        worst = max(worst, float(np.abs(sq.joints - ip.joints).max()))
        assert sq.kkt.stationarity <= 1e-8 and sq.kkt.feasibility <= 1e-6, case["name"]
    assert worst <= 0.1, worst


def test_kkt_residuals_through_the_shared_diagnostics(noisy_scene):
    problem = noisy_scene.problem()
    res = st_opt.solve(problem, "sqp")
    assert res.kkt.multiplier_source == "solver"
    assert np.all(res.kkt.stationarity <= 1e-8)
    assert np.all(res.kkt.feasibility <= 1e-6)
    # the multipliers are those the diagnostics would estimate themselves (least squares at the point)
    from st_opt.diagnostics import bone_length_multipliers
    b = problem.skeleton.bone_vectors(res.joints)
    lam = bone_length_multipliers(b, problem.reduced.gradient(b))
    assert np.abs(res.multipliers - lam).max() <= 1e-6 * np.abs(lam).max()
    assert np.all(np.isfinite(res.kkt.min_eig))


def test_iterations_show_the_exact_hessian(noisy_scene):
    problem = noisy_scene.problem()
    st = st_opt.solve(problem, "sqp")
    ls = st_opt.solve(problem, "sqp", warm_start="ls")
    assert st.iterations.max() <= 4 and ls.iterations.max() <= 6
    assert np.abs(st.joints - ls.joints).max() <= 1e-4          # the same optimum from both starts


# Batched = frame by frame: st_opt.testing.check_solver("sqp") in tests/test_solvers_core.py.


# -- unknown lengths -----------------------------------------------------------------------------

def _unknown_length_problems(scene):
    skel, P, x = scene.skeleton, scene.projections, scene.keypoints
    mean = scene.bone_lengths.mean(axis=0)
    return {
        "symmetry": st_opt.Problem(skel, P, x, constraints=[st_opt.Symmetry()]),
        "prior": st_opt.Problem(skel, P, x, constraints=[st_opt.BoneLengthPrior(mean * 1.03, 10.0)]),
        "symmetry+prior": st_opt.Problem(skel, P, x, constraints=[st_opt.Symmetry(), st_opt.BoneLengthPrior(mean, 5.0)]),
        "lengths+prior": st_opt.Problem(skel, P, x, bone_lengths=scene.bone_lengths,
                                        constraints=[st_opt.BoneLengthPrior(mean * 1.03, 10.0)]),
    }


@pytest.mark.parametrize("name", ["symmetry", "prior", "symmetry+prior", "lengths+prior"])
def test_symmetry_and_prior_agree_with_ipopt(noisy_scene, name):
    problem = _unknown_length_problems(noisy_scene)[name]
    ip, sq = st_opt.solve(problem, "ipopt"), st_opt.solve(problem, "sqp")
    assert all(s == Status.SOLVED for s in sq.status)
    assert np.abs(sq.joints - ip.joints).max() <= 1e-4
    assert np.all(sq.kkt.stationarity <= 1e-8) and np.all(sq.kkt.feasibility <= 1e-6)
    if "symmetry" in name:
        lengths = problem.skeleton.bone_lengths(sq.joints)
        pairs = problem.skeleton.bone_pairs()
        rel = np.abs(lengths[:, pairs[:, 0]] - lengths[:, pairs[:, 1]]) / lengths[:, pairs[:, 0]]
        assert rel.max() <= 1e-6


@pytest.fixture(scope="module")
def rigid_sequence():
    """A rigid subject (no mirroring) over 30 frames, 4 cameras, 4 px noise."""
    rng = np.random.default_rng(1)
    X = st_opt.synthetic.sample_poses(30, rng, mirror=False)
    P = st_opt.synthetic.camera_ring(4, "round")
    x = st_opt.synthetic.add_noise(st_opt.synthetic.project(P, X), 4.0, rng)
    skel = st_opt.skeletons.get("h36m")
    return st_opt.Problem(skel, P, x, constraints=[st_opt.SharedLengths()]), X


def test_shared_lengths_one_sparse_qp_sequence(rigid_sequence):
    problem, truth = rigid_sequence
    sq, ip = st_opt.solve(problem, "sqp"), st_opt.solve(problem, "ipopt")
    assert all(s == Status.SOLVED for s in sq.status)
    lengths = sq.extras["shared_lengths"]
    per_frame = problem.skeleton.bone_lengths(sq.joints)
    assert np.abs(per_frame - lengths).max() <= 1e-6                 # one set of lengths
    assert np.all(sq.kkt.stationarity <= 1e-8) and np.all(sq.kkt.feasibility <= 1e-6)
    # stationarity in the shared lengths, which the per-frame diagnostics do not see:
    # dL/dl_j = -2 l_j sum_f mu_fj = 0, relative to the per-frame terms
    terms = 2 * lengths * sq.multipliers
    assert np.abs(terms.sum(axis=0)).max() <= 1e-8 * np.abs(terms).max()
    # ipopt solves the same problem (to within the bar); sqp's total objective is no higher
    assert np.abs(sq.joints - ip.joints).max() <= 0.1
    assert sq.objective.sum() <= ip.objective.sum() * (1 + 1e-10)


# -- failures, options, capabilities -------------------------------------------------------------

def test_non_convergence_is_flagged_with_a_warning(noisy_scene):
    problem = noisy_scene.problem().subset(slice(0, 5))
    with pytest.warns(RuntimeWarning, match=r"sqp: 5 of 5 frame\(s\) did not converge"):
        res = st_opt.solve(problem, "sqp", max_iterations=1, warm_start="ls")
    assert not res.success and all(s == Status.MAX_ITERATIONS for s in res.status)
    assert np.all(res.iterations == 1) and np.all(np.isfinite(res.joints))


def test_non_convergence_of_a_sequence_is_flagged(rigid_sequence):
    problem, _ = rigid_sequence
    with pytest.warns(RuntimeWarning, match=r"sqp: the sequence of 30 frames did not converge"):
        res = st_opt.solve(problem, "sqp", max_iterations=1)
    assert not res.success and all(s == Status.MAX_ITERATIONS for s in res.status)


@pytest.mark.parametrize("options,fragment", [
    ({"max_iterations": 0}, "max_iterations: expected a positive integer, got 0"),
    ({"max_iterations": 2.5}, "max_iterations: expected a positive integer"),
    ({"max_iterations": True}, "max_iterations: expected a positive integer"),
    ({"tol": 0.0}, r"tol: expected a number in \(0, 1\), got 0.0"),
    ({"tol": "1e-9"}, r"tol: expected a number in \(0, 1\)"),
    ({"warm_start": "dlt"}, "warm_start: expected 'st' or 'ls', got 'dlt'"),
    ({"qp_max_iterations": -3}, "qp_max_iterations: expected a positive integer, got -3"),
])
def test_bad_options_are_refused(noisy_scene, options, fragment):
    with pytest.raises(st_opt.ProblemError, match=fragment):
        st_opt.solve(noisy_scene.problem().frame(0), "sqp", **options)


def test_unknown_option_and_unsupported_constraint(noisy_scene):
    with pytest.raises(st_opt.UnsupportedError, match=r"unknown option\(s\) \['rho'\]"):
        st_opt.solve(noisy_scene.problem().frame(0), "sqp", rho=1.0)

    class Planar(Constraint):                 # a subclass that states no expression
        def size(self):
            return 0
    with pytest.raises(st_opt.ProblemError, match=r"Planar.*must define expression\(X, p\)"):
        st_opt.Problem(noisy_scene.skeleton, noisy_scene.projections, noisy_scene.keypoints[0],
                       constraints=[Planar()])


def test_one_osqp_object_is_set_up_and_then_updated(noisy_scene, monkeypatch):
    """The real OSQP, observed: one setup per call, then value updates and warm starts."""
    import osqp
    calls = {"setup": 0, "update": 0, "warm_start": 0, "solve": 0}
    for name in calls:
        original = getattr(osqp.OSQP, name)

        def counted(self, *a, _original=original, _name=name, **k):
            calls[_name] += 1
            return _original(self, *a, **k)
        monkeypatch.setattr(osqp.OSQP, name, counted)
    problem = st_opt.Problem(noisy_scene.skeleton, noisy_scene.projections, noisy_scene.keypoints[:8],
                             bone_lengths=noisy_scene.bone_lengths[:8],
                             constraints=[st_opt.JointAngle(*KNEE, min_deg=150)])
    res = st_opt.solve(problem, "sqp")
    qps = int(res.iterations.sum() + res.extras["second_order_corrections"].sum())
    assert calls["setup"] == 1
    assert calls["solve"] >= qps and calls["warm_start"] == calls["solve"]
    assert calls["update"] >= calls["solve"] - 1
