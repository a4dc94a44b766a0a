r"""The full virtual-camera study of Sec. 4.1 / 4.3: a grid of settings, methods and SCA steps.

A *setting* is (layout, number of cameras c, pixel noise sigma). Its poses and noise
come from :func:`~st_opt.experiments.virtual.setting_seed` alone, exactly as in
:func:`~st_opt.experiments.virtual.evaluate_setting`, so a setting gives the same
numbers whichever other settings run with it and however its frames are split.

The work is cut into *chunks*: one setting and a contiguous range of its frames. Every
chunk regenerates its setting's data (cheap) and solves its frames with every method;
:func:`run_study` maps the chunks over an executor (serial, a local Dask cluster or an
existing one: see :mod:`st_opt.experiments.distributed`), then gathers per-frame measures
in frame order and computes one row per (setting, lengths, method). The executor never
changes a number.

Bone lengths
------------
``"gt"``: each frame's true lengths (mirrored poses swap left and right).
``"estimated"`` (the paper's "*" rows): lengths from a simulated static trial of the same
subject seen by the same cameras under the same noise: ``static_frames`` frames of one
pose of the bundled subject held still, each with fresh noise, triangulated with ``dlt``;
the per-bone median over the frames, then each mirrored pair of bones replaced by its mean.
The trial draws from its own seed stream (a child of the setting's seed), so it does not
change the study frames.

Measures (lengths in mm)
------------------------
Per method: ``mpjpe_abs`` and ``mpjpe_median`` (mean and median over frames of the
per-frame MPJPE), ``mpjpe_rel`` (root-aligned), ``mpble``, ``mbls``, ``pib`` (a percentage; as in
:mod:`st_opt.metrics`, against each frame's *true* lengths), all over the frames with a
usable solution; ``solved`` is the share of those frames. ``outperform_rate``: share of
frames whose MPJPE is not worse than ``dlt``'s (:func:`st_opt.metrics.not_worse_than`: a frame
without an answer does not outperform; one where dlt has none and the method has a usable one
does: dlt leaves a joint NaN when dropping the view that sees it from behind leaves it one view).

For constrained methods, against the exact reference (``newton``, certified dual Newton with
its hard-case completion and ``certifier="sdp"``; the frames it cannot certify are finished by
IPOPT and bounded by the relaxation): ``gap_to_exact``, the median of
:math:`(f - f^\star) / |f^\star|` with f the objective of Eq. (4) (negative when a method
ends slightly off the lengths, as SCA does); ``distance_to_exact``, the median over frames
of the largest joint distance to the reference; ``diverged_share``, the share of frames
whose objective is more than twice the reference's (gap > 1) or that are unusable;
``certified_share``, the share of frames the reference certifies globally optimal.

Certificates, per setting (with ``check_relaxation``, the default; see
:mod:`st_opt.experiments.certificates`): every frame newton's dual and completion do not certify
is handed to ``sdp`` (its final certifier). ``tight_uncertified_share`` is the share of frames whose relaxation is tight (a
provable global optimum) that the reference left uncertified, which must be 0;
``remaining_gap_median`` the median proven relative gap (best feasible objective against the
best lower bound) of the frames left uncertified. These columns are the setting's, repeated on
each constrained method's row, like ``certified_share``.

The singular case
-----------------
Two cameras facing each other across the subject (c = 2 on the round layout) see depth
along their common axis only through perspective. :func:`collinear_cameras` detects any
layout whose cameras all lie on one line through the subject; each row carries that flag
(``singular``) and ``triangulation_condition``, the median over frames of the largest
condition number of a joint's 3x3 normal matrix :math:`H_i` (about 2-3 for a good layout).
Singular settings stay in every table and figure; :func:`summarize` names them.
"""

from __future__ import annotations

import csv
import math
import warnings
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .. import metrics, skeletons, synthetic
from .._validation import check_int, check_number
from ..exceptions import ProblemError
from ..formulations.problem import Problem
from ..drivers import solve
from ..solvers import get_solver
from .certificates import certificate_measures, certificate_row
from .distributed import check_executor, frame_chunks, map_chunks
from .virtual import _LAYOUT_IDS, setting_data, setting_seed

__all__ = ["DEFAULTS", "COLUMNS", "MethodSpec", "method_specs", "setting_data", "static_trial_lengths",
           "collinear_cameras", "check_grid", "ChunkTask", "run_chunk", "Study", "run_study", "summarize", "write_csv",
           "read_csv", "compact_table", "bone_metrics_rows", "bone_metrics_markdown"]

#: Defaults of the full study (``st-opt virtual`` without options).
DEFAULTS = {
    "layouts": ("round", "half"),
    "cameras": (2, 3, 4, 6, 8, 10),
    "sigmas": tuple(float(s) for s in range(2, 21, 2)),
    "methods": ("dlt", "ls", "st", "newton"),
    "n_steps": (1, 2, 3, 5, 9),
    "lengths": ("gt",),
    "frames": 1000,
    "seed": 0,
    "chunk_frames": 500,
    "static_frames": 50,
}

#: The exact reference of ``gap_to_exact`` and ``certified_share``, and its options.
EXACT_REFERENCE = "newton"
EXACT_OPTIONS = (("certifier", "sdp"),)
#: A frame has diverged when its objective exceeds the exact optimum by this relative gap.
DIVERGED_GAP = 1.0
#: Cameras are collinear with the subject when every direction is within this angle of the first's line.
COLLINEAR_DEGREES = 5.0
#: :func:`summarize` reports a rise of mpjpe_abs with more SCA steps when it exceeds this relative amount.
RISE_TOLERANCE = 0.01
_STATIC_STREAM = 1
_LENGTH_MODES = ("gt", "estimated")

#: Columns of results.csv, in order.
COLUMNS = ("layout", "cameras", "sigma", "lengths", "method", "n_steps", "frames", "mpjpe_abs", "mpjpe_median",
           "mpjpe_rel", "mpble", "mbls", "pib", "outperform_rate", "solved", "gap_to_exact", "distance_to_exact",
           "diverged_share", "certified_share", "tight_uncertified_share", "remaining_gap_median", "singular",
           "triangulation_condition", "failed_frames", "error")
#: The certificate columns of a constrained method's row (the setting's).
_CERTIFICATE_COLUMNS = ("certified_share", "tight_uncertified_share", "remaining_gap_median")


@dataclass(frozen=True)
class MethodSpec:
    """One method run of the study: its row label, registered name and options."""

    label: str
    method: str
    options: tuple = ()
    constrained: bool = False
    n_steps: int | None = None

    def solve(self, problem, threads=None):
        return solve(problem, self.method, threads=threads, **dict(self.options))


def method_specs(methods: Sequence[str], n_steps: Sequence[int] = (3,)) -> list[MethodSpec]:
    """The runs of a study: ``st`` once per entry of ``n_steps`` (labels ``st1``, ``st3``...),
    every other method once. Unknown methods raise :class:`~st_opt.SolverNotFound`."""
    steps = []
    for n in n_steps:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ProblemError(f"n_steps: expected positive integers, got {n!r}")
        if int(n) not in steps:
            steps.append(int(n))
    if not steps:
        raise ProblemError("n_steps: expected at least one number of SCA steps, got none")
    specs, seen = [], set()
    for name in methods:
        solver = get_solver(name)
        if solver.name in seen:
            raise ProblemError(f"methods: expected each method once, got {solver.name!r} twice")
        seen.add(solver.name)
        constrained = bool(solver.requires_bone_lengths)
        if solver.name == EXACT_REFERENCE:
            # the exact reference with its final certifier: sdp bounds (and, where tight, certifies) the
            # frames newton's dual and hard-case completion leave
            specs.append(MethodSpec(solver.name, solver.name, EXACT_OPTIONS, constrained))
        elif solver.name == "st":
            # SCA as the paper runs it: no fallback to newton, so that divergence shows in the study
            specs += [MethodSpec(f"st{n}", "st", (("n_steps", n), ("fallback", "none")), True, n) for n in steps]
        else:
            # the study's numbers do not depend on its chunks: every frame solved independently of the others
            specs.append(MethodSpec(solver.name, solver.name, tuple(solver.frame_independent_options.items()),
                                    constrained))
    if not specs:
        raise ProblemError("methods: expected at least one method, got none")
    return specs


def _skeleton():
    return skeletons.get("h36m")


def static_trial_lengths(layout: str, n_cameras: int, sigma: float, seed: int, n_frames: int = 50,
                         threads=None) -> np.ndarray:
    """Bone lengths estimated from a simulated static trial (the paper's protocol).

    One pose of the bundled subject (drawn from the base poses, not mirrored, randomly
    turned about the vertical) is held for ``n_frames`` frames; each frame gets fresh
    Gaussian noise of ``sigma`` pixels in the setting's cameras and is triangulated with
    ``dlt``. The estimate is the per-bone median over frames, with each mirrored pair of
    bones replaced by its mean.

    Returns
    -------
    ndarray, shape (J-1,)
        Lengths in mm, h36m bone order.
    """
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise ProblemError(f"static_frames: expected a positive integer, got {n_frames!r}")
    parent = setting_seed(seed, layout, n_cameras, sigma)
    rng = np.random.default_rng(np.random.SeedSequence(parent.entropy, spawn_key=(_STATIC_STREAM,)))
    skel = _skeleton()
    P = synthetic.camera_ring(n_cameras, layout)
    pose = synthetic.sample_poses(1, rng, rotate=True, mirror=False)
    trial = np.repeat(pose, int(n_frames), axis=0)
    keypoints = synthetic.add_noise(synthetic.project(P, trial), sigma, rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        joints = solve(Problem(skel, P, keypoints), "dlt", threads=threads).joints
    lengths = np.nanmedian(skel.bone_lengths(joints), axis=0)
    for a, b in skel.bone_pairs():
        lengths[a] = lengths[b] = 0.5 * (lengths[a] + lengths[b])
    return lengths


def collinear_cameras(projections, target=(0.0, 0.0, 0.0), degrees: float = COLLINEAR_DEGREES) -> bool:
    """Whether every camera lies on one line through ``target`` (the singular layout for SCA).

    Parameters
    ----------
    projections : array_like, shape (C, 3, 4)
    target : array_like, shape (3,)
        The subject's position (the virtual study's subject stands at the origin), in the
        calibration's units.
    degrees : float
        Tolerance on the angle between a camera's direction to the target and the first
        camera's line.

    Returns
    -------
    bool
        True for two cameras facing each other across the subject (or more on one line).
    """
    P = np.asarray(projections, dtype=float)
    centres = -np.linalg.solve(P[:, :, :3], P[:, :, 3:])[..., 0]       # C = -M^{-1} p4
    d = centres - np.asarray(target, dtype=float)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    sines = np.linalg.norm(np.cross(d[0], d), axis=1)
    return bool(np.all(sines <= math.sin(math.radians(degrees))))


def _condition(problem) -> np.ndarray:
    """Per frame, the largest condition number of a joint's normal matrix H_i, shape (F,)."""
    ev = np.linalg.eigvalsh(problem.algebraic.hessian_blocks)       # (F, J, 3), ascending
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.max(ev[..., -1] / ev[..., 0], axis=1)


@dataclass(frozen=True)
class ChunkTask:
    """One unit of work: frames ``start:stop`` of a setting, every method, every lengths mode."""

    layout: str
    cameras: int
    sigma: float
    frames: int
    start: int
    stop: int
    seed: int
    specs: tuple
    lengths: tuple = ("gt",)
    static_frames: int = 50
    threads: int | None = None
    check_relaxation: bool = True

    @property
    def label(self) -> str:
        return f"{self.layout} c={self.cameras} sigma={self.sigma:g} frames {self.start}-{self.stop - 1}"


def _per_frame(skel, res, truth):
    joints = res.joints
    return {
        "error": metrics.per_frame_mpjpe(joints, truth),
        "error_rel": metrics.per_frame_mpjpe(joints, truth, root=skel.root),
        "lengths": skel.bone_lengths(joints),
        "ok": res.frame_ok & np.all(np.isfinite(joints), axis=(1, 2)),
        "finite": np.all(np.isfinite(joints), axis=(1, 2)),
        "objective": np.asarray(res.objective, dtype=float),
    }


def run_chunk(task: ChunkTask) -> dict:
    """Solve one chunk with every method; per-frame measures (see the module docs).

    Returns
    -------
    dict
        ``true_lengths`` (n, J-1), ``condition`` (n,), ``singular`` (bool), and per lengths mode
        ``modes[mode] = {"lengths": (J-1,) or None, "certificates": None or a dict of (n,) arrays
        (``certified``, ``tight_uncertified``, ``remaining_gap``, see
        :func:`~st_opt.experiments.certificates.certificate_measures`), "runs": {label: per-frame dict}}`` with ``error``, ``error_rel``, ``lengths``, ``ok``,
        ``objective`` and, for constrained methods, ``gap`` and ``distance`` (n,).
    """
    skel = _skeleton()
    P, truth, keypoints = setting_data(task.layout, task.cameras, task.sigma, task.frames, task.seed)
    sl = slice(task.start, task.stop)
    truth, keypoints = truth[sl], keypoints[sl]
    true_lengths = skel.bone_lengths(truth)
    out = {"true_lengths": true_lengths, "singular": collinear_cameras(P), "modes": {}}
    baseline_runs = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # unusable frames are counted, not warned about
        for mode in task.lengths:
            if mode == "gt":
                lengths, given = true_lengths, None
            else:
                given = static_trial_lengths(task.layout, task.cameras, task.sigma, task.seed, task.static_frames,
                                             task.threads)
                lengths = np.broadcast_to(given, true_lengths.shape)
            problem = Problem(skel, P, keypoints, bone_lengths=lengths)
            if "condition" not in out:
                out["condition"] = _condition(problem)
            runs, results = {}, {}
            for spec in task.specs:
                if not spec.constrained and spec.label in baseline_runs:
                    runs[spec.label] = baseline_runs[spec.label]
                    continue
                res = spec.solve(problem, task.threads)
                results[spec.label] = res
                runs[spec.label] = _per_frame(skel, res, truth)
                if not spec.constrained:
                    baseline_runs[spec.label] = runs[spec.label]
            if "dlt" not in baseline_runs:
                baseline_runs["dlt"] = _per_frame(skel, solve(problem, "dlt", threads=task.threads), truth)
            certificates = None
            if any(s.constrained for s in task.specs):
                exact = results.get(EXACT_REFERENCE)
                if exact is None:
                    exact = solve(problem, EXACT_REFERENCE, threads=task.threads, **dict(EXACT_OPTIONS))
                certified = np.asarray(exact.certified, dtype=bool)
                if task.check_relaxation:
                    measures = certificate_measures(problem, exact, threads=task.threads)
                else:
                    measures = {"tight_uncertified": np.zeros(certified.size, dtype=bool),
                                "remaining_gap": np.full(certified.size, np.nan)}
                certificates = {"certified": certified, "tight_uncertified": measures["tight_uncertified"],
                                "remaining_gap": measures["remaining_gap"]}
                f_star = np.asarray(exact.objective, dtype=float)
                for spec in task.specs:
                    if spec.constrained:
                        res = results[spec.label]
                        with np.errstate(invalid="ignore", divide="ignore"):
                            runs[spec.label]["gap"] = (np.asarray(res.objective) - f_star) / np.abs(f_star)
                            runs[spec.label]["distance"] = np.max(
                                np.linalg.norm(res.joints - exact.joints, axis=-1), axis=-1)
            out["modes"][mode] = {"lengths": given, "certificates": certificates, "runs": runs,
                                  "dlt_error": baseline_runs["dlt"]["error"]}
    return out


def _nan_stat(fn, values):
    values = np.asarray(values, dtype=float)
    return float(fn(values)) if values.size and np.any(np.isfinite(values)) else float("nan")


def _row_measures(run: dict, true_lengths: np.ndarray, dlt_error: np.ndarray, certificates,
                  constrained: bool) -> dict:
    # Accuracy is measured over every frame with an answer (finite joints), flagged or not, so that a
    # flag (ill_conditioned, numerical_error...) never hides a bad frame from the averages; the share
    # of frames with a usable status is reported separately as "solved".
    ok = run["ok"]
    has = run.get("finite", ok)
    err = run["error"][has]
    est = run["lengths"][has]
    L = true_lengths[has]
    n = int(has.sum())
    row = {
        "mpjpe_abs": float(err.mean()) if n else float("nan"),
        "mpjpe_median": float(np.median(err)) if n else float("nan"),
        "mpjpe_rel": float(run["error_rel"][has].mean()) if n else float("nan"),
        # The definitions of st_opt.metrics.mpble / mbls / pib, over the frames with an answer:
        "mpble": float(np.abs(est - L).mean()) if n else float("nan"),
        "mbls": float(np.sqrt((est - L).var(axis=0).mean())) if n else float("nan"),
        "pib": 100.0 * float(np.mean((est / L >= 0.8) & (est / L <= 1.2))) if n else float("nan"),   # %
        "outperform_rate": float(np.mean(metrics.not_worse_than(run["error"], dlt_error, ok))) if ok.size else float("nan"),
        "solved": float(ok.mean()) if ok.size else float("nan"),
    }
    if constrained and "gap" in run:
        gap = run["gap"]
        usable = has & np.isfinite(gap)
        row["gap_to_exact"] = _nan_stat(np.median, gap[usable])
        row["distance_to_exact"] = _nan_stat(np.median, run["distance"][usable])
        row["diverged_share"] = float(np.mean(~usable | (np.where(usable, gap, 0.0) > DIVERGED_GAP)))
        row.update(certificate_row(certificates))
    else:
        row.update(gap_to_exact="", distance_to_exact="", diverged_share="", **dict.fromkeys(_CERTIFICATE_COLUMNS, ""))
    return row


def _setting_rows(setting, tasks, results, errors, lengths_modes, specs) -> list[dict]:
    """Rows of one setting from its chunks' results (in frame order); failed chunks are marked."""
    layout, cameras, sigma = setting
    done = [r for r in results if r is not None]
    failed_frames = sum(t.stop - t.start for t, r in zip(tasks, results) if r is None)
    error = "; ".join(dict.fromkeys(errors)) if errors else ""
    cat = lambda parts: np.concatenate(parts) if parts else np.zeros(0)
    rows = []
    for mode in lengths_modes:
        if done:
            true_lengths = np.concatenate([r["true_lengths"] for r in done])
            dlt_error = cat([r["modes"][mode]["dlt_error"] for r in done])
            certificates = (None if done[0]["modes"][mode]["certificates"] is None
                            else {k: cat([r["modes"][mode]["certificates"][k] for r in done])
                                  for k in done[0]["modes"][mode]["certificates"]})
            condition = _nan_stat(np.median, cat([r["condition"] for r in done]))
            singular = bool(done[0]["singular"])
        for spec in specs:
            row = {"layout": layout, "cameras": cameras, "sigma": sigma, "lengths": mode, "method": spec.label,
                   "n_steps": "" if spec.n_steps is None else spec.n_steps}
            if done:
                run = {k: cat([r["modes"][mode]["runs"][spec.label][k] for r in done])
                       for k in done[0]["modes"][mode]["runs"][spec.label]}
                row["frames"] = int(run["ok"].size)
                row.update(_row_measures(run, true_lengths, dlt_error, certificates, spec.constrained))
                row["singular"] = singular
                row["triangulation_condition"] = condition
            else:
                row["frames"] = 0
                row.update({c: float("nan") for c in COLUMNS[7:15]})
                row.update(gap_to_exact="", distance_to_exact="", diverged_share="",
                           **dict.fromkeys(_CERTIFICATE_COLUMNS, ""))
                if spec.constrained:
                    row.update({c: float("nan") for c in ("gap_to_exact", "distance_to_exact", "diverged_share")
                                + _CERTIFICATE_COLUMNS})
                row["singular"] = ""
                row["triangulation_condition"] = float("nan")
            row["failed_frames"] = failed_frames
            row["error"] = error
            rows.append(row)
    return rows


@dataclass
class Study:
    """The outcome of :func:`run_study`.

    Attributes
    ----------
    rows : list of dict
        One per (layout, cameras, sigma, lengths, method label), keys :data:`COLUMNS`.
    failures : list of ChunkFailure
        Chunks that failed; their settings' rows carry ``failed_frames`` and ``error``.
    executor : str
    elapsed : float
        Seconds, wall clock.
    config : dict
        The arguments of the run.
    """

    rows: list
    failures: list
    executor: str
    elapsed: float
    config: dict = field(default_factory=dict)


def check_grid(layouts, cameras, sigmas, lengths, frames, chunk_frames, static_frames, seed=DEFAULTS["seed"]):
    """Refuse a grid no study can run, before any work (camera counts are left to their own chunks)."""
    for layout in layouts:
        if layout not in _LAYOUT_IDS:
            raise ProblemError(f"layouts: expected names from {sorted(_LAYOUT_IDS)}, got {layout!r}")
    check_int(seed, "seed", 0)
    for sigma in sigmas:
        check_number(sigma, "sigmas", 0, what="pixel noise levels")
    for mode in lengths:
        if mode not in _LENGTH_MODES:
            raise ProblemError(f"lengths: expected 'gt' and/or 'estimated', got {mode!r}")
    for name, value in (("frames", frames), ("chunk_frames", chunk_frames), ("static_frames", static_frames)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ProblemError(f"{name}: expected a positive integer, got {value!r}")
    for name, values in (("layouts", layouts), ("cameras", cameras), ("sigmas", sigmas), ("lengths", lengths)):
        if len(values) == 0:
            raise ProblemError(f"{name}: expected at least one value, got none")
        if len(set(values)) != len(values):
            raise ProblemError(f"{name}: expected distinct values, got {list(values)}")


def run_study(layouts=DEFAULTS["layouts"], cameras=DEFAULTS["cameras"], sigmas=DEFAULTS["sigmas"],
              methods=DEFAULTS["methods"], n_steps=DEFAULTS["n_steps"], lengths=DEFAULTS["lengths"],
              frames: int = DEFAULTS["frames"], seed: int = DEFAULTS["seed"],
              chunk_frames: int = DEFAULTS["chunk_frames"], static_frames: int = DEFAULTS["static_frames"],
              workers: int | None = None, scheduler: str | None = None, client=None,
              progress: Callable | None = None, connect_timeout: float = 30.0,
              check_relaxation: bool = True) -> Study:
    """Run the virtual study on a grid of settings.

    Parameters
    ----------
    layouts : sequence of {"round", "half"}
    cameras : sequence of int
        Camera counts. A count the library refuses (below 2) fails its own chunks only.
    sigmas : sequence of float
        Pixel noise levels, finite and >= 0 (checked before any work).
    methods : sequence of str
        Registered methods (checked before any work); ``st`` runs once per ``n_steps``.
    n_steps : sequence of int
    lengths : sequence of {"gt", "estimated"}
    frames : int
        Frames per setting.
    seed : int
    chunk_frames : int
        Frames per chunk (the unit of work). Results do not depend on it.
    static_frames : int
        Frames of the simulated static trial (``lengths="estimated"``).
    workers, scheduler, client
        The executor (see :func:`~st_opt.experiments.distributed.map_chunks`); none: serial.
    progress : callable, optional
        ``progress(done, total, label, error)`` after each chunk.
    connect_timeout : float
        Seconds to wait for ``scheduler``.
    check_relaxation : bool
        Hand the frames the exact reference does not certify to ``sdp`` for the certificate columns
        (``tight_uncertified_share``, ``remaining_gap_median``; empty without it). Costs one relaxation
        per such frame.

    Returns
    -------
    Study
    """
    layouts, cameras, sigmas, lengths = list(layouts), list(cameras), [float(s) for s in sigmas], list(lengths)
    check_grid(layouts, cameras, sigmas, lengths, frames, chunk_frames, static_frames, seed)
    check_executor(workers, scheduler, client)
    specs = tuple(method_specs(methods, n_steps))
    threads = None if workers is None and scheduler is None and client is None else 1
    settings = [(l, c, s) for l in layouts for c in cameras for s in sigmas]
    tasks, owner = [], []
    for k, (layout, c, s) in enumerate(settings):
        for sl in frame_chunks(int(frames), int(chunk_frames)):
            tasks.append(ChunkTask(layout, c, s, int(frames), sl.start, sl.stop, int(seed), specs, tuple(lengths),
                                   int(static_frames), threads, bool(check_relaxation)))
            owner.append(k)
    run = map_chunks(run_chunk, tasks, workers=workers, scheduler=scheduler, client=client,
                     labels=[t.label for t in tasks], progress=progress, connect_timeout=connect_timeout)
    errors = {f.index: f.error for f in run.failures}
    rows = []
    for k, setting in enumerate(settings):
        idx = [i for i, o in enumerate(owner) if o == k]
        rows += _setting_rows(setting, [tasks[i] for i in idx], [run.results[i] for i in idx],
                              [errors[i] for i in idx if i in errors], lengths, specs)
    config = {"layouts": layouts, "cameras": cameras, "sigmas": sigmas, "methods": list(methods),
              "n_steps": list(n_steps), "lengths": lengths, "frames": int(frames), "seed": int(seed),
              "chunk_frames": int(chunk_frames), "static_frames": int(static_frames),
              "check_relaxation": bool(check_relaxation)}
    return Study(rows, list(run.failures), run.executor, run.elapsed, config)


# -- output ------------------------------------------------------------------------------

def _cell(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_csv(rows, path) -> None:
    """Write study rows to ``path`` atomically (columns :data:`COLUMNS`; floats at full precision;
    lengths in mm, noise in pixels)."""
    from ..io._atomic import atomic_write
    with atomic_write(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for row in rows:
            w.writerow([_cell(row.get(c, "")) for c in COLUMNS])


def read_csv(path) -> list[dict]:
    """Read a results.csv back (numbers as float/int, flags as bool, empty cells as None)."""
    ints = {"cameras", "n_steps", "frames", "failed_frames"}
    text = {"layout", "lengths", "method", "error"}
    out = []
    with open(path, newline="") as fh:
        for rec in csv.DictReader(fh):
            row = {}
            for k, v in rec.items():
                if k in text:
                    row[k] = v
                elif v == "":
                    row[k] = None
                elif k == "singular":
                    row[k] = v == "true"
                elif k in ints:
                    row[k] = int(v)
                else:
                    row[k] = float(v)
            out.append(row)
    return out


def _fmt(v, digits=1) -> str:
    if v is None or v == "" or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and abs(v) >= 1e5:
        return f"{v:.1e}"
    return f"{v:.{digits}f}"


def _markdown(header, body) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines)


def _st_labels(rows):
    return sorted({r["method"] for r in rows if str(r["method"]).startswith("st") and r.get("n_steps") not in
                   (None, "")}, key=lambda m: int(m[2:]))


def compact_table(rows, sigma: float | None = None, lengths: str = "gt", methods=None, rate_methods=None) -> str:
    """A markdown table per (layout, cameras): MPJPE (mm) of each method at one ``sigma`` and,
    for each st label, the *smallest* outperform rate over all sigmas; singular settings marked.
    ``methods`` / ``rate_methods`` select the labels of the two groups of columns (default: all)."""
    rows = [r for r in rows if r["lengths"] == lengths]
    sigmas = sorted({r["sigma"] for r in rows})
    if sigma is None or sigma not in sigmas:
        sigma = sigmas[len(sigmas) // 2]
    methods = list(dict.fromkeys(r["method"] for r in rows)) if methods is None else list(methods)
    st = _st_labels(rows) if rate_methods is None else list(rate_methods)
    header = ["layout", "c"] + [f"{m} @{sigma:g}px" for m in methods] + [f"min rate {m}" for m in st] + ["singular"]
    body = []
    for layout in dict.fromkeys(r["layout"] for r in rows):
        for c in sorted({r["cameras"] for r in rows if r["layout"] == layout}):
            sel = [r for r in rows if r["layout"] == layout and r["cameras"] == c]
            at = {r["method"]: r for r in sel if r["sigma"] == sigma}
            line = [layout, str(c)] + [_fmt(at.get(m, {}).get("mpjpe_abs")) for m in methods]
            for m in st:
                rates = [r["outperform_rate"] for r in sel if r["method"] == m]
                line.append(_fmt(min(rates) if rates else None, 3))
            line.append("yes" if any(r.get("singular") is True for r in sel) else "no")
            body.append(line)
    return _markdown(header, body)


def bone_metrics_rows(rows, cameras: int, sigma: float) -> list[dict]:
    """The Table 4 analogue: per (layout, lengths, method) at one (cameras, sigma); estimated-length
    rows get a ``*`` after the method, as in the paper."""
    out = []
    for r in rows:
        if r["cameras"] == cameras and r["sigma"] == sigma:
            constrained = r.get("gap_to_exact") not in (None, "")
            label = r["method"] + ("*" if r["lengths"] == "estimated" and constrained else "")
            if r["lengths"] == "estimated" and not constrained:
                continue      # baselines do not use lengths: their rows equal the gt rows
            out.append({"layout": r["layout"], "method": label, "mpjpe_abs": r["mpjpe_abs"],
                        "mpjpe_rel": r["mpjpe_rel"], "mpble": r["mpble"], "mbls": r["mbls"], "pib": r["pib"]})
    return out


def bone_metrics_markdown(rows, cameras: int, sigma: float) -> str:
    items = bone_metrics_rows(rows, cameras, sigma)
    header = ["layout", "method", "MPJPE abs (mm)", "MPJPE rel (mm)", "MPBLE (mm)", "MBLS (mm)", "PIB (%)"]
    body = [[r["layout"], r["method"], _fmt(r["mpjpe_abs"]), _fmt(r["mpjpe_rel"]), _fmt(r["mpble"]),
             _fmt(r["mbls"]), _fmt(r["pib"] if isinstance(r["pib"], float) else None)] for r in items]
    return (f"Bone metrics at c = {cameras}, sigma = {sigma:g} px (\"*\": lengths estimated from a simulated "
            f"static trial)\n\n" + _markdown(header, body))


def _certificate_lines(rows) -> list:
    """The certificate findings of one lengths mode: certified share, tight-but-uncertified share, gap left."""
    per_setting = {}
    for r in rows:
        if isinstance(r.get("certified_share"), float):
            per_setting.setdefault((r["layout"], r["cameras"], r["sigma"]), r)
    if not per_setting:
        return []
    cert = [r["certified_share"] for r in per_setting.values()]
    tight = [r["tight_uncertified_share"] for r in per_setting.values()
             if isinstance(r.get("tight_uncertified_share"), float)]
    gaps = [r["remaining_gap_median"] for r in per_setting.values() if isinstance(r.get("remaining_gap_median"), float)]
    line = f"  the exact reference ({EXACT_REFERENCE}, sdp as final certifier) certifies {min(cert):.1%}..{max(cert):.1%} of frames per setting"
    if tight:
        line += (f"; frames with a tight relaxation left uncertified: {max(tight):.1%} at most (must be 0)"
                 + (f"; median proven gap of the rest {min(gaps):.1e}..{max(gaps):.1e} over the settings with "
                    f"such frames" if gaps else "; no frame left uncertified"))
    return [line]


def summarize(rows, failures=()) -> str:
    """Plain-text findings: the paper's claims checked on these rows, singular settings, failures."""
    lines = []
    for mode in dict.fromkeys(r["lengths"] for r in rows):
        sel = [r for r in rows if r["lengths"] == mode and r["frames"]]
        st = _st_labels(sel)
        lines.append(f"lengths = {mode}:")
        for m in st:
            rs = [r for r in sel if r["method"] == m]
            worst = min(rs, key=lambda r: r["outperform_rate"])
            multi = [r for r in rs if r["cameras"] > 2]
            line = (f"  {m} not worse than dlt in >= {worst['outperform_rate']:.1%} of frames at every setting "
                    f"(lowest: {worst['layout']} c={worst['cameras']} sigma={worst['sigma']:g})")
            if multi:
                w2 = min(multi, key=lambda r: r["outperform_rate"])
                line += f"; with c > 2: >= {w2['outperform_rate']:.1%} ({w2['layout']} c={w2['cameras']} " \
                        f"sigma={w2['sigma']:g})"
            lines.append(line)
        if len(st) > 1:
            by_setting = {}
            for r in sel:
                if r["method"] in st:
                    by_setting.setdefault((r["layout"], r["cameras"], r["sigma"]), {})[r["method"]] = r
            rising, small, rising_div = [], 0.0, 0
            for key, runs in by_setting.items():
                seq = [runs[m] for m in st if m in runs]
                for a, b in zip(seq, seq[1:]):
                    rise = b["mpjpe_abs"] / a["mpjpe_abs"] - 1.0
                    if rise > RISE_TOLERANCE:
                        rising.append(key)
                        if isinstance(b.get("diverged_share"), float) and b["diverged_share"] > 0:
                            rising_div += 1
                        break
                    small = max(small, rise)
            med = {m: float(np.median([r["mpjpe_abs"] for r in sel if r["method"] == m])) for m in st}
            lines.append("  median over settings of mpjpe_abs (mm): " +
                         ", ".join(f"{m} {_fmt(v, 2)}" for m, v in med.items()))
            lines.append(f"  mpjpe_abs rises by more than {RISE_TOLERANCE:.0%} somewhere along {', '.join(st)} in "
                         f"{len(rising)} of {len(by_setting)} settings ({rising_div} of them with diverged frames, "
                         f"objective > {1 + DIVERGED_GAP:g}x the exact optimum, at the step count where it rises); "
                         f"elsewhere the largest rise is {small:.2%}")
            if rising:
                lines.append("    " + ", ".join(f"{l} c={c} sigma={s:g}" for l, c, s in rising))
        lines += _certificate_lines(sel)
    singular = sorted({(r["layout"], r["cameras"]) for r in rows if r.get("singular") is True})
    for layout, c in singular:
        rs = [r for r in rows if r["layout"] == layout and r["cameras"] == c and r["frames"]]
        mode = rs[0]["lengths"] if rs else ""
        cond = float(np.nanmedian([r["triangulation_condition"] for r in rs])) if rs else float("nan")
        lines.append(f"SINGULAR: {layout} layout with c={c}: the cameras are collinear with the subject (median "
                     f"triangulation condition {_fmt(cond, 0)}); kept in every table and figure. "
                     f"Ranges over sigma (lengths = {mode}):")
        for m in dict.fromkeys(r["method"] for r in rs):
            mr = [r for r in rs if r["method"] == m and r["lengths"] == mode]
            text = (f"    {m}: mpjpe_abs {_fmt(min(r['mpjpe_abs'] for r in mr))}..{_fmt(max(r['mpjpe_abs'] for r in mr))}"
                    f" mm (median frame {_fmt(min(r['mpjpe_median'] for r in mr))}.."
                    f"{_fmt(max(r['mpjpe_median'] for r in mr))}), not worse than dlt in "
                    f"{min(r['outperform_rate'] for r in mr):.1%}..{max(r['outperform_rate'] for r in mr):.1%}")
            div = [r["diverged_share"] for r in mr if isinstance(r.get("diverged_share"), float)]
            cert = [r["certified_share"] for r in mr if isinstance(r.get("certified_share"), float)]
            if div:
                text += f", diverged {min(div):.1%}..{max(div):.1%}"
            if cert:
                text += f", exact reference certified {min(cert):.1%}..{max(cert):.1%}"
            lines.append(text)
    failed = [r for r in rows if r.get("error")]
    if failures or failed:
        lines.append(f"FAILED: {len(failures)} chunk(s) failed; their settings' rows carry failed_frames and error:")
        lines += [f"  {f}" for f in failures]
    return "\n".join(lines)
