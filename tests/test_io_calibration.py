"""Calibration readers: Qualisys conversion checked against Pose2Sim's own triangulation, TOML and
projection round trips to 1e-9, and clear errors for missing, truncated and malformed files."""

from __future__ import annotations

import json

import numpy as np
import pytest

import st_opt
from st_opt import io
from st_opt.cameras import Cameras

from conftest import BALANCING, PEER_TRC, QCA

#: OpenPose BODY_25B ids of the Pose2Sim markers, written out here independently of st_opt/detectors.py.
BODY25B_IDS = {"RHip": 12, "RKnee": 14, "RAnkle": 16, "RBigToe": 22, "RSmallToe": 23, "RHeel": 24, "LHip": 11,
               "LKnee": 13, "LAnkle": 15, "LBigToe": 19, "LSmallToe": 20, "LHeel": 21, "Neck": 17, "Head": 18,
               "Nose": 0, "RShoulder": 6, "RElbow": 8, "RWrist": 10, "LShoulder": 5, "LElbow": 7, "LWrist": 9}


@pytest.fixture(scope="module")
def cams():
    return io.read_qca(QCA)


def _assert_same_cameras(a: Cameras, b: Cameras, tol=1e-9):
    assert a.names == b.names and a.units == b.units
    for name in ("K", "R", "t", "distortion", "projections", "image_sizes"):
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_allclose(x, y, rtol=0, atol=tol * max(1.0, np.abs(y).max()), err_msg=name)


def test_qca_intrinsics_follow_the_documented_conversion(cams):
    """focalLengthU / 64 and centerPointU / 64 - fov left, in pixels; portrait 1088 x 1920 images."""
    assert cams.names == ("cam_01", "cam_02", "cam_03", "cam_04") and cams.units == "mm"
    np.testing.assert_allclose(cams.K[0], [[107599.671875 / 64, 0, 34110.316406 / 64],
                                           [0, 107588.828125 / 64, 60680.792969 / 64], [0, 0, 1]], rtol=1e-15)
    np.testing.assert_array_equal(cams.image_sizes, [[1088, 1920]] * 4)
    np.testing.assert_allclose(cams.distortion[0], [-0.046183, 0.139983, 0.000608, 0.00069, 0.0])
    np.testing.assert_allclose(cams.centres[0], [1460.2323709212087, -1909.1590482454608, 1896.5058524092062],
                               rtol=1e-12)


def _detections():
    return io.read_openpose(BALANCING, cameras=io.read_qca(QCA), n_keypoints=25)


def test_qca_conversion_agrees_with_pose2sims_triangulation(cams):
    """Pose2Sim's own 3D markers (its conversion of this file), projected with ours, land on the detections.

    Independent truth: Pose2Sim triangulated Balancing_for_IK.trc from these detections with its own
    reading of the .qca.txt. With our conversion its markers reproject within a median of 15 px of
    the confident detections (the TRC is filtered, so not exactly on them); the two plausible mistakes
    (the rotation read by row, or the camera frame not rotated about x) put them hundreds of pixels off.
    """
    kp = _detections()
    trc = io.read_trc(PEER_TRC)
    world = trc.world("mm", axes="opensim")                                     # (F, 21, 3)
    ids = [BODY25B_IDS[m] for m in trc.markers]
    seen = cams.undistort(kp.keypoints)[:, :, ids]                              # (F, C, 21, 2)
    conf = kp.confidences[:, :, ids]

    def median_error(c: Cameras):
        proj = np.stack([c.project(world[f]) for f in range(world.shape[0])])  # (F, C, 21, 2)
        d = np.linalg.norm(proj - seen, axis=-1)
        return float(np.median(d[conf > 0.3]))

    assert median_error(cams) < 15.0
    flip = np.diag([1.0, -1.0, -1.0])
    Rq = np.stack([(flip @ r).T for r in cams.R])                  # camera to world, as we read it (by column)
    unflipped = np.stack([q.T for q in Rq])                        # no rotation about x
    by_row = np.stack([flip @ q for q in Rq])                      # r11 r12 r13 taken as the first row
    for R in (unflipped, by_row):
        t = -np.einsum("cab,cb->ca", R, cams.centres)              # same camera centres
        assert median_error(Cameras(cams.names, cams.K, R, t, cams.distortion)) > 100.0


def test_dlt_nose_reprojects_as_documented(cams):
    """The data's documentation: with this conversion the DLT nose reprojects within about 2.4 px (median
    over views). Measured with detections of confidence >= 0.3 (Pose2Sim's threshold): 2.3 px; bound 3 px."""
    kp = _detections()
    x = cams.undistort(kp.keypoints[:, :, :1])                                  # nose only, (F, C, 1, 2)
    w = np.where(kp.confidences[:, :, :1] >= 0.3, kp.confidences[:, :, :1], 0.0)
    ok = (w > 0).sum(axis=1)[:, 0] >= 2
    skel = st_opt.Skeleton([-1, 0], ["nose", "dummy"])
    problem = st_opt.Problem(skel, cams.projections, np.repeat(x[ok], 2, axis=2), np.repeat(w[ok], 2, axis=2))
    X = st_opt.solve(problem, "dlt").joints[:, :1]
    d = np.linalg.norm(cams.project(X) - x[ok], axis=-1)
    assert np.median(d[w[ok] > 0]) < 3.0


def test_toml_round_trip_to_1e9(cams, tmp_path):
    """Cameras -> TOML -> Cameras -> TOML -> Cameras: equal to 1e-9 (relative to each array's scale).

    Rotations are stored as Rodrigues vectors, so R goes through cv2.Rodrigues twice (~1e-15)."""
    first = io.write_toml(cams, tmp_path / "a.toml")
    back = io.read_toml(first)
    _assert_same_cameras(back, cams)
    again = io.read_toml(io.write_toml(back, tmp_path / "b.toml"))
    _assert_same_cameras(again, cams)


def test_toml_in_pose2sim_layout_with_metadata(tmp_path):
    """A hand-written Pose2Sim-style file: 4 distortion terms, a [metadata] table (ignored), metres."""
    text = """
[cam_1]
name = "cam01"
size = [ 1088.0, 1920.0,]
matrix = [ [ 1681.2, 0.0, 533.0,], [ 0.0, 1681.0, 948.1,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.046, 0.139, 0.0006, 0.0007,]
rotation = [ 1.2, -0.4, 2.1,]
translation = [ 0.5, 1.1, 4.2,]
fisheye = false

[cam_2]
name = "cam02"
size = [ 1088.0, 1920.0,]
matrix = [ [ 1690.0, 0.0, 540.0,], [ 0.0, 1690.0, 950.0,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.04, 0.13, 0.0, 0.0,]
rotation = [ 0.1, 0.2, 0.3,]
translation = [ -0.5, 1.0, 3.9,]
fisheye = false

[metadata]
adjusted = false
error = 0.0
"""
    path = tmp_path / "Calib.toml"
    path.write_text(text)
    cams = io.read_calibration(path)
    assert cams.names == ("cam01", "cam02") and cams.units == "m"
    assert cams.distortion.shape == (2, 4)
    import cv2
    np.testing.assert_allclose(cams.R[0], cv2.Rodrigues(np.array([1.2, -0.4, 2.1]))[0], atol=1e-15)
    assert io.read_calibration(path, units="mm").units == "mm"


@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_projection_round_trip_to_1e9(cams, tmp_path, suffix):
    path = io.write_projections(cams, tmp_path / f"P{suffix}")
    back = io.read_calibration(path)
    assert back.names == cams.names and back.units == "mm"
    scale = np.abs(cams.projections).max()
    np.testing.assert_allclose(back.projections, cams.projections, rtol=0, atol=1e-9 * scale)
    again = io.read_calibration(io.write_projections(back, tmp_path / f"Q{suffix}"))
    np.testing.assert_allclose(again.projections, cams.projections, rtol=0, atol=1e-9 * scale)


def test_plain_json_list_of_matrices(cams, tmp_path):
    path = tmp_path / "P.json"
    path.write_text(json.dumps((cams.projections * 3.0).tolist()))
    back = io.read_calibration(path)
    assert back.names == ("cam1", "cam2", "cam3", "cam4")
    np.testing.assert_allclose(back.projections, cams.projections, rtol=0, atol=1e-9 * np.abs(cams.projections).max())


def test_missing_file_names_it(tmp_path):
    for name in ("nope.toml", "nope.qca.txt", "nope.npz", "nope.json"):
        with pytest.raises(st_opt.DataError, match="nope"):
            io.read_calibration(tmp_path / name)
    with pytest.raises(st_opt.DataError, match="unknown calibration format"):
        io.read_calibration(tmp_path / "calib.yaml")


def test_truncated_calibrations_are_data_errors(cams, tmp_path):
    text = QCA.read_text()
    cut = tmp_path / "cut.qca.txt"
    cut.write_text(text[: len(text) // 2])
    with pytest.raises(st_opt.DataError, match="cut.qca.txt: not a valid Qualisys XML calibration"):
        io.read_calibration(cut)
    toml = io.write_toml(cams, tmp_path / "full.toml").read_text()
    for frac in (0.3, 0.5, 0.8):
        part = tmp_path / "cut.toml"
        part.write_text(toml[: int(len(toml) * frac)])
        with pytest.raises(st_opt.DataError, match="cut.toml"):
            io.read_calibration(part)


def test_camera_table_missing_a_key(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[cam_0]\nname = "a"\nsize = [1.0, 2.0]\nmatrix = [[1.0,0.0,0.0],[0.0,1.0,0.0],[0.0,0.0,1.0]]\n')
    with pytest.raises(st_opt.DataError, match=r"c.toml: camera table \[cam_0\] lacks \['distortions', 'rotation', "
                                               r"'translation'\]"):
        io.read_calibration(path)
    path.write_text("[metadata]\nerror = 0.0\n")
    with pytest.raises(st_opt.DataError, match="no camera table"):
        io.read_calibration(path)


def test_toml_without_image_sizes_reads_back_without_them(tmp_path):
    """write_toml writes [0, 0] for an unknown size; reading it back must not make every image empty (which
    would turn every detection into a missing observation)."""
    cams = st_opt.cameras.Cameras.from_projections(st_opt.synthetic.camera_ring(3), units="mm")
    assert cams.image_sizes is None
    back = io.read_toml(io.write_toml(cams, tmp_path / "c.toml"))
    assert back.image_sizes is None
    np.testing.assert_allclose(back.projections, cams.projections, rtol=1e-12, atol=1e-9)
