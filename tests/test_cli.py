"""The command line: the virtual-study demo runs, errors are one line with exit code 2, --help works."""

from __future__ import annotations

import subprocess
import sys

from st_opt.cli import SUBCOMMANDS, main


def test_virtual_demo_prints_the_three_methods(capsys):
    assert main(["demo", "--virtual", "--frames", "50"]) == 0
    out = capsys.readouterr().out
    for method in ("dlt", "ls", "st3"):
        assert method in out.split()


def test_bad_argument_is_one_line_exit_2():
    proc = subprocess.run([sys.executable, "-m", "st_opt.cli", "demo", "--virtual", "--cameras", "1", "--frames", "5"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "n_cameras" in proc.stderr and "Traceback" not in proc.stderr


def test_help_works():
    proc = subprocess.run([sys.executable, "-m", "st_opt.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "demo" in proc.stdout


def test_help_works_for_every_subcommand():
    for name in SUBCOMMANDS:
        command = name.replace("_", "-")
        proc = subprocess.run([sys.executable, "-m", "st_opt.cli", command, "--help"], capture_output=True, text=True)
        assert proc.returncode == 0, (command, proc.stderr)
        assert "usage: st-opt " + command in proc.stdout
