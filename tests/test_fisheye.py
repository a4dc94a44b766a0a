"""Fisheye cameras (OpenCV's fisheye model, aniposelib's ``fisheye = true``): projection, undistortion, TOML."""

from __future__ import annotations

import numpy as np
import pytest

import st_opt
from st_opt import io
from st_opt.cameras import Cameras
from st_opt.exceptions import DataError, ProblemError

K = np.array([[620.0, 0.0, 640.0], [0.0, 615.0, 480.0], [0.0, 0.0, 1.0]])
#: k1..k4 of two fisheye lenses: a mild one and a strong one (theta_d passes pi/2 near 75 degrees).
MILD = [-0.021, 0.004, -0.0012, 0.0002]
STRONG = [0.3, 0.1, -0.05, 0.01]


def _rig(distortion=(MILD, STRONG), fisheye=(True, True)) -> Cameras:
    """Two cameras 2.5 m from the origin, one rotated; calibration units mm."""
    return Cameras.from_rotation_vectors(["left", "right"], np.stack([K, K]), [[0.1, -0.3, 0.05], [0.0, 0.4, 0.0]],
                                         [[50.0, -20.0, 2500.0], [0.0, 10.0, 2600.0]], distortion=list(distortion),
                                         fisheye=list(fisheye), image_sizes=[[1280, 960], [1280, 960]], units="mm")


def _rays(cameras, c, n, max_angle_deg, seed=0):
    """World points whose rays into camera c make at most ``max_angle_deg`` with its optical axis."""
    rng = np.random.default_rng(seed)
    theta = np.radians(max_angle_deg) * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    depth = rng.uniform(500.0, 5000.0, n)
    local = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1) * depth[:, None]
    return (local - cameras.t[c]) @ cameras.R[c]          # camera frame -> world: R^T (x - t)


def _fisheye_pixels(cameras, c, X):
    """The fisheye model written out (OpenCV's documented equations), an independent truth for cv2.fisheye."""
    k1, k2, k3, k4 = cameras.distortion[c, :4]
    Y = X @ cameras.R[c].T + cameras.t[c]
    a, b = Y[:, 0] / Y[:, 2], Y[:, 1] / Y[:, 2]
    r = np.hypot(a, b)
    theta = np.arctan(r)
    theta_d = theta * (1 + k1 * theta ** 2 + k2 * theta ** 4 + k3 * theta ** 6 + k4 * theta ** 8)
    scale = np.where(r > 0, theta_d / np.where(r > 0, r, 1), 1.0)
    Kc = cameras.K[c]
    return np.stack([Kc[0, 0] * a * scale + Kc[0, 2], Kc[1, 1] * b * scale + Kc[1, 2]], 1)


def test_fisheye_projection_follows_the_model_equations():
    """Cameras.project(distort=True) on a fisheye camera is the fisheye model (1e-9 px: two float evaluations)."""
    cams = _rig()
    for c in range(2):
        X = _rays(cams, c, 500, 70.0, seed=c)
        got = cams.project(X, distort=True)[c]
        np.testing.assert_allclose(got, _fisheye_pixels(cams, c, X), rtol=0, atol=1e-9)


@pytest.mark.parametrize("c, max_angle", [(0, 80.0), (1, 60.0)])
def test_round_trip_through_the_fisheye_model_within_1e_6_px(c, max_angle):
    """Synthetic points, projected through the fisheye lens and undistorted, land on their pinhole pixels.

    The truth is the pinhole projection K [R | t] X (Cameras.project without distortion), computed
    without OpenCV. Tolerance 1e-6 px, the issue's requirement; cv2.fisheye.undistortPoints runs
    Newton's method on theta to 1e-14 here, and the measured residual is about 1e-11 px. The strong
    lens is taken to 60 degrees, inside its invertible range (theta_d < pi/2).
    """
    cams = _rig()
    X = _rays(cams, c, 2000, max_angle, seed=10 + c)
    seen = cams.project(X, distort=True)
    ideal = cams.project(X)
    assert np.linalg.norm(seen - ideal, axis=-1)[c].max() > 100.0       # the lens does bend these points
    back = cams.undistort(seen)
    assert np.isfinite(back[c]).all()
    assert np.linalg.norm(back[c] - ideal[c], axis=-1).max() < 1e-6


def test_pixels_the_model_cannot_invert_come_back_nan_not_wrong():
    """Beyond theta_d = pi/2 OpenCV's fisheye inversion clips the angle and returns a wrong point: st_opt
    returns NaN there (a missing observation) and the exact point everywhere else."""
    cams = _rig()
    X = _rays(cams, 1, 3000, 89.0, seed=4)                 # the strong lens passes pi/2 near 75 degrees
    seen = cams.project(X, distort=True)
    ideal = cams.project(X)
    back = cams.undistort(seen)[1]
    lost = ~np.isfinite(back).all(axis=-1)
    assert 100 < lost.sum() < 2900
    assert np.linalg.norm(back[~lost] - ideal[1, ~lost], axis=-1).max() < 1e-6
    import cv2                                             # what OpenCV alone would have returned there
    raw = cv2.fisheye.undistortPoints(seen[1, lost].reshape(-1, 1, 2), cams.K[1], cams.distortion[1, :4], P=cams.K[1])
    assert np.linalg.norm(raw.reshape(-1, 2) - ideal[1, lost], axis=-1).max() > 10.0


def test_points_behind_a_fisheye_camera_project_to_nan():
    cams = _rig()
    behind = (np.array([[0.0, 0.0, -100.0], [300.0, 0.0, -10.0]]) - cams.t[0]) @ cams.R[0]
    assert np.isnan(cams.project(behind, distort=True)[0]).all()


def test_a_zero_coefficient_fisheye_still_distorts():
    """The fisheye model with k = 0 is the equidistant projection, not the pinhole: it must not be skipped."""
    cams = _rig(distortion=([0, 0, 0, 0], [0, 0, 0, 0]))
    assert cams.has_distortion
    X = _rays(cams, 0, 50, 60.0)
    seen = cams.project(X, distort=True)
    assert np.linalg.norm(seen[0] - cams.project(X)[0], axis=-1).max() > 50.0
    np.testing.assert_allclose(cams.undistort(seen)[0], cams.project(X)[0], rtol=0, atol=1e-6)


def test_mixed_rig_and_camera_operations_keep_the_model():
    cams = _rig(distortion=([-0.2, 0.05, 0.001, 0.0, 0.01], MILD + [0.0]), fisheye=(False, True))
    assert cams.fisheye.tolist() == [False, True]
    assert cams.subset(["right"]).fisheye.tolist() == [True]
    assert cams.scaled(1e-3, "m").fisheye.tolist() == [False, True]
    assert cams != _rig(distortion=([-0.2, 0.05, 0.001, 0.0, 0.01], MILD + [0.0]), fisheye=(False, False))
    assert "fisheye ['right']" in repr(cams)
    X = _rays(cams, 1, 300, 70.0)
    np.testing.assert_allclose(cams.undistort(cams.project(X, distort=True))[1], cams.project(X)[1], rtol=0,
                               atol=1e-6)


def test_fisheye_arguments_are_checked():
    with pytest.raises(ProblemError, match="fisheye: expected 2 booleans"):
        _rig(fisheye=(True,))
    with pytest.raises(ProblemError, match="k1..k4 followed by zeros"):
        _rig(distortion=(MILD + [0.1], MILD + [0.0]))
    skewed = np.stack([K, K])
    skewed[0, 0, 1] = 0.5
    with pytest.raises(ProblemError, match="no skew"):
        Cameras(["a", "b"], skewed, np.stack([np.eye(3)] * 2), [[0, 0, 1000.0]] * 2, [MILD, MILD], fisheye=True)


ANIPOSE_FISHEYE = """
[cam_0]
name = "A"
size = [ 1280, 960,]
matrix = [ [ 620.0, 0.0, 640.0,], [ 0.0, 615.0, 480.0,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.021, 0.004, -0.0012, 0.0002,]
rotation = [ 0.1, -0.3, 0.05,]
translation = [ 50.0, -20.0, 2500.0,]
fisheye = true

[cam_1]
name = "B"
size = [ 1280, 960,]
matrix = [ [ 610.0, 0.0, 630.0,], [ 0.0, 612.0, 470.0,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.08, 0.02, 0.001, -0.0005, 0.0,]
rotation = [ 0.0, 0.4, 0.0,]
translation = [ 0.0, 10.0, 2600.0,]

[metadata]
adjusted = false
error = 0.0
"""


def test_toml_fisheye_cameras_read_and_write_back(tmp_path):
    """An aniposelib TOML with a fisheye camera beside a pinhole one; write_toml writes it back the same way."""
    path = tmp_path / "calibration.toml"
    path.write_text(ANIPOSE_FISHEYE)
    cams = io.read_calibration(path, units="mm")
    assert cams.fisheye.tolist() == [True, False]
    np.testing.assert_array_equal(cams.distortion[0], MILD + [0.0])
    again = io.read_toml(io.write_toml(cams, tmp_path / "again.toml"))
    assert again.fisheye.tolist() == [True, False]
    np.testing.assert_array_equal(again.distortion, cams.distortion)
    np.testing.assert_allclose(again.R, cams.R, rtol=0, atol=1e-15)
    import tomllib
    written = tomllib.loads((tmp_path / "again.toml").read_text())
    assert written["cam_0"]["fisheye"] is True and len(written["cam_0"]["distortions"]) == 4
    assert written["cam_1"]["fisheye"] is False


@pytest.mark.parametrize("edit, message", [
    (("distortions = [ -0.021, 0.004, -0.0012, 0.0002,]", "distortions = [ -0.021, 0.004, -0.0012, 0.0002, 0.0,]"),
     "fisheye camera: 'distortions' should hold its 4 coefficients"),
    (("fisheye = true", 'fisheye = "yes"'), "'fisheye' should be true or false"),
])
def test_toml_bad_fisheye_tables_are_refused(tmp_path, edit, message):
    path = tmp_path / "calibration.toml"
    path.write_text(ANIPOSE_FISHEYE.replace(*edit))
    with pytest.raises(DataError, match=message):
        io.read_calibration(path)


def test_a_fisheye_recording_triangulates_exactly(tmp_path):
    """End to end: a TOML fisheye rig and noise-free detections of the fisheye lenses, read by load_recording,
    give back the true joints with dlt (1e-6 mm: undistortion to ~1e-11 px, then an exact linear solve)."""
    skel = st_opt.skeletons.get("h36m")
    joints = st_opt.synthetic.base_poses()[:5]                               # (5, 17, 3), mm, around the origin
    angles = np.radians([0.0, 90.0, 180.0, 270.0])
    rvecs = np.stack([np.zeros_like(angles), angles, np.zeros_like(angles)], 1)
    cams = Cameras.from_rotation_vectors([f"cam{i}" for i in range(4)], np.stack([K] * 4), rvecs,
                                         [[0.0, 0.0, 2200.0]] * 4, distortion=[MILD, STRONG, MILD, MILD],
                                         fisheye=True, image_sizes=[[1280, 960]] * 4, units="mm")
    calibration = io.write_toml(cams, tmp_path / "calibration.toml")
    detected = cams.project(joints, distort=True)                          # (5, 4, 17, 2), what the lens shows
    assert np.isfinite(detected).all()
    kp = io.Keypoints(keypoints=detected, confidences=np.ones(detected.shape[:-1]),
                      camera_names=cams.names, frames=np.arange(5), n_people=np.ones((5, 4), int),
                      subject=np.zeros((5, 4), int))
    rec = io.load_recording(calibration, io.write_keypoints_npz(kp, tmp_path / "kp.npz"), skel)
    assert rec.cameras.fisheye.all()
    result = st_opt.solve(rec.problem(), "dlt")
    assert np.abs(result.joints - joints).max() < 1e-6
