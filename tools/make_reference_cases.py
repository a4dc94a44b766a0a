"""Rebuild the generated reference cases of st_opt.testing (st_opt/data/reference/generated.npz).

    python tools/make_reference_cases.py [--output PATH]

Every answer is computed here, by the solver named in the case, and confirmed by an independent one;
a frame that fails its confirmation is left out (and counted in the printout), never patched:

- ``certified-*``: virtual scenes (st_opt.synthetic.scene) at several layouts, camera counts and noise
  levels, solved by ``newton``. Kept: frames newton certifies (its dual bound meets the objective within
  its gap_tol of 1e-9) AND whose SDP (Shor) lower bound, from ``sdp`` with Clarabel, is within 1e-6 of
  the objective (sdp's own gap_tol); the case's ``lower_bound`` is that SDP bound. ipopt must agree to
  1e-4 mm.
- ``hard-*``: frames of noisy scenes where newton's damped dual path runs into the boundary of the
  positive-definite set (the hard case): newton resolves them by its near-null-space completion
  (certified where a completion meets the dual bound, ``extras["hard_case_resolved"]``) or finishes them
  with ipopt (status 'uncertified'). Kept: frames where a multistart ipopt (the st start and 6 starts
  perturbed by 150 mm) finds no feasible point better by more than 1e-9 relative. ``certified``:
  newton's; ``lower_bound``: the larger of newton's bound and the sdp (Shor, Clarabel) bound.
- ``constrained-*``: a knee joint limit (bone lengths fixed; the limit 5 degrees inside the unconstrained
  optimum's angle, so it binds), symmetry with free lengths, and lengths shared over a rigid sequence;
  optima by ``ipopt``, confirmed by ``sqp`` to 1e-4 mm and 1e-8 in the objective.

Each case stores its inputs (projections, keypoints, bone lengths when fixed; the constraints as a small
JSON description), the answer (joints, mm), its objective (Eq. 4), ``certified``, ``lower_bound``, the
tolerance it holds to, and the measured agreements in ``extras``. Units: mm and pixels.

Cost: dominated by the multistart ipopt solves and the SDP solves; the script
prints its wall-clock time at the end (measured: see st_opt/data/reference/README.txt).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import st_opt  # noqa: E402
from st_opt.constraints import JointAngle, SharedLengths, Symmetry  # noqa: E402
from st_opt.diagnostics import objective_floor  # noqa: E402
from st_opt.testing import multistart_best  # noqa: E402

#: (layout, cameras, sigma px, seed): the certified family; 3 frames kept each.
CERTIFIED = [("round", 4, 2.0, 1), ("half", 2, 4.0, 2), ("half", 3, 10.0, 3), ("round", 6, 20.0, 4),
             ("half", 8, 5.0, 5)]
FRAMES = 3
#: Exact cases (newton reproduces its own answer; ipopt reaches it to ~1e-8 mm): held to 1e-6 mm and 1e-9.
EXACT_TOL = {"atol": 1e-6, "objective_rtol": 1e-9}
#: Cases whose answer comes from a local solver (ipopt), confirmed by another (sqp): the issue's 1e-4 mm.
LOCAL_TOL = {"atol": 1e-4, "objective_rtol": 1e-8}
KNEE = ("RHip", "RKnee", "RAnkle")


def distance(a, b):
    return float(np.max(np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1)))


def relative(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b)) / np.abs(np.asarray(b))))


def store(cases, arrays, name, family, description, problem, result, source, tolerance, extras, constraints=(),
          lengths=True, lower_bound=None, frames=None):
    frames = np.arange(problem.n_frames) if frames is None else np.asarray(frames)
    P = np.asarray(problem.projections[frames])
    arrays[f"{name}.projections"] = P[0] if np.all(P == P[:1]) else P           # (C, 3, 4) when shared
    arrays[f"{name}.keypoints"] = np.asarray(problem.keypoints[frames])
    if lengths:
        arrays[f"{name}.bone_lengths"] = np.asarray(problem.bone_lengths[frames])
    arrays[f"{name}.joints"] = result.joints[frames]
    arrays[f"{name}.objective"] = result.objective[frames]
    arrays[f"{name}.certified"] = result.certified[frames]
    arrays[f"{name}.lower_bound"] = (result.lower_bound if lower_bound is None else lower_bound)[frames]
    cases.append({"name": name, "family": family, "description": description, "skeleton": problem.skeleton.name,
                  "method": result.solver, "options": {}, "source": source, "constraints": list(constraints),
                  **tolerance, "extras": extras})


def certified_family(cases, arrays, log):
    for layout, c, sigma, seed in CERTIFIED:
        scene = st_opt.synthetic.scene(c, layout, sigma, 4 * FRAMES, seed=seed)
        problem = scene.problem()
        nw = st_opt.solve(problem, "newton")
        candidates = np.flatnonzero(nw.certified)
        chosen, bounds, gaps, tried = [], [], [], 0
        while len(chosen) < FRAMES and tried < len(candidates):          # the SDP is slow: a few frames at a time
            batch = candidates[tried:tried + FRAMES - len(chosen)]
            tried += len(batch)
            sd = st_opt.solve(problem.subset(batch), "sdp")
            floor = objective_floor(problem.subset(batch))
            gap = (nw.objective[batch] - sd.lower_bound) / np.maximum(np.abs(nw.objective[batch]), floor)
            ok = np.isfinite(gap) & (gap <= 1e-6)
            chosen += batch[ok].tolist()
            bounds += sd.lower_bound[ok].tolist()
            gaps += gap[ok].tolist()
        log(f"certified {layout} c={c} sigma={sigma}: newton certified {len(candidates)}/{problem.n_frames}, "
            f"SDP confirmed {len(chosen)}/{tried}")
        if len(chosen) < FRAMES:
            raise SystemExit(f"too few confirmed frames for {layout} c={c} sigma={sigma}: raise the scene size")
        final = problem.subset(np.array(chosen))
        nw_final = st_opt.solve(final, "newton")
        if distance(nw_final.joints, nw.joints[chosen]) > 1e-9:        # batches differ by rounding only (~1e-13)
            raise SystemExit("newton on the kept frames differs from newton on the whole scene")
        ip = st_opt.solve(final, "ipopt")
        ipd = distance(ip.joints, nw_final.joints)
        if ipd > 1e-4:
            raise SystemExit(f"ipopt disagrees with newton by {ipd} mm")
        extras = {"layout": layout, "cameras": c, "sigma_px": sigma, "seed": seed, "scene_frames": chosen,
                  "sdp_max_relative_gap": float(max(gaps)), "ipopt_max_distance_mm": ipd,
                  "ipopt_max_objective_rtol": relative(ip.objective, nw_final.objective)}
        store(cases, arrays, f"certified-{layout}-c{c}-s{sigma:g}", "certified",
              f"{c} cameras ({layout} layout), {sigma:g} px noise, true lengths: {FRAMES} frames of "
              f"st_opt.synthetic.scene({c}, {layout!r}, {sigma:g}, {4 * FRAMES}, seed={seed}) certified by newton "
              f"and by the SDP bound", final, nw_final,
              "newton (certified: dual bound within 1e-9 of the objective); the sdp (Shor, Clarabel) lower bound "
              "is within 1e-6; ipopt agrees", EXACT_TOL, extras, lower_bound=np.array(bounds))


#: (layout, cameras, sigma px, seed) of 200-frame scenes holding hard cases (measured: 7 and 19 of 200).
HARD = [("round", 4, 20.0, 21), ("half", 3, 20.0, 22)]


def hard_family(cases, arrays, log):
    for layout, c, sigma, seed in HARD:
        scene = st_opt.synthetic.scene(c, layout, sigma, 200, seed=seed)
        problem = scene.problem()
        nw = st_opt.solve(problem, "newton")
        hard = np.flatnonzero((~nw.certified | nw.extras["hard_case_resolved"]) & nw.frame_ok)
        best = multistart_best(problem.subset(hard), starts=7)
        confirmed = nw.objective[hard] <= best * (1 + 1e-9)
        kept = hard[confirmed]
        # both kinds, the genuinely non-tight (uncertified) first, then frames the completion certified
        chosen = np.sort(np.concatenate([kept[~nw.certified[kept]], kept[nw.certified[kept]]])[:FRAMES])
        log(f"hard cases {layout} c={c} sigma={sigma}: {len(hard)} of {problem.n_frames} (resolved "
            f"{int(nw.extras['hard_case_resolved'][hard].sum())}, uncertified {int((~nw.certified[hard]).sum())}), multistart "
            f"confirmed {int(confirmed.sum())}, kept {len(chosen)}")
        if len(chosen) < FRAMES:
            raise SystemExit("too few confirmed hard frames")
        final = problem.subset(chosen)
        res = st_opt.solve(final, "newton")
        d = distance(res.joints, nw.joints[chosen])
        if d > LOCAL_TOL["atol"] or not np.array_equal(res.certified, nw.certified[chosen]):
            raise SystemExit(f"newton on the kept hard frames differs from the whole scene's ({d} mm, {res.status})")
        relax = st_opt.solve(final, "sdp")
        bound = np.fmax(res.lower_bound, relax.lower_bound)
        gap = (res.objective - bound) / np.abs(res.objective)
        scene_call = f"st_opt.synthetic.scene({c}, {layout!r}, {sigma:g}, 200, seed={seed})"
        extras = {"scene": scene_call, "scene_frames": [int(f) for f in chosen], "multistart_starts": 7,
                  "relative_duality_gap": [float(g) for g in gap], "subset_max_distance_mm": d,
                  "hard_case_resolved": [bool(v) for v in res.extras["hard_case_resolved"]],
                  "relaxation_tight": [bool(v) for v in relax.extras["tight"]]}
        store(cases, arrays, f"hard-{layout}-c{c}-s{sigma:g}", "hard",
              f"{FRAMES} frames of {scene_call} where newton's dual path meets the hard case: resolved by its "
              f"near-null-space completion (certified) or finished by ipopt (uncertified)", final, res,
              "newton (its hard-case completion, or its ipopt fallback: status 'uncertified'); a multistart ipopt "
              "(7 starts) finds no better feasible point; lower_bound: the larger of newton's and the sdp bound",
              LOCAL_TOL, extras, lower_bound=bound)


def _confirmed_by_sqp(name, problem, ip, log, shared=False):
    sq = st_opt.solve(problem, "sqp")
    d, r = distance(sq.joints, ip.joints), relative(sq.objective, ip.objective)
    log(f"{name}: ipopt {ip.status_counts()}, sqp {sq.status_counts()}, max distance {d:.2e} mm, objective {r:.2e}")
    if not (ip.success and sq.success and d <= LOCAL_TOL["atol"] and r <= LOCAL_TOL["objective_rtol"]):
        raise SystemExit(f"{name}: sqp does not confirm ipopt")
    extras = {"sqp_max_distance_mm": d, "sqp_max_objective_rtol": r}
    if shared:
        extras["shared_lengths_mm"] = [float(v) for v in ip.extras["shared_lengths"]]
        extras["sqp_shared_lengths_max_difference_mm"] = float(
            np.abs(np.asarray(sq.extras["shared_lengths"]) - ip.extras["shared_lengths"]).max())
    return extras


def constrained_family(cases, arrays, log):
    # A knee limit that binds: 5 degrees inside the unconstrained optimum's smallest angle.
    scene = st_opt.synthetic.scene(4, "round", 4.0, 4, seed=3)
    free = scene.problem()
    angle = JointAngle(*KNEE).bind(free).angle(st_opt.solve(free, "ipopt").joints)
    limit = float(np.floor(angle.min()) - 5.0)
    spec = [{"type": "JointAngle", "args": list(KNEE), "kwargs": {"min_deg": 0.0, "max_deg": limit}}]
    problem = st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, bone_lengths=scene.bone_lengths,
                             constraints=[JointAngle(*KNEE, min_deg=0.0, max_deg=limit)])
    ip = st_opt.solve(problem, "ipopt")
    extras = _confirmed_by_sqp("knee limit", problem, ip, log)
    extras["max_deg"] = limit
    extras["knee_angle_deg"] = [float(a) for a in problem.constraints[-1].angle(ip.joints)]
    store(cases, arrays, "constrained-knee-limit", "constrained",
          f"right knee at most {limit:g} degrees (binding in every frame), bone lengths fixed: 4 frames of "
          f"st_opt.synthetic.scene(4, 'round', 4.0, 4, seed=3)", problem, ip,
          "ipopt (tol 1e-11); sqp agrees", LOCAL_TOL, extras, constraints=spec)

    scene = st_opt.synthetic.scene(4, "half", 6.0, 4, seed=12)
    problem = st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, constraints=[Symmetry()])
    ip = st_opt.solve(problem, "ipopt")
    store(cases, arrays, "constrained-symmetry", "constrained",
          "mirrored bones of equal, unknown length (no fixed lengths): 4 frames of "
          "st_opt.synthetic.scene(4, 'half', 6.0, 4, seed=12)", problem, ip, "ipopt (tol 1e-11); sqp agrees",
          LOCAL_TOL, _confirmed_by_sqp("symmetry", problem, ip, log), constraints=[{"type": "Symmetry"}],
          lengths=False)

    rng = np.random.default_rng(31)
    P = st_opt.synthetic.camera_ring(4, "round")
    X = st_opt.synthetic.sample_poses(8, rng, mirror=False)           # one subject: one set of lengths
    x = st_opt.synthetic.add_noise(st_opt.synthetic.project(P, X), 4.0, rng)
    problem = st_opt.Problem(st_opt.skeletons.get("h36m"), P, x, constraints=[SharedLengths()])
    ip = st_opt.solve(problem, "ipopt")
    store(cases, arrays, "constrained-shared-lengths", "constrained",
          "one unknown length per bone shared by 8 frames of one subject (4 cameras, round, 4 px; "
          "default_rng(31), sample_poses(8, mirror=False))", problem, ip, "ipopt (tol 1e-11, one NLP for the "
          "sequence); sqp agrees", LOCAL_TOL, _confirmed_by_sqp("shared lengths", problem, ip, log, shared=True),
          constraints=[{"type": "SharedLengths"}], lengths=False)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=ROOT / "st_opt" / "data" / "reference" / "generated.npz")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    warnings.simplefilter("ignore")           # the hard frames warn (by design); the printout says what happened
    cases, arrays = [], {}
    log = lambda text: print(f"[{time.perf_counter() - start:6.1f} s] {text}", flush=True)
    certified_family(cases, arrays, log)
    hard_family(cases, arrays, log)
    constrained_family(cases, arrays, log)
    arrays["index"] = np.array(json.dumps(cases))
    arrays["units"] = np.array("joints, bone lengths, lower bounds' square roots: mm; keypoints: pixels")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.output.with_name(args.output.name + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(args.output)
    log(f"wrote {len(cases)} cases ({sum(len(arrays[c['name'] + '.joints']) for c in cases)} frames) to "
        f"{args.output} ({args.output.stat().st_size // 1024} kB); total {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
