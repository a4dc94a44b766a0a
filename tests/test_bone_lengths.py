"""Bone lengths from a static trial (DLT, per-bone median, mirrored average) and their JSON files."""

from __future__ import annotations

import json

import numpy as np
import pytest

import st_opt
from st_opt import bone_lengths, io

from conftest import QCA, STATIC

SKEL = st_opt.skeletons.get("body25b")


@pytest.fixture(scope="module")
def cams():
    return io.read_qca(QCA)


@pytest.fixture(scope="module")
def static_pose(cams):
    """A realistic pose: the DLT of the real static trial's first frame (mm)."""
    rec = io.load_recording(cams, STATIC, "body25b")
    return st_opt.solve(rec.problem(frames=slice(0, 1)), "dlt").joints[0]


def _with_lengths(pose, lengths):
    b = SKEL.bone_vectors(pose)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True) * lengths[:, None]
    return SKEL.joints_from_bones(pose[SKEL.root], b)


def test_noise_free_static_trial_gives_the_true_lengths(cams, static_pose):
    """Exact projections of a rigid subject: DLT is exact, so the lengths come back to 1e-7 relative
    (double-precision SVD on mm-scale data), even with two frames spoiled by 40 px noise (the median)."""
    truth = np.round(SKEL.bone_lengths(static_pose), 0)
    for a, b in SKEL.bone_pairs():
        truth[a] = truth[b]                                            # a symmetric subject
    rng = np.random.default_rng(0)
    frames = []
    for i in range(9):
        pose = _with_lengths(static_pose + rng.normal(0, 5, 3), truth)
        frames.append(pose)
    x = cams.project(np.array(frames))                                   # (9, C, J, 2)
    x[[2, 6]] += rng.normal(0, 40.0, x[[2, 6]].shape)
    est = bone_lengths.from_static(SKEL, cams.projections, x, None, "mm")
    np.testing.assert_allclose(est.to_array(SKEL), truth, rtol=1e-7)
    assert est.units == "mm" and est.skeleton == "body25b"
    mean = np.mean(SKEL.bone_lengths(st_opt.solve(st_opt.Problem(SKEL, cams.projections, x), "dlt").joints), axis=0)
    assert np.abs(mean - truth).max() > 1.0                              # a mean would not do


def test_mirrored_bones_are_averaged(cams, static_pose):
    truth = SKEL.bone_lengths(static_pose)
    x = cams.project(_with_lengths(static_pose, truth)[None])
    raw = bone_lengths.from_static(SKEL, cams.projections, x, mirror=False).to_array(SKEL)
    np.testing.assert_allclose(raw, truth, rtol=1e-7)
    avg = bone_lengths.from_static(SKEL, cams.projections, x).to_array(SKEL)
    pairs = SKEL.bone_pairs()
    np.testing.assert_allclose(avg[pairs[:, 0]], 0.5 * (truth[pairs[:, 0]] + truth[pairs[:, 1]]), rtol=1e-7)
    np.testing.assert_array_equal(avg[pairs[:, 0]], avg[pairs[:, 1]])
    unpaired = np.setdiff1d(np.arange(SKEL.n_bones), pairs.ravel())
    np.testing.assert_allclose(avg[unpaired], truth[unpaired], rtol=1e-7)
    assert np.abs(truth[pairs[:, 0]] - truth[pairs[:, 1]]).max() > 1.0   # the pose is not already symmetric


def test_json_round_trip_and_units(tmp_path, cams, static_pose):
    est = bone_lengths.NamedBoneLengths.from_array(SKEL, SKEL.bone_lengths(static_pose), "mm")
    path = est.save(tmp_path / "L.json")
    doc = json.loads(path.read_text())
    assert doc["units"] == "mm" and doc["parents"]["RKnee"] == "RHip" and set(doc["bones"]) == set(SKEL.bone_names)
    back = bone_lengths.load(path)
    np.testing.assert_array_equal(back.to_array(SKEL), est.to_array(SKEL))
    assert back.units == "mm"


def test_plain_mapping_and_errors(tmp_path):
    path = tmp_path / "L.json"
    path.write_text(json.dumps({n: 100.0 + i for i, n in enumerate(SKEL.bone_names)}))
    np.testing.assert_array_equal(bone_lengths.load(path).to_array(SKEL), 100.0 + np.arange(SKEL.n_bones))
    path.write_text(json.dumps({"RKnee": 400.0}))
    with pytest.raises(st_opt.DataError, match=r"no length for bone\(s\) \['RHip'"):
        bone_lengths.load(path).to_array(SKEL)
    path.write_text('{"bones": {"RHip": 1')
    with pytest.raises(st_opt.DataError, match="L.json: not valid JSON"):
        bone_lengths.load(path)
    with pytest.raises(st_opt.DataError, match="nope.json: cannot read"):
        bone_lengths.load(tmp_path / "nope.json")


def test_real_static_trial_gives_human_lengths(cams):
    """The real static trial: plausible adult lengths (mm) and exactly symmetric pairs."""
    rec = io.load_recording(cams, STATIC, "body25b")
    est = bone_lengths.from_static(SKEL, cams.projections, rec.keypoints, rec.confidences, "mm")
    L = est.lengths
    assert 330 < L["RKnee"] < 520 and 330 < L["RAnkle"] < 520                 # thigh, shank
    assert 200 < L["RElbow"] < 380 and 180 < L["RWrist"] < 330                 # upper arm, forearm
    assert L["RKnee"] == L["LKnee"] and L["RWrist"] == L["LWrist"]
