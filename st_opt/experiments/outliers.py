"""Robust solving against injected outliers, on the virtual data.

    python -m st_opt.experiments.outliers [--frames 500] [--fraction 0.1] [--sigma 4] [--seed 11]

For each camera setup, 10% of observations (``--fraction``) are replaced by a far point or a
left/right swap (:func:`st_opt.synthetic.add_outliers`), and it prints the MPJPE (mm) of ``st``
on the clean data, of plain ``st`` on the corrupted data, of ``st`` with ``robust=True``, and of
an oracle (``newton`` told which observations are outliers), with the robust / clean ratio and
the share of outliers rejected and of good observations lost.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from .. import metrics, synthetic
from ..formulations.problem import Problem
from ..drivers import solve

__all__ = ["outlier_rows"]

SETUPS = ((4, "round"), (4, "half"), (6, "round"), (6, "half"), (8, "round"), (10, "round"))


def outlier_rows(setups=SETUPS, frames: int = 500, fraction: float = 0.10, sigma: float = 4.0, seed: int = 11):
    """One dict per (cameras, layout) with the MPJPEs and rejection shares described above."""
    rows = []
    for cameras, layout in setups:
        scene = synthetic.scene(cameras, layout, sigma, frames, seed=seed)
        x, outlier = synthetic.add_outliers(scene.keypoints, scene.skeleton, fraction, np.random.default_rng(seed + 1))
        problem = Problem(scene.skeleton, scene.projections, x, bone_lengths=scene.bone_lengths)
        oracle = Problem(scene.skeleton, scene.projections, x, (~outlier).astype(float), scene.bone_lengths)
        err = lambda r: metrics.mpjpe(r.joints, scene.joints)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            clean = err(solve(scene.problem(), "st"))
            plain = err(solve(problem, "st"))
            res = solve(problem, "st", robust=True)
            best = err(solve(oracle, "newton"))
        kept = res.extras["inliers"]
        rows.append({"cameras": cameras, "layout": layout, "outliers": float(outlier.mean()), "clean": clean,
                     "plain": plain, "robust": err(res), "oracle": best, "robust_over_clean": err(res) / clean,
                     "rejected": float((outlier & ~kept).sum() / outlier.sum()),
                     "good_lost": float((~outlier & ~kept).sum() / (~outlier).sum())})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--fraction", type=float, default=0.10)
    ap.add_argument("--sigma", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args(argv)
    from .virtual import format_table
    rows = outlier_rows(frames=args.frames, fraction=args.fraction, sigma=args.sigma, seed=args.seed)
    print(f"{args.fraction:.0%} outliers (far points or left/right swaps), {args.sigma:g} px noise, "
          f"{args.frames} frames; MPJPE in mm")
    print(format_table(rows, ("cameras", "layout", "outliers", "clean", "plain", "robust", "oracle",
                              "robust_over_clean", "rejected", "good_lost")))


if __name__ == "__main__":
    main()
