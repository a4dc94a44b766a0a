"""What ``st``'s length check (``max_violation``) changes on the bundled real recording, and what it costs.

    python benchmarks/bench_st_lengths.py [--repeats 7] [--n-steps 3]

The bundled Pose2Sim sample (100 frames, 4 cameras, BODY_25B) with the static trial's lengths
(DLT, per-bone median, mirrored average), as ``st-opt demo`` solves it. For ``st`` with its
defaults (``max_violation=0.05``, ``fallback="newton"``) and with the check off
(``max_violation=inf``: SCA's result, as the official code returns it), it prints:

- the share of frames whose SCA result misses a given length by more than 5%, i.e. the frames
  re-solved by newton (``extras["fallback"]``);
- the largest relative bone-length error of a frame reported ``solved`` or ``optimal``,
  measured from the returned joints;
- the time of the whole ``solve()`` call, median of --repeats, and the ratio of the two,
  taken in the same repeat (this 2-core machine is shared and noisy).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import st_opt  # noqa: E402
from _timing import timed  # noqa: E402
from st_opt.experiments.real_sample import sample_files  # noqa: E402
from st_opt.result import Status  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--n-steps", type=int, default=3)
    args = ap.parse_args(argv)
    files = sample_files()
    static = st_opt.io.load_recording(files["calibration"], files["static"], "body25b")
    skel = static.skeleton
    L = st_opt.bone_lengths.from_static(skel, static.cameras.projections, static.keypoints, static.confidences,
                                        static.units).to_array(skel)
    rec = st_opt.io.load_recording(static.cameras, files["balancing"], "body25b")
    warnings.simplefilter("ignore")
    runs = {"checked": {}, "unchecked": {"max_violation": np.inf}}
    for opts in runs.values():                                            # warm-up (newton, IPOPT compile)
        st_opt.solve(rec.problem(L), "st", n_steps=args.n_steps, **opts)
    times = {k: [] for k in runs}
    for _ in range(args.repeats):
        for name, opts in runs.items():
            times[name].append(timed(lambda: st_opt.solve(rec.problem(L), "st", n_steps=args.n_steps, **opts)))
    med = statistics.median
    print(f"bundled real recording: {rec.n_frames} frames, {rec.cameras.n_cameras} cameras, static-trial lengths "
          f"({rec.units}); st with {args.n_steps} steps; medians of {args.repeats} repeats (whole solve() calls)")
    for name, opts in runs.items():
        res = st_opt.solve(rec.problem(L), "st", n_steps=args.n_steps, **opts)
        solved = np.array([s in (Status.SOLVED, Status.OPTIMAL) for s in res.status])
        rel = st_opt.metrics.relative_bone_errors(skel, res.joints, L).max(axis=1)
        label = "max_violation=0.05 (default)" if name == "checked" else "max_violation=inf (no check)"
        print(f"{label:30s} re-solved by newton: {res.extras['fallback'].mean():6.1%}   solved/optimal: "
              f"{solved.sum():3d}   worst bone of a solved frame: {100 * rel[solved].max():7.2f} %   "
              f"time: {med(times[name]) * 1e3:7.1f} ms")
    ratio = med([a / b for a, b in zip(times["checked"], times["unchecked"])])
    print(f"time with the check / without (same repeat): {ratio:.2f}x")


if __name__ == "__main__":
    main()
