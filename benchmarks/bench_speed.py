"""Speed toward the floor: the fast methods against a tight dense per-frame ST, in one run.

    python benchmarks/bench_speed.py [--frames 4000] [--repeats 5] [--threads 0]
        [--scaling docs/speed/scaling.png] [--memory 100000]

1. The table of ``st-opt bench`` (st_opt.experiments.timing.speed_rows): st (3 and 9 steps),
   dlt and newton batched and one frame at a time, ipopt per frame, each a whole
   ``solve(Problem(...))`` call, st and dlt through a ``FrameSolver`` and their compiled kernels alone
   on one frame, against the dense baseline (``DenseST``) timed in the same repeat; then issue 15's
   four ratios (and the FrameSolver's one-frame ratios). In the same run, the dense baseline against the
   official-algorithm reference of benchmarks/dense_reference.py (built from the 3JC-square
   matrices as the official code does), so the baseline's tightness is on record.
2. ``--scaling PATH``: microseconds per frame of the compiled kernels (ST with 1 and 3 steps, DLT;
   one thread) and of the dense baseline against the number of joints (h36m 17, a BODY_25 tree 25,
   COCO-WholeBody-like trees of 65 and 133 joints, a chain of 133), and of whole solve() calls
   against the number of frames (1 to 100,000, h36m); drawn to PATH with the rows printed.
3. ``--memory F``: the peak memory of ``solve(Problem(...), "st")`` on F frames, measured in a
   fresh process (Linux): the peak resident set size is reset just before the call
   (/proc/self/clear_refs) and read after it (VmHWM), because the compiled kernels allocate
   outside Python's tracemalloc; against the bytes of the call's input and output arrays.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import st_opt  # noqa: E402
from st_opt.cli.bench import hardware  # noqa: E402
from st_opt.experiments import timing  # noqa: E402
from dense_reference import dense_st_frame  # noqa: E402

#: BODY_25 (OpenPose): parents of its 25 keypoints, rooted at the mid-hip (8).
BODY_25 = [1, 8, 1, 2, 3, 1, 5, 6, -1, 8, 9, 10, 8, 12, 13, 0, 0, 15, 16, 14, 19, 14, 11, 22, 11]


def baseline_against_reference(frames=100, repeats=5):
    """Per-frame times of timing.DenseST and of dense_reference.dense_st_frame, alternating, BLAS on one thread."""
    from threadpoolctl import threadpool_limits
    scene = st_opt.synthetic.scene(4, "round", 4.0, frames, seed=0)
    skel, P, x, L = scene.skeleton, scene.projections, scene.keypoints, scene.bone_lengths
    w = np.ones(x.shape[:-1])
    dense = timing.DenseST(skel)
    tight, ref = [], []
    with threadpool_limits(1, user_api="blas"):
        for _ in range(repeats):
            t = time.perf_counter()
            for f in range(frames):
                dense(P, x[f], w[f], L[f], 3)
            tight.append((time.perf_counter() - t) / frames)
            t = time.perf_counter()
            for f in range(frames):
                dense_st_frame(skel.parents, P, x[f], w[f], L[f], 3)
            ref.append((time.perf_counter() - t) / frames)
    return statistics.median(tight), statistics.median(ref), statistics.median(r / t for r, t in zip(ref, tight))


def scaling(path, threads, repeats):
    skeletons = [st_opt.skeletons.get("h36m"), st_opt.Skeleton(BODY_25, name="body25"),
                 timing.wholebody_skeleton(face=False), timing.wholebody_skeleton(face=True),
                 timing.chain_skeleton(133)]
    print(f"{'skeleton':<16} {'joints':>6} {'frames':>7} {'method':<22} {'us/frame':>10}")
    show = lambda r: print(f"{r['skeleton']:<16} {r['joints']:>6} {r['frames']:>7} {r['method']:<22} "
                           f"{r['us_per_frame']:>10.4g}", flush=True)
    by_joints = timing.kernel_scaling_rows(skeletons, frames=1000, repeats=repeats)
    for r in by_joints:
        show(r)
    by_joints += timing.scaling_rows(skeletons, frame_counts=(1000,), methods=(), repeats=repeats, threads=threads,
                                     progress=show)                  # the dense baseline
    by_frames = timing.scaling_rows([skeletons[0]], frame_counts=(1, 10, 100, 1000, 10000, 100000),
                                    methods=(("st (3 steps)", "st", {"n_steps": 3}), ("dlt", "dlt", {}),
                                             ("newton", "newton", {})),
                                    dense_frames=100, repeats=repeats, threads=threads, progress=show)
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullLocator
    colours = {"dense ST (3 steps)": "k", "st kernel (3 steps)": "tab:green", "st kernel (1 step)": "tab:olive",
               "dlt kernel": "tab:blue", "st (3 steps)": "tab:green", "dlt": "tab:blue", "newton": "tab:purple"}
    fig = Figure(figsize=(11, 4.4), dpi=100, layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    methods = sorted({r["method"] for r in by_joints}, key=lambda m: (m.startswith("dense"), m))
    for m in methods:
        pts = sorted((r["joints"], r["us_per_frame"]) for r in by_joints
                     if r["method"] == m and not r["skeleton"].startswith("chain"))
        line, = ax1.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=m, color=colours.get(m))
        chain = [r for r in by_joints if r["method"] == m and r["skeleton"].startswith("chain")]
        if chain:
            ax1.plot([chain[0]["joints"]], [chain[0]["us_per_frame"]], "s", color=line.get_color(), mfc="none", ms=9)
    J = np.array([17, 133])
    ref = next(r["us_per_frame"] for r in by_joints if r["method"] == "st kernel (3 steps)" and r["joints"] == 17)
    ax1.plot(J, ref * J / 17, ":", color="grey", label="linear in J (from st at 17)")
    ax1.set(xscale="log", yscale="log", xlabel="joints J (squares: a chain of 133)", ylabel="us per frame",
            title="against joints: compiled kernels, 1000 frames, one thread")
    ax1.xaxis.set_minor_locator(NullLocator())
    ax1.set_xticks([17, 25, 65, 133], labels=["17", "25", "65", "133"])
    ax1.legend(fontsize=8)
    for m in sorted({r["method"] for r in by_frames}):
        pts = sorted((r["frames"], r["us_per_frame"]) for r in by_frames if r["method"] == m)
        if m.startswith("dense"):
            ax2.axhline(pts[0][1], color="k", ls="--", label=f"{m} (per frame)")
        else:
            ax2.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=m, color=colours.get(m))
    ax2.set(xscale="log", yscale="log", xlabel="frames per solve() call", ylabel="us per frame",
            title="against frames: whole solve(Problem(...)), h36m, 17 joints")
    ax2.legend(fontsize=8)
    fig.suptitle(f"st_opt, {hardware()}", fontsize=9)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    print(f"figure: {path}")


_MEMORY_CHILD = r"""
import json, sys, numpy as np
import st_opt

def status(key):                                    # kB, from Linux's per-process memory counters
    with open("/proc/self/status") as fh:
        return next(int(l.split()[1]) for l in fh if l.startswith(key + ":"))

d = np.load(sys.argv[1])
P, x, w, L = d["projections"], d["keypoints"], d["confidences"], d["lengths"]
st_opt.solve(st_opt.Problem(st_opt.skeletons.get("h36m"), P, x[:10], w[:10], L[:10]), "st")    # load the kernels
base = status("VmRSS")
with open("/proc/self/clear_refs", "w") as fh:      # reset the peak (VmHWM) to the current size
    fh.write("5")
res = st_opt.solve(st_opt.Problem(st_opt.skeletons.get("h36m"), P, x, w, L), "st")
peak = status("VmHWM")
per_frame = [res.joints, res.objective, res.reprojection_error, res.status, res.iterations, res.multipliers,
             res.lower_bound, res.certified, res.joint_status, res.kkt.feasibility]
per_frame += [v for v in res.extras.values() if isinstance(v, np.ndarray)]
print(json.dumps({"base_kb": base, "peak_kb": peak, "joints": res.joints.nbytes,
                  "outputs": int(sum(np.asarray(v).nbytes for v in per_frame)),
                  "inputs": int(P.nbytes + x.nbytes + w.nbytes + L.nbytes)}))
"""


def memory(frames):
    scene = st_opt.synthetic.scene(4, "round", 4.0, frames, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "inputs.npz"
        np.savez(path, projections=scene.projections, keypoints=scene.keypoints,
                 confidences=np.ones(scene.keypoints.shape[:-1]), lengths=scene.bone_lengths)
        out = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, str(path)], capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(out.stderr)
    m = json.loads(out.stdout.strip().splitlines()[-1])
    growth = (m["peak_kb"] - m["base_kb"]) * 1024
    total = growth + m["inputs"]
    mb = lambda v: f"{v / 2**20:.0f} MB"
    print(f"st on {frames} frames: peak resident memory {mb(m['peak_kb'] * 1024)} ({mb(m['base_kb'] * 1024)} before "
          f"the call, inputs loaded); the call adds {mb(growth)}. Inputs {mb(m['inputs'])}, outputs {mb(m['outputs'])} "
          f"(joints {mb(m['joints'])}): inputs + what the call adds = {total / (m['inputs'] + m['outputs']):.2f}x the "
          f"input and output arrays ({total / (m['inputs'] + m['joints']):.2f}x inputs + joints)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=4000)
    ap.add_argument("--one-frame-calls", type=int, default=200)
    ap.add_argument("--dense-frames", type=int, default=200)
    ap.add_argument("--slow-frames", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0, help="0: the library default")
    ap.add_argument("--scaling", metavar="PATH", help="also measure against joints and frames, draw PATH")
    ap.add_argument("--memory", type=int, metavar="F", help="also measure st's peak memory on F frames")
    ap.add_argument("--skip-table", action="store_true", help="only the --scaling / --memory parts")
    args = ap.parse_args(argv)
    threads = None if args.threads == 0 else args.threads
    print(f"{hardware()}; threads={'default' if threads is None else threads}; numpy {np.__version__}")
    if not args.skip_table:
        rows = timing.speed_rows(frames=args.frames, one_frame_calls=args.one_frame_calls,
                                 dense_frames=args.dense_frames, slow_frames=args.slow_frames, repeats=args.repeats,
                                 threads=threads)
        print(timing.format_speed(rows))
        for line in timing.four_ratios(rows):
            print(line)
        tight, ref, ratio = baseline_against_reference(repeats=args.repeats)
        print(f"dense baseline {tight * 1e6:.0f} us/frame; benchmarks/dense_reference.py (the official algorithm's "
              f"3JC-square matrices) {ref * 1e6:.0f} us/frame: the baseline is {ratio:.2f}x faster (same repeats)")
    if args.scaling:
        scaling(args.scaling, threads, max(1, min(args.repeats, 3)))
    if args.memory:
        memory(args.memory)


if __name__ == "__main__":
    main()
