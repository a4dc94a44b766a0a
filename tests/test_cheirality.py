"""A joint that lies behind a camera observing it is flagged, and its frame is re-solved without that view
(the data contradict the calibration there); a subject behind every camera is not a solution at all."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt.diagnostics import behind_cameras

K = st_opt.synthetic.PAPER_K


def _scene_behind_camera_0(n_frames=4):
    """Noise-free data of a subject moved 1.5 m behind camera 0 of a ring of 4 (in front of the other three)."""
    P = st_opt.synthetic.camera_ring(4, "round")
    rng = np.random.default_rng(0)
    truth = st_opt.synthetic.sample_poses(n_frames, rng) + np.array([0.0, 0.0, -3500.0])   # camera 0 is at z = -2000
    skel = st_opt.skeletons.get("h36m")
    return skel, P, truth, st_opt.synthetic.project(P, truth)


@pytest.mark.parametrize("method", ["dlt", "st", "newton", "ipopt"])
def test_a_view_that_sees_the_joint_from_behind_is_dropped_and_the_frame_re_solved(method):
    skel, P, truth, x = _scene_behind_camera_0()
    problem = st_opt.Problem(skel, P, x, bone_lengths=skel.bone_lengths(truth))
    assert behind_cameras(problem, truth)[:, 0].all() and not behind_cameras(problem, truth)[:, 1:].any()
    with pytest.warns(RuntimeWarning, match="behind a camera") as record:
        res = st_opt.solve(problem, method)
    assert all(w.filename == __file__ for w in record)
    assert res.extras["dropped_views"][:, 0].all() and not res.extras["dropped_views"][:, 1:].any()
    assert np.all(np.asarray(res.joint_status) == "behind_camera")
    assert res.success and all(s in (st_opt.Status.SOLVED, st_opt.Status.OPTIMAL) for s in res.status)
    # the other three views determine the noise-free truth exactly
    assert np.abs(res.joints - truth).max() <= 1e-6
    assert not behind_cameras(problem.drop_observations(res.extras["dropped_views"]), res.joints).any()


def test_frames_in_front_of_every_camera_are_untouched():
    scene = st_opt.synthetic.scene(4, "round", 3.0, 5, seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = st_opt.solve(scene.problem(), "st")
    assert not res.extras["dropped_views"].any() and res.success
    assert not np.any(np.asarray(res.joint_status) == "behind_camera")


def test_a_subject_behind_every_camera_is_not_solved():
    """Two cameras side by side looking along +z, the subject behind both: no view can be kept."""
    R = np.eye(3)
    P = np.stack([K @ np.hstack([R, np.array([[dx], [0.0], [2000.0]])]) for dx in (-300.0, 300.0)])
    skel = st_opt.skeletons.get("h36m")
    truth = st_opt.synthetic.sample_poses(3, np.random.default_rng(1)) + np.array([0.0, 0.0, -4000.0])
    x = st_opt.synthetic.project(P, truth)
    problem = st_opt.Problem(skel, P, x, bone_lengths=skel.bone_lengths(truth))
    for method in ("dlt", "st", "newton"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = st_opt.solve(problem, method)
        assert not res.success, method
        assert not any(s in (st_opt.Status.SOLVED, st_opt.Status.OPTIMAL) for s in res.status), method
        assert res.extras["dropped_views"].all()
        assert np.all(np.isnan(res.joints)), method
