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

from .formulations.objectives import pixel_residuals
from .result import KKT

__all__ = ["objective_value", "reprojection_error", "kkt", "least_squares_multipliers"]


def _located(joints: np.ndarray):
    """Joints with NaN replaced by 0, and the (F, J) mask of the finite ones."""
    finite = np.all(np.isfinite(joints), axis=-1)
    return np.where(finite[..., None], joints, 0.0), finite


def objective_value(problem, joints: np.ndarray) -> np.ndarray:
    """The algebraic objective of Eq. (4) per frame, shape (F,).

    Joints that are NaN (not determined, see ``Result.joint_status``) contribute
    nothing; a frame with no finite joint gives NaN.
    """
    X, finite = _located(joints)
    r = problem.objective.residuals(X)
    terms = problem.confidences * np.einsum("fcjr,fcjr->fcj", r, r) * finite[:, None, :]
    return np.where(finite.any(axis=1), terms.sum(axis=(1, 2)), np.nan)


def reprojection_error(problem, joints: np.ndarray) -> np.ndarray:
    """Mean pixel distance over observed keypoints (confidence > 0) of finite joints, per frame, shape (F,)."""
    X, finite = _located(joints)
    d = pixel_residuals(problem.projections, problem.keypoints, X)
    seen = (problem.confidences > 0) & finite[:, None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(seen, d, 0.0).sum(axis=(1, 2)) / seen.sum(axis=(1, 2))


def least_squares_multipliers(b: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """Multipliers minimising ``||grad + 2 B(b) lambda||``, shape (F, J-1)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return -np.einsum("fja,fja->fj", b, grad) / (2.0 * np.einsum("fja,fja->fj", b, b))


def kkt(problem, joints: np.ndarray, multipliers: np.ndarray | None = None) -> KKT:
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
    constraint = problem.bone_length_constraint
    if constraint is None:
        feas = np.zeros(problem.n_frames)
        return KKT(feas, {"stationarity": lambda: _unconstrained_stationarity(problem, joints)}, "none")
    feas = constraint.violation(joints)
    state = {}

    def gradient():
        if "grad" not in state:
            b = problem.skeleton.bone_vectors(joints)
            state["b"], state["grad"] = b, problem.reduced.gradient(b)
        return state["b"], state["grad"]

    def lam():
        if multipliers is not None:
            return multipliers
        if "lam" not in state:
            state["lam"] = least_squares_multipliers(*gradient())
        return state["lam"]

    def stationarity():
        b, grad = gradient()
        r = grad + 2.0 * lam()[..., None] * b
        return np.max(np.abs(r), axis=(1, 2)) / _gradient_scale(problem, grad)

    compute = {"stationarity": stationarity, "multipliers": lam,
               "min_eig": lambda: min_eigenvalue(problem.reduced.A, lam())}
    return KKT(feas, compute, "solver" if multipliers is not None else "least_squares")


def _unconstrained_stationarity(problem, joints):
    red = problem.reduced
    grad = red.gradient(problem.skeleton.bone_vectors(joints))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.max(np.abs(grad), axis=(1, 2)) / np.max(np.abs(red.beta), axis=(1, 2))


def _gradient_scale(problem, grad):
    """``||grad f||_inf``, floored at 1e-6 of ``||beta||_inf`` (the gradient at zero-length bones) so
    that noise-free data, whose optimum has a vanishing gradient, do not divide rounding by rounding."""
    floor = 1e-6 * np.max(np.abs(problem.reduced.beta), axis=(1, 2))
    return np.maximum(np.max(np.abs(grad), axis=(1, 2)), np.maximum(floor, np.finfo(float).tiny))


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
