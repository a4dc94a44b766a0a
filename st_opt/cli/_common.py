"""Helpers shared by the subcommands: input arguments, progress bars, loading, solving, summaries."""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

from .. import metrics
from .._warnings import frame_ranges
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
    """Show library warnings (a corrupt frame file, ...) as one line each: ``st-opt: warning: ...`` (on a line
    of their own when a progress bar is drawn), and numpy's floating-point warnings not at all.
    :func:`st_opt.cli.main` does this for every command."""
    from ._safety import _show

    def show(message, category, filename, lineno, file=None, line=None):
        if _OPEN_BAR is not None:
            _OPEN_BAR.break_line()
        _show(message, category, filename, lineno, file, line)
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
    """``--bone-lengths FILE | --bone-lengths-from DIR``; returns the group (a command may add to it)."""
    lengths = p.add_mutually_exclusive_group()
    lengths.add_argument("--bone-lengths", metavar="FILE", help="JSON of named bone lengths (calibration units)")
    lengths.add_argument("--bone-lengths-from", metavar="DIR|FILE.npz",
                         help="estimate the bone lengths from this static trial's keypoints (an OpenPose folder or "
                              "an .npz file; DLT, per-bone median, mirrored average) and write them next to the "
                              "output")
    return lengths


def derived_lengths_path(args, output) -> Path | None:
    """Where ``--bone-lengths-from`` writes its estimate: ``<stem>.bone_lengths.json`` next to ``output``."""
    if getattr(args, "bone_lengths_from", None) is None:
        return None
    return Path(output).with_name(Path(output).stem + ".bone_lengths.json")


def check_run_outputs(args, *outputs) -> None:
    """Before any work: refuse outputs that are inputs, check that every output can be written
    (:func:`st_opt.cli._safety.check_outputs`). ``outputs``: ``(label, path)`` pairs."""
    from ._safety import check_outputs
    inputs = [("--calibration", args.calibration), ("--keypoints", args.keypoints)]
    inputs += [(f"--{name.replace('_', '-')}", getattr(args, name, None)) for name in ("bone_lengths",
                                                                                       "bone_lengths_from")]
    check_outputs(list(outputs), inputs)


class DerivedLengths:
    """Lengths estimated from ``--bone-lengths-from``, written (atomically) only once the run succeeded."""

    def __init__(self, named, path: Path, source):
        self.named, self.path, self.source = named, path, source

    def save(self) -> None:
        self.named.save(self.path)
        print(f"bone lengths ({self.named.units}) estimated from {self.source}: {self.path}")


def resolve_bone_lengths(args, recording, output):
    """``(lengths, derived)``: the lengths given by ``--bone-lengths`` or estimated from ``--bone-lengths-from``,
    shape (J-1,), calibration units (None when neither is given); ``derived`` is the estimate to write next to
    ``output`` as ``<stem>.bone_lengths.json`` with :meth:`DerivedLengths.save` once the run succeeded (None when
    there is nothing to write)."""
    from .. import bone_lengths as bl
    skel = recording.skeleton
    if args.bone_lengths is not None:
        named = bl.load(args.bone_lengths)
        try:
            return named.to_array(skel, recording.units), None
        except DataError as exc:
            raise DataError(f"{args.bone_lengths}: {str(exc).removeprefix('bone lengths: ')}") from None
    if args.bone_lengths_from is not None:
        static = load(args.calibration, args.bone_lengths_from, args.skeleton, args.min_confidence,
                      args.association_threshold, args.units)
        named = bl.from_static(skel, static.cameras.projections, static.keypoints, static.confidences,
                               recording.units)
        named.source["keypoints"] = str(args.bone_lengths_from)
        return named.to_array(skel), DerivedLengths(named, derived_lengths_path(args, output), args.bone_lengths_from)
    return None, None


def load(calibration, keypoints, skeleton, min_confidence=0.0, association_threshold=40.0, units=None, label=None,
         **options):
    """Read a recording with a progress bar on stderr (``options``: more of ``load_recording``'s arguments)."""
    from ..io import load_recording, read_calibration
    cams = read_calibration(calibration, units=units)
    bar = Progress(label or f"reading {Path(keypoints).name}", 1)
    try:
        return load_recording(cams, keypoints, skeleton, min_confidence=min_confidence, progress=bar,
                              association_threshold=association_threshold, **options)
    finally:
        bar.close()


def solve_with_progress(problem, method: str, label: str | None = None, executor=None, chunk_frames=None,
                        exclude_views=None, **options):
    """``st_opt.solve`` in chunks of frames (:data:`CHUNK` by default) with a progress bar on stderr for long
    runs, here or on a Dask executor (``executor``: workers or a scheduler address); the one chunking path
    of the library. Frames of a chunk that failed are NaN with status ``failed`` (a warning says which)."""
    from ..drivers import solve
    F = problem.n_frames
    if F <= CHUNK and executor is None:
        return solve(problem, method, exclude_views=exclude_views, **options)
    bar = Progress(label or f"solving ({method})", F)
    try:
        return solve(problem, method, executor=executor, chunk_frames=chunk_frames or CHUNK, progress=bar,
                     exclude_views=exclude_views, **options)
    finally:
        bar.close()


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
    lines.append(f"frames without a usable solution: {len(bad)}"
                 + (f" (frames {frame_ranges(frames[bad], limit=None)})" if bad else ""))
    if flagged:
        lines.append(f"frames solved with flagged joints (partial / ill_conditioned): {len(flagged)} "
                     f"(frames {frame_ranges(frames[flagged], limit=None)})")
    if reference_lengths is not None:
        lines.append(f"PIB (bones within 0.8-1.2 of the given lengths): "
                     f"{metrics.pib(skeleton, result.joints, reference_lengths):.1f} %")
        lines.append(largest_length_error(skeleton, result, reference_lengths, frames))
    lines.append(certificate_line(result, frames))
    return lines


def certificate_line(result, frames) -> str:
    """The summary line of the certificates: the share of frames proven globally optimal and the largest
    proven relative gap left, (objective - lower bound) / objective, with its frame."""
    certified = np.atleast_1d(np.asarray(result.certified, dtype=bool))
    gap = np.atleast_1d(np.asarray(result.optimality_gap if result.optimality_gap is not None else np.nan,
                                   dtype=float))
    line = f"certified globally optimal: {certified.sum()} of {certified.size} frames ({100 * certified.mean():.1f} %)"
    if not np.isfinite(gap).any():
        return line + f"; no lower bounds ({result.solver!r} gives none: see `newton` or `sdp`)"
    f = int(np.nanargmax(gap))
    bounded = int(np.isfinite(gap).sum())
    return (line + f"; largest proven optimality gap {gap[f]:.2e} (frame {int(np.asarray(frames)[f])}; "
            f"{bounded} of {gap.size} frames have a lower bound)")


def largest_length_error(skeleton, result, lengths, frames) -> str:
    """The summary line of the largest relative bone-length error left in a frame with a usable solution."""
    usable = np.asarray(result.frame_ok, dtype=bool) & np.all(np.isfinite(result.joints), axis=(1, 2))
    if not usable.any():
        return "largest bone-length error of a usable frame: - (no usable frame)"
    rel = metrics.relative_bone_errors(skeleton, result.joints[usable], lengths)
    f, b = np.unravel_index(int(np.argmax(rel)), rel.shape)
    return (f"largest bone-length error of a usable frame: {100 * rel[f, b]:.2f} % of the given length "
            f"(bone {skeleton.bone_names[b]}, frame {int(np.asarray(frames)[usable][f])})")


def check_output_folder(path) -> Path:
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise DataError(f"{path}: cannot write, the folder {folder} does not exist")
    from ..io.results import RESULT_FORMATS
    if path.suffix.lower() not in RESULT_FORMATS:
        raise DataError(f"{path}: unknown output format {path.suffix or '(none)'!r}; expected "
                        f"{', '.join(RESULT_FORMATS[:-1])} or {RESULT_FORMATS[-1]}")
    return path
