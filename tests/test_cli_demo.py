"""``st-opt demo`` on the bundled real sample: the table, the figures, and a fresh install that runs
with no network and no access to ../shared."""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

import st_opt
from st_opt.cli import main
from st_opt.cli.demo import METHODS
from st_opt.experiments.real_sample import run_sample, sample_files

from conftest import ROOT, SHARED

PNG = b"\x89PNG\r\n\x1a\n"


def test_demo_prints_the_methods_and_writes_the_figures(tmp_path, capsys):
    assert main(["demo", "--output-dir", str(tmp_path / "figs")]) == 0
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if "MBLS" in line)
    for column in ("MBLS", "PIB", "reproj", "certified"):
        assert column in header
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.split()[:1] in ([m] for m in METHODS)}
    assert set(rows) == set(METHODS) == {"dlt", "st", "newton"}
    assert float(rows["st"][1]) < 0.2 * float(rows["dlt"][1])            # MBLS: st holds the lengths, dlt does not
    figures = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert figures == ["bone_lengths.png", "reprojection_cam_01.png", "skeleton_3d.png"]
    for name in figures:
        data = (tmp_path / "figs" / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000


def test_bundled_sample_matches_the_source(tmp_path):
    """The bundled sample, read through the user-facing readers, is the shared recording: same cameras
    (to 1e-9, TOML keeps full precision) and the same detections of the same subject (float32: 1e-3 px)."""
    from st_opt import io
    files = sample_files()
    assert all(p.exists() for p in files.values())
    assert "perfanalytics" in files["license"].read_text()
    size = sum(p.stat().st_size for p in files["calibration"].parent.iterdir())
    assert size < 400_000
    src = io.read_qca(SHARED / "pose2sim-demo" / "calibration" / "Calib.qca.txt")
    ours = io.read_calibration(files["calibration"])
    assert ours.units == "mm" and ours.names == src.names
    np.testing.assert_allclose(ours.projections, src.projections, rtol=0, atol=1e-9 * np.abs(src.projections).max())
    np.testing.assert_allclose(ours.distortion, src.distortion, rtol=0, atol=1e-15)
    kp = io.read_openpose(SHARED / "pose2sim-demo" / "balancing", cameras=src)
    bundled = io.read_keypoints(files["balancing"])
    np.testing.assert_allclose(bundled.keypoints, kp.keypoints, rtol=0, atol=1e-3)
    np.testing.assert_allclose(bundled.confidences, kp.confidences, rtol=0, atol=1e-6)


def test_run_sample_with_a_subset_of_methods():
    rows, figures = run_sample(["dlt"])
    assert [r["method"] for r in rows] == ["dlt"] and figures == []
    assert rows[0]["solved"] == 1.0 and rows[0]["certified"] == 0.0


def _isolation_prefix():
    """Run with no network and with ../shared hidden under an empty tmpfs, when this machine allows it."""
    if shutil.which("unshare") is None:
        return None
    probe = subprocess.run(["unshare", "-mn", "sh", "-c", f"mount -t tmpfs none {SHARED.parent}"],
                           capture_output=True)
    return ["unshare", "-mn", "sh", "-c", f'mount -t tmpfs none {SHARED.parent} && exec "$@"', "sh"] \
        if probe.returncode == 0 else None


def test_fresh_install_runs_the_demo_offline_without_shared(tmp_path):
    """Build a wheel of the project, install it (no deps, no index) into a new virtual environment whose
    dependencies come from the current one, and run the installed ``st-opt demo`` from an empty folder,
    without network and with ../shared hidden (Linux namespaces; plain run where they are unavailable)."""
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "st_opt", src / "st_opt", ignore=shutil.ignore_patterns("__pycache__"))
    # the build backend (setuptools, wheel) comes from the package index as for any `pip install .`;
    # without an index, from the current environment
    for isolation in ([], ["--no-build-isolation", "--no-index"]):
        build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", *isolation,
                                "-w", str(tmp_path / "dist"), str(src)], capture_output=True, text=True)
        if build.returncode == 0:
            break
    assert build.returncode == 0, build.stderr[-2000:]
    wheel = next((tmp_path / "dist").glob("st_opt-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    # the dependencies (numpy, casadi, ...) from the current environment, as a plain path entry
    # (its editable st_opt finder is not activated: .pth files of an added path are not processed)
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "HOME": str(tmp_path), "MPLCONFIGDIR": str(tmp_path / "mpl")}
    # --ignore-installed: where st_opt is itself installed in the current environment (as in CI),
    # pip would otherwise see it through deps.pth and install nothing
    install = subprocess.run([str(python), "-m", "pip", "install", "--no-deps", "--no-index", "--ignore-installed",
                              "-q", str(wheel)],
                             capture_output=True, text=True, env=env)
    assert install.returncode == 0, install.stderr
    where = subprocess.run([str(python), "-c", "import st_opt; print(st_opt.__file__)"], capture_output=True,
                           text=True, env=env, cwd=tmp_path, check=True).stdout.strip()
    assert where.startswith(site), where
    run_dir = tmp_path / "elsewhere"
    run_dir.mkdir()
    command = [str(venv / "bin" / "st-opt"), "demo", "--output-dir", "figs"]
    prefix = _isolation_prefix()
    proc = subprocess.run((prefix or []) + command, capture_output=True, text=True, env=env, cwd=run_dir)
    assert proc.returncode == 0, proc.stderr
    assert "dlt" in proc.stdout and "st" in proc.stdout.split()
    assert sorted(p.name for p in (run_dir / "figs").iterdir()) == [
        "bone_lengths.png", "reprojection_cam_01.png", "skeleton_3d.png"]
    if prefix is None:
        pytest.skip("ran the installed demo, but could not hide ../shared or the network on this machine")
