"""Metrics on hand-made cases with known answers, and the virtual camera rig."""

from __future__ import annotations

import numpy as np
import pytest

import st_opt
from st_opt import metrics, synthetic


@pytest.fixture()
def chain():
    return st_opt.Skeleton([-1, 0, 1], names=["r", "a", "b"])


def test_mpjpe_absolute_and_relative(chain):
    truth = np.zeros((2, 3, 3))
    est = truth.copy()
    est[:, :, 0] += 3.0                   # a pure shift of 3
    est[1, 2, 1] += 4.0                   # one joint also off by 4 in y -> distance 5
    assert metrics.mpjpe(est, truth) == pytest.approx((3 * 3 + 3 + 3 + 5) / 6)
    assert metrics.mpjpe_relative(est, truth, root=0) == pytest.approx(4.0 / 6)
    assert np.allclose(metrics.per_frame_mpjpe(est, truth), [3.0, 11.0 / 3])


def test_bone_metrics(chain):
    lengths = np.array([1.0, 2.0])
    frames = np.zeros((2, 3, 3))
    frames[0, 1, 0], frames[0, 2, 0] = 1.0, 3.0           # lengths 1, 2 (exact)
    frames[1, 1, 0], frames[1, 2, 0] = 1.3, 3.9           # lengths 1.3, 2.6
    assert metrics.mpble(chain, frames, lengths) == pytest.approx((0 + 0 + 0.3 + 0.6) / 4)
    var = np.array([np.var([1.0, 1.3]), np.var([2.0, 2.6])])
    assert metrics.mbls(chain, frames) == pytest.approx(np.sqrt(var.mean()))
    assert metrics.pib(chain, frames, lengths) == pytest.approx(50.0)       # 1.3 and 1.3x are out
    assert metrics.pib(chain, frames, lengths, high=1.31) == pytest.approx(100.0)


def test_metric_shapes_are_checked(chain):
    with pytest.raises(st_opt.ProblemError, match="truth"):
        metrics.mpjpe(np.zeros((2, 3, 3)), np.zeros((2, 4, 3)))


@pytest.mark.parametrize("layout,span", [("round", 2 * np.pi), ("half", np.pi)])
def test_camera_ring(layout, span):
    P = synthetic.camera_ring(6, layout)
    assert P.shape == (6, 3, 3 + 1)
    for k in range(6):
        centre = -np.linalg.solve(P[k, :, :3], P[k, :, 3])          # c = -M^-1 p4
        assert np.linalg.norm(centre) == pytest.approx(2000.0)
        assert abs(centre[1]) < 1e-9                         # on the horizontal circle
        # the origin projects to the principal point: every camera looks at it
        h = P[k] @ np.array([0, 0, 0, 1.0])
        assert np.allclose(h[:2] / h[2], [500.0, 500.0])
        angle = np.arctan2(centre[0], -centre[2]) % (2 * np.pi)
        assert angle == pytest.approx((k * span / 6) % (2 * np.pi), abs=1e-12)


def test_base_poses_are_real_and_rigid():
    X = synthetic.base_poses()
    skel = st_opt.skeletons.get("h36m")
    assert X.shape == (125, 17, 3)
    assert np.allclose(X[:, skel.root], 0.0)
    L = skel.bone_lengths(X)
    assert np.allclose(L, synthetic.subject_bone_lengths(), rtol=1e-12)
    assert 1500 < (X[:, :, 1].max(axis=1) - X[:, :, 1].min(axis=1)).mean() < 1900   # a standing adult, mm
    assert X[0, skel.names.index("Head"), 1] < X[0, skel.names.index("RAnkle"), 1]     # y points down


def test_scene_is_seeded_and_consistent():
    a = synthetic.scene(3, "half", 4.0, 10, seed=9)
    b = synthetic.scene(3, "half", 4.0, 10, seed=9)
    assert np.array_equal(a.keypoints, b.keypoints)
    clean = synthetic.project(a.projections, a.joints)
    resid = a.keypoints - clean
    assert 2.0 < resid.std() < 6.0
    assert np.allclose(a.bone_lengths, a.skeleton.bone_lengths(a.joints))


def test_not_worse_than_counts_an_answer_where_the_reference_has_none():
    from st_opt.metrics import not_worse_than
    error = np.array([1.0, 2.0, 3.0, np.nan, np.nan])
    reference = np.array([1.0, 1.5, np.nan, 4.0, np.nan])
    assert not_worse_than(error, reference).tolist() == [True, False, True, False, False]
    # an answer flagged unusable (a diverged frame, say) is not better than no answer
    usable = np.array([True, True, False, True, True])
    assert not_worse_than(error, reference, usable).tolist() == [True, False, False, False, False]
