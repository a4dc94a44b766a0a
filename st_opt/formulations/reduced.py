r"""The reduced quadratic in bone vectors, Eq. (7)-(8) of the paper.

With bone vectors :math:`b_j = x_j - x_{\mathrm{parent}(j)}` and the root
eliminated exactly (Eq. 7), the algebraic objective becomes

.. math::

    f(b) = \tfrac12 b^T A b - \beta^T b + d,                     \qquad (8)

and the bone-length constraints read :math:`\|b_j\|^2 = L_j^2` (Eq. 9).

The tree structure makes everything cheap. In joint coordinates
:math:`f = \sum_i (X_i - \hat X_i)^T H_i (X_i - \hat X_i) + f_{\min}`, where
:math:`\hat X_i` is joint i's own least-squares point. Hence

* :math:`b_0 = A^{-1}\beta` is the difference of per-joint triangulations,
  :math:`b_0 = S \hat X`, with S the bone-joint incidence;
* :math:`A^{-1} = \tfrac12 S H^{-1} S^T`, sparse along the tree (a bone
  couples only with itself, its parent bone, its children and its siblings);
* :math:`A v = 2 R^T H (1 r_v + R v)` with R the root-path matrix and
  :math:`r_v = -(\sum_i H_i)^{-1} \sum_i H_i (R v)_i` the root map.

Bone-vector arrays have shape (F, J-1, 3); the flattened (dense) order is
bone-major, ``3*k + axis``, as in the official implementation.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from .._linalg import inv3
from ..skeleton import Skeleton
from .objectives import AlgebraicObjective

__all__ = ["ReducedQuadratic"]


class ReducedQuadratic:
    """Eq. (8) for every frame of a problem, with its tree-structured operators.

    Parameters
    ----------
    skeleton : Skeleton
    objective : AlgebraicObjective

    Attributes
    ----------
    b0 : ndarray, shape (F, J-1, 3)
        The unconstrained minimiser :math:`A^{-1}\\beta`.
    joint_minimisers : ndarray, shape (F, J, 3)
        The per-joint least-squares points :math:`\\hat X_i`.
    """

    def __init__(self, skeleton: Skeleton, objective: AlgebraicObjective):
        self.skeleton = skeleton
        self.objective = objective
        H = objective.hessian_blocks
        self.H = H
        self.H_inv = inv3(H)
        self._half_H_inv = 0.5 * self.H_inv
        self.joint_minimisers = -np.einsum("fjab,fjb->fja", self.H_inv, objective.linear_terms)
        self._S = skeleton.incidence()            # (J-1, J)
        self._R = skeleton.paths()                # (J, J-1)
        self.root_hessian = H.sum(axis=1)         # (F, 3, 3), sum_i H_i
        self.root_hessian_inv = inv3(self.root_hessian)
        self.b0 = self.skeleton.bone_vectors(self.joint_minimisers)

    @cached_property
    def minimum(self) -> np.ndarray:
        """:math:`f(b_0)`, the unconstrained minimum of Eq. (4), shape (F,)."""
        return self.objective.value(self.joint_minimisers)

    @property
    def n_frames(self) -> int:
        return int(self.H.shape[0])

    @property
    def n_bones(self) -> int:
        return self.skeleton.n_bones

    # -- operators on bone-vector stacks V of shape (F, J-1, 3, k) --------------------
    def A_inv_apply(self, V: np.ndarray, frames: slice = slice(None)) -> np.ndarray:
        """:math:`A^{-1} V = \\tfrac12 S H^{-1} S^T V` for V of shape (F, J-1, 3, k).

        ``frames`` selects the frames V belongs to (all by default).
        """
        F, nb, _, k = V.shape
        z = np.matmul(self._S.T, V.reshape(F, nb, 3 * k)).reshape(F, -1, 3, k)
        w = np.matmul(self._half_H_inv[frames], z)
        return np.matmul(self._S, w.reshape(F, -1, 3 * k)).reshape(F, nb, 3, k)

    def A_apply(self, V: np.ndarray) -> np.ndarray:
        """:math:`A V` for V of shape (F, J-1, 3, k), through the root map."""
        F, nb, _, k = V.shape
        X = np.matmul(self._R, V.reshape(F, nb, 3 * k)).reshape(F, -1, 3, k)   # R v, root at 0
        HX = np.matmul(self.H, X)
        r = -np.matmul(self.root_hessian_inv, HX.sum(axis=1))                   # (F, 3, k)
        HX += np.matmul(self.H, r[:, None])
        return 2.0 * np.matmul(self._R.T, HX.reshape(F, -1, 3 * k)).reshape(F, nb, 3, k)

    def _dense(self, apply, n_frames: int | None = None) -> np.ndarray:
        n = 3 * self.n_bones
        F = self.n_frames if n_frames is None else n_frames
        eye = np.broadcast_to(np.eye(n).reshape(1, self.n_bones, 3, n), (F, self.n_bones, 3, n))
        return apply(np.ascontiguousarray(eye)).reshape(F, n, n)

    def dense_A_inv(self, frames: slice = slice(None)) -> np.ndarray:
        """The dense inverse of A for a slice of frames, shape (F', 3(J-1), 3(J-1)).

        Block (j, k) is :math:`\\tfrac12 \\sum_i S_{ji} S_{ki} H_i^{-1}`; only bones that
        share a joint (a bone with itself, its parent, children and siblings) are non-zero.
        """
        Hinv = self.H_inv[frames]
        F, J = Hinv.shape[:2]
        nb = self.n_bones
        jj, kk, coeff = self._coupled_pairs()
        blocks = np.matmul(coeff, Hinv.reshape(F, J, 9)).reshape(F, -1, 3, 3)   # (F, P, 3, 3)
        T = np.zeros((F, nb, 3, nb, 3))
        T[:, jj, :, kk, :] = blocks.transpose(1, 0, 2, 3)
        return T.reshape(F, 3 * nb, 3 * nb)

    def _coupled_pairs(self):
        """The non-zero blocks of S H^-1 S^T: bone pairs (jj, kk) and their (P, J) coefficients."""
        if not hasattr(self, "_pairs"):
            coupling = 0.5 * np.einsum("ji,ki->jki", self._S, self._S)       # (nb, nb, J)
            jj, kk = np.nonzero(np.any(coupling != 0, axis=2))
            self._pairs = (jj, kk, coupling[jj, kk])
        return self._pairs

    @cached_property
    def A(self) -> np.ndarray:
        """The dense Hessian A of Eq. (8), shape (F, 3(J-1), 3(J-1))."""
        A = self._dense(self.A_apply)
        return 0.5 * (A + A.transpose(0, 2, 1))

    @cached_property
    def A_inv(self) -> np.ndarray:
        """The dense inverse of A, shape (F, 3(J-1), 3(J-1)), from its closed form."""
        return self.dense_A_inv()

    @cached_property
    def beta(self) -> np.ndarray:
        """:math:`\\beta = A b_0`, shape (F, J-1, 3)."""
        return self.A_apply(self.b0[..., None])[..., 0]

    @cached_property
    def d(self) -> np.ndarray:
        """The constant of Eq. (8): :math:`f_{\\min} + \\tfrac12 b_0^T A b_0`, shape (F,)."""
        return self.minimum + 0.5 * np.einsum("fja,fja->f", self.b0, self.beta)

    # -- values ------------------------------------------------------------------------
    def root(self, b: np.ndarray) -> np.ndarray:
        """The optimal root position for bone vectors b (Eq. 7), shape (F, 3)."""
        X = np.matmul(self._R, b)                                            # (F, J, 3), root at 0
        resid = self.joint_minimisers - X
        return np.einsum("fab,fb->fa", self.root_hessian_inv, np.einsum("fjab,fjb->fa", self.H, resid))

    def joints(self, b: np.ndarray) -> np.ndarray:
        """Joint positions for bone vectors b, with the optimal root: shape (F, J, 3)."""
        return self.root(b)[:, None, :] + np.matmul(self._R, b)

    def value(self, b: np.ndarray) -> np.ndarray:
        """f(b) of Eq. (8) per frame, shape (F,), evaluated stably in joint coordinates."""
        e = self.joints(b) - self.joint_minimisers
        return self.minimum + np.einsum("fja,fjab,fjb->f", e, self.H, e)

    def gradient(self, b: np.ndarray) -> np.ndarray:
        """:math:`A b - \\beta`, shape (F, J-1, 3)."""
        return self.A_apply((b - self.b0)[..., None])[..., 0]
