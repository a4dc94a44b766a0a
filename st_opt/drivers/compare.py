"""``st_opt.compare``: one problem, several methods, each measured against a reference.

A driver: it calls :func:`st_opt.solve` and reads the shared diagnostics of each result.
"""

from __future__ import annotations

import numpy as np

from ..exceptions import ProblemError
from .solve import solve

__all__ = ["Comparison", "compare"]


class Comparison(list):
    """The rows of :func:`compare`: a list of dicts, one per method, that prints as a table.

    Per-frame quantities are arrays of shape (F,) for a batched problem and scalars for a
    single frame. The table summarises batched values (medians, maxima, shares).
    """

    reference: str = ""

    def table(self) -> str:
        cols = ["method", "status", "objective", "gap", "distance", "feasibility", "stationarity",
                "lower_bound", "certified", "opt_gap", "ms/frame"]
        lines = []
        for row in self:
            F = np.size(row["objective"])
            med = lambda v: float(np.nanmedian(v)) if np.size(v) and not np.all(np.isnan(v)) else float("nan")
            mx = lambda v: float(np.nanmax(v)) if np.size(v) and not np.all(np.isnan(v)) else float("nan")
            counts = {}
            for s in np.atleast_1d(row["status"]):
                counts[str(s)] = counts.get(str(s), 0) + 1
            lines.append([
                row["method"], ",".join(f"{k}:{v}" for k, v in sorted(counts.items())),
                f"{med(row['objective']):.6g}", f"{med(row['gap']):+.2e}", f"{mx(row['distance']):.3g}",
                f"{mx(row['feasibility']):.2e}", f"{med(row['stationarity']):.1e}",
                f"{med(row['lower_bound']):.6g}", f"{np.mean(row['certified']):.0%}", f"{mx(row['optimality_gap']):.1e}",
                f"{1e3 * row['time'] / max(F, 1):.3g}"])
        widths = [max(len(c), *(len(l[i]) for l in lines)) for i, c in enumerate(cols)]
        head = "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(cols, widths)))
        body = ["  ".join(v.ljust(w) if i < 2 else v.rjust(w) for i, (v, w) in enumerate(zip(l, widths)))
                for l in lines]
        note = (f"reference: {self.reference}; gap = (f - f_ref)/|f_ref| (median), distance = max joint distance "
                f"to the reference (max over frames), feasibility = max | |b_j| - L_j | (max), stationarity "
                f"relative (median), opt_gap = proven relative gap (f - lower_bound)/|f| (max; nan: no bound)")
        return "\n".join([head] + body + [note])

    def __str__(self) -> str:
        return self.table()

    def per_frame_rows(self) -> list[dict]:
        """Long format: one dict per (method, frame), for CSV files."""
        out = []
        keys = ("objective", "gap", "distance", "feasibility", "stationarity", "lower_bound", "certified",
                "optimality_gap", "reprojection_error", "status")
        for row in self:
            F = np.size(row["objective"])
            for f in range(F):
                item = {"method": row["method"], "frame": f}
                for k in keys:
                    v = np.atleast_1d(row[k])[f]
                    item[k] = str(v) if k == "status" else (bool(v) if k == "certified" else float(v))
                out.append(item)
        return out


def compare(problem, methods=("dlt", "ls", "st", "newton", "ipopt"), reference: str = "ipopt",
            threads: int | None = None) -> Comparison:
    """Solve one problem with several methods and measure each against a reference.

    Parameters
    ----------
    problem : Problem
    methods : sequence
        Method names, or ``(label, method, options)`` tuples to run a method with options
        (e.g. ``("st9", "st", {"n_steps": 9})``).
    reference : str
        The label (or method name) whose solution the others are measured against; it is
        solved too if it is not among ``methods``.

    Returns
    -------
    Comparison
        One row per method with ``method``, ``objective``, ``gap`` = (f - f_ref) / |f_ref|,
        ``distance`` (max joint distance to the reference, in length units), ``feasibility``,
        ``stationarity``, ``lower_bound``, ``certified``, ``optimality_gap`` (the proven relative gap
        between the objective and the method's own lower bound, NaN without one), ``time`` (seconds, whole call),
        ``status``, ``reprojection_error``, ``result`` (the full :class:`~st_opt.Result`).
    """
    specs = []
    for m in methods:
        if isinstance(m, str):
            specs.append((m, m, {}))
        elif isinstance(m, (tuple, list)) and len(m) == 3 and isinstance(m[2], dict):
            specs.append((str(m[0]), str(m[1]), dict(m[2])))
        else:
            raise ProblemError(f"methods: expected method names or (label, method, options) tuples, got {m!r}")
    results = {label: solve(problem, method, threads=threads, **opts) for label, method, opts in specs}
    if reference not in results:
        results[reference] = solve(problem, reference, threads=threads)
    ref = results[reference]
    out = Comparison()
    out.reference = reference
    for label, _, _ in specs:
        res = results[label]
        with np.errstate(invalid="ignore", divide="ignore"):
            gap = (np.asarray(res.objective) - np.asarray(ref.objective)) / np.abs(ref.objective)
            dist = np.nanmax(np.linalg.norm(np.asarray(res.joints) - np.asarray(ref.joints), axis=-1), axis=-1)
        out.append({"method": label, "objective": res.objective, "gap": gap, "distance": dist,
                    "feasibility": res.kkt.feasibility, "stationarity": res.kkt.stationarity,
                    "lower_bound": res.lower_bound, "certified": res.certified,
                    "optimality_gap": res.optimality_gap, "time": res.solve_time,
                    "status": res.status, "reprojection_error": res.reprojection_error, "result": res})
    return out
