"""Robust solving: 10% of observations replaced by far points or left/right swaps.

Must show: with the robust option, MPJPE stays within 20% of the outlier-free result, while
plain st degrades. Measured on 500 frames at 4 px noise (see the closing note of issue 7):
6 cameras 1.13x and 8 cameras 1.10x the clean MPJPE; plain st 15x worse. With 4 cameras the
robust result is 1.5x (an oracle that knows the outliers reaches 1.16x: with two of four views
gone a joint is often left with two nearly opposite views), so the checks use 6 and 8 cameras.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt import metrics
from st_opt.robust import consensus_inliers


@pytest.mark.parametrize("cameras,layout", [(6, "round"), (8, "half")])
def test_robust_stays_within_20_percent_of_clean(cameras, layout):
    scene = st_opt.synthetic.scene(cameras, layout, 4.0, 300, seed=11)
    x, outlier = st_opt.synthetic.add_outliers(scene.keypoints, scene.skeleton, 0.10, np.random.default_rng(5))
    assert 0.09 < outlier.mean() < 0.11
    problem = st_opt.Problem(scene.skeleton, scene.projections, x, bone_lengths=scene.bone_lengths)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        clean = metrics.mpjpe(st_opt.solve(scene.problem(), "st").joints, scene.joints)
        plain = metrics.mpjpe(st_opt.solve(problem, "st").joints, scene.joints)
        res = st_opt.solve(problem, "st", robust=True)
    robust = metrics.mpjpe(res.joints, scene.joints)
    assert robust <= 1.2 * clean, (robust, clean)
    assert plain >= 3.0 * clean
    kept = res.extras["inliers"]
    assert kept.shape == outlier.shape
    assert (outlier & kept).sum() <= 0.1 * outlier.sum()           # most outliers rejected
    assert (~outlier & ~kept).sum() <= 0.01 * (~outlier).sum()     # few good observations lost
    assert np.array_equal(res.extras["rejected"], (~kept).sum(axis=(1, 2)))


def test_robust_on_clean_data_changes_nothing():
    scene = st_opt.synthetic.scene(4, "round", 4.0, 50, seed=2)
    plain = st_opt.solve(scene.problem(), "st")
    res = st_opt.solve(scene.problem(), "st", robust=True)
    assert res.extras["inliers"].all()
    assert np.array_equal(plain.joints, res.joints)


def test_consensus_rejects_a_bystander_view():
    """One view sees somebody else entirely: every joint's consensus rejects that view."""
    scene = st_opt.synthetic.scene(4, "half", 2.0, 20, seed=4)
    x = scene.keypoints.copy()
    x[:, 2] = x[:, 2] + np.array([300.0, 40.0])                    # camera 2 shows a shifted person
    problem = st_opt.Problem(scene.skeleton, scene.projections, x, bone_lengths=scene.bone_lengths)
    keep = consensus_inliers(problem, 20.0)
    assert not keep[:, 2].any() and keep[:, [0, 1, 3]].all()
    res = st_opt.solve(problem, "newton", robust=True)
    assert metrics.mpjpe(res.joints, scene.joints) < 10.0


def test_robust_options_are_validated(noisy_scene):
    with pytest.raises(st_opt.ProblemError, match="robust: expected a positive pixel threshold"):
        st_opt.solve(noisy_scene.problem(), "st", robust=-3)
