"""``st-opt regress``: pin the accuracy of methods on the reference cases (a JSON baseline), and compare.

``--record FILE`` runs the methods on the cases and writes the baseline; ``--baseline FILE`` re-runs its
runs and exits 1, with a table of what regressed, when anything got worse beyond the tolerances stated in
the file (:mod:`st_opt.testing.regression`). For CI: record before a dependency upgrade, compare after.
"""

from __future__ import annotations

import json
import sys

EXIT = "exit status: 0 nothing regressed (or the baseline was written), 1 something regressed, 2 bad arguments"


def _fmt(v) -> str:
    if v is None:
        return "not finite"
    if isinstance(v, str):
        return v
    return f"{v:.3e}"


def _table(rows, columns) -> str:
    cells = [[label for label, _ in columns]] + [[fmt(r) for _, fmt in columns] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(columns))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in cells)


def _summary(runs) -> str:
    from ..testing.regression import summary_rows
    return _table(summary_rows(runs), [
        ("method", lambda r: r["method"]), ("family", lambda r: r["family"]), ("cases", lambda r: str(r["cases"])), ("frames", lambda r: str(r["frames"])),
        ("max distance (mm)", lambda r: _fmt(r["distance_mm"])), ("max objective gap", lambda r: _fmt(r["objective_gap"])),
        ("max stationarity", lambda r: _fmt(r["stationarity"])), ("max rel. feasibility", lambda r: _fmt(r["feasibility"])),
        ("certified", lambda r: f"{r['certified']:.0%}"), ("usable", lambda r: f"{r['usable']:.0%}"),
        ("time (s)", lambda r: f"{r['time_s']:.3g}")])


def _split(text, what):
    from ..exceptions import DataError
    items = [t.strip() for t in str(text).split(",") if t.strip()]
    if not items:
        raise DataError(f"--{what}: expected a comma-separated list, got {text!r}")
    return items


def run(args) -> int:
    from ..exceptions import DataError
    from ..io._atomic import atomic_write
    from ..testing import regression
    from ..testing.cases import reference_cases
    select = tuple(_split(args.cases, "cases")) if args.cases else ()
    reference_cases(*select)                                  # unknown families or names: one line, exit 2
    if args.record:
        methods = _split(args.methods, "methods") if args.methods else list(regression.DEFAULT_METHODS)
        if args.time_factor is not None:
            raise DataError("--time-factor: only with --baseline (a recording compares nothing)")
        from pathlib import Path
        folder = Path(args.record).parent
        if not folder.is_dir():
            raise DataError(f"--record: {args.record}: cannot write, the folder {folder} does not exist")
        baseline = regression.record(methods, select)
        with atomic_write(args.record) as fh:
            json.dump(baseline, fh, indent=1, allow_nan=False)            # plain JSON: non-finite values are null
            fh.write("\n")
        runs = baseline["runs"]
        print(f"st-opt regress: {len(runs)} runs ({', '.join(baseline['methods'])} on {len(reference_cases(*select))} "
              f"reference cases; {len(baseline['unsupported'])} unsupported pairs skipped); distances in mm")
        print(_summary(runs))
        print(f"baseline written: {args.record}")
        return 0
    baseline = regression.load_baseline(args.baseline)
    methods = set(_split(args.methods, "methods")) if args.methods else None
    runs, regressions = regression.compare(baseline, methods, set(select) if select else None, args.time_factor)
    versions = baseline.get("versions", {})
    recorded = ", ".join(f"{k} {v}" for k, v in versions.items() if v)
    if not runs and not regressions:
        raise DataError(f"--baseline: {args.baseline}: no run matches --methods/--cases")
    if regressions:
        print(f"st-opt regress: {len(regressions)} measure(s) regressed beyond the stated tolerances in "
              f"{len({(r['method'], r['case']) for r in regressions})} of {len(runs) + sum(r['measure'] == 'run' for r in regressions)} "
              f"runs (baseline {args.baseline}, recorded with {recorded})")
        print(_table(regressions, [("method", lambda r: r["method"]), ("case", lambda r: r["case"]),
                                   ("measure", lambda r: r["measure"]), ("baseline", lambda r: _fmt(r["baseline"])),
                                   ("now", lambda r: _fmt(r["now"])), ("allowed", lambda r: _fmt(r["allowed"]))]))
        print("tolerances: a measure regresses when now > baseline + rtol * |baseline| + atol (shares: now < baseline - atol), "
              "with rtol and atol from the baseline file", file=sys.stderr)
        return 1
    print(f"st-opt regress: no regression beyond the stated tolerances: {len(runs)} runs compared with "
          f"{args.baseline} (recorded with {recorded}); distances in mm")
    print(_summary(runs))
    return 0


def register(sub) -> None:
    from ..testing.regression import DEFAULT_METHODS
    p = sub.add_parser("regress", help="record or check the accuracy of methods on the reference cases",
                       description="Run methods on st_opt's reference cases (st_opt.testing.reference_cases: the "
                                   "official implementation's 40 cases, certified optima, hard cases, constrained "
                                   "optima) and record their accuracy in a JSON baseline: distance to the known "
                                   "answer, objective gap, KKT residuals, certified share and time. With --baseline, "
                                   "re-run and compare: exit 1 and a table when anything got worse beyond the "
                                   "tolerances stated in the baseline. Use it in CI to pin a dependency upgrade.",
                       epilog=EXIT)
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--record", metavar="FILE", help="run and write the baseline (JSON) to FILE")
    mode.add_argument("--baseline", metavar="FILE", help="re-run the runs of this baseline and compare")
    p.add_argument("--methods", help=f"comma-separated methods (default with --record: {','.join(DEFAULT_METHODS)}; "
                                     f"with --baseline: the baseline's)")
    p.add_argument("--cases", help="comma-separated families (official, certified, hard, constrained) or case names "
                                   "(default: every case; with --baseline: the baseline's)")
    p.add_argument("--time-factor", type=float, metavar="K",
                   help="with --baseline: also fail when a run takes more than K times its recorded time (plus "
                        "0.05 s); not compared by default, since timing depends on the machine")
    p.set_defaults(func=run)
