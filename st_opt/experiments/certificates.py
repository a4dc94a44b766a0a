r"""How much of a set of frames the exact solver proves globally optimal, and how far the rest can be.

For an exact result (``newton`` by default), every frame it does not certify is handed to ``sdp``,
Shor's relaxation (or, for ``newton`` with ``certifier="sdp"``, the relaxation it ran on those frames
is read from its extras):

* a frame whose relaxation is *tight* (its optimal Z has rank one, ``extras["tight"]``) has a provable
  global optimum, so an exact solver that leaves it uncertified has missed a certificate it could
  have had: ``tight_uncertified`` counts those frames, and must be 0;
* on the frames left (not tight, the genuinely hard ones) the remaining gap is the proven relative gap
  :math:`(f - f_{lb}) / \max(|f|, f_0)` between the best feasible objective found (the exact
  result's, or the relaxation's rounded point where that is lower) and the best lower bound (the
  larger of the exact result's and the relaxation's); see
  :func:`st_opt.diagnostics.optimality_gap`.

These are measures of a study, computed from results and the problem; nothing here changes a
solver's answer.
"""

from __future__ import annotations

import warnings

import numpy as np

from .. import diagnostics
from ..drivers import solve

__all__ = ["certificate_measures", "certificate_row"]


def certificate_measures(problem, exact, threads=None) -> dict:
    """Per-frame certificate measures of ``exact`` (a batched :class:`~st_opt.Result` of ``problem``).

    Returns
    -------
    dict of (F,) arrays
        ``certified`` (bool, the exact result's), ``checked`` (bool: the frame was handed to ``sdp``),
        ``tight`` (bool: the relaxation is tight; False where not checked or certified),
        ``tight_uncertified`` (bool: tight but not certified by ``exact``), ``lower_bound`` and
        ``objective`` (the best of both results), ``remaining_gap`` (the proven relative gap of the
        frames not certified, NaN on the certified ones and where no bound exists).
    """
    certified = np.asarray(exact.certified, dtype=bool).copy()
    F = certified.size
    lower = np.asarray(exact.lower_bound, dtype=float).copy()
    objective = np.asarray(exact.objective, dtype=float).copy()
    joints = np.asarray(exact.joints, dtype=float).copy()
    tight = np.zeros(F, dtype=bool)
    determined = problem.determined_joints().all(axis=1)
    if "relaxation_checked" in exact.extras:    # newton with certifier="sdp" has run the relaxation already
        checked = np.asarray(exact.extras["relaxation_checked"], dtype=bool).copy()
        tight = np.asarray(exact.extras["relaxation_tight"], dtype=bool).copy()
        idx = np.zeros(0, dtype=np.intp)
    else:
        checked = ~certified & determined       # a frame with an under-observed joint has no bound at all
        idx = np.flatnonzero(checked)
    if idx.size:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)      # counted here, not warned about
            relax = solve(problem.subset(idx), "sdp", threads=threads)
        tight[idx] = np.asarray(relax.extras["tight"], dtype=bool) & relax.frame_ok
        lower[idx] = np.fmax(lower[idx], np.asarray(relax.lower_bound, dtype=float))
        better = np.asarray(relax.frame_ok, dtype=bool) & (np.asarray(relax.objective) < objective[idx])
        objective[idx[better]] = np.asarray(relax.objective)[better]
        joints[idx[better]] = np.asarray(relax.joints)[better]
    gap = diagnostics.optimality_gap(problem, objective, lower, joints)
    gap[certified] = np.nan
    return {"certified": certified, "checked": checked, "tight": tight, "tight_uncertified": tight & ~certified,
            "lower_bound": lower, "objective": objective, "remaining_gap": gap}


def certificate_row(measures: dict) -> dict:
    """The study columns of :func:`certificate_measures` (possibly of several chunks joined):
    ``certified_share``, ``tight_uncertified_share`` (must be 0) and ``remaining_gap_median`` (the
    median proven gap of the frames left uncertified with a bound; an empty cell, ``""``, when there are
    none)."""
    certified = np.asarray(measures["certified"], dtype=bool)
    gap = np.asarray(measures["remaining_gap"], dtype=float)
    rest = gap[~certified & np.isfinite(gap)]
    return {"certified_share": float(np.mean(certified)) if certified.size else float("nan"),
            "tight_uncertified_share": (float(np.mean(measures["tight_uncertified"])) if certified.size
                                        else float("nan")),
            "remaining_gap_median": float(np.median(rest)) if rest.size else ""}
