"""A catalogue of bad inputs, for the API and for the command line.

API: every case raises a StOptError subclass whose message names the argument. CLI: every case
exits with code 2 and prints exactly one line on stderr, without a traceback, in a fresh
interpreter (as a user runs it).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import st_opt
from st_opt import StOptError

from conftest import BALANCING, QCA, ROOT, frame_files


def _scene():
    return st_opt.synthetic.scene(4, "round", 2.0, 3, seed=1)


def _api_cases():
    s = _scene()
    skel, P, x, L = s.skeleton, s.projections, s.keypoints, s.bone_lengths
    mk = lambda **kw: st_opt.Problem(**{**dict(skeleton=skel, projections=P, keypoints=x, bone_lengths=L), **kw})
    return [
        ("keypoints", lambda: mk(keypoints=x.astype(str))),
        ("keypoints", lambda: mk(keypoints=np.array([None] * 4, dtype=object))),
        ("projections", lambda: mk(projections=np.full_like(P, np.inf))),
        ("projections", lambda: mk(projections=P[:, :2])),
        ("bone_lengths", lambda: mk(bone_lengths=np.zeros(16))),
        ("bone_lengths", lambda: mk(bone_lengths=-L)),
        ("confidences", lambda: mk(confidences=-np.ones(x.shape[:-1]))),
        ("confidences", lambda: mk(confidences=np.ones((3, 4)))),
        ("parents", lambda: st_opt.Skeleton([1, 0, -1])),
        ("parents", lambda: st_opt.Skeleton([-1, -1, 0])),
        ("parents", lambda: st_opt.Skeleton([-1, 0, 3])),
        ("image_size", lambda: mk(image_size=(0, 100))),
        ("method", lambda: st_opt.solve(mk(), "svd")),
        ("unknown option", lambda: st_opt.solve(mk(), "st", steps=3)),
        ("n_steps", lambda: st_opt.solve(mk(), "st", n_steps=-1)),
        ("threads", lambda: st_opt.solve(mk(), "st", threads="2")),
        ("tol", lambda: st_opt.solve(mk(), "newton", tol=5)),
        ("truth", lambda: st_opt.metrics.mpjpe(np.zeros((2, 3)), np.zeros((2, 4)))),
        ("estimate", lambda: st_opt.metrics.mpjpe(np.zeros((2, 4)), np.zeros((2, 4)))),
        ("n_cameras", lambda: st_opt.synthetic.camera_ring(1)),
        ("layout", lambda: st_opt.synthetic.camera_ring(3, "square")),
        ("sigma", lambda: st_opt.synthetic.add_noise(x, -1.0, np.random.default_rng(0))),
        ("skeleton", lambda: st_opt.skeletons.get("coco18")),
        ("problem", lambda: st_opt.solve(None, "st")),
        ("methods", lambda: st_opt.compare(mk(), [("st",)])),
    ]


@pytest.mark.parametrize("case", range(len(_api_cases())))
def test_api_bad_input(case):
    name, call = _api_cases()[case]
    with pytest.raises(StOptError) as err:
        call()
    assert name in str(err.value), (name, str(err.value))


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "st_opt.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    (root / "truncated.toml").write_text("[cam_01]\nname = \"cam_01\"\nmatrix = [[1, 0")
    (root / "garbage.qca.txt").write_bytes(b"\x00\xff<calibration")
    (root / "empty").mkdir()
    (root / "lengths.json").write_text("{not json")
    (root / "one_cam").mkdir()
    (root / "one_cam" / "cam1_json").mkdir()
    src = frame_files(BALANCING / "cam1_json", 2)[:2]
    for f in src:
        (root / "one_cam" / "cam1_json" / f.name).write_bytes(f.read_bytes())
    return root


CLI_CASES = [
    ("missing calibration", lambda r: ["triangulate", "--calibration", r / "nope.toml", "--keypoints", BALANCING,
                                       "--skeleton", "body25b", "--output", r / "o.npz"], "nope.toml"),
    ("truncated calibration", lambda r: ["triangulate", "--calibration", r / "truncated.toml", "--keypoints",
                                         BALANCING, "--skeleton", "body25b", "--output", r / "o.npz"],
     "truncated.toml"),
    ("garbage qca", lambda r: ["triangulate", "--calibration", r / "garbage.qca.txt", "--keypoints", BALANCING,
                               "--skeleton", "body25b", "--output", r / "o.npz"], "garbage.qca.txt"),
    ("empty keypoint folder", lambda r: ["triangulate", "--calibration", QCA, "--keypoints", r / "empty", "--skeleton",
                                         "body25b", "--output", r / "o.npz"], "empty"),
    ("camera count", lambda r: ["triangulate", "--calibration", QCA, "--keypoints", r / "one_cam", "--skeleton",
                                "body25b", "--output", r / "o.npz"], "camera"),
    ("unknown skeleton", lambda r: ["triangulate", "--calibration", QCA, "--keypoints", BALANCING,
                                    "--skeleton", "body26", "--output", r / "o.npz"], "body26"),
    ("unknown method", lambda r: ["triangulate", "--calibration", QCA, "--keypoints", BALANCING,
                                  "--skeleton", "body25b", "--method", "svd", "--output", r / "o.npz"], "svd"),
    ("bad output folder", lambda r: ["triangulate", "--calibration", QCA, "--keypoints", BALANCING,
                                     "--skeleton", "body25b", "--output", r / "no" / "o.npz"], "does not exist"),
    ("bad output format", lambda r: ["triangulate", "--calibration", QCA, "--keypoints", BALANCING,
                                     "--skeleton", "body25b", "--output", r / "o.xlsx"], ".xlsx"),
    ("corrupt lengths", lambda r: ["triangulate", "--calibration", QCA, "--keypoints", BALANCING,
                                   "--skeleton", "body25b", "--bone-lengths", r / "lengths.json", "--output",
                                   r / "o.npz"], "lengths.json"),
    ("n-steps without steps", lambda r: ["triangulate", "--calibration", QCA, "--keypoints", BALANCING,
                                         "--skeleton", "body25b", "--method", "dlt", "--n-steps", "3", "--output",
                                         r / "o.npz"], "n-steps"),
    ("not a number", lambda r: ["demo", "--virtual", "--frames", "many"], "many"),
    ("missing argument", lambda r: ["compare", "--calibration", QCA], "required"),
    ("unknown command", lambda r: ["triangulte"], "triangulte"),
]


@pytest.mark.parametrize("name,args,fragment", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_cli_bad_input(bad_files, name, args, fragment):
    proc = _cli(*args(bad_files))
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = [l for l in proc.stderr.splitlines() if l.strip() and not l.startswith("st-opt: warning")]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and fragment in lines[0], lines[0]


# A frame of garbage (keypoints of order 1e7 px, NaN and missing values) changes no other frame's result: the
# clause 'independent' of st_opt.testing.check_solver, run for every registered solver in tests/test_solvers_core.py.
