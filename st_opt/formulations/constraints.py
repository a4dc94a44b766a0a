r"""Constraints on the joints.

Each constraint class owns its residual (zero when satisfied), its
``violation(joints)`` in the problem's units, and its math. Solvers declare
which classes they support.
"""

from __future__ import annotations

import numpy as np

from .._validation import as_float_array, check_finite
from ..exceptions import ProblemError

__all__ = ["Constraint", "BoneLengths"]


class Constraint:
    """Base class of all constraints."""

    #: True for equalities, False for inequalities.
    equality = True

    def bind(self, skeleton, n_frames: int) -> "Constraint":
        """Check the constraint against a skeleton and frame count; return the bound constraint."""
        return self

    def residual(self, joints: np.ndarray) -> np.ndarray:
        """Residual per frame and component, shape (F, m); zero when satisfied."""
        raise NotImplementedError

    def violation(self, joints: np.ndarray) -> np.ndarray:
        """Largest violation per frame, shape (F,), in the constraint's natural units."""
        raise NotImplementedError

    def subset(self, frames: np.ndarray) -> "Constraint":
        """The constraint restricted to ``frames`` (frame-independent constraints return themselves)."""
        return self

    def key(self) -> tuple:
        """What the constraint's structure is, for caching compiled solvers (no data values)."""
        return (type(self).__name__,)

    # -- CasADi form (used by the ipopt solver) ------------------------------------
    def casadi_parameter_count(self) -> int:
        """Number of per-frame data values the CasADi expression takes as parameters."""
        return 0

    def casadi_parameters(self, frames: np.ndarray) -> np.ndarray:
        """The parameter values of ``frames``, shape (len(frames), casadi_parameter_count())."""
        return np.zeros((len(frames), 0))

    def casadi_expression(self, joints, params):
        """``(g, lower, upper)``: a CasADi column of constraint functions of the (J, 3) symbolic
        joints and parameters, with numeric bounds (equal for equalities). Scaled to O(1)."""
        raise NotImplementedError


class BoneLengths(Constraint):
    r"""Fixed bone lengths, the equalities of Eq. (2).

    .. math::

        h_j(X) = \| x_j - x_{\mathrm{parent}(j)} \|^2 - L_j^2 = 0, \qquad j = 1..J-1,

    with bones indexed by their distal joint, in increasing joint order.

    Parameters
    ----------
    lengths : array_like, shape (J-1,) or (F, J-1)
        Bone lengths, in the units of the calibration; all strictly positive.
    """

    def __init__(self, lengths):
        self._raw = lengths
        self.lengths = None

    def bind(self, skeleton, n_frames: int) -> "BoneLengths":
        L = as_float_array(self._raw, "bone_lengths")
        nb = skeleton.n_bones
        if L.shape == (nb,):
            L = np.broadcast_to(L, (n_frames, nb))
        elif L.shape != (n_frames, nb):
            raise ProblemError(
                f"bone_lengths: expected shape ({nb},) or ({n_frames}, {nb}) (one length per bone, "
                f"bones ordered by distal joint), got {L.shape}")
        check_finite(L, "bone_lengths")
        bad = np.argwhere(L <= 0)
        if bad.size:
            f, k = (int(v) for v in bad[0])
            raise ProblemError(
                f"bone_lengths: expected strictly positive lengths, got {L[f, k]} for bone "
                f"{skeleton.bone_names[k]!r} (index {k}" + (f", frame {f}" if n_frames > 1 else "") + ")")
        bound = BoneLengths(L)
        bound.lengths = L
        bound.skeleton = skeleton
        return bound

    def residual(self, joints: np.ndarray) -> np.ndarray:
        """:math:`\\|b_j\\|^2 - L_j^2`, shape (F, J-1)."""
        b = self.skeleton.bone_vectors(joints)
        return np.sum(b * b, axis=-1) - self.lengths**2

    def subset(self, frames: np.ndarray) -> "BoneLengths":
        return BoneLengths(self.lengths[frames])

    def casadi_parameter_count(self) -> int:
        return self.skeleton.n_bones

    def casadi_parameters(self, frames: np.ndarray) -> np.ndarray:
        return self.lengths[frames]

    def casadi_expression(self, joints, params):
        """:math:`\\|b_j\\|^2 / L_j^2 - 1 = 0`: the constraint scaled by the squared length."""
        import casadi as ca
        skel = self.skeleton
        b = joints[skel.bones.tolist(), :] - joints[skel.bone_parents.tolist(), :]
        g = ca.sum2(b * b) / (params * params) - 1.0
        zeros = np.zeros(skel.n_bones)
        return g, zeros, zeros

    def multipliers_from_scaled(self, scaled: np.ndarray, objective_scale: float, frames: np.ndarray) -> np.ndarray:
        """Multipliers of :math:`\\|b_j\\|^2 - L_j^2` for an objective scaled by ``1/objective_scale``."""
        return scaled * objective_scale / self.lengths[frames] ** 2

    def violation(self, joints: np.ndarray) -> np.ndarray:
        """Max over bones of ``| |b_j| - L_j |`` per frame, in length units."""
        return np.max(np.abs(self.skeleton.bone_lengths(joints) - self.lengths), axis=-1)
