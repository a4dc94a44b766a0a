"""A catalogue of hostile but realistic attacks on the CLI and the API (issue 14).

Every attack must end in one of two ways: a clean refusal (an ``StOptError`` naming the
argument, or one line on stderr and exit code 2, no traceback, nothing written), or a run
whose outcome is honest (exit 0 only when every frame is solved, 3 when some are not, 1 when
none is; no input file lost or changed; no frame reported solved that misses its bone lengths).

Data: the bundled real sample (st_opt/data/pose2sim-demo), so that nothing here needs
/work/shared. Most attacks call ``st_opt.cli.main`` in-process; the ones about processes
(signals, pipes, file size limits) run ``python -m st_opt.cli`` as a user would.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import st_opt
from st_opt import bone_lengths, io
from st_opt.cli import main
from st_opt.experiments.real_sample import sample_files
from st_opt.io.keypoints import DataWarning
from st_opt.result import Status

from conftest import ROOT

SKEL = st_opt.skeletons.get("body25b")
FRAMES = 10
#: Relative bone-length error a frame ``st`` reports solved may keep (its max_violation default).
ST_TOLERANCE = 0.05


# -- data ------------------------------------------------------------------------------------
def _write_openpose(raw: np.ndarray, root: Path) -> Path:
    """One folder per camera, one OpenPose JSON per frame, from raw detections (F, C, K, 3)."""
    for c in range(raw.shape[1]):
        (root / f"cam{c + 1}_json").mkdir(parents=True)
        for f in range(raw.shape[0]):
            flat = np.where(np.isfinite(raw[f, c]), raw[f, c], 0.0).ravel().tolist()
            doc = {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": flat}]}
            (root / f"cam{c + 1}_json" / f"trial_{f:012d}_keypoints.json").write_text(json.dumps(doc))
    return root


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Copies of the sample: the calibration, 10 frames of the balancing trial (npz and OpenPose JSON),
    the static trial, its lengths (JSON) and a projection-matrix calibration."""
    root = tmp_path_factory.mktemp("hostile")
    files = sample_files()                               # raw files: Qualisys calibration, OpenPose folders
    io.write_toml(io.read_calibration(files["calibration"]), root / "calib.toml")
    qca = io.read_calibration(files["calibration"])
    static = io.read_openpose(files["static"], cameras=qca)
    io.write_keypoints_npz(static, root / "static.npz")
    balancing = io.read_openpose(files["balancing"], cameras=qca)
    raw = np.concatenate([balancing.keypoints, balancing.confidences[..., None]], -1)[:FRAMES]
    np.savez(root / "bal.npz", keypoints=raw, camera_names=np.array(balancing.camera_names))
    _write_openpose(raw, root / "openpose")
    cams = io.read_calibration(root / "calib.toml")
    static = io.load_recording(cams, root / "static.npz", "body25b")
    named = bone_lengths.from_static(SKEL, cams.projections, static.keypoints, static.confidences, cams.units)
    named.save(root / "lengths.json")
    io.write_projections(cams, root / "calib.npz")
    return {"root": root, "raw": raw, "cams": cams, "lengths": named.to_array(SKEL)}


def _digest(path: Path) -> str:
    if path.is_dir():
        return hashlib.sha256(b"".join(_digest(p).encode() + p.name.encode() for p in sorted(path.rglob("*"))
                                       if p.is_file())).hexdigest()
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _inputs(data):
    root = data["root"]
    return {p: _digest(p) for p in (root / "calib.toml", root / "static.npz", root / "bal.npz",
                                    root / "openpose", root / "lengths.json", root / "calib.npz")}


def _run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _triangulate(data, output, *extra, keypoints=None, calibration=None):
    root = data["root"]
    return ["triangulate", "--calibration", calibration or root / "calib.toml", "--keypoints",
            keypoints or root / "bal.npz", "--skeleton", "body25b", "--output", output, *extra]


def _refused(code, err, *needles):
    assert code == 2, err
    assert "Traceback" not in err and "internal error" not in err
    lines = [line for line in err.strip().splitlines() if not line.startswith("st-opt: warning:")]
    assert len(lines) == 1 and lines[0].startswith("st-opt: error:"), err
    for needle in needles:
        assert str(needle) in lines[0], (needle, lines[0])


def _clean_stderr(err):
    """No traceback, no internal error, no numpy warning: every line is st-opt's own."""
    assert "Traceback" not in err and "internal error" not in err
    for line in err.strip().splitlines():
        assert line.startswith("st-opt"), line


def _assert_honest(path: Path, lengths=None):
    """Every frame of a result file reported usable is finite and (with lengths) within st's tolerance."""
    res = io.read_npz(path)
    ok = np.array([Status(s).ok for s in res.status])
    assert np.isfinite(res.joints[ok]).all()
    if lengths is not None and ok.any():
        rel = st_opt.metrics.relative_bone_errors(SKEL, res.joints[ok], lengths)
        assert rel.max() <= ST_TOLERANCE, rel.max()
    return res, ok


# -- 1. no lost input ------------------------------------------------------------------------
def test_output_onto_the_keypoint_file_is_refused_and_the_input_kept(data, capsys):
    root, before = data["root"], _inputs(data)
    code, out, err = _run(_triangulate(data, root / "bal.npz", "--bone-lengths-from", root / "static.npz"), capsys)
    _refused(code, err, "bal.npz", "--keypoints", "destroy the input")
    assert out == "" and _inputs(data) == before
    assert not (root / "bal.bone_lengths.json").exists()


def test_output_onto_the_calibration_or_the_static_trial_is_refused(data, capsys):
    root, before = data["root"], _inputs(data)
    code, _, err = _run(_triangulate(data, root / "calib.npz", "--method", "dlt", calibration=root / "calib.npz"),
                        capsys)
    _refused(code, err, "calib.npz", "--calibration")
    code, _, err = _run(_triangulate(data, root / "static.npz", "--bone-lengths-from", root / "static.npz"), capsys)
    _refused(code, err, "static.npz", "--bone-lengths-from")
    assert _inputs(data) == before


def test_output_through_another_spelling_a_symlink_or_a_hard_link_is_refused(data, tmp_path, capsys):
    root, before = data["root"], _inputs(data)
    (root / "sub").mkdir(exist_ok=True)
    spelled = root / "sub" / ".." / "bal.npz"
    code, _, err = _run(_triangulate(data, spelled, "--method", "dlt"), capsys)
    _refused(code, err, "--keypoints")
    link = tmp_path / "link.npz"
    link.symlink_to(root / "bal.npz")
    code, _, err = _run(_triangulate(data, link, "--method", "dlt"), capsys)
    _refused(code, err, "link.npz", "bal.npz")
    hard = tmp_path / "hard.npz"
    os.link(root / "bal.npz", hard)
    code, _, err = _run(_triangulate(data, hard, "--method", "dlt"), capsys)
    _refused(code, err, "hard.npz")
    assert _inputs(data) == before


def test_derived_lengths_onto_an_input_are_refused(data, tmp_path, capsys):
    """``--output r.csv --bone-lengths-from`` writes r.bone_lengths.json: here that is the calibration."""
    root = data["root"]
    calib = tmp_path / "r.bone_lengths.json"
    io.write_projections(data["cams"], calib)
    before = _digest(calib)
    code, _, err = _run(["compare", "--calibration", calib, "--keypoints", root / "bal.npz", "--skeleton", "body25b",
                         "--bone-lengths-from", root / "static.npz", "--methods", "dlt,st", "--reference", "st",
                         "--output", tmp_path / "r.csv"], capsys)
    _refused(code, err, "r.bone_lengths.json", "--calibration")
    assert _digest(calib) == before and not (tmp_path / "r.csv").exists()


def test_bone_lengths_output_onto_the_calibration_or_into_a_keypoint_folder_is_refused(data, tmp_path, capsys):
    root, before = data["root"], _inputs(data)
    calib = tmp_path / "calib.json"
    io.write_projections(data["cams"], calib)
    saved = _digest(calib)
    code, _, err = _run(["bone-lengths", "--calibration", calib, "--keypoints", root / "static.npz", "--skeleton",
                         "body25b", "--output", calib], capsys)
    _refused(code, err, "calib.json", "--calibration")
    assert _digest(calib) == saved
    inside = root / "openpose" / "cam1_json" / "lengths.json"
    code, _, err = _run(["bone-lengths", "--calibration", root / "calib.toml", "--keypoints", root / "openpose",
                         "--skeleton", "body25b", "--output", inside], capsys)
    _refused(code, err, "inside the input folder", "--keypoints")
    assert not inside.exists() and _inputs(data) == before


def test_unwritable_outputs_are_refused_before_any_work(data, tmp_path, capsys):
    code, out, err = _run(_triangulate(data, tmp_path / "missing" / "r.npz", "--method", "dlt"), capsys)
    _refused(code, err, "does not exist")
    (tmp_path / "r.npz").mkdir()
    code, out, err = _run(_triangulate(data, tmp_path / "r.npz", "--method", "dlt"), capsys)
    _refused(code, err, "is a folder")
    code, out, err = _run(_triangulate(data, "/proc/r.npz", "--method", "dlt"), capsys)   # no file can be made
    _refused(code, err, "/proc/r.npz", "cannot write")
    assert out == ""                                   # nothing was read or solved: no summary


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root may write into a read-only folder")
def test_a_read_only_output_folder_is_refused_before_any_work(data, tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        code, out, err = _run(_triangulate(data, folder / "r.npz", "--method", "dlt"), capsys)
    finally:
        folder.chmod(0o755)
    _refused(code, err, "r.npz", "cannot write")
    assert out == ""


def test_a_failed_run_keeps_the_previous_outputs(data, tmp_path, capsys):
    """The derived lengths are written only after success: a run that solves nothing replaces nothing."""
    root = data["root"]
    out, derived = tmp_path / "r.npz", tmp_path / "r.bone_lengths.json"
    derived.write_text('{"old": true}')
    out.write_bytes(b"old result")
    raw = data["raw"].copy()
    raw[..., 2] = 0.0                                                # nobody seen in any frame
    np.savez(tmp_path / "empty.npz", keypoints=raw)
    code, _, err = _run(_triangulate(data, out, "--bone-lengths-from", root / "static.npz",
                                     keypoints=tmp_path / "empty.npz"), capsys)
    assert code == 1
    _clean_stderr(err)
    assert "no frame could be solved" in err
    assert derived.read_text() == '{"old": true}' and out.read_bytes() == b"old result"
    code, _, err = _run(_triangulate(data, out, "--bone-lengths-from", root / "static.npz", "--min-confidence", "2"),
                        capsys)
    _refused(code, err, "static trial")                              # the static trial gives no length now
    assert derived.read_text() == '{"old": true}' and out.read_bytes() == b"old result"
    assert not list(tmp_path.glob(".*"))                             # no temporary files left


# -- 2. exit codes and honest statuses ---------------------------------------------------------
def test_exit_0_only_when_every_frame_is_solved_and_no_solved_frame_misses_its_lengths(data, tmp_path, capsys):
    root = data["root"]
    out = tmp_path / "r.npz"
    code, text, err = _run(_triangulate(data, out, "--bone-lengths-from", root / "static.npz"), capsys)
    assert code == 0
    _clean_stderr(err)
    res, ok = _assert_honest(out, bone_lengths.load(tmp_path / "r.bone_lengths.json").to_array(SKEL))
    assert ok.all()
    assert "largest bone-length error of a usable frame:" in text


def test_exit_3_lists_the_unsolved_frames_on_one_line_and_writes_the_output(data, tmp_path, capsys):
    root = data["root"]
    raw = data["raw"].copy()
    raw[[2, 5], ..., 2] = 0.0                                       # nobody seen in frames 2 and 5
    np.savez(tmp_path / "gaps.npz", keypoints=raw)
    out = tmp_path / "r.npz"
    code, _, err = _run(_triangulate(data, out, "--bone-lengths", root / "lengths.json",
                                     keypoints=tmp_path / "gaps.npz"), capsys)
    assert code == 3, err
    _clean_stderr(err)
    lines = [line for line in err.splitlines() if "could not be solved" in line]
    assert lines == ["st-opt: 2 of 10 frames could not be solved: 2, 5"]
    res, ok = _assert_honest(out, data["lengths"])
    assert ok.tolist() == [f not in (2, 5) for f in range(FRAMES)]
    assert [str(s) for s in res.status[[2, 5]]] == ["degenerate", "degenerate"]


def test_exit_1_when_every_json_is_corrupt(data, tmp_path, capsys):
    root = tmp_path / "corrupt"
    shutil.copytree(data["root"] / "openpose", root)
    for f in root.rglob("*.json"):
        f.write_text(f.read_text()[:40])
    code, _, err = _run(_triangulate(data, tmp_path / "r.npz", "--method", "dlt", keypoints=root), capsys)
    assert code == 1
    _clean_stderr(err)
    assert "no frame could be solved" in err and not (tmp_path / "r.npz").exists()
    assert not any("All-NaN" in line or "RuntimeWarning" in line for line in err.splitlines())


def test_exit_codes_are_in_the_help(capsys):
    for argv in (["--help"], ["triangulate", "--help"]):
        with pytest.raises(SystemExit):
            main(argv)
        text = " ".join(capsys.readouterr().out.split())
        assert "0 every frame solved" in text and "3 some frames could not be solved" in text
        assert "1 no frame could be solved" in text


def test_compare_exit_code_counts_every_method(data, tmp_path, capsys):
    root = data["root"]
    raw = data["raw"].copy()
    raw[4, ..., 2] = 0.0
    np.savez(tmp_path / "gap.npz", keypoints=raw)
    code, text, err = _run(["compare", "--calibration", root / "calib.toml", "--keypoints", tmp_path / "gap.npz",
                            "--skeleton", "body25b", "--bone-lengths", root / "lengths.json", "--methods", "dlt,st",
                            "--reference", "st", "--output", tmp_path / "c.csv"], capsys)
    assert code == 3, err
    _clean_stderr(err)
    assert "st-opt: 1 of 10 frames could not be solved: 4" in err and (tmp_path / "c.csv").exists()


# -- 3. readers ------------------------------------------------------------------------------
def test_a_negative_confidence_in_one_openpose_file_is_one_missing_observation(data, tmp_path, capsys):
    root = tmp_path / "kp"
    shutil.copytree(data["root"] / "openpose", root)
    bad = sorted((root / "cam2_json").glob("*.json"))[3]
    doc = json.loads(bad.read_text())
    doc["people"][0]["pose_keypoints_2d"][2] = -0.7                    # keypoint 0's confidence
    bad.write_text(json.dumps(doc))
    out = tmp_path / "r.npz"
    code, _, err = _run(_triangulate(data, out, "--method", "dlt", keypoints=root), capsys)
    assert code == 0, err
    _clean_stderr(err)
    notes = [line for line in err.splitlines() if "negative or non-finite" in line]
    assert len(notes) == 1 and "1 observation(s)" in notes[0] and bad.name in notes[0]
    with pytest.warns(DataWarning, match="1 observation"):
        kp = io.read_openpose(root, cameras=data["cams"], n_keypoints=25)
    assert kp.confidences[3, 1, 0] == 0


def test_non_finite_and_negative_confidences_in_an_npz_file_are_missing_with_one_warning(data, tmp_path):
    raw = data["raw"].copy()
    raw[1, 0, 3, 2] = -1.0
    raw[2, 1, 4, 2] = np.nan
    raw[3, 2, 5, 2] = np.inf
    np.savez(tmp_path / "k.npz", keypoints=raw)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        kp = io.read_keypoints_npz(tmp_path / "k.npz")
    texts = [str(w.message) for w in caught if issubclass(w.category, DataWarning)]
    assert len(texts) == 1 and "3 observation(s)" in texts[0]
    assert kp.confidences[1, 0, 3] == kp.confidences[2, 1, 4] == kp.confidences[3, 2, 5] == 0


def test_the_api_keeps_refusing_bad_confidences_given_directly():
    scene = st_opt.synthetic.scene(n_frames=3)
    for value in (-1.0, np.nan, np.inf):
        w = np.ones(scene.keypoints.shape[:-1])
        w[1, 2, 3] = value
        with pytest.raises(st_opt.ProblemError, match="confidences"):
            st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, w)


def _zero_focal(data, tmp_path) -> Path:
    text = (data["root"] / "calib.toml").read_text()
    doc = __import__("tomllib").loads(text)
    first = next(k for k, v in doc.items() if isinstance(v, dict) and "matrix" in v)
    doc[first]["matrix"][0][0] = 0.0
    import tomli_w
    path = tmp_path / "zero.toml"
    path.write_bytes(tomli_w.dumps(doc).encode())
    return path


def test_a_zero_focal_length_is_refused_with_every_keypoint_format(data, tmp_path, capsys):
    calib = _zero_focal(data, tmp_path)
    for keypoints in (data["root"] / "openpose", data["root"] / "bal.npz"):
        code, _, err = _run(_triangulate(data, tmp_path / "r.npz", "--method", "dlt", calibration=calib,
                                         keypoints=keypoints), capsys)
        _refused(code, err, "zero.toml", "focal length")
    assert not (tmp_path / "r.npz").exists()


@pytest.mark.parametrize("fx", [0.0, -800.0])
def test_a_non_positive_focal_length_is_refused_by_every_calibration_format(data, tmp_path, fx):
    cams = data["cams"]
    K = cams.K.copy()
    K[1, 0, 0] = fx
    with pytest.raises(st_opt.ProblemError, match="focal length"):
        st_opt.cameras.Cameras(cams.names, K, cams.R, cams.t)
    P = cams.projections.copy()
    P[1] = K[1] @ np.concatenate([cams.R[1], cams.t[1][:, None]], 1)
    for suffix in (".npz", ".json"):
        path = tmp_path / f"p{suffix}"
        if suffix == ".npz":
            np.savez(path, projections=P)
        else:
            path.write_text(json.dumps({"projections": P.tolist()}))
        if fx == 0:
            with pytest.raises(st_opt.DataError, match="zero focal length"):
                io.read_calibration(path)
        else:   # P is defined up to scale and sign: the decomposition gives K a positive diagonal
            assert np.all(np.diagonal(io.read_calibration(path).K, axis1=1, axis2=2) > 0)


def test_qualisys_zero_focal_length_is_refused(tmp_path):
    xml = ('<calibration><cameras><camera serial="1"><fov_video left="0" top="0" right="99" bottom="99"/>'
           '<transform x="0" y="0" z="0" r11="1" r12="0" r13="0" r21="0" r22="1" r23="0" r31="0" r32="0" r33="1"/>'
           '<intrinsic focalLengthU="0" focalLengthV="64000" centerPointU="3200" centerPointV="3200" skew="0" '
           'radialDistortion1="0" radialDistortion2="0" radialDistortion3="0" tangentalDistortion1="0" '
           'tangentalDistortion2="0"/></camera></cameras></calibration>')
    (tmp_path / "c.qca.txt").write_text(xml)
    with pytest.raises(st_opt.DataError, match="c.qca.txt.*focal length"):
        io.read_calibration(tmp_path / "c.qca.txt")


def test_booleans_are_not_numbers(data, tmp_path, capsys):
    root = data["root"]
    doc = json.loads((root / "lengths.json").read_text())
    doc["bones"]["RKnee"] = True                                      # would be a 1 mm knee
    (tmp_path / "L.json").write_text(json.dumps(doc))
    code, _, err = _run(_triangulate(data, tmp_path / "r.npz", "--bone-lengths", tmp_path / "L.json"), capsys)
    _refused(code, err, "L.json", "RKnee")
    with pytest.raises(st_opt.DataError, match="number"):
        bone_lengths.load(tmp_path / "L.json")
    P = data["cams"].projections.tolist()
    P[0][2][3] = True
    (tmp_path / "c.json").write_text(json.dumps({"projections": P}))
    with pytest.raises(st_opt.DataError, match="booleans"):
        io.read_calibration(tmp_path / "c.json")
    kp = tmp_path / "kp"
    shutil.copytree(root / "openpose", kp)
    f = sorted((kp / "cam1_json").glob("*.json"))[0]
    doc = json.loads(f.read_text())
    doc["people"][0]["pose_keypoints_2d"][5] = True
    f.write_text(json.dumps(doc))
    with pytest.warns(DataWarning, match="unreadable OpenPose frame file"):
        got = io.read_openpose(kp, cameras=data["cams"], n_keypoints=25)
    assert got.n_people[0, 0] == -1                                    # that file is a missing observation


@pytest.mark.parametrize("field,value,needle", [("skeleton", "coco17", "skeleton 'coco17'"),
                                                ("units", "m", "in 'm'")])
def test_the_lengths_file_must_match_the_skeleton_and_units_of_the_run(data, tmp_path, capsys, field, value, needle):
    doc = json.loads((data["root"] / "lengths.json").read_text())
    doc[field] = value
    (tmp_path / "L.json").write_text(json.dumps(doc))
    code, _, err = _run(_triangulate(data, tmp_path / "r.npz", "--bone-lengths", tmp_path / "L.json"), capsys)
    _refused(code, err, "L.json", needle)
    with pytest.raises(st_opt.DataError, match=needle):
        bone_lengths.load(tmp_path / "L.json").to_array(SKEL, "mm")


def test_text_keypoints_in_an_npz_file_are_a_data_error(tmp_path):
    np.savez(tmp_path / "t.npz", keypoints=np.array([[[["a", "b"]]]]))
    with pytest.raises(st_opt.DataError, match="'keypoints' should hold numbers"):
        io.read_keypoints_npz(tmp_path / "t.npz")


# -- 4. usage errors -------------------------------------------------------------------------
@pytest.mark.parametrize("argv,needle", [
    (["compare", "--methods", ","], "--methods"),
    (["demo", "--virtual", "--sigma", "-3"], "sigma"),
    (["demo", "--virtual", "--frames", "-1"], "n_frames"),
    (["demo", "--virtual", "--seed", "-1"], "seed"),
    (["virtual", "--sigmas", "-1"], "sigmas"),
    (["virtual", "--sigmas", "nan"], "sigmas"),
    (["virtual", "--seed", "-1"], "seed"),
    (["virtual", "--methods", ","], "--methods"),
    (["triangulate", "--n-steps", "1000000"], "n_steps"),
    (["triangulate", "--association-threshold", "-1", "--method", "dlt"], "association_threshold"),
])
def test_usage_errors_are_one_line(data, tmp_path, capsys, argv, needle):
    root = data["root"]
    if argv[0] in ("compare", "triangulate"):
        keypoints = root / ("openpose" if "--association-threshold" in argv else "bal.npz")
        argv = argv + ["--calibration", root / "calib.toml", "--keypoints", keypoints, "--skeleton", "body25b",
                       "--bone-lengths", root / "lengths.json", "--output", tmp_path / f"o.{argv[0][0] == 'c' and 'csv' or 'npz'}"]
    elif argv[0] == "virtual":
        argv = argv + ["--output", tmp_path / "study"]
    code, _, err = _run(argv, capsys)
    _refused(code, err, needle)
    assert not (tmp_path / "study").exists() and not list(tmp_path.glob("o.*"))


# -- 5. st-opt virtual -----------------------------------------------------------------------
_SMALL_STUDY = ["--cameras", "3", "--sigmas", "4", "--layouts", "round", "--frames", "12"]


def test_virtual_with_dlt_only_works(tmp_path, capsys):
    code, _, err = _run(["virtual", "--methods", "dlt", *_SMALL_STUDY, "--output", tmp_path / "s"], capsys)
    assert code == 0, err
    _clean_stderr(err)
    names = sorted(p.name for p in (tmp_path / "s").iterdir())
    assert names == ["bone_metrics.csv", "bone_metrics.md", "fig6_mpjpe.png", "results.csv", "summary.md"]


def test_virtual_replaces_a_previous_run_whole(tmp_path, capsys):
    out = tmp_path / "s"
    assert _run(["virtual", "--methods", "dlt,st", "--n-steps", "1,3", *_SMALL_STUDY, "--output", out], capsys)[0] == 0
    assert (out / "gap_vs_steps.png").exists() and (out / "fig6_outperform.png").exists()
    assert _run(["virtual", "--methods", "dlt", *_SMALL_STUDY, "--output", out], capsys)[0] == 0
    assert not (out / "gap_vs_steps.png").exists() and not (out / "fig6_outperform.png").exists()  # no stale figure
    assert "st1" not in (out / "results.csv").read_text()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_a_virtual_run_that_fails_leaves_the_folder_as_it_was(tmp_path, capsys):
    out = tmp_path / "s"
    assert _run(["virtual", "--methods", "dlt", *_SMALL_STUDY, "--output", out], capsys)[0] == 0
    (out / "notes.txt").write_text("mine")
    before = _digest(out)
    code, _, err = _run(["virtual", "--methods", "dlt,st", *_SMALL_STUDY, "--output", out,
                         "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1"], capsys)
    assert code == 2 and "scheduler" in err
    assert _digest(out) == before and not [p for p in out.iterdir() if p.name.startswith(".")]


# -- 6. processes: signals, pipes, file size limits ---------------------------------------------
def _cli(*args, **kwargs):
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "ST_OPT_THREADS": "2"}
    return subprocess.Popen([sys.executable, "-m", "st_opt.cli", *map(str, args)], env=env, text=True,
                            stderr=subprocess.PIPE, **kwargs)


def test_a_closed_stdout_pipe_is_not_an_error(data, tmp_path):
    out = tmp_path / "r.npz"
    proc = _cli(*_triangulate(data, out, "--method", "dlt"), stdout=subprocess.PIPE)
    proc.stdout.close()                                    # the reader went away (st-opt ... | head -0)
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0, err
    assert "Traceback" not in err and "Broken pipe" not in err and "error" not in err
    assert out.exists()


def test_a_write_beyond_the_file_size_limit_names_the_path_and_leaves_no_temporary_file(data, tmp_path):
    """A full disk (ENOSPC) and a file size limit (EFBIG) fail the same write; the limit is real and portable."""
    out = tmp_path / "r.npz"

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (2000, 2000))       # the result file is about 12 kB
    proc = _cli(*_triangulate(data, out, "--method", "dlt"), stdout=subprocess.PIPE, preexec_fn=limit)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err
    assert "Traceback" not in err
    line = [x for x in err.splitlines() if x.startswith("st-opt: error:")]
    assert len(line) == 1 and str(out) in line[0] and "cannot write" in line[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_sigterm_during_an_atomic_write_leaves_no_temporary_file(tmp_path):
    script = ("import os, signal, sys, time\n"
              "from st_opt.cli._safety import session, Terminated\n"
              "from st_opt.io._atomic import atomic_write\n"
              "with session():\n"
              "    try:\n"
              "        with atomic_write(sys.argv[1]) as fh:\n"
              "            fh.write('partial')\n"
              "            os.kill(os.getpid(), signal.SIGTERM)\n"
              "            time.sleep(30)\n"
              "    except Terminated:\n"
              "        sys.exit(143)\n")
    proc = subprocess.run([sys.executable, "-c", script, str(tmp_path / "r.txt")], capture_output=True, text=True,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=60)
    assert proc.returncode == 143, proc.stderr
    assert list(tmp_path.iterdir()) == []


def _wait_for(proc, needle, timeout=60.0):
    """Read stderr lines until one contains ``needle`` (the run is then busy)."""
    start = time.monotonic()
    seen = []
    while time.monotonic() - start < timeout:
        line = proc.stderr.readline()
        seen.append(line)
        if needle in line:
            return "".join(seen)
        if not line and proc.poll() is not None:
            break
    raise AssertionError("".join(seen))


def test_sigterm_during_a_study_leaves_no_file_and_one_line(tmp_path):
    out = tmp_path / "s"
    proc = _cli("virtual", "--methods", "dlt,st,newton", "--cameras", "3,4,6", "--sigmas", "2,4,6,8",
                "--frames", "400", "--output", out, stdout=subprocess.DEVNULL)
    head = _wait_for(proc, "[1/")                          # the first setting is done: mid-study
    proc.send_signal(signal.SIGTERM)
    err = head + proc.stderr.read()
    assert proc.wait(timeout=120) == 143, err
    assert "Traceback" not in err and "st-opt: terminated" in err
    assert list(out.iterdir()) == []                        # the staging folder is gone, nothing was moved in


_INTERRUPT_TWICE = """
import os, signal, sys, threading, time
from st_opt.cli import main

def interrupt_twice():
    start = time.monotonic()
    while not any(t.name.startswith("st_opt") for t in threading.enumerate()):
        if time.monotonic() - start > 4.0:
            break                         # a solve on the main thread alone (one block per chunk): interrupt it
        time.sleep(0.01)                  # the solver's worker threads have started
    time.sleep(0.3)
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.3)                       # main has returned; Python waits for the busy workers at exit
    os.kill(os.getpid(), signal.SIGINT)

threading.Thread(target=interrupt_twice, daemon=True).start()
sys.exit(main(sys.argv[1:]))
"""


def test_a_second_ctrl_c_prints_no_traceback(data, tmp_path):
    """Ctrl-C while worker threads solve blocks of frames (or, where the solve runs on the main thread, during
    it), then Ctrl-C again while Python waits for them."""
    raw = np.tile(data["raw"], (600, 1, 1, 1))                   # 6000 frames: blocks on 2 threads, seconds of work
    np.savez(tmp_path / "k.npz", keypoints=raw)
    (tmp_path / "interrupt.py").write_text(_INTERRUPT_TWICE)
    root = data["root"]
    proc = subprocess.run([sys.executable, str(tmp_path / "interrupt.py"), *map(str, _triangulate(
        data, tmp_path / "r.npz", "--n-steps", "30", "--bone-lengths", root / "lengths.json",
        keypoints=tmp_path / "k.npz"))], capture_output=True, text=True, timeout=300,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "ST_OPT_THREADS": "2"})
    assert proc.returncode in (130, -signal.SIGINT), proc.stderr
    assert "st-opt: interrupted" in proc.stderr
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr, proc.stderr
    assert not (tmp_path / "r.npz").exists() and not list(tmp_path.glob(".*"))


# -- 7. the API ------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs,needle", [({"seed": -1}, "seed"), ({"n_frames": -5}, "n_frames"),
                                           ({"n_frames": 0}, "n_frames"), ({"seed": 2.5}, "seed"),
                                           ({"distance": 0.0}, "distance"), ({"n_cameras": 1}, "n_cameras"),
                                           ({"sigma": -1.0}, "sigma")])
def test_synthetic_scene_names_the_bad_argument(kwargs, needle):
    with pytest.raises(st_opt.StOptError, match=needle):
        st_opt.synthetic.scene(**kwargs)


def test_n_steps_far_beyond_the_bound_is_refused_at_once():
    problem = st_opt.synthetic.scene(n_frames=2).problem()
    start = time.perf_counter()
    with pytest.raises(st_opt.ProblemError, match="n_steps"):
        st_opt.solve(problem, "st", n_steps=10**6)
    assert time.perf_counter() - start < 5.0              # a refusal, not minutes of SCA


@pytest.mark.parametrize("attack", ["garbage_frames", "one_view", "opposite_cameras", "huge_noise"])
def test_st_never_reports_solved_a_frame_off_its_lengths(attack):
    """Hostile problems for SCA: whatever the data, a frame ``st`` calls solved meets its lengths to 5%."""
    scene = st_opt.synthetic.scene(n_cameras=2 if attack == "opposite_cameras" else 4, sigma=40.0 if attack ==
                                   "huge_noise" else 6.0, n_frames=40, seed=7)
    x = scene.keypoints.copy()
    w = np.ones(x.shape[:-1])
    rng = np.random.default_rng(0)
    if attack == "garbage_frames":
        x[::5] = rng.uniform(-1e4, 1e4, size=x[::5].shape)
    if attack == "one_view":
        w[::3, 1:, ::2] = 0.0
    problem = st_opt.Problem(scene.skeleton, scene.projections, x, w, scene.bone_lengths)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = st_opt.solve(problem, "st")
    solved = np.array([s in (Status.SOLVED, Status.OPTIMAL) for s in res.status])
    rel = st_opt.metrics.relative_bone_errors(scene.skeleton, res.joints, scene.bone_lengths).max(axis=1)
    assert np.all(rel[solved] <= ST_TOLERANCE), rel[solved].max()
    assert np.all(np.isfinite(res.joints[res.frame_ok]) | ~(res.joint_status[res.frame_ok] == "observed")[..., None])
