"""``st-opt demo`` on the bundled real sample: the table, the figures, ``--export``, ``--virtual``, and a
fresh install that runs with no network and no access to the development data."""

from __future__ import annotations

import filecmp
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

import st_opt
from st_opt import io
from st_opt.cli import main
from st_opt.cli.demo import METHODS
from st_opt.experiments.real_sample import export_sample, run_sample, sample_files

from conftest import DATA, ROOT, SHARED_ENV, needs_shared, shared_data

PNG = b"\x89PNG\r\n\x1a\n"


def test_demo_prints_the_methods_and_writes_the_figures(tmp_path, capsys):
    assert main(["demo", "--output-dir", str(tmp_path / "figs")]) == 0
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if "MBLS" in line)
    for column in ("MBLS", "PIB %", "reproj", "certified", "max gap"):
        assert column in header
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.split()[:1] in ([m] for m in METHODS)}
    assert set(rows) == set(METHODS) == {"dlt", "st", "newton"}
    # the largest proven gap: none for dlt (no bound); newton bounds every frame, a gap >= 0 up to rounding
    assert rows["dlt"][5] == "-" and float(rows["newton"][5]) >= -1e-12 and float(rows["dlt"][4]) == 0.0
    assert float(rows["st"][1]) < 0.2 * float(rows["dlt"][1])            # MBLS: st holds the lengths, dlt does not
    assert 50.0 < float(rows["dlt"][2]) <= 100.0 and float(rows["newton"][2]) == 100.0   # PIB in percent
    # MBLS and PIB are defined in one line each, PIB in percent
    definitions = [line.strip() for line in out.splitlines() if line.strip().startswith(("MBLS:", "PIB:"))]
    assert len(definitions) == 2 and "in mm" in definitions[0] and "percentage" in definitions[1] \
        and definitions[1].endswith("in %")
    figures = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert figures == ["bone_lengths.png", "reprojection_cam_01.png", "skeleton_3d.png"]
    for name in figures:
        data = (tmp_path / "figs" / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000


def test_the_progress_covers_the_figures(tmp_path):
    """Every step reports what it is doing, the figures included, and the last report is total/total."""
    calls = []
    run_sample(["dlt"], output_dir=tmp_path, progress=lambda done, total, label: calls.append((done, total, label)))
    labels = [c[2] for c in calls]
    assert labels == ["reading the sample", "solving with dlt", "drawing skeleton_3d.png", "drawing bone_lengths.png",
                      "drawing reprojection_cam_01.png", "done"]
    assert [c[0] for c in calls] == list(range(6)) and {c[1] for c in calls} == {5}


def test_bundled_sample_is_the_raw_recording():
    """The package carries the recording in its raw formats: the Qualisys file (mm), 100 frames of OpenPose
    JSON per camera with the bystanders still in them (2-3 people in camera 1, 2 in camera 2), 12 static
    frames, and the BSD-3 notice of perfanalytics."""
    files = sample_files()
    assert all(p.exists() for p in files.values()), files
    assert "perfanalytics" in files["license"].read_text() and "BSD 3-Clause" in files["license"].read_text()
    size = sum(p.stat().st_size for p in files["calibration"].parent.rglob("*") if p.is_file())
    assert size < 1_000_000
    cams = io.read_calibration(files["calibration"])
    assert cams.units == "mm" and cams.n_cameras == 4
    kp = io.read_openpose(files["balancing"], cameras=cams)
    assert kp.keypoints.shape == (100, 4, 25, 2)
    assert (kp.n_people[:, 0] >= 2).all() and (kp.n_people[:, 1] == 2).all() and (kp.subject >= 0).all()
    assert io.read_openpose(files["static"], cameras=cams).keypoints.shape[0] == 12


@needs_shared
def test_bundled_copies_equal_the_development_data():
    """Optional: every bundled file (the sample and the official vectors in the package, the TRC files in
    tests/data) is a byte-identical copy of its source in the development data (tools/bundle_data.py)."""
    src = shared_data()
    sample = sample_files()["calibration"].parent
    pairs = [(sample / "Calib.qca.txt", src / "pose2sim-demo" / "calibration" / "Calib.qca.txt"),
             (sample / "LICENSE.txt", src / "pose2sim-demo" / "LICENSE"),
             (sample.parent / "reference" / "official-st.npz", src / "official-st" / "vectors.npz")]
    pairs += [(DATA / "pose2sim-output" / n, src / "pose2sim-demo" / "pose2sim-output" / n)
              for n in ("Balancing_for_IK.trc", "Standing_for_Scaling.trc")]
    for trial in ("balancing", "static"):
        theirs = sorted(p.relative_to(src / "pose2sim-demo") for p in (src / "pose2sim-demo" / trial).rglob("*.json"))
        ours = sorted(p.relative_to(sample) for p in (sample / trial).rglob("*.json"))
        assert ours == theirs
        pairs += [(sample / p, src / "pose2sim-demo" / p) for p in ours]
    different = [str(a) for a, b in pairs if not filecmp.cmp(a, b, shallow=False)]
    assert not different, different


def test_export_writes_genuine_inputs_that_the_commands_read(tmp_path, capsys):
    """``st-opt demo --export DIR`` writes the bundled bytes; the readers and ``st-opt triangulate`` take them."""
    out = tmp_path / "sample"
    assert main(["demo", "--export", str(out)]) == 0
    text = capsys.readouterr().out
    assert str(out / "Calib.qca.txt") in text and "st-opt triangulate" in text
    root = sample_files()["calibration"].parent
    bundled = sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())
    exported = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert exported == bundled and len(exported) == 4 * (100 + 12) + 3
    assert all(filecmp.cmp(root / p, out / p, shallow=False) for p in exported)
    assert main(["demo", "--export", str(out)]) == 0                 # again: the same files, nothing to do
    capsys.readouterr()
    assert main(["triangulate", "--calibration", str(out / "Calib.qca.txt"), "--keypoints", str(out / "balancing"),
                 "--skeleton", "body25b", "--bone-lengths-from", str(out / "static"), "--method", "dlt",
                 "--output", str(tmp_path / "r.npz")]) == 0
    assert io.read_npz(tmp_path / "r.npz").joints.shape == (100, 22, 3)


def test_export_overwrites_nothing(tmp_path, capsys):
    out = tmp_path / "sample"
    out.mkdir()
    (out / "Calib.qca.txt").write_text("mine")
    assert main(["demo", "--export", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "Calib.qca.txt" in err and "other content" in err and "\n" not in err
    assert (out / "Calib.qca.txt").read_text() == "mine" and sorted(p.name for p in out.iterdir()) == ["Calib.qca.txt"]
    with pytest.raises(st_opt.DataError, match="is a file"):
        export_sample(out / "Calib.qca.txt")


def test_demo_virtual_writes_its_figures_into_the_output_dir(tmp_path, capsys):
    figs = tmp_path / "vfigs"
    assert main(["demo", "--virtual", "--frames", "30", "--output-dir", str(figs)]) == 0
    out = capsys.readouterr().out
    assert "st3" in out and any(line.strip().startswith("pib:") and line.rstrip().endswith("in %")
                                for line in out.splitlines())
    names = sorted(p.name for p in figs.iterdir())
    assert names == ["virtual_bone_lengths.png", "virtual_reprojection.png", "virtual_skeleton_3d.png"]
    assert all((figs / n).read_bytes().startswith(PNG) for n in names)
    assert f"figures: {figs / 'virtual_skeleton_3d.png'}" in out


def _isolation_prefix():
    """Run with no network and with the development data (../shared, $ST_OPT_SHARED_DATA) hidden under empty
    tmpfs mounts, when this machine allows it (Linux namespaces); None otherwise."""
    if shutil.which("unshare") is None:
        return None
    hide = {ROOT.parent / "shared"} | ({Path(os.environ[SHARED_ENV])} if os.environ.get(SHARED_ENV) else set())
    mounts = " && ".join(f"mount -t tmpfs none {p}" for p in sorted(hide) if p.is_dir()) or "true"
    probe = subprocess.run(["unshare", "-mn", "sh", "-c", mounts], capture_output=True)
    return ["unshare", "-mn", "sh", "-c", f'{mounts} && exec "$@"', "sh"] if probe.returncode == 0 else None


def test_fresh_install_runs_the_demo_offline_without_shared(tmp_path):
    """Build a wheel of the project, install it (no deps, no index) into a new virtual environment whose
    dependencies come from the current one, and run the installed ``st-opt demo`` and ``st-opt demo
    --export`` from an empty folder, without network and with the development data hidden (Linux
    namespaces; plain run where they are unavailable)."""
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
    export = subprocess.run((prefix or []) + [str(venv / "bin" / "st-opt"), "demo", "--export", "sample"],
                            capture_output=True, text=True, env=env, cwd=run_dir)
    assert export.returncode == 0, export.stderr
    assert len([p for p in (run_dir / "sample").rglob("*.json")]) == 4 * (100 + 12)
    if prefix is None:
        pytest.skip("ran the installed demo, but could not hide ../shared or the network on this machine")
