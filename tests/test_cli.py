"""The command line: the demo runs, errors are one line with exit code 2."""

from __future__ import annotations

import subprocess
import sys

from st_opt.cli import main


def test_demo_prints_the_three_methods(capsys):
    assert main(["demo", "--frames", "50"]) == 0
    out = capsys.readouterr().out
    for method in ("dlt", "ls", "st3"):
        assert f"\n{method.rjust(6)}" in out or f"\n   {method}" in out or method in out.split()


def test_bad_argument_is_one_line_exit_2():
    proc = subprocess.run([sys.executable, "-m", "st_opt.cli", "demo", "--cameras", "1", "--frames", "5"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "n_cameras" in proc.stderr and "Traceback" not in proc.stderr


def test_help_works():
    proc = subprocess.run([sys.executable, "-m", "st_opt.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "demo" in proc.stdout
