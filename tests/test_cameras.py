"""Cameras: projection matrices, undistortion (OpenCV), projection, decomposition, subsets."""

from __future__ import annotations

import numpy as np
import pytest

import st_opt
from st_opt.cameras import Cameras
from st_opt.io import read_qca

from conftest import QCA


@pytest.fixture(scope="module")
def cams():
    return read_qca(QCA)


def _points(n=400, seed=0):
    rng = np.random.default_rng(seed)
    return np.array([0.0, 0.0, 1000.0]) + rng.normal(0.0, 600.0, (n, 3))


def test_projections_are_k_r_t(cams):
    """P = K [R | t] exactly, and the camera centre projects to the null vector (P C~ = 0)."""
    P = cams.projections
    for c in range(cams.n_cameras):
        np.testing.assert_allclose(P[c], cams.K[c] @ np.c_[cams.R[c], cams.t[c]], rtol=0, atol=1e-12 * np.abs(P[c]).max())
        h = P[c] @ np.r_[cams.centres[c], 1.0]
        assert np.abs(h).max() < 1e-9 * np.abs(P[c]).max() * np.abs(cams.centres[c]).max()


def test_undistort_inverts_the_lens_model(cams):
    """Distorted projections (cv2.projectPoints), undistorted with cv2.undistortPoints, give the pinhole pixels.

    Tolerance 1e-5 px: undistortPoints inverts the polynomial iteratively; on these lenses (up to ~6 px
    of distortion inside the image) the measured residual is ~3e-6 px at worst.
    """
    X = _points()
    ideal = cams.project(X)
    seen = cams.project(X, distort=True)
    inside = np.all((ideal > 0) & (ideal < cams.image_sizes[:, None, :]), axis=-1)
    assert inside.sum() > 200
    assert np.linalg.norm(seen - ideal, axis=-1)[inside].max() > 1.0      # the lens model does something
    back = cams.undistort(seen)
    assert np.linalg.norm(back - ideal, axis=-1)[inside].max() < 1e-5


def test_undistort_keeps_batch_axes_and_non_finite(cams):
    x = cams.project(_points(30).reshape(5, 6, 3), distort=True)            # (5, C, 6, 2)
    x[2, 1, 3] = np.nan
    out = cams.undistort(x)
    assert out.shape == x.shape
    assert np.isnan(out[2, 1, 3]).all() and np.isfinite(np.delete(out.reshape(-1, 2), 2 * 4 * 6 + 6 + 3, 0)).all()


def test_project_matches_the_core_projection(cams):
    X = _points(20).reshape(4, 5, 3)
    ours = cams.project(X)
    core = st_opt.formulations.objectives.project(np.broadcast_to(cams.projections, (4,) + cams.projections.shape), X)
    np.testing.assert_allclose(ours, core, rtol=1e-12, atol=1e-9)


def test_from_projections_recovers_k_r_t(cams):
    """RQ decomposition of a scaled P gives back K, R, t (1e-9 relative: a 3x3 RQ in double precision)."""
    P = cams.projections * np.array([2.5, -0.3, 7.0, 1e-3])[:, None, None]   # arbitrary scales, one negative
    back = Cameras.from_projections(P, names=cams.names)
    np.testing.assert_allclose(back.K, cams.K, rtol=0, atol=1e-9 * np.abs(cams.K).max())
    np.testing.assert_allclose(back.R, cams.R, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back.t, cams.t, rtol=0, atol=1e-9 * np.abs(cams.t).max())
    assert not back.has_distortion


def test_subset_and_reorder(cams):
    sub = cams.subset(["cam_03", 0])
    assert sub.names == ("cam_03", "cam_01")
    np.testing.assert_array_equal(sub.projections, cams.projections[[2, 0]])
    np.testing.assert_array_equal(sub.distortion, cams.distortion[[2, 0]])
    with pytest.raises(st_opt.ProblemError, match="unknown camera 'nope'"):
        cams.subset(["nope"])
    with pytest.raises(st_opt.ProblemError, match="twice"):
        cams.subset([1, 1])


def test_bad_arguments_name_the_argument():
    with pytest.raises(st_opt.ProblemError, match="K: expected shape"):
        Cameras(["a", "b"], np.eye(3)[None].repeat(3, 0), np.eye(3)[None].repeat(2, 0), np.zeros((2, 3)))
    with pytest.raises(st_opt.ProblemError, match="R: expected rotation"):
        Cameras(["a"], np.eye(3)[None], 2 * np.eye(3)[None], np.zeros((1, 3)))
    with pytest.raises(st_opt.ProblemError, match="unique camera names"):
        Cameras(["a", "a"], np.eye(3)[None].repeat(2, 0), np.eye(3)[None].repeat(2, 0), np.zeros((2, 3)))
