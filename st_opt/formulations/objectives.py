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

from .._validation import describe
from ..exceptions import ProblemError
from .terms import ObjectiveTerm, pixel_value

__all__ = ["AlgebraicObjective", "Algebraic", "Reprojection", "Expression", "Smoothness", "LOSSES",
           "resolve_objective", "observation_rows", "project", "pixel_residuals", "pixel_value"]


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


# -- objective terms ------------------------------------------------------------------------------


class Algebraic(ObjectiveTerm):
    r"""The algebraic objective of Eq. (4), the default, as a term.

    Written around the per-joint least-squares points :math:`\hat X_i` (``problem.reduced``),

    .. math::

        f(X) = f_{\min} + \sum_i (X_i - \hat X_i)^T H_i (X_i - \hat X_i),

    which is Eq. (4) expanded without its cancellation (the blocks :math:`H_i` carry the weak
    prior of under-observed joints, see :mod:`st_opt.formulations.reduced`). Its value,
    gradient :math:`2 H_i (X_i - \hat X_i)` and Hessian :math:`2\,\mathrm{blockdiag}(H_i)` are
    computed in closed form; the expression is what ``ipopt`` is built from. ``st``, ``newton``,
    ``sdp`` and ``lagrangian`` solve this objective only.
    """

    name = "algebraic"

    def bind(self, problem) -> "Algebraic":
        out = Algebraic()
        out.skeleton, out.n_frames = problem.skeleton, problem.n_frames
        out._problem, out._frames = problem, slice(None)
        J = problem.n_joints
        out._frame_data, out._data, out._n_shared, out._compiled = {}, {}, 0, None
        out._shapes = {"H": (J, 9), "Xhat": (J, 3), "minimum": ()}
        return out

    @property
    def bound(self) -> bool:
        return getattr(self, "_problem", None) is not None

    def subset(self, frames) -> "Algebraic":
        out = Algebraic.bind(self, self._problem)
        out._frames = np.arange(self._problem.n_frames)[self._frames][frames]
        out.n_frames = len(out._frames)
        return out

    def frame_shapes(self) -> dict:
        return dict(self._shapes)

    def _reduced(self):
        red = self._problem.reduced
        return red.H[self._frames], red.joint_minimisers[self._frames], red.minimum[self._frames]

    def frame_parameters(self, frames=slice(None)) -> np.ndarray:
        H, Xhat, fmin = self._reduced()
        n, J = H.shape[:2]
        return np.concatenate([H.reshape(n, 9 * J), Xhat.reshape(n, 3 * J), np.reshape(fmin, (n, 1))], axis=1)[frames]

    def _structure(self):
        return self.skeleton._key()

    def pixel_value(self, problem) -> np.ndarray:
        """Per frame, Eq. (4)'s value for a 1-pixel error in one average observation
        (:meth:`~st_opt.Problem.pixel_scale`), shape (F,)."""
        return problem.pixel_scale()

    def expression(self, X, p):
        import casadi as ca
        f = p.minimum
        for i in range(X.shape[0]):
            e = X[i, :].T - p.Xhat[i, :].T
            f += ca.dot(e, ca.reshape(p.H[i, :], 3, 3).T @ e)
        return f

    def value(self, joints, shared=None) -> np.ndarray:
        _, _, fmin = self._reduced()
        return fmin + self.relative_value(joints)

    def relative_value(self, joints, shared=None) -> np.ndarray:
        """:math:`\\sum_i (X_i - \\hat X_i)^T H_i (X_i - \\hat X_i)`: the objective above its minimum."""
        H, Xhat, _ = self._reduced()
        e = joints - Xhat
        return np.einsum("fja,fjab,fjb->f", e, H, e)

    def gradient(self, joints, shared=None) -> np.ndarray:
        H, Xhat, _ = self._reduced()
        return 2.0 * np.matmul(H, (joints - Xhat)[..., None])[..., 0]

    def hessian(self, joints, shared=None) -> np.ndarray:
        H, _, _ = self._reduced()
        F, J = H.shape[:2]
        out = np.zeros((F, J, 3, J, 3))
        jj = np.arange(J)
        out[:, jj, :, jj, :] = 2.0 * np.swapaxes(H, 0, 1)
        return out.reshape(F, 3 * J, 3 * J)

    def __repr__(self) -> str:
        return "Algebraic()"


def _loss_linear(ca, z):
    return z


def _loss_soft_l1(ca, z):
    return 2.0 * (ca.sqrt(1.0 + z) - 1.0)


def _loss_huber(ca, z):
    return ca.if_else(z <= 1.0, z, 2.0 * ca.sqrt(ca.fmax(z, 1.0)) - 1.0)


def _loss_cauchy(ca, z):
    return ca.log1p(z)


#: scipy.optimize.least_squares' losses :math:`\rho(z)` of a squared, scaled residual z.
LOSSES = {"linear": _loss_linear, "soft_l1": _loss_soft_l1, "huber": _loss_huber, "cauchy": _loss_cauchy}


class Reprojection(ObjectiveTerm):
    r"""The pixel re-projection error of Eq. (1), with an optional robust loss.

    .. math::

        f(X) = \sum_{i,k} w_{ik}\, s^2 \rho\!\left(\frac{d_{ik}^2}{s^2}\right), \qquad
        d_{ik} = \| \pi(P_k \tilde X_i) - x_{ik} \|,

    with :math:`\pi` the perspective division, :math:`d_{ik}` the distance in pixels between
    keypoint :math:`x_{ik}` and the projection of joint i in camera k, :math:`w_{ik}` the
    confidences and :math:`s` = ``f_scale``. The losses are those of
    ``scipy.optimize.least_squares``, applied to each observation's pixel distance:

    * ``"linear"``: :math:`\rho(z) = z` (plain Eq. 1: :math:`\sum w d^2`);
    * ``"huber"``: :math:`z` for :math:`z \le 1`, else :math:`2\sqrt z - 1` (quadratic below
      ``f_scale`` pixels, linear beyond);
    * ``"soft_l1"``: :math:`2(\sqrt{1 + z} - 1)`;
    * ``"cauchy"``: :math:`\log(1 + z)`.

    Parameters
    ----------
    loss : {"linear", "huber", "soft_l1", "cauchy"}, default "linear"
    f_scale : float, default 1.0
        The soft margin between inlier and outlier residuals, in pixels (> 0). With
        ``loss="linear"`` it has no effect.

    Notes
    -----
    Unlike Eq. (4) this objective is not a quadratic: only ``ipopt`` and ``sqp`` solve it
    (warm-started from the algebraic solution).
    """

    def __init__(self, loss: str = "linear", f_scale: float = 1.0):
        if loss not in LOSSES:
            raise ProblemError(f"loss: expected one of {sorted(LOSSES)}, got {describe(loss)}")
        if isinstance(f_scale, bool) or not isinstance(f_scale, (int, float, np.floating, np.integer)) \
                or not np.isfinite(f_scale) or f_scale <= 0:
            raise ProblemError(f"f_scale: expected a positive number of pixels, got {describe(f_scale)}")
        self.loss, self.f_scale = loss, float(f_scale)

    @property
    def name(self) -> str:
        return "reprojection" if self.loss == "linear" else f"reprojection ({self.loss}, {self.f_scale:g} px)"

    def _declare(self, problem):
        return {"params": {"f_scale": self.f_scale}}

    def _observation_data(self, problem):
        F, C, J = problem.n_frames, problem.n_cameras, problem.n_joints
        return {"P": problem.projections.reshape(F, C, 12), "x": problem.keypoints.reshape(F, C, 2 * J),
                "w": problem.confidences}

    def _structure(self):
        return (self.skeleton._key(), self.loss)

    def pixel_value(self, problem) -> np.ndarray:
        """Per frame, the term's value for a 1-pixel error in one average observation: the mean confidence
        of the observations (every loss is :math:`\rho(z) \approx z` for small z), shape (F,)."""
        w = problem.confidences
        n = np.maximum((w > 0).sum(axis=(1, 2)), 1)
        return w.sum(axis=(1, 2)) / n

    def expression(self, X, p):
        import casadi as ca
        rho = LOSSES[self.loss]
        C, J = p.w.shape
        Xh = ca.horzcat(X, ca.DM.ones(J, 1))                     # (J, 4) homogeneous joints
        s2 = p.f_scale * p.f_scale
        f = 0
        for k in range(C):
            h = ca.reshape(p.P[k, :], 4, 3).T @ Xh.T             # (3, J)
            for i in range(J):
                du = h[0, i] / h[2, i] - p.x[k, 2 * i]
                dv = h[1, i] / h[2, i] - p.x[k, 2 * i + 1]
                d2 = du * du + dv * dv
                f += p.w[k, i] * (d2 if self.loss == "linear" else s2 * rho(ca, d2 / s2))
        return f

    def __repr__(self) -> str:
        return f"Reprojection(loss={self.loss!r}, f_scale={self.f_scale:g})"


class Expression(ObjectiveTerm):
    r"""An objective term written as one CasADi expression: ``fn(X, **params)``, a scalar per frame.

    It is added to the problem's objective (``Problem(objective=[..., Expression(...)])``).

    Parameters
    ----------
    fn : callable
        ``fn(X, **params)`` returns a scalar CasADi expression of the (J, 3) joint symbol ``X`` and
        the parameters, which it receives as symbols.
    name : str, optional
    params, frame_params : dict of str to array_like, optional
        Data shared by every frame, and per-frame data (leading frame axis), as for
        :class:`st_opt.constraints.Expression`.

    Examples
    --------
    A penalty on the pelvis height above 900 mm, weighted like 1 px of error per 10 mm:

    >>> import casadi as ca
    >>> from st_opt.objectives import Expression
    >>> term = Expression(lambda X, w: w * ca.fmax(X[0, 1] - 900.0, 0) ** 2, params={"w": 1e-2})
    """

    def __init__(self, fn, name=None, params=None, frame_params=None):
        from .constraints import Expression as _ConstraintExpression
        _ConstraintExpression(fn, name=name, params=params, frame_params=frame_params)    # same validation
        self.fn, self.name = fn, name
        self._params_raw, self._frame_params_raw = dict(params or {}), dict(frame_params or {})

    def _declare(self, problem):
        return {"params": self._params_raw, "frame_params": self._frame_params_raw}

    def expression(self, X, p):
        from .constraints import Expression as _ConstraintExpression
        return _ConstraintExpression.expression(self, X, p)

    def __repr__(self) -> str:
        if self.name:
            return f"Expression({self.name!r})"
        return f"Expression({getattr(self.fn, '__name__', type(self.fn).__name__)})"


#: Coefficients of the finite differences of orders 1, 2, 3 (frames f, f+1, ...).
_DIFFERENCES = {1: (-1.0, 1.0), 2: (1.0, -2.0, 1.0), 3: (-1.0, 3.0, -3.0, 1.0)}


class Smoothness(ObjectiveTerm):
    r"""A temporal term: finite differences of the joint positions across consecutive frames, penalised.

    .. math::

        s(X) = \kappa \sum_{f} \sum_i \| w \, r^k \, \Delta^k X_i^{(f)} \|^2, \qquad
        \Delta^1 X^{(f)} = X^{(f+1)} - X^{(f)},\;
        \Delta^2 X^{(f)} = X^{(f+2)} - 2 X^{(f+1)} + X^{(f)},\; \dots

    summed over every window of k + 1 consecutive frames and every joint i, with k = ``order``
    (1: velocity, 2: acceleration, 3: jerk), w = ``weight``, r = ``rate`` (1 when not given) and
    :math:`\kappa` the objective's value for a 1-pixel error in one average observation (the median
    over the frames of :func:`pixel_value`), so that the term is in the objective's own units.

    Units of the weight: with ``rate=None``, a difference of 1 calibration unit per frame^k (1 mm per
    frame^k for a Qualisys calibration) of one joint costs as much as a ``weight``-pixel re-projection
    error in one view; with ``rate`` (frames per second), :math:`r^k \Delta^k X` is the k-th time
    derivative (mm/s, mm/s^2, mm/s^3) and ``weight`` is in pixels per unit of that derivative, the same
    smoothing at any frame rate. ``weight=0.5`` (``order=2``, no rate, mm): an acceleration of 2 mm per
    frame^2 costs as much as 1 px in one view. This is aniposelib's ``scale_smooth`` convention.

    A frame with no observation (a gap in the detections) is bridged by the term: its joints are the
    smoothest path between its neighbours, and it is flagged ``partial``. The term couples frames, so
    only solvers of whole sequences use it (``ipopt``, ``sqp``); for the closed forms a Butterworth
    filter is the post-hoc counterpart (:func:`st_opt.filters.butterworth`).

    Parameters
    ----------
    order : {1, 2, 3}, default 2
    weight : float, default 1.0
        Pixels per calibration unit per frame^order (per unit/s^order with ``rate``), > 0.
    rate : float, optional
        Frames per second; states the weight per second instead of per frame.

    Notes
    -----
    The term is a convex quadratic (its Hessian is constant). Windows are taken over the frames of the
    problem it is bound to; a subset of frames keeps only the windows it holds whole.
    """

    def __init__(self, order: int = 2, weight: float = 1.0, rate: float | None = None):
        if isinstance(order, bool) or order not in _DIFFERENCES:
            raise ProblemError(f"order: expected 1, 2 or 3 (velocity, acceleration, jerk), got {describe(order)}")
        for name, v, optional in (("weight", weight, False), ("rate", rate, True)):
            if optional and v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v) \
                    or v <= 0:
                raise ProblemError(f"{name}: expected a positive number, got {describe(v)}")
        self.order, self.weight = int(order), float(weight)
        self.rate = None if rate is None else float(rate)
        self.window = self.order + 1

    @property
    def name(self) -> str:
        return f"smoothness (order {self.order})"

    def _declare(self, problem):
        if not problem.batched or problem.n_frames < self.window:
            raise ProblemError(f"{self!r}: needs a batched problem of at least {self.window} frames (differences of "
                               f"order {self.order}), got {problem.n_frames}")
        scale = self.weight * (1.0 if self.rate is None else self.rate ** self.order)
        return {"params": {"scale": scale}}

    def _observation_data(self, problem):
        kappa = pixel_value(problem)
        good = np.isfinite(kappa) & (kappa > 0)
        value = float(np.median(kappa[good])) if good.any() else 1.0
        return {"kappa": np.full(problem.n_frames, value)}

    def _structure(self):
        return (self.skeleton._key(), self.order)

    def expression(self, X, p):
        import casadi as ca
        d = sum(c * Xa for c, Xa in zip(_DIFFERENCES[self.order], X))
        kappa = sum(p.kappa) / len(p.kappa)
        return kappa * p.scale * p.scale * ca.sumsqr(d)

    def __repr__(self) -> str:
        rate = "" if self.rate is None else f", rate={self.rate:g}"
        return f"Smoothness(order={self.order}, weight={self.weight:g}{rate})"


def resolve_objective(objective):
    """The objective terms of ``Problem(objective=...)``: a list of unbound ObjectiveTerms.

    Accepts ``"algebraic"``, ``"reprojection"``, an :class:`ObjectiveTerm`, or a sequence of them
    (summed; the first is the main term).
    """
    if isinstance(objective, str):
        key = objective.lower()
        if key == "algebraic":
            return [Algebraic()]
        if key == "reprojection":
            return [Reprojection()]
        raise ProblemError(f"objective: expected 'algebraic', 'reprojection', a term from st_opt.objectives or a "
                           f"list of them, got {objective!r}")
    if isinstance(objective, ObjectiveTerm):
        return [objective]
    if isinstance(objective, (list, tuple)) and objective:
        terms = []
        for t in objective:
            terms += resolve_objective(t)
        return terms
    raise ProblemError(f"objective: expected 'algebraic', 'reprojection', a term from st_opt.objectives or a "
                       f"non-empty list of them, got {describe(objective)}")
