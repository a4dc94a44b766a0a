"""``st-opt triangulate``: one method on a recording; writes the result and prints a summary."""

from __future__ import annotations

import numpy as np

from ..exceptions import DataError

#: ``--length-frames`` by default (st_opt.drivers.lengths.DEFAULT_LENGTH_FRAMES, not imported at start-up).
_DEFAULT_LENGTH_FRAMES = 300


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
    sequence = args.lengths == "sequence"
    method = args.method or ("ipopt" if sequence or args.loss is not None else "st")
    solver = get_solver(method)                         # refuse an unknown method before reading anything
    objective = _objective(args, solver, method)
    options = {}
    if args.n_steps is not None:
        if "n_steps" not in solver.defaults:
            raise DataError(f"--n-steps: method {method!r} has no n_steps option")
        options["n_steps"] = args.n_steps
    _check_numbers(args)
    derived = derived_lengths_path(args, output) if not sequence else \
        output.with_name(output.stem + ".bone_lengths.json")
    side = output.with_name(output.stem + ".candidates.npz") if args.candidates and \
        output.suffix.lower() != ".npz" else None
    check_run_outputs(args, ("--output", output),
                      *([("--lengths" if sequence else "--bone-lengths-from", derived)] if derived else []),
                      *([("--candidates", side)] if side else []))
    rec = load(args.calibration, args.keypoints, args.skeleton, args.min_confidence, args.association_threshold,
               args.units, candidates=args.candidates)
    skel = rec.skeleton
    lengths, estimate = resolve_bone_lengths(args, rec, output)
    if args.candidates and lengths is not None:       # choose again, holding the bones to the given lengths
        rec = rec.choose_candidates(lengths, threshold=args.association_threshold)
    problem = rec.problem(lengths, objective=objective)
    executor = args.workers if args.workers is not None else args.scheduler
    chunks = args.chunk_frames if executor is not None else None
    if sequence:
        result = _solve_sequence_lengths(problem, method, args, executor, chunks, options)
        lengths = result.extras["shared_lengths"]
        estimate = _SequenceLengths(rec, lengths, result, method, objective, derived)
    else:
        result = solve_with_progress(problem, method, executor=executor, chunk_frames=chunks,
                                     exclude_views=args.exclude_views, **options)
    if args.butterworth is not None:
        result = _filtered(problem, result, args.butterworth, args.rate)
    ok = np.asarray(result.frame_ok, dtype=bool)
    if ok.any():                                        # a run that solved nothing replaces no file
        error, ncams = joint_errors(problem, result.joints)
        extras = {"reprojection_error": result.reprojection_error, "method": method}
        if getattr(result, "joint_status", None) is not None:
            extras["joint_status"] = np.asarray(result.joint_status, dtype=str)   # (F, J): observed, one_view...
        if "excluded_views" in result.extras:
            extras["excluded_views"] = result.extras["excluded_views"]            # (F, C, J) bool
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
        print(f"{method} on {rec.cameras.n_cameras} cameras, skeleton {args.skeleton}: wrote {output} "
              f"({'metres' if output.suffix.lower() == '.trc' else rec.units})")
    for line in summary_lines(rec, result, skel, lengths):
        print(line)
    for line in _more_summary(rec, problem, result, args):
        print(line)
    if rec.choice is not None:
        print(_candidate_summary(rec))
    return frames_exit_code(ok, rec.frames)


def _objective(args, solver, method):
    """The objective of ``--loss`` / ``--f-scale`` (Eq. 4 without them), refused for a method that cannot
    minimise it before any work."""
    from ..formulations.objectives import Reprojection
    if args.loss is None:
        if args.f_scale is not None:
            raise DataError("--f-scale: sets the scale of a robust loss; expected it with --loss")
        return "algebraic"
    objective = Reprojection(args.loss, 10.0 if args.f_scale is None else args.f_scale)
    if not issubclass(Reprojection, solver.supported_objectives) or solver.ignores_constraints:
        from ..solvers.base import solvers_supporting
        raise DataError(f"--loss: method {method!r} minimises the algebraic error of Eq. 4 only; the pixel loss "
                        f"needs one of {solvers_supporting((), (Reprojection,), with_lengths=True)} (--method)")
    return objective


def _check_numbers(args) -> None:
    for flag, value in (("--exclude-views", args.exclude_views), ("--butterworth", args.butterworth),
                        ("--rate", args.rate)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise DataError(f"{flag}: expected a positive number, got {value!r}")
    if args.butterworth is not None and not args.butterworth < args.rate / 2.0:
        raise DataError(f"--butterworth: expected a cut-off below half the frame rate --rate {args.rate:g} Hz "
                        f"({args.rate / 2.0:g} Hz), got {args.butterworth:g}")
    if args.length_frames < 2:
        raise DataError(f"--length-frames: expected at least 2 frames, got {args.length_frames}")
    if args.lengths is None and args.length_frames != _DEFAULT_LENGTH_FRAMES:
        raise DataError("--length-frames: sets the frames that estimate the lengths; expected it with "
                        "--lengths sequence")


def _solve_sequence_lengths(problem, method, args, executor, chunks, options):
    """``--lengths sequence``: the joints and one length per bone (SharedLengths), exactly, with a progress bar."""
    from ..drivers.lengths import solve_with_sequence_lengths
    from ._common import Progress
    bar = Progress(f"solving ({method}, lengths from the sequence)", problem.n_frames)
    try:
        return solve_with_sequence_lengths(problem, method, max_frames=args.length_frames, executor=executor,
                                           chunk_frames=chunks, progress=bar if executor is not None else None,
                                           exclude_views=args.exclude_views, **options)
    finally:
        bar.close()


class _SequenceLengths:
    """The lengths of ``--lengths sequence``, written next to the output (JSON, calibration units) once the run
    has succeeded."""

    def __init__(self, rec, lengths, result, method, objective, path):
        from ..bone_lengths import NamedBoneLengths
        frames = result.extras["length_frames"]
        source = {"estimated": "from the sequence, one length per bone jointly with the poses (SharedLengths)",
                  "method": method if not result.extras["two_pass"] else "ipopt",
                  "objective": "algebraic (Eq. 4)" if isinstance(objective, str) else repr(objective),
                  "frames": int(len(frames)), "of_frames": int(rec.n_frames)}
        self.named = NamedBoneLengths.from_array(rec.skeleton, lengths, rec.units, source)
        self.path, self.result = path, result

    def save(self) -> None:
        self.named.save(self.path)
        frames, two = self.result.extras["length_frames"], self.result.extras["two_pass"]
        how = (f"on {len(frames)} frames spread over the recording, then every frame solved with them fixed"
               if two else "jointly with the poses of every frame")
        print(f"bone lengths ({self.named.units}) estimated from the sequence ({how}): {self.path}")


def _filtered(problem, result, cutoff, rate):
    """The result with its joints low-pass filtered (Butterworth, zero phase) and its re-projection errors
    measured again on the filtered joints."""
    from dataclasses import replace
    from ..diagnostics import reprojection_error
    from ..filters import butterworth
    joints = butterworth(result.joints, cutoff, rate)
    out = replace(result, joints=joints, reprojection_error=reprojection_error(problem, joints))
    out.extras = dict(result.extras, butterworth={"cutoff": float(cutoff), "rate": float(rate), "order": 4})
    return out


def _more_summary(rec, problem, result, args) -> list:
    """Summary lines of the options of this command: excluded views, the single-view rule, the filter."""
    from ..formulations.objectives import pixel_residuals
    with np.errstate(invalid="ignore", divide="ignore"):
        d = pixel_residuals(problem.projections, rec.keypoints, result.joints)
    confident = (rec.confidences > 0.3) & np.isfinite(d)
    lines = [f"median re-projection error over the detections with confidence > 0.3 (all views): "
             f"{np.median(d[confident]) if confident.any() else float('nan'):.2f} px"]
    excluded = result.extras.get("excluded_views")
    if excluded is not None:
        seen = problem.confidences > 0
        per_camera = ", ".join(f"{name} {int(n)}" for name, n in zip(rec.cameras.names, excluded.sum(axis=(0, 2))))
        lines.append(f"views excluded (re-projection error above {args.exclude_views:g} px after the first solve): "
                     f"{int(excluded.sum())} of {int(seen.sum())} observations, in {int(excluded.any(axis=(1, 2)).sum())}"
                     f" frames; per camera: {per_camera}")
    rule = result.extras.get("single_view_rule")
    if rule is not None and np.any(rule):
        lines.append(f"frames whose joints seen by fewer than two views were placed by their bones (single-view "
                     f"rule, no exact solve): {int(np.sum(rule))} of {rec.n_frames}")
    if args.butterworth is not None:
        lines.append(f"Butterworth low-pass: 4th order, zero phase, cut-off {args.butterworth:g} Hz at {args.rate:g} "
                     f"frames/s (the bones no longer keep their lengths exactly; the lines above are of the filtered "
                     f"joints)")
    return lines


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
    lengths = add_bone_length_arguments(p)
    lengths.add_argument("--lengths", choices=("sequence",), default=None,
                         help="sequence: estimate one length per bone from this recording, jointly with the poses "
                              "(SharedLengths, exact; ipopt by default), and write them next to the output as "
                              "<name>.bone_lengths.json in the calibration's units")
    p.add_argument("--length-frames", type=int, default=_DEFAULT_LENGTH_FRAMES, metavar="N",
                   help=f"with --lengths sequence: a longer recording is solved in two passes, the lengths estimated "
                        f"on N frames spread over it, then every frame solved with them fixed by --method (on Dask "
                        f"with --workers/--scheduler) (default {_DEFAULT_LENGTH_FRAMES})")
    p.add_argument("--method", default=None,
                   help="dlt, ls, st, newton, ipopt, sqp, ... (see st_opt.available_solvers(); default st, or ipopt "
                        "with --lengths sequence or --loss)")
    p.add_argument("--loss", choices=("linear", "huber", "soft_l1", "cauchy"), default=None,
                   help="minimise the pixel re-projection error (Eq. 1) with this loss instead of the algebraic "
                        "error of Eq. 4 (st_opt.objectives.Reprojection; methods ipopt, sqp)")
    p.add_argument("--f-scale", type=float, default=None, metavar="PX",
                   help="with --loss: the residual, in pixels, where the robust loss turns from quadratic to "
                        "linear or flatter (default 10)")
    p.add_argument("--exclude-views", type=float, default=None, metavar="PX",
                   help="camera exclusion (Pose2Sim's, with the bones kept): after the first solve, drop the views "
                        "of a joint whose re-projection error stays above PX pixels (each joint keeps its best "
                        "view) and solve those frames again; with a robust --loss the first solve is robust")
    p.add_argument("--butterworth", type=float, default=None, metavar="HZ",
                   help="low-pass the joint trajectories afterwards: 4th-order zero-phase Butterworth filter with "
                        "this cut-off, at the frame rate --rate (for the closed forms; st_opt.filters.butterworth)")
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
