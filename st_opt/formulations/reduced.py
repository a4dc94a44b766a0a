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

Joints seen by fewer than two views
-----------------------------------
Such a joint's :math:`H_i` is singular (rank 2 with one view, 0 with none), and
so is A (Property 1). We regularise it: :math:`H_i + \mu I` and
:math:`g_i - \mu c`, a prior :math:`\mu \|X_i - c\|^2` towards the centroid c of
the frame's well-observed joints, with :math:`\mu = 10^{-6}` times their mean
:math:`\mathrm{tr}(H)/3`. The prior is far too weak to move a joint its data
determine; along an unobserved direction it only breaks the tie, and the bone
constraints do the placing: a one-view joint lands where its ray meets the
sphere of its bone length, a joint seen by no view at its bone length from its
parent, towards c. Well-observed joints are untouched.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from ..skeleton import Skeleton
from .objectives import AlgebraicObjective

__all__ = ["ReducedQuadratic"]


class ReducedQuadratic:
    """Eq. (8) for every frame of a problem, with its tree-structured operators.

    The per-frame arrays are computed in compiled code, frame by frame
    (:func:`st_opt._kernels.reduced_form`), so a frame's numbers do not depend on its batch.

    Parameters
    ----------
    skeleton : Skeleton
    objective : AlgebraicObjective
    determined : ndarray, shape (F, J), optional
        ``Problem.determined_joints()``; when given, joints that fewer than two views observe
        get the weak prior of the module notes (frames whose joints are all determined are unchanged).

    Attributes
    ----------
    b0 : ndarray, shape (F, J-1, 3)
        The unconstrained minimiser :math:`A^{-1}\\beta`.
    joint_minimisers : ndarray, shape (F, J, 3)
        The per-joint least-squares points :math:`\\hat X_i`.
    """

    #: Strength of the prior on under-observed joints, relative to the observed ones' mean curvature.
    PRIOR_WEIGHT = 1e-6

    def __init__(self, skeleton: Skeleton, objective: AlgebraicObjective, determined: np.ndarray | None = None):
        from .. import _kernels
        self.skeleton = skeleton
        self.objective = objective
        self._tree = _kernels.tree(skeleton)
        fm = _kernels.frame_major
        (self.H, self.H_inv, self.joint_minimisers, self.root_hessian, self.root_hessian_inv, self.b0,
         prior, under) = _kernels.reduced_form(fm(objective.projections), fm(objective.keypoints),
                                               fm(objective.confidences), self._tree.child, self._tree.parent,
                                               determined is not None, self.PRIOR_WEIGHT)
        self._prior = None          # (mu (F, 1), centre (F, 3), mask (F, J)) of the weak prior
        if determined is not None and not determined.all():
            self._prior = (prior[:, :1], prior[:, 1:], under)

    def subset(self, frames) -> "ReducedQuadratic":
        """The reduced quadratic of some of its frames (index array): the same numbers, sliced, with no
        recomputation (what ``Problem.subset(frames).reduced`` would compute again)."""
        frames = np.asarray(frames, dtype=np.intp)
        out = object.__new__(ReducedQuadratic)
        out.skeleton, out._tree = self.skeleton, self._tree
        o = self.objective
        out.objective = AlgebraicObjective(o.projections[frames], o.keypoints[frames], o.confidences[frames])
        for name in ("H", "H_inv", "joint_minimisers", "root_hessian", "root_hessian_inv", "b0"):
            setattr(out, name, np.ascontiguousarray(getattr(self, name)[frames]))
        out._prior = None if self._prior is None else tuple(a[frames] for a in self._prior)
        for name in ("minimum", "A", "beta", "A_diagonal"):   # computed already: sliced, not recomputed
            if name in self.__dict__:
                out.__dict__[name] = self.__dict__[name][frames]
        return out

    @property
    def _half_H_inv(self) -> np.ndarray:
        return 0.5 * self.H_inv

    @cached_property
    def _S(self) -> np.ndarray:
        return self.skeleton.incidence()          # (J-1, J)

    @cached_property
    def _R(self) -> np.ndarray:
        return self.skeleton.paths()              # (J, J-1)

    @cached_property
    def minimum(self) -> np.ndarray:
        """:math:`f(b_0)`, the unconstrained minimum of Eq. (4) (with the prior of
        under-observed joints, see the module notes), shape (F,)."""
        e = self.joint_minimisers
        return self.objective.value(e) + self._prior_value(e)

    def _prior_value(self, X):
        if self._prior is None:
            return 0.0
        mu, c, mask = self._prior
        d = X - c[:, None, :]
        return mu[:, 0] * np.einsum("fj,fja,fja->f", mask, d, d)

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

    def _apply_one(self, v: np.ndarray) -> np.ndarray:
        """:math:`A v` for one bone-vector stack per frame, (F, J-1, 3), along the tree (compiled:
        :func:`st_opt._kernels.tree_hessian_apply`)."""
        from .. import _kernels
        t = self._tree
        return _kernels.tree_hessian_apply(self.H, self.root_hessian_inv, np.ascontiguousarray(v, dtype=float),
                                           t.order, t.up, t.joint_bone)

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
        """The dense Hessian A of Eq. (8), shape (F, 3(J-1), 3(J-1)), symmetric (compiled, in closed form
        from the subtree sums of H: :func:`st_opt._kernels.dense_hessian`)."""
        from .. import _kernels
        t = self._tree
        return _kernels.dense_hessian(self.H, self.root_hessian_inv, t.child, t.order, t.up, t.nested)

    def A_of(self, frames) -> np.ndarray:
        """:attr:`A` of some frames only (index array), computed for those frames alone unless A is known."""
        if "A" in self.__dict__:
            return self.A[frames]
        from .. import _kernels
        t = self._tree
        return _kernels.dense_hessian(np.ascontiguousarray(self.H[frames]),
                                      np.ascontiguousarray(self.root_hessian_inv[frames]), t.child, t.order, t.up,
                                      t.nested)

    @cached_property
    def A_diagonal(self) -> np.ndarray:
        """The diagonal of A, shape (F, 3(J-1)), without forming A: bone k's 3x3 block of A is
        :math:`2(S_k - S_k (\\sum_i H_i)^{-1} S_k)`, with :math:`S_k` the sum of :math:`H_i` over the joints
        that bone carries (its child's subtree)."""
        t = self._tree
        S = self.H.copy()                                       # subtree sums, leaves first
        for j in t.order[:0:-1]:
            S[:, t.up[j]] += S[:, j]
        Sk = S[:, t.child]                                      # (F, J-1, 3, 3)
        block = 2.0 * (Sk - np.matmul(Sk, np.matmul(self.root_hessian_inv[:, None], Sk)))
        return np.einsum("fkaa->fka", block).reshape(self.n_frames, -1)

    @cached_property
    def A_inv(self) -> np.ndarray:
        """The dense inverse of A, shape (F, 3(J-1), 3(J-1)), from its closed form."""
        return self.dense_A_inv()

    @cached_property
    def beta(self) -> np.ndarray:
        """:math:`\\beta = A b_0`, shape (F, J-1, 3)."""
        return self._apply_one(self.b0)

    @cached_property
    def d(self) -> np.ndarray:
        """The constant of Eq. (8): :math:`f_{\\min} + \\tfrac12 b_0^T A b_0`, shape (F,)."""
        return self.minimum + 0.5 * np.einsum("fja,fja->f", self.b0, self.beta)

    # -- values ------------------------------------------------------------------------
    def root(self, b: np.ndarray) -> np.ndarray:
        """The optimal root position for bone vectors b (Eq. 7), shape (F, 3)."""
        return self.joints(b)[:, self.skeleton.root]

    def joints(self, b: np.ndarray) -> np.ndarray:
        """Joint positions for bone vectors b, with the optimal root: shape (F, J, 3) (compiled:
        :func:`st_opt._kernels.joints_from_bones`)."""
        from .. import _kernels
        t = self._tree
        return _kernels.joints_from_bones(self.joint_minimisers, self.H, self.root_hessian_inv,
                                          np.ascontiguousarray(b, dtype=float), t.order, t.up, t.joint_bone)

    def value(self, b: np.ndarray) -> np.ndarray:
        """f(b) of Eq. (8) per frame, shape (F,), evaluated stably in joint coordinates."""
        e = self.joints(b) - self.joint_minimisers
        return self.minimum + np.einsum("fja,fjab,fjb->f", e, self.H, e)

    def gradient(self, b: np.ndarray) -> np.ndarray:
        """:math:`A b - \\beta`, shape (F, J-1, 3)."""
        return self._apply_one(np.asarray(b, dtype=float) - self.b0)


class TreeFactorization:
    r"""The Hessian of the Lagrangian in joint coordinates, factorised along the tree.

    For multipliers :math:`\lambda` of the bone constraints, the Lagrangian
    :math:`f + \sum_j \lambda_j (\|b_j\|^2 - L_j^2)` has, in joint coordinates,
    the Hessian :math:`2M` with

    .. math::

        M = \mathrm{blockdiag}(H_i) + (S^T \Lambda S) \otimes I_3,

    block-diagonal plus :math:`\lambda` times a tree Laplacian. Eliminating joints
    from the leaves to the root creates no fill-in: each step is a 3x3 Schur
    complement :math:`D_p \leftarrow D_p - \lambda_i^2 D_i^{-1}`. M is positive
    definite exactly when every pivot :math:`D_i` is, which is also when
    :math:`A + 2\Lambda` is (the root block :math:`\sum_i H_i` is unaffected by
    :math:`\lambda`). In bone coordinates
    :math:`(A + 2\Lambda)^{-1} = \tfrac12 S M^{-1} S^T`.

    Parameters
    ----------
    red : ReducedQuadratic
    lam : ndarray, shape (F', J-1)
        Multipliers, in bone order.
    frames : slice or index array
        The frames of ``red`` that ``lam`` belongs to.
    """

    def __init__(self, red: "ReducedQuadratic", lam: np.ndarray, frames=slice(None)):
        from .. import _kernels
        self.skeleton = red.skeleton
        t = self._tree = red._tree
        lam = np.ascontiguousarray(lam, dtype=float)
        frames = np.asarray(np.arange(red.H.shape[0])[frames] if isinstance(frames, slice) else frames, dtype=np.int64)
        # compiled (st_opt._kernels.tree_factor): one frame at a time, leaves to root
        self.Dinv, self.lam_joint, self._pd = _kernels.tree_factor(red.H, frames, lam, t.child, t.parent, t.order,
                                                                   t.up)

    def positive_definite(self) -> np.ndarray:
        """Per frame, whether M (equivalently :math:`A + 2\\Lambda`) is positive definite
        (Sylvester's criterion on every 3x3 pivot)."""
        return self._pd.copy()

    def solve(self, R: np.ndarray) -> np.ndarray:
        """Solve :math:`M X = R` for R of shape (F, J, 3, k); returns X of the same shape."""
        from .. import _kernels
        return _kernels.tree_solve(self.Dinv, self.lam_joint, np.ascontiguousarray(R, dtype=float),
                                   self._tree.order, self._tree.up)

    def quadratic_form(self, R: np.ndarray) -> np.ndarray:
        """:math:`R^T M^{-1} R` for R of shape (F, J, 3, k), shape (F, k, k).

        With :math:`M = L D L^T` this is :math:`(L^{-1}R)^T D^{-1} (L^{-1}R)`: the forward pass only.
        """
        from .. import _kernels
        return _kernels.tree_quadratic_form(self.Dinv, self.lam_joint, np.ascontiguousarray(R, dtype=float),
                                            self._tree.order, self._tree.up)
