"""``sqp`` against ``ipopt`` on the same frames: time per frame as ratios measured in one run,
iteration counts and the distance between the two solutions.

    python benchmarks/bench_sqp.py [--frames 200] [--sequence-frames 60] [--sigma 4] [--repeats 3]

Virtual data, 17 joints, 4 cameras. Four problems:
- ``bones``: fixed bone lengths only (Eq. 2);
- ``knee limit``: bone lengths and a right-knee JointAngle limit that the unconstrained optimum
  violates in about 60% of the frames (the limit is the 40th percentile of IPOPT's knee angles);
- ``symmetry``: unknown lengths, mirrored bones equal;
- ``shared lengths``: one set of unknown lengths for a rigid subject's sequence (one NLP for
  ipopt, one QP sequence for sqp; per frame = whole call / frames).
Each method is timed on a fresh Problem (median of --repeats calls, after one warm-up call of
each that compiles IPOPT's solver); both start from ``st`` (``ls`` lengths where unknown).
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np

import st_opt


def timed(fn, repeats):
    out, res = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        res = fn()
        out.append(time.perf_counter() - t)
    return statistics.median(out), res


def rigid_scene(n_frames, sigma, seed):
    """A rigid subject (no left/right mirroring), 4 cameras on a circle."""
    rng = np.random.default_rng(seed)
    X = st_opt.synthetic.sample_poses(n_frames, rng, mirror=False)
    P = st_opt.synthetic.camera_ring(4, "round")
    x = st_opt.synthetic.add_noise(st_opt.synthetic.project(P, X), sigma, rng)
    return P, x


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--sequence-frames", type=int, default=60)
    ap.add_argument("--sigma", type=float, default=4.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    scene = st_opt.synthetic.scene(4, "round", args.sigma, args.frames, seed=0)
    skel, P, x, L = scene.skeleton, scene.projections, scene.keypoints, scene.bone_lengths
    plain = st_opt.solve(st_opt.Problem(skel, P, x, bone_lengths=L), "ipopt")
    knee = st_opt.JointAngle("RHip", "RKnee", "RAnkle").bind(st_opt.Problem(skel, P, x, bone_lengths=L))
    limit = float(np.percentile(knee.angle(plain.joints), 40))
    Ps, xs = rigid_scene(args.sequence_frames, args.sigma, seed=1)
    cases = [
        ("bones", args.frames, lambda: st_opt.Problem(skel, P, x, bone_lengths=L)),
        (f"knee limit ({limit:.1f} deg)", args.frames, lambda: st_opt.Problem(
            skel, P, x, bone_lengths=L, constraints=[st_opt.JointAngle("RHip", "RKnee", "RAnkle", max_deg=limit)])),
        ("symmetry", args.frames, lambda: st_opt.Problem(skel, P, x, constraints=[st_opt.Symmetry()])),
        ("shared lengths", args.sequence_frames, lambda: st_opt.Problem(
            skel, Ps, xs, constraints=[st_opt.SharedLengths()])),
    ]
    print(f"4 cameras, sigma {args.sigma:g} px, {args.repeats} repeats (median); times per frame")
    print(f"{'problem':<26} {'frames':>6} {'ipopt ms':>9} {'sqp ms':>8} {'sqp/ipopt':>9}  "
          f"{'ipopt it (mean/max)':>19} {'sqp it (mean/max)':>17} {'dist median/max mm':>19} {'apart':>12}  sqp status")
    notes = []
    for name, F, make in cases:
        for method in ("ipopt", "sqp"):
            st_opt.solve(make(), method)                     # warm-up (IPOPT compiles its NLP)
        t_ip, ip = timed(lambda: st_opt.solve(make(), "ipopt"), args.repeats)
        t_sq, sq = timed(lambda: st_opt.solve(make(), "sqp"), args.repeats)
        per_frame = np.max(np.linalg.norm(sq.joints - ip.joints, axis=-1), axis=-1)
        apart = per_frame > 1e-3
        lower = int(np.sum(apart & (sq.objective < ip.objective)))
        print(f"{name:<26} {F:>6} {1e3 * t_ip / F:>9.3f} {1e3 * t_sq / F:>8.3f} {t_sq / t_ip:>9.2f}  "
              f"{np.mean(ip.iterations):>12.2f} / {np.max(ip.iterations):<4d} {np.mean(sq.iterations):>10.2f} / "
              f"{np.max(sq.iterations):<4d} {np.median(per_frame):>9.1e} {per_frame.max():>9.1e} "
              f"{int(apart.sum()):>4d} ({lower} lower)  {sq.status_counts()}")
        if name == "shared lengths":        # one problem over the sequence: the total objective decides
            total = (sq.objective.sum() - ip.objective.sum()) / ip.objective.sum()
            notes.append(f"shared lengths: total objective of sqp relative to ipopt's {total:+.2e}, shared lengths "
                         f"differ by up to {np.abs(sq.extras['shared_lengths'] - ip.extras['shared_lengths']).max():.1e} mm")
    print("distances: median and max over frames of the largest joint distance; apart: frames more than 1e-3 mm "
          "apart, and in how many of them sqp's objective is lower (independent frames: different local minima)")
    for note in notes:
        print(note)


if __name__ == "__main__":
    main()
