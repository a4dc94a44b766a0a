"""What the symbolic formulation layer costs, as ratios measured in one run.

    python benchmarks/bench_formulation.py                        # this tree only
    git worktree add /tmp/st_opt_before <commit>                  # the tree before the change, once
    python benchmarks/bench_formulation.py --before /tmp/st_opt_before [--repeats 5]

1. BoneLengths over 10,000 frames: the residual and Jacobian derived from its CasADi expression
   (st_opt.formulations.terms) against the hand-written numpy they replaced (reproduced below, as it
   was), in this process; target: at most 2x.
2. Per-frame cost of st (3 steps, batched), newton (batched), ipopt and sqp (per frame; sqp also with
   a knee limit), each divided by the dense per-frame ST of ``dense_reference.py`` timed in the same
   process moments before. With ``--before``, the same measurement runs in a subprocess on that tree
   too, the two interleaved repeat by repeat, and the quotient of the ratios (this tree / before) is
   printed; target: at most 1.2x for each method. Virtual data, 17 joints, 4 cameras, sigma 4 px.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def _timed(fn, repeats=5):
    fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return min(out)


def _old_residual(skeleton, lengths, joints):
    """BoneLengths.residual as it was written by hand before the formulation layer."""
    b = joints[..., skeleton.bones, :] - joints[..., skeleton.bone_parents, :]
    return np.sum(b * b, axis=-1) - lengths ** 2


def _old_jacobian(skeleton, joints):
    """BoneLengths.jacobian as it was written by hand (_scatter_bone_jacobian of 2 b)."""
    b = joints[..., skeleton.bones, :] - joints[..., skeleton.bone_parents, :]
    grad_b = 2.0 * b
    F, m, _ = grad_b.shape
    jac = np.zeros((F, m, skeleton.n_joints, 3))
    r = np.arange(m)
    jac[:, r, skeleton.bones] += grad_b
    jac[:, r, skeleton.bone_parents] -= grad_b
    return jac


def bone_lengths_part(frames=10_000, repeats=7):
    import st_opt
    scene = st_opt.synthetic.scene(4, "round", 4.0, frames, seed=0)
    problem = scene.problem()
    c = problem.bone_length_constraint
    X = scene.joints + np.random.default_rng(0).normal(scale=5.0, size=scene.joints.shape)
    L = c.lengths
    assert np.allclose(c.residual(X), _old_residual(scene.skeleton, L, X), rtol=1e-12, atol=1e-6)
    assert np.array_equal(c.jacobian(X), _old_jacobian(scene.skeleton, X))
    ratios = []
    for _ in range(repeats):
        old = _timed(lambda: (_old_residual(scene.skeleton, L, X), _old_jacobian(scene.skeleton, X)), 1)
        new = _timed(lambda: (c.residual(X), c.jacobian(X)), 1)
        ratios.append(new / old)
    return statistics.median(ratios), old, new


def measure(repeats: int, frames: int, per_frame: int) -> dict:
    """Ratios of each method's per-frame time to the dense per-frame ST, one dict per repeat."""
    sys.path.insert(0, str(HERE))
    from dense_reference import dense_st_frame
    import st_opt
    warnings.simplefilter("ignore")
    scene = st_opt.synthetic.scene(4, "round", 4.0, frames, seed=0)
    skel, P, x, L = scene.skeleton, scene.projections, scene.keypoints, scene.bone_lengths
    w = np.ones(x.shape[:-1])
    mk = lambda sl=slice(None), cons=(): st_opt.Problem(skel, P, x[sl], bone_lengths=L[sl], constraints=list(cons))
    knee = lambda: [st_opt.JointAngle("RHip", "RKnee", "RAnkle", min_deg=0, max_deg=150)]
    n = per_frame
    calls = {
        "st": (lambda: st_opt.solve(mk(), "st", n_steps=3), frames),
        "newton": (lambda: st_opt.solve(mk(), "newton"), frames),
        "ipopt": (lambda: st_opt.solve(mk(slice(0, n)), "ipopt"), n),
        "sqp": (lambda: st_opt.solve(mk(slice(0, n)), "sqp"), n),
        "sqp_knee": (lambda: st_opt.solve(mk(slice(0, n), knee()), "sqp"), n),
    }
    for fn, _ in calls.values():                                   # warm-up: compiled solvers, caches
        fn()
    dense = lambda: [dense_st_frame(skel.parents, P, x[f], w[f], L[f], 3) for f in range(n)]
    rows = []
    for _ in range(repeats):
        row = {}
        for name, (fn, count) in calls.items():
            base = _timed(dense, 1) / n
            row[name] = (_timed(fn, 1) / count) / base
        rows.append(row)
    return {"rows": rows}


def _subprocess(tree, repeats, frames, per_frame):
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, __file__, "--measure", "--repeats", str(repeats), "--frames", str(frames),
                          "--per-frame", str(per_frame)], capture_output=True, text=True, env=env, check=True,
                         cwd=str(tree))
    return json.loads(out.stdout.strip().splitlines()[-1])["rows"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", type=Path, help="a source tree of the version to compare with")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--per-frame", type=int, default=40, help="frames for ipopt, sqp and the dense baseline")
    ap.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.measure:
        print(json.dumps(measure(args.repeats, args.frames, args.per_frame)))
        return
    ratio, old, new = bone_lengths_part()
    print(f"BoneLengths residual + Jacobian, 10,000 frames: derived {new * 1e3:.1f} ms, hand-written numpy "
          f"{old * 1e3:.1f} ms: {ratio:.2f}x (target <= 2)")
    here = HERE.parent
    trees = {"this tree": here} if args.before is None else {"this tree": here, "before": args.before.resolve()}
    rows = {k: [] for k in trees}
    for _ in range(args.repeats):                     # interleaved, one repeat at a time
        for name, tree in trees.items():
            rows[name] += _subprocess(tree, 1, args.frames, args.per_frame)
    med = lambda name, m: statistics.median(r[m] for r in rows[name])
    methods = list(rows["this tree"][0])
    print(f"per-frame time / dense per-frame ST (same process), medians of {args.repeats} repeats; "
          f"{args.frames} frames batched, {args.per_frame} per frame")
    header = "method      " + "".join(f"{k:>12}" for k in trees) + ("   this/before (target <= 1.2)" if args.before
                                                                     else "")
    print(header)
    for m in methods:
        line = f"{m:<12}" + "".join(f"{med(k, m):12.3f}" for k in trees)
        if args.before is not None:
            q = statistics.median(a[m] / b[m] for a, b in zip(rows["this tree"], rows["before"]))
            line += f"   {q:8.2f}"
        print(line)


if __name__ == "__main__":
    main()
