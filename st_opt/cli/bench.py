"""``st-opt bench``: per-frame time of the fast methods against a tight dense per-frame ST, in one run."""

from __future__ import annotations

import os
import platform
import sys


def hardware() -> str:
    """The CPU model and core count, in one phrase (from /proc/cpuinfo where there is one)."""
    model = ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model or platform.processor() or platform.machine()}, {os.cpu_count()} cores"


def run(args) -> int:
    from ..experiments.timing import format_speed, four_ratios, speed_rows

    def progress(label, us):
        print(f"st-opt bench: {label}: {us:.4g} us/frame", file=sys.stderr, flush=True)

    threads = None if args.threads == 0 else args.threads
    rows = speed_rows(frames=args.frames, one_frame_calls=args.one_frame_calls, dense_frames=args.dense_frames,
                      slow_frames=args.slow_frames, repeats=args.repeats, cameras=args.cameras, layout=args.layout,
                      sigma=args.sigma, seed=args.seed, threads=threads, progress=progress)
    print(f"Per-frame time on {hardware()} (threads={'default' if threads is None else threads}): "
          f"{args.cameras} cameras ({args.layout}), sigma {args.sigma:g} px, 17 joints; whole solve(Problem(...)) "
          f"calls (FrameSolver rows: whole FrameSolver calls; kernel rows: the compiled kernel alone), medians of "
          f"{args.repeats} repeats after a warm-up; x dense = time / the dense ST's time in the same repeat (dense: "
          f"numpy, one frame at a time, BLAS on one thread)")
    print(format_speed(rows))
    for line in four_ratios(rows):
        print(line)
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="timing table: the fast methods against a dense per-frame ST",
                       description="Time st, dlt, newton (batched and one frame at a time) and ipopt against a "
                       "plain numpy per-frame dense ST, in one run, and print per-frame times and their ratios.")
    p.add_argument("--frames", type=int, default=4000, help="frames of the batched calls (default 4000)")
    p.add_argument("--one-frame-calls", type=int, default=200,
                   help="single-frame calls per one-frame path and repeat (default 200)")
    p.add_argument("--dense-frames", type=int, default=200, help="frames of the dense baseline per repeat (default 200)")
    p.add_argument("--slow-frames", type=int, default=32,
                   help="frames of the ipopt calls (default 32: two of its batches of 16)")
    p.add_argument("--repeats", type=int, default=5, help="repeats; medians are reported (default 5)")
    p.add_argument("--cameras", type=int, default=4, help="virtual cameras (default 4)")
    p.add_argument("--layout", choices=("round", "half"), default="round",
                   help="cameras on a full circle around the subject or on a half circle (default round)")
    p.add_argument("--sigma", type=float, default=4.0, help="pixel noise, standard deviation in pixels (default 4)")
    p.add_argument("--seed", type=int, default=0, help="seed of the virtual poses and noise (default 0)")
    p.add_argument("--threads", type=int, default=0,
                   help="threads of the batched calls (default 0: the library default, all cores up to 8)")
    p.set_defaults(func=run)
