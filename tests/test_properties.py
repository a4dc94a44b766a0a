"""Property-based tests (hypothesis) on random trees, camera rigs and poses.

Tolerances: noise-free recovery to 1e-6 mm (each method's minimiser is the truth; rounding on
random rigs with condition numbers below ~1e6 leaves ~1e-9 mm); the exact solvers' bone
equalities to 1e-6 mm; batch against frame by frame to 1e-12 relative (same arithmetic); scaling
every weight by the same factor to 1e-9 relative (the minimisers are scale-free; only rounding
changes).
"""

from __future__ import annotations

import warnings

import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as hst

import st_opt

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


@hst.composite
def rigs(draw, min_joints=3, max_joints=9, min_cameras=3, max_cameras=6, frames=3):
    """A random tree (root anywhere), cameras around it, random poses in front of them."""
    J = draw(hst.integers(min_joints, max_joints))
    seed = draw(hst.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    parents = [-1] + [int(rng.integers(0, i)) for i in range(1, J)]
    perm = rng.permutation(J)                       # relabel: the root lands at a random index
    inv = np.argsort(perm)
    parents = [-1 if parents[inv[i]] < 0 else int(perm[parents[inv[i]]]) for i in range(J)]
    skeleton = st_opt.Skeleton(parents)
    C = draw(hst.integers(min_cameras, max_cameras))
    P = []
    for _ in range(C):
        centre = rng.normal(size=3)
        centre *= rng.uniform(2500, 4000) / np.linalg.norm(centre)
        z = -centre / np.linalg.norm(centre)
        x = np.cross(rng.normal(size=3), z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        K = np.array([[rng.uniform(600, 1500), 0, 500], [0, rng.uniform(600, 1500), 500], [0, 0, 1]])
        P.append(K @ np.hstack([R, -R @ centre[:, None]]))
    P = np.array(P)
    bones = rng.normal(size=(J, 3))
    bones *= rng.uniform(100, 400, size=(J, 1)) / np.linalg.norm(bones, axis=1, keepdims=True)
    X = np.zeros((frames, J, 3))
    for f in range(frames):
        root = rng.normal(scale=100, size=3)
        b = bones[skeleton.bones] @ _random_rotation(rng).T
        X[f] = skeleton.joints_from_bones(root, b)
    return skeleton, P, X, rng


def _random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _problem(skeleton, P, X, sigma=0.0, rng=None, weights=None):
    x = st_opt.synthetic.project(P, X)
    if sigma:
        x = x + sigma * rng.standard_normal(x.shape)
    return st_opt.Problem(skeleton, P, x, weights, skeleton.bone_lengths(X))


@settings(max_examples=25, **SETTINGS)
@given(rigs())
def test_exact_recovery_without_noise(rig):
    skeleton, P, X, _ = rig
    problem = _problem(skeleton, P, X)
    for method, opts in [("dlt", {}), ("ls", {}), ("st", {"n_steps": 1}), ("st", {"n_steps": 3}), ("newton", {})]:
        res = st_opt.solve(problem, method, **opts)
        assert np.abs(res.joints - X).max() < 1e-6, method


@settings(max_examples=8, **SETTINGS)
@given(rigs(frames=2))
def test_exact_recovery_ipopt(rig):
    skeleton, P, X, _ = rig
    res = st_opt.solve(_problem(skeleton, P, X), "ipopt")
    assert np.abs(res.joints - X).max() < 1e-6


@settings(max_examples=20, **SETTINGS)
@given(rigs(), hst.floats(1.0, 15.0))
def test_exact_solvers_satisfy_the_bones(rig, sigma):
    skeleton, P, X, rng = rig
    problem = _problem(skeleton, P, X, sigma, rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for method in ("newton", "ipopt"):
            res = st_opt.solve(problem, method)
            usable = res.frame_ok
            assert np.all(res.kkt.feasibility[usable] <= 1e-6), method
            assert usable.all(), (method, res.status)


@settings(max_examples=20, **SETTINGS)
@given(rigs(frames=4), hst.floats(1.0, 10.0))
def test_batch_equals_frame_by_frame(rig, sigma):
    skeleton, P, X, rng = rig
    problem = _problem(skeleton, P, X, sigma, rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for method in ("dlt", "ls", "st", "newton"):
            batch = st_opt.solve(problem, method)
            for f in range(problem.n_frames):
                one = st_opt.solve(problem.frame(f), method)
                assert np.linalg.norm(one.joints - batch.joints[f]) <= 1e-12 * np.linalg.norm(batch.joints[f])


@settings(max_examples=20, **SETTINGS)
@given(rigs(), hst.floats(1e-3, 1e3), hst.floats(1.0, 10.0))
def test_scaling_all_weights_changes_nothing(rig, scale, sigma):
    skeleton, P, X, rng = rig
    x = st_opt.synthetic.project(P, X) + sigma * rng.standard_normal((X.shape[0], P.shape[0], X.shape[1], 2))
    w = rng.uniform(0.2, 1.0, size=x.shape[:-1])
    L = skeleton.bone_lengths(X)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for method in ("dlt", "ls", "st", "newton"):
            a = st_opt.solve(st_opt.Problem(skeleton, P, x, w, L), method)
            b = st_opt.solve(st_opt.Problem(skeleton, P, x, scale * w, L), method)
            assert np.linalg.norm(a.joints - b.joints) <= 1e-9 * np.linalg.norm(a.joints), method
