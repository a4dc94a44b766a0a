"""Core benchmark: microseconds per frame of dlt, ls and st (1, 3, 9 steps), batched,
against a per-frame dense ST baseline, with ratios measured in the same run.

    python benchmarks/bench_core.py [--frames 4000] [--repeats 5] [--baseline-frames 200]

The batched solvers run on F virtual frames (17 joints, 4 cameras, 4 px noise);
the dense baseline (benchmarks/dense_reference.py) runs frame by frame on the
first --baseline-frames of them. Each figure is the median of --repeats runs.
"speedup" is baseline time per frame / method time per frame, both from this run.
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
from dense_reference import dense_st_frame  # noqa: E402


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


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
    base = median_time(lambda: [dense_st_frame(skel.parents, P, x[f], w[f], L[f], 3) for f in range(nb)],
                       max(1, args.repeats // 2)) / nb

    rows = [("dense per-frame st (3 steps)", base, base)]
    for label, method, opts in [("dlt", "dlt", {}), ("ls", "ls", {}), ("st, 1 step", "st", {"n_steps": 1}),
                                ("st, 3 steps", "st", {"n_steps": 3}), ("st, 9 steps", "st", {"n_steps": 9})]:
        solver_times = []

        def call():
            problem = st_opt.Problem(skel, P, x, w, L)      # built inside the timing: nothing cached
            res = st_opt.solve(problem, method, **opts)
            solver_times.append(res.solve_time)
        total = median_time(call, args.repeats) / F
        rows.append((label, statistics.median(solver_times) / F, total))

    print(f"{F} frames, 17 joints, 4 cameras; dense baseline on {nb} frames; median of {args.repeats} runs")
    print(f"{'method':32s} {'solver us/frame':>16s} {'solve() us/frame':>17s} {'speedup (solve())':>18s}")
    for label, solver, total in rows:
        print(f"{label:32s} {solver * 1e6:16.1f} {total * 1e6:17.1f} {base / total:17.1f}x")
    return rows


if __name__ == "__main__":
    main()
