"""``newton``'s certificates on the bundled real recording, through the public API (issue 13).

``load_recording`` (Calib.qca.txt and the balancing trial, body25b), lengths from the static trial
(``bone_lengths.from_static``), then ``newton`` with its defaults:

- at least 88% of the frames certified (the dual alone certifies 62%; the hard-case completion the
  rest: 91% measured);
- each certificate holds against IPOPT from six starts per frame (dlt, st, and four st solutions moved by
  Gaussian noise of 100 mm per coordinate): no start reaches an objective below a certified one by more
  than the certificate's tolerance;
- every frame has a finite lower bound, no greater than the best objective any start reached (all the
  frames have every joint seen by two views; frames with under-observed joints get NaN, see
  st_opt/solvers/dual_newton.py).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt import bone_lengths
from st_opt.diagnostics import objective_floor
from st_opt.result import Status
from st_opt.solvers.ipopt import compiled_nlp
from st_opt.testing.cases import _onto_the_lengths       # every bone rescaled to its exact length, root first

from conftest import BALANCING, QCA, STATIC

GAP_TOL = 1e-9          # newton's default gap_tol: certified f - bound <= GAP_TOL max(|f|, f_0)


@pytest.fixture(scope="module")
def real():
    static = st_opt.io.load_recording(QCA, STATIC, "body25b")
    named = bone_lengths.from_static(static.skeleton, static.cameras.projections, static.keypoints,
                                     static.confidences, units=static.units)
    rec = st_opt.io.load_recording(static.cameras, BALANCING, "body25b")
    problem = rec.problem(named.to_array(rec.skeleton))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = st_opt.solve(problem, "newton")
    return problem, res


@pytest.fixture(scope="module")
def multistart(real):
    """Per frame, the best objective IPOPT reaches from dlt, st and four perturbed st starts (converged
    points with the lengths held within 1e-6 mm, then scaled onto them exactly), and how many starts did."""
    problem, _ = real
    nlp = compiled_nlp(problem, 1e-11, 200)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dlt = st_opt.solve(problem, "dlt").joints
        st = st_opt.solve(problem, "st").joints
    rng = np.random.default_rng(0)
    starts = [dlt, st] + [st + rng.normal(scale=100.0, size=st.shape) for _ in range(4)]
    best = np.full(problem.n_frames, np.inf)
    reached = np.zeros(problem.n_frames, dtype=int)
    for start in starts:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = nlp.solve(problem, start)
        ok = np.array([s.ok for s in out.status]) & (problem.bone_length_constraint.violation(out.joints) <= 1e-6)
        f = problem.objective.value(_onto_the_lengths(problem, out.joints))
        best = np.where(ok, np.minimum(best, f), best)
        reached += ok
    return best, reached


def test_at_least_88_percent_certified(real):
    problem, res = real
    by = res.extras["certified_by"]
    assert res.certified.mean() >= 0.88, res.certified.mean()
    assert np.mean(by == "dual") < 0.7                  # the hard-case completion does the difference
    assert res.extras["hard_case_resolved"].sum() >= 20
    assert np.all(res.status[res.certified] == Status.OPTIMAL)
    assert np.all(res.status[~res.certified] == Status.UNCERTIFIED)         # finished by ipopt
    assert np.all(res.extras["fallback"][~res.certified])


def test_certificates_hold_against_ipopt_from_several_starts(real, multistart):
    problem, res = real
    best, reached = multistart
    assert np.all(reached[res.certified] >= 2)          # dlt and st starts at least: a real comparison
    floor = objective_floor(problem)
    tol = GAP_TOL * np.maximum(np.abs(res.objective), floor)
    cert = res.certified
    # No start beats a certified frame by more than the certificate's tolerance.
    assert np.all(res.objective[cert] <= best[cert] + tol[cert]), np.max((res.objective - best)[cert] / tol[cert])
    # And newton's point is no worse than the best start anywhere (uncertified frames are ipopt's own points,
    # polished; 1e-9 relative covers ipopt's tolerance there).
    assert np.all(res.objective <= best * (1 + 1e-9))


def test_every_frame_has_a_finite_bound_below_its_best_objective(real, multistart):
    problem, res = real
    best, _ = multistart
    assert problem.determined_joints().all()
    assert np.all(np.isfinite(res.lower_bound))
    # Weak duality: strictly below the best feasible value (the bound carries its rounding margin, ~1e-14).
    assert np.all(res.lower_bound <= np.minimum(res.objective, best))
    gap = (res.objective - res.lower_bound) / np.abs(res.objective)
    assert np.all(gap[res.certified] <= GAP_TOL)
    assert np.all(gap[~res.certified] > GAP_TOL)        # the uncertified ones are honest about it
