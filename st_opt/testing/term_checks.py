r"""``check_constraint``: is a constraint's (or objective term's) derived numerics right?

Every term is one CasADi expression; everything else (the batched numeric residual, Jacobian,
Lagrangian Hessian, ``violation``, the cache key) is derived from it, or overridden by a subclass
with a faster formula. :func:`check_constraint` checks each derived form against an independent
evaluation, at a generic point near the problem's data, and raises ``AssertionError`` naming the
first check that fails.

The checks and their tolerances
-------------------------------
The point: the problem's per-joint least-squares points of a few frames, each coordinate moved by
Gaussian noise of 3% of the frame's length scale :math:`\ell` (its median bone length), so that no
bone, angle or residual sits at a special value; shared variables (``SharedLengths``) at the point's
median bone lengths, moved by 2%.

1. **Residual against the CasADi form.** The term's residual (objective terms: value) against the
   compiled ``casadi.Function`` called frame by frame (CasADi's own evaluator of the same
   expression, independent of the batched numpy translation and of any override). Tolerance
   :math:`10^{-9}|c| + 10^{-12}\max|c|`: the same float64 arithmetic agrees to rounding (measured
   bit-identical for the translation); a different formula for the same function differs by
   rounding of the terms, :math:`\sim\varepsilon` times their magnitude.
2. **Jacobian by central differences.** Column k of :math:`\partial c/\partial X` against
   :math:`(c(X + h e_k) - c(X - h e_k)) / 2h` with :math:`h = \varepsilon^{1/3}\ell` (about
   :math:`6\cdot10^{-6}\ell`, 1.5e-3 mm for 250 mm bones), the step that balances the truncation
   error :math:`h^2 |c'''| / 6` against the rounding error :math:`\varepsilon |c| / h`. Tolerance per
   entry: :math:`10^{-6}` of the largest entry of its row, plus :math:`100\,\varepsilon \max|c| / h`
   for rounding. For a function that curves on the length scale (:math:`|c'''| \sim |c'| / \ell^2`) the
   truncation error is :math:`\sim 6\cdot10^{-12}` of the row, so the bar leaves five decades for
   functions that curve on scales down to :math:`\ell / 300`; a wrong entry larger than
   :math:`10^{-6}` of its row is found. Shared variables: the same with
   :math:`h = \varepsilon^{1/3}\max(|s|, \ell)`.
3. **Lagrangian Hessian by central differences** of the term's own Jacobian contracted with random
   multipliers, :math:`\sum_i \mu_i \nabla c_i` (objective terms: of the gradient), with the same step
   and tolerances (rounding: :math:`100\,\varepsilon \max|\sum_i\mu_i\nabla c_i| / h`): blocks
   :math:`xx`, :math:`xs`, :math:`ss`.
4. **Violation against the residual and bounds**: ``violation`` equals
   :math:`\max_i \max(\ell_i - v_i, v_i - u_i, 0)` computed from CasADi's values of the class's
   ``measure`` and ``measure_bounds`` when it has them, else of the residual and ``bounds``
   (tolerance :math:`10^{-9}` of the largest value, plus rounding); with a measure, every row is
   violated by the measure exactly when it is by the residual (rows within :math:`10^{-9}` of a bound
   are skipped). Bounds have shape (m,) and ``lower <= upper``.
5. **Batched against frame-by-frame**: each checked frame, bound alone (``term.subset([f])``), gives
   the batch's residual, Jacobian, Hessian and violation to :math:`10^{-12}` of each row's scale.
6. **Cache key**: the key equals a fresh build's (bypassing every cache); binding the term to a problem
   with other data of the same shapes (keypoints moved by 2 px, fixed lengths 5% longer), or giving its
   parameters other values, keeps the key, and the numbers of the rebound term are those of a fresh build
   on its data; a structurally different expression (the same, times 2) gets another key.
"""

from __future__ import annotations

import copy
from contextlib import contextmanager

import numpy as np

from ..exceptions import StOptError
from ..formulations.terms import Term, _compile_term

__all__ = ["check_constraint"]

EPS = np.finfo(float).eps
#: Central-difference step, in units of the frame's length scale: eps^(1/3).
STEP = EPS ** (1.0 / 3.0)
VALUE_RTOL, VALUE_ATOL = 1e-9, 1e-12
DIFFERENCE_RTOL, ROUNDING = 1e-6, 100.0
BATCH_RTOL = 1e-12
NOISE = 0.03                      # of the length scale: the test point's distance from the data's points


class _Failure(AssertionError):
    pass


@contextmanager
def _stage(term, what):
    """Turn an exception raised by the term's own methods during a check into that check's failure."""
    try:
        yield
    except (_Failure, StOptError):
        raise
    except Exception as exc:  # noqa: BLE001 - whatever a user's subclass raises is that check's failure
        raise _Failure(f"check_constraint({term!r}): {what}: {type(exc).__name__}: {exc}") from exc


def _coordinate(names, k):
    return f"joint {names[k // 3]!r} axis {'xyz'[k % 3]}"


def _compare(got, want, tol, what, term, where):
    """Raise naming the worst entry where ``|got - want| > tol`` (NaN where the other is finite counts)."""
    tol = np.broadcast_to(tol, np.broadcast_shapes(np.shape(got), np.shape(want)))
    with np.errstate(invalid="ignore"):
        err = np.abs(got - want)
        both_nan = np.isnan(got) & np.isnan(want)
        bad = ~(err <= tol) & ~both_nan
    if bad.any():
        ratio = np.where(bad, np.where(np.isnan(err), np.inf, err / np.maximum(tol, 1e-300)), -1.0)
        idx = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        raise _Failure(f"check_constraint({term!r}): {what}: {int(bad.sum())} of {bad.size} values beyond tolerance; "
                       f"worst at {where(idx)}: got {got[idx]:.10g}, expected {want[idx]:.10g} (difference "
                       f"{err[idx]:.3g} > tolerance {tol[idx]:.3g})")
    with np.errstate(invalid="ignore", divide="ignore"):
        used = np.where(both_nan, 0.0, err / np.maximum(tol, 1e-300))
    return float(np.nanmax(used)) if used.size else 0.0


def _bound(constraint, problem):
    if constraint.bound and getattr(constraint, "n_frames", None) == problem.n_frames \
            and constraint.skeleton == problem.skeleton:
        return constraint
    return constraint.bind(problem)


def _test_point(problem, frames, n_shared, rng):
    from ..diagnostics import length_scale
    X0 = np.nan_to_num(problem.reduced.joint_minimisers[frames])
    ell = length_scale(problem, X0)[frames] if problem.bone_lengths is not None else length_scale(problem, X0)
    ell = np.where(np.isfinite(ell) & (ell > 0), ell, 1.0)
    X = X0 + rng.normal(size=X0.shape) * (NOISE * ell)[:, None, None]
    shared = None
    if n_shared:
        lengths = np.median(problem.skeleton.bone_lengths(X), axis=0)
        base = lengths if n_shared == len(lengths) else np.full(n_shared, float(np.median(ell)))
        shared = base * (1.0 + 0.02 * rng.normal(size=n_shared))
    return X, ell, shared


class _Forms:
    """The numeric forms of a bound term, as (F, m, ...) arrays whatever its kind."""

    def __init__(self, term):
        self.term = term
        self.constraint = term.kind == "constraint"

    def values(self, X, s):
        v = self.term.residual(X, s) if self.constraint else self.term.value(X, s)
        return np.asarray(v, dtype=float).reshape(len(X), -1)

    def jacobian(self, X, s):
        J = self.term.jacobian(X, s) if self.constraint else self.term.gradient(X, s)[:, None]
        return np.asarray(J, dtype=float).reshape(len(X), -1, 3 * X.shape[1])

    def shared_jacobian(self, X, s):
        return np.asarray(self.term.shared_jacobian(X, s), dtype=float) if self.constraint else None

    def hessian(self, X, s, mu):
        if self.constraint:
            return tuple(np.asarray(h, dtype=float) for h in self.term.lagrangian_hessian(X, mu, s))
        return np.asarray(self.term.hessian(X, s), dtype=float), None, None


def _casadi_values(fn, inputs, n_frames):
    """``fn`` (a casadi.Function of [x, pf, ps, s]) called frame by frame: (F, m)."""
    rows = []
    for f in range(n_frames):
        out = fn(inputs[0][f], inputs[1][f], inputs[2], inputs[3])
        rows.append(np.asarray(out, dtype=float).ravel())
    return np.array(rows)


def _check_shapes(term, forms, X, s, m, n_shared):
    F, J = X.shape[:2]
    checks = [("residual" if forms.constraint else "value", forms.term.residual(X, s) if forms.constraint
               else forms.term.value(X, s), (F, m) if forms.constraint else (F,))]
    if forms.constraint:
        checks.append(("jacobian", forms.term.jacobian(X, s), (F, m, J, 3)))
        checks.append(("shared_jacobian", forms.term.shared_jacobian(X, s), (F, m, n_shared)))
        checks.append(("violation", forms.term.violation(X, s), (F,)))
        lo, hi = term.bounds()
        checks += [("bounds()[0]", lo, (m,)), ("bounds()[1]", hi, (m,))]
    else:
        checks.append(("gradient", forms.term.gradient(X, s), (F, J, 3)))
        checks.append(("hessian", forms.term.hessian(X, s), (F, 3 * J, 3 * J)))
    for name, value, shape in checks:
        if np.shape(value) != shape:
            raise _Failure(f"check_constraint({term!r}): {name} has shape {np.shape(value)}, expected {shape}")
    if forms.constraint:
        lo, hi = (np.asarray(v, dtype=float) for v in term.bounds())
        if np.isnan(lo).any() or np.isnan(hi).any() or np.any(lo > hi):
            raise _Failure(f"check_constraint({term!r}): bounds() must be numbers or +-inf with lower <= upper, got "
                           f"lower {lo.tolist()}, upper {hi.tolist()}")


def _differences(fun, X, h):
    """Central differences over the 3J joint coordinates of ``fun``, which evaluates a stack of
    ``2 * 3J * F`` points (the term bound to the frames repeated, so that one call does them all): returns
    the differences (F, ..., 3J) with the per-frame step h (F,), and the largest |fun| met (F,)."""
    F, J, _ = X.shape
    n = 3 * J
    E = np.zeros((n, 1, F, J, 3))
    E[np.arange(n), 0, :, np.arange(n) // 3, np.arange(n) % 3] = h
    points = (X[None, None] + np.concatenate([E, -E], axis=1)).reshape(2 * n * F, J, 3)    # [k, +/-, frame]
    values = fun(points)
    values = values.reshape((n, 2, F) + values.shape[1:])
    axes = tuple(range(3, values.ndim))
    biggest = np.abs(values).max(axis=(0, 1) + axes, initial=0.0)
    step = h.reshape((F,) + (1,) * (values.ndim - 3))
    fd = (values[:, 0] - values[:, 1]) / (2.0 * step)                                   # (3J, F, ...)
    return np.moveaxis(fd, 0, -1), biggest


def _stacked(term, n_frames, n_joints):
    """The term bound to its frames repeated 2 * 3J times (the stack of :func:`_differences`)."""
    return _Forms(term.subset(np.tile(np.arange(n_frames), 2 * 3 * n_joints)))


def _shared_differences(fun, s, h):
    """Central differences of ``fun`` (s -> (F, ...)) over the shared variables: (F, ..., n_s)."""
    cols, biggest = [], 0.0
    for j in range(len(s)):
        e = np.zeros_like(s)
        e[j] = h
        plus, minus = fun(s + e), fun(s - e)
        biggest = max(biggest, float(np.abs(plus).max(initial=0.0)), float(np.abs(minus).max(initial=0.0)))
        cols.append((plus - minus) / (2.0 * h))
    return np.stack(cols, axis=-1), biggest


def _difference_tolerance(analytic, fd, biggest, h):
    """1e-6 of the largest entry of each row (last axis) plus the rounding of the differences."""
    row = np.maximum(np.abs(analytic), np.abs(fd)).max(axis=-1, keepdims=True) if analytic.size else analytic
    rounding = ROUNDING * EPS * np.asarray(biggest, dtype=float) / np.asarray(h, dtype=float)
    rounding = rounding.reshape(np.shape(rounding) + (1,) * (analytic.ndim - np.ndim(rounding)))
    return DIFFERENCE_RTOL * row + rounding


def _rebound_variants(constraint, term, problem, rng):
    """The term bound to a problem with other data of the same shapes, and the term with other parameter
    values: (label, term) pairs whose key must equal ``term``'s."""
    from ..formulations.problem import Problem
    x = problem.keypoints + rng.normal(scale=2.0, size=problem.keypoints.shape) * (problem.confidences > 0)[..., None]
    other = Problem(problem.skeleton, problem.projections, x, problem.confidences,
                    None if problem.bone_lengths is None else problem.bone_lengths * 1.05,
                    image_size=problem.image_size)
    out = [("bound to a problem with other data (keypoints moved by 2 px, fixed lengths 5% longer)",
            constraint.bind(other))]
    frame, shared = getattr(term, "_frame_data", {}) or {}, getattr(term, "_data", {}) or {}
    if frame or shared:
        changed = copy.copy(term)
        changed._frame_data = {k: np.asarray(v) * 1.1 + 0.1 for k, v in frame.items()}
        changed._data = {k: np.asarray(v) * 1.1 + 0.1 for k, v in shared.items()}
        changed._compiled = None
        out.append(("given other parameter values (x 1.1 + 0.1)", changed))
    return out


def _scaled_variant(term):
    """The same term with its expression multiplied by 2: a structurally different function."""
    base = type(term)

    class Scaled(base):
        def expression(self, X, p):
            return 2.0 * base.expression(self, X, p)
    Scaled.__name__ = Scaled.__qualname__ = f"TwiceThe{base.__name__}"
    out = object.__new__(Scaled)
    out.__dict__.update(term.__dict__)
    out._compiled = None
    return out


def check_constraint(constraint, problem, *, frames: int = 4, seed: int = 0) -> dict:
    """Check a constraint's derived numerics (see the module documentation for each check and its tolerance).

    Works for any :class:`~st_opt.constraints.Constraint` (the built-ins, ``Expression``, a user's own
    subclass, including one that overrides ``residual``, ``jacobian``, ``lagrangian_hessian`` or
    ``violation`` with its own formula) and for objective terms (``BoneLengthPrior``,
    :mod:`st_opt.objectives`), whose value, gradient and Hessian are checked the same way.

    Parameters
    ----------
    constraint : Constraint or ObjectiveTerm
        Bound to ``problem`` already, or not (it is then bound here).
    problem : Problem
        Provides the skeleton, the frames and the data. ``SharedLengths`` needs a multi-frame problem
        without fixed lengths, as always.
    frames : int, default 4
        How many frames (evenly spaced) the checks use.
    seed : int, default 0
        Seed of the test point.

    Returns
    -------
    dict
        For each check (``"residual"``, ``"jacobian"``, ``"shared_jacobian"``, ``"hessian"``,
        ``"violation"``, ``"batched"``), the largest error as a fraction of its tolerance (below 1 when
        it passes); ``"frames"``, the frames used, and ``"step"``, the difference step per frame.

    Raises
    ------
    AssertionError
        Naming the first check that fails, the worst entry, the two values and the tolerance.
    """
    from ..formulations.problem import Problem
    if not isinstance(constraint, Term):
        raise StOptError(f"constraint: expected a st_opt constraint or objective term, got {type(constraint).__name__}")
    if not isinstance(problem, Problem):
        raise StOptError(f"problem: expected a st_opt.Problem, got {type(problem).__name__}")
    rng = np.random.default_rng(seed)
    whole = _bound(constraint, problem)
    F = problem.n_frames
    idx = np.unique(np.linspace(0, F - 1, max(1, min(int(frames), F))).round().astype(int))
    term = whole if len(idx) == F else whole.subset(idx)
    forms = _Forms(term)
    comp = term.compiled()
    m, n_shared = comp.size, term.shared_size()
    names = problem.skeleton.names
    X, ell, s = _test_point(problem, idx, n_shared, rng)
    h = STEP * ell
    report = {"frames": idx.tolist(), "step": h.tolist()}
    with _stage(term, "evaluating its numeric forms"):
        _check_shapes(term, forms, X, s, m, n_shared)
    with _stage(term, "the residual against CasADi's evaluation"):
        report["residual"], inputs, want = _check_residual(term, forms, comp, X, s, idx)
    with _stage(term, "the derivatives by central differences"):
        report.update(_check_derivatives(term, forms, X, s, h, ell, idx, names, rng))
    if forms.constraint:
        with _stage(term, "the violation"):
            report["violation"] = _check_violation(term, comp, inputs, want, X, s, idx)
    with _stage(term, "batched against frame-by-frame evaluation"):
        report["batched"] = _check_batched(term, forms, X, s, report.pop("_mu"), idx)
    with _stage(term, "the cache key"):
        _check_key(constraint, term, whole, problem, rng)
    return report


def _check_residual(term, forms, comp, X, s, idx):
    """1. The residual against CasADi's own evaluation of the compiled function."""
    n = len(X)
    inputs = term._inputs(X, s)
    want = _casadi_values(comp.value_fn, inputs, n)
    got = forms.values(X, s)
    scale = np.nanmax(np.abs(want)) if want.size else 0.0
    used = _compare(got, want, VALUE_RTOL * np.abs(want) + VALUE_ATOL * scale + 1e-300,
                    "the residual differs from CasADi's evaluation of the expression", term, lambda i: f"frame {idx[i[0]]}, row {i[1]}")
    return used, inputs, want


def _check_derivatives(term, forms, X, s, h, ell, idx, names, rng):
    """2-3. The Jacobian (and shared Jacobian) and the Lagrangian Hessian by central differences."""
    report = {}
    n, J = X.shape[:2]
    m, n_shared = term.compiled().size, term.shared_size()
    jac = forms.jacobian(X, s)
    stack = _stacked(term, n, J)
    fd, biggest = _differences(lambda Y: stack.values(Y, s), X, h)
    report["jacobian"] = _compare(jac, fd, _difference_tolerance(jac, fd, biggest[:, None], h[:, None]),
                                  f"the Jacobian disagrees with central differences of the residual (step "
                                  f"{h.min():.3g}..{h.max():.3g})", term,
                                  lambda i: f"frame {idx[i[0]]}, row {i[1]}, {_coordinate(names, i[2])}")
    hs = STEP * max(float(np.abs(s).max()) if n_shared else 0.0, float(ell.max()))
    if forms.constraint and n_shared:
        js = forms.shared_jacobian(X, s)
        fds, big_s = _shared_differences(lambda v: forms.values(X, v), s, hs)
        report["shared_jacobian"] = _compare(js, fds, _difference_tolerance(js, fds, big_s, hs),
                                             f"the shared-variable Jacobian disagrees with central differences "
                                             f"(step {hs:.3g})", term,
                                             lambda i: f"frame {idx[i[0]]}, row {i[1]}, shared variable {i[2]}")

    # 3. the Lagrangian Hessian by central differences of the Jacobian
    mu = rng.normal(size=(n, m))
    Hxx, Hxs, Hss = forms.hessian(X, s, mu)
    mu_stack = np.tile(mu, (2 * 3 * J, 1))
    if forms.constraint:
        grad = lambda Y, v: np.einsum("fmn,fm->fn", forms.jacobian(Y, v), mu)
        fdh, big_h = _differences(lambda Y: np.einsum("fmn,fm->fn", stack.jacobian(Y, s), mu_stack), X, h)
    else:
        grad = lambda Y, v: forms.jacobian(Y, v)[:, 0]
        fdh, big_h = _differences(lambda Y: stack.jacobian(Y, s)[:, 0], X, h)
    report["hessian"] = _compare(Hxx, fdh, _difference_tolerance(Hxx, fdh, big_h[:, None], h[:, None]),
                                 "the Lagrangian Hessian disagrees with central differences of the Jacobian"
                                 if forms.constraint else "the Hessian disagrees with central differences of the "
                                 "gradient", term,
                                 lambda i: f"frame {idx[i[0]]}, {_coordinate(names, i[1])} x {_coordinate(names, i[2])}")
    if forms.constraint and n_shared:
        fdx, big_x = _shared_differences(lambda v: grad(X, v), s, hs)
        _compare(Hxs, fdx, _difference_tolerance(Hxs, fdx, big_x, hs), "the mixed (joints x shared) block of the "
                 "Lagrangian Hessian disagrees with central differences", term,
                 lambda i: f"frame {idx[i[0]]}, {_coordinate(names, i[1])} x shared variable {i[2]}")
        gs = lambda v: np.einsum("fms,fm->fs", forms.shared_jacobian(X, v), mu)
        fdss, big_ss = _shared_differences(gs, s, hs)
        _compare(Hss, fdss, _difference_tolerance(Hss, fdss, big_ss, hs), "the shared block of the Lagrangian "
                 "Hessian disagrees with central differences", term,
                 lambda i: f"frame {idx[i[0]]}, shared variables {i[1]} x {i[2]}")
    report["_mu"] = mu
    return report


def _excess(values, lo, hi):
    with np.errstate(invalid="ignore"):
        return np.maximum(np.maximum(lo - values, values - hi), 0.0)


def _near(values, lo, hi, scale):
    """Entries within 1e-9 of ``scale`` of a bound."""
    with np.errstate(invalid="ignore"):
        return np.minimum(np.abs(values - lo), np.abs(values - hi)) <= 1e-9 * scale


def _check_violation(term, comp, inputs, residual, X, s, idx):
    n = len(X)
    v = np.asarray(term.violation(X, s), dtype=float)
    lo, hi = (np.asarray(b, dtype=float) for b in term.bounds())
    if comp.measure_fn is not None:
        values = _casadi_values(comp.measure_fn, inputs, n)
        mlo, mhi = (np.asarray(b, dtype=float) for b in term.measure_bounds())
        if mlo.shape != values.shape[1:] or mhi.shape != values.shape[1:] or np.any(mlo > mhi):
            raise _Failure(f"check_constraint({term!r}): measure_bounds() must have shape {values.shape[1:]} with "
                           f"lower <= upper, got {mlo.tolist()}, {mhi.tolist()}")
        excess = _excess(values, mlo, mhi)
        # the measure must say "violated" exactly where the residual does (rows within 1e-9 of a bound skipped)
        r_scale = np.nanmax(np.abs(residual)) if residual.size else 0.0
        m_scale = np.nanmax(np.abs(values)) if values.size else 0.0
        clear = ~_near(residual, lo, hi, r_scale) & ~_near(values, mlo, mhi, m_scale)
        r_ex = _excess(residual, lo, hi)
        disagree = clear & ((r_ex > 0) != (excess > 0))
        if disagree.any():
            f, i = (int(k) for k in np.argwhere(disagree)[0])
            raise _Failure(f"check_constraint({term!r}): the measure and the residual disagree on whether row {i} of "
                           f"frame {idx[f]} is violated: residual {residual[f, i]:.6g} in [{lo[i]:g}, {hi[i]:g}], "
                           f"measure {values[f, i]:.6g} in [{mlo[i]:g}, {mhi[i]:g}] (measure_bounds() do not match "
                           f"bounds()?)")
        scale = m_scale
    else:
        excess, scale = _excess(residual, lo, hi), (np.nanmax(np.abs(residual)) if residual.size else 0.0)
    expected = excess.max(axis=1) if excess.shape[1] else np.zeros(n)
    if np.any(v < 0):
        raise _Failure(f"check_constraint({term!r}): violation() is negative ({v.min():.3g}); expected >= 0")
    return _compare(v, expected, VALUE_RTOL * scale + VALUE_ATOL * scale + 1e-300,
                    "violation() differs from the excess of " + ("the measure over measure_bounds()"
                                                               if comp.measure_fn is not None else
                                                               "the residual over bounds()"), term,
                    lambda i: f"frame {idx[i[0]]}")


def _check_batched(term, forms, X, s, mu, idx):
    worst = 0.0
    values, jac, Hb = forms.values(X, s), forms.jacobian(X, s), forms.hessian(X, s, mu)
    violation = np.asarray(term.violation(X, s))[:, None] if forms.constraint else None
    for k in range(len(X)):
        single = _Forms(term.subset(np.array([k])))
        one = X[k:k + 1]
        pairs = [("residual" if forms.constraint else "value", values[k:k + 1], single.values(one, s)),
                 ("jacobian" if forms.constraint else "gradient", jac[k:k + 1], single.jacobian(one, s))]
        Hs = single.hessian(one, s, mu[k:k + 1])
        pairs += [("Hessian" if i == 0 else f"Hessian block {('xx', 'xs', 'ss')[i]}", b[k:k + 1], a)
                  for i, (b, a) in enumerate(zip(Hb, Hs)) if b is not None]
        if forms.constraint:
            pairs.append(("violation", violation[k:k + 1], np.asarray(single.term.violation(one, s))[:, None]))
        for what, batch, alone in pairs:
            if batch.shape != alone.shape:
                raise _Failure(f"check_constraint({term!r}): the {what} of frame {idx[k]} alone has shape "
                               f"{alone.shape}, in the batch {batch.shape}")
            flat_b, flat_a = batch.reshape(1, -1), alone.reshape(1, -1)
            scale = np.nanmax(np.abs(flat_b)) if flat_b.size else 0.0
            worst = max(worst, _compare(flat_a, flat_b, BATCH_RTOL * scale + 1e-300,
                                        f"the {what} of frame {idx[k]} bound alone differs from the batch's", term,
                                        lambda i: f"entry {i[1]}"))
    return worst


def _check_key(constraint, term, whole, problem, rng):
    key = term.key()
    if not isinstance(key, str) or not key:
        raise _Failure(f"check_constraint({term!r}): key() must be a non-empty string, got {key!r}")
    fresh = _compile_term(term)
    if fresh.key != key:
        raise _Failure(f"check_constraint({term!r}): key() differs from the key of the expression built afresh: the "
                       f"compiled form found for this term (through _structure() or key()) is not its expression")
    for label, variant in _rebound_variants(constraint, term, problem, rng):
        if variant.key() != key:
            raise _Failure(f"check_constraint({term!r}): the cache key changed when the term was {label}: data must "
                           f"enter the expression as parameters (params= / frame_params= / _declare), never as "
                           f"constants")
        built = _compile_term(variant)
        if built.key != key:
            raise _Failure(f"check_constraint({term!r}): the expression built afresh changed when the term was "
                           f"{label}: data must enter it as parameters, never as constants")
        Xv, _, sv = _test_point(problem, np.arange(min(2, problem.n_frames)), variant.shared_size(), rng)
        sub = variant.subset(np.arange(len(Xv))) if variant.n_frames != len(Xv) else variant
        inputs = sub._inputs(Xv, sv)
        cached = sub.compiled().values(*inputs)[0]
        direct = _casadi_values(built.value_fn, inputs, len(Xv))
        scale = np.nanmax(np.abs(direct)) if direct.size else 0.0
        _compare(cached, direct, VALUE_RTOL * np.abs(direct) + VALUE_ATOL * scale + 1e-300,
                 f"when {label}, the cached compiled form computes something else than the term's expression", term,
                 lambda i: f"frame {i[0]}, row {i[1]}")
    if _scaled_variant(term).key() == key:
        raise _Failure(f"check_constraint({term!r}): a structurally different expression (the same times 2) gets the "
                       f"same cache key: the key must come from the expression graph (st_opt.formulations.terms)")
