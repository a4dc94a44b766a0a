"""Fuzzing of every file reader with random and truncated inputs: nothing escapes but StOptError.

Bounded (derandomised hypothesis, a few dozen examples per reader) so CI stays fast. A corrupt
OpenPose frame may also be reported by a DataWarning and become a missing observation; that is
the documented behaviour, so warnings are allowed, exceptions other than StOptError are not.
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as hst

from st_opt import StOptError, io

from conftest import BALANCING, QCA, STANDING_TRC, frame_files

FUZZ = dict(max_examples=40, deadline=None, derandomize=True,
            suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """Valid files of each format to mutate: the real Qualisys calibration and Pose2Sim TRC, and the
    TOML and keypoint npz that st_opt writes from the real recording."""
    root = tmp_path_factory.mktemp("sources")
    cams = io.read_qca(QCA)
    return {"toml": io.write_toml(cams, root / "Calib.toml"), "qca": QCA, "trc": STANDING_TRC,
            "npz": io.write_keypoints_npz(io.read_openpose(BALANCING, cameras=cams), root / "balancing.npz",
                                          dtype=np.float32)}


def _only_stopt_errors(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            fn(*args, **kwargs)
        except StOptError:
            pass


def _mutations():
    """Truncations, byte flips, and junk, as (kind, position fraction, byte) triples."""
    return hst.tuples(hst.sampled_from(["truncate", "flip", "insert", "junk"]), hst.floats(0, 1),
                      hst.integers(0, 255), hst.binary(max_size=64))


def _mutate(data: bytes, mutation) -> bytes:
    kind, where, byte, junk = mutation
    i = int(where * len(data))
    if kind == "truncate":
        return data[:i]
    if kind == "flip":
        return data[:i] + bytes([byte]) + data[i + 1:]
    if kind == "insert":
        return data[:i] + junk + data[i:]
    return junk


@pytest.mark.parametrize("source,reader,suffix", [
    ("toml", io.read_toml, ".toml"), ("qca", io.read_qca, ".qca.txt"), ("toml", io.read_calibration, ".toml"),
    ("npz", io.read_keypoints_npz, ".npz"), ("trc", io.read_trc, ".trc"),
], ids=["toml", "qca", "calibration", "keypoints-npz", "trc"])
@settings(**FUZZ)
@given(mutation=_mutations())
def test_calibration_and_npz_readers(tmp_path, sources, source, reader, suffix, mutation):
    path = tmp_path / f"fuzz{suffix}"
    path.write_bytes(_mutate(sources[source].read_bytes(), mutation))
    _only_stopt_errors(reader, path)


@settings(**FUZZ)
@given(mutation=_mutations())
def test_projection_readers(tmp_path, mutation):
    P = np.random.default_rng(0).normal(size=(3, 3, 4))
    good = tmp_path / "good.npz"
    np.savez(good, projections=P)
    for suffix, data in ((".npz", good.read_bytes()), (".json", json.dumps({"projections": P.tolist()}).encode())):
        path = tmp_path / f"fuzz{suffix}"
        path.write_bytes(_mutate(data, mutation))
        _only_stopt_errors(io.read_projections, path)


@settings(**FUZZ)
@given(mutation=_mutations())
def test_result_readers(tmp_path, mutation):
    import st_opt
    skel = st_opt.skeletons.get("h36m")
    X = st_opt.synthetic.base_poses()[:3]
    for suffix in (".npz", ".csv"):
        good = tmp_path / f"good{suffix}"
        if suffix == ".npz":
            io.write_npz(good, X, skel.names, units="mm")
        else:
            io.write_csv(good, X, skel.names)
        reader = io.read_npz if suffix == ".npz" else io.read_csv
        path = tmp_path / f"fuzz{suffix}"
        path.write_bytes(_mutate(good.read_bytes(), mutation))
        _only_stopt_errors(reader, path)


@settings(**FUZZ)
@given(mutation=_mutations())
def test_openpose_reader(tmp_path, mutation):
    root = tmp_path / "kp"
    shutil.rmtree(root, ignore_errors=True)
    frames = frame_files(BALANCING / "cam1_json", 3)[:3]
    for cam in ("cam1_json", "cam2_json"):
        (root / cam).mkdir(parents=True)
        for f in frames:
            (root / cam / f.name).write_bytes(f.read_bytes())
    victim = root / "cam2_json" / frames[1].name
    victim.write_bytes(_mutate(victim.read_bytes(), mutation))
    _only_stopt_errors(io.read_openpose, root)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(doc=hst.recursive(hst.none() | hst.booleans() | hst.floats(allow_nan=True) | hst.integers() | hst.text(max_size=5),
                         lambda kids: hst.lists(kids, max_size=4) | hst.dictionaries(hst.text(max_size=8), kids, max_size=4),
                         max_leaves=20))
def test_openpose_reader_random_json(tmp_path_factory, doc):
    root = tmp_path_factory.mktemp("kpjson")
    for cam in ("a", "b"):
        (root / cam).mkdir()
        (root / cam / "f.0000.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": doc}]}))
        (root / cam / "f.0001.json").write_text(json.dumps(doc))
    _only_stopt_errors(io.read_openpose, root)
