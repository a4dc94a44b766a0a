"""``st-opt triangulate``: one method on a recording; writes the result and prints a summary."""

from __future__ import annotations

import numpy as np

from ..exceptions import DataError


def run(args) -> int:
    from ..io import write_npz, write_result
    from ..solvers import get_solver
    from ._common import (check_output_folder, check_run_outputs, derived_lengths_path, joint_errors, load,
                          resolve_bone_lengths, solve_with_progress, summary_lines)
    from ._safety import frames_exit_code
    output = check_output_folder(args.output)
    if output.suffix.lower() == ".c3d":                 # refuse a missing writer before any work
        from ..io.c3d import require_ezc3d
        require_ezc3d(output)
    solver = get_solver(args.method)                    # refuse an unknown method before reading anything
    options = {}
    if args.n_steps is not None:
        if "n_steps" not in solver.defaults:
            raise DataError(f"--n-steps: method {args.method!r} has no n_steps option")
        options["n_steps"] = args.n_steps
    derived = derived_lengths_path(args, output)
    side = output.with_name(output.stem + ".candidates.npz") if args.candidates and \
        output.suffix.lower() != ".npz" else None
    check_run_outputs(args, ("--output", output), *([("--bone-lengths-from", derived)] if derived else []),
                      *([("--candidates", side)] if side else []))
    rec = load(args.calibration, args.keypoints, args.skeleton, args.min_confidence, args.association_threshold,
               args.units, candidates=args.candidates)
    skel = rec.skeleton
    lengths, estimate = resolve_bone_lengths(args, rec, output)
    if args.candidates and lengths is not None:       # choose again, holding the bones to the given lengths
        rec = rec.choose_candidates(lengths, threshold=args.association_threshold)
    problem = rec.problem(lengths)
    executor = args.workers if args.workers is not None else args.scheduler
    result = solve_with_progress(problem, args.method, executor=executor,
                                 chunk_frames=args.chunk_frames if executor is not None else None, **options)
    ok = np.asarray(result.frame_ok, dtype=bool)
    if ok.any():                                        # a run that solved nothing replaces no file
        error, ncams = joint_errors(problem, result.joints)
        extras = {"reprojection_error": result.reprojection_error, "method": args.method}
        if getattr(result, "joint_status", None) is not None:
            extras["joint_status"] = np.asarray(result.joint_status, dtype=str)   # (F, J): observed, one_view...
        if rec.choice is not None:
            extras.update(_candidate_arrays(rec))
            if side is not None:                           # the other formats hold joints only: a file beside
                write_npz(side, result.joints, skel.names, frames=rec.frames, units=rec.units,
                          **_candidate_arrays(rec))
                print(f"candidates used (per frame, camera and joint): {side}")
        write_result(output, skel, result.joints, status=[str(s) for s in result.status], bone_lengths=lengths,
                     units=rec.units, frames=rec.frames, error=error, ncams=ncams, rate=args.rate, axes=args.axes,
                     **extras)
        if estimate is not None:
            estimate.save()
        print(f"{args.method} on {rec.cameras.n_cameras} cameras, skeleton {args.skeleton}: wrote {output} "
              f"({'metres' if output.suffix.lower() == '.trc' else rec.units})")
    for line in summary_lines(rec, result, skel, lengths):
        print(line)
    if rec.choice is not None:
        print(_candidate_summary(rec))
    return frames_exit_code(ok, rec.frames)


def _candidate_arrays(rec) -> dict:
    """What ``--candidates`` writes: ``candidate`` (F, C, J), the person index (in each view's frame file) whose
    keypoint was used, -1 where the view was not used, and the ``camera_names`` of its camera axis."""
    return {"candidate": rec.choice.chosen, "camera_names": np.array(rec.cameras.names)}


def _candidate_summary(rec) -> str:
    chosen = rec.choice.chosen                                                   # (F, C, J)
    several = int((rec.raw.n_people > 1).any(axis=1).sum())
    root = chosen[:, :, rec.skeleton.root][:, :, None]
    other = (chosen >= 0) & (root >= 0) & (chosen != root)
    available = int((rec.candidates[1] > 0).any(axis=2).sum())
    return (f"candidates: several people in a view in {several} of {rec.n_frames} frames; "
            f"{int((chosen >= 0).sum())} of {available} observations with a candidate used; "
            f"{int(other.sum())} taken from another person than the view's root joint "
            f"(in {int(other.any(axis=(1, 2)).sum())} frames)")


def register(sub) -> None:
    from ._common import add_bone_length_arguments, add_cluster_arguments, add_input_arguments
    from ._safety import EXIT_CODES
    p = sub.add_parser("triangulate", help="solve a recording with one method and write the 3D joints",
                       description="Read a calibration and 2D keypoints, solve every frame with one method, write "
                                   ".npz, .csv (aniposelib), .trc (OpenSim, metres) or .c3d (calibration units) and "
                                   "print a summary.", epilog=EXIT_CODES)
    add_input_arguments(p)
    add_bone_length_arguments(p)
    p.add_argument("--method", default="st", help="dlt, ls, st, ... (see st_opt.available_solvers(); default st)")
    p.add_argument("--output", required=True, metavar="FILE",
                   help="output file: .npz, .csv, .trc or .c3d (the .c3d needs ezc3d: pip install 'st_opt[c3d]')")
    p.add_argument("--n-steps", type=int, default=None, metavar="N", help="SCA steps for st (default 3)")
    p.add_argument("--rate", type=float, default=60.0, help="frame rate written to .trc and .c3d files (default 60)")
    p.add_argument("--axes", choices=("opensim", "calibration"), default="opensim",
                   help=".trc axes: opensim (Y up, from a Z-up calibration, as Pose2Sim) or calibration")
    p.add_argument("--candidates", action="store_true",
                   help="keep every detected person of each view (OpenPose folders) and choose, per frame and joint, "
                        "the detections most consistent with the views and the bones (st_opt.candidates), instead "
                        "of one subject per view; the choice is written as 'candidate' (frame, camera, joint) in "
                        ".npz outputs, beside the others as <name>.candidates.npz")
    add_cluster_arguments(p, "solve chunks of frames on a local Dask cluster of K worker processes (default: serial)",
                          "solve chunks of frames on a running Dask cluster (e.g. tcp://host:8786)")
    p.add_argument("--chunk-frames", type=int, default=2000, metavar="N",
                   help="frames per chunk with --workers or --scheduler (default 2000)")
    p.set_defaults(func=run)
