"""Speed of the fast methods against a tight dense per-frame ST, as ratios measured in one run.

The baseline, :class:`DenseST`, is plain numpy written straight from the equations, one frame at a
time: the per-joint normal blocks, the dense 3(J-1)-square A of Eq. (8) with the root eliminated
(Eq. 7), its 48x48 inverse (17 joints) and SCA with the dense T updates of Eq. (15), as the
official code does them. It runs with BLAS on one thread (its fastest setting for 48x48 matrices).

Every timing is of the whole call a user makes: ``st_opt.solve(Problem(...), method)``, the
Problem built inside the timing (so nothing is cached), after one warm-up call that is not counted
(compiled kernels are loaded, IPOPT compiles its NLP). Each repeat times the baseline and then
every path in turn, so each ratio compares timings taken moments apart on a shared, noisy machine;
tables show medians over the repeats. "one frame" paths solve single-frame (unbatched) problems of
distinct frames one call at a time; "batched" paths solve all frames in one call; ipopt solves its
frames in one call, with its default of 16 frames to an NLP ("per frame") and with one NLP per frame
(``frames_per_nlp=1``), warmed up on as many frames as are timed (each batch size has its compiled
NLP). ``Problem`` construction is also timed alone, so a one-frame row splits into its
``Problem(...)`` and ``solve()`` parts.

"FrameSolver" rows call a :class:`~st_opt.FrameSolver` per frame, built before the timing (the
scene's frames are of different people, so each has its own lengths; in a capture session one is
built per subject): the same frames, the same answers as the "one frame" rows. "kernel alone" rows
time the method's compiled kernel by itself on one frame (frame-major copies made beforehand, no
checks, no diagnostics, no Result): the floor under every one-frame path.
"""

from __future__ import annotations

import statistics
import time
import warnings

import numpy as np

from .. import synthetic
from ..exceptions import ProblemError
from ..formulations.problem import Problem
from ..drivers import FrameSolver, solve
from ..skeleton import Skeleton
from ..solvers import available_solvers

__all__ = ["DenseST", "PATHS", "speed_rows", "format_speed", "four_ratios", "wholebody_skeleton",
           "chain_skeleton", "tree_scene", "SCALING_METHODS", "scaling_rows", "kernel_scaling_rows"]


class DenseST:
    """ST + SCA for one frame with dense matrices (length interpolation, as the official code, or
    ``squared``: Eq. 16 as printed).

    Parameters
    ----------
    skeleton : Skeleton

    Notes
    -----
    With :math:`D = \\mathrm{blockdiag}(H_i)`, X = 1 x0 + G b (G the root-path map) and the root
    eliminated, :math:`f = (Gb - \\hat X)^T P (Gb - \\hat X)`,
    :math:`P = D - DE (E^TDE)^{-1} E^TD`, so :math:`A = 2G^TPG` and :math:`\\beta = 2G^TP\\hat X`.
    SCA then runs on :math:`T = A^{-1}` (dense, 3(J-1) square) as in the official code.
    """

    def __init__(self, skeleton: Skeleton):
        J = skeleton.n_joints
        self.n_bones = J - 1
        self.G = np.kron(skeleton.paths(), np.eye(3))            # (3J, 3(J-1)): joints relative to the root
        self.E = np.kron(np.ones((J, 1)), np.eye(3))             # (3J, 3): the root, repeated
        self.E31 = np.kron(np.eye(self.n_bones), np.ones((3, 1)))  # (3(J-1), J-1): a bone's coordinates

    def __call__(self, projections, keypoints, confidences, lengths, n_steps: int = 3, squared: bool = False) -> np.ndarray:
        """Joints (J, 3) from projections (C, 3, 4), keypoints (C, J, 2) px, confidences (C, J),
        lengths (J-1,)."""
        P, x, w, L = projections, keypoints, confidences, lengths
        rows = x[..., None] * P[:, None, 2:3, :] - P[:, None, :2, :]        # (C, J, 2, 4), Eq. (4)
        N = np.einsum("cj,cjrk,cjrl->jkl", w, rows, rows)                   # (J, 4, 4) normal blocks
        H, g = N[:, :3, :3], N[:, :3, 3]
        Xhat = -np.linalg.solve(H, g[..., None]).ravel()                    # per-joint least squares
        J = H.shape[0]
        D = np.zeros((3 * J, 3 * J))
        for i in range(J):
            D[3 * i:3 * i + 3, 3 * i:3 * i + 3] = H[i]
        DE = D @ self.E
        root = np.linalg.inv(self.E.T @ DE)                                  # (sum H_i)^-1
        Pm = D - DE @ root @ DE.T                                            # root eliminated, Eq. (7)
        A = 2.0 * self.G.T @ Pm @ self.G                                     # Eq. (8)
        beta = 2.0 * self.G.T @ Pm @ Xhat
        T = np.linalg.inv(A)
        b = T @ beta
        nb = self.n_bones
        for i in range(n_steps):
            s = np.linalg.norm(b.reshape(nb, 3), axis=1)
            if squared:
                target2 = (s**2 * (n_steps - i - 1) + L**2) / (n_steps - i)
            else:
                target2 = ((s * (n_steps - i - 1) + L) / (n_steps - i)) ** 2
            Db = b[:, None] * self.E31                                       # b_j in bone j's column
            lam = np.linalg.solve(Db.T @ T @ Db, (s**2 - target2) / 4.0)     # Eq. (14)
            T = T - 2.0 * (T * np.repeat(lam, 3)) @ T                        # Eq. (15)
            b = T @ beta
        x0 = root @ DE.T @ (Xhat - self.G @ b)
        return (self.E @ x0 + self.G @ b).reshape(J, 3)


#: (label, method, options, kind, target) in table order. kind: "batched" (all frames in one call),
#: "one" (one single-frame call per frame), "frame" (a :class:`~st_opt.FrameSolver`, built before the
#: timing, called once per frame), "kernel" (the method's compiled kernel alone on one frame: no Problem, no
#: checks, no diagnostics, no Result; the floor under the other one-frame rows), "slow" (a few frames in one
#: call). A target is a bound on time / dense time, as in issue 15's table.
PATHS = (
    ("st (3 steps), batched", "st", {"n_steps": 3}, "batched", 1 / 40),
    ("st (3 steps), one frame", "st", {"n_steps": 3}, "one", 0.1),
    ("st (3 steps), FrameSolver", "st", {"n_steps": 3}, "frame", 0.1),
    ("st (3 steps), kernel alone", "st", {"n_steps": 3}, "kernel", None),
    ("dlt, batched", "dlt", {}, "batched", None),
    ("dlt, one frame", "dlt", {}, "one", 0.05),
    ("dlt, FrameSolver", "dlt", {}, "frame", 0.05),
    ("dlt, kernel alone", "dlt", {}, "kernel", None),
    ("newton, batched", "newton", {}, "batched", None),
    ("newton, one frame", "newton", {}, "one", None),
    ("ipopt, per frame", "ipopt", {}, "slow", 3.0),
    ("ipopt, one NLP per frame", "ipopt", {"frames_per_nlp": 1}, "slow", None),
    ("st (9 steps), batched", "st", {"n_steps": 9}, "batched", None),
)


def _positive(name, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ProblemError(f"{name}: expected a positive integer, got {value!r}")


def _per_call(fn, calls):
    t = time.perf_counter()
    for i in range(calls):
        fn(i)
    return (time.perf_counter() - t) / calls


def speed_rows(frames: int = 4000, one_frame_calls: int = 200, dense_frames: int = 200, slow_frames: int = 32,
               repeats: int = 5, cameras: int = 4, layout: str = "round", sigma: float = 4.0, seed: int = 0,
               threads: int | None = None, paths=PATHS, progress=None) -> list[dict]:
    """Time the dense baseline and every path of ``paths`` in one run (see the module notes).

    Returns
    -------
    list of dict
        One row per path, the baseline first: ``label``, ``frames`` (per call), ``calls``,
        ``us_per_frame`` (median over repeats), ``ratio`` (median over repeats of time / dense
        time, each from the same repeat), ``target`` (the bound on ``ratio``, or None),
        ``problem_us`` (one-frame rows: the ``Problem(...)`` part of each call).
    """
    for name, value in (("frames", frames), ("one_frame_calls", one_frame_calls), ("dense_frames", dense_frames),
                        ("slow_frames", slow_frames), ("repeats", repeats)):
        _positive(name, value)
    from threadpoolctl import threadpool_limits
    scene = synthetic.scene(cameras, layout, sigma, frames, seed=seed)
    skel, P, x, L = scene.skeleton, scene.projections, scene.keypoints, scene.bone_lengths
    w = np.ones(x.shape[:-1])
    available = set(available_solvers())
    paths = [p for p in paths if p[1] in available]
    dense = DenseST(skel)
    n_dense, n_one, n_slow = min(dense_frames, frames), min(one_frame_calls, frames), min(slow_frames, frames)

    def batched(method, options, n):
        return lambda: solve(Problem(skel, P, x[:n], w[:n], L[:n]), method, threads=threads, **options)

    def one_frame(method, options):
        return lambda i: solve(Problem(skel, P, x[i], w[i], L[i]), method, threads=threads, **options)

    def frame_solver(method, options):
        # the scene's frames are of different people: a solver per frame, with its lengths, built beforehand
        fixed = [FrameSolver(skel, P, L[i], method, **options) for i in range(n_one)]
        return lambda i: fixed[i](x[i], w[i])

    def kernel_alone(method, options):
        return _kernel_call(P, x[:n_one], w[:n_one], L[:n_one], skel, method, options)

    single = {"one": one_frame, "frame": frame_solver, "kernel": kernel_alone}

    def run_dense(i):
        dense(P, x[i], w[i], L[i], 3)

    times = {"dense": [], "problem": []}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        calls = {}
        for label, method, options, kind, _ in paths:                  # warm-up, not counted
            calls[label] = (single[kind](method, options) if kind in single
                            else batched(method, options, n_slow if kind == "slow" else 2))
            (calls[label](0) if kind in single else calls[label]())
            times[label] = []
        for _ in range(repeats):
            with threadpool_limits(1, user_api="blas"):
                times["dense"].append(_per_call(run_dense, n_dense))
            times["problem"].append(_per_call(lambda i: Problem(skel, P, x[i], w[i], L[i]), n_one))
            for label, method, options, kind, _ in paths:
                if kind in single:
                    times[label].append(_per_call(calls[label], n_one))
                else:
                    n = frames if kind == "batched" else n_slow
                    call = batched(method, options, n)
                    times[label].append(_per_call(lambda i: call(), 1) / n)
                if progress is not None:
                    progress(label, 1e6 * times[label][-1])
    med = statistics.median
    rows = [{"label": "dense per-frame ST, 3 steps (numpy, 48x48 inverses)", "frames": 1, "calls": n_dense,
             "us_per_frame": 1e6 * med(times["dense"]), "ratio": 1.0, "target": None, "problem_us": None}]
    for label, method, options, kind, target in paths:
        n = frames if kind == "batched" else n_slow if kind == "slow" else 1
        rows.append({"label": label, "frames": n, "calls": n_one if kind in single else 1,
                     "us_per_frame": 1e6 * med(times[label]),
                     "ratio": med([t / d for t, d in zip(times[label], times["dense"])]), "target": target,
                     "problem_us": 1e6 * med(times["problem"]) if kind == "one" else None})
    return rows


def _kernel_call(P, x, w, L, skeleton, method, options):
    """A call ``fn(i)`` of ``method``'s compiled kernel alone on frame i, with its lengths (frame-major copies
    made before the timing, read-only as a Problem's arrays are, so that the kernel has their compiled type)."""
    from .. import _kernels
    from ..formulations.reduced import ReducedQuadratic

    def frames(a):
        out = [np.ascontiguousarray(a[i:i + 1], dtype=float) for i in range(len(a))]
        for v in out:
            v.flags.writeable = False
        return out
    Pf, xs, ws, Ls = frames(P[None])[0], frames(x), frames(w), frames(L)
    if method == "dlt":
        return lambda i: _kernels.dlt(Pf, xs[i], ws[i], True)
    n = int(options["n_steps"])
    plan = _kernels.sca_plan(skeleton.parent_tuple, n).arguments
    weight = float(ReducedQuadratic.PRIOR_WEIGHT)
    return lambda i: _kernels.structural_triangulation_checked(Pf, xs[i], ws[i], Ls[i], True, weight, n, False, 0.05,
                                                               *plan)


def four_ratios(rows) -> list[str]:
    """Issue 15's four ratios, as lines of text, from :func:`speed_rows` (and the one-frame ratios of
    :class:`~st_opt.FrameSolver`)."""
    by = {r["label"]: r for r in rows}
    out = []
    for label, what in (("st (3 steps), batched", "faster than dense (target >= 40x)"),
                        ("st (3 steps), one frame", "of the dense time (target <= 0.1x)"),
                        ("st (3 steps), FrameSolver", "of the dense time (target <= 0.1x)"),
                        ("dlt, one frame", "of the dense time (target <= 0.05x)"),
                        ("dlt, FrameSolver", "of the dense time (target <= 0.05x)"),
                        ("ipopt, per frame", "of the dense time (target <= 3x)")):
        r = by.get(label)
        if r is None:
            continue
        value = f"{1 / r['ratio']:.1f}x" if "faster" in what else f"{r['ratio']:.3g}x"
        out.append(f"{label}: {value} {what}")
    return out


def format_speed(rows) -> str:
    """The table of :func:`speed_rows` as plain text."""
    head = ["path", "frames", "us/frame", "x dense", "target", "of which Problem()"]
    body = []
    for r in rows:
        target = "" if r["target"] is None else f"<= {r['target']:.3g}"
        met = "" if r["target"] is None else (" (met)" if r["ratio"] <= r["target"] else " (missed)")
        body.append([r["label"], str(r["frames"]), f"{r['us_per_frame']:.4g}", f"{r['ratio']:.3g}", target + met,
                     "" if r["problem_us"] is None else f"{r['problem_us']:.3g} us"])
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    fmt = lambda cells: "  ".join(c.ljust(w) if i in (0, 4, 5) else c.rjust(w) for i, (c, w) in
                                  enumerate(zip(cells, widths)))
    return "\n".join([fmt(head)] + [fmt(b) for b in body])


# -- skeletons of many joints, for the cost against the number of joints ------------------------
def _chains(parents: list, start: int, anchor: int, lengths) -> int:
    """Append chains of the given lengths, each hanging from ``anchor``; returns the next index."""
    j = start
    for n in lengths:
        prev = anchor
        for _ in range(n):
            parents.append(prev)
            prev = j
            j += 1
    return j


def wholebody_skeleton(face: bool = True) -> Skeleton:
    """A COCO-WholeBody-like tree: 17 body keypoints, 6 foot, 2 x 21 hand (a wrist point and
    four per finger) and, with ``face``, 68 face landmarks in chains from the nose: 133 joints
    (65 without the face). Rooted at the left hip; for timing only (no names beyond indices)."""
    body = [5, 0, 0, 1, 2, 11, 12, 5, 6, 7, 8, -1, 11, 11, 12, 13, 14]     # COCO-17, root: left hip
    parents = list(body)
    j = len(parents)
    j = _chains(parents, j, 15, (1, 1, 1))                  # left foot: big toe, small toe, heel
    j = _chains(parents, j, 16, (1, 1, 1))
    if face:
        j = _chains(parents, j, 0, (17, 5, 5, 4, 5, 6, 6, 12, 8))     # jaw, brows, nose, eyes, lips
    for wrist in (9, 10):
        hand = j
        j = _chains(parents, j, wrist, (1,))
        j = _chains(parents, j, hand, (4, 4, 4, 4, 4))
    return Skeleton(parents, name=f"wholebody-{len(parents)}")


def chain_skeleton(n_joints: int) -> Skeleton:
    """A single chain of ``n_joints`` joints (the deepest tree of that size)."""
    return Skeleton([-1] + list(range(n_joints - 1)), name=f"chain-{n_joints}")


def tree_scene(skeleton: Skeleton, n_frames: int, cameras: int = 4, sigma: float = 4.0, seed: int = 0,
               bone_mm=(20.0, 80.0)):
    """Random poses of any tree (bones of uniform random direction and length in ``bone_mm``, scaled
    so that the pose spans at most 1 m), seen by a camera ring with ``sigma`` px noise.

    Returns ``(projections (C, 3, 4), keypoints (F, C, J, 2), bone_lengths (F, J-1))``."""
    rng = np.random.default_rng(seed)
    nb = skeleton.n_bones
    d = rng.standard_normal((n_frames, nb, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    lengths = rng.uniform(*bone_mm, size=(n_frames, nb))
    X = skeleton.joints_from_bones(np.zeros((n_frames, 3)), d * lengths[..., None])
    X -= X.mean(axis=1, keepdims=True)
    span = np.max(np.linalg.norm(X, axis=-1), axis=1)[:, None, None]
    X *= np.minimum(1.0, 500.0 / span)
    P = synthetic.camera_ring(cameras, "round")
    x = synthetic.add_noise(synthetic.project(P, X), sigma, rng)
    return P, x, skeleton.bone_lengths(X)


#: The methods of the cost-against-joints measurement, without st's fallback: random trees make
#: frames where SCA diverges, and those would time newton instead.
SCALING_METHODS = (("st (3 steps)", "st", {"n_steps": 3, "fallback": "none"}),
                   ("st (1 step)", "st", {"n_steps": 1, "fallback": "none"}), ("dlt", "dlt", {}))


def scaling_rows(skeletons, frame_counts=(1000,), methods=SCALING_METHODS, dense_frames: int = 20, repeats: int = 3,
                 threads: int | None = None, seed: int = 0, progress=None) -> list[dict]:
    """Microseconds per frame of whole ``solve()`` calls for each skeleton and frame count, and of the
    dense baseline (first ``dense_frames`` frames, BLAS on one thread); medians over ``repeats``.
    The h36m skeleton gets the bundled real poses (:func:`st_opt.synthetic.scene`), others
    :func:`tree_scene`'s random ones.

    Returns rows with ``skeleton``, ``joints``, ``frames``, ``method``, ``us_per_frame``."""
    from threadpoolctl import threadpool_limits
    rows = []
    for skel in skeletons:
        F = max(frame_counts)
        P, x, L = _scene_of(skel, F, seed)
        w = np.ones(x.shape[:-1])
        dense = DenseST(skel)
        nd = min(dense_frames, F)
        with threadpool_limits(1, user_api="blas"):
            dense(P, x[0], w[0], L[0])
            t = statistics.median(_per_call(lambda i: dense(P, x[i], w[i], L[i]), nd) for _ in range(repeats))
        rows.append({"skeleton": skel.name, "joints": skel.n_joints, "frames": nd, "method": "dense ST (3 steps)",
                     "us_per_frame": 1e6 * t})
        if progress is not None:
            progress(rows[-1])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for label, method, options in methods:
                solve(Problem(skel, P, x[:2], w[:2], L[:2]), method, threads=threads, **options)      # warm-up
                for n in frame_counts:
                    call = lambda: solve(Problem(skel, P, x[:n], w[:n], L[:n]), method, threads=threads, **options)
                    t = statistics.median(_per_call(lambda i: call(), 1) for _ in range(repeats)) / n
                    rows.append({"skeleton": skel.name, "joints": skel.n_joints, "frames": n, "method": label,
                                 "us_per_frame": 1e6 * t})
                    if progress is not None:
                        progress(rows[-1])
    return rows


def _scene_of(skeleton, n_frames, seed):
    if skeleton == synthetic.skeletons.get("h36m"):
        scene = synthetic.scene(4, "round", 4.0, n_frames, seed=seed)
        return scene.projections, scene.keypoints, scene.bone_lengths
    return tree_scene(skeleton, n_frames, seed=seed)


def kernel_scaling_rows(skeletons, frames: int = 1000, repeats: int = 3, seed: int = 0) -> list[dict]:
    """Microseconds per frame of the compiled kernels alone (one thread, no Problem, no diagnostics):
    ST with 1 and 3 SCA steps from the data to the joints, and DLT; medians over ``repeats``.

    Returns rows with ``skeleton``, ``joints``, ``frames``, ``method``, ``us_per_frame``."""
    from .. import _kernels
    rows = []
    for skel in skeletons:
        P, x, L = _scene_of(skel, frames, seed)
        P3 = np.ascontiguousarray(P[None])
        w = np.ones(x.shape[:-1])
        parents = skel.parent_tuple
        calls = [("st kernel (1 step)", lambda: _kernels.st_frames(P3, x, w, L, parents, 1, False, 1e-6)),
                 ("st kernel (3 steps)", lambda: _kernels.st_frames(P3, x, w, L, parents, 3, False, 1e-6)),
                 ("dlt kernel", lambda: _kernels.dlt(P3, x, w, True))]
        for label, call in calls:
            call()
            t = statistics.median(_per_call(lambda i: call(), 1) for _ in range(repeats)) / frames
            rows.append({"skeleton": skel.name, "joints": skel.n_joints, "frames": frames, "method": label,
                         "us_per_frame": 1e6 * t})
    return rows
