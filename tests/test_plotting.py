"""Plots: each figure is drawn on the Agg canvas and saved as a real PNG; bad input is refused."""

from __future__ import annotations

import numpy as np
import pytest

import st_opt
from st_opt import plotting
from st_opt.experiments.virtual import evaluate_setting

PNG = b"\x89PNG\r\n\x1a\n"
SKEL = st_opt.skeletons.get("h36m")


@pytest.fixture(scope="module")
def scene():
    return st_opt.synthetic.scene(n_cameras=3, layout="round", sigma=4.0, n_frames=12, seed=1)


def _png(path):
    data = path.read_bytes()
    assert data.startswith(PNG) and len(data) > 5_000
    return data


def test_skeleton_and_bone_length_figures(tmp_path, scene):
    problem = scene.problem()
    runs = {m: st_opt.solve(problem, m).joints for m in ("dlt", "st")}
    fig = plotting.skeleton_3d(SKEL, {m: X[0] for m, X in runs.items()}, units="mm", path=tmp_path / "a.png")
    _png(tmp_path / "a.png")
    assert len(fig.axes[0].get_legend().get_texts()) == 2
    plotting.bone_lengths_over_time(SKEL, runs, reference=scene.bone_lengths[0], bones=["RKnee", "LElbow"],
                                    units="mm", path=tmp_path / "b.svg")
    assert (tmp_path / "b.svg").read_text().lstrip().startswith("<?xml")
    with pytest.raises(st_opt.ProblemError, match="solutions"):
        plotting.skeleton_3d(SKEL, {"bad": np.zeros((3, 3))})


def test_reprojection_overlay(tmp_path, scene):
    X = st_opt.solve(scene.problem(), "st").joints[0]
    plotting.reprojection_overlay(SKEL, scene.projections, scene.keypoints[0], np.ones(scene.keypoints.shape[1:3]),
                                  {"st": X}, camera=1, image_size=(1000, 1000), path=tmp_path / "r.png")
    _png(tmp_path / "r.png")


def test_virtual_study_curves(tmp_path):
    rows = [r for sigma in (2.0, 8.0) for r in evaluate_setting("round", 4, sigma, n_frames=20, methods=("dlt", "st"))]
    fig = plotting.virtual_study_curves(rows, x="sigma", y="mpjpe_abs", path=tmp_path / "v.png")
    _png(tmp_path / "v.png")
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["dlt", "st3"]
    with pytest.raises(st_opt.ProblemError, match="no column 'nope'"):
        plotting.virtual_study_curves(rows, y="nope")
