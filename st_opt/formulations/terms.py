r"""Terms: constraints and objective terms, each written once as an expression of one frame's joints.

A term is one CasADi expression of a frame's joints :math:`X` (a ``(J, 3)`` SX symbol,
rows in skeleton order, calibration units) and of its *data*, which enters as
parameters:

* per-frame data (``frame_params``: arrays with a leading frame axis), and
* data shared by all frames (``params``),

plus, for terms that couple frames through unknowns common to all of them
(``SharedLengths``), *shared variables* (``p.shared``).

An objective term may also couple *consecutive* frames (``Smoothness``): its ``window`` is
k > 1, its expression takes the joints of k consecutive frames (``X`` is then a list of k
(J, 3) symbols, frames f..f+k-1, and each per-frame parameter a list of k symbols) and it
is evaluated for every window of the sequence; the term is the sum over windows. Its
gradient is scattered over the frames each window touches, its Hessian is block-banded
(:meth:`ObjectiveTerm.hessian_band`: frame f with f+d, d < k). A window is used only when
its frames are consecutive frames of the problem the term was bound to (a subset keeps the
windows it holds whole).

From that one expression the library derives everything a solver or a diagnostic needs:

* numeric values, Jacobians and Lagrangian Hessians, batched over frames
  (:mod:`st_opt.formulations._compile`: the expression's instructions run on rows of
  frames, never in a Python loop per frame);
* the CasADi form an NLP is built from (``ipopt``);
* ``violation`` (constraints);
* a structural cache key (:meth:`Term.key`), computed from the expression graph and the
  parameter shapes: two terms share a compiled solver exactly when they are the same
  function of parameters of the same shapes. Data values never enter the key, because
  they are parameters of the compiled problems.

Subclasses state ``expression`` and the data it needs (``_declare``); solvers with
special structure recognise some classes (``st`` and ``newton`` recognise
:class:`~st_opt.formulations.constraints.BoneLengths`) and keep their fast paths, and a
subclass may override a numeric method with a faster exact one (the built-ins do where
it pays), which the testing tools check against the derived form.

Shapes: joints ``(F, J, 3)``; a constraint's residual ``(F, m)``, its Jacobian
``(F, m, J, 3)``; an objective term's value ``(F,)``, gradient ``(F, J, 3)``, Hessian
``(F, 3J, 3J)`` (joint-major coordinates ``3 i + axis``); shared variables ``(s,)``. For a
window term, ``value`` gives each window's value at its first frame, ``gradient`` the
gradient of the whole sum with respect to each frame's joints, ``hessian`` the diagonal
blocks of the whole Hessian (frame f with itself) and ``hessian_band`` every block.
"""

from __future__ import annotations

import copy
import keyword
import threading
from types import SimpleNamespace

import numpy as np

from .._validation import as_float_array, describe
from ..exceptions import ProblemError

__all__ = ["Term", "ObjectiveTerm", "Compiled", "Parameters", "pixel_value"]


class Parameters(SimpleNamespace):
    """The symbols a term's expression receives: data by name, and ``shared`` for shared variables.

    Attribute access (``p.normal``) and item access (``p["normal"]``) both work.
    """

    def __getitem__(self, name):
        return getattr(self, name)


def _check_data_name(name, argument):
    if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name) or name == "shared":
        raise ProblemError(f"{argument}: expected parameter names that are Python identifiers (not 'shared'), "
                           f"got {name!r}")


def _parameter_shape(shape, name, argument):
    if len(shape) > 2:
        raise ProblemError(f"{argument}: parameter {name!r} has shape {shape}; expected a number, a vector or a "
                           f"matrix per {'frame' if argument == 'frame_params' else 'problem'} (at most 2 axes)")
    return tuple(int(s) for s in shape)


def _symbol(ca, flat, offset, shape):
    """The slice of a flat SX vector holding one parameter, shaped (row-major, as numpy ravels)."""
    n = int(np.prod(shape)) if shape else 1
    v = flat[offset:offset + n]
    if len(shape) == 2:
        v = ca.reshape(v, shape[1], shape[0]).T
    return v, offset + n


class Compiled:
    """One term's expression, compiled once per structure: CasADi functions and their batched forms.

    Built by :meth:`Term.compiled`. Inputs of every function are ``x`` (3J: the joints, joint-major;
    3J k for a window of k frames, frame after frame), ``pf`` (the per-frame data, flattened; k
    frames' after one another for a window), ``ps`` (the shared data, flattened) and ``s`` (the
    shared variables); Hessians of constraints also take the multipliers ``mu`` (m).
    """

    def __init__(self, value_fn, measure_fn, n_joints, kind, key, window=1):
        self.value_fn = value_fn            # [x, pf, ps, s] -> [g]  (objective: a scalar)
        self.measure_fn = measure_fn        # [x, pf, ps, s] -> [natural-units measure] or None
        self.n_joints = n_joints
        self.window = window                # consecutive frames the expression sees (x: 3J * window)
        self.kind = kind
        self.key = key
        self.size = int(value_fn.size1_out(0))
        self.n_shared = int(value_fn.nnz_in(3))
        self._lock = threading.Lock()
        self._cache: dict = {}

    def _get(self, name, build):
        with self._lock:
            if name not in self._cache:
                self._cache[name] = build()
            return self._cache[name]

    def symbolic(self, x, pf, ps, s):
        """The expression at CasADi arguments (for building NLPs): a column (m x 1)."""
        return self.value_fn(x, pf, ps, s)

    # -- derived functions (built on first use) ---------------------------------------
    def _sym(self):
        import casadi as ca
        f = self.value_fn
        return (ca.SX.sym("x", f.nnz_in(0)), ca.SX.sym("pf", f.nnz_in(1)), ca.SX.sym("ps", f.nnz_in(2)),
                ca.SX.sym("s", f.nnz_in(3)))

    @property
    def values(self):
        from ._compile import batched
        return self._get("values", lambda: batched(self.value_fn))

    @property
    def measures(self):
        from ._compile import batched
        return self._get("measures", lambda: None if self.measure_fn is None else batched(self.measure_fn))

    @property
    def jacobians(self):
        """Batched ``[d g / d x, d g / d s]`` (objective terms: the gradient rows)."""
        def build():
            import casadi as ca
            from ._compile import batched
            x, pf, ps, s = self._sym()
            g = self.value_fn(x, pf, ps, s)
            return batched(ca.Function("jacobian", [x, pf, ps, s], [ca.jacobian(g, x), ca.jacobian(g, s)]))
        return self._get("jacobians", build)

    @property
    def hessians(self):
        """Batched ``[H_xx, H_xs, H_ss]``: of ``mu^T g`` for constraints (inputs end with ``mu``), of g for
        objective terms."""
        def build():
            import casadi as ca
            from ._compile import batched
            x, pf, ps, s = self._sym()
            g = self.value_fn(x, pf, ps, s)
            inputs = [x, pf, ps, s]
            if self.kind == "constraint":
                mu = ca.SX.sym("mu", self.size)
                g = ca.dot(mu, g)
                inputs.append(mu)
            z = ca.vertcat(x, s)
            H, _ = ca.hessian(g, z)
            n = x.shape[0]
            return batched(ca.Function("hessian", inputs, [H[:n, :n], H[:n, n:], H[n:, n:]]))
        return self._get("hessians", build)


_COMPILED: dict[str, Compiled] = {}           # structural key -> compiled form
_KNOWN: dict[tuple, Compiled] = {}            # built-in structure descriptions -> compiled form
_COMPILED_LOCK = threading.Lock()


class Term:
    """Base class of constraints and objective terms (see the module documentation).

    A subclass implements :meth:`expression` and, when it needs data, ``_declare``; a bound
    copy (:meth:`bind`) holds the data of a problem's frames.
    """

    #: ``"constraint"`` or ``"objective"``.
    kind = "constraint"
    #: True for objective terms added to a problem's objective (``BoneLengthPrior``).
    soft = False
    #: Consecutive frames one evaluation of the expression sees: 1 for a term of one frame, k > 1 for a
    #: temporal objective term (see the module documentation).
    window = 1

    # -- what a subclass states ----------------------------------------------------------
    def expression(self, X, p):
        """The term for one frame: a CasADi expression of the (J, 3) joints ``X`` and the parameters ``p``
        (:class:`Parameters`). Constraints may return a scalar, a vector or a matrix (flattened column by
        column); objective terms return a scalar. With ``window = k > 1``, ``X`` is a list of k (J, 3)
        symbols (consecutive frames) and each per-frame parameter a list of k symbols."""
        raise NotImplementedError

    def _declare(self, problem) -> dict:
        """The term's data for ``problem``: ``{"frame_params": {...}, "params": {...}, "n_shared": int}``
        (all optional). Per-frame arrays have a leading axis of ``problem.n_frames``."""
        return {}

    def _structure(self):
        """A hashable description of what the expression is, besides the parameter shapes, or None.

        Built-in classes whose expression is fixed by a few attributes (the skeleton, joint ids, pairs)
        return them, so that binding another instance finds the compiled form without building the
        expression again; None (the default, and for ``Expression``) builds it, and the structural key of
        the built expression decides what is shared."""
        return None

    def _observation_data(self, problem) -> dict:
        """Per-frame data the term reads from the problem's observations (keypoints, confidences,
        cameras), recomputed whenever the term is carried over to a problem with other observations."""
        return {}

    # -- binding --------------------------------------------------------------------------
    def bind(self, problem) -> "Term":
        """A copy holding the data for ``problem``'s frames (validated), ready for the solvers."""
        out = copy.copy(self)
        out.skeleton, out.n_frames = problem.skeleton, problem.n_frames
        window = out.window
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
            raise ProblemError(f"{out!r}: window: expected a positive number of consecutive frames, got {window!r}")
        if window > 1 and out.kind != "objective":
            raise ProblemError(f"{out!r}: a term of {window} consecutive frames must be an objective term; "
                               f"constraints take one frame's joints")
        out._origin = np.arange(problem.n_frames)      # frame numbers: which windows are whole
        declared = out._declare(problem) or {}
        frame = {}
        given = dict(declared.get("frame_params") or {})
        given.update(out._observation_data(problem))
        for name, value in given.items():
            _check_data_name(name, "frame_params")
            arr = as_float_array(value, f"frame_params[{name!r}]")
            if arr.ndim == 0 or arr.shape[0] != problem.n_frames:
                raise ProblemError(f"frame_params[{name!r}]: expected a leading frame axis of {problem.n_frames}, got "
                                   f"shape {arr.shape}")
            _parameter_shape(arr.shape[1:], name, "frame_params")
            frame[name] = arr
        shared = {}
        for name, value in (declared.get("params") or {}).items():
            _check_data_name(name, "params")
            if name in frame:
                raise ProblemError(f"params: {name!r} is also a per-frame parameter; expected distinct names")
            arr = as_float_array(value, f"params[{name!r}]")
            _parameter_shape(arr.shape, name, "params")
            shared[name] = arr
        for name, arr in list(frame.items()) + list(shared.items()):
            if not np.isfinite(arr).all():
                raise ProblemError(f"{'frame_params' if name in frame else 'params'}[{name!r}]: expected finite "
                                   f"values, got {describe(arr)}")
        out._frame_data, out._data = frame, shared
        out._n_shared = int(declared.get("n_shared", 0))
        if window > 1 and out._n_shared:
            raise ProblemError(f"{out!r}: a term of {window} consecutive frames cannot introduce shared variables")
        out._compiled = None
        out.compiled()                     # build the expression now: errors in it surface at binding
        out._after_bind(problem)
        return out

    def _after_bind(self, problem) -> None:
        """Hook for subclasses: checks that need the bound data."""

    def __getstate__(self):
        # The compiled form holds CasADi functions and locks: it is rebuilt (from the structure cache) after
        # unpickling, for example on a Dask worker.
        state = dict(self.__dict__)
        if "_compiled" in state:
            state["_compiled"] = None
        return state

    def __copy__(self):
        # copy.copy would go through __getstate__ and drop the compiled form: a copy shares it.
        out = object.__new__(type(self))
        out.__dict__.update(self.__dict__)
        return out

    def _refreshed(self, problem) -> "Term":
        """This bound term carried over to ``problem`` (same frames): its observation data re-read."""
        extra = self._observation_data(problem)
        if not extra:
            return self
        out = copy.copy(self)
        out._frame_data = {**self._frame_data, **{k: np.asarray(v, dtype=float) for k, v in extra.items()}}
        out._subset_extra(slice(None))
        return out

    @property
    def bound(self) -> bool:
        return getattr(self, "_frame_data", None) is not None

    def _require_bound(self):
        if not self.bound:
            raise ProblemError(f"{self!r}: not bound to a problem; pass it to st_opt.Problem(...) first")

    def subset(self, frames) -> "Term":
        """The bound term restricted to ``frames`` (a slice, indices or a mask)."""
        self._require_bound()
        out = copy.copy(self)
        out._frame_data = {k: v[frames] for k, v in self._frame_data.items()}
        out.n_frames = (len(np.arange(self.n_frames)[frames]))
        if getattr(self, "_origin", None) is not None:
            out._origin = np.atleast_1d(self._origin[frames])
        out._subset_extra(frames)
        return out

    def _subset_extra(self, frames) -> None:
        """Hook for subclasses that keep per-frame attributes of their own."""

    # -- structure --------------------------------------------------------------------------
    def shared_size(self) -> int:
        """Number of variables shared by all frames that this term introduces."""
        return getattr(self, "_n_shared", 0) if self.bound else 0

    def compiled(self) -> Compiled:
        """The compiled form of the bound term (cached by structure, see :meth:`key`)."""
        self._require_bound()
        if self._compiled is None:
            structure = self._structure()
            if structure is None:
                self._compiled = _compile_term(self)
            else:
                known = (type(self), structure, self.skeleton.n_joints, tuple(self.frame_shapes().items()),
                         tuple(self.shared_shapes().items()), self.shared_size(), self.window)
                with _COMPILED_LOCK:
                    comp = _KNOWN.get(known)
                if comp is None:
                    comp = _compile_term(self)
                    with _COMPILED_LOCK:
                        _KNOWN[known] = comp
                self._compiled = comp
        return self._compiled

    def key(self) -> str:
        """What the term computes, for caching compiled solvers: a hash of its expression graph and its
        parameter shapes (never of data values, which are parameters)."""
        return self.compiled().key

    def frame_shapes(self) -> dict:
        return {k: v.shape[1:] for k, v in self._frame_data.items()}

    def shared_shapes(self) -> dict:
        return {k: v.shape for k, v in self._data.items()}

    # -- data as flat parameter vectors ------------------------------------------------------
    def frame_parameters(self, frames=slice(None)) -> np.ndarray:
        """Per-frame data of ``frames`` flattened in declaration order, shape (F', n_pf)."""
        self._require_bound()
        n = len(np.arange(self.n_frames)[frames])
        parts = [v[frames].reshape(n, int(np.prod(v.shape[1:]))) for v in self._frame_data.values()]
        return np.concatenate(parts, axis=1) if parts else np.zeros((n, 0))

    def shared_parameters(self) -> np.ndarray:
        """Shared data flattened in declaration order, shape (n_ps,)."""
        self._require_bound()
        parts = [np.ravel(v) for v in self._data.values()]
        return np.concatenate(parts) if parts else np.zeros(0)

    # -- windows of consecutive frames ---------------------------------------------------------
    def window_starts(self) -> np.ndarray:
        """First frames of the windows the term sums over: every ``f`` whose frames ``f .. f+k-1`` are
        consecutive frames of the problem the term was bound to, shape (W,) (all frames for k = 1)."""
        self._require_bound()
        k = self.window
        origin = getattr(self, "_origin", None)
        if origin is None:
            origin = np.arange(self.n_frames)
        if k == 1:
            return np.arange(self.n_frames)
        n = self.n_frames - k + 1
        if n <= 0:
            return np.zeros(0, dtype=np.intp)
        steps = np.stack([origin[a:a + n] - origin[:n] for a in range(k)])          # (k, n)
        return np.flatnonzero(np.all(steps == np.arange(k)[:, None], axis=0))

    def _window_rows(self, rows: np.ndarray, starts: np.ndarray) -> np.ndarray:
        """Per-frame rows (F, n) stacked over each window: (W, k n), frame after frame."""
        return np.concatenate([rows[starts + a] for a in range(self.window)], axis=1)

    def _inputs(self, joints, shared):
        joints = np.asarray(joints, dtype=float)
        F = joints.shape[0]
        if F != self.n_frames:
            raise ProblemError(f"{self!r}: joints for {F} frames, but the term is bound to {self.n_frames}")
        s = np.zeros(0) if shared is None else np.asarray(shared, dtype=float).ravel()
        if self.shared_size() and s.size != self.shared_size():
            raise ProblemError(f"{self!r}: expected {self.shared_size()} shared values, got {s.size}")
        return [joints.reshape(F, 3 * self.skeleton.n_joints), self.frame_parameters(), self.shared_parameters(),
                s if self.shared_size() else np.zeros(0)]

    def _windowed(self, inputs):
        """The inputs of the windows (W rows) and their first frames, for a window term."""
        starts = self.window_starts()
        x, pf = inputs[0], inputs[1]
        return [self._window_rows(x, starts), self._window_rows(pf, starts)] + inputs[2:], starts

    # -- derived numeric forms ----------------------------------------------------------------
    def _values(self, joints, shared=None) -> np.ndarray:
        """The expression at every frame, shape (F, m) (a window term: each window's value at its first frame)."""
        inputs = self._inputs(joints, shared)
        if self.window == 1:
            return self.compiled().values(*inputs)[0]
        rows, starts = self._windowed(inputs)
        out = np.zeros((self.n_frames, 1))
        if starts.size:
            out[starts] = self.compiled().values(*rows)[0]
        return out

    def _jacobian(self, joints, shared=None):
        """``(d/dX (F, m, J, 3), d/ds (F, m, s))`` of the expression (a window term: of the sum over windows,
        with respect to each frame's joints)."""
        comp = self.compiled()
        inputs = self._inputs(joints, shared)
        F = inputs[0].shape[0]
        if self.window == 1:
            jx, js = comp.jacobians(*inputs)
            dx = comp.jacobians.dense(jx, 0).reshape(F, comp.size, comp.n_joints, 3)
            return dx, comp.jacobians.dense(js, 1)
        rows, starts = self._windowed(inputs)
        n = 3 * comp.n_joints
        grad = np.zeros((F, n))
        if starts.size:
            gw = comp.jacobians.dense(comp.jacobians(*rows)[0], 0)[:, 0]            # (W, k n)
            for a in range(self.window):
                np.add.at(grad, starts + a, gw[:, a * n:(a + 1) * n])
        return grad.reshape(F, 1, comp.n_joints, 3), np.zeros((F, 1, 0))

    def _hessian(self, joints, shared=None, multipliers=None):
        """``(H_xx (F, 3J, 3J), H_xs (F, 3J, s), H_ss (F, s, s))`` of the expression (constraints:
        of ``multipliers^T g``; a window term: the diagonal blocks of its whole Hessian)."""
        comp = self.compiled()
        if self.window > 1:
            F, n = self.n_frames, 3 * comp.n_joints
            return self.hessian_band(joints)[0], np.zeros((F, n, 0)), np.zeros((F, 0, 0))
        inputs = self._inputs(joints, shared)
        if comp.kind == "constraint":
            inputs.append(np.asarray(multipliers, dtype=float).reshape(inputs[0].shape[0], comp.size))
        h = comp.hessians(*inputs)
        return tuple(comp.hessians.dense(v, k) for k, v in enumerate(h))

    def hessian_band(self, joints, shared=None) -> list:
        """Every block of the Hessian of an objective term (with respect to the joints): a list over
        d = 0 .. window-1 of arrays (F - d, 3J, 3J), element f the block of frame f (rows) with frame f + d
        (columns). For a one-frame term, the list holds the Hessian alone."""
        comp = self.compiled()
        if self.window == 1:
            return [self._hessian(joints, shared)[0]]
        k, F, n = self.window, self.n_frames, 3 * comp.n_joints
        bands = [np.zeros((max(F - d, 0), n, n)) for d in range(k)]
        rows, starts = self._windowed(self._inputs(joints, shared))
        if not starts.size:
            return bands
        values = comp.hessians(*rows)[0]                                              # (W, nnz)
        r, c, _ = comp.hessians.patterns[0]
        a, b = r // n, c // n
        for i in range(k):
            for j in range(i, k):
                sel = np.flatnonzero((a == i) & (b == j))
                if sel.size:
                    bands[j - i][(starts + i)[:, None], (r[sel] % n)[None], (c[sel] % n)[None]] += values[:, sel]
        return bands

    def hessian_patterns(self) -> list:
        """The structural non-zeros of :meth:`hessian_band`'s blocks: a list over d of (3J, 3J) bool."""
        comp = self.compiled()
        n, k = 3 * comp.n_joints, self.window
        r, c, _ = comp.hessians.patterns[0]
        out = [np.zeros((n, n), dtype=bool) for _ in range(k)]
        for rr, cc in zip(r, c):
            a, b = rr // n, cc // n
            if b >= a:
                out[b - a][rr % n, cc % n] = True
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def _compile_term(term) -> Compiled:
    import casadi as ca
    from ._compile import structural_key
    J = term.skeleton.n_joints
    k = int(term.window)
    frame_shapes, shared_shapes = term.frame_shapes(), term.shared_shapes()
    n_pf = sum(int(np.prod(s)) if s else 1 for s in frame_shapes.values())
    n_ps = sum(int(np.prod(s)) if s else 1 for s in shared_shapes.values())
    x = ca.SX.sym("x", 3 * J * k)
    pf, ps = ca.SX.sym("pf", n_pf * k), ca.SX.sym("ps", n_ps)
    s = ca.SX.sym("s", term.shared_size())
    symbols = {}
    for a in range(k):                               # a window: frame a's data after frame a-1's
        offset = a * n_pf
        for name, shape in frame_shapes.items():
            symbols.setdefault(name, []).append(None)
            symbols[name][a], offset = _symbol(ca, pf, offset, shape)
    if k == 1:
        symbols = {name: v[0] for name, v in symbols.items()}
    offset = 0
    for name, shape in shared_shapes.items():
        symbols[name], offset = _symbol(ca, ps, offset, shape)
    p = Parameters(**symbols, shared=s)
    frames = [ca.reshape(x[3 * J * a:3 * J * (a + 1)], 3, J).T for a in range(k)]
    X = frames[0] if k == 1 else frames
    try:
        expr = term.expression(X, p)
    except NotImplementedError:
        raise ProblemError(f"{term!r}: a {type(term).__mro__[1].__name__} subclass must define expression(X, p), "
                           f"the CasADi expression of one frame's (J, 3) joints X and its parameters p") from None
    g = _as_column(ca, expr, term, "expression")
    if term.kind == "objective" and g.numel() != 1:
        raise ProblemError(f"{term!r}: an objective term must be a scalar expression, got {g.numel()} values")
    measure = getattr(term, "measure", None)
    m_expr = None
    if measure is not None:
        m_expr = _as_column(ca, measure(X, p), term, "measure")
        if m_expr.numel() != g.numel():
            raise ProblemError(f"{term!r}: measure() has {m_expr.numel()} rows, the expression {g.numel()}")
    value_fn = _function(ca, "value", [x, pf, ps, s], g, term)
    measure_fn = None if m_expr is None else _function(ca, "measure", [x, pf, ps, s], m_expr, term)
    key = structural_key(value_fn, term.kind, J, tuple(frame_shapes.values()), tuple(shared_shapes.values()),
                         term.shared_size(), None if measure_fn is None else structural_key(measure_fn), k)
    with _COMPILED_LOCK:
        comp = _COMPILED.get(key)
        if comp is None:
            comp = _COMPILED[key] = Compiled(value_fn, measure_fn, J, term.kind, key, k)
    return comp


def _as_column(ca, value, term, what):
    if isinstance(value, (ca.MX,)):
        raise ProblemError(f"{term!r}: {what} must be built from the SX symbols it receives, got an MX expression")
    try:
        value = ca.SX(value) if not isinstance(value, ca.SX) else value
    except Exception as exc:  # noqa: BLE001 - any non-expression
        raise ProblemError(f"{term!r}: {what} must return a CasADi expression (or numbers), got "
                           f"{type(value).__name__}: {exc}") from None
    return ca.vec(ca.densify(value))


def _function(ca, name, inputs, output, term):
    """A CasADi function of the term's symbols; a free symbol (one the user created instead of declaring
    a parameter) is a ProblemError naming the way out."""
    try:
        return ca.Function(name, inputs, [output])
    except RuntimeError as exc:
        raise ProblemError(f"{term!r}: the expression uses symbols that are neither the joints nor declared "
                           f"parameters ({str(exc).strip().splitlines()[0][:200]}); pass data through params= or "
                           f"frame_params=") from None


class ObjectiveTerm(Term):
    """A term of the objective: a scalar expression per frame, summed over frames and terms."""

    kind = "objective"
    soft = True

    def value(self, joints, shared=None) -> np.ndarray:
        """The term per frame, shape (F,)."""
        return self._values(joints, shared)[:, 0]

    def gradient(self, joints, shared=None) -> np.ndarray:
        """Gradient with respect to the joints, shape (F, J, 3)."""
        dx, _ = self._jacobian(joints, shared)
        return dx[:, 0]

    def hessian(self, joints, shared=None) -> np.ndarray:
        """Hessian with respect to the joints, shape (F, 3J, 3J)."""
        return self._hessian(joints, shared)[0]

    def relative_value(self, joints, shared=None) -> np.ndarray:
        """The term up to a constant per frame, computed without cancellation where a subclass knows
        how (``Algebraic`` drops its large constant minimum); line searches compare these."""
        return self.value(joints, shared)


def pixel_value(problem) -> np.ndarray:
    """Per frame, the value of ``problem``'s main objective for a 1-pixel error in one average observation,
    shape (F,): what soft terms are weighed against (Eq. 4's :meth:`~st_opt.Problem.pixel_scale` for an
    objective term that does not state its own ``pixel_value``)."""
    own = getattr(problem.objective, "pixel_value", None)
    return problem.pixel_scale() if own is None else np.asarray(own(problem), dtype=float)
