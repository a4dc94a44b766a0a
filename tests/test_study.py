"""The study runner (st_opt.experiments.study), serially.

Independent truths used here:
- ``evaluate_setting`` (st_opt.experiments.virtual), which draws the same setting's data and
  computes the metrics with st_opt.metrics on the whole batch, against the study's per-chunk
  measures aggregated after the fact. Same data and same per-frame arithmetic, different
  summation order: agreement to 1e-12 relative (rounding of sums of ~200 numbers of size 1-100).
- ``gap_study`` (st_opt.experiments.gap), the existing gap-to-exact code, for the gap columns.
- Noise-free data (sigma = 0), where the static trial must recover the subject's lengths.
- Geometry: cameras collinear with the subject stay collinear under any rigid motion of the world.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import st_opt
from st_opt.experiments import study
from st_opt.experiments.gap import gap_study
from st_opt.experiments.virtual import evaluate_setting

REL = 1e-12


def close(a, b, rel=REL):
    return math.isclose(a, b, rel_tol=rel, abs_tol=1e-12)


def rows_by(rows, **fixed):
    return {r["method"]: r for r in rows if all(r[k] == v for k, v in fixed.items())}


def test_rows_match_evaluate_setting_in_chunks():
    """Three chunks (70 + 70 + 60 frames) give the metrics evaluate_setting computes on all 200 at once."""
    res = study.run_study(layouts=("half",), cameras=(4,), sigmas=(10.0,), methods=("dlt", "ls", "st"),
                          n_steps=(1, 3), frames=200, seed=3, chunk_frames=70)
    assert res.failures == [] and res.executor == "serial"
    got = rows_by(res.rows)
    ref = evaluate_setting("half", 4, 10.0, n_frames=200, seed=3, methods=("dlt", "ls", "st"), n_steps=(1, 3))
    assert [r["method"] for r in ref] == list(got) == ["dlt", "ls", "st1", "st3"]
    for r in ref:
        g = got[r["method"]]
        assert g["frames"] == 200 and g["solved"] == r["solved"] and g["failed_frames"] == 0 and g["error"] == ""
        # plain ST leaves some frames more than 5% off a length (flagged 'inaccurate'); the others solve all
        assert g["solved"] == 1.0 or r["method"] == "st1"
        for key in ("mpjpe_abs", "mpjpe_rel", "mpble", "mbls", "pib", "outperform_rate"):
            assert close(g[key], r[key]), (r["method"], key, g[key], r[key])


def test_chunk_size_does_not_change_any_number():
    """Every column, including the exact reference's (newton, IPOPT fallback), is the same for any split."""
    kw = dict(layouts=("round",), cameras=(2, 3), sigmas=(6.0,), methods=("dlt", "st", "newton"), n_steps=(1, 3),
              frames=90, seed=1)
    whole = study.run_study(chunk_frames=90, **kw).rows
    split = study.run_study(chunk_frames=25, **kw).rows
    assert len(whole) == len(split) == 8
    for a, b in zip(whole, split):
        assert a.keys() == b.keys()
        for k in a:
            same = (a[k] == b[k]) or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k]))
            assert same, (a["cameras"], a["method"], k, a[k], b[k])


def test_gap_columns_agree_with_gap_study():
    """gap_to_exact, distance_to_exact and certified_share are those of the existing gap study
    (same setting seed, same reference); exact equality of medians of identical per-frame values."""
    res = study.run_study(layouts=("round",), cameras=(3,), sigmas=(10.0,), methods=("dlt", "st", "newton"),
                          n_steps=(1, 3), frames=120, seed=5)
    got = rows_by(res.rows)
    for ref in gap_study(cameras=(3,), sigmas=(10.0,), n_steps=(1, 3), n_frames=120, layout="round", seed=5):
        g = got[f"st{ref['n_steps']}"]
        assert close(g["gap_to_exact"], ref["gap_median"], 1e-12)
        assert close(g["distance_to_exact"], ref["distance_median"], 1e-12)
        assert g["certified_share"] == ref["certified_share"]
    assert got["newton"]["gap_to_exact"] == 0.0 and got["newton"]["distance_to_exact"] == 0.0
    assert got["dlt"]["gap_to_exact"] == "" and got["dlt"]["certified_share"] == ""   # not constrained


def test_collinear_cameras_detects_the_singular_layout():
    ring = st_opt.synthetic.camera_ring
    assert study.collinear_cameras(ring(2, "round"))                      # theta = 0, pi: face to face
    for c, layout in ((2, "half"), (3, "round"), (4, "round"), (10, "half")):
        assert not study.collinear_cameras(ring(c, layout)), (c, layout)
    # Invariance: move the world rigidly (rotation + translation); the subject moves with it.
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.linalg.det(q))
    t = np.array([300.0, -50.0, 1200.0])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = q.T, -q.T @ t            # world point X' = q X + t  ->  P' = P T
    assert study.collinear_cameras(ring(2, "round") @ T, target=t)
    assert not study.collinear_cameras(ring(3, "round") @ T, target=t)


def test_singular_case_is_flagged_and_reported_not_hidden():
    res = study.run_study(layouts=("round",), cameras=(2, 3), sigmas=(4.0,), methods=("dlt", "st", "newton"),
                          n_steps=(1, 9), frames=60, seed=2)
    by_c = {c: rows_by(res.rows, cameras=c) for c in (2, 3)}
    assert all(r["singular"] is True for r in by_c[2].values())
    assert all(r["singular"] is False for r in by_c[3].values())
    assert all(r["frames"] == 60 for r in res.rows)              # the singular rows are measured, not dropped
    # The per-joint normal matrices tell the same story as the geometry: depth along the axis is
    # seen through perspective only (condition ~1e4-1e5 against ~2.6 for three cameras).
    assert by_c[2]["dlt"]["triangulation_condition"] > 100 * by_c[3]["dlt"]["triangulation_condition"]
    text = study.summarize(res.rows, res.failures)
    assert "SINGULAR: round layout with c=2" in text
    assert "round layout with c=3" not in text


def test_static_trial_recovers_the_lengths_without_noise():
    """sigma = 0: dlt is exact, so the estimate is the subject's lengths with mirrored pairs averaged."""
    skel = st_opt.skeletons.get("h36m")
    L = st_opt.synthetic.subject_bone_lengths()
    expected = L.copy()
    for a, b in skel.bone_pairs():
        expected[a] = expected[b] = 0.5 * (L[a] + L[b])
    est = study.static_trial_lengths("round", 4, 0.0, seed=0, n_frames=5)
    np.testing.assert_allclose(est, expected, rtol=0, atol=1e-6)      # mm; exact up to rounding
    noisy = study.static_trial_lengths("half", 3, 8.0, seed=0, n_frames=40)
    for a, b in skel.bone_pairs():
        assert noisy[a] == noisy[b]
    np.testing.assert_array_equal(noisy, study.static_trial_lengths("half", 3, 8.0, seed=0, n_frames=40))
    assert np.abs(noisy - expected).max() > 0       # the noise does reach the estimate


def test_estimated_lengths_leave_the_study_frames_alone():
    """The static trial draws from its own stream: gt rows are the same with or without it, and the
    baselines (which use no lengths) give the same numbers under both modes."""
    kw = dict(layouts=("half",), cameras=(3,), sigmas=(8.0,), methods=("dlt", "st"), n_steps=(3,), frames=80,
              seed=4)
    both = study.run_study(lengths=("gt", "estimated"), **kw).rows
    gt = study.run_study(lengths=("gt",), **kw).rows
    assert [r for r in both if r["lengths"] == "gt"] == gt
    dlt = [r for r in both if r["method"] == "dlt"]
    assert {k: v for k, v in dlt[0].items() if k != "lengths"} == {k: v for k, v in dlt[1].items() if k != "lengths"}
    st_gt, st_est = (rows_by(both, lengths=m)["st3"] for m in ("gt", "estimated"))
    assert st_est["mpble"] > st_gt["mpble"]      # wrong lengths cost bone accuracy
    table = study.bone_metrics_markdown(both, 3, 8.0)
    assert "| st3* |" in table and "| dlt* |" not in table


def test_a_failing_setting_is_reported_and_the_others_complete(tmp_path):
    """cameras = 1 is refused by camera_ring inside its chunks (a real code path); c = 3 completes."""
    res = study.run_study(layouts=("half",), cameras=(1, 3), sigmas=(5.0,), methods=("dlt", "st"), n_steps=(3,),
                          frames=50, chunk_frames=25, seed=0)
    assert [f.index for f in res.failures] == [0, 1]
    assert all("n_cameras" in f.error and "ProblemError" in f.error for f in res.failures)
    assert all("half c=1" in f.label for f in res.failures)
    bad = [r for r in res.rows if r["cameras"] == 1]
    good = [r for r in res.rows if r["cameras"] == 3]
    assert len(bad) == len(good) == 2
    assert all(r["frames"] == 0 and r["failed_frames"] == 50 and "n_cameras" in r["error"] for r in bad)
    assert all(math.isnan(r["mpjpe_abs"]) for r in bad)
    assert all(r["frames"] == 50 and r["failed_frames"] == 0 and r["error"] == "" for r in good)
    alone = study.run_study(layouts=("half",), cameras=(3,), sigmas=(5.0,), methods=("dlt", "st"), n_steps=(3,),
                            frames=50, chunk_frames=25, seed=0).rows
    assert good == alone
    assert "FAILED: 2 chunk(s) failed" in study.summarize(res.rows, res.failures)
    path = tmp_path / "results.csv"
    study.write_csv(res.rows, path)
    back = study.read_csv(path)
    assert [r["error"] != "" for r in back] == [True, True, False, False]
    assert [r["mpjpe_abs"] for r in back[2:]] == [r["mpjpe_abs"] for r in good]     # full precision


def test_bad_grid_is_refused_before_any_work():
    with pytest.raises(st_opt.SolverNotFound, match="nope"):
        study.run_study(methods=("dlt", "nope"), frames=10)
    with pytest.raises(st_opt.ProblemError, match="layouts"):
        study.run_study(layouts=("square",), frames=10)
    with pytest.raises(st_opt.ProblemError, match="lengths"):
        study.run_study(lengths=("guessed",), frames=10)
    with pytest.raises(st_opt.ProblemError, match="workers"):
        study.run_study(frames=10, workers=0)
    with pytest.raises(st_opt.ProblemError, match="at most one"):
        study.run_study(frames=10, workers=2, scheduler="tcp://127.0.0.1:8786")
