"""Robust pixel losses against gross detector outliers: MPJPE of ipopt with each objective.

    python benchmarks/bench_objectives.py [--frames 200] [--cameras 6] [--outliers 0.10] [--seeds 0 1 2]

Virtual data (the paper's ring of cameras, 4 px noise, true bone lengths) with a share of
observations replaced by gross errors (``st_opt.synthetic.add_outliers``: far points and left/right
swaps). Each objective is solved by ipopt on the same data; the table gives MPJPE (mm) and its
ratio to the default (algebraic, Eq. 4) objective. Not a timing benchmark: accuracy, run on demand
because it solves a few hundred NLPs.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

import st_opt
from st_opt.objectives import Reprojection


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--cameras", type=int, default=6)
    ap.add_argument("--outliers", type=float, default=0.10)
    ap.add_argument("--sigma", type=float, default=4.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args(argv)
    objectives = {"algebraic (default)": "algebraic", "reprojection (linear)": Reprojection(),
                  "huber, f_scale 5 px": Reprojection("huber", 5.0), "soft_l1, f_scale 5 px": Reprojection("soft_l1", 5.0),
                  "cauchy, f_scale 5 px": Reprojection("cauchy", 5.0)}
    warnings.simplefilter("ignore")
    errors = {k: [] for k in objectives}
    for seed in args.seeds:
        scene = st_opt.synthetic.scene(args.cameras, "round", args.sigma, args.frames, seed=seed)
        x, _ = st_opt.synthetic.add_outliers(scene.keypoints, scene.skeleton, args.outliers,
                                             np.random.default_rng(seed))
        for name, objective in objectives.items():
            problem = st_opt.Problem(scene.skeleton, scene.projections, x, bone_lengths=scene.bone_lengths,
                                     objective=objective)
            res = st_opt.solve(problem, "ipopt")
            ok = res.frame_ok
            errors[name].append(st_opt.metrics.mpjpe(res.joints[ok], scene.joints[ok]))
    base = np.mean(errors["algebraic (default)"])
    print(f"{args.cameras} cameras, {args.frames} frames x {len(args.seeds)} seeds, sigma {args.sigma:g} px, "
          f"{args.outliers:.0%} gross outliers; ipopt with true bone lengths")
    print(f"{'objective':24s} {'MPJPE (mm)':>11s} {'per seed':>24s} {'x default':>10s}")
    for name, values in errors.items():
        print(f"{name:24s} {np.mean(values):11.2f} {', '.join(f'{v:.1f}' for v in values):>24s} "
              f"{np.mean(values) / base:10.3f}")


if __name__ == "__main__":
    main()
