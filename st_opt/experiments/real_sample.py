"""The bundled real sample: a 4-camera Pose2Sim recording, solved end to end.

The sample (``st_opt/data/pose2sim-demo``, BSD-3-Clause, see its LICENSE.txt) is read
with the same readers a user would use on their own files: an aniposelib/Pose2Sim
TOML calibration (mm) and npz arrays of raw OpenPose BODY_25B detections.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from .. import metrics

__all__ = ["sample_files", "run_sample", "format_rows"]


def sample_files() -> dict:
    """Paths of the bundled sample: ``calibration``, ``balancing``, ``static``, ``license``."""
    root = resources.files("st_opt") / "data" / "pose2sim-demo"
    return {"calibration": Path(str(root / "Calib.toml")), "balancing": Path(str(root / "balancing.npz")),
            "static": Path(str(root / "static.npz")), "license": Path(str(root / "LICENSE.txt"))}


def run_sample(methods, output_dir=None, frame: int = 50, camera: int = 0, progress=None):
    """Solve the sample with each method; optionally write the figures.

    Parameters
    ----------
    methods : sequence of str
        Registered methods.
    output_dir : path, optional
        Where the figures go (created if needed).
    frame, camera : int
        The frame of the 3D and reprojection figures, and the camera of the latter.

    Returns
    -------
    rows : list of dict
        Per method: ``method, mbls`` (mm), ``pib`` (share of bones within 0.8-1.2 of the static
        lengths), ``reprojection_error`` (median over frames of the mean pixel error),
        ``certified`` (share of frames proven globally optimal), ``solved`` (share of usable frames),
        ``max_bone_error`` (the largest relative bone-length error, against the static lengths, left in a
        usable frame: 0.05 is 5%).
    figures : list of Path
    """
    from .. import bone_lengths, plotting
    from ..io import load_recording
    from ..drivers import solve
    files = sample_files()
    static = load_recording(files["calibration"], files["static"], "body25b")
    skel = static.skeleton
    named = bone_lengths.from_static(skel, static.cameras.projections, static.keypoints, static.confidences,
                                     static.units)
    lengths = named.to_array(skel)
    rec = load_recording(static.cameras, files["balancing"], "body25b")
    problem = rec.problem(lengths)
    rows, results = [], {}
    for i, method in enumerate(methods):
        res = solve(problem, method)
        results[method] = res
        rows.append({"method": method, "mbls": metrics.mbls(skel, res.joints),
                     "pib": metrics.pib(skel, res.joints, lengths),
                     "reprojection_error": float(np.nanmedian(res.reprojection_error)),
                     "certified": float(np.mean(res.certified)), "solved": float(np.mean(res.frame_ok)),
                     "max_bone_error": _max_bone_error(skel, res, lengths)})
        if progress is not None:
            progress(i + 1, len(methods))
    figures = []
    if output_dir is not None:
        out = Path(output_dir)
        out.mkdir(parents=True, exist_ok=True)
        f = int(np.clip(frame, 0, rec.n_frames - 1))
        figures.append(plotting.skeleton_3d(skel, {m: r.joints[f] for m, r in results.items()},
                                            title=f"frame {int(rec.frames[f])}", units=rec.units,
                                            path=out / "skeleton_3d.png") and out / "skeleton_3d.png")
        over_time = {m: results[m].joints for m in ("dlt", "st") if m in results}
        figures.append(plotting.bone_lengths_over_time(skel, over_time, reference=lengths, frames=rec.frames,
                                                       units=rec.units, path=out / "bone_lengths.png")
                       and out / "bone_lengths.png")
        name = f"reprojection_{rec.cameras.names[camera]}.png"
        figures.append(plotting.reprojection_overlay(skel, rec.cameras.projections, rec.keypoints[f],
                                                     rec.confidences[f], {m: r.joints[f] for m, r in results.items()},
                                                     camera=camera, image_size=rec.cameras.image_sizes[camera],
                                                     title=f"{rec.cameras.names[camera]}, frame {int(rec.frames[f])}",
                                                     path=out / name) and out / name)
    return rows, figures


def _max_bone_error(skeleton, result, lengths) -> float:
    usable = result.frame_ok & np.all(np.isfinite(result.joints), axis=(1, 2))
    if not usable.any():
        return float("nan")
    return float(metrics.relative_bone_errors(skeleton, result.joints[usable], lengths).max())


def format_rows(rows) -> str:
    """The demo table: method, MBLS (mm), PIB (%), reprojection error (px), certified share (%), solved share
    (%), and the largest relative bone-length error of a usable frame (%)."""
    head = (f"{'method':>8}  {'MBLS mm':>8}  {'PIB %':>6}  {'reproj px':>9}  {'certified %':>11}  {'solved %':>8}  "
            f"{'max bone error %':>16}")
    lines = [head]
    for r in rows:
        lines.append(f"{r['method']:>8}  {r['mbls']:8.2f}  {100 * r['pib']:6.1f}  {r['reprojection_error']:9.2f}  "
                     f"{100 * r['certified']:11.1f}  {100 * r['solved']:8.1f}  {100 * r['max_bone_error']:16.2f}")
    return "\n".join(lines)
