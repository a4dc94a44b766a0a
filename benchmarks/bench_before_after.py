"""Two checkouts of st_opt timed against each other, in alternating fresh processes.

    git worktree add /tmp/st-opt-before <commit>
    python benchmarks/bench_before_after.py /tmp/st-opt-before . [--rounds 3] [--repeats 5]

Each round runs one process per checkout (its ``st_opt`` first on ``PYTHONPATH``), one after the
other, so that both see the same load on a shared machine. A process times, per repeat: the dense
per-frame ST baseline (``st_opt.experiments.timing.DenseST``, BLAS on one thread, 100 frames), then
``solve(Problem(...))`` for ``st`` (3 steps) and ``dlt`` one frame at a time (200 calls) and on 4000
frames in one call (4 cameras, 4 px, 17 joints). Printed: medians over rounds and repeats of the
microseconds per frame, and of each path's time over the dense time of the same repeat. The first
process of a checkout compiles its kernels (numba's cache) before timing.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

_CHILD = r"""
import json, sys, time, warnings
warnings.simplefilter("ignore")
import numpy as np
from threadpoolctl import threadpool_limits
from st_opt import synthetic, Problem, solve
from st_opt.experiments.timing import DenseST
repeats = int(sys.argv[1])
sc = synthetic.scene(4, "round", 4.0, 4000, seed=0)
skel, P, x, L = sc.skeleton, sc.projections, sc.keypoints, sc.bone_lengths
w = np.ones(x.shape[:-1])
dense = DenseST(skel)
for m in ("st", "dlt"):                                   # load (or compile) the kernels
    solve(Problem(skel, P, x[0], w[0], L[0]), m)
    solve(Problem(skel, P, x[:50], w[:50], L[:50]), m)
out = {k: [] for k in ("dense", "st one frame", "dlt one frame", "st batched", "dlt batched")}
for _ in range(repeats):
    with threadpool_limits(1, user_api="blas"):
        t = time.perf_counter()
        for i in range(100):
            dense(P, x[i], w[i], L[i], 3)
        out["dense"].append((time.perf_counter() - t) / 100)
    for m in ("st", "dlt"):
        t = time.perf_counter()
        for i in range(200):
            solve(Problem(skel, P, x[i], w[i], L[i]), m)
        out[m + " one frame"].append((time.perf_counter() - t) / 200)
        t = time.perf_counter()
        solve(Problem(skel, P, x, w, L), m)
        out[m + " batched"].append((time.perf_counter() - t) / 4000)
"""

_WHICH = r"""
import st_opt
out["package"] = st_opt.__file__
print(json.dumps(out))
"""


def _run(path: Path, repeats: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(path))
    # run in the checkout: "python -c" puts the working folder first on sys.path, before PYTHONPATH
    proc = subprocess.run([sys.executable, "-c", _CHILD + _WHICH, str(repeats)], env=env, capture_output=True,
                          text=True, cwd=path)
    if proc.returncode != 0:
        raise SystemExit(f"{path}: the timing process failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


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
            out = _run(path, args.repeats)
            if not Path(out.pop("package")).resolve().is_relative_to(path):
                raise SystemExit(f"{label}: the timing process imported st_opt from outside {path}")
            runs[label].append(out)
    paths = ("st one frame", "dlt one frame", "st batched", "dlt batched")
    print(f"{'checkout':<8} {'dense us':>9} " + " ".join(f"{p + ' us (x dense)':>28}" for p in paths))
    for label, rs in runs.items():
        med = {k: statistics.median(v for r in rs for v in r[k]) * 1e6 for k in ("dense",) + paths}
        ratio = {k: statistics.median(t / d for r in rs for t, d in zip(r[k], r["dense"])) for k in paths}
        print(f"{label:<8} {med['dense']:>9.0f} " + " ".join(f"{f'{med[p]:.1f} ({ratio[p]:.3g})':>28}" for p in paths))


if __name__ == "__main__":
    main()
