"""``sdp``: the chordal (clique) form against the dense form, on the same frames in one run.

    python benchmarks/bench_sdp.py [--frames 4] [--real-frames 3] [--solver clarabel]

Data: the h36m skeleton (17 joints) seen by 4 cameras on a circle, sigma 10 and 20 px
(``--frames`` frames each, seed 0), and the first ``--real-frames`` frames of the bundled real
recording (BODY_25B, 22 joints, 4 cameras, lengths from its static trial; README, "The same in Python").
For each data set both forms solve the same frames, one ``st_opt.solve`` call each, after a
one-frame warm-up call per form that builds (and compiles) its cached cvxpy problem; the warm-up is
reported separately. Printed per data set: seconds per frame of each form (whole ``solve`` call / frames,
and the median of the conic solves alone, ``extras["solve_seconds"]``), their ratio, the largest
relative difference of the two lower bounds, and how many frames each form certifies. The last lines
show that re-solving does not canonicalise again: cvxpy's compilation time on the first call and on
later calls, and whether its cached parametrised program is still the same object.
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
from st_opt.solvers import sdp as sdp_module  # noqa: E402


def real_problem(n_frames):
    """The first ``n_frames`` frames of the bundled recording, with the static trial's lengths."""
    from st_opt.experiments.real_sample import sample_files
    files = sample_files()
    static = st_opt.io.load_recording(files["calibration"], files["static"], "body25b")
    named = st_opt.bone_lengths.from_static(static.skeleton, static.cameras.projections, static.keypoints,
                                            static.confidences, units=static.units)
    rec = st_opt.io.load_recording(static.cameras, files["balancing"], "body25b")
    return rec.problem(named.to_array(static.skeleton)).subset(slice(0, n_frames))


def cached_problem(form, skeleton):
    """The cvxpy problem a form keeps for this skeleton."""
    if form == "dense":
        return sdp_module._relaxation(skeleton.n_bones).problem
    return sdp_module._chordal_relaxation(skeleton).problem


def compare(label, problem, solver):
    F = problem.n_frames
    warm, compile_first, compile_later = {}, {}, {}
    for form in ("chordal", "dense"):
        t = time.perf_counter()
        st_opt.solve(problem.subset(slice(0, 1)), "sdp", form=form, solver=solver)
        warm[form] = time.perf_counter() - t
        compile_first[form] = cached_problem(form, problem.skeleton).compilation_time
    res, wall = {}, {}
    for form in ("chordal", "dense"):
        t = time.perf_counter()
        res[form] = st_opt.solve(problem, "sdp", form=form, solver=solver)
        wall[form] = (time.perf_counter() - t) / F
        compile_later[form] = cached_problem(form, problem.skeleton).compilation_time
    c, d = res["chordal"], res["dense"]
    both = np.isfinite(c.lower_bound) & np.isfinite(d.lower_bound)
    rel = np.abs(c.lower_bound - d.lower_bound)[both] / np.abs(d.lower_bound[both])
    print(f"{label}: {F} frames, {problem.skeleton.n_joints} joints")
    for form in ("chordal", "dense"):
        r = res[form]
        print(f"  {form:8s} {wall[form]:8.4f} s/frame (conic solve median "
              f"{statistics.median(r.extras['solve_seconds']):.4f} s; first call {warm[form]:.2f} s, cvxpy compile "
              f"{compile_first[form]:.3f} s then {compile_later[form] * 1e3:.1f} ms)\n           "
              f"certified {int(r.certified.sum())}/{F}, tight {int(r.extras['tight'].sum())}/{F}, "
              f"max rank ratio {np.nanmax(r.extras['rank_ratio']):.1e}")
    print(f"  ratio dense/chordal {wall['dense'] / wall['chordal']:7.1f}x   max relative bound difference "
          f"{rel.max() if rel.size else float('nan'):.2e} over {int(both.sum())} frames; bound NaN in the same "
          f"frames: {bool(np.array_equal(np.isnan(c.lower_bound), np.isnan(d.lower_bound)))}; "
          f"certified the same frames: {bool(np.array_equal(c.certified, d.certified))}")
    return wall["dense"] / wall["chordal"], (rel.max() if rel.size else np.nan)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--real-frames", type=int, default=3)
    ap.add_argument("--solver", default="clarabel")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    ratios, diffs = [], []
    problems = [(f"h36m, 4 cameras, sigma {sigma:g} px",
                 st_opt.synthetic.scene(4, "round", sigma, args.frames, seed=0).problem()) for sigma in (10.0, 20.0)]
    if args.real_frames > 0:
        problems.append(("bundled real recording (BODY_25B)", real_problem(args.real_frames)))
    for label, problem in problems:
        ratio, diff = compare(label, problem, args.solver)
        ratios.append(ratio)
        diffs.append(diff)
    print(f"smallest ratio {min(ratios):.1f}x (target >= 20), largest relative bound difference "
          f"{np.nanmax(diffs):.2e} (target <= 1e-6); solver {args.solver}")
    # Canonicalisation happens once per skeleton: later calls only load parameter values.
    skel = problems[0][1].skeleton
    relax = sdp_module._chordal_relaxation(skel)
    cached = relax.problem._cache.param_prog
    frame = problems[0][1].subset(slice(0, 1))
    times = []
    for _ in range(7):
        st_opt.solve(frame, "sdp", solver=args.solver)
        times.append(relax.problem.compilation_time)
    reused = relax.problem._cache.param_prog is cached
    print(f"chordal h36m: cvxpy compilation time of 7 re-solves: median {statistics.median(times) * 1e3:.1f} ms, "
          f"max {max(times) * 1e3:.1f} ms; cached parametrised program reused: {reused}")


if __name__ == "__main__":
    main()
