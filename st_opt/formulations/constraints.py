r"""Constraints on the joints, each stated once for every solver.

A constraint class owns its math (in its docstring), its residual
:math:`c(X)` with bounds (:math:`\ell \le c(X) \le u`; equal bounds for an
equality), its Jacobian, its CasADi expression, and ``violation(joints)`` in
natural units (mm or degrees). Soft terms (``BoneLengthPrior``) add to the
objective instead. Solvers declare which classes they support.

Joints are arrays of shape (F, J, 3) in calibration units. Residuals have shape
(F, m), Jacobians (F, m, J, 3). ``SharedLengths`` also has variables shared by
all frames (the unknown lengths), passed as ``shared`` of shape (s,).
"""

from __future__ import annotations

import numpy as np

from .._validation import as_float_array, check_finite, describe
from ..exceptions import ProblemError

__all__ = ["Constraint", "BoneLengths", "Symmetry", "SharedLengths", "JointAngle", "BoneLengthPrior"]


class Constraint:
    """Base class of all constraints (see the module docs for the shapes)."""

    #: True for equalities, False for inequalities.
    equality = True
    #: True for soft terms that add to the objective rather than constrain.
    soft = False

    # -- binding --------------------------------------------------------------------
    def bind(self, problem) -> "Constraint":
        """Check the constraint against a problem (skeleton, frame count); return a bound copy."""
        return self

    def subset(self, frames: np.ndarray) -> "Constraint":
        """The bound constraint restricted to ``frames`` (frame-independent ones return themselves)."""
        return self

    def key(self) -> tuple:
        """What the constraint's structure is, for caching compiled solvers (no data values)."""
        return (type(self).__name__,)

    def shared_size(self) -> int:
        """Number of variables shared by all frames that this constraint introduces."""
        return 0

    # -- numeric form -----------------------------------------------------------------
    def size(self) -> int:
        """Number of residual components per frame, m."""
        raise NotImplementedError

    def residual(self, joints: np.ndarray, shared=None) -> np.ndarray:
        """:math:`c(X)`, shape (F, m)."""
        raise NotImplementedError

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the residual, each shape (m,)."""
        zeros = np.zeros(self.size())
        return zeros, zeros

    def jacobian(self, joints: np.ndarray, shared=None) -> np.ndarray:
        """:math:`\\partial c / \\partial X`, shape (F, m, J, 3)."""
        raise NotImplementedError

    def shared_jacobian(self, joints: np.ndarray, shared=None) -> np.ndarray:
        """:math:`\\partial c / \\partial s` for the shared variables, shape (F, m, s)."""
        return np.zeros(joints.shape[:1] + (self.size(), 0))

    def violation(self, joints: np.ndarray, shared=None) -> np.ndarray:
        """Largest violation per frame, shape (F,), in natural units (0 when satisfied)."""
        raise NotImplementedError

    # -- CasADi form (used by the ipopt solver) ------------------------------------
    def casadi_parameter_count(self) -> int:
        """Number of per-frame data values the CasADi expression takes as parameters."""
        return 0

    def casadi_parameters(self, frames: np.ndarray) -> np.ndarray:
        """The parameter values of ``frames``, shape (len(frames), casadi_parameter_count())."""
        return np.zeros((len(frames), 0))

    def casadi_expression(self, joints, params, shared=None):
        """``(g, lower, upper)``: a CasADi column of functions of the (J, 3) symbolic joints,
        parameters and shared variables, with numeric bounds; scaled to O(1)."""
        raise NotImplementedError

    def casadi_multiplier_scale(self, joints: np.ndarray, shared=None) -> np.ndarray:
        """Per frame and component, d(residual)/d(CasADi expression) at a solution, shape (F, m):
        multipliers of the CasADi form times this are multipliers of :meth:`residual`."""
        return np.ones((joints.shape[0], self.size()))

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def _bones(skeleton, joints):
    return joints[..., skeleton.bones, :] - joints[..., skeleton.bone_parents, :]


def _scatter_bone_jacobian(skeleton, grad_b, rows):
    """Jacobian (F, m, J, 3) of residuals that depend on bone vectors through ``grad_b`` (F, m, 3) on
    bones ``rows`` (m,): +grad at the bone's child joint, -grad at its parent."""
    F, m, _ = grad_b.shape
    jac = np.zeros((F, m, skeleton.n_joints, 3))
    r = np.arange(m)
    jac[:, r, skeleton.bones[rows]] += grad_b
    jac[:, r, skeleton.bone_parents[rows]] -= grad_b
    return jac


def _joint_ids(skeleton, joints, argument):
    return [skeleton.joint_index(j, argument) for j in joints]


class BoneLengths(Constraint):
    r"""Fixed bone lengths, the equalities of Eq. (2).

    .. math::

        h_j(X) = \| x_j - x_{\mathrm{parent}(j)} \|^2 - L_j^2 = 0, \qquad j = 1..J-1,

    with bones indexed by their distal joint, in increasing joint order. This is
    the class behind ``Problem(bone_lengths=...)``.

    Parameters
    ----------
    lengths : array_like, shape (J-1,) or (F, J-1)
        Bone lengths, in the units of the calibration; all strictly positive.
    """

    def __init__(self, lengths):
        self._raw = lengths
        self.lengths = None
        self.skeleton = None

    def bind(self, problem) -> "BoneLengths":
        skeleton, n_frames = problem.skeleton, problem.n_frames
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
        return self._bound(skeleton, L)

    @classmethod
    def _bound(cls, skeleton, L):
        out = cls(L)
        out.lengths, out.skeleton = L, skeleton
        return out

    def subset(self, frames) -> "BoneLengths":
        return BoneLengths._bound(self.skeleton, self.lengths[frames])

    def size(self) -> int:
        return self.skeleton.n_bones

    def residual(self, joints, shared=None):
        """:math:`\\|b_j\\|^2 - L_j^2`, shape (F, J-1)."""
        b = _bones(self.skeleton, joints)
        return np.sum(b * b, axis=-1) - self.lengths**2

    def jacobian(self, joints, shared=None):
        b = _bones(self.skeleton, joints)
        return _scatter_bone_jacobian(self.skeleton, 2.0 * b, np.arange(self.skeleton.n_bones))

    def violation(self, joints, shared=None):
        """Max over bones of ``| |b_j| - L_j |`` per frame, in length units."""
        return np.max(np.abs(self.skeleton.bone_lengths(joints) - self.lengths), axis=-1)

    def casadi_parameter_count(self) -> int:
        return self.skeleton.n_bones

    def casadi_parameters(self, frames):
        return self.lengths[frames]

    def casadi_expression(self, joints, params, shared=None):
        """:math:`\\|b_j\\|^2 / L_j^2 - 1 = 0`: the constraint scaled by the squared length."""
        import casadi as ca
        skel = self.skeleton
        b = joints[skel.bones.tolist(), :] - joints[skel.bone_parents.tolist(), :]
        zeros = np.zeros(skel.n_bones)
        return ca.sum2(b * b) / (params * params) - 1.0, zeros, zeros

    def casadi_multiplier_scale(self, joints, shared=None):
        return 1.0 / self.lengths**2

    def __repr__(self) -> str:
        return "BoneLengths()"        # no data in the name: it keys per-constraint diagnostics


class Symmetry(Constraint):
    r"""Mirrored bones have equal, unknown lengths.

    .. math::

        h_p(X) = \|b_{l(p)}\|^2 - \|b_{r(p)}\|^2 = 0 \quad \text{for each mirrored pair } p.

    Parameters
    ----------
    pairs : sequence of (joint, joint), optional
        Mirrored bones, each named by its distal joint (names or indices). Default:
        the skeleton's ``symmetric_pairs``.

    Notes
    -----
    With ``bone_lengths=None`` the lengths are free and only their equality is
    imposed. With fixed lengths the constraint is implied when the given lengths
    are themselves symmetric (and refused as contradictory when they are not).
    """

    def __init__(self, pairs=None):
        self._raw = pairs
        self.pairs = None
        self.skeleton = None

    def bind(self, problem) -> "Symmetry":
        skel = problem.skeleton
        raw = skel.symmetric_pairs if self._raw is None else self._raw
        pairs = []
        for pair in raw:
            if not isinstance(pair, (tuple, list)) or len(pair) != 2:
                raise ProblemError(f"pairs: expected (joint, joint) pairs, got {describe(pair)}")
            a, b = (skel.bone_index(j, "pairs") for j in pair)
            if a == b:
                raise ProblemError(f"pairs: a bone cannot mirror itself ({skel.bone_names[a]!r})")
            pairs.append((a, b))
        if not pairs:
            raise ProblemError(f"pairs: expected at least one mirrored pair; the skeleton {skel!r} has none")
        out = Symmetry(self._raw)
        out.pairs, out.skeleton = np.asarray(pairs, dtype=np.intp), skel
        L = problem.bone_lengths
        if L is not None:
            diff = np.abs(L[:, out.pairs[:, 0]] - L[:, out.pairs[:, 1]])
            rel = diff / np.maximum(L[:, out.pairs[:, 0]], L[:, out.pairs[:, 1]])
            if np.any(rel > 1e-9):
                f, p = (int(v) for v in np.argwhere(rel > 1e-9)[0])
                a, b = out.pairs[p]
                raise ProblemError(
                    f"constraints: Symmetry contradicts bone_lengths: {skel.bone_names[a]!r} = {L[f, a]:g} and "
                    f"{skel.bone_names[b]!r} = {L[f, b]:g}; expected equal mirrored lengths (or bone_lengths=None)")
        return out

    def key(self) -> tuple:
        return ("Symmetry", tuple(map(tuple, self.pairs.tolist())))

    def size(self) -> int:
        return len(self.pairs)

    def residual(self, joints, shared=None):
        b = _bones(self.skeleton, joints)
        sq = np.sum(b * b, axis=-1)
        return sq[:, self.pairs[:, 0]] - sq[:, self.pairs[:, 1]]

    def jacobian(self, joints, shared=None):
        b = _bones(self.skeleton, joints)
        left = _scatter_bone_jacobian(self.skeleton, 2.0 * b[:, self.pairs[:, 0]], self.pairs[:, 0])
        right = _scatter_bone_jacobian(self.skeleton, 2.0 * b[:, self.pairs[:, 1]], self.pairs[:, 1])
        return left - right

    def violation(self, joints, shared=None):
        """Max over pairs of ``| |b_l| - |b_r| |`` per frame, in length units."""
        L = self.skeleton.bone_lengths(joints)
        return np.max(np.abs(L[:, self.pairs[:, 0]] - L[:, self.pairs[:, 1]]), axis=-1)

    def casadi_expression(self, joints, params, shared=None):
        """:math:`(\\|b_l\\|^2 - \\|b_r\\|^2) / (\\|b_l\\|^2 + \\|b_r\\|^2) = 0` (scale-free)."""
        import casadi as ca
        skel = self.skeleton
        b = joints[skel.bones.tolist(), :] - joints[skel.bone_parents.tolist(), :]
        sq = ca.sum2(b * b)
        left, right = sq[self.pairs[:, 0].tolist()], sq[self.pairs[:, 1].tolist()]
        zeros = np.zeros(len(self.pairs))
        return (left - right) / (left + right), zeros, zeros

    def casadi_multiplier_scale(self, joints, shared=None):
        b = _bones(self.skeleton, joints)
        sq = np.sum(b * b, axis=-1)
        return 1.0 / (sq[:, self.pairs[:, 0]] + sq[:, self.pairs[:, 1]])

    def __repr__(self) -> str:
        return f"Symmetry({'default pairs' if self._raw is None else list(self._raw)})"


class SharedLengths(Constraint):
    r"""One unknown length per bone, shared by every frame of a multi-frame problem.

    .. math::

        h_{fj}(X, \ell) = \|b_j^{(f)}\|^2 - \ell_j^2 = 0 \quad \text{for all frames } f,

    with the lengths :math:`\ell \in \mathbb{R}^{J-1}` as variables shared by all
    frames (``shared``). The hard, exact counterpart of aniposelib's soft length
    penalty. Needs a batched problem with at least two frames and ``bone_lengths=None``.
    """

    def __init__(self):
        self.skeleton = None
        self.n_frames = None

    def bind(self, problem) -> "SharedLengths":
        if problem.bone_lengths is not None:
            raise ProblemError("constraints: SharedLengths makes the lengths unknowns; expected bone_lengths=None, "
                               "got fixed lengths")
        if not problem.batched or problem.n_frames < 2:
            raise ProblemError(f"constraints: SharedLengths needs a batched problem with at least 2 frames, "
                               f"got {problem.n_frames}")
        out = SharedLengths()
        out.skeleton, out.n_frames = problem.skeleton, problem.n_frames
        return out

    def subset(self, frames):
        out = SharedLengths()
        out.skeleton, out.n_frames = self.skeleton, len(np.atleast_1d(np.arange(self.n_frames)[frames]))
        return out

    def key(self) -> tuple:
        return ("SharedLengths", self.n_frames)

    def shared_size(self) -> int:
        return self.skeleton.n_bones

    def size(self) -> int:
        return self.skeleton.n_bones

    def residual(self, joints, shared=None):
        b = _bones(self.skeleton, joints)
        lengths = self._lengths(joints, shared)
        return np.sum(b * b, axis=-1) - lengths[None, :] ** 2

    def _lengths(self, joints, shared):
        """The shared lengths; without them, the per-bone median over frames of the joints' lengths."""
        if shared is None:
            return np.median(self.skeleton.bone_lengths(joints), axis=0)
        return np.asarray(shared, dtype=float)

    def jacobian(self, joints, shared=None):
        b = _bones(self.skeleton, joints)
        return _scatter_bone_jacobian(self.skeleton, 2.0 * b, np.arange(self.skeleton.n_bones))

    def shared_jacobian(self, joints, shared=None):
        lengths = self._lengths(joints, shared)
        return np.broadcast_to(np.diag(-2.0 * lengths), (joints.shape[0],) + (lengths.size,) * 2).copy()

    def violation(self, joints, shared=None):
        """Max over bones of ``| |b_j| - l_j |`` per frame (l: the shared lengths, or the
        per-bone median over frames when none are given), in length units."""
        return np.max(np.abs(self.skeleton.bone_lengths(joints) - self._lengths(joints, shared)[None]), axis=-1)

    def spread(self, joints) -> np.ndarray:
        """Per bone, the range (max - min over frames) of its length, shape (J-1,)."""
        L = self.skeleton.bone_lengths(joints)
        return L.max(axis=0) - L.min(axis=0)

    def casadi_expression(self, joints, params, shared=None):
        """:math:`\\|b_j\\|^2 / \\ell_j^2 - 1 = 0`."""
        import casadi as ca
        skel = self.skeleton
        b = joints[skel.bones.tolist(), :] - joints[skel.bone_parents.tolist(), :]
        zeros = np.zeros(skel.n_bones)
        return ca.sum2(b * b) / (shared * shared) - 1.0, zeros, zeros

    def casadi_multiplier_scale(self, joints, shared=None):
        return np.broadcast_to(1.0 / self._lengths(joints, shared) ** 2, (joints.shape[0], self.size())).copy()


class JointAngle(Constraint):
    r"""The interior angle at joint b, between the segments b->a and b->c, stays within limits.

    .. math::

        \cos(\theta_{\max}) \le \frac{(x_a - x_b) \cdot (x_c - x_b)}{\|x_a - x_b\| \, \|x_c - x_b\|}
        \le \cos(\theta_{\min}),

    an inequality on the cosine (smooth wherever both segments have length).
    Knee flexion, for example, is ``JointAngle("RHip", "RKnee", "RAnkle", min_deg=..., max_deg=180)``.

    Parameters
    ----------
    a, b, c : str or int
        Joints (names or indices); the angle is at ``b``.
    min_deg, max_deg : float
        Limits in degrees, ``0 <= min_deg <= max_deg <= 180``.
    """

    equality = False

    def __init__(self, a, b, c, min_deg: float = 0.0, max_deg: float = 180.0):
        self.joints_raw = (a, b, c)
        for name, v in (("min_deg", min_deg), ("max_deg", max_deg)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v):
                raise ProblemError(f"{name}: expected a number of degrees in [0, 180], got {v!r}")
        if not 0.0 <= min_deg <= max_deg <= 180.0:
            raise ProblemError(f"min_deg, max_deg: expected 0 <= min_deg <= max_deg <= 180, got {min_deg}, {max_deg}")
        self.min_deg, self.max_deg = float(min_deg), float(max_deg)
        self.ids = None
        self.skeleton = None

    def bind(self, problem) -> "JointAngle":
        skel = problem.skeleton
        ids = _joint_ids(skel, self.joints_raw, "JointAngle")
        if len(set(ids)) != 3:
            raise ProblemError(f"JointAngle: expected three distinct joints, got {[skel.names[i] for i in ids]}")
        out = JointAngle(*self.joints_raw, min_deg=self.min_deg, max_deg=self.max_deg)
        out.ids, out.skeleton = ids, skel
        return out

    @property
    def name(self) -> str:
        n = self.skeleton.names if self.skeleton is not None else None
        return "-".join(n[i] for i in self.ids) if n else "-".join(map(str, self.joints_raw))

    def key(self) -> tuple:
        return ("JointAngle", tuple(self.ids))

    def size(self) -> int:
        return 1

    def bounds(self):
        return np.array([np.cos(np.radians(self.max_deg))]), np.array([np.cos(np.radians(self.min_deg))])

    def _segments(self, joints):
        a, b, c = self.ids
        return joints[:, a] - joints[:, b], joints[:, c] - joints[:, b]

    def residual(self, joints, shared=None):
        u, v = self._segments(joints)
        nu, nv = np.linalg.norm(u, axis=-1), np.linalg.norm(v, axis=-1)
        return (np.einsum("fa,fa->f", u, v) / (nu * nv))[:, None]

    def angle(self, joints) -> np.ndarray:
        """The angle at b, degrees, shape (F,)."""
        return np.degrees(np.arccos(np.clip(self.residual(joints)[:, 0], -1.0, 1.0)))

    def jacobian(self, joints, shared=None):
        u, v = self._segments(joints)
        nu, nv = np.linalg.norm(u, axis=-1)[:, None], np.linalg.norm(v, axis=-1)[:, None]
        cos = np.einsum("fa,fa->f", u, v)[:, None] / (nu * nv)
        du = v / (nu * nv) - cos * u / nu**2
        dv = u / (nu * nv) - cos * v / nv**2
        jac = np.zeros((joints.shape[0], 1, joints.shape[1], 3))
        a, b, c = self.ids
        jac[:, 0, a] += du
        jac[:, 0, c] += dv
        jac[:, 0, b] -= du + dv
        return jac

    def violation(self, joints, shared=None):
        """Degrees outside [min_deg, max_deg] per frame (0 inside)."""
        theta = self.angle(joints)
        return np.maximum(np.maximum(self.min_deg - theta, theta - self.max_deg), 0.0)

    def casadi_expression(self, joints, params, shared=None):
        import casadi as ca
        a, b, c = self.ids
        u, v = joints[a, :] - joints[b, :], joints[c, :] - joints[b, :]
        cos = ca.dot(u, v) / ca.sqrt(ca.dot(u, u) * ca.dot(v, v))
        lo, hi = self.bounds()
        return cos, lo, hi

    def __repr__(self) -> str:
        return f"JointAngle({self.name}, {self.min_deg:g}..{self.max_deg:g} deg)"


class BoneLengthPrior(Constraint):
    r"""A soft Gaussian prior on bone lengths, added to the objective.

    .. math::

        f(X) + \kappa \sum_j \left( \frac{\|b_j\| - \mu_j}{\sigma_j} \right)^2,

    for recordings where lengths are only roughly known (the paper's Total Capture case).
    :math:`\kappa` is the objective's value for a 1-pixel error in one average
    observation (``Problem.pixel_scale()``), so that a length off by
    :math:`\sigma_j` costs as much as one pixel of re-projection error in one view.

    Parameters
    ----------
    lengths : array_like, shape (J-1,) or (F, J-1)
        Prior means :math:`\mu`, calibration units.
    sigma : float or array_like of shape (J-1,)
        Prior standard deviations, calibration units, > 0.
    """

    soft = True

    def __init__(self, lengths, sigma):
        self._raw = (lengths, sigma)
        self.lengths = self.sigma = self.kappa = None
        self.skeleton = None

    def bind(self, problem) -> "BoneLengthPrior":
        skel = problem.skeleton
        nb, F = skel.n_bones, problem.n_frames
        mu = as_float_array(self._raw[0], "lengths")
        if mu.shape == (nb,):
            mu = np.broadcast_to(mu, (F, nb))
        elif mu.shape != (F, nb):
            raise ProblemError(f"lengths: expected shape ({nb},) or ({F}, {nb}) for the prior means, got {mu.shape}")
        check_finite(mu, "lengths")
        if np.any(mu <= 0):
            raise ProblemError(f"lengths: expected strictly positive prior lengths, got {float(mu.min())}")
        sigma = as_float_array(self._raw[1], "sigma")
        if sigma.shape not in ((), (1,), (nb,)):
            raise ProblemError(f"sigma: expected a number or shape ({nb},), got {sigma.shape}")
        sigma = np.broadcast_to(sigma.ravel() if sigma.ndim else sigma, (nb,))
        check_finite(sigma, "sigma")
        if np.any(sigma <= 0):
            raise ProblemError(f"sigma: expected strictly positive standard deviations, got {float(sigma.min())}")
        out = BoneLengthPrior(*self._raw)
        out.lengths, out.sigma, out.skeleton = mu, np.array(sigma), skel
        out.kappa = problem.pixel_scale()
        return out

    def subset(self, frames):
        out = BoneLengthPrior(self.lengths[frames], self.sigma)      # re-binds to the subset's frames
        out.lengths, out.sigma, out.skeleton, out.kappa = self.lengths[frames], self.sigma, self.skeleton, self.kappa[frames]
        return out

    def size(self) -> int:
        return 0

    def residual(self, joints, shared=None):
        return np.zeros((joints.shape[0], 0))

    def jacobian(self, joints, shared=None):
        return np.zeros((joints.shape[0], 0) + joints.shape[1:])

    def violation(self, joints, shared=None):
        return np.zeros(joints.shape[0])

    def value(self, joints) -> np.ndarray:
        """The prior term per frame, shape (F,), in objective units."""
        z = (self.skeleton.bone_lengths(joints) - self.lengths) / self.sigma
        return self.kappa * np.sum(z * z, axis=-1)

    def gradient(self, joints) -> np.ndarray:
        """Gradient of :meth:`value` with respect to the joints, shape (F, J, 3)."""
        b = _bones(self.skeleton, joints)
        L = np.linalg.norm(b, axis=-1)
        coef = 2.0 * self.kappa[:, None] * (L - self.lengths) / self.sigma**2 / L
        g = coef[..., None] * b
        out = np.zeros(joints.shape)
        np.add.at(out, (slice(None), self.skeleton.bones), g)
        np.subtract.at(out, (slice(None), self.skeleton.bone_parents), g)
        return out

    def casadi_parameter_count(self) -> int:
        return 2 * self.skeleton.n_bones + 1

    def casadi_parameters(self, frames):
        """Per frame: the prior means, the standard deviations and kappa (all data, none compiled in)."""
        n = len(np.atleast_1d(np.arange(self.lengths.shape[0])[frames]))
        return np.column_stack([self.lengths[frames], np.broadcast_to(self.sigma, (n, self.sigma.size)),
                                self.kappa[frames]])

    def casadi_objective(self, joints, params):
        """The prior term for one frame (unscaled objective units)."""
        import casadi as ca
        skel = self.skeleton
        nb = skel.n_bones
        b = joints[skel.bones.tolist(), :] - joints[skel.bone_parents.tolist(), :]
        z = (ca.sqrt(ca.sum2(b * b)) - params[:nb]) / params[nb:2 * nb]
        return params[2 * nb] * ca.sumsqr(z)

    def casadi_expression(self, joints, params, shared=None):
        import casadi as ca
        return ca.SX(0, 1), np.zeros(0), np.zeros(0)
