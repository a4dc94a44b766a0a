"""The command line: the virtual-study demo runs, errors are one line with exit code 2, --help works."""

from __future__ import annotations

import argparse
import subprocess
import sys

import st_opt
from st_opt.cli import SUBCOMMANDS, build_parser, main


def test_virtual_demo_prints_the_three_methods(capsys, tmp_path):
    assert main(["demo", "--virtual", "--frames", "50", "--output-dir", str(tmp_path)]) == 0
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


def test_version():
    proc = subprocess.run([sys.executable, "-m", "st_opt.cli", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == f"st-opt {st_opt.__version__}"


def test_every_option_has_a_help_text():
    """Every option of every subcommand says what it does (argparse would list it bare otherwise)."""
    parser = build_parser()
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    bare = [(name, action.option_strings) for name, sub in subparsers.choices.items() for action in sub._actions
            if not isinstance(action, argparse._HelpAction) and not (action.help or "").strip()]
    assert not bare
    keypoints = next(a for a in subparsers.choices["triangulate"]._actions if "--keypoints" in a.option_strings)
    assert ".npz" in keypoints.help and "OpenPose" in keypoints.help
