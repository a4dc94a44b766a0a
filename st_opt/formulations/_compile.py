r"""Batched numeric evaluation of CasADi SX functions, and their structural keys.

A term of the formulation (a constraint or an objective term) is one CasADi
expression of one frame's joints. Solvers need it evaluated for many frames at
once. CasADi's own ``Function.map`` interprets the expression frame after frame; here
the function's *algorithm* (its list of scalar instructions, already free of common
subexpressions) is translated once into a straight-line numpy function whose every
statement works on a whole row of frames. The Python loop is over the instructions
of the expression, never over frames, and the arithmetic per frame is exactly
CasADi's, in the same order, so results do not depend on how frames are batched.

Instructions this translator does not know (calls to external functions, for example)
make :func:`batched` fall back to ``Function.map``: slower, equally exact.

:func:`structural_key` hashes the same instruction list, with its constants and the
sparsity of every input and output: two functions get the same key exactly when they
compute the same thing from inputs of the same shapes, whatever their symbols are
called. Compiled solvers are cached by it.
"""

from __future__ import annotations

import hashlib
import threading

import numpy as np

__all__ = ["batched", "structural_key", "BatchedFunction"]

_BINARY = {
    "OP_ADD": "{a} + {b}", "OP_SUB": "{a} - {b}", "OP_MUL": "{a} * {b}", "OP_DIV": "{a} / {b}",
    "OP_POW": "_np.power({a}, {b})", "OP_CONSTPOW": "_np.power({a}, {b})", "OP_ATAN2": "_np.arctan2({a}, {b})",
    "OP_FMIN": "_np.minimum({a}, {b})", "OP_FMAX": "_np.maximum({a}, {b})",
    "OP_LT": "_b({a} < {b})", "OP_LE": "_b({a} <= {b})", "OP_EQ": "_b({a} == {b})", "OP_NE": "_b({a} != {b})",
    "OP_AND": "_b(_np.logical_and({a}, {b}))", "OP_OR": "_b(_np.logical_or({a}, {b}))",
    "OP_IF_ELSE_ZERO": "_np.where({a} != 0, {b}, 0.0)", "OP_COPYSIGN": "_np.copysign({a}, {b})",
    "OP_FMOD": "_np.fmod({a}, {b})", "OP_HYPOT": "_np.hypot({a}, {b})",
}
_UNARY = {
    "OP_ASSIGN": "{a}", "OP_NEG": "-{a}", "OP_EXP": "_np.exp({a})", "OP_LOG": "_np.log({a})",
    "OP_SQRT": "_np.sqrt({a})", "OP_SQ": "{a} * {a}", "OP_TWICE": "2.0 * {a}", "OP_INV": "1.0 / {a}",
    "OP_SIN": "_np.sin({a})", "OP_COS": "_np.cos({a})", "OP_TAN": "_np.tan({a})", "OP_ASIN": "_np.arcsin({a})",
    "OP_ACOS": "_np.arccos({a})", "OP_ATAN": "_np.arctan({a})", "OP_SINH": "_np.sinh({a})",
    "OP_COSH": "_np.cosh({a})", "OP_TANH": "_np.tanh({a})", "OP_ASINH": "_np.arcsinh({a})",
    "OP_ACOSH": "_np.arccosh({a})", "OP_ATANH": "_np.arctanh({a})", "OP_FLOOR": "_np.floor({a})",
    "OP_CEIL": "_np.ceil({a})", "OP_FABS": "_np.abs({a})", "OP_SIGN": "_np.sign({a})",
    "OP_NOT": "_b({a} == 0)", "OP_LOG1P": "_np.log1p({a})", "OP_EXPM1": "_np.expm1({a})",
    "OP_ERF": "_erf({a})", "OP_ERFINV": "_erfinv({a})",
}

#: Frames evaluated together: the work rows of a few hundred instructions stay in cache.
CHUNK = 2048


def _ops(ca):
    binary = {getattr(ca, k): v for k, v in _BINARY.items() if hasattr(ca, k)}
    unary = {getattr(ca, k): v for k, v in _UNARY.items() if hasattr(ca, k)}
    return binary, unary


def _translate(fn):
    """Python source of a numpy function computing ``fn`` for rows of frames, or None."""
    import casadi as ca
    binary, unary = _ops(ca)
    lines = ["def _f(inputs, n):"]
    for o in range(fn.n_out()):
        lines.append(f"    o{o} = _np.zeros(({fn.nnz_out(o)}, n))")
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        args, res = fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_CONST:
            lines.append(f"    w{res[0]} = {float(fn.instruction_constant(k))!r}")
        elif op == ca.OP_INPUT:
            lines.append(f"    w{res[0]} = inputs[{args[0]}][{args[1]}]")
        elif op == ca.OP_OUTPUT:
            lines.append(f"    o{res[0]}[{res[1]}] = w{args[0]}")
        elif op in binary:
            lines.append(f"    w{res[0]} = " + binary[op].format(a=f"w{args[0]}", b=f"w{args[1]}"))
        elif op in unary:
            lines.append(f"    w{res[0]} = " + unary[op].format(a=f"w{args[0]}"))
        else:
            return None
    lines.append("    return [" + ", ".join(f"o{o}" for o in range(fn.n_out())) + "]")
    return "\n".join(lines)


def _special(name):
    def f(x):
        from scipy import special
        return getattr(special, name)(x)
    return f


class BatchedFunction:
    """A CasADi SX function evaluated for many frames at once.

    Inputs are dense column vectors; :meth:`__call__` takes one array per input of shape
    (F, n_i) (or (n_i,) for an input shared by every frame) and returns, per output, its
    structural non-zeros (F, nnz_o) in CasADi's (column-major) order. :meth:`dense` gives
    an output as (F, rows, cols).
    """

    def __init__(self, fn):
        self.fn = fn
        self.n_in = fn.n_in()
        self.sizes_in = [int(fn.nnz_in(i)) for i in range(self.n_in)]
        for i in range(self.n_in):
            if fn.nnz_in(i) != fn.numel_in(i):
                raise ValueError(f"{fn.name()}: input {i} must be dense")
        self.patterns = []
        for o in range(fn.n_out()):
            sp = fn.sparsity_out(o)
            rows, cols = sp.get_triplet()
            self.patterns.append((np.asarray(rows, dtype=np.intp), np.asarray(cols, dtype=np.intp),
                                  (int(sp.size1()), int(sp.size2()))))
        source = _translate(fn)
        self._numpy = None
        if source is not None:
            namespace = {"_np": np, "_b": lambda v: np.asarray(v, dtype=float),
                         "_erf": _special("erf"), "_erfinv": _special("erfinv")}
            exec(compile(source, f"<st_opt term {fn.name()}>", "exec"), namespace)  # noqa: S102 - generated here
            self._numpy = namespace["_f"]
        self._maps: dict = {}
        self._lock = threading.Lock()

    @property
    def translated(self) -> bool:
        """Whether evaluation uses the numpy translation (else CasADi's map)."""
        return self._numpy is not None

    def __call__(self, *args) -> list[np.ndarray]:
        F = None
        rows = []
        for size, a in zip(self.sizes_in, args):
            a = np.asarray(a, dtype=float)
            if a.ndim == 2:
                F = a.shape[0] if F is None else F
                if a.shape[0] != F:
                    raise ValueError(f"{self.fn.name()}: inputs with different frame counts")
            if a.shape[-1] != size:
                raise ValueError(f"{self.fn.name()}: expected {size} values per frame, got shape {a.shape}")
            rows.append(a)
        F = 1 if F is None else F
        out = [np.empty((F, len(p[0]))) for p in self.patterns]
        for start in range(0, F, CHUNK):
            stop = min(F, start + CHUNK)
            n = stop - start
            block = [np.ascontiguousarray(a[start:stop].T) if a.ndim == 2 else a[:, None] for a in rows]
            values = self._numpy(block, n) if self._numpy is not None else self._casadi(block, n)
            for o, v in zip(out, values):
                o[start:stop] = np.broadcast_to(v, (v.shape[0], n)).T
        return out

    def _casadi(self, block, n):
        with self._lock:
            mapped = self._maps.get(n)
            if mapped is None:
                mapped = self._maps[n] = self.fn.map(n)
            res = mapped(*[np.broadcast_to(b, (b.shape[0], n)) for b in block])
        res = res if isinstance(res, (list, tuple)) else [res]
        out = []
        for r, (rows, cols, shape) in zip(res, self.patterns):
            nz = np.asarray(r.nonzeros()).reshape(n, len(rows)).T if len(rows) else np.zeros((0, n))
            out.append(nz)
        return out

    def dense(self, values: np.ndarray, output: int) -> np.ndarray:
        """Output ``output`` as dense (F, rows, cols) from its non-zeros (F, nnz)."""
        rows, cols, shape = self.patterns[output]
        out = np.zeros((values.shape[0],) + shape)
        out[:, rows, cols] = values
        return out


def batched(fn) -> BatchedFunction:
    """The batched evaluator of a CasADi SX function (see :class:`BatchedFunction`)."""
    return BatchedFunction(fn)


def structural_key(fn, *extra) -> str:
    """A hash of what ``fn`` computes: its instructions, constants and input/output sparsity.

    Symbol and function names do not enter it; ``extra`` (for example parameter shapes) does.
    """
    import casadi as ca
    h = hashlib.sha256()
    for i in range(fn.n_in()):
        h.update(repr(("in", fn.sparsity_in(i).serialize())).encode())
    for o in range(fn.n_out()):
        h.update(repr(("out", fn.sparsity_out(o).serialize())).encode())
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        const = float(fn.instruction_constant(k)) if op == ca.OP_CONST else None
        h.update(repr((op, tuple(fn.instruction_input(k)), tuple(fn.instruction_output(k)),
                       None if const is None else const.hex())).encode())
    h.update(repr(extra).encode())
    return h.hexdigest()
