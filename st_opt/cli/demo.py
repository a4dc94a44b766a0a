"""``st-opt demo``: the whole pipeline on the bundled real 4-camera sample.

``--virtual`` runs the former demo instead: one setting of the paper's virtual study.
"""

from __future__ import annotations

from pathlib import Path

#: Methods the demo compares.
METHODS = ("dlt", "st", "newton")


def run(args) -> int:
    if args.virtual:
        return run_virtual(args)
    from ..experiments.real_sample import format_rows, run_sample, sample_files
    from ._common import Progress, warnings_to_stderr
    warnings_to_stderr()
    bar = Progress("solving the sample", len(METHODS))
    try:
        rows, figures = run_sample(METHODS, output_dir=args.output_dir, progress=bar)
    finally:
        bar.close()
    files = sample_files()
    print("Real 4-camera recording (Pose2Sim demo S00, BSD-3-Clause, perfanalytics; "
          f"{files['license']}): 100 frames, OpenPose BODY_25B, bone lengths from the static trial "
          "(DLT, per-bone median, mirrored average); lengths in mm")
    print(format_rows(rows))
    print("figures: " + ", ".join(str(f) for f in figures))
    return 0


def run_virtual(args) -> int:
    from ..experiments.virtual import evaluate_setting, format_table
    rows = evaluate_setting(args.layout, args.cameras, args.sigma, n_frames=args.frames, seed=args.seed,
                            methods=("dlt", "ls", "st"), n_steps=(args.n_steps,))
    print(f"Virtual study (paper Sec. 4.1): {args.cameras} cameras, {args.layout} layout, "
          f"sigma = {args.sigma:g} px, {args.frames} frames of the bundled real poses; lengths in mm")
    print(format_table(rows, ("method", "mpjpe_abs", "mpjpe_rel", "mpble", "pib", "outperform_rate")))
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the pipeline on the bundled real 4-camera sample",
                       description="Solve the bundled real sample (Pose2Sim demo, 4 cameras, 100 frames) with "
                                   f"{', '.join(METHODS)}; print MBLS, PIB, reprojection error and the certified "
                                   "share; write figures. With --virtual: one setting of the virtual study.")
    p.add_argument("--output-dir", type=Path, default=Path("st-opt-demo"),
                   help="folder for the figures (default ./st-opt-demo)")
    p.add_argument("--virtual", action="store_true", help="run the virtual-camera study setting instead")
    g = p.add_argument_group("virtual study (with --virtual)")
    g.add_argument("--cameras", type=int, default=4, help="number of virtual cameras (default 4)")
    g.add_argument("--layout", choices=("round", "half"), default="round", help="camera layout (default round)")
    g.add_argument("--sigma", type=float, default=8.0, help="pixel noise (default 8)")
    g.add_argument("--frames", type=int, default=1000, help="frames (default 1000)")
    g.add_argument("--n-steps", type=int, default=3, help="SCA steps for st (default 3)")
    g.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)
