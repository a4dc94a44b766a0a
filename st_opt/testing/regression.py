"""Accuracy baselines on the reference cases: what ``st-opt regress`` records and compares.

:func:`record` runs chosen methods on the reference cases and measures, per (method, case):

``distance_mm``
    the largest joint distance to the case's known answer over its frames, mm;
``objective_gap``
    the largest signed relative objective difference :math:`(f - f_{ref}) / \\max(|f_{ref}|, \\text{floor})`
    (negative: better than the known answer, as any exact method is on the official ST outputs);
``stationarity``, ``feasibility``
    the largest relative KKT residuals (``Result.kkt.stationarity``, ``relative_feasibility``);
``certified_share``, ``usable_share``
    the share of frames certified globally optimal, and reported usable;
``time_s``
    the solver's wall-clock seconds (``Result.solve_time``).

A method runs with its default options, except on the cases it produced, where it runs with the case's
options (``st`` on the official cases: the official code's). Cases a method does not support (``st`` on
a joint limit) are listed as unsupported, not run.

:func:`compare` re-runs a baseline's runs and lists what got worse beyond the stated tolerances, which the
baseline file carries (:data:`TOLERANCES`, editable): a lower-is-better measure regresses when
``now > baseline + rtol * |baseline| + atol``, a share when ``now < baseline - atol``. The relative part (1e-3)
absorbs the rounding of another platform or library build on deterministic methods (measured: bit-identical
reruns); the absolute parts are the accuracy the cases are known to (1e-6 mm, the exact cases' tolerance)
and a residual level far below every declared ``kkt_tolerance`` (1e-9). Time is compared only when a
factor is given (timing depends on the machine; speed is measured by the benchmarks).
"""

from __future__ import annotations

import json
import platform
import time
import warnings
from importlib import metadata

import numpy as np

from ..exceptions import DataError, StOptError, UnsupportedError

__all__ = ["TOLERANCES", "FORMAT", "DEFAULT_METHODS", "record", "compare", "measure", "load_baseline"]

FORMAT = "st-opt regress baseline, version 1"
DEFAULT_METHODS = ("st", "newton", "ipopt", "sqp")
#: Per measure: ("lower" | "higher", rtol, atol, what). Written into every baseline; compare uses the file's.
TOLERANCES = {
    "distance_mm": {"better": "lower", "rtol": 1e-3, "atol": 1e-6,
                    "what": "largest joint distance to the known answer over the case's frames, mm"},
    "objective_gap": {"better": "lower", "rtol": 1e-3, "atol": 1e-9,
                      "what": "largest (f - f_ref) / max(|f_ref|, floor) over the frames"},
    "stationarity": {"better": "lower", "rtol": 1e-3, "atol": 1e-9, "what": "largest relative KKT stationarity"},
    "feasibility": {"better": "lower", "rtol": 1e-3, "atol": 1e-9, "what": "largest relative feasibility"},
    "certified_share": {"better": "higher", "rtol": 0.0, "atol": 0.0, "what": "share of frames certified optimal"},
    "usable_share": {"better": "higher", "rtol": 0.0, "atol": 0.0, "what": "share of frames reported usable"},
}
#: With a time factor k, time regresses when now > k * baseline + TIME_SLACK seconds.
TIME_SLACK = 0.05
_PACKAGES = ("numpy", "scipy", "casadi", "cvxpy", "osqp", "clarabel", "scs")


def _number(v) -> float | None:
    """JSON-safe: non-finite values become None (read back as +inf for lower-is-better measures)."""
    v = float(v)
    return v if np.isfinite(v) else None


def _versions() -> dict:
    from .. import __version__
    out = {"st_opt": __version__, "python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def measure(method: str, case, options: dict | None = None) -> dict:
    """One run: ``method`` on ``case`` (with ``options``, default: the case's own for its own method, else
    none), measured as described in the module documentation; the options are recorded for information
    (non-finite numbers as strings, so that the file is plain JSON). Raises UnsupportedError when the
    method cannot solve the case."""
    from ..drivers import solve
    from .assertions import agreement
    if options is None:
        options = dict(case.options) if method == case.method else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                  # hard frames warn by design; the shares say it
        start = time.perf_counter()
        result = solve(case.problem, method, **options)
        wall = time.perf_counter() - start
    a = agreement(result, case)
    with np.errstate(invalid="ignore"):
        stat = np.nan_to_num(np.atleast_1d(np.asarray(result.kkt.stationarity, dtype=float)), nan=np.inf)
        feas = np.nan_to_num(np.atleast_1d(np.asarray(result.kkt.relative_feasibility, dtype=float)), nan=np.inf)
    shown = {k: (v if not isinstance(v, float) or np.isfinite(v) else str(v)) for k, v in options.items()}
    return {"method": method, "case": case.name, "family": case.family, "frames": case.n_frames, "options": shown,
            "distance_mm": _number(np.max(a["distance"])), "objective_gap": _number(np.max(a["objective_difference"])),
            "stationarity": _number(stat.max()), "feasibility": _number(feas.max()),
            "certified_share": float(np.mean(np.atleast_1d(result.certified))),
            "usable_share": float(np.mean(result.frame_ok)), "time_s": float(result.solve_time),
            "wall_s": float(wall)}


def _cases(select):
    from .cases import reference_cases
    return reference_cases(*select)


def record(methods=DEFAULT_METHODS, select=(), progress=None) -> dict:
    """Run ``methods`` on the reference cases ``select`` (families or names; default all) and return the
    baseline (a JSON-ready dict: the runs, the unsupported pairs, the tolerances, the library versions)."""
    from ..solvers import get_solver
    methods = [str(m).strip().lower() for m in methods]
    for m in methods:
        get_solver(m)                                       # unknown methods fail before any work
    cases = _cases(select)
    runs, unsupported = [], []
    for case in cases:
        for m in methods:
            try:
                runs.append(measure(m, case))
            except UnsupportedError as exc:
                unsupported.append({"method": m, "case": case.name, "reason": str(exc)})
            if progress is not None:
                progress(len(runs) + len(unsupported), len(cases) * len(methods))
    return {"format": FORMAT, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "versions": _versions(),
            "platform": platform.platform(), "methods": methods, "cases": list(select) or ["all"],
            "units": "distance_mm: mm (the reference cases' calibration units); time_s: seconds; the rest relative",
            "tolerances": TOLERANCES, "time_slack_s": TIME_SLACK, "runs": runs, "unsupported": unsupported}


def load_baseline(path) -> dict:
    """Read and validate a baseline file written by ``st-opt regress --record``."""
    from pathlib import Path
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(f"--baseline: {path}: no such file (write one with st-opt regress --record)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"--baseline: {path}: not a readable JSON baseline ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("runs"), list):
        raise DataError(f"--baseline: {path}: expected a baseline written by st-opt regress --record "
                        f"(format {FORMAT!r}), got {str(data)[:80]!r}")
    tolerances = data.get("tolerances")
    if not isinstance(tolerances, dict) or any(
            not isinstance(t, dict) or t.get("better") not in ("lower", "higher") or
            not all(isinstance(t.get(k), (int, float)) and t[k] >= 0 for k in ("rtol", "atol"))
            for t in tolerances.values()):
        raise DataError(f"--baseline: {path}: 'tolerances' must map each measure to better (lower|higher), rtol and "
                        f"atol (non-negative numbers)")
    for run in data["runs"]:
        if not isinstance(run, dict) or not isinstance(run.get("method"), str) or not isinstance(run.get("case"), str):
            raise DataError(f"--baseline: {path}: every run needs a method and a case, got {str(run)[:80]!r}")
    return data


def _allowed(old, rule):
    if rule["better"] == "lower":
        return np.inf if old is None else old + rule["rtol"] * abs(old) + rule["atol"]
    return -np.inf if old is None else old - rule["atol"]


def _worse(new, allowed, rule) -> bool:
    if rule["better"] == "lower":
        return (np.inf if new is None else new) > allowed
    return (-np.inf if new is None else new) < allowed


def compare(baseline: dict, methods=None, select=None, time_factor: float | None = None, progress=None):
    """Re-run the runs of ``baseline`` (those of ``methods`` and of the cases ``select`` only, when given) and
    compare. Returns ``(runs, regressions)``: the new measurements, and one dict per measure that got worse
    (``method``, ``case``, ``measure``, ``baseline``, ``now``, ``allowed``), plus runs that can no longer be
    made (a method no longer registered, a case gone, a solve that now raises)."""
    from ..solvers import available_solvers
    from .cases import reference_cases
    if time_factor is not None and not (isinstance(time_factor, (int, float)) and time_factor >= 1):
        raise StOptError(f"--time-factor: expected a number >= 1, got {time_factor!r}")
    cases = {c.name: c for c in reference_cases()}
    chosen = [r for r in baseline["runs"] if (methods is None or r["method"] in methods) and
              (select is None or r["case"] in select or r.get("family") in select)]
    rules = baseline["tolerances"]
    runs, regressions = [], []
    for i, old in enumerate(chosen):
        method, name = old["method"], old["case"]
        problem_text = None
        if method not in available_solvers():
            problem_text = f"method {method!r} is no longer registered"
        elif name not in cases:
            problem_text = f"case {name!r} is no longer among the reference cases"
        else:
            try:
                new = measure(method, cases[name])               # the options by the same rule as the recording
            except Exception as exc:  # noqa: BLE001 - a run that now fails has regressed, whatever it raises
                problem_text = f"solving now raises {type(exc).__name__}: {exc}"
        if problem_text is not None:
            regressions.append({"method": method, "case": name, "measure": "run", "baseline": "ran", "now": problem_text,
                                "allowed": "-"})
            continue
        runs.append(new)
        for key, rule in rules.items():
            if key not in old:
                continue
            allowed = _allowed(old[key], rule)
            if _worse(new.get(key), allowed, rule):
                regressions.append({"method": method, "case": name, "measure": key, "baseline": old[key],
                                    "now": new.get(key), "allowed": allowed})
        if time_factor is not None and old.get("time_s") is not None:
            allowed = time_factor * old["time_s"] + float(baseline.get("time_slack_s", TIME_SLACK))
            if new["time_s"] > allowed:
                regressions.append({"method": method, "case": name, "measure": "time_s", "baseline": old["time_s"],
                                    "now": new["time_s"], "allowed": allowed})
        if progress is not None:
            progress(i + 1, len(chosen))
    return runs, regressions


def summary_rows(runs) -> list[dict]:
    """Per method and family of cases: the number of cases and frames, and the worst of each measure."""
    out = []
    for m, family in dict.fromkeys((r["method"], r["family"]) for r in runs):
        mine = [r for r in runs if r["method"] == m and r["family"] == family]
        worst = lambda key: max((np.inf if r[key] is None else r[key]) for r in mine)
        frames = sum(r["frames"] for r in mine)
        out.append({"method": m, "family": family, "cases": len(mine), "frames": frames,
                    "distance_mm": worst("distance_mm"), "objective_gap": worst("objective_gap"),
                    "stationarity": worst("stationarity"), "feasibility": worst("feasibility"),
                    "certified": sum(r["certified_share"] * r["frames"] for r in mine) / frames,
                    "usable": sum(r["usable_share"] * r["frames"] for r in mine) / frames,
                    "time_s": sum(r["time_s"] for r in mine)})
    return sorted(out, key=lambda r: (r["method"], r["family"]))
