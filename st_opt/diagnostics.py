r"""Diagnostics computed from a problem and a solution, the same way for every solver.

These are pure functions of ``(problem, joints, multipliers)``: they never call a
solver. For the bone-length problem with the algebraic objective, in reduced form
(Eq. 8-9), the KKT conditions are

.. math::

    \nabla f(b) + 2 B(b) \lambda = 0, \qquad \|b_j\|^2 = L_j^2,

where :math:`\nabla f(b) = A b - \beta` and :math:`B(b)\lambda` stacks
:math:`\lambda_j b_j`. Because each multiplier acts on one bone only, the
least-squares multipliers are closed-form:
:math:`\lambda_j = -\, b_j^T \nabla_j f / (2 \|b_j\|^2)`.

Any other problem (other constraints, objectives, soft terms) is measured in joint
coordinates from the derived gradients and Jacobians of its terms
(:func:`general_kkt`).

Two measures are unit-free and serve the safety net of :func:`st_opt.solve` (a frame
whose measures exceed its solver's declared ``kkt_tolerance`` is never reported solved):

* ``stationarity``: :math:`\|\nabla f + J_c^T \mu\|_\infty` relative to the larger of
  :math:`\|\nabla f\|_\infty` and the objective's own gradient scale (:func:`gradient_scale`), so
  that it means the same with active constraints, in free directions and on noise-free data;
* ``relative_feasibility``: the largest first-order distance to a violated constraint,
  :math:`\max_i \mathrm{excess}_i / \|\nabla c_i\|_2`, in units of the frame's length scale
  (the median bone length).
"""

from __future__ import annotations

import numpy as np

from .formulations.constraints import BoneLengths
from .formulations.objectives import Algebraic
from .result import KKT

__all__ = ["objective_floor", "objective_value", "reprojection_error", "objective_and_reprojection", "kkt",
           "measured_on_the_tree", "tree_kkt", "general_kkt", "least_squares_multipliers", "bone_length_multipliers",
           "behind_cameras", "length_scale", "gradient_scale", "min_eigenvalue", "optimality_gap"]


def _located(joints: np.ndarray):
    """Joints with NaN replaced by 0, and the (F, J) mask of the finite ones."""
    finite = np.all(np.isfinite(joints), axis=-1)
    return np.where(finite[..., None], joints, 0.0), finite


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


def optimality_gap(problem, objective: np.ndarray, lower_bound: np.ndarray, joints: np.ndarray | None = None):
    r"""Per frame, the proven relative gap :math:`(f - f_{lb}) / \max(|f|, f_0)` between a feasible
    point's objective f and a lower bound on the global optimum (f_0 from :func:`objective_floor`): the
    global optimum lies in :math:`[f_{lb}, f]`, so no feasible point can improve f by more than this
    fraction. NaN where there is no bound or no objective. It is not clipped: a value slightly below 0
    means the bound met the objective to rounding."""
    objective = np.asarray(objective, dtype=float)
    lower_bound = np.asarray(lower_bound, dtype=float)
    out = np.full(objective.shape, np.nan)
    known = np.isfinite(objective) & np.isfinite(lower_bound)
    if known.any():
        scale = np.fmax(np.abs(objective), objective_floor(problem, joints))
        out[known] = (objective[known] - lower_bound[known]) / scale[known]
    return out


def objective_value(problem, joints: np.ndarray) -> np.ndarray:
    """The problem's objective per frame, shape (F,): Eq. (4) by default, plus its soft terms.

    For Eq. (4), joints that are NaN (not determined, see ``Result.joint_status``) contribute
    nothing and a frame with no finite joint gives NaN; other objective terms are NaN wherever a
    joint is.
    """
    return objective_and_reprojection(problem, joints)[0]


def reprojection_error(problem, joints: np.ndarray) -> np.ndarray:
    """Mean pixel error over the observed keypoints (confidence > 0) of finite joints, per frame, shape (F,)."""
    return objective_and_reprojection(problem, joints)[1]


def objective_and_reprojection(problem, joints: np.ndarray):
    """Both of the above from one projection of the joints: ``(objective, reprojection_error)``.

    Eq. (4) over the finite joints and the mean pixel error are computed frame by frame in compiled
    code (:func:`st_opt._kernels.objective_and_reprojection`); another objective, and soft terms,
    are evaluated by their terms."""
    from . import _kernels
    fm = _kernels.frame_major
    objective, reproj = _kernels.objective_and_reprojection(fm(problem.projections), fm(problem.keypoints),
                                                            fm(problem.confidences),
                                                            np.ascontiguousarray(joints, dtype=float))
    if not isinstance(problem.objective, Algebraic):
        objective = _finite_term_values(problem.objective, joints)
    for term in problem.soft_terms:
        objective = objective + _finite_term_values(term, joints)
    return objective, reproj


def _finite_term_values(term, joints):
    """A term's values, NaN in frames with a non-finite joint."""
    ok = np.all(np.isfinite(joints), axis=(1, 2))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        values = term.value(np.where(ok[:, None, None], joints, 0.0))
    return np.where(ok, values, np.nan)


def length_scale(problem, joints: np.ndarray | None = None) -> np.ndarray:
    """Per frame, the median given bone length, or (without fixed lengths) the median bone length of
    ``joints``; 1 where neither is finite and positive. Shape (F,), calibration units."""
    L = problem.bone_lengths
    if L is not None:                                   # validated: finite and positive
        return problem.length_scale
    if joints is None:
        return np.ones(problem.n_frames)
    with np.errstate(invalid="ignore"):
        L = problem.skeleton.bone_lengths(joints)
    finite = np.isfinite(L)
    if finite.all():
        from . import _kernels
        ell = _kernels.median_rows(np.ascontiguousarray(L, dtype=float))
    else:                                                # frames with no finite bone get the scale 1
        ell = np.nanmedian(np.where(finite.any(axis=1, keepdims=True), L, 1.0), axis=1)
    return np.where(np.isfinite(ell) & (ell > 0), ell, 1.0)


def bone_length_multipliers(b: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """The least-squares multipliers of the bone constraints alone, closed form: shape (F, J-1).

    Minimise :math:`\\|\\nabla f + 2 B(b) \\lambda\\|` over :math:`\\lambda`; each multiplier acts on one
    bone, so the normal equations are diagonal (the module notes).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        return -np.einsum("fja,fja->fj", b, grad) / (2.0 * np.einsum("fja,fja->fj", b, b))


def least_squares_multipliers(gradient: np.ndarray, jacobian: np.ndarray, active: np.ndarray,
                              sign: np.ndarray | None = None) -> np.ndarray:
    """Multipliers minimising :math:`\\|\\nabla f + J^T \\mu\\|_2` over the active rows.

    Parameters
    ----------
    gradient : ndarray (F, n)
    jacobian : ndarray (F, m, n)
    active : ndarray (F, m) of bool
        Rows that may carry a multiplier (equalities, inequalities at a bound); the others get 0.
    sign : ndarray (F, m), optional
        +1 where a multiplier must be >= 0 (an upper bound held), -1 where it must be <= 0 (a lower
        bound), 0 where it is free; multipliers of the wrong sign are set to 0.

    Returns
    -------
    ndarray (F, m)

    Notes
    -----
    Rows are scaled to unit norm first (constraints differ by many decades), and a tiny ridge
    keeps the normal equations solvable when rows are dependent.
    """
    F, m = active.shape
    if m == 0:
        return np.zeros((F, 0))
    norms = np.linalg.norm(jacobian, axis=-1)
    norms = np.where(active & (norms > 0), norms, 1.0)
    Ja = jacobian * (active / norms)[..., None]
    G = np.matmul(Ja, Ja.transpose(0, 2, 1))
    G[:, np.arange(m), np.arange(m)] += np.where(active, 1e-14, 1.0)
    mu = -np.linalg.solve(G, np.matmul(Ja, gradient[..., None]))[..., 0] * active / norms
    if sign is not None:
        mu = np.where(sign * mu < 0, 0.0, mu)
    return mu


def behind_cameras(problem, joints: np.ndarray) -> np.ndarray:
    """Per frame, camera and joint: the camera observes the joint (confidence > 0) but the joint lies
    behind it (negative depth). Shape (F, C, J) bool; False for non-finite joints.

    The depth is :math:`\\mathrm{sign}(\\det M_k)\\,(P_k \\tilde X)_3` with :math:`M_k` the left 3x3 block of
    :math:`P_k`, which does not depend on the (arbitrary) sign of the projection matrix.
    """
    from . import _kernels                  # compiled, frame by frame
    fm = _kernels.frame_major
    return _kernels.behind_cameras(fm(problem.projections), fm(problem.confidences),
                                   np.ascontiguousarray(joints, dtype=float))


def kkt(problem, joints: np.ndarray, multipliers: np.ndarray | None = None, shared=None) -> KKT:
    """KKT residuals of a solution.

    Parameters
    ----------
    problem : Problem
    joints : ndarray, shape (F, J, 3)
    multipliers : ndarray, shape (F, m), optional
        The solver's multipliers of the stacked constraint residuals; when None they are
        estimated by least squares.
    shared : ndarray, optional
        Values of the shared variables (``SharedLengths``).

    Returns
    -------
    KKT
        ``feasibility`` and ``relative_feasibility`` now; ``stationarity``, ``min_eig`` (bone-length
        problems: the smallest eigenvalue of :math:`A + 2\\Lambda`) and the multipliers on first access.
    """
    if not measured_on_the_tree(problem):
        return general_kkt(problem, joints, multipliers, shared)
    lengths = problem.bone_lengths
    return tree_kkt(problem.skeleton, joints, lengths, None if lengths is None else length_scale(problem),
                    lambda: problem, multipliers)


def measured_on_the_tree(problem) -> bool:
    """Whether :func:`kkt` measures ``problem`` through the tree (:func:`tree_kkt`): Eq. (4) alone, with
    the bone lengths as its only constraint, or none."""
    return (all(type(c) is BoneLengths for c in problem.constraints) and isinstance(problem.objective, Algebraic)
            and not problem.soft_terms)


def tree_kkt(skeleton, joints: np.ndarray, lengths: np.ndarray | None, scale: np.ndarray | None, problem,
             multipliers: np.ndarray | None = None, violation=None) -> KKT:
    """:func:`kkt` of a problem that :func:`measured_on_the_tree` holds for, from its arrays.

    Parameters
    ----------
    skeleton : Skeleton
    joints : ndarray, shape (F, J, 3)
    lengths : ndarray, shape (F, J-1) or (1, J-1), or None
        The problem's fixed bone lengths (calibration units), None without the constraint.
    scale : ndarray, shape (F,) or (1,), or None
        The problem's ``length_scale`` (None without lengths).
    problem : callable
        Returns the problem; called only for the measures computed on first access.
    multipliers : ndarray, shape (F, J-1), optional
    violation : tuple of two ndarrays (F,), optional
        The joints' ``bone_length_violation`` (:mod:`st_opt._kernels`), when it is already computed.
    """
    if lengths is None:
        zeros = np.zeros(len(joints))
        return KKT(zeros, {"stationarity": lambda: _unconstrained_stationarity(problem(), joints)}, "none",
                   relative_feasibility=zeros)
    # Compiled, frame by frame (st_opt._kernels): the violation and each frame's largest first-order
    # distance to the constraints |c| / |grad c|_2 = | |b|^2 - L^2 | / (2 sqrt(2) |b|) now; the
    # stationarity and least-squares multipliers on first access.
    from . import _kernels
    tree = _kernels.tree(skeleton)
    X = np.ascontiguousarray(joints, dtype=float)
    feas, distance = violation if violation is not None else _kernels.bone_length_violation(
        X, _kernels.frame_major(lengths), tree.child, tree.parent)
    rel = distance / scale
    state = {}

    def residuals():
        # The reduced gradient A (b - b0) through the tree, the multipliers' residual per bone, and the
        # root (a solver could return good bones at a wrong place): d f / d root = sum_i grad_i f = 0;
        # relative to max(||grad f||_inf, gradient_scale) = max(||grad f||_inf, ||beta||_inf).
        if "stat" not in state:
            red = problem().reduced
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
               "min_eig": lambda: min_eigenvalue(problem().reduced.A, lam())}
    return KKT(feas, compute, "solver" if multipliers is not None else "least_squares", relative_feasibility=rel)


def general_kkt(problem, joints: np.ndarray, multipliers: np.ndarray | None = None, shared=None) -> KKT:
    r"""KKT residuals in joint coordinates, for any objective and any combination of constraints.

    With :math:`c(X)` all constraints stacked (their residual forms, bounds :math:`\ell \le c \le u`),
    stationarity is :math:`\|\nabla f + J_c^T \mu\|_\infty` relative to the larger of
    :math:`\|\nabla f\|_\infty` and :func:`gradient_scale`, with :math:`\nabla f` the gradient of every
    objective term (soft terms included). Multipliers count only on the equalities and on the inequalities within 1e-6
    (relative) of a bound, with the sign that bound requires (a multiplier of the wrong sign, or on
    an inactive row, is dropped before measuring: that is dual infeasibility or a complementarity
    violation, and it shows as a residual). Without the solver's multipliers they are estimated by
    least squares (:func:`least_squares_multipliers`). ``feasibility`` is the bone-length violation
    when lengths are fixed, else the largest violation of the equalities (length units); every
    constraint's own violation (mm or degrees) is in ``violations``. ``min_eig`` is not defined here
    (NaN). With shared variables (``SharedLengths``) and their values ``shared``, stationarity in
    them, :math:`\sum_f J_s^T \mu_f = 0` relative to the largest frame's term, is included in every frame.
    """
    F, J = joints.shape[:2]
    hard = list(problem.constraints)
    names = _constraint_names(hard)
    with np.errstate(invalid="ignore", divide="ignore"):
        violations = {name: c.violation(joints, shared if c.shared_size() else None) for name, c in zip(names, hard)}
    if problem.bone_length_constraint is not None:
        feas = problem.bone_length_constraint.violation(joints)
    else:
        eq = [violations[name] for name, c in zip(names, hard) if c.equality]
        feas = np.max(eq, axis=0) if eq else np.zeros(F)
    state = {}

    ell = length_scale(problem, joints)

    def pieces():
        if not state:
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                grad = sum(t.gradient(joints) for t in problem.objective_terms)
                rows, active, sign, excess = [], [], [], []
                for c in hard:
                    sh = shared if c.shared_size() else None
                    r = c.residual(joints, sh)
                    lo, hi = c.bounds()
                    jac = c.jacobian(joints, sh).reshape(F, -1, 3 * J)
                    # a row is held at a bound within a first-order distance of 1e-6 length scales
                    tol = 1e-6 * np.linalg.norm(jac, axis=-1) * ell[:, None]
                    at_hi, at_lo = r >= hi - tol, r <= lo + tol
                    equal = np.broadcast_to(lo == hi, r.shape)
                    rows.append(jac)
                    active.append(equal | at_hi | at_lo)
                    sign.append(np.where(equal | (at_hi & at_lo), 0.0, np.where(at_hi, 1.0, -1.0)))
                    excess.append(np.maximum(np.maximum(lo - r, r - hi), 0.0))
            state["grad"] = grad.reshape(F, 3 * J)
            state["jac"] = np.concatenate(rows, axis=1) if rows else np.zeros((F, 0, 3 * J))
            state["active"] = np.concatenate(active, axis=1) if active else np.zeros((F, 0), dtype=bool)
            state["sign"] = np.concatenate(sign, axis=1) if sign else np.zeros((F, 0))
            state["excess"] = np.concatenate(excess, axis=1) if excess else np.zeros((F, 0))
        return state

    def lam():
        if multipliers is not None:
            return multipliers
        if "lam" not in state:
            p = pieces()
            state["lam"] = least_squares_multipliers(p["grad"], p["jac"], p["active"], p["sign"])
        return state["lam"]

    def stationarity():
        p = pieces()
        mu = np.asarray(lam(), dtype=float)
        mu = np.where(p["active"] & ~(p["sign"] * mu < 0), mu, 0.0)       # dual feasibility, complementarity
        g = p["grad"]
        r = g + np.matmul(p["jac"].transpose(0, 2, 1), mu[..., None])[..., 0]
        scale = np.maximum(np.max(np.abs(g), axis=1), gradient_scale(problem, joints))
        stat = np.max(np.abs(r), axis=1) / scale
        # Shared variables (SharedLengths): the objective does not depend on them, so the frames'
        # multiplier terms must cancel: sum_f J_s^T mu_f = 0, relative to the largest frame's term.
        if shared is not None and any(c.shared_size() for c in hard):
            blocks = [c.shared_jacobian(joints, shared if c.shared_size() else None) for c in hard]
            Js = np.concatenate(blocks, axis=1)                                  # (F, m, s)
            per_frame = np.einsum("fms,fm->fs", Js, mu)
            total = np.max(np.abs(per_frame.sum(axis=0)))
            stat = np.maximum(stat, total / max(np.max(np.abs(per_frame)), np.finfo(float).tiny))
        return stat

    def relative_feasibility():
        p = pieces()
        with np.errstate(invalid="ignore", divide="ignore"):
            norms = np.linalg.norm(p["jac"], axis=-1)
            distance = np.where(p["excess"] > 0, p["excess"] / np.where(norms > 0, norms, np.inf), 0.0)
        out = distance.max(axis=1) if distance.shape[1] else np.zeros(F)
        return np.where(np.isnan(p["excess"]).any(axis=1), np.nan, out) / ell

    out = KKT(feas, {"stationarity": stationarity, "multipliers": lam},
              "solver" if multipliers is not None else "least_squares",
              relative_feasibility=relative_feasibility())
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


def gradient_scale(problem, joints=None) -> np.ndarray:
    r"""Per frame, the objective's own scale of a gradient, shape (F,): what relative stationarity is
    measured against where the gradient itself is smaller (an unconstrained direction, noise-free data).

    For Eq. (4) it is :math:`\|\beta\|_\infty`, the gradient at zero-length bones; for other objectives,
    the gradient of a quadratic with the objective's mean curvature at one length scale from its minimum
    (the two agree in order of magnitude for Eq. 4).
    """
    if isinstance(problem.objective, Algebraic) and not problem.soft_terms:
        scale = np.max(np.abs(problem.reduced.beta), axis=(1, 2))
    else:
        X = problem.reduced.joint_minimisers if joints is None else _located(joints)[0]
        with np.errstate(invalid="ignore", over="ignore"):
            curvature = sum(np.abs(np.einsum("fii->fi", t.hessian(X))).mean(axis=1) for t in problem.objective_terms)
        scale = np.where(np.isfinite(curvature), curvature, 0.0) * length_scale(problem, joints)
    return np.maximum(scale, np.finfo(float).tiny)


def _unconstrained_stationarity(problem, joints):
    grad = problem.reduced.gradient(problem.skeleton.bone_vectors(joints))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.max(np.abs(grad), axis=(1, 2)) / _gradient_scale(problem, grad)


def _gradient_scale(problem, grad):
    """``max(||grad f||_inf, gradient_scale)``: the denominator of relative stationarity."""
    return np.maximum(np.max(np.abs(grad), axis=(1, 2)), gradient_scale(problem))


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
