"""``st-opt bone-lengths``: estimate bone lengths from a static trial (DLT, per-bone median, mirrored average)."""

from __future__ import annotations


def run(args) -> int:
    from .. import bone_lengths as bl
    from ._common import check_run_outputs, load
    if args.output:
        check_run_outputs(args, ("--output", args.output))
    rec = load(args.calibration, args.keypoints, args.skeleton, args.min_confidence, args.association_threshold,
               args.units)
    named = bl.from_static(rec.skeleton, rec.cameras.projections, rec.keypoints, rec.confidences, rec.units,
                           mirror=not args.no_mirror)
    named.source["keypoints"] = str(args.keypoints)
    width = max(len(n) for n in named.lengths)
    print(f"bone lengths from {rec.n_frames} frames of {args.keypoints} ({rec.units}):")
    for name, value in named.lengths.items():
        print(f"  {name.ljust(width)}  {value:9.2f}   ({named.parents[name]} -> {name})")
    if args.output:
        named.save(args.output)
        print(f"wrote {args.output}")
    return 0


def register(sub) -> None:
    from ._common import add_input_arguments
    p = sub.add_parser("bone-lengths", help="estimate bone lengths from a static trial",
                       description="Triangulate a static trial with DLT, take each bone's median length, average "
                                   "mirrored bones, print them and optionally write a JSON file.")
    add_input_arguments(p, keypoints_help="the static trial's 2D keypoints: a folder holding one OpenPose JSON folder "
                                          "per camera, or an .npz file of arrays (F, C, J, 2|3)")
    p.add_argument("--output", metavar="FILE", help="JSON file to write (calibration units)")
    p.add_argument("--no-mirror", action="store_true", help="do not average mirrored bones")
    p.set_defaults(func=run)
