"""``st-opt virtual``: the full virtual-camera study (paper Sec. 4.1 / 4.3), serially or on Dask.

Writes, in ``--output DIR``:

- ``results.csv``: one row per (layout, cameras, sigma, lengths, method); lengths in mm,
  noise in pixels (columns: :data:`st_opt.experiments.study.COLUMNS`);
- ``fig6_mpjpe.png``, ``fig6_outperform.png``: MPJPE and the share of frames not worse than
  dlt, against sigma at fixed c and against c at fixed sigma (paper Fig. 6);
- ``gap_vs_steps.png``: ST/SCA's distance to the certified exact optimum against n_steps;
- ``bone_metrics.md`` / ``bone_metrics.csv``: MPJPE, MPBLE, MBLS, PIB at one setting (Table 4);
- ``summary.md``: the findings printed on stdout, a compact table and the command.

Every file is first written to a hidden folder inside ``--output`` and moved into place once all
of them are ready, so a run that fails or is interrupted leaves the folder as it was (no mix of
old and new files); files of an earlier run that this run does not produce (a figure of a
method no longer run) are removed.

Exit status: 0; 1 when some chunks failed (their rows are marked in results.csv and listed);
2 with a one-line message on a usage error.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import shutil
import sys
import tempfile
import time
from pathlib import Path

from ..exceptions import ProblemError

DEFAULT_FIG_CAMERAS = 4
DEFAULT_FIG_SIGMA = 10.0


def _list(kind, name):
    def parse(text):
        items = [t.strip() for t in str(text).split(",") if t.strip()]
        if not items:
            raise ProblemError(f"--{name}: expected a comma-separated list, got {text!r}")
        try:
            return [kind(t) for t in items]
        except ValueError:
            raise ProblemError(f"--{name}: expected comma-separated {kind.__name__} values, got {text!r}") from None
    return parse


def _progress(quiet):
    start = time.perf_counter()

    def report(done, total, label, error):
        if quiet and error is None:
            return
        status = "FAILED " + error if error else "done"
        print(f"st-opt virtual: [{done}/{total}] {label}: {status} ({time.perf_counter() - start:.0f} s)",
              file=sys.stderr, flush=True)
    return report


def run(args) -> int:
    from ..experiments import study
    from ..experiments.distributed import check_executor
    parse = lambda kind, name: _list(kind, name)(getattr(args, name.replace("-", "_")))
    layouts = parse(str, "layouts")
    cameras = parse(int, "cameras")
    sigmas = parse(float, "sigmas")
    methods = parse(str, "methods")
    n_steps = parse(int, "n-steps")
    lengths = parse(str, "lengths")
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise ProblemError(f"--output: expected a directory, got the file {str(out)!r}")
    # Every name and count is checked before a cluster starts or a directory is made.
    study.method_specs(methods, n_steps)
    check_executor(args.workers, args.scheduler)
    study.check_grid(layouts, cameras, sigmas, lengths, args.frames, args.chunk_frames, args.static_frames,
                     args.seed)
    out.mkdir(parents=True, exist_ok=True)
    with _staging(out) as stage:
        return _run(args, layouts, cameras, sigmas, methods, n_steps, lengths, out, stage)


def _run(args, layouts, cameras, sigmas, methods, n_steps, lengths, out, stage) -> int:
    from ..experiments import figures, study
    where = (f"a local Dask cluster of {args.workers} workers" if args.workers else
             f"the Dask scheduler {args.scheduler}" if args.scheduler else "serially")
    n_settings = len(layouts) * len(cameras) * len(sigmas)
    print(f"st-opt virtual: {n_settings} settings x {args.frames} frames, methods {','.join(methods)} "
          f"(st steps {','.join(map(str, n_steps))}), lengths {','.join(lengths)}, running {where}",
          file=sys.stderr, flush=True)
    res = study.run_study(layouts, cameras, sigmas, methods, n_steps, lengths, frames=args.frames, seed=args.seed,
                          chunk_frames=args.chunk_frames, static_frames=args.static_frames, workers=args.workers,
                          scheduler=args.scheduler, progress=_progress(args.quiet),
                          connect_timeout=args.connect_timeout)
    rows = res.rows
    study.write_csv(rows, stage / "results.csv")
    fig_c = figures.pick(cameras, args.fig_cameras)
    fig_s = figures.pick(sigmas, args.fig_sigma)
    written = [stage / "results.csv"] + figures.draw_all(rows, stage, fig_c, fig_s)
    table = study.bone_metrics_markdown(rows, fig_c, fig_s)
    _write_text(stage / "bone_metrics.md", table + "\n")
    _write_bone_csv(study.bone_metrics_rows(rows, fig_c, fig_s), stage / "bone_metrics.csv")
    written += [stage / "bone_metrics.md", stage / "bone_metrics.csv"]
    findings = study.summarize(rows, res.failures)
    command = _command(args)
    compact = "\n\n".join(f"lengths = {mode}\n\n" + study.compact_table(rows, fig_s, mode) for mode in lengths)
    _write_text(
        stage / "summary.md",
        f"# Virtual study\n\nCommand: `{command}`\n\nRan {where} in {res.elapsed:.0f} s.\n\n"
        f"## Findings\n\n```\n{findings}\n```\n\n## MPJPE (mm) at sigma = {fig_s:g} px and the smallest share "
        f"of frames not worse than dlt over sigma\n\n{compact}\n\n## {table}\n")
    written.append(stage / "summary.md")
    written = _commit(stage, out, [p.name for p in written])
    print(findings)
    print()
    print(table)
    print(f"\nwrote {', '.join(str(p) for p in written)} ({res.elapsed:.0f} s, {res.executor})")
    if res.failures:
        print(f"st-opt virtual: {len(res.failures)} of the chunks failed (rows marked in results.csv): "
              + "; ".join(str(f) for f in res.failures[:5]) + (" ..." if len(res.failures) > 5 else ""),
              file=sys.stderr)
        return 1
    return 0


#: Every file ``st-opt virtual`` may write (the figures also with a ``_<lengths>`` suffix).
_OUTPUTS = ("results.csv", "bone_metrics.md", "bone_metrics.csv", "summary.md")
_FIGURES = ("fig6_mpjpe", "fig6_outperform", "gap_vs_steps")


@contextlib.contextmanager
def _staging(out: Path):
    """A hidden folder inside ``out`` for the files of this run, removed at the end whatever happens."""
    try:
        stage = Path(tempfile.mkdtemp(prefix=".st-opt-virtual-", dir=out))
    except OSError as exc:
        raise ProblemError(f"--output: cannot write in {str(out)!r} ({exc.strerror or exc})") from None
    try:
        yield stage
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _commit(stage: Path, out: Path, names) -> list:
    """Move the finished files into ``out``; remove the outputs of an earlier run that this one did not make."""
    from ..experiments.study import _LENGTH_MODES
    ours = set(_OUTPUTS) | {f"{f}{s}.png" for f in _FIGURES for s in [""] + [f"_{m}" for m in _LENGTH_MODES]}
    for name in ours - set(names):
        with contextlib.suppress(FileNotFoundError):
            (out / name).unlink()
    for name in names:
        os.replace(stage / name, out / name)
    return [out / name for name in names]


def _command(args) -> str:
    """The effective command line (every option spelled out), as recorded in summary.md."""
    parts = ["st-opt", "virtual"]
    for name in ("layouts", "cameras", "sigmas", "methods", "n_steps", "lengths", "frames", "seed", "chunk_frames",
                 "static_frames", "fig_cameras", "fig_sigma", "workers", "scheduler", "output"):
        value = getattr(args, name)
        if value is not None:
            parts += [f"--{name.replace('_', '-')}", shlex.quote(f"{value:g}" if isinstance(value, float) else
                                                               str(value))]
    return " ".join(parts)


def _write_text(path, text):
    from ..io._atomic import atomic_write
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(text)


def _write_bone_csv(items, path):
    """Bone metrics of the study (mm; pib in %), written atomically."""
    import csv
    from ..io._atomic import atomic_write
    with atomic_write(path, "w", newline="") as fh:
        w = csv.writer(fh)
        keys = ["layout", "method", "mpjpe_abs", "mpjpe_rel", "mpble", "mbls", "pib"]
        w.writerow(keys)
        for r in items:
            w.writerow([repr(r[k]) if isinstance(r[k], float) else r[k] for k in keys])


def register(sub) -> None:
    from ..experiments.study import DEFAULTS as D
    from ._common import add_cluster_arguments
    p = sub.add_parser("virtual", help="the virtual-camera study (paper Sec. 4.1/4.3), serially or on Dask",
                       description="Run the paper's virtual-camera study on the bundled real poses: every "
                       "(layout, cameras, sigma) x method x SCA steps; write results.csv, figures and tables.")
    p.add_argument("--layouts", default=",".join(D["layouts"]), help="comma list of round,half (default both)")
    p.add_argument("--cameras", default=",".join(map(str, D["cameras"])),
                   help=f"comma list of camera counts (default {','.join(map(str, D['cameras']))})")
    p.add_argument("--sigmas", default=",".join(f"{s:g}" for s in D["sigmas"]),
                   help="comma list of pixel noise levels (default 2,4,...,20)")
    p.add_argument("--methods", default=",".join(D["methods"]),
                   help=f"comma list of registered methods (default {','.join(D['methods'])}; any of "
                        f"st_opt.available_solvers(), e.g. ipopt, sqp, sdp)")
    p.add_argument("--n-steps", default=",".join(map(str, D["n_steps"])),
                   help=f"SCA steps of st, comma list (default {','.join(map(str, D['n_steps']))})")
    p.add_argument("--lengths", default=",".join(D["lengths"]),
                   help="gt (true lengths), estimated (from a simulated static trial: the paper's * rows), "
                        "or gt,estimated (default gt)")
    p.add_argument("--frames", type=int, default=D["frames"], help=f"frames per setting (default {D['frames']})")
    p.add_argument("--seed", type=int, default=D["seed"], help="seed of the study (default 0)")
    p.add_argument("--output", default="virtual-study", help="output directory (default ./virtual-study)")
    add_cluster_arguments(p, "start a local Dask cluster of K worker processes (one thread each)",
                          "use the running Dask scheduler at ADDRESS (e.g. tcp://10.0.0.5:8786)")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="SECONDS",
                   help="how long to wait for --scheduler (default 30)")
    p.add_argument("--chunk-frames", type=int, default=D["chunk_frames"],
                   help=f"frames per task (default {D['chunk_frames']}; results do not depend on it)")
    p.add_argument("--static-frames", type=int, default=D["static_frames"],
                   help=f"frames of the simulated static trial for --lengths estimated (default {D['static_frames']})")
    p.add_argument("--fig-cameras", type=int, default=DEFAULT_FIG_CAMERAS,
                   help=f"the fixed c of the figures and the bone table (default {DEFAULT_FIG_CAMERAS})")
    p.add_argument("--fig-sigma", type=float, default=DEFAULT_FIG_SIGMA,
                   help=f"the fixed sigma of the figures and the bone table (default {DEFAULT_FIG_SIGMA:g})")
    p.add_argument("--quiet", action="store_true", help="report only failed chunks on stderr")
    p.set_defaults(func=run)
