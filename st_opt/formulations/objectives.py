r"""Objectives: how well joint positions explain the 2D keypoints.

The algebraic objective of the paper, Eq. (4), is

.. math::

    f(X) = \sum_{i,k} w_{ik} \, \| P_k^u \tilde X_i - x_{ik} \, (p_k^T \tilde X_i) \|^2,

with :math:`P_k^u` the first two rows of camera k's projection matrix,
:math:`p_k^T` its third row, :math:`\tilde X_i` the homogeneous joint and
:math:`x_{ik}` the keypoint in pixels. The confidences are the weights
:math:`w_{ik}` directly (not squared and not depth-reweighted), as in the
official implementation. Each term is linear in :math:`\tilde X_i`, so the
objective separates over joints into 4x4 quadratic forms, the *normal blocks*.
"""

from __future__ import annotations

import numpy as np

__all__ = ["AlgebraicObjective", "observation_rows", "project", "pixel_residuals"]


def observation_rows(projections: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    """The two linear rows of every observation.

    Parameters
    ----------
    projections : ndarray, shape (F, C, 3, 4)
    keypoints : ndarray, shape (F, C, J, 2), pixels

    Returns
    -------
    ndarray, shape (F, C, J, 2, 4)
        Rows ``x * p^T - P^u`` (u and v), so that ``rows @ X~`` is the
        algebraic residual of Eq. (4) up to sign.
    """
    third = projections[:, :, None, 2:3, :]             # (F, C, 1, 1, 4)
    first_two = projections[:, :, None, 0:2, :]         # (F, C, 1, 2, 4)
    return keypoints[..., :, None] * third - first_two  # (F, C, J, 2, 4)


def _homogeneous_projections(projections: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """``P_k [X_i; 1]`` for every frame, camera and joint, shape (F, C, J, 3)."""
    h = np.matmul(projections[..., :3], joints.transpose(0, 2, 1)[:, None])   # (F, C, 3, J)
    return h.transpose(0, 1, 3, 2) + projections[:, :, None, :, 3]


def _normal_blocks(projections: np.ndarray, keypoints: np.ndarray, confidences: np.ndarray) -> np.ndarray:
    r"""The 4x4 normal blocks :math:`N_i` of every frame and joint, shape (F, J, 4, 4).

    Expanding the two rows of an observation gives
    :math:`r_u^T r_u + r_v^T r_v = (u^2+v^2) p_3 p_3^T - u (p_3 p_1^T + p_1 p_3^T)
    - v (p_3 p_2^T + p_2 p_3^T) + p_1 p_1^T + p_2 p_2^T`, four camera-only
    matrices weighted by keypoint-only coefficients: one matrix product per batch.
    """
    F, C, J, _ = keypoints.shape
    shared = projections.strides[0] == 0          # cameras shared by all frames (a broadcast view)
    P = projections[:1] if shared else projections
    p1, p2, p3 = P[..., 0, :], P[..., 1, :], P[..., 2, :]
    outer = lambda a, b: a[..., :, None] * b[..., None, :]
    basis = np.stack([outer(p3, p3), -(outer(p3, p1) + outer(p1, p3)), -(outer(p3, p2) + outer(p2, p3)),
                      outer(p1, p1) + outer(p2, p2)], axis=-3)            # (F, C, 4, 4, 4)
    u, v = keypoints[..., 0], keypoints[..., 1]
    coeff = np.stack([confidences * (u * u + v * v), confidences * u, confidences * v, confidences], axis=-1)
    coeff = coeff.transpose(0, 2, 1, 3).reshape(F, J, 4 * C)               # (F, J, 4C)
    if shared:                             # one (F*J, 4C) @ (4C, 16) product
        return (coeff.reshape(F * J, 4 * C) @ basis[0].reshape(4 * C, 16)).reshape(F, J, 4, 4)
    return np.matmul(coeff, basis.reshape(F, 4 * C, 16)).reshape(F, J, 4, 4)


def project(projections: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Pixel projections of joints.

    Parameters
    ----------
    projections : ndarray, shape (F, C, 3, 4)
    joints : ndarray, shape (F, J, 3)

    Returns
    -------
    ndarray, shape (F, C, J, 2), pixels. Points on a camera's focal plane give inf/nan.
    """
    h = _homogeneous_projections(projections, joints)
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[..., :2] / h[..., 2:3]


def pixel_residuals(projections: np.ndarray, keypoints: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Pixel distance between each keypoint and its joint's projection, shape (F, C, J)."""
    return np.linalg.norm(project(projections, joints) - keypoints, axis=-1)


class AlgebraicObjective:
    r"""The algebraic re-projection objective of Eq. (4), batched over frames.

    Parameters
    ----------
    projections : ndarray, shape (F, C, 3, 4)
    keypoints : ndarray, shape (F, C, J, 2), pixels
    confidences : ndarray, shape (F, C, J), the weights :math:`w_{ik}`

    Attributes
    ----------
    normal : ndarray, shape (F, J, 4, 4)
        :math:`N_i = \sum_k w_{ik} \, r_{ik}^T r_{ik}`, so that
        :math:`f(X) = \sum_i \tilde X_i^T N_i \tilde X_i`.
    hessian_blocks : ndarray, shape (F, J, 3, 3)
        :math:`H_i`, the top-left 3x3 block of :math:`N_i`; f is
        :math:`\sum_i X_i^T H_i X_i + 2 g_i^T X_i + c_i`.
    """

    name = "algebraic"

    def __init__(self, projections: np.ndarray, keypoints: np.ndarray, confidences: np.ndarray):
        self.projections = projections
        self.keypoints = keypoints
        self.confidences = confidences
        self.normal = _normal_blocks(projections, keypoints, confidences)
        self.hessian_blocks = self.normal[..., :3, :3]
        self.linear_terms = self.normal[..., :3, 3]

    def residuals(self, joints: np.ndarray) -> np.ndarray:
        """Algebraic residuals :math:`x_{ik} (p_k^T \\tilde X_i) - P_k^u \\tilde X_i`, shape (F, C, J, 2), unweighted."""
        h = _homogeneous_projections(self.projections, joints)          # (F, C, J, 3)
        return self.keypoints * h[..., 2:3] - h[..., :2]

    def value(self, joints: np.ndarray) -> np.ndarray:
        """Objective per frame, shape (F,), in pixel^2 x (projective scale)^2."""
        r = self.residuals(joints)
        return np.einsum("fcj,fcj->f", self.confidences, np.einsum("fcjr,fcjr->fcj", r, r))

    def per_joint_minimisers_or_zero(self) -> np.ndarray:
        """Per-joint minimisers where a joint's block is invertible (two or more views), else 0."""
        from .._linalg import inv3
        inv, det = inv3(self.hessian_blocks, with_det=True)
        scale = np.einsum("fjaa->fj", self.hessian_blocks) ** 3
        ok = np.abs(det) > 1e-12 * np.maximum(scale, np.finfo(float).tiny)
        X = -np.einsum("fjab,fjb->fja", inv, self.linear_terms)
        return np.where(ok[..., None], X, 0.0)

    def per_joint_minimisers(self) -> np.ndarray:
        """The unconstrained minimiser of each joint, :math:`-H_i^{-1} g_i`, shape (F, J, 3)."""
        return -np.linalg.solve(self.hessian_blocks, self.linear_terms[..., None])[..., 0]
