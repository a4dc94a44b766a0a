"""Result writers: npz, aniposelib CSV and TRC written and read back to 1e-9; atomic writes."""

from __future__ import annotations

import numpy as np
import pytest

import st_opt
from st_opt import io
from st_opt.io._atomic import atomic_write

from conftest import PEER_TRC

SKEL = st_opt.skeletons.get("body25b")


@pytest.fixture()
def poses():
    rng = np.random.default_rng(4)
    X = rng.normal(0, 800.0, (7, SKEL.n_joints, 3)) + np.array([0, 0, 900.0])
    X[3] = np.nan                                                                  # an unsolved frame
    return X


def test_npz_round_trip(tmp_path, poses):
    L = np.abs(np.random.default_rng(1).normal(300, 50, SKEL.n_bones))
    status = ["solved"] * 3 + ["degenerate"] + ["solved"] * 3
    path = io.write_npz(tmp_path / "r.npz", poses, SKEL.names, status, L, "mm", frames=np.arange(10, 17),
                        reprojection_error=np.arange(7.0))
    back = io.read_npz(path)
    np.testing.assert_array_equal(back.joints, poses)                              # bit-exact
    assert back.joint_names == SKEL.names and back.units == "mm"
    assert back.status.tolist() == status
    np.testing.assert_array_equal(back.bone_lengths, L)
    np.testing.assert_array_equal(back.frames, np.arange(10, 17))
    np.testing.assert_array_equal(back.extras["reprojection_error"], np.arange(7.0))


def test_csv_round_trip_in_aniposelib_layout(tmp_path, poses):
    err = np.random.default_rng(2).uniform(0, 9, poses.shape[:2])
    ncams = np.random.default_rng(3).integers(0, 5, poses.shape[:2])
    path = io.write_csv(tmp_path / "r.csv", poses, SKEL.names, err, ncams, frames=np.arange(7), status=["solved"] * 7)
    header = path.read_text().splitlines()[0].split(",")
    assert header[:5] == ["CHip_x", "CHip_y", "CHip_z", "CHip_error", "CHip_ncams"]
    assert header[-2:] == ["fnum", "status"] and len(header) == 5 * SKEL.n_joints + 2
    back = io.read_csv(path)
    assert back.joint_names == SKEL.names
    np.testing.assert_allclose(back.joints, poses, rtol=1e-9, atol=0, equal_nan=True)
    np.testing.assert_allclose(back.extras["error"], err, rtol=1e-9)
    np.testing.assert_array_equal(back.extras["ncams"], ncams)


@pytest.mark.parametrize("axes", ["opensim", "calibration"])
def test_trc_round_trip_in_metres(tmp_path, poses, axes):
    """Written in metres from mm and read back to mm: 1e-9 relative (the unit conversion costs ~1e-16)."""
    path = io.write_trc(tmp_path / "r.trc", poses, SKEL.names, rate=60.0, units="mm", axes=axes)
    trc = io.read_trc(path)
    assert trc.units == "m" and trc.markers == list(SKEL.names) and trc.rate == 60.0
    np.testing.assert_allclose(trc.world("mm", axes=axes), poses, rtol=1e-9, atol=0, equal_nan=True)
    np.testing.assert_allclose(trc.positions, io.trc.to_trc_axes(poses, axes) / 1000.0, rtol=1e-9, equal_nan=True)
    np.testing.assert_allclose(trc.times, np.arange(1, 8) / 60.0, rtol=1e-12)


def test_trc_written_like_pose2sims_is_read_like_it(tmp_path):
    """Our reader reads Pose2Sim's file; written back by us and re-read, the positions agree to 1e-9."""
    ref = io.read_trc(PEER_TRC)
    world = ref.world("mm")
    path = io.write_trc(tmp_path / "copy.trc", world, ref.markers, rate=ref.rate, units="mm")
    again = io.read_trc(path)
    np.testing.assert_allclose(again.positions, ref.positions, rtol=1e-9, atol=1e-12)
    assert again.markers == ref.markers


def test_atomic_write_leaves_the_old_file_on_interruption(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("old content\n")
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(target) as handle:
            handle.write("half of the new")
            raise KeyboardInterrupt
    assert target.read_text() == "old content\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]            # no temporary file left


def test_writers_refuse_bad_input(tmp_path, poses):
    with pytest.raises(st_opt.ProblemError, match="joint_names: expected 22 names"):
        io.write_npz(tmp_path / "r.npz", poses, SKEL.names[:-1])
    with pytest.raises(st_opt.ProblemError, match="units: expected one of"):
        io.write_trc(tmp_path / "r.trc", poses, SKEL.names, units="inch")
    with pytest.raises(st_opt.DataError, match="does not exist"):
        io.write_csv(tmp_path / "no" / "r.csv", poses, SKEL.names)
    assert not any(tmp_path.iterdir())
