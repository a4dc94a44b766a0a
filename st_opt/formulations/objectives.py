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

from functools import cached_property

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

    :math:`N_i = \sum_k w_{ik} (r_u r_u^T + r_v r_v^T)` with the two rows
    :math:`r_u = u\,p_3 - p_1`, :math:`r_v = v\,p_3 - p_2` of each observation, frame by frame in
    compiled code (:func:`st_opt._kernels.normal_blocks`); cameras, keypoints or confidences
    shared by all frames are read once.
    """
    from .. import _kernels
    return _kernels.normal_blocks(_kernels.frame_major(projections), _kernels.frame_major(keypoints),
                                  _kernels.frame_major(confidences))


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
        :math:`f(X) = \sum_i \tilde X_i^T N_i \tilde X_i` (computed on first access).
    hessian_blocks : ndarray, shape (F, J, 3, 3)
        :math:`H_i`, the top-left 3x3 block of :math:`N_i`; f is
        :math:`\sum_i X_i^T H_i X_i + 2 g_i^T X_i + c_i`.
    """

    name = "algebraic"

    def __init__(self, projections: np.ndarray, keypoints: np.ndarray, confidences: np.ndarray):
        self.projections = projections
        self.keypoints = keypoints
        self.confidences = confidences

    @cached_property
    def normal(self) -> np.ndarray:
        return _normal_blocks(self.projections, self.keypoints, self.confidences)

    @property
    def hessian_blocks(self) -> np.ndarray:
        return self.normal[..., :3, :3]

    @property
    def linear_terms(self) -> np.ndarray:
        return self.normal[..., :3, 3]

    def residuals(self, joints: np.ndarray) -> np.ndarray:
        """Algebraic residuals :math:`x_{ik} (p_k^T \\tilde X_i) - P_k^u \\tilde X_i`, shape (F, C, J, 2), unweighted."""
        h = _homogeneous_projections(self.projections, joints)          # (F, C, J, 3)
        return self.keypoints * h[..., 2:3] - h[..., :2]

    def value(self, joints: np.ndarray) -> np.ndarray:
        """Objective per frame, shape (F,), in pixel^2 x (projective scale)^2 (compiled,
        :func:`st_opt._kernels.algebraic_objective`; non-finite joints give NaN)."""
        from .. import _kernels
        fm = _kernels.frame_major
        return _kernels.algebraic_objective(fm(self.projections), fm(self.keypoints), fm(self.confidences),
                                            np.ascontiguousarray(joints, dtype=float))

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
