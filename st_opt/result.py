"""One result type for every solver, and the shared status vocabulary."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

import numpy as np

__all__ = ["Status", "JointStatus", "KKT", "Result", "SolverOutput"]


class Status(str, Enum):
    """What happened to a frame. Every backend's native codes map onto these."""

    #: The method finished as designed: a closed form was evaluated, or a local solver converged.
    SOLVED = "solved"
    #: Certified globally optimal (a dual bound meets the objective within tolerance).
    OPTIMAL = "optimal"
    #: Converged to a KKT point whose global optimality could not be certified (the "hard case").
    UNCERTIFIED = "uncertified"
    #: The Lagrangian dual's optimum lies on the boundary of the positive-definite set: no
    #: certificate, and the point returned (the last dual iterate's, scaled to the lengths) is
    #: not a KKT point. ``newton`` with ``fallback="ipopt"`` finishes such frames instead.
    HARD_CASE = "hard_case"
    #: Solved, but some joints are seen by fewer than two views: see ``Result.joint_status``.
    PARTIAL = "partial"
    #: Some joint's views are nearly parallel (e.g. two opposite cameras): the data barely determine
    #: the frame. The solution is returned but is not to be trusted; see ``Result.joint_status``.
    ILL_CONDITIONED = "ill_conditioned"
    #: The method reported success, but the shared diagnostics measured a residual beyond what it
    #: declares (its ``kkt_tolerance``, or for ``st`` its ``max_violation``): the point is returned,
    #: flagged, and not to be trusted as a solution.
    INACCURATE = "inaccurate"
    #: The iteration limit was reached before convergence; the last iterate is returned.
    MAX_ITERATIONS = "max_iterations"
    #: The solver found the constraints infeasible.
    INFEASIBLE = "infeasible"
    #: Non-finite values or a failed factorisation.
    NUMERICAL_ERROR = "numerical_error"
    #: The data do not determine the frame (too few views, singular geometry).
    DEGENERATE = "degenerate"
    #: Any other failure.
    FAILED = "failed"

    def __str__(self) -> str:  # print as the plain word
        return self.value

    @property
    def ok(self) -> bool:
        """Whether a frame with this status holds a usable solution."""
        return self in _OK

    @staticmethod
    def array(values, n: int | None = None) -> np.ndarray:
        """An object array of :class:`Status` from statuses or their names (``n`` copies of one value).

        (``np.full`` and ``np.where`` would turn these str-based members into plain strings.)
        """
        if n is not None:
            out = np.empty(n, dtype=object)
            out[:] = Status(values)
            return out
        items = np.atleast_1d(np.asarray(values, dtype=object)).ravel().tolist()
        out = np.empty(len(items), dtype=object)
        try:
            if items and items.count(items[0]) == len(items):      # one value (list.count runs in C)
                out[:] = _BY_VALUE[items[0]]
            else:                               # a dictionary look-up per value
                out[:] = [_BY_VALUE[v] for v in items]
        except KeyError as exc:
            raise ValueError(f"{exc.args[0]!r} is not a valid Status") from None
        return out

    @staticmethod
    def equal(statuses, member) -> np.ndarray:
        """Per entry of a status array, whether it is ``member``, as a bool array (without numpy's comparison of
        an object array with a string)."""
        flat = np.atleast_1d(np.asarray(statuses, dtype=object))
        items = flat.ravel().tolist()
        hits = items.count(member)                                # in C: the common all-or-none case
        if hits == 0 or hits == len(items):
            return np.full(flat.shape, hits > 0)
        return np.fromiter((s == member for s in items), dtype=bool, count=flat.size).reshape(flat.shape)

    @staticmethod
    def usable(statuses) -> np.ndarray:
        """Per entry of a status array, whether it holds a usable solution (:attr:`ok`), as a bool array."""
        flat = np.atleast_1d(np.asarray(statuses, dtype=object))
        items = flat.ravel().tolist()
        if items and items.count(items[0]) == len(items):         # one status for all (list.count runs in C)
            return np.full(flat.shape, items[0] in _OK)
        return np.fromiter((s in _OK for s in items), dtype=bool, count=flat.size).reshape(flat.shape)


_OK = {Status.SOLVED, Status.OPTIMAL, Status.UNCERTIFIED, Status.PARTIAL}
#: Members by value (a member hashes and compares as its value, so members look themselves up too).
_BY_VALUE = {m.value: m for m in Status}


class JointStatus(str, Enum):
    """How a joint's position was determined."""

    #: At least two views: the data determine it.
    OBSERVED = "observed"
    #: One view: constrained solvers place it on its ray at its bone length; baselines give NaN.
    ONE_VIEW = "one_view"
    #: No view: constrained solvers place it by its bones and a weak prior only (a temporal term, such as
    #: ``Smoothness``, also bridges it from the neighbouring frames); baselines give NaN.
    UNSEEN = "unseen"
    #: Two or more views whose rays are nearly parallel: poorly determined in depth.
    ILL_CONDITIONED = "ill_conditioned"
    #: A view that observes it places it behind that camera (negative depth): the data contradict
    #: the calibration. ``st_opt.solve`` re-solves the frame without such views (their observations
    #: are listed in ``Result.extras["dropped_views"]``); the flag stays on the joint.
    BEHIND_CAMERA = "behind_camera"

    def __str__(self) -> str:
        return self.value


class KKT:
    r"""First- and second-order optimality measures of a point, per frame.

    Attributes
    ----------
    feasibility : ndarray (F,)
        Max over bones of ``| |b_j| - L_j |``, in length units (without fixed lengths: the largest
        violation of the equalities; 0 without constraints).
    relative_feasibility : ndarray (F,)
        The largest first-order distance to a violated constraint, :math:`|c_i| / \|\nabla c_i\|`,
        over the frame's length scale (median bone length): unit-free, for every kind of constraint.
    stationarity : ndarray (F,)
        ``||grad f + J_c^T mu||_inf / max(||grad f||_inf, S)``, with S the objective's own gradient scale
        (:func:`st_opt.diagnostics.gradient_scale`; NaN where not defined).
    min_eig : ndarray (F,)
        Smallest eigenvalue of ``A + 2 Lambda``: positive at a strict local minimum, and
        at a KKT point it proves global optimality.
    multipliers : ndarray (F, m) or None
        The multipliers the measures were computed with.
    multiplier_source : str
        ``"solver"``, ``"least_squares"`` or ``"none"``.

    Notes
    -----
    Every measure except the two feasibilities is computed on first access and then kept,
    so that a large batch pays only for what is read.
    """

    _LAZY = ("stationarity", "min_eig", "multipliers")

    def __init__(self, feasibility, compute=None, multiplier_source="none", relative_feasibility=None, **values):
        self.feasibility = feasibility
        self.relative_feasibility = (np.zeros(len(feasibility)) if relative_feasibility is None
                                     else np.asarray(relative_feasibility, dtype=float))
        self.multiplier_source = multiplier_source
        self._compute = compute or {}
        self._values = dict(values)
        self._n_frames = len(feasibility)
        self._squeeze = False
        #: Each constraint's violation per frame, in its natural units (general constraints only).
        self.violations = {}

    def _get(self, name):
        if name not in self._values:
            fn = self._compute.get(name)
            self._values[name] = fn() if fn is not None else (
                None if name == "multipliers" else np.full(self._n_frames, np.nan))
        v = self._values[name]
        return _one(v) if self._squeeze else v

    stationarity = property(lambda self: self._get("stationarity"))
    min_eig = property(lambda self: self._get("min_eig"))
    multipliers = property(lambda self: self._get("multipliers"))

    def squeezed(self) -> "KKT":
        if self._squeeze:                    # already the single-frame form
            return self
        out = KKT(self.feasibility, self._compute, self.multiplier_source, self.relative_feasibility)
        out._values = self._values          # share the cache with the batched record
        out.feasibility = _one(self.feasibility)
        out.relative_feasibility = _one(self.relative_feasibility)
        out.violations = {k: _one(v) for k, v in self.violations.items()}
        out._squeeze = True
        return out

    @staticmethod
    def concatenate(parts: list["KKT"]) -> "KKT":
        """Join per-block records along the frame axis (the lazy measures stay lazy)."""
        def joined(name):
            def fn():
                vals = [p._get(name) for p in parts]
                return None if vals[0] is None else np.concatenate(vals)
            return fn
        out = KKT(np.concatenate([p.feasibility for p in parts]), {k: joined(k) for k in KKT._LAZY},
                  parts[0].multiplier_source,
                  relative_feasibility=np.concatenate([p.relative_feasibility for p in parts]))
        out.violations = {k: np.concatenate([p.violations[k] for p in parts]) for k in parts[0].violations}
        return out

    def with_frames(self, frames, other: "KKT") -> "KKT":
        """A copy with the frames ``frames`` replaced by ``other``'s (the lazy measures stay lazy)."""
        def put(mine, theirs):
            if mine is None:
                return None
            out = np.array(mine, dtype=float, copy=True)
            out[frames] = theirs
            return out

        def joined(name):
            return lambda: put(self._get(name), other._get(name))
        out = KKT(put(self.feasibility, other.feasibility), {k: joined(k) for k in KKT._LAZY},
                  self.multiplier_source, relative_feasibility=put(self.relative_feasibility,
                                                                   other.relative_feasibility))
        out.violations = {k: put(v, other.violations[k]) for k, v in self.violations.items() if k in other.violations}
        return out

    def as_dict(self) -> dict:
        return {"feasibility": self.feasibility, "relative_feasibility": self.relative_feasibility,
                "stationarity": self.stationarity, "min_eig": self.min_eig,
                "multipliers": self.multipliers, "multiplier_source": self.multiplier_source}

    def __repr__(self) -> str:
        return (f"KKT(feasibility={self.feasibility!r}, stationarity={self.stationarity!r}, "
                f"multiplier_source={self.multiplier_source!r})")


def _one(v):
    """Drop a length-1 frame axis (scalars become Python numbers)."""
    if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == 1:
        return v.item() if v.ndim == 1 else v[0]
    return v


@dataclass
class SolverOutput:
    """What a solver hands back to :func:`st_opt.solve`: the raw answer, all batched.

    Diagnostics (objective, errors, KKT) are not a solver's business; ``solve``
    computes them from the problem and this output.
    """

    joints: np.ndarray                      # (F, J, 3)
    status: np.ndarray                      # (F,) of Status
    iterations: np.ndarray                  # (F,) int
    multipliers: np.ndarray | None = None   # (F, m)
    #: False when the reported multipliers are not estimates of the KKT multipliers
    #: (for ``st``, one step's lambda); the diagnostics then use least-squares ones.
    kkt_multipliers: bool = True
    lower_bound: np.ndarray | None = None   # (F,)
    certified: np.ndarray | None = None     # (F,) bool
    message: str = ""
    extras: dict[str, Any] = field(default_factory=dict)
    #: Warnings about some of the frames (:class:`st_opt._warnings.Notice`): a solver never warns
    #: itself (it may run on a worker thread); ``solve`` merges the notices of every block and warns once.
    notices: list = field(default_factory=list)


@dataclass
class Result:
    """The answer of :func:`st_opt.solve`, the same for every method.

    Arrays carry a leading frame axis F when the problem is batched; for a
    single-frame problem that axis is removed (scalars become Python floats,
    per-frame statuses a single :class:`Status`).

    Attributes
    ----------
    joints : ndarray (F, J, 3)
        Joint positions, in calibration units. NaN for frames that could not be solved.
    objective : ndarray (F,)
        Value of the algebraic objective, Eq. (4).
    reprojection_error : ndarray (F,)
        Mean pixel distance between the observed keypoints (confidence > 0) and the projections.
    status : ndarray (F,) of Status
    solver : str
    iterations : ndarray (F,) of int
    solve_time : float
        Wall-clock seconds of the solver's own work for all frames (building the problem's
        reduced form and the shared diagnostics are not included).
    multipliers : ndarray (F, m) or None
        The solver's constraint multipliers (for ``st``, the lambda of its last step).
    kkt : KKT
    lower_bound : ndarray (F,)
        A proven lower bound on the global optimum of the problem (NaN where the method gives none).
    certified : ndarray (F,) of bool
        True where the solution is proven globally optimal.
    optimality_gap : ndarray (F,)
        The proven relative gap ``(objective - lower_bound) / max(|objective|, f0)`` (f0: the objective
        of a 1e-3 px error in every observation, the floor for noise-free data): the global optimum lies
        between ``lower_bound`` and ``objective``, so no feasible point improves the objective by more
        than this fraction. At most the method's certificate tolerance where ``certified``; NaN where
        the method gives no bound (see :func:`st_opt.diagnostics.optimality_gap`).
    joint_status : ndarray (F, J) of str
        Per joint, a :class:`JointStatus` value: ``"observed"``, ``"one_view"``, ``"unseen"`` or
        ``"ill_conditioned"``.
    message : str
    extras : dict
        Method-specific outputs.
    """

    joints: np.ndarray
    objective: Any
    reprojection_error: Any
    status: Any
    solver: str
    iterations: Any
    solve_time: float
    multipliers: Any
    kkt: KKT
    lower_bound: Any
    certified: Any
    joint_status: Any = None
    optimality_gap: Any = None
    message: str = ""
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def frame_ok(self) -> np.ndarray:
        """Per frame: whether the status is a usable solution."""
        return Status.usable(Status.array(self.status))

    @property
    def success(self) -> bool:
        """True when every frame holds a usable solution."""
        return bool(self.frame_ok.all())

    def status_counts(self) -> dict[str, int]:
        """How many frames have each status."""
        st = np.atleast_1d(np.asarray(self.status, dtype=object))
        values, counts = np.unique([str(s) for s in st], return_counts=True)
        return {str(v): int(c) for v, c in zip(values, counts)}

    @staticmethod
    def concatenate(parts: list["Result"]) -> "Result":
        """Join batched results of consecutive blocks of frames of one problem.

        Per-frame extras (arrays whose first axis is the block's frame count) are
        joined; other extras are taken from the first block.
        """
        first = parts[0]
        sizes = [len(p.joints) for p in parts]

        def cat(values):
            return None if values[0] is None else np.concatenate(values)
        extras = {}
        for key, value in first.extras.items():
            vals = [p.extras.get(key) for p in parts]
            if all(isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n for v, n in zip(vals, sizes)):
                extras[key] = np.concatenate(vals)
            else:
                extras[key] = value
        messages = list(dict.fromkeys(p.message for p in parts if p.message))
        return Result(
            joints=cat([p.joints for p in parts]), objective=cat([p.objective for p in parts]),
            reprojection_error=cat([p.reprojection_error for p in parts]), status=cat([p.status for p in parts]),
            solver=first.solver, iterations=cat([p.iterations for p in parts]),
            solve_time=sum(p.solve_time for p in parts), multipliers=cat([p.multipliers for p in parts]),
            kkt=KKT.concatenate([p.kkt for p in parts]), lower_bound=cat([p.lower_bound for p in parts]),
            certified=cat([p.certified for p in parts]), joint_status=cat([p.joint_status for p in parts]),
            optimality_gap=cat([p.optimality_gap for p in parts]),
            message="; ".join(messages), extras=extras)

    def with_frames(self, frames, other: "Result") -> "Result":
        """A copy of this batched result with the frames ``frames`` (indices) replaced by ``other``'s
        (a batched result of ``len(frames)`` frames of the same problem and method). Per-frame extras
        present in both are replaced too."""
        frames = np.asarray(frames, dtype=np.intp)
        F = len(self.joints)

        def put(mine, theirs):
            if mine is None or theirs is None:
                return mine
            out = np.array(mine, copy=True)
            out[frames] = theirs
            return out
        extras = dict(self.extras)
        for key, value in other.extras.items():
            mine = self.extras.get(key)
            if (isinstance(mine, np.ndarray) and isinstance(value, np.ndarray) and mine.ndim >= 1
                    and mine.shape[0] == F and value.shape == (len(frames),) + mine.shape[1:]):
                extras[key] = put(mine, value)
        fields = {name: put(getattr(self, name), getattr(other, name)) for name in
                  ("joints", "objective", "reprojection_error", "status", "iterations", "multipliers",
                   "lower_bound", "certified", "joint_status", "optimality_gap")}
        return replace(self, kkt=self.kkt.with_frames(frames, other.kkt), extras=extras, **fields)

    def squeezed(self) -> "Result":
        """The single-frame form of a one-frame result (itself when it is one already)."""
        if isinstance(self.status, Status):
            return self
        # every field by name (a constructor call costs a fraction of dataclasses.replace)
        return Result(joints=_one(self.joints), objective=_one(self.objective),
                      reprojection_error=_one(self.reprojection_error), status=Status(_one(self.status)),
                      solver=self.solver, iterations=_one(self.iterations), solve_time=self.solve_time,
                      multipliers=_one(self.multipliers), kkt=self.kkt.squeezed(), lower_bound=_one(self.lower_bound),
                      certified=_one(self.certified), joint_status=_one(self.joint_status),
                      optimality_gap=_one(self.optimality_gap), message=self.message, extras=self.extras)

    def __repr__(self) -> str:
        counts = ", ".join(f"{k}: {v}" for k, v in self.status_counts().items())
        shape = np.shape(self.joints)
        return f"Result(solver={self.solver!r}, joints {shape}, status {{{counts}}}, {self.solve_time:.3g} s)"
