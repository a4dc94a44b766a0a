"""Constraint classes: their math (Jacobians, CasADi forms), the combinations a Problem accepts, and
the issue's checks with the exact solver (ipopt).

Tolerances: the derived numerics (residual against CasADi, Jacobian and Lagrangian Hessian against
central differences, violation, batching, cache key) by st_opt.testing.check_constraint, with the
tolerances stated there; residuals against the classes' formulas written again in numpy to 1e-12
relative (the same formula evaluated twice); ipopt satisfies constraints to its scaled tolerance
(1e-11), far inside the 0.01 degree and 1e-6 relative bars.
"""

from __future__ import annotations

import numpy as np
import pytest

import st_opt
from st_opt import ProblemError, UnsupportedError
from st_opt.constraints import BoneLengthPrior, BoneLengths, JointAngle, SharedLengths, Symmetry
from st_opt.solvers import solvers_supporting
from st_opt.testing import check_constraint

KNEE = ("RHip", "RKnee", "RAnkle")


@pytest.fixture(scope="module")
def scene():
    return st_opt.synthetic.scene(4, "round", 4.0, 12, seed=3)


def _problem(scene, frames=slice(None), lengths=True, constraints=()):
    return st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints[frames],
                          bone_lengths=scene.bone_lengths[frames] if lengths else None, constraints=constraints)


ALL = [lambda: BoneLengths(np.full(16, 300.0)), lambda: Symmetry(), lambda: SharedLengths(),
       lambda: JointAngle(*KNEE, min_deg=10, max_deg=170)]


@pytest.mark.parametrize("make", ALL + [lambda: BoneLengthPrior(np.full(16, 300.0), 10.0)],
                         ids=["BoneLengths", "Symmetry", "SharedLengths", "JointAngle", "BoneLengthPrior"])
def test_derived_numerics_of_every_built_in(scene, make):
    """Residual against CasADi, Jacobian and Lagrangian Hessian against central differences, violation, batched
    against frame-by-frame, cache key: st_opt.testing.check_constraint."""
    c = make()
    lengths = isinstance(c, JointAngle)
    report = check_constraint(c, _problem(scene, slice(0, 3), lengths=lengths))
    assert report["frames"] == [0, 1, 2] and max(v for k, v in report.items() if k not in ("frames", "step")) < 1


def _by_hand(bound, X, shared):
    """Each built-in's residual written again in plain numpy, from its formula: an independent check of the
    residual derived from its CasADi expression."""
    skel = bound.skeleton
    b = X[:, skel.bones] - X[:, skel.bone_parents]
    sq = np.sum(b * b, axis=-1)
    if isinstance(bound, BoneLengths):
        return sq - bound.lengths ** 2
    if isinstance(bound, SharedLengths):
        return sq - shared[None] ** 2
    if isinstance(bound, Symmetry):
        return sq[:, bound.pairs[:, 0]] - sq[:, bound.pairs[:, 1]]
    a, k, c = bound.ids
    u, v = X[:, a] - X[:, k], X[:, c] - X[:, k]
    return (np.sum(u * v, axis=-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1))[:, None]


@pytest.mark.parametrize("make", ALL, ids=["BoneLengths", "Symmetry", "SharedLengths", "JointAngle"])
def test_derived_residual_matches_the_formula(scene, make):
    """The residual derived from the expression equals the formula of the class docstring, frame by frame
    (to 1e-12 relative: the same arithmetic in another order)."""
    c = make()
    lengths = isinstance(c, JointAngle)
    p = _problem(scene, slice(0, 4), lengths=lengths, constraints=[c])
    bound = p.constraints[-1]
    X = scene.joints[:4] + np.random.default_rng(1).normal(scale=20.0, size=scene.joints[:4].shape)
    shared = np.median(scene.skeleton.bone_lengths(X), axis=0) if bound.shared_size() else None
    got, want = bound.residual(X, shared), _by_hand(bound, X, shared)
    assert got.shape == want.shape
    assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    lo, hi = bound.bounds()
    assert lo.shape == hi.shape == (want.shape[1],) and np.all(lo <= hi)


def test_compiled_solvers_take_limits_and_priors_as_data(scene):
    """Problems of the same structure share a compiled NLP: limits and prior widths must not be baked in."""
    for limit in (150.0, 120.0):
        p = _problem(scene, slice(0, 1), constraints=[JointAngle(*KNEE, min_deg=0, max_deg=limit)])
        res = st_opt.solve(p, "ipopt")
        assert p.constraints[-1].angle(res.joints)[0] <= limit + 0.01


def test_joint_angle_limit_binds_and_is_met(scene):
    free = st_opt.solve(_problem(scene, slice(0, 4)), "ipopt")
    knee = JointAngle(*KNEE).bind(_problem(scene, slice(0, 4)))
    angle = knee.angle(free.joints)
    limit = float(np.floor(angle.min()) - 5.0)          # violated by the unconstrained optimum in every frame
    p = _problem(scene, slice(0, 4), constraints=[JointAngle(*KNEE, min_deg=0, max_deg=limit)])
    res = st_opt.solve(p, "ipopt")
    constrained = p.constraints[-1].angle(res.joints)
    assert np.all(constrained <= limit + 0.01) and np.all(np.abs(constrained - limit) < 0.01)   # active
    assert res.success and np.all(res.kkt.feasibility < 1e-6) and np.all(res.kkt.stationarity < 1e-8)
    assert np.all(res.kkt.violations[repr(p.constraints[-1])] < 0.01)
    with pytest.raises(UnsupportedError) as err:
        st_opt.solve(p, "st")
    for name in solvers_supporting((BoneLengths, JointAngle)):
        assert repr(name) in str(err.value)
    assert "ipopt" in str(err.value)


def test_symmetry_with_unknown_lengths(scene):
    p = _problem(scene, slice(0, 6), lengths=False, constraints=[Symmetry()])
    res = st_opt.solve(p, "ipopt")
    L = scene.skeleton.bone_lengths(res.joints)
    pairs = scene.skeleton.bone_pairs()
    rel = np.abs(L[:, pairs[:, 0]] - L[:, pairs[:, 1]]) / L[:, pairs[:, 0]]
    assert rel.max() <= 1e-6
    assert res.success and np.all(res.kkt.stationarity < 1e-8)
    free = st_opt.solve(st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints[:6]), "ls")
    Lf = scene.skeleton.bone_lengths(free.joints)
    assert np.abs(Lf[:, pairs[:, 0]] - Lf[:, pairs[:, 1]]).max() > 1.0     # the constraint changed the answer


def _rigid_scene(seed, frames=60, sigma=4.0):
    rng = np.random.default_rng(seed)
    P = st_opt.synthetic.camera_ring(4, "round")
    X = st_opt.synthetic.sample_poses(frames, rng, mirror=False)       # one subject: one set of lengths
    x = st_opt.synthetic.add_noise(st_opt.synthetic.project(P, X), sigma, rng)
    return P, x, st_opt.synthetic.subject_bone_lengths()


def test_shared_lengths_over_a_sequence():
    """60 frames, 4 cameras, 4 px: one set of lengths (spread <= 1e-4 mm), near the truth."""
    skel = st_opt.skeletons.get("h36m")
    P, x, truth = _rigid_scene(0)
    res = st_opt.solve(st_opt.Problem(skel, P, x, constraints=[SharedLengths()]), "ipopt")
    L = skel.bone_lengths(res.joints)
    assert (L.max(axis=0) - L.min(axis=0)).max() <= 1e-4
    assert np.allclose(res.extras["shared_lengths"], L[0], atol=1e-4)
    rel = np.abs(res.extras["shared_lengths"] / truth - 1)
    assert rel.mean() <= 0.02 and rel.max() <= 0.05
    assert res.success and np.all(res.kkt.stationarity < 1e-8)


def test_shared_lengths_beat_averaged_dlt_lengths():
    """Over 12 rigid sequences, the shared-length estimate has a smaller mean relative error than the
    average of per-frame DLT lengths (measured: about 0.38% against 0.40% over 20 sequences; a
    statistical claim, so it is checked on the aggregate, not sequence by sequence)."""
    skel = st_opt.skeletons.get("h36m")
    shared_err, dlt_err = [], []
    for seed in range(12):
        P, x, truth = _rigid_scene(100 + seed)
        res = st_opt.solve(st_opt.Problem(skel, P, x, constraints=[SharedLengths()]), "ipopt")
        shared_err.append(np.abs(res.extras["shared_lengths"] / truth - 1))
        dlt = st_opt.solve(st_opt.Problem(skel, P, x), "dlt")
        dlt_err.append(np.abs(skel.bone_lengths(dlt.joints).mean(axis=0) / truth - 1))
    assert np.mean(shared_err) < np.mean(dlt_err)


def test_bone_length_prior_moves_between_free_and_fixed(scene):
    skel = scene.skeleton
    target = scene.bone_lengths[0] * 1.05
    free = st_opt.solve(st_opt.Problem(skel, scene.projections, scene.keypoints[:4]), "ls")
    strong = st_opt.solve(_problem(scene, slice(0, 4), lengths=False, constraints=[BoneLengthPrior(target, 0.01)]),
                          "ipopt")
    weak = st_opt.solve(_problem(scene, slice(0, 4), lengths=False, constraints=[BoneLengthPrior(target, 1e4)]),
                        "ipopt")
    assert np.abs(skel.bone_lengths(strong.joints) - target).max() < 0.5          # near the prior means
    assert np.abs(weak.joints - free.joints).max() < 0.1                           # near the free optimum
    mid = st_opt.solve(_problem(scene, slice(0, 4), lengths=False, constraints=[BoneLengthPrior(target, 5.0)]),
                       "ipopt")
    d_mid = np.abs(skel.bone_lengths(mid.joints) - target).mean()
    assert np.abs(skel.bone_lengths(strong.joints) - target).mean() < d_mid < \
        np.abs(skel.bone_lengths(free.joints) - target).mean()


@pytest.mark.parametrize("kwargs,fragment", [
    (dict(lengths=True, constraints=[SharedLengths()]), "SharedLengths makes the lengths unknowns"),
    (dict(lengths=False, constraints=[Symmetry(), Symmetry()]), "Symmetry given twice"),
    (dict(lengths=True, constraints=[JointAngle(*KNEE, 0, 90), JointAngle(*KNEE, 100, 180)]),
     "contradictory JointAngle limits"),
    (dict(lengths=True, constraints=[JointAngle("RHip", "RKnee", "RKnee")]), "three distinct joints"),
    (dict(lengths=True, constraints=[JointAngle("RHip", "RKnee", "Elbow")]), "unknown joint 'Elbow'"),
    (dict(lengths=False, constraints=[BoneLengthPrior(np.ones(16), 0.0)]), "sigma: expected strictly positive"),
    (dict(lengths=False, constraints=[BoneLengthPrior(np.ones(15), 1.0)]), "lengths: expected shape (16,)"),
    (dict(lengths=False, constraints=[Symmetry(pairs=[("LHip", "LHip")])]), "cannot mirror itself"),
])
def test_bad_combinations_are_refused(scene, kwargs, fragment):
    with pytest.raises(ProblemError) as err:
        _problem(scene, slice(0, 3), **kwargs)
    assert fragment in str(err.value)


def test_symmetry_contradicting_given_lengths(scene):
    L = scene.bone_lengths[:2].copy()
    L[:, scene.skeleton.bone_index("LKnee")] += 10.0
    with pytest.raises(ProblemError, match="Symmetry contradicts bone_lengths"):
        st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints[:2], bone_lengths=L,
                       constraints=[Symmetry()])
    sym = np.broadcast_to(st_opt.synthetic.subject_bone_lengths(), (2, 16)).copy()
    pairs = scene.skeleton.bone_pairs()
    sym[:, pairs[:, 1]] = sym[:, pairs[:, 0]]
    st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints[:2], bone_lengths=sym, constraints=[Symmetry()])


def test_shared_lengths_need_several_frames(scene):
    with pytest.raises(ProblemError, match="at least 2 frames"):
        st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints[0], constraints=[SharedLengths()])


def test_joint_angle_limits_are_validated():
    with pytest.raises(ProblemError, match="min_deg, max_deg"):
        JointAngle(*KNEE, min_deg=120, max_deg=100)
    with pytest.raises(ProblemError, match="max_deg"):
        JointAngle(*KNEE, max_deg=float("nan"))


def test_unequal_blocks_with_general_constraints():
    """Blocks of frames of different sizes (threads) join their per-constraint diagnostics."""
    scene = st_opt.synthetic.scene(4, "round", 4.0, 1000, seed=2)
    p = _problem(scene, constraints=[JointAngle(*KNEE, max_deg=175), JointAngle(*KNEE, min_deg=5)])
    one = st_opt.solve(p, "ls", threads=1)
    many = st_opt.solve(p, "ls", threads=3)
    assert list(one.kkt.violations) == list(many.kkt.violations) and len(one.kkt.violations) == 3
    for k in one.kkt.violations:
        assert np.array_equal(one.kkt.violations[k], many.kkt.violations[k])
