r"""Diagnostics computed from a problem and a solution, the same way for every solver.

For the bone-length problem in reduced form (Eq. 8-9) the KKT conditions are

.. math::

    \nabla f(b) + 2 B(b) \lambda = 0, \qquad \|b_j\|^2 = L_j^2,

where :math:`\nabla f(b) = A b - \beta` and :math:`B(b)\lambda` stacks
:math:`\lambda_j b_j`. Because each multiplier acts on one bone only, the
least-squares multipliers are closed-form:
:math:`\lambda_j = -\, b_j^T \nabla_j f / (2 \|b_j\|^2)`.
"""

from __future__ import annotations

import numpy as np

from .formulations.constraints import BoneLengths
from .result import KKT

__all__ = ["objective_floor", "objective_value", "reprojection_error", "kkt", "least_squares_multipliers"]


def objective_floor(problem, joints: np.ndarray | None = None) -> np.ndarray:
    """Per frame, the value of Eq. (4) for an error of 1e-3 pixel in every observation, at ``joints``
    (default: the per-joint least-squares points; frames of NaN joints fall back to those): the
    absolute floor of relative objective tolerances, since noise-free data have an optimum near 0."""
    from .formulations.objectives import _homogeneous_projections
    X = problem.reduced.joint_minimisers
    if joints is not None:
        finite = np.all(np.isfinite(joints), axis=(1, 2))
        X = np.where(finite[:, None, None], joints, X)
    depth = _homogeneous_projections(problem.projections, X)[..., 2]
    return 1e-6 * np.einsum("fcj,fcj->f", problem.confidences, depth * depth)


def objective_value(problem, joints: np.ndarray) -> np.ndarray:
    """The algebraic objective of Eq. (4) per frame, shape (F,).

    Joints that are NaN (not determined, see ``Result.joint_status``) contribute
    nothing; a frame with no finite joint gives NaN.
    """
    return objective_and_reprojection(problem, joints)[0]


def reprojection_error(problem, joints: np.ndarray) -> np.ndarray:
    """Mean pixel distance over observed keypoints (confidence > 0) of finite joints, per frame, shape (F,)."""
    return objective_and_reprojection(problem, joints)[1]


def objective_and_reprojection(problem, joints: np.ndarray):
    """Both of the above from one projection of the joints: ``(objective, reprojection_error)``
    (compiled, frame by frame: :func:`st_opt._kernels.objective_and_reprojection`)."""
    from . import _kernels
    fm = _kernels.frame_major
    return _kernels.objective_and_reprojection(fm(problem.projections), fm(problem.keypoints),
                                               fm(problem.confidences), np.ascontiguousarray(joints, dtype=float))


def least_squares_multipliers(b: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """Multipliers minimising ``||grad + 2 B(b) lambda||``, shape (F, J-1)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return -np.einsum("fja,fja->fj", b, grad) / (2.0 * np.einsum("fja,fja->fj", b, b))


def kkt(problem, joints: np.ndarray, multipliers: np.ndarray | None = None, shared=None) -> KKT:
    """KKT residuals of a solution of a problem with bone-length equalities.

    Parameters
    ----------
    problem : Problem
    joints : ndarray, shape (F, J, 3)
    multipliers : ndarray, shape (F, J-1), optional
        The solver's multipliers of :math:`\\|b_j\\|^2 - L_j^2`; when None they are
        estimated by least squares.

    Returns
    -------
    KKT
        ``feasibility`` now; ``stationarity``, ``min_eig`` (the smallest eigenvalue of
        :math:`A + 2\\Lambda`) and the least-squares multipliers on first access.
    """
    if any(type(c) is not BoneLengths for c in problem.constraints):
        return general_kkt(problem, joints, multipliers, shared)
    constraint = problem.bone_length_constraint
    if constraint is None:
        feas = np.zeros(problem.n_frames)
        return KKT(feas, {"stationarity": lambda: _unconstrained_stationarity(problem, joints)}, "none")
    from . import _kernels
    tree = _kernels.tree(problem.skeleton)
    X = np.ascontiguousarray(joints, dtype=float)
    feas = _kernels.bone_length_violation(X, _kernels.frame_major(constraint.lengths), tree.child, tree.parent)
    state = {}

    def residuals():
        # Compiled, frame by frame: the reduced gradient through the tree, least-squares multipliers,
        # the stationarity of the bones and of the root (d f / d root = 2 sum_i H_i (X_i - X_hat_i)).
        if "stat" not in state:
            red = problem.reduced
            given = multipliers is not None
            lam_in = np.ascontiguousarray(multipliers, dtype=float) if given else np.zeros((len(X), tree.child.size))
            state["stat"], state["lam"] = _kernels.bone_kkt(
                red.H, red.root_hessian_inv, red.joint_minimisers, red.b0, X, lam_in, given, tree.child,
                tree.parent, tree.order, tree.up, tree.joint_bone)
        return state["stat"], state["lam"]

    def lam():
        return multipliers if multipliers is not None else residuals()[1]

    def stationarity():
        return residuals()[0]

    compute = {"stationarity": stationarity, "multipliers": lam,
               "min_eig": lambda: min_eigenvalue(problem.reduced.A, lam())}
    return KKT(feas, compute, "solver" if multipliers is not None else "least_squares")


def general_kkt(problem, joints: np.ndarray, multipliers: np.ndarray | None = None, shared=None) -> KKT:
    r"""KKT residuals in joint coordinates, for any combination of constraints.

    With :math:`c(X)` all hard constraints stacked (``Constraint.residual`` forms, bounds
    :math:`\ell \le c \le u`), stationarity is :math:`\|\nabla f + J_c^T \mu\|_\infty` relative to
    :math:`\|\nabla f\|_\infty` (same floor as for bone lengths), with :math:`\nabla f` the gradient of
    Eq. (4) plus soft terms. Least-squares multipliers use the equalities and the inequalities
    within 1e-6 (relative) of a bound. ``feasibility`` is the bone-length violation when lengths
    are fixed, else the largest violation of the equalities (mm); every constraint's own
    violation (mm or degrees) is in ``violations``. ``min_eig`` is not defined here (NaN).
    With shared variables (``SharedLengths``) and their values ``shared``, stationarity in them,
    :math:`\sum_f J_s^T \mu_f = 0` relative to the largest frame's term, is included in every frame.
    """
    F, J = joints.shape[:2]
    hard = [c for c in problem.constraints if not c.soft]
    names = _constraint_names(hard)
    violations = {name: c.violation(joints, shared) for name, c in zip(names, hard)}
    if problem.bone_length_constraint is not None:
        feas = problem.bone_length_constraint.violation(joints, shared)
    else:
        eq = [violations[name] for name, c in zip(names, hard) if c.equality]
        feas = np.max(eq, axis=0) if eq else np.zeros(F)
    state = {}

    def pieces():
        if not state:
            red = problem.reduced
            grad = 2.0 * np.matmul(red.H, (joints - red.joint_minimisers)[..., None])[..., 0]
            for c in problem.constraints:
                if c.soft:
                    grad = grad + c.gradient(joints)
            rows, active = [], []
            for c in hard:
                r = c.residual(joints, shared)
                lo, hi = c.bounds()
                tol = 1e-6 * np.maximum(np.abs(lo), np.abs(hi)).clip(min=1.0)
                rows.append(c.jacobian(joints, shared).reshape(F, -1, 3 * J))
                active.append(np.ones_like(r, dtype=bool) if c.equality else (r <= lo + tol) | (r >= hi - tol))
            state["grad"] = grad.reshape(F, 3 * J)
            state["jac"] = np.concatenate(rows, axis=1) if rows else np.zeros((F, 0, 3 * J))
            state["active"] = np.concatenate(active, axis=1) if active else np.zeros((F, 0), dtype=bool)
        return state["grad"], state["jac"], state["active"]

    def lam():
        if multipliers is not None:
            return multipliers
        if "lam" not in state:
            g, Jc, act = pieces()
            norms = np.linalg.norm(Jc, axis=-1)                  # rows are scaled to unit norm first:
            norms = np.where(act & (norms > 0), norms, 1.0)       # constraints differ by many decades
            Ja = Jc * (act / norms)[..., None]
            G = np.matmul(Ja, Ja.transpose(0, 2, 1))
            m = G.shape[1]
            G[:, np.arange(m), np.arange(m)] += np.where(act, 1e-14, 1.0)
            state["lam"] = -np.linalg.solve(G, np.matmul(Ja, g[..., None]))[..., 0] * act / norms
        return state["lam"]

    def stationarity():
        g, Jc, _ = pieces()
        r = g + np.matmul(Jc.transpose(0, 2, 1), lam()[..., None])[..., 0]
        floor = 1e-6 * np.max(np.abs(problem.reduced.beta), axis=(1, 2))
        scale = np.maximum(np.max(np.abs(g), axis=1), np.maximum(floor, np.finfo(float).tiny))
        stat = np.max(np.abs(r), axis=1) / scale
        # Shared variables (SharedLengths): the objective does not depend on them, so the frames'
        # multiplier terms must cancel: sum_f J_s^T mu_f = 0, relative to the largest frame's term.
        if shared is not None and any(c.shared_size() for c in hard):
            blocks = [c.shared_jacobian(joints, shared) for c in hard]
            Js = np.concatenate(blocks, axis=1)                                  # (F, m, s)
            per_frame = np.einsum("fms,fm->fs", Js, lam())
            total = np.max(np.abs(per_frame.sum(axis=0)))
            stat = np.maximum(stat, total / max(np.max(np.abs(per_frame)), np.finfo(float).tiny))
        return stat

    out = KKT(feas, {"stationarity": stationarity, "multipliers": lam},
              "solver" if multipliers is not None else "least_squares")
    out.violations = violations
    return out


def _constraint_names(constraints) -> list[str]:
    """Names of constraints that depend on their structure only (the same for every block of
    frames), numbered when a structure repeats."""
    names = []
    for c in constraints:
        name = repr(c)
        if name in names:
            name = f"{name} #{sum(n.startswith(name) for n in names) + 1}"
        names.append(name)
    return names


def _unconstrained_stationarity(problem, joints):
    red = problem.reduced
    grad = red.gradient(problem.skeleton.bone_vectors(joints))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.max(np.abs(grad), axis=(1, 2)) / np.max(np.abs(red.beta), axis=(1, 2))


def min_eigenvalue(A: np.ndarray, multipliers: np.ndarray) -> np.ndarray:
    """Smallest eigenvalue of ``A + 2 Lambda`` per frame (NaN where the multipliers are not finite)."""
    F, n, _ = A.shape
    out = np.full(F, np.nan)
    ok = np.all(np.isfinite(multipliers), axis=1)
    if ok.any():
        M = A[ok].copy()
        diag = np.repeat(2.0 * multipliers[ok], 3, axis=1)
        M[:, np.arange(n), np.arange(n)] += diag
        out[ok] = np.linalg.eigvalsh(M)[:, 0]
    return out


class Comparison(list):
    """The rows of :func:`compare`: a list of dicts, one per method, that prints as a table.

    Per-frame quantities are arrays of shape (F,) for a batched problem and scalars for a
    single frame. The table summarises batched values (medians, maxima, shares).
    """

    reference: str = ""

    def table(self) -> str:
        cols = ["method", "status", "objective", "gap", "distance", "feasibility", "stationarity",
                "lower_bound", "certified", "ms/frame"]
        lines = []
        for row in self:
            F = np.size(row["objective"])
            med = lambda v: float(np.nanmedian(v)) if np.size(v) and not np.all(np.isnan(v)) else float("nan")
            mx = lambda v: float(np.nanmax(v)) if np.size(v) and not np.all(np.isnan(v)) else float("nan")
            counts = {}
            for s in np.atleast_1d(row["status"]):
                counts[str(s)] = counts.get(str(s), 0) + 1
            lines.append([
                row["method"], ",".join(f"{k}:{v}" for k, v in sorted(counts.items())),
                f"{med(row['objective']):.6g}", f"{med(row['gap']):+.2e}", f"{mx(row['distance']):.3g}",
                f"{mx(row['feasibility']):.2e}", f"{med(row['stationarity']):.1e}",
                f"{med(row['lower_bound']):.6g}", f"{np.mean(row['certified']):.0%}",
                f"{1e3 * row['time'] / max(F, 1):.3g}"])
        widths = [max(len(c), *(len(l[i]) for l in lines)) for i, c in enumerate(cols)]
        head = "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(cols, widths)))
        body = ["  ".join(v.ljust(w) if i < 2 else v.rjust(w) for i, (v, w) in enumerate(zip(l, widths)))
                for l in lines]
        note = (f"reference: {self.reference}; gap = (f - f_ref)/|f_ref| (median), distance = max joint distance "
                f"to the reference (max over frames), feasibility = max | |b_j| - L_j | (max), stationarity "
                f"relative (median)")
        return "\n".join([head] + body + [note])

    def __str__(self) -> str:
        return self.table()

    def per_frame_rows(self) -> list[dict]:
        """Long format: one dict per (method, frame), for CSV files."""
        out = []
        keys = ("objective", "gap", "distance", "feasibility", "stationarity", "lower_bound", "certified",
                "reprojection_error", "status")
        for row in self:
            F = np.size(row["objective"])
            for f in range(F):
                item = {"method": row["method"], "frame": f}
                for k in keys:
                    v = np.atleast_1d(row[k])[f]
                    item[k] = str(v) if k == "status" else (bool(v) if k == "certified" else float(v))
                out.append(item)
        return out


def compare(problem, methods=("dlt", "ls", "st", "newton", "ipopt"), reference: str = "ipopt",
            threads: int | None = None) -> Comparison:
    """Solve one problem with several methods and measure each against a reference.

    Parameters
    ----------
    problem : Problem
    methods : sequence
        Method names, or ``(label, method, options)`` tuples to run a method with options
        (e.g. ``("st9", "st", {"n_steps": 9})``).
    reference : str
        The label (or method name) whose solution the others are measured against; it is
        solved too if it is not among ``methods``.

    Returns
    -------
    Comparison
        One row per method with ``method``, ``objective``, ``gap`` = (f - f_ref) / |f_ref|,
        ``distance`` (max joint distance to the reference, in length units), ``feasibility``,
        ``stationarity``, ``lower_bound``, ``certified``, ``time`` (seconds, whole call),
        ``status``, ``reprojection_error``, ``result`` (the full :class:`~st_opt.Result`).
    """
    from .solvers import solve
    specs = []
    for m in methods:
        if isinstance(m, str):
            specs.append((m, m, {}))
        elif isinstance(m, (tuple, list)) and len(m) == 3 and isinstance(m[2], dict):
            specs.append((str(m[0]), str(m[1]), dict(m[2])))
        else:
            from .exceptions import ProblemError
            raise ProblemError(f"methods: expected method names or (label, method, options) tuples, got {m!r}")
    results = {label: solve(problem, method, threads=threads, **opts) for label, method, opts in specs}
    if reference not in results:
        results[reference] = solve(problem, reference, threads=threads)
    ref = results[reference]
    out = Comparison()
    out.reference = reference
    for label, _, _ in specs:
        res = results[label]
        with np.errstate(invalid="ignore", divide="ignore"):
            gap = (np.asarray(res.objective) - np.asarray(ref.objective)) / np.abs(ref.objective)
            dist = np.nanmax(np.linalg.norm(np.asarray(res.joints) - np.asarray(ref.joints), axis=-1), axis=-1)
        out.append({"method": label, "objective": res.objective, "gap": gap, "distance": dist,
                    "feasibility": res.kkt.feasibility, "stationarity": res.kkt.stationarity,
                    "lower_bound": res.lower_bound, "certified": res.certified, "time": res.solve_time,
                    "status": res.status, "reprojection_error": res.reprojection_error, "result": res})
    return out
