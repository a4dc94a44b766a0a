"""Two checkouts of st_opt timed against each other, in alternating fresh processes.

    git worktree add /tmp/st-opt-before <commit>
    python benchmarks/bench_before_after.py /tmp/st-opt-before . [--rounds 3] [--repeats 5]

Each round runs one process per checkout (its ``st_opt`` first on ``PYTHONPATH``), one after the
other, so that both see the same load on a shared machine. A process runs that checkout's
``st_opt.experiments.timing.speed_rows`` (the table of ``st-opt bench``: the dense per-frame ST
baseline and whole ``solve(Problem(...))`` calls, timed in each repeat) on four paths: ``st`` (3
steps) and ``dlt``, one frame at a time (200 calls) and on 4000 frames in one call (4 cameras, 4 px,
17 joints). Printed: over the rounds, the medians of its microseconds per frame and of its ratios to
the dense time of the same repeat. The first process of a checkout compiles its kernels (numba's cache).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

PATHS = ("st one frame", "dlt one frame", "st batched", "dlt batched")

#: Run in each checkout: its own speed_rows on the four paths.
_CHILD = r"""
import json, sys, warnings
warnings.simplefilter("ignore")
import st_opt
from st_opt.experiments.timing import speed_rows
paths = [("st one frame", "st", {"n_steps": 3}, "one", None), ("dlt one frame", "dlt", {}, "one", None),
         ("st batched", "st", {"n_steps": 3}, "batched", None), ("dlt batched", "dlt", {}, "batched", None)]
rows = speed_rows(frames=4000, one_frame_calls=200, dense_frames=100, repeats=int(sys.argv[1]), paths=paths)
print(json.dumps({"package": st_opt.__file__, "rows": rows}))
"""


def _run(path: Path, repeats: int) -> list:
    env = dict(os.environ, PYTHONPATH=str(path))
    # run in the checkout: "python -c" puts the working folder first on sys.path, before PYTHONPATH
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(repeats)], env=env, capture_output=True, text=True,
                          cwd=path)
    if proc.returncode != 0:
        raise SystemExit(f"{path}: the timing process failed:\n{proc.stderr[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if not Path(out["package"]).resolve().is_relative_to(path):
        raise SystemExit(f"{path}: the timing process imported st_opt from {out['package']}")
    return out["rows"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("before", type=Path, help="a checkout of st_opt (the folder holding st_opt/)")
    ap.add_argument("after", type=Path, help="another checkout")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    trees = {"before": args.before.resolve(), "after": args.after.resolve()}
    for label, path in trees.items():
        if not (path / "st_opt" / "__init__.py").exists():
            raise SystemExit(f"{label}: {path} holds no st_opt/ package")
    runs = {label: [] for label in trees}
    for _ in range(args.rounds):
        for label, path in trees.items():
            rows = _run(path, args.repeats)
            runs[label].append({"dense": rows[0], **{r["label"]: r for r in rows[1:]}})   # the baseline first
    print(f"{'checkout':<8} {'dense us':>9} " + " ".join(f"{p + ' us (x dense)':>28}" for p in PATHS))
    for label, rs in runs.items():
        us = {k: statistics.median(r[k]["us_per_frame"] for r in rs) for k in ("dense",) + PATHS}
        ratio = {k: statistics.median(r[k]["ratio"] for r in rs) for k in PATHS}
        print(f"{label:<8} {us['dense']:>9.0f} " + " ".join(f"{f'{us[p]:.1f} ({ratio[p]:.3g})':>28}" for p in PATHS))


if __name__ == "__main__":
    main()
