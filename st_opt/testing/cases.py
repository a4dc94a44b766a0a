"""Reference cases: named problems with known answers, shipped as package data.

Four families (``ReferenceCase.family``), all in millimetres and pixels:

``official``
    The official Structural Triangulation implementation's 40 cases (``official-st.npz``): one
    frame each, 2-8 virtual cameras, noise 0-20 px. The known answer is the official code's ST
    output (``x_st``; its LS output and the ground truth are in ``extras``), reproduced by ``st``
    with the official options (``interpolation="length"``, ``max_violation=inf``, the case's
    ``n_steps``). Not an optimum: ``certified`` is False.
``certified``
    Virtual scenes at several noise levels and camera layouts, solved by ``newton``: every frame
    certified globally optimal by its dual bound, and confirmed by the independent ``sdp`` (Shor)
    bound. ``lower_bound`` is the SDP bound.
``hard``
    Frames where ``newton``'s damped dual path runs into the boundary of the positive-definite set
    (the hard case): newton resolves them by its near-null-space completion (``certified`` True
    where a completion meets the dual bound) or finishes them with its ipopt fallback
    (``certified`` False); ``lower_bound`` is the larger of newton's bound and the sdp bound; a
    multistart ipopt found no better feasible point.
``constrained``
    A knee joint limit (bone lengths fixed), symmetry with free lengths, lengths shared over a
    sequence: optima by ``ipopt``, confirmed by ``sqp``.

Each case gives ``problem``, ``joints``, ``objective``, ``certified``, ``source`` and the
tolerance it holds to (``atol`` in mm, ``objective_rtol``; ``tolerance`` as keyword arguments of
:func:`st_opt.testing.assert_agree`). The generated families are rebuilt by
``python tools/make_reference_cases.py`` (see ``st_opt/data/reference/README.txt``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from ..exceptions import DataError, StOptError

__all__ = ["ReferenceCase", "reference_cases", "reference_case", "read_official", "official_cases", "multistart_best",
           "FAMILIES"]

FAMILIES = ("official", "certified", "hard", "constrained")
_OFFICIAL = "data/reference/official-st.npz"
_GENERATED = "data/reference/generated.npz"
#: Official cases: st reproduces the official outputs to 1.1e-14 relative (python tools/official_agreement.py);
#: 1e-6 mm is about 1e-9 of the poses' size (~2 m), the bar of tests/test_official.py.
OFFICIAL_ATOL_MM = 1e-6
OFFICIAL_OBJECTIVE_RTOL = 1e-8


@dataclass(eq=False)
class ReferenceCase:
    """A reference problem with a known answer (see the module documentation).

    Attributes
    ----------
    name : str
        Unique, e.g. ``"official-case007"``, ``"certified-round-c4-s10"``.
    family : str
        ``"official"``, ``"certified"``, ``"hard"`` or ``"constrained"``.
    description : str
    method : str
        The solver that produced the answer and reproduces it, with ``options``.
    options : dict
    joints : ndarray (F, J, 3), or (J, 3) for a single-frame case
        The known answer, mm.
    objective : ndarray (F,) or float
        Its objective value (the problem's objective, Eq. 4 for every case here).
    certified : ndarray (F,) of bool, or bool
        Whether the answer is proven globally optimal.
    lower_bound : ndarray (F,) or float
        A proven lower bound on the optimum where one is known (NaN otherwise).
    source : str
        Who computed the answer and what confirms it.
    atol : float
        Tolerance of the joints, mm, within which ``method`` reproduces the answer.
    objective_rtol : float
        Tolerance of the objective, relative (with the floor of :func:`st_opt.testing.assert_agree`).
    extras : dict
        Family-specific data (official cases: ``x_ls``, ``x_gt``, ``setting``).
    """

    name: str
    family: str
    description: str
    method: str
    options: dict
    joints: np.ndarray
    certified: object
    source: str
    atol: float
    objective_rtol: float
    lower_bound: object = np.nan
    extras: dict = field(default_factory=dict)
    _inputs: dict = field(default_factory=dict, repr=False)
    _objective: object = field(default=None, repr=False)

    @cached_property
    def problem(self):
        """The :class:`~st_opt.Problem` (built on first access)."""
        from .. import skeletons
        from ..formulations.problem import Problem
        d = self._inputs
        return Problem(skeletons.get(d["skeleton"]), d["projections"], d["keypoints"], d.get("confidences"),
                       d.get("bone_lengths"), constraints=[_constraint(spec) for spec in d.get("constraints", [])])

    @property
    def objective(self):
        if self._objective is None:
            from ..diagnostics import objective_value
            joints = np.asarray(self.joints, dtype=float)
            value = objective_value(self.problem, joints.reshape(-1, *joints.shape[-2:]))
            self._objective = float(value[0]) if joints.ndim == 2 else value
        return self._objective

    @property
    def n_frames(self) -> int:
        return int(np.asarray(self.joints).reshape(-1, *np.shape(self.joints)[-2:]).shape[0])

    @property
    def tolerance(self) -> dict:
        """``{"atol": ..., "objective_rtol": ...}``: the keyword arguments of :func:`assert_agree`."""
        return {"atol": self.atol, "objective_rtol": self.objective_rtol}

    def solve(self, method: str | None = None, **options):
        """Solve the case's problem with ``method`` (default: the one that produced the answer, with its
        options) and return the :class:`~st_opt.Result`."""
        from ..drivers import solve
        if method is None:
            method, options = self.method, {**self.options, **options}
        return solve(self.problem, method, **options)

    def check(self, result=None) -> None:
        """Assert that ``result`` (default: :meth:`solve` with the producing method) reproduces the answer
        within the case's tolerance (:func:`st_opt.testing.assert_agree`)."""
        from .assertions import assert_agree
        assert_agree(self.solve() if result is None else result, self, **self.tolerance)

    def __repr__(self) -> str:
        return f"ReferenceCase({self.name!r}, {self.family}, {self.n_frames} frame(s), method {self.method!r})"


def multistart_best(problem, starts: int = 6, spread: float = 150.0, seed: int = 0) -> np.ndarray:
    """Per frame, the best objective ipopt reaches from several starts, among the points it reports converged
    with the bone lengths held within 1e-6: an independent check of a claimed global optimum (shape (F,); inf
    where no start gave one). Each point's objective is taken after rescaling every bone to its exact length
    (root first): ipopt's point is feasible to its tolerance only (~1e-9 mm), and a point slightly off the
    lengths can sit below the constrained optimum.

    Parameters
    ----------
    problem : Problem
        With fixed bone lengths.
    starts : int, default 6
        The ``st`` solution, then ``starts - 1`` starts moved by Gaussian noise of ``spread`` (calibration
        units, default 150 mm) per coordinate.
    seed : int, default 0
    """
    import warnings
    from ..drivers import solve
    from ..solvers.ipopt import compiled_nlp
    if problem.bone_length_constraint is None:
        raise StOptError("problem: multistart_best needs fixed bone lengths (bone_lengths=)")
    nlp = compiled_nlp(problem, 1e-11, 200)
    st = solve(problem, "st").joints.reshape(problem.n_frames, problem.n_joints, 3)
    rng = np.random.default_rng(seed)
    best = np.full(problem.n_frames, np.inf)
    for s in range(starts):
        start = st if s == 0 else st + rng.normal(scale=spread, size=st.shape)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")              # starts far off may not converge: they are skipped
            out = nlp.solve(problem, start)
        ok = np.array([x.ok for x in out.status])
        f = problem.objective.value(_onto_the_lengths(problem, out.joints))
        feasible = problem.bone_length_constraint.violation(out.joints) <= 1e-6
        best = np.where(ok & feasible, np.minimum(best, f), best)
    return best


def _onto_the_lengths(problem, joints):
    """The joints with every bone rescaled to its exact length, root first (an exactly feasible point)."""
    skel, L = problem.skeleton, problem.bone_lengths
    X = np.array(joints, dtype=float)
    for j in skel.order[1:]:
        k, p = skel.bone_index(j), skel.parents[j]
        b = X[:, j] - X[:, p]
        X[:, j] = X[:, p] + b * (L[:, k] / np.linalg.norm(b, axis=-1))[:, None]
    return X


def _constraint(spec: dict):
    from .. import constraints
    kinds = {"JointAngle": constraints.JointAngle, "Symmetry": constraints.Symmetry,
             "SharedLengths": constraints.SharedLengths, "BoneLengthPrior": constraints.BoneLengthPrior}
    if spec.get("type") not in kinds:
        raise DataError(f"reference cases: unknown constraint {spec!r}; expected one of {sorted(kinds)}")
    return kinds[spec["type"]](*spec.get("args", []), **spec.get("kwargs", {}))


def _open(relative: str):
    return resources.files("st_opt").joinpath(relative).open("rb")


def read_official(path=None):
    """The official implementation's cases, as stored: ``(parents (17,), joint_names (17,), cases)``.

    Each case is a dict of the arrays of one case (``projections`` (C, 3, 4), ``keypoints_2d``
    (C, 17, 2) px, ``confidences`` (C, 17), ``bone_lengths`` (16,) mm, ``x_st``, ``x_ls``, ``x_gt``
    (17, 3) mm, ``setting``), ``n_steps`` (int) and ``name``. Joints in the official order (the
    ``h36m-root-first`` preset).

    Parameters
    ----------
    path : str or Path, optional
        Another file of the same layout (for example held-back cases); default: the bundled one.
    """
    if path is None:
        with _open(_OFFICIAL) as fh:
            return _official_arrays(np.load(fh))
    path = Path(path)
    if not path.is_file():
        raise DataError(f"path: expected an official vectors file (.npz), got {str(path)!r}, which does not exist")
    with np.load(path) as data:
        return _official_arrays(data)


def _official_arrays(data):
    names = sorted({k.split(".")[0] for k in data.files if "." in k})
    cases = []
    for name in names:
        case = {key.split(".", 1)[1]: data[key] for key in data.files if key.startswith(name + ".")}
        case["name"] = name
        case["n_steps"] = int(case["n_steps"])
        cases.append(case)
    return np.asarray(data["parents"]), np.asarray(data["joint_names"]), cases


def official_cases(path=None) -> list[ReferenceCase]:
    """The official family as reference cases, from the bundled file or from ``path``, another file of the
    same layout (:func:`read_official`); names ``official-<case>``."""
    _, _, raw = read_official(path)
    out = []
    for c in raw:
        setting = str(c["setting"])
        out.append(ReferenceCase(
            name=f"official-{c['name']}", family="official",
            description=f"official implementation's case {c['name']} ({setting}, {c['n_steps']} SCA step(s))",
            method="st", options={"n_steps": c["n_steps"], "interpolation": "length", "max_violation": float("inf")},
            joints=np.asarray(c["x_st"], dtype=float), certified=False, lower_bound=float("nan"),
            source="the official Structural Triangulation code (the authors' numpy release), method ST: its output",
            atol=OFFICIAL_ATOL_MM, objective_rtol=OFFICIAL_OBJECTIVE_RTOL,
            extras={"x_ls": c["x_ls"], "x_gt": c["x_gt"], "setting": setting, "n_steps": c["n_steps"]},
            _inputs={"skeleton": "h36m-root-first", "projections": c["projections"], "keypoints": c["keypoints_2d"],
                     "confidences": c["confidences"], "bone_lengths": c["bone_lengths"]}))
    return out


def _generated_cases() -> list[ReferenceCase]:
    try:
        fh = _open(_GENERATED)
    except FileNotFoundError:
        return []
    with fh, np.load(fh) as data:
        index = json.loads(str(data["index"]))
        out = []
        for meta in index:
            name = meta["name"]
            arrays = {key.split(".", 1)[1]: data[key] for key in data.files if key.startswith(name + ".")}
            inputs = {"skeleton": meta["skeleton"], "constraints": meta.get("constraints", [])}
            for key in ("projections", "keypoints", "confidences", "bone_lengths"):
                if key in arrays:
                    inputs[key] = arrays[key]
            out.append(ReferenceCase(
                name=name, family=meta["family"], description=meta["description"], method=meta["method"],
                options=dict(meta.get("options", {})), joints=arrays["joints"], certified=arrays["certified"],
                lower_bound=arrays.get("lower_bound", np.full(len(arrays["joints"]), np.nan)), source=meta["source"],
                atol=float(meta["atol"]), objective_rtol=float(meta["objective_rtol"]),
                extras=dict(meta.get("extras", {})), _inputs=inputs, _objective=arrays["objective"]))
    return out


@lru_cache(maxsize=1)
def _all() -> tuple:
    cases = official_cases() + _generated_cases()
    for c in cases:
        for value in (c.joints, c.certified, c.lower_bound, c._objective, c._inputs, c.extras):
            _frozen(value)
    names = [c.name for c in cases]
    if len(set(names)) != len(names):
        raise DataError("reference cases: duplicated case names in the package data")
    return tuple(cases)


def reference_cases(*select) -> list[ReferenceCase]:
    """The reference cases, in a fixed order (official, then the generated families).

    Parameters
    ----------
    *select : str
        Families (``"official"``, ``"certified"``, ``"hard"``, ``"constrained"``) or case names;
        none: every case.

    Returns
    -------
    list of ReferenceCase
        Fresh objects (their problems are built on first access).

    Examples
    --------
    >>> from st_opt.testing import reference_cases
    >>> [c.name for c in reference_cases("constrained")]            # doctest: +SKIP
    ['constrained-knee-limit', 'constrained-symmetry', 'constrained-shared-lengths']
    """
    cases = [_copy(c) for c in _all()]
    if not select:
        return cases
    known = set(FAMILIES) | {c.name for c in cases}
    unknown = [s for s in select if s not in known]
    if unknown:
        raise StOptError(f"reference_cases: unknown family or case {unknown}; expected families {list(FAMILIES)} or "
                         f"case names such as {cases[0].name!r} (st_opt.testing.reference_cases() lists them)")
    return [c for c in cases if c.family in select or c.name in select]


def reference_case(name: str) -> ReferenceCase:
    """The reference case called ``name``."""
    found = [c for c in reference_cases() if c.name == name]
    if not found:
        raise StOptError(f"reference_case: unknown case {name!r}; expected one of the names of "
                         f"st_opt.testing.reference_cases()")
    return found[0]


def _frozen(value):
    """Arrays of the package data, read-only (every copy of a case shares them)."""
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    elif isinstance(value, dict):
        for v in value.values():
            _frozen(v)
    return value


def _copy(case: ReferenceCase) -> ReferenceCase:
    """A copy without the built problem (each caller gets its own Problem and objective cache)."""
    out = ReferenceCase(**{k: getattr(case, k) for k in case.__dataclass_fields__})
    out.__dict__.pop("problem", None)
    return out
