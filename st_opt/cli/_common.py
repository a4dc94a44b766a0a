"""Helpers shared by the subcommands: input arguments, progress bars, loading, solving, summaries."""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

from .. import metrics
from ..exceptions import DataError
from ..result import Status

__all__ = ["Progress", "add_input_arguments", "add_bone_length_arguments", "resolve_bone_lengths", "load",
           "solve_with_progress", "summary_lines", "complete_frames", "joint_errors", "check_output_folder",
           "warnings_to_stderr"]

#: Frames solved per call when showing progress (results do not depend on it: methods work per frame).
CHUNK = 2000
#: The progress bar whose line is on stderr now, if any (a warning first ends that line).
_OPEN_BAR = None


class Progress:
    """A small progress bar on stderr, drawn only once the work has lasted ``delay`` seconds.

    >>> bar = Progress("reading", total=400)
    >>> for i in range(400): bar.update(i + 1)
    >>> bar.close()
    """

    def __init__(self, label: str, total: int, stream=None, delay: float = 1.0, width: int = 30):
        self.label, self.total, self.stream = label, max(int(total), 1), stream or sys.stderr
        self.delay, self.width = delay, width
        self.start = time.monotonic()
        self.drawn = False
        self._last = 0.0
        self._width = 0

    def update(self, done: int, total: int | None = None, label: str | None = None) -> None:
        """``done`` of ``total`` steps; ``label`` (optional) names the step now under way."""
        if total is not None:
            self.total = max(int(total), 1)
        relabel = label is not None and label != self.label
        if label is not None:
            self.label = label
        now = time.monotonic()
        if now - self.start < self.delay or (now - self._last < 0.1 and done < self.total and not relabel):
            return
        self._last = now
        frac = min(max(done / self.total, 0.0), 1.0)
        fill = int(round(frac * self.width))
        text = f"{self.label} [{'#' * fill}{'.' * (self.width - fill)}] {done}/{self.total} {now - self.start:5.1f}s"
        pad = max(0, self._width - len(text))             # a shorter label must not leave the old one's tail
        self.stream.write("\r" + text + " " * pad)
        self._width = len(text)
        self.stream.flush()
        self.drawn = True
        global _OPEN_BAR
        _OPEN_BAR = self

    def break_line(self) -> None:
        """End the bar's line, so that other output starts on a line of its own; the next update redraws it."""
        global _OPEN_BAR
        if _OPEN_BAR is self:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0
            _OPEN_BAR = None

    def close(self) -> None:
        global _OPEN_BAR
        if self.drawn and _OPEN_BAR is self:
            self.stream.write("\n")
            self.stream.flush()
        if _OPEN_BAR is self:
            _OPEN_BAR = None

    __call__ = update


def warnings_to_stderr() -> None:
    """Show library warnings (a corrupt frame file, ...) as one line each: ``st-opt: warning: ...``."""
    def show(message, category, filename, lineno, file=None, line=None):
        if _OPEN_BAR is not None:
            _OPEN_BAR.break_line()
        sys.stderr.write(f"st-opt: warning: {message}\n")
    warnings.showwarning = show


def add_input_arguments(p, keypoints_help: str = "2D keypoints: a folder holding one OpenPose JSON folder per camera "
                                                 "(in the calibration's camera order), or an .npz file of arrays "
                                                 "(F, C, J, 2|3)"):
    p.add_argument("--calibration", required=True, metavar="FILE",
                   help="calibration: .toml (aniposelib/Pose2Sim), .qca.txt (Qualisys), .npz/.json (projections)")
    p.add_argument("--keypoints", required=True, metavar="DIR|FILE.npz", help=keypoints_help)
    p.add_argument("--skeleton", required=True, metavar="NAME",
                   help="skeleton preset: body25b, coco17, halpe26 (detector presets) or another preset name")
    p.add_argument("--min-confidence", type=float, default=0.0, metavar="X",
                   help="treat keypoints with a smaller confidence as missing (default 0: confidences are weights)")
    p.add_argument("--association-threshold", type=float, default=40.0, metavar="PX",
                   help="subject selection: a view further than this from the cross-view triangulation (median "
                        "pixels) is not used in that frame (default 40)")
    p.add_argument("--units", default=None, metavar="UNIT",
                   help="length unit of a TOML or projection calibration (default: from the file, else m for "
                        "TOML and mm for projections; Qualisys files are mm)")


def add_cluster_arguments(p, workers_help: str, scheduler_help: str):
    """``--workers K | --scheduler ADDRESS`` (mutually exclusive; neither: serial)."""
    ex = p.add_mutually_exclusive_group()
    ex.add_argument("--workers", type=int, default=None, metavar="K", help=workers_help)
    ex.add_argument("--scheduler", default=None, metavar="ADDRESS", help=scheduler_help)


def add_bone_length_arguments(p):
    lengths = p.add_mutually_exclusive_group()
    lengths.add_argument("--bone-lengths", metavar="FILE", help="JSON of named bone lengths (calibration units)")
    lengths.add_argument("--bone-lengths-from", metavar="DIR|FILE.npz",
                         help="estimate the bone lengths from this static trial's keypoints (an OpenPose folder or "
                              "an .npz file; DLT, per-bone median, mirrored average) and write them next to the "
                              "output")


def resolve_bone_lengths(args, recording, output):
    """The lengths given by ``--bone-lengths`` or estimated from ``--bone-lengths-from`` (written next to
    ``output`` as ``<stem>.bone_lengths.json``); None when neither is given. Shape (J-1,), calibration units."""
    from .. import bone_lengths as bl
    skel = recording.skeleton
    if args.bone_lengths is not None:
        named = bl.load(args.bone_lengths)
        if named.units and named.units != recording.units:
            raise DataError(f"{args.bone_lengths}: lengths in {named.units!r} but the calibration is in "
                            f"{recording.units!r}")
        return named.to_array(skel)
    if args.bone_lengths_from is not None:
        static = load(args.calibration, args.bone_lengths_from, args.skeleton, args.min_confidence,
                      args.association_threshold, args.units)
        named = bl.from_static(skel, static.cameras.projections, static.keypoints, static.confidences,
                               recording.units)
        named.source["keypoints"] = str(args.bone_lengths_from)
        path = Path(output).with_name(Path(output).stem + ".bone_lengths.json")
        named.save(path)
        print(f"bone lengths ({recording.units}) estimated from {args.bone_lengths_from}: {path}")
        return named.to_array(skel)
    return None


def load(calibration, keypoints, skeleton, min_confidence=0.0, association_threshold=40.0, units=None, label=None):
    """Read a recording with a progress bar on stderr."""
    from ..io import load_recording, read_calibration
    cams = read_calibration(calibration, units=units)
    bar = Progress(label or f"reading {Path(keypoints).name}", 1)
    try:
        return load_recording(cams, keypoints, skeleton, min_confidence=min_confidence, progress=bar,
                              association_threshold=association_threshold)
    finally:
        bar.close()


def solve_with_progress(problem, method: str, label: str | None = None, **options):
    """``st_opt.solve`` over blocks of frames, with a progress bar for long runs."""
    from ..result import Result
    from ..solvers import solve
    F = problem.n_frames
    if F <= CHUNK:
        return solve(problem, method, **options)
    bar = Progress(label or f"solving ({method})", F)
    parts = []
    try:
        for start in range(0, F, CHUNK):
            parts.append(solve(problem.subset(slice(start, min(F, start + CHUNK))), method, **options))
            bar.update(min(F, start + CHUNK))
    finally:
        bar.close()
    res = Result.concatenate(parts)
    res.solve_time = sum(p.solve_time for p in parts)
    return res


def complete_frames(recording, result=None) -> np.ndarray:
    """Per frame: every joint seen by >= 2 views and, with ``result``, solved and finite. Shape (F,)."""
    ok = recording.view_counts().min(axis=1) >= 2
    if result is not None:
        ok &= result.frame_ok & np.all(np.isfinite(result.joints), axis=(1, 2))
        status = getattr(result, "joint_status", None)
        if status is not None:
            ok &= np.all(np.asarray(status, dtype=str) == "observed", axis=1)
    return ok


def finite_mbls(skeleton, joints) -> float:
    """MBLS (:func:`st_opt.metrics.mbls`) with each bone's variance taken over the frames where it is finite."""
    lengths = skeleton.bone_lengths(joints)
    if np.isfinite(lengths).all():
        return metrics.mbls(skeleton, joints)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(np.sqrt(np.nanmean(np.nanvar(lengths, axis=0))))


def joint_errors(problem, joints):
    """Per-joint mean reprojection error over the views that see it (pixels) and that view count, (F, J) each."""
    from ..formulations.objectives import pixel_residuals
    d = pixel_residuals(problem.projections, problem.keypoints, joints)
    seen = problem.confidences > 0
    n = seen.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.where(seen, d, 0.0).sum(axis=1) / n
    return np.where(n > 0, err, np.nan), n


def summary_lines(recording, result, skeleton, reference_lengths=None) -> list[str]:
    counts = ", ".join(f"{k} {v}" for k, v in result.status_counts().items())
    F = recording.n_frames
    lines = [f"frames: {F} ({counts})",
             f"frames with every joint seen by >= 2 views and solved: {int(complete_frames(recording, result).sum())}"
             f" of {F}",
             f"median reprojection error: {np.nanmedian(result.reprojection_error):.2f} px",
             f"MBLS (bone-length stability): {finite_mbls(skeleton, result.joints):.3f} {recording.units}"
             + ("" if np.isfinite(result.joints).all() else " (over the frames where each bone is finite)")]
    status = np.atleast_1d(np.asarray(result.status, dtype=object))
    bad = [i for i, st in enumerate(status) if not Status(st).ok]
    flagged = [i for i, st in enumerate(status) if Status(st) in (Status.PARTIAL, Status.ILL_CONDITIONED)]
    frames = np.asarray(recording.frames)
    lines.append(f"frames without a usable solution: {len(bad)}" + (f" (frames {_ranges(frames[bad])})" if bad else ""))
    if flagged:
        lines.append(f"frames solved with flagged joints (partial / ill_conditioned): {len(flagged)} "
                     f"(frames {_ranges(frames[flagged])})")
    if reference_lengths is not None:
        lines.append(f"PIB (bones within 0.8-1.2 of the given lengths): "
                     f"{metrics.pib(skeleton, result.joints, reference_lengths):.1f} %")
    return lines


def _ranges(indices) -> str:
    """``0-3, 7, 9-10`` for [0, 1, 2, 3, 7, 9, 10]."""
    idx = sorted(int(i) for i in indices)
    out, start = [], None
    for k, i in enumerate(idx):
        if start is None:
            start = i
        if k + 1 == len(idx) or idx[k + 1] != i + 1:
            out.append(str(start) if start == i else f"{start}-{i}")
            start = None
    return ", ".join(out)


def check_output_folder(path) -> Path:
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise DataError(f"{path}: cannot write, the folder {folder} does not exist")
    if path.suffix.lower() not in (".npz", ".csv", ".trc"):
        raise DataError(f"{path}: unknown output format {path.suffix or '(none)'!r}; expected .npz, .csv or .trc")
    return path
