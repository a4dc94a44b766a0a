"""Joints seen by fewer than two views: kept, placed or NaN, and flagged (never silently wrong).

Noise-free data, so the full-data solution is the truth. Tolerances: the other joints
move by at most 0.05 mm when a leaf joint loses views. The weak prior on the leaf (1e-6 of
the observed curvature, towards the centroid of the joints, 0.5-1 m away) is the only
perturbation: the prior's pull, passed on through the leaf's bone, moves its parent by ~1e-5
of that distance in the exact optimum (measured 0.015 mm); st leaves the parent where the
well-observed joints put it and places the leaf on its bone's sphere, which the exact optimum
(newton) agrees with to the same 0.05 mm.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt import Status


@pytest.fixture(scope="module")
def scene():
    return st_opt.synthetic.scene(4, "round", 0.0, 30, seed=2)


def _problem(scene, joint, views):
    j = scene.skeleton.names.index(joint)
    w = np.ones(scene.keypoints.shape[:-1])
    w[:, views:, j] = 0.0
    return st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, w, scene.bone_lengths), j


@pytest.mark.parametrize("views", [0, 1])
def test_baselines_give_nan_for_undetermined_joints(scene, views):
    problem, j = _problem(scene, "RWrist", views)
    for method in ("dlt", "ls"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = st_opt.solve(problem, method)
        assert np.all(np.isnan(res.joints[:, j]))
        others = np.delete(res.joints, j, axis=1)
        assert np.abs(others - np.delete(scene.joints, j, axis=1)).max() < 1e-6
        assert all(s == Status.PARTIAL for s in res.status)
        assert np.all(np.isfinite(res.objective)) and np.all(np.isfinite(res.reprojection_error))


@pytest.mark.parametrize("views", [0, 1])
def test_st_keeps_the_rest_of_the_skeleton(scene, views):
    problem, j = _problem(scene, "RWrist", views)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = st_opt.solve(problem, "st", n_steps=3)
        exact = st_opt.solve(problem, "newton")
    others = np.delete(res.joints, j, axis=1)
    assert np.abs(others - np.delete(scene.joints, j, axis=1)).max() < 5e-2
    assert np.all(np.isfinite(res.joints[:, j]))
    # the wrist hangs off the well-observed part: placed on its bone's sphere, not by newton
    assert res.extras["single_view_rule"].all() and not res.extras["fallback"].any()
    bone = scene.skeleton.bone_index(j)
    assert np.abs(scene.skeleton.bone_lengths(res.joints)[:, bone] - scene.bone_lengths[:, bone]).max() < 1e-9
    if views:        # on its ray (noise-free: the ray meets the sphere), so the data are met at least as well
        d = st_opt.formulations.objectives.pixel_residuals(problem.projections, problem.keypoints, res.joints)
        assert d[:, 0, j].max() < 1e-6
        assert np.all(res.objective <= exact.objective + 1e-9 * exact.objective.max())
    else:            # nearest the weak prior's centre: the exact optimum of the prior on the sphere
        assert np.abs(res.joints[:, j] - exact.joints[:, j]).max() < 5e-2
    assert set(res.joint_status[:, j]) == {"one_view" if views else "unseen"}
    assert all(s == Status.PARTIAL for s in res.status)


def test_frame_with_no_determined_joint_is_degenerate_and_nan(scene):
    w = np.ones(scene.keypoints.shape[:-1])
    w[3, 1:, :] = 0.0                     # frame 3: only camera 0 sees anything
    problem = st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, w, scene.bone_lengths)
    for method in ("dlt", "ls", "st"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = st_opt.solve(problem, method)
        assert res.status[3] == Status.DEGENERATE and np.all(np.isnan(res.joints[3]))
        assert all(s == Status.SOLVED for k, s in enumerate(res.status) if k != 3)
        assert np.abs(np.delete(res.joints, 3, axis=0) - np.delete(scene.joints, 3, axis=0)).max() < 1e-6
