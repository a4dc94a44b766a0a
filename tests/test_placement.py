"""st's single-view rule: joints seen by one view or none that hang off the well-observed part are placed
by their bones (st_opt/solvers/_placement.py) instead of sending the frame to newton.

Independent checks: the geometry the rule promises (on the bone's sphere; on the view's ray when the ray
meets it; the sphere's point nearest the ray otherwise, against a brute-force search over the sphere);
the exact solver on the frames it cannot separate.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt import Status
from st_opt.formulations.objectives import pixel_residuals
from st_opt.solvers._placement import separable_frames


@pytest.fixture(scope="module")
def scene():
    return st_opt.synthetic.scene(4, "round", 0.0, 12, seed=5)


def _solve(problem, method="st", **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return st_opt.solve(problem, method, **options)


def _weights(scene, drop):
    w = np.ones(scene.keypoints.shape[:-1])
    for joint, views in drop:
        w[:, views:, scene.skeleton.joint_index(joint)] = 0.0
    return w


def test_which_frames_separate(scene):
    skel = scene.skeleton
    cases = {"leaf": ([("LWrist", 1)], True), "leaf and parent": ([("LWrist", 0), ("LElbow", 1)], True),
             "interior": ([("LElbow", 1)], False), "root": ([(skel.names[skel.root], 1)], False),
             "all seen": ([], False)}
    for name, (drop, expected) in cases.items():
        p = st_opt.Problem(skel, scene.projections, scene.keypoints, _weights(scene, drop), scene.bone_lengths)
        assert separable_frames(p).all() == expected and separable_frames(p).any() == expected, name


def test_a_joint_and_its_parent_placed_outwards_without_newton(scene):
    """Wrist unseen, elbow seen once: ST on the rest, the elbow on its ray and its sphere, the wrist at its
    bone's length towards the prior centre (as the weak prior's own optimum on that sphere)."""
    skel = scene.skeleton
    elbow, wrist = skel.joint_index("LElbow"), skel.joint_index("LWrist")
    p = st_opt.Problem(skel, scene.projections, scene.keypoints, _weights(scene, [("LWrist", 0), ("LElbow", 1)]),
                       scene.bone_lengths)
    res = _solve(p)
    assert res.extras["single_view_rule"].all() and not res.extras["fallback"].any()
    assert all(s == Status.PARTIAL for s in res.status)
    L = skel.bone_lengths(res.joints)
    for j in (elbow, wrist):
        b = skel.bone_index(j)
        assert np.abs(L[:, b] - scene.bone_lengths[:, b]).max() < 1e-9          # on the bone's sphere
    d = pixel_residuals(p.projections, p.keypoints, res.joints)
    assert d[:, 0, elbow].max() < 1e-6                                        # on its ray (noise-free)
    others = np.ones(skel.n_joints, dtype=bool)
    others[[elbow, wrist]] = False
    assert np.abs(res.joints[:, others] - scene.joints[:, others]).max() < 1e-6   # ST on the well-observed part
    assert set(res.joint_status[:, elbow]) == {"one_view"} and set(res.joint_status[:, wrist]) == {"unseen"}


def test_a_ray_that_misses_the_sphere_gives_the_nearest_point():
    """A bone given much shorter than the distance from its parent to the ray: no intersection; the placed
    joint is the sphere's point nearest the ray, checked against 20 000 points spread over the sphere
    (their spacing, ~1.8 deg of 40 mm, bounds the brute force to ~0.7 mm)."""
    sc = st_opt.synthetic.scene(4, "round", 0.0, 3, seed=7)
    skel = sc.skeleton
    wrist = skel.joint_index("RWrist")
    b = skel.bone_index(wrist)
    L = sc.bone_lengths.copy()
    L[:, b] = 40.0
    w = np.ones(sc.keypoints.shape[:-1])
    w[:, 1:, wrist] = 0.0
    p = st_opt.Problem(skel, sc.projections, sc.keypoints, w, L)
    res = _solve(p)
    assert res.extras["single_view_rule"].all()
    P = sc.projections[0]
    M, p4 = P[:, :3], P[:, 3]
    centre = -np.linalg.solve(M, p4)
    for f in range(3):
        parent = res.joints[f, skel.parents[wrist]]
        direction = np.linalg.solve(M, np.append(sc.keypoints[f, 0, wrist], 1.0))
        direction /= np.linalg.norm(direction)
        ray_distance = lambda X: np.linalg.norm(np.cross(X - centre, direction), axis=-1)
        k = np.arange(20000) + 0.5                                         # a Fibonacci sphere
        phi, theta = np.arccos(1 - 2 * k / 20000), np.pi * (1 + 5 ** 0.5) * k
        pts = parent + 40.0 * np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
        assert np.linalg.norm(res.joints[f, wrist] - parent) == pytest.approx(40.0, abs=1e-9)
        assert ray_distance(res.joints[f, wrist]) <= ray_distance(pts).min() + 1e-9
        assert np.linalg.norm(res.joints[f, wrist] - pts[np.argmin(ray_distance(pts))]) < 1.0


def test_frames_that_do_not_separate_go_to_the_exact_solver(scene):
    """An elbow seen once between a seen shoulder and a seen wrist: A is singular and the rule does not
    apply: newton solves the frame, as before (and agrees with the certified optimum by construction)."""
    p = st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, _weights(scene, [("LElbow", 1)]),
                       scene.bone_lengths)
    res = _solve(p)
    assert not res.extras["single_view_rule"].any() and res.extras["fallback"].all()
    exact = _solve(p, "newton")
    assert np.abs(res.joints - exact.joints).max() < 1e-9


def test_the_rule_only_touches_the_frames_it_places(scene):
    """Mixed batch: frames fully seen are solved as without the rule (to rounding: numpy's batched linear
    algebra may round differently for another batch size)."""
    w = np.ones(scene.keypoints.shape[:-1])
    w[::2, 1:, scene.skeleton.joint_index("Head")] = 0.0
    p = st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, w, scene.bone_lengths)
    res = _solve(p)
    assert res.extras["single_view_rule"].tolist() == [f % 2 == 0 for f in range(12)]
    full = _solve(p.subset(np.arange(1, 12, 2)))
    assert np.abs(res.joints[1::2] - full.joints).max() < 1e-9


def test_frames_the_rule_cannot_finish_join_one_exact_solve():
    """When ST on the well-observed part misses the lengths (here: a max_violation no SCA result meets, on
    noisy data), the frame is left to newton with the others, on the whole problem; with fallback='none'
    it keeps the rule's placement, flagged 'inaccurate'."""
    sc = st_opt.synthetic.scene(4, "round", 6.0, 6, seed=5)
    w = np.ones(sc.keypoints.shape[:-1])
    w[:, 1:, sc.skeleton.joint_index("LWrist")] = 0.0
    p = st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints, w, sc.bone_lengths)
    strict = _solve(p, max_violation=1e-12)
    assert not strict.extras["single_view_rule"].any() and strict.extras["fallback"].all()
    assert np.abs(strict.joints - _solve(p, "newton").joints).max() < 1e-9
    kept = _solve(p, max_violation=1e-12, fallback="none")
    assert kept.extras["single_view_rule"].all() and not kept.extras["fallback"].any()
    assert all(s == Status.INACCURATE for s in kept.status)
