"""Per-frame cost of each method on this machine, as ratios to ``dlt`` (paper Table 5).

Every method is timed in the same run on the same virtual data: ``st_opt.solve`` on a fresh
:class:`~st_opt.Problem` (so nothing but a backend's compiled solver is reused), after one
warm-up call that is not counted (IPOPT compiles its NLP, cvxpy its problem, on the first
call). The time is the median over ``repeats`` runs of the whole call divided by its frames.
The batched methods (dlt, ls, st, newton) are timed on ``frames`` frames; the per-frame
solvers (ipopt, sdp, lagrangian) on the first ``slow_frames`` of them.
"""

from __future__ import annotations

import statistics
import time
import warnings

from .. import synthetic
from ..exceptions import ProblemError
from ..formulations.problem import Problem
from ..drivers import solve
from ..solvers import available_solvers

__all__ = ["TIMED", "timing_rows", "format_timing"]

#: (label, method, options, batched) in the order of the table; unregistered methods are skipped.
TIMED = (
    ("dlt", "dlt", {}, True),
    ("st (3 steps)", "st", {"n_steps": 3}, True),
    ("st (9 steps)", "st", {"n_steps": 9}, True),
    ("newton", "newton", {}, True),
    ("ipopt", "ipopt", {}, False),
    ("sdp", "sdp", {}, False),
)
#: Seconds per frame: sdp is timed on at most this many frames and repeats.
SDP_FRAMES, SDP_REPEATS = 2, 2


def _positive(name, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ProblemError(f"{name}: expected a positive integer, got {value!r}")


def timing_rows(frames: int = 1000, slow_frames: int = 20, repeats: int = 5, cameras: int = 4,
                layout: str = "round", sigma: float = 4.0, seed: int = 0, threads: int | None = 1,
                progress=None) -> list[dict]:
    """Time each registered method of :data:`TIMED`.

    Returns
    -------
    list of dict
        ``method``, ``frames`` (timed per call), ``ms_per_frame`` (median over repeats),
        ``ratio_to_dlt``, ``status`` (counts of the last run), ``certified`` (share).
    """
    for name, value in (("frames", frames), ("slow_frames", slow_frames), ("repeats", repeats)):
        _positive(name, value)
    scene = synthetic.scene(cameras, layout, sigma, frames, seed=seed)
    available = set(available_solvers())
    rows = []
    for label, method, options, batched in TIMED:
        if method not in available:
            continue
        n = frames if batched else min(frames, slow_frames)
        reps = repeats
        if method == "sdp":                       # about 1-3 s per frame: a couple of frames suffice
            n, reps = min(n, SDP_FRAMES), min(repeats, SDP_REPEATS)
        make = lambda: Problem(scene.skeleton, scene.projections, scene.keypoints[:n],
                               bone_lengths=scene.bone_lengths[:n])
        times = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            solve(make().subset(slice(0, 1)), method, threads=threads, **options)       # warm-up, not counted
            for _ in range(reps):
                problem = make()
                t = time.perf_counter()
                res = solve(problem, method, threads=threads, **options)
                times.append(time.perf_counter() - t)
        rows.append({"method": label, "frames": n, "ms_per_frame": 1e3 * statistics.median(times) / n,
                     "status": res.status_counts(), "certified": float(res.certified.mean())})
        if progress is not None:
            progress(label, rows[-1]["ms_per_frame"])
    base = next((r["ms_per_frame"] for r in rows if r["method"] == "dlt"), None)
    for r in rows:
        r["ratio_to_dlt"] = r["ms_per_frame"] / base if base else float("nan")
    return rows


def format_timing(rows) -> str:
    """The timing table as plain text."""
    head = ["method", "frames", "ms/frame", "x dlt", "certified", "status"]
    body = [[r["method"], str(r["frames"]), f"{r['ms_per_frame']:.4g}", f"{r['ratio_to_dlt']:.3g}",
             f"{r['certified']:.0%}", ",".join(f"{k}:{v}" for k, v in sorted(r["status"].items()))] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    fmt = lambda cells: "  ".join(c.ljust(w) if i in (0, 5) else c.rjust(w) for i, (c, w) in
                                  enumerate(zip(cells, widths)))
    return "\n".join([fmt(head)] + [fmt(b) for b in body])
