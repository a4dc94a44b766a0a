r"""Constraints on the joints, each written once as a CasADi expression of one frame's joints.

A constraint is :math:`\ell \le c(X) \le u` row by row (equal bounds make a row an
equality, ``upper=np.inf`` a one-sided inequality), with :math:`c` one expression of a
frame's (J, 3) joints and its data (see :mod:`st_opt.formulations.terms`). Its residual,
Jacobian, Lagrangian Hessian, CasADi form, ``violation`` and cache key are derived from
that expression. ``violation`` is in natural units: a constraint may state a second
expression, ``measure``, with bounds of its own (``BoneLengths`` measures
:math:`\|b_j\| - L_j` in length units while it constrains :math:`\|b_j\|^2 - L_j^2`,
``JointAngle`` measures degrees while it constrains a cosine).

Write your own with :class:`Expression`::

    floor = Expression(lambda X: X[ankle, 1], lower=0.0, upper=0.0, name="ankle on the floor")

or subclass :class:`Constraint` and implement ``expression`` (and ``_declare`` for data).

Joints are arrays of shape (F, J, 3) in calibration units. Residuals have shape (F, m),
Jacobians (F, m, J, 3). ``SharedLengths`` also has variables shared by all frames (the
unknown lengths), passed as ``shared`` of shape (s,).
"""

from __future__ import annotations

import numpy as np

from .._validation import as_float_array, check_finite, describe, with_frames
from ..exceptions import ProblemError
from .terms import ObjectiveTerm, Term, pixel_value

__all__ = ["Constraint", "Expression", "BoneLengths", "Symmetry", "SharedLengths", "JointAngle", "BoneLengthPrior"]


class Constraint(Term):
    """Base class of all constraints (see the module docs for the shapes)."""

    kind = "constraint"

    # -- what a subclass may state besides ``expression`` -------------------------------------
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the residual, each shape (m,): zeros (an equality) by default."""
        zeros = np.zeros(self.size())
        return zeros, zeros

    def measure_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of ``measure`` (when the subclass defines one): zeros by default."""
        zeros = np.zeros(self.size())
        return zeros, zeros

    # -- derived -------------------------------------------------------------------------------
    @property
    def equality(self) -> bool:
        """True when every row is an equality."""
        lo, hi = self.bounds()
        return bool(np.all(lo == hi))

    def size(self) -> int:
        """Number of residual components per frame, m."""
        return self.compiled().size

    def residual(self, joints: np.ndarray, shared=None) -> np.ndarray:
        """:math:`c(X)`, shape (F, m)."""
        return self._values(joints, shared)

    def jacobian(self, joints: np.ndarray, shared=None) -> np.ndarray:
        """:math:`\\partial c / \\partial X`, shape (F, m, J, 3)."""
        return self._jacobian(joints, shared)[0]

    def shared_jacobian(self, joints: np.ndarray, shared=None) -> np.ndarray:
        """:math:`\\partial c / \\partial s` for the shared variables, shape (F, m, s)."""
        return self._jacobian(joints, shared)[1]

    def lagrangian_hessian(self, joints: np.ndarray, multipliers: np.ndarray, shared=None):
        """:math:`\\sum_i \\mu_i \\nabla^2 c_i` for multipliers (F, m): the blocks
        ``(xx (F, 3J, 3J), xs (F, 3J, s), ss (F, s, s))`` in joint-major coordinates."""
        return self._hessian(joints, shared, multipliers)

    def violation(self, joints: np.ndarray, shared=None) -> np.ndarray:
        """Largest violation per frame, shape (F,), in natural units (0 when satisfied)."""
        comp = self.compiled()
        if comp.measures is not None:
            values = comp.measures(*self._inputs(joints, shared))[0]
            lo, hi = self.measure_bounds()
        else:
            values = self.residual(joints, shared)
            lo, hi = self.bounds()
        if values.shape[1] == 0:
            return np.zeros(values.shape[0])
        with np.errstate(invalid="ignore"):
            excess = np.maximum(np.maximum(lo - values, values - hi), 0.0)
            return np.where(np.isnan(values).any(axis=1), np.nan, excess.max(axis=1))


def _bone_vectors(skeleton, X):
    """Bone vectors of the (J, 3) symbolic joints, (J-1, 3), bones in skeleton order."""
    return X[skeleton.bones.tolist(), :] - X[skeleton.bone_parents.tolist(), :]


def _squared_norms(ca, b):
    return ca.sum2(b * b)


def _joint_ids(skeleton, joints, argument):
    return [skeleton.joint_index(j, argument) for j in joints]


class BoneLengths(Constraint):
    r"""Fixed bone lengths, the equalities of Eq. (2).

    .. math::

        h_j(X) = \| x_j - x_{\mathrm{parent}(j)} \|^2 - L_j^2 = 0, \qquad j = 1..J-1,

    with bones indexed by their distal joint, in increasing joint order. This is
    the class behind ``Problem(bone_lengths=...)``. Its violation is
    :math:`\max_j |\|b_j\| - L_j|`, in length units.

    Parameters
    ----------
    lengths : array_like, shape (J-1,) or (F, J-1)
        Bone lengths, in the units of the calibration; all strictly positive.
    """

    def __init__(self, lengths):
        self._raw = lengths
        self.lengths = None

    def _declare(self, problem):
        skeleton, n_frames = problem.skeleton, problem.n_frames
        L = as_float_array(self._raw, "bone_lengths", owned=True)
        nb = skeleton.n_bones
        if L.shape == (nb,):
            L = with_frames(L, n_frames)
        elif L.shape != (n_frames, nb):
            raise ProblemError(
                f"bone_lengths: expected shape ({nb},) or ({n_frames}, {nb}) (one length per bone, "
                f"bones ordered by distal joint), got {L.shape}")
        check_finite(L, "bone_lengths")
        if not (L > 0).all():
            f, k = (int(v) for v in np.argwhere(L <= 0)[0])
            raise ProblemError(
                f"bone_lengths: expected strictly positive lengths, got {L[f, k]} for bone "
                f"{skeleton.bone_names[k]!r} (index {k}" + (f", frame {f}" if n_frames > 1 else "") + ")")
        return {"frame_params": {"lengths": L}}

    def _after_bind(self, problem):
        self.lengths = self._frame_data["lengths"]

    def _subset_extra(self, frames):
        self.lengths = self._frame_data["lengths"]

    def _structure(self):
        return self.skeleton._key()

    def expression(self, X, p):
        import casadi as ca
        return _squared_norms(ca, _bone_vectors(self.skeleton, X)) - p.lengths * p.lengths

    def measure(self, X, p):
        """:math:`\\|b_j\\| - L_j`, length units."""
        import casadi as ca
        return ca.sqrt(_squared_norms(ca, _bone_vectors(self.skeleton, X))) - p.lengths

    def __repr__(self) -> str:
        return "BoneLengths()"        # no data in the name: it keys per-constraint diagnostics


class Symmetry(Constraint):
    r"""Mirrored bones have equal, unknown lengths.

    .. math::

        h_p(X) = \|b_{l(p)}\|^2 - \|b_{r(p)}\|^2 = 0 \quad \text{for each mirrored pair } p,

    measured as :math:`\|b_l\| - \|b_r\|` (length units).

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

    def _declare(self, problem):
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
        self.pairs = np.asarray(pairs, dtype=np.intp)        # structure: part of the expression
        return {}

    def _after_bind(self, problem):
        L = problem.bone_lengths
        if L is None:
            return
        skel = self.skeleton
        diff = np.abs(L[:, self.pairs[:, 0]] - L[:, self.pairs[:, 1]])
        rel = diff / np.maximum(L[:, self.pairs[:, 0]], L[:, self.pairs[:, 1]])
        if np.any(rel > 1e-9):
            f, p = (int(v) for v in np.argwhere(rel > 1e-9)[0])
            a, b = self.pairs[p]
            raise ProblemError(
                f"constraints: Symmetry contradicts bone_lengths: {skel.bone_names[a]!r} = {L[f, a]:g} and "
                f"{skel.bone_names[b]!r} = {L[f, b]:g}; expected equal mirrored lengths (or bone_lengths=None)")

    def _structure(self):
        return (self.skeleton._key(), tuple(map(tuple, self.pairs.tolist())))

    def _squares(self, X):
        import casadi as ca
        sq = _squared_norms(ca, _bone_vectors(self.skeleton, X))
        return sq[self.pairs[:, 0].tolist()], sq[self.pairs[:, 1].tolist()]

    def expression(self, X, p):
        left, right = self._squares(X)
        return left - right

    def measure(self, X, p):
        import casadi as ca
        left, right = self._squares(X)
        return ca.sqrt(left) - ca.sqrt(right)

    def __repr__(self) -> str:
        return f"Symmetry({'default pairs' if self._raw is None else list(self._raw)})"


class SharedLengths(Constraint):
    r"""One unknown length per bone, shared by every frame of a multi-frame problem.

    .. math::

        h_{fj}(X, \ell) = \|b_j^{(f)}\|^2 - \ell_j^2 = 0 \quad \text{for all frames } f,

    with the lengths :math:`\ell \in \mathbb{R}^{J-1}` as variables shared by all
    frames (``shared``). The hard, exact counterpart of aniposelib's soft length
    penalty. Needs a batched problem with at least two frames and ``bone_lengths=None``.
    Only :math:`\ell_j^2` enters, so a solver may return a negative :math:`\ell_j`: the length
    is :math:`|\ell_j|` (:meth:`lengths`, and the violation is measured against it).
    """

    def _declare(self, problem):
        if problem.bone_lengths is not None:
            raise ProblemError("constraints: SharedLengths makes the lengths unknowns; expected bone_lengths=None, "
                               "got fixed lengths")
        if not problem.batched or problem.n_frames < 2:
            raise ProblemError(f"constraints: SharedLengths needs a batched problem with at least 2 frames, "
                               f"got {problem.n_frames}")
        return {"n_shared": problem.skeleton.n_bones}

    def _structure(self):
        return self.skeleton._key()

    def expression(self, X, p):
        import casadi as ca
        return _squared_norms(ca, _bone_vectors(self.skeleton, X)) - p.shared * p.shared

    def measure(self, X, p):
        import casadi as ca
        return ca.sqrt(_squared_norms(ca, _bone_vectors(self.skeleton, X))) - ca.fabs(p.shared)

    @staticmethod
    def lengths(shared) -> np.ndarray:
        """The bone lengths of the shared variables ``shared`` (J-1,): their absolute values."""
        return np.abs(np.asarray(shared, dtype=float))

    def _lengths(self, joints, shared):
        """The shared lengths; without them, the per-bone median over frames of the joints' lengths."""
        if shared is None:
            return np.median(self.skeleton.bone_lengths(joints), axis=0)
        return np.asarray(shared, dtype=float)

    def violation(self, joints, shared=None):
        """Max over bones of ``| |b_j| - l_j |`` per frame (l: the shared lengths, or the
        per-bone median over frames when none are given), in length units."""
        return super().violation(joints, self._lengths(joints, shared))

    def spread(self, joints) -> np.ndarray:
        """Per bone, the range (max - min over frames) of its length, shape (J-1,)."""
        L = self.skeleton.bone_lengths(joints)
        return L.max(axis=0) - L.min(axis=0)

    def __repr__(self) -> str:
        return "SharedLengths()"


class JointAngle(Constraint):
    r"""The interior angle at joint b, between the segments b->a and b->c, stays within limits.

    .. math::

        \cos(\theta_{\max}) \le \frac{(x_a - x_b) \cdot (x_c - x_b)}{\|x_a - x_b\| \, \|x_c - x_b\|}
        \le \cos(\theta_{\min}),

    an inequality on the cosine (smooth wherever both segments have length), measured in
    degrees. Knee flexion, for example, is
    ``JointAngle("RHip", "RKnee", "RAnkle", min_deg=..., max_deg=180)``.

    Parameters
    ----------
    a, b, c : str or int
        Joints (names or indices); the angle is at ``b``.
    min_deg, max_deg : float
        Limits in degrees, ``0 <= min_deg <= max_deg <= 180``.
    """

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

    def _declare(self, problem):
        skel = problem.skeleton
        ids = _joint_ids(skel, self.joints_raw, "JointAngle")
        if len(set(ids)) != 3:
            raise ProblemError(f"JointAngle: expected three distinct joints, got {[skel.names[i] for i in ids]}")
        self.ids = ids
        return {}

    @property
    def name(self) -> str:
        n = self.skeleton.names if self.skeleton is not None else None
        return "-".join(n[i] for i in self.ids) if n else "-".join(map(str, self.joints_raw))

    def _structure(self):
        return (self.skeleton._key(), tuple(self.ids))

    def bounds(self):
        return np.array([np.cos(np.radians(self.max_deg))]), np.array([np.cos(np.radians(self.min_deg))])

    def measure_bounds(self):
        return np.array([self.min_deg]), np.array([self.max_deg])

    def expression(self, X, p):
        import casadi as ca
        a, b, c = self.ids
        u, v = X[a, :] - X[b, :], X[c, :] - X[b, :]
        return ca.dot(u, v) / ca.sqrt(ca.dot(u, u) * ca.dot(v, v))

    def measure(self, X, p):
        """The angle at b, degrees."""
        import casadi as ca
        return ca.acos(ca.fmin(ca.fmax(self.expression(X, p), -1.0), 1.0)) * (180.0 / np.pi)

    def angle(self, joints) -> np.ndarray:
        """The angle at b, degrees, shape (F,)."""
        return self.compiled().measures(*self._inputs(joints, None))[0][:, 0]

    def __repr__(self) -> str:
        return f"JointAngle({self.name}, {self.min_deg:g}..{self.max_deg:g} deg)"


class Expression(Constraint):
    r"""A constraint written as one CasADi expression: ``lower <= fn(X, **params) <= upper``.

    Parameters
    ----------
    fn : callable
        ``fn(X, **params)`` returns a CasADi expression (a scalar, a vector, or a matrix,
        flattened column by column) of ``X``, the (J, 3) SX symbol of one frame's joints
        (rows in skeleton order, calibration units), and of the parameters below, which
        it receives as symbols of their per-frame shape.
    lower, upper : float or array_like of shape (m,), default 0.0
        Bounds per row. ``lower == upper`` makes a row an equality; ``upper=np.inf`` (or
        ``lower=-np.inf``) a one-sided inequality.
    name : str, optional
        Used in messages and in ``Result.kkt.violations``.
    params : dict of str to array_like, optional
        Data shared by every frame (a number, a vector or a matrix each).
    frame_params : dict of str to array_like, optional
        Per-frame data: each array has a leading axis of the problem's frame count.

    Examples
    --------
    A foot on a floor plane given by a unit normal and an offset (calibration units), and
    wrists at least 200 mm apart in every frame:

    >>> import casadi as ca, numpy as np
    >>> from st_opt.constraints import Expression
    >>> floor = Expression(lambda X, n, d: ca.dot(X[3, :].T, n) - d, params={"n": [0, 1, 0], "d": 0.0},
    ...                    name="RAnkle on the floor")
    >>> apart = Expression(lambda X: ca.sumsqr(X[13, :] - X[16, :]), lower=200.0**2, upper=np.inf,
    ...                    name="wrists apart")

    A target that changes with the frame is a per-frame parameter:
    ``Expression(lambda X, y: X[0, 1] - y, frame_params={"y": heights})`` with ``heights`` of
    shape (F,).

    Notes
    -----
    Constants written into ``fn`` are part of the expression, so two Expressions differing by a
    constant are different functions (and never share a compiled solver); values passed as
    parameters are data, and compiled solvers are reused across them. The violation is measured
    in the expression's own units.
    """

    def __init__(self, fn, lower=0.0, upper=0.0, name=None, params=None, frame_params=None):
        if not callable(fn):
            raise ProblemError(f"fn: expected a callable fn(X, **params) returning a CasADi expression, got "
                               f"{describe(fn)}")
        for argument, value in (("params", params), ("frame_params", frame_params)):
            if value is not None and not isinstance(value, dict):
                raise ProblemError(f"{argument}: expected a dict of name -> array, got {describe(value)}")
        if name is not None and not isinstance(name, str):
            raise ProblemError(f"name: expected a string, got {describe(name)}")
        self.fn = fn
        self.name = name
        self._bounds_raw = (lower, upper)
        self._params_raw = dict(params or {})
        self._frame_params_raw = dict(frame_params or {})

    def _declare(self, problem):
        return {"params": self._params_raw, "frame_params": self._frame_params_raw}

    def expression(self, X, p):
        names = list(self._params_raw) + list(self._frame_params_raw)
        try:
            return self.fn(X, **{k: p[k] for k in names})
        except ProblemError:
            raise
        except Exception as exc:  # noqa: BLE001 - a user's function may fail in any way
            raise ProblemError(f"{self!r}: fn({', '.join(['X'] + names)}) failed on the symbolic joints: "
                               f"{type(exc).__name__}: {exc}") from None

    def _after_bind(self, problem):
        m = self.size()
        out = []
        for which, value in zip(("lower", "upper"), self._bounds_raw):
            arr = as_float_array(value, which)
            if arr.ndim > 1 or arr.size not in (1, m):
                raise ProblemError(f"{which}: expected a number or {m} values (one per row of the expression), "
                                   f"got shape {arr.shape}")
            if np.any(np.isnan(arr)):
                raise ProblemError(f"{which}: expected numbers or +-inf, got NaN")
            out.append(np.broadcast_to(arr.ravel(), (m,)).copy())
        lo, hi = out
        if np.any(lo > hi):
            k = int(np.argmax(lo > hi))
            raise ProblemError(f"lower, upper: expected lower <= upper, got {lo[k]:g} > {hi[k]:g} in row {k}")
        if np.any(np.isinf(lo) & np.isinf(hi) & (lo == hi)):
            raise ProblemError("lower, upper: an equality with an infinite bound cannot hold")
        self._bounds = (lo, hi)

    def bounds(self):
        self._require_bound()
        return self._bounds

    def __repr__(self) -> str:
        if self.name:
            return f"Expression({self.name!r})"
        fn = getattr(self.fn, "__name__", type(self.fn).__name__)
        return f"Expression({fn})"


class BoneLengthPrior(ObjectiveTerm):
    r"""A soft Gaussian prior on bone lengths, added to the objective.

    .. math::

        f(X) + \kappa \sum_j \left( \frac{\|b_j\| - \mu_j}{\sigma_j} \right)^2,

    for recordings where lengths are only roughly known (the paper's Total Capture case).
    :math:`\kappa` is the objective's value for a 1-pixel error in one average
    observation (:func:`st_opt.formulations.terms.pixel_value`: ``Problem.pixel_scale()`` for Eq. 4,
    the mean confidence for the pixel objective), so that a length off by
    :math:`\sigma_j` costs as much as one pixel of re-projection error in one view.

    Parameters
    ----------
    lengths : array_like, shape (J-1,) or (F, J-1)
        Prior means :math:`\mu`, calibration units.
    sigma : float or array_like of shape (J-1,)
        Prior standard deviations, calibration units, > 0.
    """

    def __init__(self, lengths, sigma):
        self._raw = (lengths, sigma)
        self.lengths = self.sigma = self.kappa = None

    def _declare(self, problem):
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
        return {"frame_params": {"lengths": mu}, "params": {"sigma": np.array(sigma)}}

    def _observation_data(self, problem):
        kappa = pixel_value(problem)
        return {"kappa": np.where(np.isfinite(kappa) & (kappa > 0), kappa, 1.0)}    # 1 in frames with no view

    def _after_bind(self, problem):
        self._subset_extra(None)

    def _subset_extra(self, frames):
        self.lengths, self.kappa = self._frame_data["lengths"], self._frame_data["kappa"]
        self.sigma = self._data["sigma"]

    def _structure(self):
        return self.skeleton._key()

    def expression(self, X, p):
        import casadi as ca
        z = (ca.sqrt(_squared_norms(ca, _bone_vectors(self.skeleton, X))) - p.lengths) / p.sigma
        return p.kappa * ca.sumsqr(z)

    def __repr__(self) -> str:
        return "BoneLengthPrior()"
