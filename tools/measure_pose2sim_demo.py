"""The issue's acceptance numbers on the real Pose2Sim recording, measured through the command line.

Run from the project root:
    python tools/measure_pose2sim_demo.py [SAMPLE] [--methods dlt,st] [extra st-opt args]

SAMPLE: a folder holding Calib.qca.txt (or calibration/Calib.qca.txt), balancing/ and static/, as written by
``st-opt demo --export SAMPLE`` (default: the bundled sample); Pose2Sim's Balancing_for_IK.trc is read from
SAMPLE/pose2sim-output/ if there, else from tests/data/pose2sim-output/.

Runs `st-opt triangulate ... --method dlt`, `... --method st` and, when registered, `--method newton`
(npz outputs in a temporary folder)
and prints, per method: frames, frames whose body joints are complete (every joint finite and seen by
>= 2 views), MBLS (mm), median reprojection error (px), and the median distance (mm) to Pose2Sim's
own triangulation pose2sim-output/Balancing_for_IK.trc after a rigid alignment (Kabsch, least squares
over all markers and frames).
"""

import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
MBLS_NOTE = ("MBLS: sqrt of the mean over bones of each bone's length variance over the frames where it is finite "
             "(st_opt.metrics.mbls when no joint is NaN)")
from st_opt import available_solvers, io, skeletons  # noqa: E402
from st_opt.cli import main  # noqa: E402

from st_opt.experiments.real_sample import sample_files  # noqa: E402

given = len(sys.argv) > 1 and not sys.argv[1].startswith("--")
src = Path(sys.argv[1]) if given else sample_files()["calibration"].parent
extra = sys.argv[2:] if given else sys.argv[1:]
calibration = next(p for p in (src / "Calib.qca.txt", src / "calibration" / "Calib.qca.txt") if p.exists())
peer_file = src / "pose2sim-output" / "Balancing_for_IK.trc"
if not peer_file.exists():
    peer_file = Path(__file__).resolve().parents[1] / "tests" / "data" / "pose2sim-output" / "Balancing_for_IK.trc"
skel = skeletons.get("body25b")
trc = io.read_trc(peer_file)
peer = trc.world("mm", axes="opensim")
idx = [skel.joint_index(m) for m in trc.markers]
rows = {}
with tempfile.TemporaryDirectory() as tmp:
    methods = [m for m in ("dlt", "st", "newton") if m in available_solvers()]
    if "--methods" in extra:
        i = extra.index("--methods")
        methods, extra = extra[i + 1].split(","), extra[:i] + extra[i + 2:]
    for method in methods:
        out = Path(tmp) / f"{method}.npz"
        args = ["triangulate", "--calibration", str(calibration), "--keypoints",
                str(src / "balancing"), "--skeleton", "body25b", "--bone-lengths-from", str(src / "static"),
                "--method", method, "--output", str(out), *extra]
        print("+ st-opt " + " ".join(args))
        if main(args) != 0:
            sys.exit(2)
        res = io.read_npz(out)
        X = res.joints[:, idx]
        ok = np.all(np.isfinite(X), axis=2) & np.all(np.isfinite(peer), axis=2)
        A, B = X[ok], peer[ok]
        ca, cb = A.mean(0), B.mean(0)
        U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
        R = Vt.T @ np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
        dist = np.linalg.norm((A - ca) @ R.T + cb - B, axis=1)
        complete = np.all(np.isfinite(res.joints), axis=(1, 2)) & (res.extras["ncams"] >= 2).all(axis=1)
        lengths = skel.bone_lengths(res.joints)                # MBLS over the frames where a bone is finite
        mbls = float(np.sqrt(np.nanmean(np.nanvar(lengths, axis=0))))
        rows[method] = (len(res.joints), int(complete.sum()), mbls,
                        float(np.median(res.extras["reprojection_error"])), float(np.median(dist)))
print(f"\n{'method':>6} {'frames':>6} {'complete':>8} {'MBLS mm':>8} {'reproj px':>9} {'to Pose2Sim mm':>14}")
for m, (F, c, mb, rp, d) in rows.items():
    print(f"{m:>6} {F:6d} {c:8d} {mb:8.3f} {rp:9.2f} {d:14.1f}")
print(MBLS_NOTE)
print(f"MBLS st / dlt = {rows['st'][2] / rows['dlt'][2]:.4f};  reprojection st - dlt = "
      f"{rows['st'][3] - rows['dlt'][3]:+.2f} px")
