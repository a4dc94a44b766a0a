"""Build st_opt/data/pose2sim_poses_h36m.npz from the Pose2Sim demo triangulations.

Run from the project root:  python tools/convert_pose2sim_poses.py [tests/data]   (a folder holding pose2sim-output/)

The 21 Pose2Sim markers are mapped onto the 17-joint Human3.6M layout
(learnable-triangulation order):
    Hip (pelvis) = midpoint of RHip and LHip;  Thorax = Neck;
    Spine = midpoint of Hip and Neck;          Nose = Nose;  Head = Head;
    hips, knees, ankles, shoulders, elbows, wrists map one to one.
Then the subject is made rigid: every bone gets its median length over all
frames of both trials, keeping each frame's bone directions and pelvis
position (forward kinematics from the pelvis). Units: millimetres, in
OpenSim axes (X forward, Y up, Z right), as in the source files.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from st_opt import skeletons  # noqa: E402
from st_opt.io.trc import read_trc  # noqa: E402

src = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "tests" / "data")
out = Path(__file__).resolve().parents[1] / "st_opt" / "data" / "pose2sim_poses_h36m.npz"
skel = skeletons.get("h36m")
frames, trials = [], []
for name in ("Balancing_for_IK.trc", "Standing_for_Scaling.trc"):
    trc = read_trc(src / "pose2sim-output" / name)
    scale = {"m": 1000.0, "mm": 1.0}[trc.units]
    m = {k: trc.positions[:, i] * scale for i, k in enumerate(trc.markers)}
    hip = 0.5 * (m["RHip"] + m["LHip"])
    joint = {"Hip": hip, "Thorax": m["Neck"], "Spine": 0.5 * (hip + m["Neck"])}
    for k in ("RAnkle", "RKnee", "RHip", "LHip", "LKnee", "LAnkle", "Head", "Nose", "RWrist", "RElbow",
              "RShoulder", "LShoulder", "LElbow", "LWrist"):
        joint[k] = m[k]
    frames.append(np.stack([joint[k] for k in skel.names], axis=1))
    trials += [name.split("_")[0].lower()] * len(trc.times)
X = np.concatenate(frames)
assert np.all(np.isfinite(X))
lengths = np.median(skel.bone_lengths(X), axis=0)
b = skel.bone_vectors(X)
b *= (lengths / np.linalg.norm(b, axis=-1))[..., None]
rigid = skel.joints_from_bones(X[:, skel.root], b)
np.savez_compressed(out, joints=rigid.astype(np.float64), bone_lengths=lengths, joint_names=np.array(skel.names),
                    trial=np.array(trials), units=np.array("mm"), axes=np.array("OpenSim: X forward, Y up, Z right"))
print(f"wrote {out}: {rigid.shape[0]} poses; lengths (mm) {np.round(lengths, 1).tolist()}")
