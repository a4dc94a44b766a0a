"""C3D output (ezc3d): written, read back with ezc3d equal to the npz output, readable by a second library."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt import io
from st_opt.cli import main
from st_opt.exceptions import DataError, ProblemError

from conftest import ROOT

SKEL = st_opt.skeletons.get("body25b")
DEMO = ROOT / "st_opt" / "data" / "pose2sim-demo"


@pytest.fixture()
def poses():
    rng = np.random.default_rng(7)
    X = rng.normal(0, 800.0, (6, SKEL.n_joints, 3)) + np.array([0, 0, 900.0])
    X[2] = np.nan                                   # an unsolved frame
    X[4, 3] = np.nan                                # one unsolved joint
    return X


def test_round_trip_equals_the_float32_joints(tmp_path, poses):
    """C3D stores 32-bit floats: the points read back are np.float32(joints), bit for bit; NaN stays NaN."""
    path = io.write_c3d(tmp_path / "r.c3d", poses, SKEL.names, rate=50.0, units="mm", frames=np.arange(10, 16))
    back = io.read_c3d(path)
    assert back.joint_names == SKEL.names and back.units == "mm" and back.extras["rate"] == 50.0
    np.testing.assert_array_equal(back.frames, np.arange(10, 16))
    np.testing.assert_array_equal(back.joints, poses.astype(np.float32).astype(float))    # NaN == NaN here
    assert np.isnan(back.joints[2]).all() and np.isnan(back.joints[4, 3]).all()
    assert np.isfinite(np.delete(back.joints[4], 3, axis=0)).all()
    assert [p.name for p in tmp_path.iterdir()] == ["r.c3d"]                            # no temporary left


def test_missing_frames_are_invalid_records(tmp_path, poses):
    """A C3D file has one record per frame: frame numbers with a gap give invalid points in between."""
    frames = np.array([0, 1, 2, 5, 6, 7])
    back = io.read_c3d(io.write_c3d(tmp_path / "r.c3d", poses, SKEL.names, frames=frames))
    np.testing.assert_array_equal(back.frames, np.arange(8))
    assert np.isnan(back.joints[[3, 4]]).all()
    np.testing.assert_array_equal(back.joints[frames], poses.astype(np.float32).astype(float))


def test_a_second_library_reads_the_same_points(tmp_path, poses):
    """The pure-Python ``c3d`` package (another implementation of the format) reads labels, rate, units,
    first frame and the float32 points of the file ezc3d wrote; invalid points have residual -1."""
    import c3d
    path = io.write_c3d(tmp_path / "r.c3d", poses, SKEL.names, rate=60.0, units="mm", frames=np.arange(3, 9))
    with open(path, "rb") as handle, warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)                                   # "no analog data"
        reader = c3d.Reader(handle)
        assert [str(s).strip() for s in reader.point_labels] == list(SKEL.names)
        assert reader.point_rate == 60.0 and reader.first_frame == 4                    # C3D counts from 1
        assert reader.get("POINT:UNITS").string_value.strip() == "mm"
        frames = [points for _, points, _ in reader.read_frames()]
    data = np.stack(frames)                                                              # (F, J, 5)
    valid = data[..., 3] >= 0
    np.testing.assert_array_equal(valid, np.isfinite(poses).all(-1))
    np.testing.assert_array_equal(data[..., :3][valid], poses.astype(np.float32)[valid])


@pytest.mark.parametrize("kwargs, message", [
    ({"frames": np.arange(65530, 65536)}, "frames 0..65534"),
    ({"frames": np.array([0, 1, 1, 2, 3, 4])}, "increasing frame numbers"),
    ({"rate": 0.0}, "positive frame rate"),
])
def test_what_c3d_cannot_hold_is_refused(tmp_path, poses, kwargs, message):
    """ezc3d would wrap a first frame past 65535 (or drop the frames past it) without a word: refused."""
    with pytest.raises(ProblemError, match=message):
        io.write_c3d(tmp_path / "r.c3d", poses, SKEL.names, **kwargs)
    assert not list(tmp_path.iterdir())


def test_unreadable_c3d_files_are_data_errors(tmp_path, poses):
    """Cut anywhere (ezc3d alone reads a cut data section as fewer frames, and crashes on some cuts of the
    parameter section), text, or missing: a DataError naming the file, and the process lives on."""
    good = io.write_c3d(tmp_path / "good.c3d", poses, SKEL.names).read_bytes()
    for cut in range(0, len(good), 64):
        if len(good) - cut < 512:                        # the last block is padding: the data is complete
            break
        (tmp_path / "cut.c3d").write_bytes(good[:cut])
        with pytest.raises(DataError, match="cut.c3d: (not a C3D file|truncated C3D file)"):
            io.read_c3d(tmp_path / "cut.c3d")
    (tmp_path / "text.c3d").write_text("not a c3d file\n" * 40)
    with pytest.raises(DataError, match="not a C3D file"):
        io.read_c3d(tmp_path / "text.c3d")
    with pytest.raises(DataError, match="no such C3D file"):
        io.read_c3d(tmp_path / "missing.c3d")


def test_cli_c3d_output_equals_its_npz_output(tmp_path, capsys):
    """st-opt triangulate on the bundled real sample, once to .npz and once to .c3d: the c3d file read back
    with ezc3d holds the npz joints as float32 exactly, with the skeleton's labels, the units and the rate."""
    common = ["triangulate", "--calibration", str(DEMO / "Calib.qca.txt"), "--keypoints", str(DEMO / "balancing"),
              "--skeleton", "body25b", "--bone-lengths-from", str(DEMO / "static"), "--rate", "30"]
    assert main(common + ["--output", str(tmp_path / "r.npz")]) == 0
    assert main(common + ["--output", str(tmp_path / "r.c3d")]) == 0
    assert "wrote" in capsys.readouterr().out
    npz = io.read_npz(tmp_path / "r.npz")
    c3d = io.read_c3d(tmp_path / "r.c3d")
    assert c3d.joint_names == npz.joint_names == SKEL.names
    assert c3d.units == npz.units == "mm" and c3d.extras["rate"] == 30.0
    np.testing.assert_array_equal(c3d.frames, npz.frames)
    assert np.isfinite(npz.joints).mean() > 0.9
    np.testing.assert_array_equal(c3d.joints, npz.joints.astype(np.float32).astype(float))
