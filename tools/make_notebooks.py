"""Write the notebooks in notebooks/ from the cell sources below (run: python tools/make_notebooks.py).

Keeping the sources here makes notebook diffs readable; the tests execute the .ipynb files.
"""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

NOTEBOOKS = {}

NOTEBOOKS["02_exact_vs_closed_form"] = [
    new_markdown_cell("""# How far is Structural Triangulation from the true optimum?

The paper's closed form (ST, Eq. 14-15) and its Step Constraint Algorithm (SCA) approximate the
KKT conditions of the bone-length-constrained problem. The paper never measured the distance to
the exact optimum. Here the reference is st_opt's `newton`: it maximises the Lagrangian dual, so
whenever it converges to a feasible point the dual value is a lower bound that *certifies* the
point as the global optimum. Frames it cannot certify (the "hard case") are finished by IPOPT.

Data: the paper's virtual cameras (Sec. 4.1) around the bundled real poses, with Gaussian pixel
noise. Units: mm."""),
    new_code_cell("""%matplotlib inline
import numpy as np
import matplotlib.pyplot as plt
import st_opt
from st_opt.experiments.gap import gap_study
from st_opt.experiments.virtual import format_table

rows = gap_study(cameras=(3, 4, 8), sigmas=(2.0, 6.0, 10.0, 16.0, 20.0), n_steps=(1, 3, 9), n_frames=150, seed=0)
print(format_table(rows, ("cameras", "sigma", "n_steps", "distance_median", "distance_p95", "gap_median",
                          "feasibility_median", "certified_share")))"""),
    new_markdown_cell("""## Distance to the exact optimum against noise

Median over frames of the largest joint distance between ST/SCA and the certified optimum."""),
    new_code_cell("""fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), sharey=True)
for ax, c in zip(axes, (3, 4, 8)):
    for n in (1, 3, 9):
        sel = [r for r in rows if r["cameras"] == c and r["n_steps"] == n]
        ax.plot([r["sigma"] for r in sel], [r["distance_median"] for r in sel], "o-", label=f"{n} step(s)")
    ax.set_title(f"{c} cameras"); ax.set_xlabel("sigma (px)"); ax.set_yscale("log"); ax.grid(alpha=0.3)
axes[0].set_ylabel("median max-joint distance to exact (mm)"); axes[0].legend()
plt.tight_layout()"""),
    new_markdown_cell("""## Objective gap and feasibility against the number of SCA steps

The objective gap (f_ST - f_exact) / |f_exact| can be negative: ST's point violates the bone
lengths, so it can sit below the constrained optimum. Feasibility is the largest bone-length error."""),
    new_code_cell("""fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
for sigma in (2.0, 10.0, 20.0):
    sel = [r for r in rows if r["cameras"] == 4 and r["sigma"] == sigma]
    axes[0].plot([r["n_steps"] for r in sel], [abs(r["gap_median"]) for r in sel], "o-", label=f"sigma={sigma:g}")
    axes[1].plot([r["n_steps"] for r in sel], [r["feasibility_median"] for r in sel], "o-", label=f"sigma={sigma:g}")
axes[0].set_ylabel("|median objective gap|"); axes[1].set_ylabel("median bone-length error (mm)")
for ax in axes:
    ax.set_xlabel("SCA steps (4 cameras)"); ax.set_yscale("log"); ax.grid(alpha=0.3); ax.legend()
plt.tight_layout()"""),
    new_markdown_cell("""## How often is the optimum certified?

The share of frames where the dual bound meets the objective (global optimality proven). The
rest are hard cases: the Lagrangian relaxation has a duality gap there."""),
    new_code_cell("""for c in (3, 4, 8):
    sel = [r for r in rows if r["cameras"] == c and r["n_steps"] == 1]
    print(c, "cameras:", ", ".join(f"sigma {r['sigma']:g}: {r['certified_share']:.0%}" for r in sel))"""),
    new_markdown_cell("""## One frame in detail

`st_opt.compare` runs several methods on one problem and measures each against a reference."""),
    new_code_cell("""scene = st_opt.synthetic.scene(n_cameras=4, layout="round", sigma=10.0, n_frames=1, seed=3)
print(st_opt.compare(scene.problem(), ["dlt", ("st1", "st", {"n_steps": 1}), "st", ("st9", "st", {"n_steps": 9}),
                                       "newton", "ipopt"], reference="newton"))"""),
]

NOTEBOOKS["01_quickstart"] = [
    new_markdown_cell("""# Quick start: Structural Triangulation against DLT

Virtual cameras as in the paper (Sec. 4.1): 4 cameras on a circle of radius 2 m around the
bundled real poses, 8 px of Gaussian noise. Units: mm and pixels."""),
    new_code_cell("""%matplotlib inline
import numpy as np
import st_opt
from st_opt import metrics, plotting

scene = st_opt.synthetic.scene(n_cameras=4, layout="round", sigma=8.0, n_frames=300, seed=0)
problem = scene.problem()                      # projections, keypoints and the true bone lengths
results = {m: st_opt.solve(problem, m) for m in ("dlt", "st")}
for m, r in results.items():
    print(f"{m:4s} MPJPE {metrics.mpjpe(r.joints, scene.joints):6.2f} mm   "
          f"bone-length error {metrics.mpble(scene.skeleton, r.joints, scene.bone_lengths):6.2f} mm")
better = metrics.per_frame_mpjpe(results["st"].joints, scene.joints) <= metrics.per_frame_mpjpe(results["dlt"].joints, scene.joints)
print(f"st is at least as good as dlt in {better.mean():.1%} of frames")"""),
    new_markdown_cell("## One frame in 3D"),
    new_code_cell("""f = 7
fig = plotting.skeleton_3d(scene.skeleton, {"truth": scene.joints[f], "dlt": results["dlt"].joints[f],
                                            "st": results["st"].joints[f]}, title=f"frame {f}", units="mm")
fig"""),
    new_markdown_cell("""## What the result carries

Every method returns the same `Result`: per-frame status, objective (Eq. 4), re-projection error,
and a KKT record; `st`'s bone lengths are close to, not exactly, the given ones."""),
    new_code_cell("""r = results["st"]
print(r)
print("max bone-length violation (mm):", r.kkt.feasibility.max())
print("status counts:", r.status_counts())"""),
]

NOTEBOOKS["03_extending_constraints"] = [
    new_markdown_cell("""# Constraints the paper did not have: joint limits and symmetry

Each constraint is written once (`st_opt.constraints`) and reaches every solver that supports
it. The closed form `st` only knows bone lengths; `ipopt` and `sqp` take any combination.
Units: mm and degrees."""),
    new_code_cell("""%matplotlib inline
import numpy as np
import st_opt
from st_opt import plotting
from st_opt.constraints import JointAngle, Symmetry

scene = st_opt.synthetic.scene(n_cameras=3, layout="half", sigma=10.0, n_frames=40, seed=1)
base = scene.problem()
free = st_opt.solve(base, "ipopt")
knee = JointAngle("RHip", "RKnee", "RAnkle").bind(base)
angles = knee.angle(free.joints)
f = int(np.argmax(angles))
print(f"right-knee angle with bone lengths only: frame {f}: {angles[f]:.1f} deg")"""),
    new_markdown_cell("""## A knee limit that the unconstrained optimum violates

A limit 8 degrees below that frame's angle binds; `ipopt` and `sqp` must both meet it and agree."""),
    new_code_cell("""limit = float(np.floor(angles[f] - 8))
frame = scene.problem().frame(f)
limited = st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints[f], bone_lengths=scene.bone_lengths[f],
                         constraints=[JointAngle("RHip", "RKnee", "RAnkle", min_deg=0, max_deg=limit)])
out = {m: st_opt.solve(limited, m) for m in ("ipopt", "sqp")}
for m, r in out.items():
    a = limited.constraints[-1].angle(r.joints[None])[0]
    print(f"{m:5s} angle {a:8.3f} deg (limit {limit:g})  stationarity {r.kkt.stationarity:.1e}  "
          f"bone violation {r.kkt.feasibility:.1e} mm  objective {r.objective:.6g}")
print("ipopt - sqp max joint distance (mm):", np.abs(out["ipopt"].joints - out["sqp"].joints).max())
try:
    st_opt.solve(limited, "st")
except st_opt.StOptError as err:
    print("st:", err)"""),
    new_code_cell("""plotting.skeleton_3d(scene.skeleton, {"bones only": free.joints[f], f"knee <= {limit:g} deg": out["ipopt"].joints},
                    title=f"frame {f}", units="mm")"""),
    new_markdown_cell("""## Symmetry with unknown lengths

Without `bone_lengths`, `Symmetry()` makes mirrored bones equal while their common length stays free."""),
    new_code_cell("""unknown = st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints[:10], constraints=[Symmetry()])
sym = st_opt.solve(unknown, "ipopt")
ls = st_opt.solve(st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints[:10]), "ls")
pairs = scene.skeleton.bone_pairs()
for name, r in (("ls (free)", ls), ("ipopt + Symmetry", sym)):
    L = scene.skeleton.bone_lengths(r.joints)
    print(f"{name:17s} max |left - right| = {np.abs(L[:, pairs[:, 0]] - L[:, pairs[:, 1]]).max():.2e} mm")
print("KKT stationarity:", sym.kkt.stationarity.max(), " violations:", {k: float(v.max()) for k, v in sym.kkt.violations.items()})"""),
]

NOTEBOOKS["04_unknown_lengths"] = [
    new_markdown_cell("""# When the bone lengths are not known

Two ways to get lengths for a real recording (the bundled Pose2Sim demo, 4 cameras):

* the paper's protocol: triangulate a static trial with DLT, take per-bone medians, average
  mirrored bones (`st_opt.bone_lengths.from_static`);
* `SharedLengths`: treat one length per bone as an unknown shared by every frame of the
  sequence and solve for poses and lengths together (one block-sparse NLP, `ipopt`).

Units: mm."""),
    new_code_cell("""%matplotlib inline
import numpy as np
import st_opt
from st_opt import bone_lengths, plotting
from st_opt.constraints import SharedLengths
from st_opt.experiments.real_sample import sample_files
from st_opt.io import load_recording

files = sample_files()
static = load_recording(files["calibration"], files["static"], "body25b")
skel = static.skeleton
estimate = bone_lengths.from_static(skel, static.cameras.projections, static.keypoints, static.confidences, static.units)
rec = load_recording(static.cameras, files["balancing"], "body25b")
frames = slice(0, 40)
sub = rec.problem(None).subset(frames)
shared = st_opt.solve(st_opt.Problem(skel, sub.projections, sub.keypoints, sub.confidences,
                                     constraints=[SharedLengths()]), "ipopt")
print(shared.status_counts(), "spread of each bone over frames (mm, max):",
      float(np.ptp(skel.bone_lengths(shared.joints), axis=0).max()))"""),
    new_code_cell("""static_L = estimate.to_array(skel)
shared_L = shared.extras["shared_lengths"]
dlt = st_opt.solve(sub, "dlt")
dlt_L = np.nanmedian(skel.bone_lengths(dlt.joints), axis=0)
print(f"{'bone':10s} {'static':>8s} {'shared':>8s} {'dlt med':>8s}")
for name, a, b, c in zip(skel.bone_names, static_L, shared_L, dlt_L):
    print(f"{name:10s} {a:8.1f} {b:8.1f} {c:8.1f}")"""),
    new_markdown_cell("""The two estimates agree on the long bones and differ most on the short, poorly seen ones
(the nose is seen from behind by two cameras). Solving the sequence with each set of lengths:"""),
    new_code_cell("""with_static = st_opt.solve(st_opt.Problem(skel, sub.projections, sub.keypoints, sub.confidences, static_L), "newton")
print("median re-projection error (px): static lengths %.2f, shared lengths %.2f, dlt %.2f" % (
    np.median(with_static.reprojection_error), np.median(shared.reprojection_error), np.median(dlt.reprojection_error)))
plotting.bone_lengths_over_time(skel, {"dlt": dlt.joints, "static lengths": with_static.joints,
                                       "shared lengths": shared.joints},
                                bones=["RKnee", "RAnkle", "LElbow", "Nose"], units="mm")"""),
]


NOTEBOOKS["05_custom_constraints"] = [
    new_markdown_cell("""# Your own constraints, objectives and solvers

A constraint is one CasADi expression of one frame's joints `X` (a (J, 3) symbol, rows in skeleton
order, calibration units). `st_opt.constraints.Expression(fn, lower, upper)` turns it into a
constraint: its residual, Jacobian, Lagrangian Hessian, violation and cache key are derived from
`fn`, and every solver that takes general constraints (`ipopt`, `sqp`) solves it. Data enter as
parameters: `params=` (shared by all frames) and `frame_params=` (one value per frame).

Virtual data: 4 cameras on a circle, 6 px noise, the subject's true bone lengths. Units: mm."""),
    new_code_cell("""import casadi as ca
import numpy as np
import st_opt
from st_opt.constraints import Expression

scene = st_opt.synthetic.scene(n_cameras=4, layout="round", sigma=6.0, n_frames=20, seed=1)
skel = scene.skeleton
exact = st_opt.solve(scene.problem(), "newton")          # bones only: the reference below
print(skel.names)"""),
    new_markdown_cell("""## An equality: the right ankle on the floor plane

The plane is given by its unit normal `n` and offset `d` (y up, mm): `n . X_ankle = d`, with the
floor at the lowest true ankle height."""),
    new_code_cell("""ankle = skel.joint_index("RAnkle")
height = float(scene.joints[:, ankle, 1].min())
floor = Expression(lambda X, n, d: ca.dot(X[ankle, :].T, n) - d,
                   params={"n": [0.0, 1.0, 0.0], "d": height}, name="RAnkle on the floor")
on_floor = st_opt.Problem(skel, scene.projections, scene.keypoints, bone_lengths=scene.bone_lengths,
                          constraints=[floor])
for method in ("ipopt", "sqp"):
    r = st_opt.solve(on_floor, method)
    print(f"{method:5s} {r.status_counts()}  max stationarity {r.kkt.stationarity.max():.1e}  "
          f"floor violation {r.kkt.violations[repr(on_floor.constraints[-1])].max():.1e} mm  "
          f"bones {r.kkt.feasibility.max():.1e} mm")
print("ankle height above the floor without the constraint (mm):",
      np.round(exact.joints[:, ankle, 1] - height, 1)[:8], "...")"""),
    new_markdown_cell("""## An inequality: wrists at least 20 mm further apart than in the truth

`upper=np.inf` makes it one-sided; the distance is a per-frame parameter."""),
    new_code_cell("""rw, lw = skel.joint_index("RWrist"), skel.joint_index("LWrist")
apart = np.linalg.norm(scene.joints[:, rw] - scene.joints[:, lw], axis=-1) + 20.0
wrists = Expression(lambda X, d: ca.sumsqr(X[rw, :] - X[lw, :]) - d * d, lower=0.0, upper=np.inf,
                    frame_params={"d": apart}, name="wrists apart")
spread = st_opt.Problem(skel, scene.projections, scene.keypoints, bone_lengths=scene.bone_lengths,
                        constraints=[wrists])
out = {m: st_opt.solve(spread, m) for m in ("ipopt", "sqp")}
for method, r in out.items():
    dist = np.linalg.norm(r.joints[:, rw] - r.joints[:, lw], axis=-1)
    print(f"{method:5s} {r.status_counts()}  max stationarity {r.kkt.stationarity.max():.1e}  "
          f"min (distance - bound) {np.min(dist - apart):+.1e} mm")
print("ipopt - sqp max joint distance (mm):", np.abs(out["ipopt"].joints - out["sqp"].joints).max())
try:
    st_opt.solve(spread, "st")
except st_opt.StOptError as err:
    print("st:", err)"""),
    new_markdown_cell("""## A robust pixel loss against detector outliers

`st_opt.objectives.Reprojection(loss=..., f_scale=...)` is the true pixel error of Eq. (1) with the
losses of `scipy.optimize.least_squares`, applied to each observation's pixel distance. Here 10% of
the detections of 6 cameras are gross errors (far points and left/right swaps)."""),
    new_code_cell("""from st_opt.objectives import Reprojection

six = st_opt.synthetic.scene(n_cameras=6, layout="round", sigma=4.0, n_frames=40, seed=4)
noisy, outlier = st_opt.synthetic.add_outliers(six.keypoints, six.skeleton, 0.10, np.random.default_rng(4))
print(f"outliers: {outlier.mean():.1%} of the observations")
for objective in ("algebraic", Reprojection(loss="huber", f_scale=5.0)):
    problem = st_opt.Problem(six.skeleton, six.projections, noisy, bone_lengths=six.bone_lengths, objective=objective)
    r = st_opt.solve(problem, "ipopt")
    print(f"{str(objective):42s} MPJPE {st_opt.metrics.mpjpe(r.joints, six.joints):6.2f} mm  {r.status_counts()}")"""),
    new_markdown_cell("""## A solver of your own

A solver is a `st_opt.Solver` subclass with a `run(problem, **options)` that returns a
`st_opt.SolverOutput`; its options are the keyword arguments of `run`. Diagnostics are not its
business: `st_opt.solve` measures every result the same way. A solver that declares
`kkt_tolerance` promises those KKT residuals, and a frame that misses them is reported
`inaccurate`, never `solved`. Here a naive method (least squares, then every bone scaled to its
length) first claims to be exact, then honestly does not."""),
    new_code_cell("""class ScaledBones(st_opt.Solver):
    name = "scaled_bones"
    supported_constraints = (st_opt.BoneLengths,)
    requires_bone_lengths = True
    kkt_tolerance = {"stationarity": 1e-6, "feasibility": 1e-6}     # a claim the diagnostics check

    def run(self, problem, passes=1):
        X = problem.reduced.joint_minimisers.copy()
        for _ in range(passes):
            for j in problem.skeleton.order[1:]:                      # root first: parents are final
                k = problem.skeleton.bone_index(j)
                p = problem.skeleton.parents[j]
                b = X[:, j] - X[:, p]
                X[:, j] = X[:, p] + b * (problem.bone_lengths[:, k] / np.linalg.norm(b, axis=-1))[:, None]
        F = problem.n_frames
        return st_opt.SolverOutput(joints=X, status=st_opt.Status.array("solved", F), iterations=np.zeros(F, int))

st_opt.register(ScaledBones)
r = st_opt.solve(scene.problem(), "scaled_bones")
print(r.status_counts(), " MPJPE", round(st_opt.metrics.mpjpe(r.joints, scene.joints), 2), "mm",
      " max stationarity", f"{r.kkt.stationarity.max():.1e}")

ScaledBones.kkt_tolerance = None                                    # not a KKT method after all
st_opt.register(ScaledBones, replace=True)
print(st_opt.solve(scene.problem(), "scaled_bones").status_counts())
print("options:", ScaledBones.defaults)
st_opt.solvers.unregister("scaled_bones")"""),
]


def main():
    out = Path(__file__).resolve().parents[1] / "notebooks"
    out.mkdir(exist_ok=True)
    for name, cells in NOTEBOOKS.items():
        nb = new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                                "language": "python"}})
        nbformat.write(nb, out / f"{name}.ipynb")
        print("wrote", out / f"{name}.ipynb")


if __name__ == "__main__":
    main()


def execute(names=None):
    """Run the notebooks in place, keeping their outputs (``python tools/make_notebooks.py --run``)."""
    from nbclient import NotebookClient
    out = Path(__file__).resolve().parents[1] / "notebooks"
    for path in sorted(out.glob("*.ipynb")):
        if names and path.stem not in names:
            continue
        nb = nbformat.read(path, as_version=4)
        NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(out)}}).execute()
        nbformat.write(nb, path)
        print("ran", path)


if __name__ == "__main__" and "--run" in __import__("sys").argv:
    execute()
