"""Helpers shared by the general solvers (``ipopt``, ``sqp``): warm starts and scaling.

Both state the problem in joint coordinates and solve it in scaled units, so that the
numbers they see are of order one whatever the calibration's units and the objective:

* joint offsets from the start in units of a *length scale* :math:`\\ell` (per frame, the
  median bone length: :func:`st_opt.diagnostics.length_scale`);
* the objective over a *curvature scale* :math:`f_s`: the mean absolute diagonal of the
  objective's Hessian at the start, times :math:`\\ell^2` (the objective's change for a move
  of one length scale);
* each constraint row over its *row scale*: :math:`r_i = 1 / (\\ell \\|\\nabla c_i\\|_2)` at the
  start, so that a scaled row measures the distance to its constraint in length scales.

Multipliers map back exactly: a multiplier :math:`y_i` of the scaled problem is
:math:`\\mu_i = f_s r_i y_i` for the constraint's own residual.
"""

from __future__ import annotations

import numpy as np

from ..diagnostics import length_scale
from ..formulations.objectives import Algebraic

__all__ = ["warm_start_point", "length_scales", "objective_scales", "row_scales"]


def warm_start_point(problem, method: str = "st"):
    """Starting joints (F, J, 3) and shared variables (or None): ``st`` (3 steps, no fallback) where
    lengths are known, else the per-joint least-squares points (``ls``). With ``SharedLengths`` the
    lengths of the ST start are the per-bone medians of the least-squares lengths, which also start
    the shared variables."""
    from .base import get_solver
    red = problem.reduced
    X = red.joint_minimisers.copy()
    n_shared = sum(t.shared_size() for t in problem.terms)
    shared = None
    lengths = problem.bone_lengths
    if n_shared:
        lengths = np.broadcast_to(np.median(problem.skeleton.bone_lengths(X), axis=0), (problem.n_frames, n_shared))
        shared = lengths[0].copy()
    if method == "st" and lengths is not None:
        from ..formulations.problem import Problem
        fixed = Problem(problem.skeleton, problem.projections, problem.keypoints, problem.confidences, lengths)
        X = get_solver("st").run(fixed, n_steps=3, fallback="none").joints    # a diverged start is still a start
    bad = ~np.all(np.isfinite(X), axis=(1, 2))
    X[bad] = red.joint_minimisers[bad]
    return X, shared


def length_scales(problem, start) -> np.ndarray:
    """Per frame, the length scale of the scaled problem (calibration units), shape (F,)."""
    return length_scale(problem, start)


def objective_scales(problem, start, ell) -> np.ndarray:
    """Per frame, the curvature scale :math:`f_s` of the objective at ``start``, shape (F,)."""
    if isinstance(problem.objective, Algebraic) and not problem.soft_terms:    # its Hessian is 2 blockdiag(H)
        curvature = 2.0 * np.einsum("fjaa->f", problem.reduced.H) / (3.0 * problem.n_joints)
    else:
        with np.errstate(invalid="ignore", over="ignore"):
            curvature = sum(np.abs(np.einsum("fii->fi", t.hessian(start))).mean(axis=1)
                            for t in problem.objective_terms)
    fs = curvature * ell ** 2
    return np.where(np.isfinite(fs) & (fs > 0), fs, 1.0)


def row_scales(problem, start, shared, ell) -> list[np.ndarray]:
    """Per constraint, its row scales :math:`r` at ``start``, each shape (F, m_c)."""
    out = []
    for c in problem.constraints:
        with np.errstate(invalid="ignore", over="ignore"):
            jac = c.jacobian(start, shared if c.shared_size() else None)
            norm = np.linalg.norm(jac.reshape(jac.shape[0], jac.shape[1], -1), axis=-1) * ell[:, None]
        if c.shared_size():                   # rows that depend on the shared variables too
            with np.errstate(invalid="ignore", over="ignore"):
                js = c.shared_jacobian(start, shared)
                norm = np.hypot(norm, np.linalg.norm(js, axis=-1) * ell[:, None])
        out.append(np.where(np.isfinite(norm) & (norm > 0), 1.0 / np.where(norm > 0, norm, 1.0), 1.0))
    return out
