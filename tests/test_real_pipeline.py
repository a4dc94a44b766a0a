"""What an anipose or Pose2Sim user needs (issue 16): lengths from the sequence, robust losses and camera
exclusion from the CLI, a Butterworth post-filter.

Independent truths: noise-free scenes (the true lengths and joints), a solve with the known outliers
removed by hand, the filter's frequency response, and the bundled real recording for the figures the
issue asks for.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import st_opt
from st_opt.cli import main
from st_opt.constraints import SharedLengths
from st_opt.drivers.lengths import length_frames, solve_with_sequence_lengths
from st_opt.exceptions import ProblemError
from st_opt.filters import butterworth
from st_opt.formulations.objectives import pixel_residuals
from st_opt.objectives import Reprojection
from st_opt.robust import exclusion_mask

from conftest import BALANCING, QCA


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kwargs)


# -- lengths from the sequence ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def exact_scene():
    """Noise-free: the lengths and the joints are the truth. 30 frames of one subject (no mirroring)."""
    sc = st_opt.synthetic.smooth_scene(n_cameras=3, sigma=0.0, n_frames=30, seed=1)
    return sc, st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints)


def test_one_pass_is_the_sequence_solve(exact_scene):
    sc, problem = exact_scene
    res = _quiet(solve_with_sequence_lengths, problem, "ipopt")
    direct = _quiet(st_opt.solve, st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints,
                                                 constraints=[SharedLengths()]), "ipopt")
    assert not res.extras["two_pass"] and res.extras["length_frames"].tolist() == list(range(30))
    assert np.array_equal(res.joints, direct.joints)
    # noise-free: the truth is the optimum; IPOPT to 1e-11 relative gives it to 1e-6 mm
    assert np.abs(res.extras["shared_lengths"] - sc.bone_lengths[0]).max() < 1e-6
    assert np.abs(res.joints - sc.joints).max() < 1e-6


@pytest.mark.parametrize("method", ["st", "ipopt"])
def test_two_passes_on_a_subsample(exact_scene, method):
    sc, problem = exact_scene
    res = _quiet(solve_with_sequence_lengths, problem, method, max_frames=8)
    assert res.extras["two_pass"] and len(res.extras["length_frames"]) == 8
    assert np.abs(res.extras["shared_lengths"] - sc.bone_lengths[0]).max() < 1e-6
    # pass 2 with the exact lengths: st (SCA, 3 steps) and ipopt reach the noise-free truth
    assert np.abs(res.joints - sc.joints).max() < (1e-3 if method == "st" else 1e-6)
    assert res.solver == method


def test_length_frames_prefers_complete_frames_spread_evenly(exact_scene):
    sc, _ = exact_scene
    w = np.ones(sc.keypoints.shape[:3])
    w[0:10, 1:, 3] = 0.0                                  # frames 0-9: a joint seen once
    p = st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints, w)
    frames = length_frames(p, 5)
    assert frames.tolist() == [10, 15, 20, 24, 29]      # rounded evenly spaced
    assert length_frames(p, 50).tolist() == list(range(30))


def test_sequence_lengths_refuses_fixed_lengths_and_bad_sizes(exact_scene):
    sc, problem = exact_scene
    with pytest.raises(ProblemError, match="without fixed bone_lengths"):
        solve_with_sequence_lengths(sc.problem(), "ipopt")
    with pytest.raises(ProblemError, match="max_frames"):
        solve_with_sequence_lengths(problem, "ipopt", max_frames=1)


def test_shared_lengths_are_their_absolute_values():
    assert SharedLengths.lengths([-3.0, 2.0]).tolist() == [3.0, 2.0]


# -- camera exclusion ------------------------------------------------------------------------------

def test_exclusion_mask_drops_the_worst_view_above_the_threshold_and_keeps_the_best():
    sc = st_opt.synthetic.scene(4, "round", 0.0, 2, seed=3)
    p = sc.problem()
    x = np.array(sc.keypoints)
    x[0, 1, 5] += [30.0, 0.0]                               # 30 px off in view 1
    x[0, 2, 5] += [0.0, 50.0]                               # 50 px off in view 2
    bad = st_opt.Problem(sc.skeleton, sc.projections, x, bone_lengths=sc.bone_lengths)
    worst = exclusion_mask(bad, sc.joints, 20.0)
    assert np.argwhere(worst).tolist() == [[0, 2, 5]]      # one view per joint and round: the worst
    both = exclusion_mask(bad, sc.joints, 20.0, worst_only=False)
    assert np.argwhere(both).tolist() == [[0, 1, 5], [0, 2, 5]]
    assert not exclusion_mask(bad, sc.joints, 60.0).any()
    x = np.array(x)                                         # (a Problem keeps its arrays read-only)
    x[1, :, 7] += 100.0                                     # every view off: the best one is kept
    off = st_opt.Problem(sc.skeleton, sc.projections, x, bone_lengths=sc.bone_lengths)
    kept = ~exclusion_mask(off, sc.joints, 20.0, worst_only=False)[1, :, 7]
    assert kept.sum() == 1
    assert not exclusion_mask(p, np.full_like(sc.joints, np.nan), 1.0).any()
    with pytest.raises(ProblemError, match="exclude_views"):
        exclusion_mask(p, sc.joints, 0.0)


@pytest.mark.parametrize("coupled", [False, True])
def test_exclusion_removes_the_outlier_views_and_resolves(coupled):
    """Gross errors (60-120 px) in known views; with a robust first solve (Huber) they stay above 15 px and
    are excluded, one per joint and round, and the result is the solve of the problem with exactly those
    views dropped (computed independently). 2 px noise keeps every good view well below 15 px."""
    sc = st_opt.synthetic.scene(5, "round", 2.0, 6, seed=8)
    rng = np.random.default_rng(0)
    x = np.array(sc.keypoints)
    truth = np.zeros(x.shape[:3], dtype=bool)
    for f in range(6):
        for j in rng.choice(17, size=3, replace=False):
            c = rng.integers(5)
            x[f, c, j] += rng.choice([-1, 1], size=2) * rng.uniform(60, 120, size=2)
            truth[f, c, j] = True
    lengths = None if coupled else sc.bone_lengths
    cons = [SharedLengths()] if coupled else []
    problem = st_opt.Problem(sc.skeleton, sc.projections, x, bone_lengths=lengths, constraints=cons,
                             objective=Reprojection("huber", 5.0))
    with pytest.warns(RuntimeWarning, match="stayed above 15 px"):
        res = st_opt.solve(problem, "ipopt", exclude_views=15.0)
    assert np.array_equal(res.extras["excluded_views"], truth)
    clean = _quiet(st_opt.solve, problem.drop_observations(truth), "ipopt")
    assert res.success and np.abs(res.joints - clean.joints).max() < 1e-6
    if coupled:
        assert np.allclose(np.abs(res.extras["shared_lengths"]), np.abs(clean.extras["shared_lengths"]), atol=1e-6)


def test_exclusion_of_a_single_frame_problem():
    sc = st_opt.synthetic.scene(4, "round", 1.0, 1, seed=2)
    x = np.array(sc.keypoints[0])
    x[3, 4] += 80.0
    p = st_opt.Problem(sc.skeleton, sc.projections, x, bone_lengths=sc.bone_lengths[0],
                       objective=Reprojection("huber", 5.0))
    res = _quiet(st_opt.solve, p, "ipopt", exclude_views=15.0)
    assert res.joints.shape == (17, 3) and res.extras["excluded_views"].shape == (4, 17)
    assert np.argwhere(res.extras["excluded_views"]).tolist() == [[3, 4]]


# -- Butterworth -----------------------------------------------------------------------------------

def test_butterworth_passes_slow_motion_and_removes_fast_noise():
    """60 frames/s, cut-off 6 Hz, 4th order zero phase: a 1 Hz motion keeps its amplitude to 1% (the
    squared response there is 1 - 1e-6) and a 20 Hz oscillation loses at least 99% of it (response
    (6/20)^8 ~ 7e-5), away from the ends."""
    t = np.arange(600) / 60.0
    slow, fast = np.sin(2 * np.pi * 1.0 * t), np.sin(2 * np.pi * 20.0 * t)
    X = np.zeros((600, 2, 3))
    X[:, 0, 0], X[:, 1, 1] = slow + fast, slow
    Y = butterworth(X, 6.0, 60.0)
    mid = slice(60, 540)
    assert np.abs(Y[mid, 0, 0] - slow[mid]).max() < 0.01
    assert np.abs(Y[mid, 1, 1] - slow[mid]).max() < 0.01
    assert np.abs(Y[:, :, 2]).max() == 0.0


def test_butterworth_keeps_gaps_and_short_runs():
    X = np.cumsum(np.random.default_rng(0).normal(size=(80, 1, 3)), axis=0)
    X[30:35] = np.nan
    X[70, 0, 0] = np.nan                                # a run of 9 frames (71-79): too short, unchanged
    Y = butterworth(X, 5.0, 50.0)
    assert np.isnan(Y[30:35]).all() and np.isnan(Y[70, 0, 0]) and np.isfinite(Y[:30]).all()
    assert np.array_equal(Y[71:, 0, 0], X[71:, 0, 0])
    assert not np.allclose(Y[:30], X[:30])
    for bad in (dict(cutoff=30.0), dict(cutoff=0.0), dict(rate=-1.0), dict(order=0)):
        with pytest.raises(ProblemError):
            butterworth(X, **{"cutoff": 5.0, "rate": 50.0, **bad})


# -- the command line on the bundled real recording -------------------------------------------------

def _triangulate(out, *extra):
    return main(["triangulate", "--calibration", str(QCA), "--keypoints", str(BALANCING), "--skeleton", "body25b",
                 "--output", str(out), *map(str, extra)])


def _median_confident(joints):
    rec = st_opt.io.load_recording(QCA, BALANCING, "body25b")
    P = np.broadcast_to(rec.cameras.projections, (rec.n_frames,) + rec.cameras.projections.shape)
    d = pixel_residuals(P, rec.keypoints, joints)
    return float(np.median(d[rec.confidences > 0.3]))


def test_cli_lengths_from_the_sequence_with_huber(tmp_path, capsys):
    """The must-show run: --lengths sequence --loss huber on the 100 real frames. MBLS at most 0.5 mm (the
    lengths are exact: measured 1e-13 mm), the median re-projection error over the detections with
    confidence > 0.3 at most 12.5 px (measured 10.65 px), the lengths written next to the output in mm."""
    out = tmp_path / "seq.npz"
    assert _triangulate(out, "--lengths", "sequence", "--loss", "huber") == 0
    text = capsys.readouterr().out
    data = np.load(out)
    skel = st_opt.skeletons.get("body25b")
    assert str(data["method"]) == "ipopt"
    assert st_opt.metrics.mbls(skel, data["joints"]) <= 0.5
    assert _median_confident(data["joints"]) <= 12.5
    saved = json.loads((tmp_path / "seq.bone_lengths.json").read_text())
    assert saved["units"] == "mm" and saved["source"]["frames"] == 100
    assert np.allclose([saved["bones"][n] for n in skel.bone_names], data["bone_lengths"])
    assert np.allclose(skel.bone_lengths(data["joints"]), data["bone_lengths"], atol=1e-6)
    assert "estimated from the sequence" in text and "confidence > 0.3" in text


def test_cli_two_passes_with_st_and_exclusion(tmp_path, capsys):
    out = tmp_path / "two.npz"
    assert _triangulate(out, "--lengths", "sequence", "--method", "st", "--length-frames", "20") == 0
    text = capsys.readouterr().out
    assert "on 20 frames spread over the recording" in text
    data = np.load(out)
    assert str(data["method"]) == "st"
    saved = json.loads((tmp_path / "two.bone_lengths.json").read_text())
    assert saved["source"]["frames"] == 20 and saved["source"]["method"] == "ipopt"
    out = tmp_path / "ex.npz"
    code = _triangulate(out, "--lengths", "sequence", "--loss", "huber", "--exclude-views", "20")
    assert code in (0, 3)
    text = capsys.readouterr().out
    excluded = np.load(out)["excluded_views"]
    assert excluded.shape == (100, 4, 22) and excluded.any()
    assert f"views excluded (re-projection error above 20 px after the first solve): {int(excluded.sum())} of" in text


def test_cli_butterworth_writes_the_filtered_joints(tmp_path, capsys):
    raw, filtered = tmp_path / "raw.npz", tmp_path / "bw.npz"
    lengths = tmp_path / "lengths.json"
    st_opt.bone_lengths.NamedBoneLengths.from_array(st_opt.skeletons.get("body25b"), np.full(21, 200.0), "mm").save(
        lengths)
    assert _quiet(_triangulate, raw, "--bone-lengths", lengths, "--method", "newton") in (0, 3)
    assert _quiet(_triangulate, filtered, "--bone-lengths", lengths, "--method", "newton", "--butterworth", 6,
                  "--rate", 60) in (0, 3)
    text = capsys.readouterr().out
    assert "Butterworth low-pass: 4th order, zero phase, cut-off 6 Hz at 60 frames/s" in text
    assert np.allclose(np.load(filtered)["joints"], butterworth(np.load(raw)["joints"], 6.0, 60.0), atol=1e-9)


@pytest.mark.parametrize("extra, message", [
    (("--loss", "huber", "--method", "st"), "--loss: method 'st' minimises the algebraic error"),
    (("--f-scale", "3"), "--f-scale: sets the scale of a robust loss"),
    (("--length-frames", "30"), "--length-frames: sets the frames"),
    (("--butterworth", "31"), "--butterworth: expected a cut-off below half the frame rate"),
    (("--exclude-views", "-2"), "--exclude-views: expected a positive number"),
    (("--lengths", "sequence", "--bone-lengths", "x.json"), "not allowed with argument"),
])
def test_cli_refuses_inconsistent_options_before_any_work(tmp_path, capsys, extra, message):
    out = tmp_path / "x.npz"
    with pytest.raises(SystemExit) if "not allowed" in message else _nothing():
        assert _triangulate(out, *extra) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_two_passes_in_chunks_match_one_piece(exact_scene):
    """Pass 2 goes through st_opt.solve's chunking (here serially; a Dask executor runs the same chunks):
    the same joints as in one piece, to rounding."""
    _, problem = exact_scene
    whole = _quiet(solve_with_sequence_lengths, problem, "st", max_frames=8)
    chunked = _quiet(solve_with_sequence_lengths, problem, "st", max_frames=8, executor="serial", chunk_frames=7)
    assert np.abs(whole.joints - chunked.joints).max() < 1e-9
    assert np.array_equal(whole.extras["shared_lengths"], chunked.extras["shared_lengths"])
