"""The bundled real sample: a 4-camera Pose2Sim recording, solved end to end.

The sample (``st_opt/data/pose2sim-demo``, BSD-3-Clause, see its LICENSE.txt) is Pose2Sim's
demo session S00 in its raw formats, read with the same readers a user would use on their
own files: a Qualisys calibration (``Calib.qca.txt``, mm) and folders of OpenPose BODY_25B
JSON files, one per camera, where camera 1 also holds bystanders.
:func:`export_sample` copies it out as ordinary files (``st-opt demo --export DIR``).
"""

from __future__ import annotations

import filecmp
import shutil
from importlib import resources
from pathlib import Path

import numpy as np

from .. import metrics
from ..exceptions import DataError

__all__ = ["sample_files", "export_sample", "run_sample", "format_rows", "METRIC_DEFINITIONS"]

#: One line each for the MBLS and PIB columns of the demo table (:func:`st_opt.metrics.mbls`, ``pib``).
METRIC_DEFINITIONS = (
    "MBLS: bone-length stability, sqrt(mean over bones of each bone's length variance over the frames), "
    "in mm; 0 = rigid bones",
    "PIB: percentage of inlier bones, the (frame, bone) pairs whose length is within 0.8-1.2 x the static "
    "trial's, in %",
)


def _sample_root() -> Path:
    return Path(str(resources.files("st_opt") / "data" / "pose2sim-demo"))


def sample_files() -> dict:
    """Paths of the bundled sample, raw files as Pose2Sim wrote them.

    Returns
    -------
    dict
        ``calibration`` (``Calib.qca.txt``, Qualisys, mm), ``balancing`` (100 frames) and ``static``
        (12 frames): folders holding one OpenPose JSON folder per camera; ``license`` and ``readme``.
    """
    root = _sample_root()
    return {"calibration": root / "Calib.qca.txt", "balancing": root / "balancing", "static": root / "static",
            "license": root / "LICENSE.txt", "readme": root / "README.txt"}


def export_sample(directory) -> list:
    """Copy the bundled sample into ``directory`` as ordinary files.

    Writes ``Calib.qca.txt``, ``balancing/cam1_json ... cam4_json``, ``static/cam1_json ...
    cam4_json``, ``LICENSE.txt`` and ``README.txt`` (what each file is, units, licence): the same
    bytes the demo reads, ready for ``st-opt triangulate --calibration DIR/Calib.qca.txt
    --keypoints DIR/balancing ...``.

    Parameters
    ----------
    directory : str or Path
        Created if needed. Files already there with the same content are left as they are.

    Returns
    -------
    list of Path
        The files of the sample in ``directory``.

    Raises
    ------
    DataError
        ``directory`` is a file, or already holds a file of the same name with other content
        (nothing is overwritten).
    """
    root, out = _sample_root(), Path(directory)
    if out.exists() and not out.is_dir():
        raise DataError(f"{out}: cannot export the sample there, it is a file")
    sources = sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
    targets = [out / p.relative_to(root) for p in sources]
    for src, dst in zip(sources, targets):
        if dst.exists() and not (dst.is_file() and filecmp.cmp(src, dst, shallow=False)):
            raise DataError(f"{dst}: exists with other content; export the sample into an empty folder")
    for src, dst in zip(sources, targets):
        if not dst.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
    return targets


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
    progress : callable, optional
        ``progress(done, total, label)`` before each step (reading, each method, each figure)
        and once at the end; ``label`` says what is under way.

    Returns
    -------
    rows : list of dict
        Per method: ``method, mbls`` (mm), ``pib`` (percentage of bones within 0.8-1.2 x the
        static lengths), ``reprojection_error`` (median over frames of the mean pixel error),
        ``certified`` (share of frames proven globally optimal), ``max_gap`` (the largest proven relative
        optimality gap, :attr:`~st_opt.Result.optimality_gap`, over the frames; NaN for a method without
        bounds), ``solved`` (share of usable frames),
        ``max_bone_error`` (the largest relative bone-length error, against the static lengths, left in a
        usable frame: 0.05 is 5%).
    figures : list of Path
    """
    from .. import bone_lengths, plotting
    from ..io import load_recording
    from ..drivers import solve
    n_figures = 3 if output_dir is not None else 0
    total = 1 + len(methods) + n_figures
    step = _stepper(progress, total)
    step("reading the sample")
    files = sample_files()
    static = load_recording(files["calibration"], files["static"], "body25b")
    skel = static.skeleton
    named = bone_lengths.from_static(skel, static.cameras.projections, static.keypoints, static.confidences,
                                     static.units)
    lengths = named.to_array(skel)
    rec = load_recording(static.cameras, files["balancing"], "body25b")
    problem = rec.problem(lengths)
    rows, results = [], {}
    for method in methods:
        step(f"solving with {method}")
        res = solve(problem, method)
        results[method] = res
        rows.append({"method": method, "mbls": metrics.mbls(skel, res.joints),
                     "pib": metrics.pib(skel, res.joints, lengths),
                     "reprojection_error": float(np.nanmedian(res.reprojection_error)),
                     "certified": float(np.mean(res.certified)), "max_gap": largest_gap(res),
                     "solved": float(np.mean(res.frame_ok)),
                     "max_bone_error": _max_bone_error(skel, res, lengths)})
    figures = []
    if output_dir is not None:
        out = Path(output_dir)
        out.mkdir(parents=True, exist_ok=True)
        f = int(np.clip(frame, 0, rec.n_frames - 1))
        step("drawing skeleton_3d.png")
        figures.append(out / "skeleton_3d.png")
        plotting.skeleton_3d(skel, {m: r.joints[f] for m, r in results.items()},
                             title=f"The bundled recording, frame {int(rec.frames[f])}: each method's 3D pose",
                             units=rec.units, path=figures[-1])
        step("drawing bone_lengths.png")
        figures.append(out / "bone_lengths.png")
        plotting.bone_lengths_over_time(skel, {m: r.joints for m, r in results.items()}, reference=lengths,
                                        reference_label="static-trial lengths", frames=rec.frames, units=rec.units,
                                        title="Bone lengths over the balancing trial", path=figures[-1])
        name = f"reprojection_{rec.cameras.names[camera]}.png"
        step(f"drawing {name}")
        figures.append(out / name)
        plotting.reprojection_overlay(skel, rec.cameras.projections, rec.keypoints[f], rec.confidences[f],
                                      {m: r.joints[f] for m, r in results.items()}, camera=camera,
                                      image_size=rec.cameras.image_sizes[camera],
                                      title=f"{rec.cameras.names[camera]}, frame {int(rec.frames[f])}: detections "
                                            f"and reprojections", path=figures[-1])
    step("done")
    return rows, figures


def largest_gap(result) -> float:
    """The largest proven relative optimality gap of a result over its frames (NaN without bounds)."""
    gap = np.atleast_1d(np.asarray(result.optimality_gap, dtype=float))
    return float(np.nanmax(gap)) if np.isfinite(gap).any() else float("nan")


def _max_bone_error(skeleton, result, lengths) -> float:
    usable = result.frame_ok & np.all(np.isfinite(result.joints), axis=(1, 2))
    if not usable.any():
        return float("nan")
    return float(metrics.relative_bone_errors(skeleton, result.joints[usable], lengths).max())


def _stepper(progress, total):
    """``step(label)``: report the step under way to ``progress(done, total, label)``, if given."""
    done = [0]

    def step(label):
        if progress is not None:
            progress(done[0], total, label)
        done[0] = min(done[0] + 1, total)
    return step


def format_rows(rows) -> str:
    """The demo table: method, MBLS (mm), PIB (%), reprojection error (px), certified share (%), the largest
    proven optimality gap ('-' without bounds), solved share (%), and the largest relative bone-length error
    of a usable frame (%)."""
    head = (f"{'method':>8}  {'MBLS mm':>8}  {'PIB %':>6}  {'reproj px':>9}  {'certified %':>11}  {'max gap':>8}  "
            f"{'solved %':>8}  {'max bone error %':>16}")
    lines = [head]
    for r in rows:
        gap = "-" if np.isnan(r["max_gap"]) else f"{r['max_gap']:.1e}"
        lines.append(f"{r['method']:>8}  {r['mbls']:8.2f}  {r['pib']:6.1f}  {r['reprojection_error']:9.2f}  "
                     f"{100 * r['certified']:11.1f}  {gap:>8}  {100 * r['solved']:8.1f}  "
                     f"{100 * r['max_bone_error']:16.2f}")
    return "\n".join(lines)
