"""``st-opt bench``: per-frame time of each method as a ratio to dlt, measured in one run (paper Table 5)."""

from __future__ import annotations

import os
import platform
import sys

from ..experiments.timing import SDP_FRAMES, SDP_REPEATS


def run(args) -> int:
    from ..experiments.timing import format_timing, timing_rows

    def progress(label, ms):
        print(f"st-opt bench: {label}: {ms:.4g} ms/frame", file=sys.stderr, flush=True)

    threads = None if args.threads == 0 else args.threads
    rows = timing_rows(frames=args.frames, slow_frames=args.slow_frames, repeats=args.repeats, cameras=args.cameras,
                       layout=args.layout, sigma=args.sigma, seed=args.seed, threads=threads, progress=progress)
    print(f"Per-frame time on this machine ({platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"threads={'default' if threads is None else threads}): {args.cameras} cameras ({args.layout}), "
          f"sigma {args.sigma:g} px, 17 joints; median of {args.repeats} runs after one warm-up call; batched "
          f"methods on {args.frames} frames, ipopt on {min(args.frames, args.slow_frames)}, sdp on "
          f"{min(args.frames, args.slow_frames, SDP_FRAMES)} ({min(args.repeats, SDP_REPEATS)} runs)")
    print(format_timing(rows))
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="timing table: per-frame time of each method relative to dlt (Table 5)",
                       description="Time dlt, st (3 and 9 steps), newton, ipopt and sdp on "
                       "virtual data in one run and print per-frame times and their ratios to dlt.")
    p.add_argument("--frames", type=int, default=1000, help="frames of the batched methods (default 1000)")
    p.add_argument("--slow-frames", type=int, default=20,
                   help="frames of the per-frame solvers ipopt and sdp (default 20)")
    p.add_argument("--repeats", type=int, default=5, help="runs per method; the median is reported (default 5)")
    p.add_argument("--cameras", type=int, default=4, help="virtual cameras (default 4)")
    p.add_argument("--layout", choices=("round", "half"), default="round",
                   help="cameras on a full circle around the subject or on a half circle (default round)")
    p.add_argument("--sigma", type=float, default=4.0, help="pixel noise, standard deviation in pixels (default 4)")
    p.add_argument("--seed", type=int, default=0, help="seed of the virtual poses and noise (default 0)")
    p.add_argument("--threads", type=int, default=1,
                   help="threads of the batched solvers (default 1, one core for every method; 0: the library default)")
    p.set_defaults(func=run)
