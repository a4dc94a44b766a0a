"""Write the notebooks in notebooks/ from the cell sources below (run: python tools/make_notebooks.py).

Keeping the sources here makes notebook diffs readable; the tests execute the .ipynb files.
"""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

NOTEBOOKS = {}

NOTEBOOKS["02_exact_vs_closed_form"] = [
    new_markdown_cell("""# How far is Structural Triangulation from the true optimum?

The paper's closed form (ST, Eq. 14-15) and its Step Constraint Algorithm (SCA) approximate the
KKT conditions of the bone-length-constrained problem. The paper never measured the distance to
the exact optimum. Here the reference is st_opt's `newton`: it maximises the Lagrangian dual, so
whenever it converges to a feasible point the dual value is a lower bound that *certifies* the
point as the global optimum. Frames it cannot certify (the "hard case") are finished by IPOPT.

Data: the paper's virtual cameras (Sec. 4.1) around the bundled real poses, with Gaussian pixel
noise. Units: mm."""),
    new_code_cell("""import numpy as np
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import st_opt
from st_opt.experiments.gap import gap_study
from st_opt.experiments.virtual import format_table

rows = gap_study(cameras=(3, 4, 8), sigmas=(2.0, 6.0, 10.0, 16.0, 20.0), n_steps=(1, 3, 9), n_frames=150, seed=0)
print(format_table(rows, ("cameras", "sigma", "n_steps", "distance_median", "distance_p95", "gap_median",
                          "feasibility_median", "certified_share")))"""),
    new_markdown_cell("""## Distance to the exact optimum against noise

Median over frames of the largest joint distance between ST/SCA and the certified optimum."""),
    new_code_cell("""fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), sharey=True)
for ax, c in zip(axes, (3, 4, 8)):
    for n in (1, 3, 9):
        sel = [r for r in rows if r["cameras"] == c and r["n_steps"] == n]
        ax.plot([r["sigma"] for r in sel], [r["distance_median"] for r in sel], "o-", label=f"{n} step(s)")
    ax.set_title(f"{c} cameras"); ax.set_xlabel("sigma (px)"); ax.set_yscale("log"); ax.grid(alpha=0.3)
axes[0].set_ylabel("median max-joint distance to exact (mm)"); axes[0].legend()
plt.tight_layout()"""),
    new_markdown_cell("""## Objective gap and feasibility against the number of SCA steps

The objective gap (f_ST - f_exact) / |f_exact| can be negative: ST's point violates the bone
lengths, so it can sit below the constrained optimum. Feasibility is the largest bone-length error."""),
    new_code_cell("""fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
for sigma in (2.0, 10.0, 20.0):
    sel = [r for r in rows if r["cameras"] == 4 and r["sigma"] == sigma]
    axes[0].plot([r["n_steps"] for r in sel], [abs(r["gap_median"]) for r in sel], "o-", label=f"sigma={sigma:g}")
    axes[1].plot([r["n_steps"] for r in sel], [r["feasibility_median"] for r in sel], "o-", label=f"sigma={sigma:g}")
axes[0].set_ylabel("|median objective gap|"); axes[1].set_ylabel("median bone-length error (mm)")
for ax in axes:
    ax.set_xlabel("SCA steps (4 cameras)"); ax.set_yscale("log"); ax.grid(alpha=0.3); ax.legend()
plt.tight_layout()"""),
    new_markdown_cell("""## How often is the optimum certified?

The share of frames where the dual bound meets the objective (global optimality proven). The
rest are hard cases: the Lagrangian relaxation has a duality gap there."""),
    new_code_cell("""for c in (3, 4, 8):
    sel = [r for r in rows if r["cameras"] == c and r["n_steps"] == 1]
    print(c, "cameras:", ", ".join(f"sigma {r['sigma']:g}: {r['certified_share']:.0%}" for r in sel))"""),
    new_markdown_cell("""## One frame in detail

`st_opt.compare` runs several methods on one problem and measures each against a reference."""),
    new_code_cell("""scene = st_opt.synthetic.scene(n_cameras=4, layout="round", sigma=10.0, n_frames=1, seed=3)
print(st_opt.compare(scene.problem(), ["dlt", ("st1", "st", {"n_steps": 1}), "st", ("st9", "st", {"n_steps": 9}),
                                       "newton", "ipopt"], reference="newton"))"""),
]


def main():
    out = Path(__file__).resolve().parents[1] / "notebooks"
    out.mkdir(exist_ok=True)
    for name, cells in NOTEBOOKS.items():
        nb = new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                                "language": "python"}})
        nbformat.write(nb, out / f"{name}.ipynb")
        print("wrote", out / f"{name}.ipynb")


if __name__ == "__main__":
    main()
