"""How closely st_opt reproduces the official implementation's outputs, and how the exact solvers agree.

    python tools/official_agreement.py [path/to/vectors.npz]     (default: the bundled cases,
                                                                  st_opt/data/reference/official-st.npz)

Prints, over every case of the file: the worst relative error ||x - x_official|| / ||x_official|| of
``st`` (interpolation="length", the case's n_steps) and ``ls``; and the largest joint distance
between ``ipopt`` and certified ``newton`` (mm), with both solvers' worst KKT stationarity and
feasibility.
"""

import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import st_opt  # noqa: E402
from st_opt.testing import read_official  # noqa: E402

path = sys.argv[1] if len(sys.argv) > 1 else None
_, _, cases = read_official(path)
skel = st_opt.skeletons.get("h36m-root-first")
rel = lambda x, y: float(np.linalg.norm(x - y) / np.linalg.norm(y))
worst = {"st": 0.0, "ls": 0.0, "distance": 0.0, "stationarity": 0.0, "feasibility": 0.0}
certified = 0
warnings.simplefilter("ignore")
for case in cases:
    g = case.__getitem__
    problem = st_opt.Problem(skel, g("projections"), g("keypoints_2d"), g("confidences"), g("bone_lengths"))
    worst["st"] = max(worst["st"], rel(st_opt.solve(problem, "st", n_steps=int(g("n_steps")), interpolation="length",
                                                     max_violation=np.inf).joints, g("x_st")))
    worst["ls"] = max(worst["ls"], rel(st_opt.solve(problem, "ls").joints, g("x_ls")))
    ip, nw = st_opt.solve(problem, "ipopt"), st_opt.solve(problem, "newton")
    certified += bool(nw.certified)
    worst["distance"] = max(worst["distance"], float(np.abs(ip.joints - nw.joints).max()))
    worst["stationarity"] = max(worst["stationarity"], ip.kkt.stationarity, nw.kkt.stationarity)
    worst["feasibility"] = max(worst["feasibility"], ip.kkt.feasibility, nw.kkt.feasibility)
print(f"{len(cases)} cases of {path or 'st_opt/data/reference/official-st.npz'}")
print(f"st vs official: worst relative error {worst['st']:.2e}; ls: {worst['ls']:.2e}")
print(f"newton certified {certified}/{len(cases)}; ipopt vs newton: max joint distance {worst['distance']:.2e} mm, "
      f"worst stationarity {worst['stationarity']:.1e}, worst feasibility {worst['feasibility']:.1e} mm")
