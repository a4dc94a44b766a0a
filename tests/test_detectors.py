"""Detector presets: the BODY_25B tree of the shared README, the derived mid-hip root, registration."""

from __future__ import annotations

import numpy as np
import pytest

import st_opt
from st_opt import detectors

#: The README's BODY_25B tree, parent -> child by keypoint id ("CHip" = mid of 11 and 12).
README_TREE = {("CHip", 12), (12, 14), (14, 16), (16, 22), (22, 23), (16, 24), ("CHip", 11), (11, 13), (13, 15),
               (15, 19), (19, 20), (15, 21), ("CHip", 17), (17, 18), (18, 0), (17, 6), (6, 8), (8, 10), (17, 5),
               (5, 7), (7, 9)}


def test_body25b_tree_is_the_readme_tree():
    preset = detectors.get("body25b")
    skel = preset.skeleton()
    src = preset.sources()

    def key(j):
        a, b = src[j]
        return "CHip" if (a, b) == (11, 12) else int(a)
    edges = {(key(p), key(j)) for j, p in zip(skel.bones, skel.bone_parents)}
    assert edges == README_TREE
    assert skel.names[skel.root] == "CHip" and skel.n_joints == 22


@pytest.mark.parametrize("name,n_raw,n_joints", [("body25b", 25, 22), ("halpe26", 26, 22), ("coco17", 17, 15)])
def test_presets_are_registered_skeletons_with_pose2sim_names(name, n_raw, n_joints):
    skel = st_opt.skeletons.get(name)
    preset = detectors.get(name)
    assert skel == preset.skeleton() and name in st_opt.skeletons.available()
    assert preset.n_keypoints == n_raw and skel.n_joints == n_joints
    for joint in ("CHip", "RHip", "RKnee", "RAnkle", "LHip", "Neck", "Nose", "RShoulder", "LWrist"):
        assert joint in skel.names
    pairs = {(skel.names[a], skel.names[b]) for a, b in skel.symmetric_pairs}
    assert ("LKnee", "RKnee") in pairs and ("LWrist", "RWrist") in pairs
    for a, b in skel.symmetric_pairs:                                    # mirrored bones hang from mirrored joints
        pa, pb = skel.names[skel.parents[a]], skel.names[skel.parents[b]]
        assert pa == pb or (pa[0], pb[0]) == ("L", "R") and pa[1:] == pb[1:]


@pytest.mark.parametrize("name", ["body25b", "halpe26", "coco17"])
def test_mid_hip_is_the_midpoint_with_the_smaller_confidence(name):
    preset = detectors.get(name)
    rng = np.random.default_rng(0)
    raw = rng.uniform(0, 1000, (3, 4, preset.n_keypoints, 2))
    conf = rng.uniform(0.1, 1.0, (3, 4, preset.n_keypoints))
    conf[1, 2, 11] = 0.0                                                 # left hip missing in one view
    xy, w = preset.build(raw, conf)
    skel = preset.skeleton()
    root = skel.root
    np.testing.assert_array_equal(xy[..., root, :], 0.5 * (raw[..., 11, :] + raw[..., 12, :]))
    np.testing.assert_array_equal(w[..., root], np.minimum(conf[..., 11], conf[..., 12]))
    assert w[1, 2, root] == 0.0
    r = skel.joint_index("RKnee")
    np.testing.assert_array_equal(xy[..., r, :], raw[..., 14, :])
    np.testing.assert_array_equal(w[..., r], conf[..., 14])


def test_wrong_keypoint_count_is_refused():
    with pytest.raises(st_opt.ProblemError, match=r"expected shape \(\.\.\., 25, 2\) for OpenPose BODY_25B"):
        detectors.get("body25b").build(np.zeros((4, 17, 2)), np.zeros((4, 17)))
    with pytest.raises(st_opt.ProblemError, match="not a detector preset"):
        detectors.get("body25")
