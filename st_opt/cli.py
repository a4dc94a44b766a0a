"""The ``st-opt`` command line: a thin layer over the library.

Errors the library raises on purpose (:class:`~st_opt.StOptError`) and missing
files print one line on stderr and exit with code 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys

from .exceptions import StOptError

__all__ = ["main"]


def _cmd_demo(args) -> int:
    from .experiments.virtual import evaluate_setting, format_table
    rows = evaluate_setting(args.layout, args.cameras, args.sigma, n_frames=args.frames, seed=args.seed,
                            methods=("dlt", "ls", "st"), n_steps=(args.n_steps,))
    print(f"Virtual study (paper Sec. 4.1): {args.cameras} cameras, {args.layout} layout, "
          f"sigma = {args.sigma:g} px, {args.frames} frames of the bundled real poses; lengths in mm")
    print(format_table(rows, ("method", "mpjpe_abs", "mpjpe_rel", "mpble", "pib", "outperform_rate")))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="st-opt", description="Constrained multi-view 3D human pose estimation "
                                     "(Structural Triangulation and exact solvers).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    demo = sub.add_parser("demo", help="run the demo: ST against DLT on virtual cameras",
                          description="Run dlt, ls and st on one setting of the paper's virtual study.")
    demo.add_argument("--cameras", type=int, default=4, help="number of virtual cameras (default 4)")
    demo.add_argument("--layout", choices=("round", "half"), default="round", help="camera layout (default round)")
    demo.add_argument("--sigma", type=float, default=8.0, help="pixel noise (default 8)")
    demo.add_argument("--frames", type=int, default=1000, help="frames (default 1000)")
    demo.add_argument("--n-steps", type=int, default=3, help="SCA steps for st (default 3)")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_cmd_demo)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except StOptError as exc:
        print(f"st-opt: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"st-opt: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("st-opt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
