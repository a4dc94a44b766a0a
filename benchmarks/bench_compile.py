"""First-call compile time of the compiled kernels, and the later processes' load time.

    python benchmarks/bench_compile.py

Runs two fresh processes with an empty numba cache in a temporary folder (``NUMBA_CACHE_DIR``):
the first compiles and caches ``st``, ``dlt`` and ``newton``'s kernels (timed per method, in that
order, on a 5-frame virtual scene), then what a ``FrameSolver`` adds for ``st`` and ``dlt`` (its
observation check, st's kernel with its checks, the fused measures); the second loads them from the cache.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

SCRIPT = """
import time, warnings
t0 = time.perf_counter()
import st_opt
warnings.simplefilter("ignore")
sc = st_opt.synthetic.scene(n_cameras=4, layout="half", sigma=10.0, n_frames=5, seed=0)
p = st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints, bone_lengths=sc.bone_lengths)
times = [time.perf_counter()]
for method in ("st", "dlt", "newton"):
    st_opt.solve(p, method)
    times.append(time.perf_counter())
one = st_opt.synthetic.scene(n_cameras=4, layout="round", sigma=4.0, n_frames=1, seed=0)
for method in ("st", "dlt"):       # a frame of the common case: the FrameSolver's own kernels
    solver = st_opt.FrameSolver(one.skeleton, one.projections, one.bone_lengths[0], method)
    assert solver._compiled(one.keypoints[0], None) is not None
    times.append(time.perf_counter())
print(f"import {times[0] - t0:.1f} s; st {times[1] - times[0]:.1f} s, dlt {times[2] - times[1]:.1f} s, "
      f"newton {times[3] - times[2]:.1f} s; then FrameSolver st {times[4] - times[3]:.1f} s, "
      f"FrameSolver dlt {times[5] - times[4]:.1f} s")
"""


def main():
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("first process (compiles)", "second process (loads the cache)"):
            out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, check=True)
            print(f"{label}: {out.stdout.strip()}")


if __name__ == "__main__":
    main()
