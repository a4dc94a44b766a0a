"""``st-opt demo``: ST against the linear baselines on one setting of the virtual study."""

from __future__ import annotations


def run(args) -> int:
    from ..experiments.virtual import evaluate_setting, format_table
    rows = evaluate_setting(args.layout, args.cameras, args.sigma, n_frames=args.frames, seed=args.seed,
                            methods=("dlt", "ls", "st"), n_steps=(args.n_steps,))
    print(f"Virtual study (paper Sec. 4.1): {args.cameras} cameras, {args.layout} layout, "
          f"sigma = {args.sigma:g} px, {args.frames} frames of the bundled real poses; lengths in mm")
    print(format_table(rows, ("method", "mpjpe_abs", "mpjpe_rel", "mpble", "pib", "outperform_rate")))
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the demo: ST against DLT on virtual cameras",
                       description="Run dlt, ls and st on one setting of the paper's virtual study.")
    p.add_argument("--cameras", type=int, default=4, help="number of virtual cameras (default 4)")
    p.add_argument("--layout", choices=("round", "half"), default="round", help="camera layout (default round)")
    p.add_argument("--sigma", type=float, default=8.0, help="pixel noise (default 8)")
    p.add_argument("--frames", type=int, default=1000, help="frames (default 1000)")
    p.add_argument("--n-steps", type=int, default=3, help="SCA steps for st (default 3)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)
