"""``st-opt compare`` on the real recording: the table of compare() and a per-frame CSV; one-line errors."""

from __future__ import annotations

import csv

import numpy as np

from st_opt.cli import main

from conftest import BALANCING, QCA, STATIC


def test_compare_prints_the_table_and_writes_csv(tmp_path, capsys):
    out = tmp_path / "cmp.csv"
    code = main(["compare", "--calibration", str(QCA), "--keypoints",
                 str(BALANCING), "--skeleton", "body25b", "--bone-lengths-from", str(STATIC),
                 "--methods", "dlt,st,newton", "--reference", "ipopt", "--output", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    for word in ("method", "gap", "distance", "certified", "reference: ipopt", "dlt", "st", "newton"):
        assert word in text
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 300 and {r["method"] for r in rows} == {"dlt", "st", "newton"}
    newton = [r for r in rows if r["method"] == "newton"]
    # newton and the ipopt reference solve the same problem: certified frames agree closely
    cert = [r for r in newton if r["certified"] == "True"]
    assert cert and max(float(r["distance"]) for r in cert) < 1e-4
    assert all(np.isfinite(float(r["objective"])) for r in rows)


def test_compare_unknown_method_is_one_line(tmp_path, capsys):
    code = main(["compare", "--calibration", str(QCA), "--keypoints",
                 str(BALANCING), "--skeleton", "body25b", "--methods", "dlt,nope", "--output",
                 str(tmp_path / "x.csv")])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "nope" in err and "\n" not in err
