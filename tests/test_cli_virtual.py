"""``st-opt virtual`` and ``st-opt bench`` end to end.

The headline check is the issue's: on round and half layouts with 3 and 4 cameras at 2 and
10 px, ST (every SCA step count) has a lower mean MPJPE than dlt and is not worse than dlt in
at least 95% of the 200 frames; the paper reports nearly 100% with more than 2 cameras, so
the 95% bar leaves room for sampling (200 frames: one frame is 0.5%) without being vacuous
(dlt itself would score 100%, but ls, the unconstrained least squares, scores about 55%).
The same command on a 2-worker local Dask cluster must write a byte-identical results.csv.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from st_opt.cli import main
from st_opt.experiments.study import COLUMNS, read_csv

MUST_SHOW = ["virtual", "--layouts", "round,half", "--cameras", "3,4", "--sigmas", "2,10", "--methods", "dlt,st",
             "--frames", "200", "--seed", "7", "--quiet"]


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    assert main(MUST_SHOW + ["--output", str(out)]) == 0
    return out


def test_must_show_st_beats_dlt_in_every_row(serial_run):
    rows = read_csv(serial_run / "results.csv")
    with open(serial_run / "results.csv") as fh:
        assert fh.readline().strip().split(",") == list(COLUMNS)
    settings = {(r["layout"], r["cameras"], r["sigma"]) for r in rows}
    assert settings == {(l, c, s) for l in ("round", "half") for c in (3, 4) for s in (2.0, 10.0)}
    st_rows = 0
    for layout, c, sigma in settings:
        sel = {r["method"]: r for r in rows if (r["layout"], r["cameras"], r["sigma"]) == (layout, c, sigma)}
        dlt = sel.pop("dlt")
        assert set(sel) == {"st1", "st2", "st3", "st5", "st9"}          # the default SCA steps
        for label, r in sel.items():
            assert r["frames"] == 200 and r["error"] == "" and r["singular"] is False
            assert r["mpjpe_abs"] < dlt["mpjpe_abs"], (layout, c, sigma, label)
            assert r["outperform_rate"] >= 0.95, (layout, c, sigma, label, r["outperform_rate"])
            assert r["gap_to_exact"] is not None and r["certified_share"] is not None
            st_rows += 1
    assert st_rows == 40


def test_must_show_outputs(serial_run):
    for name in ("fig6_mpjpe.png", "fig6_outperform.png", "gap_vs_steps.png"):
        data = (serial_run / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    table = (serial_run / "bone_metrics.md").read_text()
    assert "c = 4, sigma = 10 px" in table and "| round | st3 |" in table and "| half | dlt |" in table
    summary = (serial_run / "summary.md").read_text()
    assert "st-opt virtual --layouts round,half --cameras 3,4 --sigmas 2,10 --methods dlt,st" in summary
    assert "| round | 3 |" in summary


def test_must_show_on_two_workers_is_identical(serial_run, tmp_path):
    assert main(MUST_SHOW + ["--output", str(tmp_path), "--workers", "2"]) == 0
    assert (tmp_path / "results.csv").read_bytes() == (serial_run / "results.csv").read_bytes()
    assert (tmp_path / "bone_metrics.csv").read_bytes() == (serial_run / "bone_metrics.csv").read_bytes()


def test_failed_setting_marks_rows_and_exits_1(tmp_path, capsys):
    code = main(["virtual", "--layouts", "half", "--cameras", "1,3", "--sigmas", "4", "--methods", "dlt,st",
                 "--n-steps", "3", "--frames", "30", "--output", str(tmp_path)])
    assert code == 1
    err = capsys.readouterr().err
    assert "FAILED" in err and "half c=1" in err and "n_cameras" in err
    rows = read_csv(tmp_path / "results.csv")
    assert [(r["cameras"], r["frames"], bool(r["error"])) for r in rows] == [(1, 0, True), (1, 0, True),
                                                                             (3, 30, False), (3, 30, False)]


@pytest.mark.parametrize("args,needle", [
    (["--methods", "dlt,nope"], "nope"),
    (["--lengths", "guessed"], "lengths"),
    (["--workers", "0"], "workers"),
    (["--sigmas", "2,x"], "--sigmas"),
    (["--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1"], "could not reach"),
])
def test_usage_errors_are_one_line_exit_2(args, needle, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "st_opt.cli", "virtual", "--frames", "5", "--output",
                           str(tmp_path / "out"), *args], capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    lines = [l for l in proc.stderr.splitlines() if not l.startswith("st-opt virtual:")]   # progress lines
    assert len(lines) == 1 and lines[0].startswith("st-opt: error:") and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_bench_prints_the_timing_table(capsys):
    assert main(["bench", "--frames", "20", "--one-frame-calls", "2", "--dense-frames", "2", "--slow-frames", "2",
                 "--repeats", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split()[:4] == ["path", "frames", "us/frame", "x"]
    rows = [[c.strip() for c in l.split("  ") if c.strip()] for l in lines[2:16]]
    assert [r[0] for r in rows] == ["dense per-frame ST, 3 steps (numpy, 48x48 inverses)", "st (3 steps), batched",
                                    "st (3 steps), one frame", "st (3 steps), FrameSolver",
                                    "st (3 steps), kernel alone", "dlt, batched", "dlt, one frame", "dlt, FrameSolver",
                                    "dlt, kernel alone", "newton, batched", "newton, one frame", "ipopt, per frame",
                                    "ipopt, one NLP per frame", "st (9 steps), batched"]
    assert rows[0][1:4:2] == ["1", "1"]                 # one frame per call; the baseline is its own unit
    assert rows[1][1] == "20" and rows[2][1] == "1" and rows[3][1] == "1" and rows[11][1] == "2" and rows[12][1] == "2"
    assert rows[2][-1].endswith(" us")                  # a one-frame row shows its Problem() part
    assert not rows[3][-1].endswith(" us")              # a FrameSolver builds no Problem per frame
    assert [l.split(":")[0] for l in lines[16:22]] == ["st (3 steps), batched", "st (3 steps), one frame",
                                                       "st (3 steps), FrameSolver", "dlt, one frame",
                                                       "dlt, FrameSolver", "ipopt, per frame"]
