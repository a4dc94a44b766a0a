"""Core benchmark: microseconds per frame of dlt, ls and st (1, 3, 9 steps), batched,
against a per-frame dense ST baseline, with ratios measured in the same run.

    python benchmarks/bench_core.py [--frames 4000] [--repeats 5] [--baseline-frames 200]

The batched solvers run on F virtual frames (17 joints, 4 cameras, 4 px noise);
the dense baseline (benchmarks/dense_reference.py) runs frame by frame on the
first --baseline-frames of them. "solver" is Result.solve_time (the method's
own work); "solve()" is the whole call, with building the Problem and the
shared diagnostics. A speedup is baseline time per frame / method time per
frame, taken in the same repeat; the table shows medians over repeats.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import st_opt  # noqa: E402
from _timing import timed  # noqa: E402
from dense_reference import dense_st_frame  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline-frames", type=int, default=200)
    args = ap.parse_args(argv)

    scene = st_opt.synthetic.scene(n_cameras=4, layout="round", sigma=4.0, n_frames=args.frames, seed=0)
    F = args.frames
    skel = scene.skeleton
    x, P, L = scene.keypoints, scene.projections, scene.bone_lengths
    w = np.ones(x.shape[:-1])
    nb = min(args.baseline_frames, F)
    methods = [("dlt", "dlt", {}), ("ls", "ls", {}), ("st, 1 step", "st", {"n_steps": 1}),
               ("st, 3 steps", "st", {"n_steps": 3}), ("st, 9 steps", "st", {"n_steps": 9})]
    st_opt.solve(st_opt.Problem(skel, P, x[:10], w[:10], L[:10]), "st")            # warm-up (imports, pools)

    # Each repeat times the baseline and then every method, so that every ratio compares
    # timings taken moments apart on this (shared, noisy) machine; medians over repeats.
    base_t, solver_t, total_t = [], {m[0]: [] for m in methods}, {m[0]: [] for m in methods}
    for _ in range(args.repeats):
        base_t.append(timed(lambda: [dense_st_frame(skel.parents, P, x[f], w[f], L[f], 3) for f in range(nb)]) / nb)
        for label, method, opts in methods:
            out = {}

            def call():
                problem = st_opt.Problem(skel, P, x, w, L)      # built inside the timing: nothing cached
                out["res"] = st_opt.solve(problem, method, **opts)
            total_t[label].append(timed(call) / F)
            solver_t[label].append(out["res"].solve_time / F)
    med = statistics.median
    print(f"{F} frames, 17 joints, 4 cameras; dense baseline on {nb} frames; medians of {args.repeats} repeats, "
          f"each timing the baseline and every method in turn")
    print(f"{'method':32s} {'solver us/frame':>16s} {'solve() us/frame':>17s} {'speedup (solve())':>18s} "
          f"{'speedup (solver)':>17s}")
    print(f"{'dense per-frame st (3 steps)':32s} {med(base_t) * 1e6:16.1f} {med(base_t) * 1e6:17.1f} {1.0:17.1f}x")
    rows = []
    for label, _, _ in methods:
        r_total = med([b / t for b, t in zip(base_t, total_t[label])])
        r_solver = med([b / t for b, t in zip(base_t, solver_t[label])])
        rows.append((label, med(solver_t[label]), med(total_t[label]), r_total, r_solver))
        print(f"{label:32s} {med(solver_t[label]) * 1e6:16.1f} {med(total_t[label]) * 1e6:17.1f} "
              f"{r_total:17.1f}x {r_solver:16.1f}x")
    return rows


if __name__ == "__main__":
    main()
