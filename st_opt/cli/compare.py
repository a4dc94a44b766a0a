"""``st-opt compare``: several methods on one recording, measured against a reference."""

from __future__ import annotations

import csv

import numpy as np


def run(args) -> int:
    from .. import compare as compare_methods
    from ..exceptions import DataError
    from ..io._atomic import atomic_write
    from ..solvers import get_solver
    from ._common import check_output_folder, check_run_outputs, derived_lengths_path, load, resolve_bone_lengths
    from ._safety import frames_exit_code
    output = check_output_folder(args.output)
    if output.suffix.lower() != ".csv":
        raise DataError(f"--output: expected a .csv file, got {output}")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if not methods:
        raise DataError(f"--methods: expected a comma-separated list of methods, got {args.methods!r}")
    for m in methods + [args.reference]:
        get_solver(m)                                  # refuse unknown methods before reading anything
    derived = derived_lengths_path(args, output)
    check_run_outputs(args, ("--output", output), *([("--bone-lengths-from", derived)] if derived else []))
    rec = load(args.calibration, args.keypoints, args.skeleton, args.min_confidence, args.association_threshold,
               args.units)
    lengths, estimate = resolve_bone_lengths(args, rec, output)
    rows = compare_methods(rec.problem(lengths), methods, reference=args.reference)
    solved = {r["method"]: np.asarray(r["result"].frame_ok, dtype=bool) for r in rows}
    every = np.logical_and.reduce(list(solved.values()))            # frames every method solved
    anything = any(ok.any() for ok in solved.values())
    if anything:                                        # a run that solved nothing replaces no file
        per_frame = [dict(r, units=rec.units) for r in rows.per_frame_rows()]    # distances and lengths
        fields = list(per_frame[0])
        with atomic_write(output, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=fields)
            writer.writeheader()
            writer.writerows(per_frame)
        if estimate is not None:
            estimate.save()
    print(f"{len(methods)} method(s) on {rec.cameras.n_cameras} cameras, {len(rec.frames)} frames, skeleton "
          f"{args.skeleton}; objective of Eq. (4); lengths in {rec.units}")
    print(rows.table())
    if not every.all():
        unsolved = ", ".join(f"{m} {int((~ok).sum())}" for m, ok in solved.items() if not ok.all())
        print(f"frames without a usable solution, per method: {unsolved}")
    if anything:
        print(f"per-frame rows: {output}")
    return frames_exit_code(every, rec.frames, nothing_solved=not anything)


def register(sub) -> None:
    from ._common import add_bone_length_arguments, add_input_arguments
    from ._safety import EXIT_CODES
    p = sub.add_parser("compare", help="run several methods on a recording and compare them",
                       description="Solve a recording with several methods and measure each against a reference "
                                   "(objective gap, joint distance, feasibility, KKT stationarity, lower bounds, "
                                   "certificates, time). Prints the table and writes one CSV row per method and "
                                   "frame. A frame counts as solved when every method solved it.",
                       epilog=EXIT_CODES)
    add_input_arguments(p)
    add_bone_length_arguments(p)
    p.add_argument("--methods", default="dlt,st,newton,ipopt", help="comma-separated methods (default dlt,st,newton,ipopt)")
    p.add_argument("--reference", default="ipopt", help="the method the others are measured against (default ipopt)")
    p.add_argument("--output", required=True, metavar="FILE", help="CSV of per-frame rows")
    p.set_defaults(func=run)
