"""Build the bundled real sample st_opt/data/pose2sim-demo/ from the Pose2Sim demo session.

Run from the project root:  python tools/convert_pose2sim_sample.py [../shared/data/pose2sim-demo]

- calibration/Calib.qca.txt -> Calib.toml (aniposelib/Pose2Sim layout, units mm, OpenCV
  world-to-camera; converted by st_opt.io.read_qca);
- balancing/ and static/ OpenPose folders -> balancing.npz, static.npz: the raw BODY_25B
  detections (F, C, 25, 3: distorted pixels and confidence) of the subject chosen by
  st_opt.io.read_openpose (cross-view agreement; bystanders dropped), camera names and frame
  numbers. float32 pixels: about 1e-4 px, the JSON files hold 3 decimals.
- LICENSE.txt: the source's BSD-3-Clause notice.
"""

import shutil
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from st_opt import io  # noqa: E402

src = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/pose2sim-demo")
out = Path(__file__).resolve().parents[1] / "st_opt" / "data" / "pose2sim-demo"
out.mkdir(exist_ok=True)
cams = io.read_qca(src / "calibration" / "Calib.qca.txt")
io.write_toml(cams, out / "Calib.toml")
for trial in ("balancing", "static"):
    kp = io.read_openpose(src / trial, cameras=cams, n_keypoints=25)
    io.write_keypoints_npz(kp, out / f"{trial}.npz", dtype=np.float32)
    print(f"{trial}: {kp.keypoints.shape}, subject not found in {int(((kp.subject < 0) & (kp.n_people > 0)).sum())} "
          f"view-frames with people")
shutil.copyfile(src / "LICENSE", out / "LICENSE.txt")
print(f"wrote {out}: " + ", ".join(f"{p.name} {p.stat().st_size // 1024} kB" for p in sorted(out.iterdir())))
