"""``st-opt triangulate`` and ``st-opt bone-lengths`` on real files: outputs, summaries, and one-line
errors with exit code 2 for a missing file, a truncated calibration, an empty keypoint folder and a
camera-count mismatch; a corrupt keypoint JSON is a warning naming the file, and the run carries on."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from st_opt import bone_lengths, io, skeletons
from st_opt.cli import main

from conftest import BALANCING, QCA, ROOT, STATIC, frame_files

SKEL = skeletons.get("body25b")


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The first 8 frames of the real balancing trial and the static trial, copied."""
    root = tmp_path_factory.mktemp("small")
    for trial, n in ((BALANCING, 8), (STATIC, 12)):
        for cam in sorted(trial.iterdir()):
            (root / trial.name / cam.name).mkdir(parents=True)
            for f in frame_files(cam, n)[:n]:
                shutil.copy(f, root / trial.name / cam.name / f.name)
    return root


def _cli(*args, cwd=None):
    """Run st-opt in a fresh interpreter, as a user would."""
    env_path = str(ROOT)
    return subprocess.run([sys.executable, "-m", "st_opt.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env={"PYTHONPATH": env_path, "PATH": "/usr/bin:/bin"})


def _args(small, output, *extra, calibration=QCA, keypoints=None):
    return ["triangulate", "--calibration", calibration, "--keypoints", keypoints or small / "balancing",
            "--skeleton", "body25b", "--output", output, *extra]


@pytest.mark.parametrize("suffix", [".csv", ".trc", ".npz"])
def test_writes_each_format_and_prints_a_summary(small, tmp_path, capsys, suffix):
    out = tmp_path / f"r{suffix}"
    assert main(list(map(str, _args(small, out, "--bone-lengths-from", small / "static", "--method", "st")))) == 0
    text = capsys.readouterr().out
    # st re-solves with newton the frames SCA leaves more than 5% off a length (then optimal/uncertified)
    assert "frames: 8 (" in text and "frames without a usable solution: 0" in text
    assert "median reprojection error:" in text and "MBLS" in text
    assert (tmp_path / "r.bone_lengths.json").exists()
    if suffix == ".csv":
        back = io.read_csv(out)
        assert (back.extras["ncams"] >= 2).all() and np.isfinite(back.extras["error"]).all()
    elif suffix == ".trc":
        back = io.read_trc(out)
        assert back.units == "m" and back.positions.shape == (8, SKEL.n_joints, 3)
        assert 0.5 < np.nanmax(back.positions[..., 1]) < 2.5                  # OpenSim Y up: a head, in metres
    else:
        back = io.read_npz(out)
        assert back.units == "mm" and set(back.status.tolist()) <= {"solved", "optimal", "uncertified"}
    if suffix != ".trc":
        L = bone_lengths.load(tmp_path / "r.bone_lengths.json").to_array(SKEL)
        joints = back.joints
        assert np.median(np.abs(SKEL.bone_lengths(joints) - L)) < 5.0          # st holds the written lengths


def test_newton_prints_the_certified_share_and_the_largest_gap(small, tmp_path, capsys):
    out = tmp_path / "r.npz"
    assert main(list(map(str, _args(small, out, "--bone-lengths-from", small / "static", "--method", "newton")))) == 0
    text = capsys.readouterr().out
    line = next(l for l in text.splitlines() if l.startswith("certified globally optimal: "))
    back = io.read_npz(out)
    k = int(np.sum(back.status == "optimal"))                     # 'optimal' is newton's certified status
    assert line.startswith(f"certified globally optimal: {k} of 8 frames ({100 * k / 8:.1f} %)")
    assert "largest proven optimality gap" in line and "8 of 8 frames have a lower bound" in line
    gap = float(line.split("largest proven optimality gap ")[1].split()[0])
    assert gap >= -1e-12 and (k < 8 or gap <= 1e-9)               # certified frames: within newton's gap_tol


def test_bone_lengths_file_and_subcommand(small, tmp_path, capsys):
    lengths = tmp_path / "L.json"
    assert main(["bone-lengths", "--calibration", str(QCA), "--keypoints", str(small / "static"),
                 "--skeleton", "body25b", "--output", str(lengths)]) == 0
    text = capsys.readouterr().out
    assert "RKnee" in text and "(RHip -> RKnee)" in text and "(mm)" in text
    out = tmp_path / "r.npz"
    assert main(list(map(str, _args(small, out, "--bone-lengths", lengths, "--method", "st", "--n-steps", "5")))) == 0
    np.testing.assert_array_equal(io.read_npz(out).bone_lengths, bone_lengths.load(lengths).to_array(SKEL))
    assert main(list(map(str, _args(small, tmp_path / "d.npz", "--method", "dlt")))) == 0   # no lengths needed


def _one_line_error(proc, *needles):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert str(needle) in lines[0], (needle, lines[0])


def test_missing_files(small, tmp_path):
    _one_line_error(_cli(*_args(small, tmp_path / "r.npz", "--method", "dlt", calibration=tmp_path / "nope.qca.txt")),
                    "nope.qca.txt", "cannot read")
    _one_line_error(_cli(*_args(small, tmp_path / "r.npz", "--method", "dlt", keypoints=tmp_path / "nowhere")),
                    "nowhere", "no such keypoint folder")
    _one_line_error(_cli(*_args(small, tmp_path / "r.npz", "--bone-lengths", tmp_path / "L.json")), "L.json")
    assert not (tmp_path / "r.npz").exists()


def test_truncated_calibration(small, tmp_path):
    cut = tmp_path / "Calib.qca.txt"
    cut.write_text(QCA.read_text()[:3000])
    _one_line_error(_cli(*_args(small, tmp_path / "r.npz", "--method", "dlt", calibration=cut)),
                    cut, "truncated")
    toml = io.write_toml(io.read_qca(QCA), tmp_path / "Calib.toml")
    toml.write_text(toml.read_text()[:700])
    _one_line_error(_cli(*_args(small, tmp_path / "r.npz", "--method", "dlt", calibration=toml)), toml)


def test_empty_keypoint_folder(small, tmp_path):
    (tmp_path / "empty").mkdir()
    _one_line_error(_cli(*_args(small, tmp_path / "r.npz", "--method", "dlt", keypoints=tmp_path / "empty")),
                    tmp_path / "empty", "empty keypoint folder")


def test_camera_count_mismatch(small, tmp_path):
    three = io.read_qca(QCA).subset([0, 1, 2])
    calib = io.write_toml(three, tmp_path / "three.toml")
    _one_line_error(_cli(*_args(small, tmp_path / "r.npz", "--method", "dlt", calibration=calib)),
                    "balancing", "holds 4 camera(s) but the calibration has 3")


def test_unknown_method_and_bad_output(small, tmp_path):
    _one_line_error(_cli(*_args(small, tmp_path / "r.npz", "--method", "magic")), "magic", "expected one of")
    _one_line_error(_cli(*_args(small, tmp_path / "r.xyz", "--method", "dlt")), "r.xyz", ".npz, .csv, .trc or .c3d")


def test_corrupt_keypoint_json_warns_and_carries_on(small, tmp_path):
    root = tmp_path / "kp"
    shutil.copytree(small / "balancing", root)
    bad = frame_files(root / "cam2_json", 4)[3]
    bad.write_text(bad.read_text()[:150])
    out = tmp_path / "r.npz"
    proc = _cli(*_args(small, out, "--method", "dlt", keypoints=root))
    assert proc.returncode == 0, proc.stderr
    warnings = [line for line in proc.stderr.splitlines() if line.startswith("st-opt: warning:")]
    assert len(warnings) == 1 and str(bad) in warnings[0] and "Traceback" not in proc.stderr
    result = io.read_npz(out)
    assert result.joints.shape[0] == 8 and np.isfinite(result.joints).all()
    assert (result.extras["ncams"][3] == 3).all()                         # frame 3 seen by the other three views


def test_progress_bar_goes_to_its_stream_only_after_the_delay():
    import io as _io
    from st_opt.cli._common import Progress
    quiet, loud = _io.StringIO(), _io.StringIO()
    bar = Progress("reading", 10, stream=quiet, delay=3600.0)
    for i in range(10):
        bar.update(i + 1)
    bar.close()
    assert quiet.getvalue() == ""                                  # short work: nothing drawn
    bar = Progress("reading", 10, stream=loud, delay=0.0)
    for i in range(10):
        bar.update(i + 1)
    bar.close()
    assert "reading [" in loud.getvalue() and "10/10" in loud.getvalue() and loud.getvalue().endswith("\n")


def test_triangulate_on_dask_workers_gives_the_serial_result(small, tmp_path):
    """--workers 2 solves chunks of frames on a local Dask cluster: the same numbers as serially."""
    serial, chunked = tmp_path / "serial.npz", tmp_path / "chunked.npz"
    base = ["triangulate", "--calibration", QCA, "--keypoints", small / "balancing", "--skeleton", "body25b",
            "--bone-lengths-from", small / "static", "--method", "st"]
    assert main([str(a) for a in base + ["--output", serial]]) == 0
    assert main([str(a) for a in base + ["--output", chunked, "--workers", "2", "--chunk-frames", "3"]]) == 0
    a, b = io.read_npz(serial), io.read_npz(chunked)
    assert np.array_equal(a.joints, b.joints, equal_nan=True)


def test_a_warning_during_a_progress_bar_gets_a_line_of_its_own(capsys, monkeypatch):
    import warnings
    from st_opt.cli._common import Progress, warnings_to_stderr
    monkeypatch.setattr(warnings, "showwarning", warnings.showwarning)      # restored after the test
    warnings_to_stderr()
    bar = Progress("reading", 4, delay=0.0)
    bar.update(1)
    warnings.warn("a corrupt frame file", RuntimeWarning)
    bar.update(4)
    bar.close()
    lines = capsys.readouterr().err.replace("\r", "\n").splitlines()
    assert "st-opt: warning: a corrupt frame file" in lines                 # not glued to the bar's text
    assert lines[-1].startswith("reading [") and "4/4" in lines[-1]
