"""Exact solvers' cost, as ratios measured in one run.

    python benchmarks/bench_exact.py [--frames 2000] [--ipopt-frames 100] [--sigma 4] [--repeats 3]

- batched ``newton`` against batched ``st`` (3 steps), microseconds per frame (target: <= 2x);
- ``ipopt`` per frame against the tight dense per-frame ST baseline (st_opt.experiments.timing.DenseST,
  BLAS on one thread; target: <= 3x), with its default of 16 frames to an NLP and with one NLP per frame;
  and IPOPT's fixed cost per solve through CasADi (a 3-variable QP with one equality, which it solves in
  one iteration): what batching frames into one NLP saves.
Virtual data, 17 joints, 4 cameras. Medians of --repeats runs; each method is timed on a fresh
Problem, so nothing is cached between methods except IPOPT's compiled solver (built once, as
in use: the first, compiling call is reported separately).

    python benchmarks/bench_exact.py --real [--repeats 11]

- the bundled real recording (100 frames, 4 cameras, body25b, lengths from the static trial, through the
  public API): ``newton`` (defaults, and ``certifier="sdp"`` once with --sdp) against ``st`` (defaults: it
  re-solves the frames that miss a length by more than 5% with newton), timed alternately in one run;
  the share certified before the hard-case completion (``newton`` with ``fallback="none"`` on the dual
  alone is not that: the share the dual certifies is ``certified_by == "dual"``) and after. Target: <= 4x.
  Then ``ipopt`` on the same problem, 16 frames to an NLP and one NLP per frame, alternately: what batching
  does on real frames, some of which take many more iterations than others.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import st_opt  # noqa: E402
from _timing import timed  # noqa: E402
from st_opt.experiments.timing import DenseST  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--ipopt-frames", type=int, default=100)
    ap.add_argument("--sigma", type=float, default=4.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--real", action="store_true", help="time newton against st on the bundled real recording")
    ap.add_argument("--sdp", action="store_true", help="with --real: also time newton with certifier='sdp' once")
    args = ap.parse_args(argv)
    if args.real:
        return real(args.repeats, args.sdp)
    scene = st_opt.synthetic.scene(4, "round", args.sigma, args.frames, seed=0)
    skel, P, x, L = scene.skeleton, scene.projections, scene.keypoints, scene.bone_lengths
    F, n = args.frames, args.ipopt_frames
    mk = lambda sl=slice(None): st_opt.Problem(skel, P, x[sl], bone_lengths=L[sl])
    warnings.simplefilter("ignore")
    t = time.perf_counter()
    st_opt.solve(mk(slice(0, 1)), "ipopt")
    first = time.perf_counter() - t
    st_opt.solve(mk(slice(0, 10)), "newton")                                    # warm-up
    for per in (16, 1):                              # every batch size of the timed calls compiled
        st_opt.solve(mk(slice(0, n)), "ipopt", frames_per_nlp=per)
    w = np.ones(x.shape[:-1])
    dense = DenseST(skel)
    from threadpoolctl import threadpool_limits
    # Each repeat times every method in turn, so each ratio compares timings taken moments apart.
    times = {k: [] for k in ("st", "newton", "ipopt", "ipopt1", "dense")}
    for _ in range(args.repeats):
        times["st"].append(timed(lambda: st_opt.solve(mk(), "st", n_steps=3)) / F)
        times["newton"].append(timed(lambda: st_opt.solve(mk(), "newton")) / F)
        times["ipopt"].append(timed(lambda: st_opt.solve(mk(slice(0, n)), "ipopt")) / n)
        times["ipopt1"].append(timed(lambda: st_opt.solve(mk(slice(0, n)), "ipopt", frames_per_nlp=1)) / n)
        with threadpool_limits(1, user_api="blas"):
            times["dense"].append(timed(lambda: [dense(P, x[f], w[f], L[f], 3) for f in range(n)]) / n)
    med = statistics.median
    ratio = lambda a, b: med([p / q for p, q in zip(times[a], times[b])])
    res = st_opt.solve(mk(), "newton")
    print(f"{F} frames (ipopt and dense baseline: {n}), 4 cameras, sigma {args.sigma:g} px; newton certified "
          f"{res.certified.mean():.1%} of frames; medians of {args.repeats} repeats (whole solve() calls)")
    print(f"st (3 steps), batched      {med(times['st']) * 1e6:9.1f} us/frame")
    print(f"newton, batched            {med(times['newton']) * 1e6:9.1f} us/frame   ratio to st: "
          f"{ratio('newton', 'st'):5.2f}x (target <= 2)")
    print(f"dense per-frame st         {med(times['dense']) * 1e6:9.1f} us/frame")
    print(f"ipopt, per frame           {med(times['ipopt']) * 1e6:9.1f} us/frame   ratio to dense st: "
          f"{ratio('ipopt', 'dense'):5.2f}x (target <= 3); first call with compilation {first * 1e3:.0f} ms")
    print(f"ipopt, one NLP per frame   {med(times['ipopt1']) * 1e6:9.1f} us/frame   ratio to dense st: "
          f"{ratio('ipopt1', 'dense'):5.2f}x")
    print(f"IPOPT's fixed cost         {ipopt_fixed_cost(args.repeats) * 1e6:9.1f} us/solve (a 3-variable QP, "
          f"one iteration)")


def ipopt_fixed_cost(repeats, calls=50):
    """Seconds per IPOPT solve (through CasADi, st_opt's IPOPT options) of min |x - 1|^2 s.t. x0 + x1 = 1 (median
    of ``repeats``): the cost of a solve that is not its iterations."""
    import casadi as ca
    from st_opt.solvers.ipopt import _ipopt_options
    x = ca.SX.sym("x", 3)
    solver = ca.nlpsol("fixed_cost", "ipopt", {"x": x, "f": ca.sumsqr(x - 1), "g": x[0] + x[1]},
                       _ipopt_options(1e-11, 200))
    solver(x0=np.zeros(3), lbg=1, ubg=1)
    assert solver.stats()["iter_count"] == 1, solver.stats()["return_status"]
    return statistics.median(timed(lambda: [solver(x0=np.zeros(3), lbg=1, ubg=1) for _ in range(calls)]) / calls
                             for _ in range(repeats))


def real(repeats, with_sdp=False):
    from st_opt import bone_lengths
    from st_opt.experiments.real_sample import sample_files
    files = sample_files()
    static = st_opt.io.load_recording(files["calibration"], files["static"], "body25b")
    named = bone_lengths.from_static(static.skeleton, static.cameras.projections, static.keypoints,
                                     static.confidences, units=static.units)
    rec = st_opt.io.load_recording(static.cameras, files["balancing"], "body25b")
    lengths = named.to_array(rec.skeleton)
    warnings.simplefilter("ignore")
    st_opt.solve(rec.problem(lengths), "st")
    st_opt.solve(rec.problem(lengths), "newton")                                 # warm-up (ipopt compiled)
    times = {"st": [], "newton": []}
    for _ in range(repeats):                                                     # alternately, fresh Problems
        times["st"].append(timed(lambda: st_opt.solve(rec.problem(lengths), "st")))
        times["newton"].append(timed(lambda: st_opt.solve(rec.problem(lengths), "newton")))
    med = statistics.median
    ratio = med([p / q for p, q in zip(times["newton"], times["st"])])
    res = st_opt.solve(rec.problem(lengths), "newton")
    by = res.extras["certified_by"]
    gap = (res.objective - res.lower_bound) / np.abs(res.objective)
    print(f"real recording: {rec.n_frames} frames, {rec.skeleton.n_joints} joints, 4 cameras; medians of {repeats} "
          f"alternating repeats (whole solve() calls)")
    print(f"st (defaults)              {med(times['st']) * 1e3:9.1f} ms")
    print(f"newton (defaults)          {med(times['newton']) * 1e3:9.1f} ms   ratio to st: {ratio:5.2f}x (target <= 4)")
    print(f"newton certified {res.certified.mean():.0%} (dual alone {np.mean(by == 'dual'):.0%}, hard-case completion "
          f"{np.mean(by == 'completion'):.0%}, ipopt's point {np.mean(by == 'ipopt'):.0%}); largest relative gap "
          f"certified {np.max(gap[res.certified]):.1e}, uncertified {np.nanmin(gap[~res.certified]):.1e}.."
          f"{np.nanmax(gap[~res.certified]):.1e}")
    ip = {per: [] for per in (16, 1)}
    for per in ip:
        st_opt.solve(rec.problem(lengths), "ipopt", frames_per_nlp=per)          # every batch size compiled
    for _ in range(repeats):
        for per in ip:
            ip[per].append(timed(lambda: st_opt.solve(rec.problem(lengths), "ipopt", frames_per_nlp=per)))
    its = {per: st_opt.solve(rec.problem(lengths), "ipopt", frames_per_nlp=per).iterations for per in ip}
    print(f"ipopt, 16 frames to an NLP {med(ip[16]) * 1e3:9.1f} ms   ratio to one NLP per frame: "
          f"{med([a / b for a, b in zip(ip[16], ip[1])]):5.2f}x; iterations per frame alone "
          f"{int(its[1].min())}..{int(its[1].max())} (median {np.median(its[1]):g})")
    print(f"ipopt, one NLP per frame   {med(ip[1]) * 1e3:9.1f} ms")
    if with_sdp:
        t = timed(lambda: st_opt.solve(rec.problem(lengths), "newton", certifier="sdp"))
        r2 = st_opt.solve(rec.problem(lengths), "newton", certifier="sdp")
        g2 = (r2.objective - r2.lower_bound) / np.abs(r2.objective)
        print(f"newton, certifier='sdp'    {t * 1e3:9.1f} ms (once)   ratio to st: {t / med(times['st']):7.1f}x; "
              f"certified "
              f"{r2.certified.mean():.0%}, uncertified gaps {np.nanmin(g2[~r2.certified]):.1e}.."
              f"{np.nanmax(g2[~r2.certified]):.1e}")


if __name__ == "__main__":
    main()
