"""``st-opt demo``: the whole pipeline on the bundled real 4-camera sample.

``--export DIR`` writes the sample's raw files (calibration, OpenPose JSON folders, static trial,
licence) into DIR instead. ``--virtual`` runs one setting of the paper's virtual study.
"""

from __future__ import annotations

from pathlib import Path

#: Methods the demo compares.
METHODS = ("dlt", "st", "newton")
#: Methods of ``demo --virtual``.
VIRTUAL_METHODS = ("dlt", "ls", "st")


def run(args) -> int:
    if args.export is not None:
        return run_export(args)
    if args.virtual:
        return run_virtual(args)
    from ..experiments.real_sample import METRIC_DEFINITIONS, format_rows, run_sample, sample_files
    from ._common import Progress, warnings_to_stderr
    warnings_to_stderr()
    bar = Progress("st-opt demo", 1)
    try:
        rows, figures = run_sample(METHODS, output_dir=args.output_dir, progress=bar)
    finally:
        bar.close()
    files = sample_files()
    print("Real 4-camera recording (Pose2Sim demo S00, BSD-3-Clause, perfanalytics; "
          f"{files['license']}): 100 frames, OpenPose BODY_25B, bone lengths from the static trial "
          "(DLT, per-bone median, mirrored average); lengths in mm")
    print(format_rows(rows))
    for line in METRIC_DEFINITIONS + (
            "reproj: median over frames of the mean reprojection error, in pixels",
            "certified: frames whose optimum is proven global; max gap: the largest proven relative gap "
            "(objective - lower bound) / objective over the frames, how far any frame can be from its global "
            "optimum ('-': the method gives no bound); solved: frames with a usable solution"):
        print("  " + line)
    print("figures: " + ", ".join(str(f) for f in figures))
    print("the sample's raw files, to try the other commands on: st-opt demo --export DIR")
    return 0


def run_export(args) -> int:
    from ..experiments.real_sample import export_sample
    out = Path(args.export)
    files = export_sample(out)
    print(f"wrote the bundled sample ({len(files)} files, BSD-3-Clause, perfanalytics: {out / 'LICENSE.txt'}) "
          f"into {out}:")
    print(f"  {out / 'Calib.qca.txt'}    Qualisys calibration of the 4 cameras (mm)")
    print(f"  {out / 'balancing'}        4 folders of OpenPose BODY_25B JSON files, 100 frames (bystanders in "
          f"cam1_json and cam2_json)")
    print(f"  {out / 'static'}           the static trial, 12 frames (for the bone lengths)")
    print(f"  {out / 'README.txt'}       what each file is")
    print(f"next: st-opt triangulate --calibration {out / 'Calib.qca.txt'} --keypoints {out / 'balancing'} "
          f"--skeleton body25b --bone-lengths-from {out / 'static'} --output balancing.trc")
    return 0


def run_virtual(args) -> int:
    from .. import plotting
    from ..experiments.virtual import format_table, run_setting, setting_rows
    from ._common import Progress
    bar = Progress("st-opt demo --virtual", 5)
    try:
        bar.update(0, label=f"solving {args.frames} frames with {', '.join(VIRTUAL_METHODS)}")
        scene, runs = run_setting(args.layout, args.cameras, args.sigma, n_frames=args.frames, seed=args.seed,
                                  methods=VIRTUAL_METHODS, n_steps=(args.n_steps,))
        bar.update(1, label="measuring")
        rows = setting_rows(args.layout, scene, runs)
        figures = _virtual_figures(plotting, scene, runs, Path(args.output_dir), bar)
    finally:
        bar.close()
    print(f"Virtual study (paper Sec. 4.1): {args.cameras} cameras, {args.layout} layout, "
          f"sigma = {args.sigma:g} px, {args.frames} frames of the bundled real poses; lengths in mm")
    print(format_table(rows, ("method", "mpjpe_abs", "mpjpe_rel", "mpble", "mbls", "pib", "outperform_rate")))
    for line in ("mpjpe_abs, mpjpe_rel: mean per-joint position error to the truth, absolute and root-aligned, "
                 "in mm",
                 "mpble: mean per-bone length error to the true lengths, in mm",
                 "mbls: bone-length stability, sqrt(mean over bones of the variance of the length error over "
                 "the frames), in mm",
                 "pib: percentage of inlier bones, lengths within 0.8-1.2 x the true ones, in %",
                 "outperform_rate: share of frames (0-1) whose MPJPE is not worse than dlt's"):
        print("  " + line)
    print("figures: " + ", ".join(str(f) for f in figures))
    return 0


def _virtual_figures(plotting, scene, runs, out, bar):
    """The 3D pose and reprojections of frame 0 and the bone lengths over the frames, against the truth."""
    out.mkdir(parents=True, exist_ok=True)
    skel, solutions = scene.skeleton, dict(runs)
    figures = [out / "virtual_skeleton_3d.png", out / "virtual_bone_lengths.png", out / "virtual_reprojection.png"]
    bar.update(2, label=f"drawing {figures[0].name}")
    plotting.skeleton_3d(skel, {"truth": scene.joints[0], **{m: r.joints[0] for m, r in solutions.items()}},
                         title="Virtual setting, frame 0: the true pose and each method's", units="mm",
                         path=figures[0])
    bar.update(3, label=f"drawing {figures[1].name}")
    shown = slice(0, min(scene.joints.shape[0], 50))
    plotting.bone_lengths_over_time(skel, {"truth": scene.joints[shown],
                                           **{m: r.joints[shown] for m, r in solutions.items()}},
                                    units="mm", title=f"Virtual setting: bone lengths over the first "
                                                      f"{shown.stop} frames (poses of varied subjects)",
                                    path=figures[1])
    bar.update(4, label=f"drawing {figures[2].name}")
    C = scene.projections.shape[0]
    plotting.reprojection_overlay(skel, scene.projections, scene.keypoints[0], [[1.0] * skel.n_joints] * C,
                                  {m: r.joints[0] for m, r in solutions.items()}, camera=0,
                                  title="Virtual camera 1, frame 0: noisy keypoints and reprojections",
                                  path=figures[2])
    bar.update(5, label="done")
    return figures


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the pipeline on the bundled real 4-camera sample",
                       description="Solve the bundled real sample (Pose2Sim demo, 4 cameras, 100 frames) with "
                                   f"{', '.join(METHODS)}; print MBLS, PIB, reprojection error and the certified "
                                   "share; write figures. With --export DIR: write the sample's raw files "
                                   "instead. With --virtual: one setting of the virtual study.")
    p.add_argument("--output-dir", type=Path, default=Path("st-opt-demo"), metavar="DIR",
                   help="folder for the figures, created if needed (default ./st-opt-demo)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--export", type=Path, default=None, metavar="DIR",
                      help="write the bundled sample as ordinary files into DIR (Calib.qca.txt, balancing/ and "
                           "static/ OpenPose JSON folders, LICENSE.txt, README.txt) and exit")
    mode.add_argument("--virtual", action="store_true",
                      help="run one setting of the virtual-camera study instead (options below)")
    g = p.add_argument_group("virtual study (with --virtual)")
    g.add_argument("--cameras", type=int, default=4, help="number of virtual cameras (default 4)")
    g.add_argument("--layout", choices=("round", "half"), default="round",
                   help="cameras on a full circle around the subject or on a half circle (default round)")
    g.add_argument("--sigma", type=float, default=8.0, help="pixel noise, standard deviation in pixels (default 8)")
    g.add_argument("--frames", type=int, default=1000, help="frames (default 1000)")
    g.add_argument("--n-steps", type=int, default=3, help="SCA steps for st (default 3)")
    g.add_argument("--seed", type=int, default=0, help="seed of the poses and the noise (default 0)")
    p.set_defaults(func=run)
