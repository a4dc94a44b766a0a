"""The real-pipeline figures of issue 16, measured on the bundled recording and on a smooth virtual sequence.

    python benchmarks/bench_real_pipeline.py [--repeats 7] [--skip-cli]

1. ``st-opt triangulate --lengths sequence --loss huber`` on the bundled Pose2Sim sample, as a
   new process (the first call, NLP build included): wall time, MBLS, the median re-projection
   error over the detections with confidence > 0.3.
2. Building the sequence NLP of that run (ipopt, SharedLengths, Huber): seconds of the build alone
   and of the solve, in a fresh process.
3. Default ``st`` against ``fallback="none"`` on the bundled recording with the static trial's
   lengths, at --min-confidence 0 (the default) and 0.5 (where joints seen by one view appear):
   whole ``solve()`` calls, medians of --repeats, the ratio taken in the same repeat; the share of
   frames placed by the single-view rule and the share re-solved by newton.
4. ``Smoothness`` on a smooth virtual sequence (4 cameras, 10 px, 100 frames, true lengths): MPJPE
   of ipopt per frame and with the term (order 2, a few weights), the same noise.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import st_opt  # noqa: E402
from _timing import timed  # noqa: E402
from st_opt.experiments.real_sample import export_sample, sample_files  # noqa: E402
from st_opt.formulations.objectives import pixel_residuals  # noqa: E402

CLI = [sys.executable, "-m", "st_opt.cli"]


def cli_run():
    with tempfile.TemporaryDirectory() as tmp:
        export_sample(Path(tmp) / "sample")
        out = Path(tmp) / "seq.npz"
        cmd = CLI + ["triangulate", "--calibration", f"{tmp}/sample/Calib.qca.txt", "--keypoints",
                     f"{tmp}/sample/balancing", "--skeleton", "body25b", "--lengths", "sequence", "--loss", "huber",
                     "--output", str(out)]
        t = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t
        data = np.load(out)
        files = sample_files()
        rec = st_opt.io.load_recording(files["calibration"], files["balancing"], "body25b")
        joints = data["joints"]
        d = pixel_residuals(np.broadcast_to(rec.cameras.projections, (rec.n_frames,) + rec.cameras.projections.shape),
                            rec.keypoints, joints)
        confident = rec.confidences > 0.3
        print(f"1. st-opt triangulate --lengths sequence --loss huber (new process, first call): {wall:.1f} s wall, "
              f"exit {proc.returncode}; MBLS {st_opt.metrics.mbls(rec.skeleton, joints):.2e} {rec.units}; median "
              f"re-projection error over detections with confidence > 0.3: {np.median(d[confident]):.2f} px")


BUILD = """
import time, numpy as np, st_opt
from st_opt.experiments.real_sample import sample_files
from st_opt.objectives import Reprojection
from st_opt.constraints import SharedLengths
from st_opt.solvers import ipopt
from st_opt.solvers._shared import warm_start_point
f = sample_files()
rec = st_opt.io.load_recording(f["calibration"], f["balancing"], "body25b")
p = rec.problem(constraints=[SharedLengths()], objective=Reprojection("huber", 10.0))
t = time.perf_counter(); nlp = ipopt.compiled_nlp(p, 1e-11, 200); build = time.perf_counter() - t
start, shared = warm_start_point(p, "st")
t = time.perf_counter(); out = nlp.solve(p, start, shared); solve = time.perf_counter() - t
print(f"2. sequence NLP (100 frames, 22 joints, Huber, SharedLengths) in a fresh process: build {build:.2f} s, "
      f"solve {solve:.2f} s ({int(out.iterations[0])} IPOPT iterations)")
"""


def st_ratio(repeats):
    files = sample_files()
    static = st_opt.io.load_recording(files["calibration"], files["static"], "body25b")
    skel = static.skeleton
    L = st_opt.bone_lengths.from_static(skel, static.cameras.projections, static.keypoints, static.confidences,
                                        static.units).to_array(skel)
    warnings.simplefilter("ignore")
    for min_conf in (0.0, 0.5):
        rec = st_opt.io.load_recording(static.cameras, files["balancing"], "body25b", min_confidence=min_conf)
        problem = rec.problem(L)
        for fb in ("newton", "none"):
            st_opt.solve(problem, "st", fallback=fb)                       # warm-up
        times = {"newton": [], "none": []}
        ratios = []
        for _ in range(repeats):
            a = timed(lambda: st_opt.solve(problem, "st"))
            b = timed(lambda: st_opt.solve(problem, "st", fallback="none"))
            times["newton"].append(a)
            times["none"].append(b)
            ratios.append(a / b)
        res = st_opt.solve(problem, "st")
        under = (~problem.determined_joints()).any(axis=1)
        med = statistics.median
        print(f"3. st on the bundled recording, --min-confidence {min_conf:g}: {1e3 * med(times['newton']) / rec.n_frames:.3f}"
              f" ms/frame default, {1e3 * med(times['none']) / rec.n_frames:.3f} ms/frame fallback='none', ratio "
              f"{med(ratios):.2f} (median of {repeats}, same repeat); frames with a joint seen by < 2 views "
              f"{int(under.sum())}, placed by the single-view rule {int(res.extras['single_view_rule'].sum())} "
              f"({100 * res.extras['single_view_rule'].mean():.0f} %), re-solved by newton "
              f"{int(res.extras['fallback'].sum())}; statuses {res.status_counts()}")


def smoothness():
    from st_opt.objectives import Smoothness
    warnings.simplefilter("ignore")
    sc = st_opt.synthetic.smooth_scene(n_cameras=4, sigma=10.0, n_frames=100, seed=0)
    L = sc.bone_lengths[0]
    base = st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints, bone_lengths=L)
    rows = [("ipopt per frame", st_opt.solve(base, "ipopt"))]
    for w in (1.0, 3.0, 10.0):
        p = st_opt.Problem(sc.skeleton, sc.projections, sc.keypoints, bone_lengths=L, constraints=[Smoothness(2, w)])
        rows.append((f"ipopt + Smoothness(order=2, weight={w:g})", st_opt.solve(p, "ipopt")))
    print("4. smooth virtual sequence (4 cameras round, 10 px, 100 frames, seed 0, true lengths): MPJPE")
    for name, r in rows:
        print(f"   {name}: {st_opt.metrics.mpjpe(r.joints, sc.joints):.2f} mm ({r.status_counts()})")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--skip-cli", action="store_true")
    args = ap.parse_args(argv)
    if not args.skip_cli:
        cli_run()
        subprocess.run([sys.executable, "-c", BUILD], check=True)
    st_ratio(args.repeats)
    smoothness()


if __name__ == "__main__":
    main()
