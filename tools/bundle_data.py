"""Rebuild the data that ships in the repository from the development data (../shared/data).

Run from the project root:  python tools/bundle_data.py [../shared/data]

Writes, as byte-identical copies of the source files (nothing converted):

- ``st_opt/data/pose2sim-demo/``: the real 4-camera sample of ``st-opt demo`` and of
  ``st-opt demo --export DIR``, in its raw formats: ``Calib.qca.txt`` (Qualisys calibration, mm),
  ``balancing/camN_json/*.json`` (100 frames of OpenPose BODY_25B detections; camera 1 also
  holds 1-2 bystanders and camera 2 one), ``static/camN_json/*.json`` (12 frames of the static trial) and
  ``LICENSE.txt`` (BSD-3-Clause, perfanalytics). From Pose2Sim's demo session S00.
- ``st_opt/data/reference/official-st.npz``: the official implementation's 40 reference cases
  (the development data's ``official-st/vectors.npz``), package data of ``st_opt.testing``.
- ``tests/data/``: what only the tests need: ``pose2sim-output/*.trc`` (Pose2Sim's own triangulations
  of the same session, the independent peer result) and ``LICENSE-pose2sim.txt``.

The README.txt / NOTICE.txt files next to them are written by hand and left alone.
"""

import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
src = Path(sys.argv[1] if len(sys.argv) > 1 else ROOT.parent / "shared" / "data")
demo = src / "pose2sim-demo"
if not demo.is_dir():
    sys.exit(f"{demo}: no such folder (pass the development data folder as the first argument)")

sample = ROOT / "st_opt" / "data" / "pose2sim-demo"
for trial in ("balancing", "static"):
    shutil.rmtree(sample / trial, ignore_errors=True)
    shutil.copytree(demo / trial, sample / trial, copy_function=shutil.copyfile)
shutil.copyfile(demo / "calibration" / "Calib.qca.txt", sample / "Calib.qca.txt")
shutil.copyfile(demo / "LICENSE", sample / "LICENSE.txt")

reference = ROOT / "st_opt" / "data" / "reference"
reference.mkdir(parents=True, exist_ok=True)
shutil.copyfile(src / "official-st" / "vectors.npz", reference / "official-st.npz")

tests = ROOT / "tests" / "data"
(tests / "pose2sim-output").mkdir(parents=True, exist_ok=True)
for name in ("Balancing_for_IK.trc", "Standing_for_Scaling.trc"):
    shutil.copyfile(demo / "pose2sim-output" / name, tests / "pose2sim-output" / name)
shutil.copyfile(demo / "LICENSE", tests / "LICENSE-pose2sim.txt")

for folder in (sample, tests):
    files = [p for p in folder.rglob("*") if p.is_file()]
    print(f"{folder.relative_to(ROOT)}: {len(files)} files, {sum(p.stat().st_size for p in files) // 1024} kB")
