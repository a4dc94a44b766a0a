"""``assert_kkt`` and ``assert_agree``: accuracy assertions on :class:`~st_opt.Result` objects.

They raise ``AssertionError`` with a message in the style of :mod:`numpy.testing`: what was
compared, how many frames are beyond tolerance, the worst values and the frames they occur in.
"""

from __future__ import annotations

import numpy as np

from ..exceptions import StOptError
from ..solvers import get_solver

__all__ = ["assert_kkt", "assert_agree", "agreement", "kkt_tolerances", "objective_floor"]

#: Frames listed in a failure message (the worst first).
SHOWN = 10


def _per_frame(values) -> np.ndarray:
    return np.atleast_1d(np.asarray(values, dtype=float))


def _selected(n: int, frames) -> np.ndarray:
    """Boolean mask (n,) of the frames to check: all, indices, a slice or a mask."""
    if frames is None:
        return np.ones(n, dtype=bool)
    mask = np.zeros(n, dtype=bool)
    try:
        mask[np.arange(n)[frames]] = True
    except (IndexError, TypeError, ValueError) as exc:
        raise StOptError(f"frames: expected indices, a slice or a boolean mask of {n} frames, got {frames!r}") from exc
    return mask


def _percent(k: int, n: int) -> str:
    return f"{k} / {n} ({100.0 * k / max(n, 1):.3g}%)"


def _fmt(value: float, tolerance: float | None) -> str:
    mark = "*" if tolerance is not None and not value <= tolerance else " "
    return f"{value:.3e}{mark}"


def _worst_rows(lines, bad, measures, row):
    """Append the rows of the frames ``bad``, the worst first (largest value over its tolerance among
    ``measures``, NaN worst of all; a tolerance of None does not count), and the footnote; raise."""
    ratios = [np.where(np.isnan(v), np.inf, v / max(t, np.finfo(float).tiny)) for v, t in measures if t is not None]
    worst = np.flatnonzero(bad)[np.argsort(-np.maximum.reduce(ratios)[bad], kind="stable")]
    lines += [row(f) for f in worst[:SHOWN]]
    more = f"; {SHOWN} worst of {len(worst)} shown" if len(worst) > SHOWN else ""
    lines.append(f"(* beyond tolerance{more})")
    raise AssertionError("\n".join(lines))


def kkt_tolerances(result, stationarity=None, feasibility=None) -> dict:
    """The tolerances :func:`assert_kkt` applies to ``result``: ``{"stationarity": s or None,
    "feasibility": f or None, "source": str}``; a given value wins over the solver's declared
    ``kkt_tolerance``."""
    declared = None
    solver = getattr(result, "solver", None)
    if solver is not None and (stationarity is None or feasibility is None):
        try:
            declared = type(get_solver(solver)).kkt_tolerance
        except StOptError:
            declared = None
    out = {}
    sources = []
    for key, given in (("stationarity", stationarity), ("feasibility", feasibility)):
        if given is not None:
            if isinstance(given, bool) or not isinstance(given, (int, float, np.floating, np.integer)) \
                    or not given >= 0:
                raise StOptError(f"{key}: expected a non-negative tolerance, got {given!r}")
            out[key] = float(given)
            sources.append("given")
        elif declared is not None:
            out[key] = float(declared[key])
            sources.append(f"the kkt_tolerance of {solver!r}")
        else:
            out[key] = None
    if out["stationarity"] is None and out["feasibility"] is None:
        raise StOptError(f"assert_kkt: method {solver!r} declares no kkt_tolerance (it does not promise a KKT point); "
                         f"pass stationarity= and/or feasibility= (relative residuals, see st_opt.diagnostics)")
    out["source"] = " and ".join(dict.fromkeys(sources))
    return out


def assert_kkt(result, stationarity: float | None = None, feasibility: float | None = None, *, frames=None):
    r"""Assert that every frame of ``result`` is a KKT point to the given tolerances.

    The residuals are those of ``result.kkt``, measured by the shared diagnostics the same way for
    every solver: ``stationarity`` (relative, :math:`\|\nabla f + J_c^T\mu\|_\infty` over the
    objective's gradient scale) and ``relative_feasibility`` (the largest first-order distance to a
    violated constraint over the frame's median bone length): the two measures a solver's
    ``kkt_tolerance`` declares, and the safety net of :func:`st_opt.solve` checks.

    Parameters
    ----------
    result : Result
        Batched or single-frame.
    stationarity, feasibility : float, optional
        Tolerances of the two relative residuals. Each defaults to the value the solver that made
        ``result`` declares in its ``kkt_tolerance``; for a solver that declares none (``st``, ``dlt``,
        ``ls``, ``sdp``) give at least one (a residual without a tolerance is not checked).
    frames : indices, slice or boolean mask, optional
        Check only these frames (default: every frame).

    Raises
    ------
    AssertionError
        When a checked frame's residual exceeds its tolerance or is NaN (a frame that could not be
        solved is not a KKT point). The message names the frames, their residuals and the tolerances.
    StOptError
        When there is nothing to check against (no tolerance given or declared).

    Examples
    --------
    >>> import st_opt
    >>> from st_opt.testing import assert_kkt
    >>> problem = st_opt.synthetic.scene(n_cameras=4, sigma=5.0, n_frames=5, seed=1).problem()
    >>> assert_kkt(st_opt.solve(problem, "ipopt"))                  # ipopt's declared 1e-6 and 1e-6
    >>> assert_kkt(st_opt.solve(problem, "st"), stationarity=1e-6, feasibility=1e-6)
    Traceback (most recent call last):
        ...
    AssertionError: KKT residuals of 'st' beyond tolerance ...
    """
    tol = kkt_tolerances(result, stationarity, feasibility)
    kkt = result.kkt
    stat = _per_frame(kkt.stationarity)
    feas = _per_frame(kkt.relative_feasibility)
    n = len(stat)
    checked = _selected(n, frames)
    with np.errstate(invalid="ignore"):
        bad_s = ~(stat <= tol["stationarity"]) if tol["stationarity"] is not None else np.zeros(n, bool)
        bad_f = ~(feas <= tol["feasibility"]) if tol["feasibility"] is not None else np.zeros(n, bool)
    bad = (bad_s | bad_f) & checked
    if not bad.any():
        return
    limits = ", ".join(f"{label} {tol[key]:g}" for key, label in
                       (("stationarity", "stationarity"), ("feasibility", "relative feasibility"))
                       if tol[key] is not None)
    status = np.atleast_1d(np.asarray(result.status, dtype=object))
    lines = [f"KKT residuals of {getattr(result, 'solver', '?')!r} beyond tolerance ({limits}; from {tol['source']})",
             "", f"Frames beyond tolerance: {_percent(int(bad.sum()), int(checked.sum()))}"]
    for key, label, values in (("stationarity", "stationarity", stat), ("feasibility", "relative feasibility", feas)):
        if tol[key] is None:
            continue
        v = np.where(checked, values, -np.inf)
        k = int(np.argmax(np.where(np.isnan(v), np.inf, v)))
        lines.append(f"Max {label}: {values[k]:.3e} (frame {k})")

    lines.append(f"{'frame':>6}  {'stationarity':>13}  {'rel. feasibility':>16}  status")
    _worst_rows(lines, bad, [(stat, tol["stationarity"]), (feas, tol["feasibility"])],
                lambda f: f"{f:>6}  {_fmt(stat[f], tol['stationarity']):>13}  {_fmt(feas[f], tol['feasibility']):>16}  "
                          f"{status[f] if f < len(status) else '?'}")


def objective_floor(problem) -> np.ndarray:
    """Per frame, the absolute floor of relative objective comparisons, shape (F,): the objective of an
    error of 1e-3 pixel in every observation (:func:`st_opt.diagnostics.objective_floor` for Eq. 4;
    ``1e-6 * sum(confidences)`` for the pixel objective, Eq. 1), since the optimum of noise-free data is 0
    up to rounding. 0 for other objectives (no scale is known)."""
    from ..diagnostics import objective_floor as algebraic_floor
    from ..formulations.objectives import Algebraic, Reprojection
    if isinstance(problem.objective, Algebraic):
        return algebraic_floor(problem)
    if isinstance(problem.objective, Reprojection):
        return 1e-6 * problem.confidences.sum(axis=(1, 2))
    return np.zeros(problem.n_frames)


def _reference_parts(reference):
    """``(joints (F, J, 3), objective (F,), label, joint names or None)`` of a Result or a reference case."""
    if not (hasattr(reference, "joints") and hasattr(reference, "objective")):
        raise StOptError(f"reference: expected a st_opt.Result or a reference case (st_opt.testing.reference_cases), "
                         f"got {type(reference).__name__}")
    joints = np.asarray(reference.joints, dtype=float)
    label = getattr(reference, "name", None) or getattr(reference, "solver", None) or type(reference).__name__
    problem = getattr(reference, "problem", None)
    names = getattr(getattr(problem, "skeleton", None), "names", None)
    return joints, _per_frame(reference.objective), label, names


def agreement(result, reference, *, problem=None) -> dict:
    """Frame-by-frame agreement of ``result`` with ``reference`` (a Result or a reference case): what
    :func:`assert_agree` tests, and what ``st-opt regress`` records.

    Returns
    -------
    dict
        ``distance`` (F,): the largest joint distance per frame, calibration units (0 where both are NaN,
        inf where one is); ``worst_joint`` (F,): its joint; ``objective_difference`` (F,): the signed
        relative difference ``(f - f_ref) / max(|f_ref|, floor)`` (0 where both are NaN,
        inf where one is); ``objective``, ``reference_objective`` (F,); ``label`` and ``joint_names`` of the
        reference.
    """
    ref_joints, ref_obj, label, names = _reference_parts(reference)
    joints = np.asarray(result.joints, dtype=float)
    J = joints.shape[-2]
    joints, ref_joints = joints.reshape(-1, J, 3), ref_joints.reshape(-1, ref_joints.shape[-2], 3)
    obj = _per_frame(result.objective)
    if joints.shape != ref_joints.shape or len(obj) != len(ref_obj):
        raise AssertionError(f"Results are not comparable: result joints {joints.shape}, objectives {obj.shape}; "
                             f"reference {label!r} joints {ref_joints.shape}, objectives {ref_obj.shape}")
    with np.errstate(invalid="ignore"):
        a_nan, b_nan = np.isnan(joints).any(-1), np.isnan(ref_joints).any(-1)
        d = np.linalg.norm(joints - ref_joints, axis=-1)
        d = np.where(a_nan & b_nan, 0.0, np.where(a_nan | b_nan, np.inf, d))           # (F, J)
        both = np.isnan(obj) & np.isnan(ref_obj)
        problem = problem if problem is not None else getattr(reference, "problem", None)
        floor = objective_floor(problem) if problem is not None else 0.0
        rel = (obj - ref_obj) / np.maximum(np.maximum(np.abs(ref_obj), floor), np.finfo(float).tiny)
        rel = np.where(both, 0.0, np.where(np.isnan(rel), np.inf, rel))
    return {"distance": d.max(axis=1), "worst_joint": d.argmax(axis=1), "objective_difference": rel,
            "objective": obj, "reference_objective": ref_obj, "label": label, "joint_names": names}


def assert_agree(result, reference, atol: float = 1e-4, objective_rtol: float = 1e-8, *, problem=None, frames=None):
    """Assert that ``result`` agrees with ``reference`` frame by frame: joints and objectives.

    Parameters
    ----------
    result : Result
    reference : Result or ReferenceCase
        Another result of the same problem, or a reference case (its known joints and objective;
        ``assert_agree(result, case, **case.tolerance)`` holds it to the case's own tolerance).
    atol : float, default 1e-4
        Largest distance between a joint of ``result`` and the same joint of ``reference``, in
        calibration units (mm for the virtual scenes and the reference cases).
    objective_rtol : float, default 1e-8
        Largest relative difference of the objectives, ``|f - f_ref| / max(|f_ref|, floor)``, with the
        floor of the problem (the objective of a 1e-3 px error in every observation: noise-free optima
        are 0 up to rounding), known from a reference case or from ``problem``; 0 without either.
    problem : Problem, optional
        The problem both results solve (only for the floor; a reference case brings its own).
    frames : indices, slice or boolean mask, optional
        Compare only these frames (default: every frame).

    Notes
    -----
    A joint that is NaN in both (a frame or joint that neither could determine, flagged in their
    statuses) agrees; NaN in only one of them does not. Joints have shape (F, J, 3) (or (J, 3) for
    a single frame) in calibration units.

    Raises
    ------
    AssertionError
        Listing the frames beyond tolerance, the worst first, with their joint distance (and the
        joint), the two objectives and their relative difference.
    """
    for name, value in (("atol", atol), ("objective_rtol", objective_rtol)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not value >= 0:
            raise StOptError(f"{name}: expected a non-negative tolerance, got {value!r}")
    a = agreement(result, reference, problem=problem)
    distance, worst_joint, rel = a["distance"], a["worst_joint"], np.abs(a["objective_difference"])
    obj, ref_obj, label, names = a["objective"], a["reference_objective"], a["label"], a["joint_names"]
    F = len(distance)
    checked = _selected(F, frames)
    bad_j, bad_o = ~(distance <= atol) & checked, ~(rel <= objective_rtol) & checked
    bad = bad_j | bad_o
    if not bad.any():
        return
    joint_name = (lambda j: str(names[j])) if names is not None else (lambda j: f"joint {j}")
    lines = [f"Result of {getattr(result, 'solver', '?')!r} disagrees with {label!r} "
             f"(atol={atol:g} calibration units, objective_rtol={objective_rtol:g})", "",
             f"Frames beyond tolerance: {_percent(int(bad.sum()), int(checked.sum()))} (joints: {int(bad_j.sum())}, objectives: "
             f"{int(bad_o.sum())})"]
    k = int(np.argmax(np.where(checked, distance, -1.0)))
    lines.append(f"Max joint distance: {distance[k]:.3e} (frame {k}, {joint_name(worst_joint[k])})")
    k = int(np.argmax(np.where(checked, rel, -1.0)))
    lines.append(f"Max relative objective difference: {rel[k]:.3e} (frame {k})")
    lines.append(f"{'frame':>6}  {'joint distance':>14}  {'worst joint':<12}  {'objective':>12}  {'reference':>12}  "
                 f"{'rel. difference':>15}")
    _worst_rows(lines, bad, [(distance, atol), (rel, objective_rtol)],
                lambda f: f"{f:>6}  {_fmt(distance[f], atol):>14}  {joint_name(worst_joint[f]):<12}  {obj[f]:>12.6g}  "
                          f"{ref_obj[f]:>12.6g}  {_fmt(rel[f], objective_rtol):>15}")
