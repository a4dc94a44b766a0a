"""Keypoint readers on the real OpenPose files: subject selection across views (bystanders ignored, a
view holding only a bystander unused), corrupt and missing frame files, empty folders, npz arrays."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest

import st_opt
from st_opt import io
from st_opt.io import DataWarning

from conftest import BALANCING, PEER_TRC, QCA, STATIC, frame_files
from test_io_calibration import BODY25B_IDS


@pytest.fixture(scope="module")
def cams():
    return io.read_qca(QCA)


@pytest.fixture(scope="module")
def balancing(cams):
    return io.read_openpose(BALANCING, cameras=cams)


def _copy_frames(tmp_path, frames):
    """A copy of some frames of the real balancing trial, same folder layout."""
    root = tmp_path / "balancing"
    frames = list(frames)
    for cam in sorted(BALANCING.iterdir()):
        (root / cam.name).mkdir(parents=True)
        files = frame_files(cam, max(frames) + 1)
        for f in frames:
            shutil.copy(files[f], root / cam.name / files[f].name)
    return root


def test_reads_the_whole_recording(balancing):
    assert balancing.keypoints.shape == (100, 4, 25, 2) and balancing.confidences.shape == (100, 4, 25)
    assert balancing.camera_names == ("cam1_json", "cam2_json", "cam3_json", "cam4_json")
    np.testing.assert_array_equal(balancing.frames, np.arange(100))
    # camera 1 holds 2-3 people and camera 2 two, in every frame: the subject must be picked
    assert (balancing.n_people[:, 0] >= 2).all() and (balancing.n_people[:, 1] == 2).all()
    assert (balancing.subject >= 0).all()


def test_subject_is_the_person_pose2sim_triangulated(balancing, cams):
    """Independent truth: Pose2Sim's own triangulation of this trial, projected into each view, lies on
    the chosen person. For every frame and view the chosen person is the one nearest to it (median
    pixel distance over the confident keypoints), and clearly so for the bystanders."""
    trc = io.read_trc(PEER_TRC)
    world = trc.world("mm")
    ids = [BODY25B_IDS[m] for m in trc.markers]
    files = {c: frame_files(BALANCING / name, 100) for c, name in enumerate(balancing.camera_names)}
    checked = 0
    for f in range(0, 100, 3):
        proj = cams.project(world[f])                                          # (C, 21, 2) undistorted
        for c in range(4):
            people = json.loads(files[c][f].read_text())["people"]
            if len(people) < 2:
                continue
            dist = []
            for person in people:
                a = np.asarray(person["pose_keypoints_2d"]).reshape(25, 3)[ids]
                und = cams.undistort(np.repeat(a[None, :, :2], 4, 0))[c]
                good = a[:, 2] > 0.3
                dist.append(np.median(np.linalg.norm(und[good] - proj[c, good], axis=1)) if good.any() else np.inf)
            assert int(np.argmin(dist)) == balancing.subject[f, c], (f, c, dist)
            checked += 1
    assert checked >= 60


def test_a_view_with_only_a_bystander_is_not_used(tmp_path, cams, balancing):
    """Remove the subject from camera 1 in two frames, leaving only bystanders there: camera 1 is then
    unused in those frames (confidence 0) and the other views still are; the other frames are unchanged."""
    root = _copy_frames(tmp_path, range(6))
    for f in (2, 3):
        path = frame_files(root / "cam1_json", 6)[f]
        doc = json.loads(path.read_text())
        subject = balancing.subject[f, 0]
        doc["people"] = [p for i, p in enumerate(doc["people"]) if i != subject]
        assert len(doc["people"]) >= 1
        path.write_text(json.dumps(doc))
    kp = io.read_openpose(root, cameras=cams)
    for f in (2, 3):
        assert kp.subject[f, 0] == -1 and kp.n_people[f, 0] >= 1
        assert not kp.confidences[f, 0].any()
        np.testing.assert_array_equal(kp.subject[f, 1:], balancing.subject[f, 1:])
    for f in (0, 1, 4, 5):
        np.testing.assert_array_equal(kp.subject[f], balancing.subject[f])
        np.testing.assert_array_equal(kp.keypoints[f], balancing.keypoints[f])
    # without the cross-view agreement (no calibration), the bystander would have been taken
    with pytest.warns(DataWarning):
        naive = io.read_openpose(root)
    assert (naive.subject[[2, 3], 0] >= 0).all() and naive.confidences[[2, 3], 0].any()
    rec = io.load_recording(cams, kp, "body25b")
    assert (rec.view_counts()[[2, 3]] <= 3).all() and (rec.confidences[[2, 3], 0] == 0).all()


def test_corrupt_frame_file_is_missing_with_a_warning(tmp_path, cams, balancing):
    root = _copy_frames(tmp_path, range(4))
    bad = frame_files(root / "cam3_json", 4)[1]
    bad.write_text(bad.read_text()[:200])                                      # truncated JSON
    worse = frame_files(root / "cam2_json", 4)[2]
    worse.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.warns(DataWarning) as record:
        kp = io.read_openpose(root, cameras=cams)
    messages = [str(w.message) for w in record]
    assert any(str(bad) in m for m in messages) and any(str(worse) in m for m in messages)
    assert kp.n_people[1, 2] == -1 and not kp.confidences[1, 2].any()
    assert kp.n_people[2, 1] == -1 and not kp.confidences[2, 1].any()
    np.testing.assert_array_equal(kp.keypoints[[0, 3]], balancing.keypoints[[0, 3]])
    np.testing.assert_array_equal(kp.keypoints[1, [0, 1, 3]], balancing.keypoints[1, [0, 1, 3]])


def test_a_frame_missing_in_one_view_is_a_missing_observation(tmp_path, cams):
    root = _copy_frames(tmp_path, range(3))
    frame_files(root / "cam4_json", 3)[1].unlink()
    kp = io.read_openpose(root, cameras=cams)
    assert kp.keypoints.shape[0] == 3 and kp.n_people[1, 3] == -1 and not kp.confidences[1, 3].any()


def test_empty_and_missing_folders_are_data_errors(tmp_path, cams):
    (tmp_path / "empty").mkdir()
    with pytest.raises(st_opt.DataError, match="empty: empty keypoint folder"):
        io.read_openpose(tmp_path / "empty", cameras=cams)
    (tmp_path / "some" / "cam1").mkdir(parents=True)
    (tmp_path / "some" / "cam2").mkdir()
    with pytest.raises(st_opt.DataError, match="cam1: empty keypoint folder"):
        io.read_openpose(tmp_path / "some")
    with pytest.raises(st_opt.DataError, match="nowhere: no such keypoint folder"):
        io.read_openpose(tmp_path / "nowhere")


def test_camera_count_must_match_the_calibration(tmp_path, cams):
    root = _copy_frames(tmp_path, range(2))
    shutil.rmtree(root / "cam4_json")
    with pytest.raises(st_opt.DataError, match=r"holds 3 camera\(s\) but the calibration has 4"):
        io.read_openpose(root, cameras=cams)


def test_without_calibration_the_most_confident_person_is_taken_with_a_warning(tmp_path):
    root = _copy_frames(tmp_path, range(2))
    with pytest.warns(DataWarning, match="no calibration"):
        kp = io.read_openpose(root)
    assert (kp.subject >= 0).all()


def test_npz_round_trip(tmp_path, balancing):
    path = io.write_keypoints_npz(balancing, tmp_path / "k.npz")
    back = io.read_keypoints_npz(path)
    np.testing.assert_array_equal(back.keypoints, balancing.keypoints)
    np.testing.assert_array_equal(back.confidences, balancing.confidences)
    assert back.camera_names == balancing.camera_names
    np.testing.assert_array_equal(back.frames, balancing.frames)


def test_npz_with_two_channels_and_nan_for_missing(tmp_path):
    x = np.random.default_rng(0).uniform(0, 1000, (5, 3, 7, 2))
    x[1, 2, 4] = np.nan
    np.savez(tmp_path / "k.npz", keypoints=x)
    kp = io.read_keypoints_npz(tmp_path / "k.npz")
    assert kp.confidences[1, 2, 4] == 0 and kp.confidences.sum() == 5 * 3 * 7 - 1
    assert np.isfinite(kp.keypoints).all()
    np.savez(tmp_path / "bad.npz", keypoints=np.zeros((5, 3, 7)))
    with pytest.raises(st_opt.DataError, match=r"bad.npz: 'keypoints' should have shape"):
        io.read_keypoints_npz(tmp_path / "bad.npz")


def test_no_warning_on_clean_files(cams):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        io.read_openpose(STATIC, cameras=cams)
