"""The issue's acceptance numbers on the real Pose2Sim recording, through the command line.

``st-opt triangulate --calibration Calib.qca.txt --keypoints balancing --skeleton body25b
--bone-lengths-from static --method st`` (and ``--method dlt``) on the bundled raw sample
(st_opt/data/pose2sim-demo, what ``st-opt demo --export`` writes):

- all 100 frames, the body joints complete in at least 98;
- MBLS of st at most 0.1 x that of dlt;
- median reprojection error of st at most 3 px above dlt's;
- median distance to Pose2Sim's own triangulation (Balancing_for_IK.trc in tests/data) at most 40 mm after a rigid
  alignment (rotation + translation, least squares over all markers and frames).

The bounds are the issue's requirements, not tolerances; the peer result is independent (Pose2Sim's
own pipeline: its association, its triangulation, its filtering).
"""

from __future__ import annotations

import numpy as np
import pytest

from st_opt import io, metrics, skeletons
from st_opt.cli import main

from conftest import BALANCING, PEER_TRC, QCA, STATIC

SKEL = skeletons.get("body25b")


def _triangulate(tmp_path, method):
    out = tmp_path / f"{method}.npz"
    code = main(["triangulate", "--calibration", str(QCA), "--keypoints", str(BALANCING), "--skeleton", "body25b",
                 "--bone-lengths-from", str(STATIC), "--method", method, "--output", str(out)])
    assert code == 0
    return io.read_npz(out)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("real")
    return {m: _triangulate(tmp, m) for m in ("dlt", "st")}


def _rigid_alignment(A, B):
    """Rotation R and translation t minimising sum |R a + t - b|^2 (Kabsch), for (N, 3) arrays."""
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca


def test_all_frames_and_complete_body_joints(runs):
    st = runs["st"]
    assert st.joints.shape == (100, SKEL.n_joints, 3) and st.status.shape == (100,)
    complete = np.all(np.isfinite(st.joints), axis=(1, 2)) & (st.extras["ncams"] >= 2).all(axis=1)
    assert complete.sum() >= 98


def test_bone_lengths_are_stable(runs):
    st, dlt = (metrics.mbls(SKEL, runs[m].joints) for m in ("st", "dlt"))
    assert st <= 0.1 * dlt, (st, dlt)


def test_reprojection_error_close_to_dlt(runs):
    st, dlt = (np.median(runs[m].extras["reprojection_error"]) for m in ("st", "dlt"))
    assert st <= dlt + 3.0, (st, dlt)


def test_close_to_pose2sims_triangulation(runs):
    trc = io.read_trc(PEER_TRC)
    peer = trc.world("mm", axes="opensim")                                   # (100, 21, 3)
    idx = [SKEL.joint_index(m) for m in trc.markers]
    ours = runs["st"].joints[:, idx]
    ok = np.all(np.isfinite(ours), axis=2) & np.all(np.isfinite(peer), axis=2)
    R, t = _rigid_alignment(ours[ok], peer[ok])
    dist = np.linalg.norm(ours[ok] @ R.T + t - peer[ok], axis=1)
    assert np.median(dist) <= 40.0, np.median(dist)
    assert abs(np.linalg.det(R) - 1) < 1e-9 and np.degrees(np.arccos((np.trace(R) - 1) / 2)) < 5.0  # same frame


def test_written_bone_lengths_are_the_constraints(runs):
    """st holds every bone within the SCA's accuracy of the lengths written next to the output."""
    st = runs["st"]
    L = SKEL.bone_lengths(st.joints)
    med = np.median(np.abs(L - st.bone_lengths), axis=0)
    assert med.max() < 5.0                                                   # mm, median over frames per bone
