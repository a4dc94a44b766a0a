"""The honest interval of every frame: ``Result.optimality_gap``, its column in ``compare()``, the CLI's
certificate line and the certificate measures of the studies (:mod:`st_opt.experiments.certificates`).

The independent truth is a multistart of ``ipopt``: no feasible point it finds may lie below a lower
bound, so ``objective * (1 - optimality_gap)`` (the bound) must not exceed the best of them.
"""

import warnings

import numpy as np
import pytest

import st_opt
import st_opt.testing
from st_opt.cli._common import certificate_line
from st_opt.experiments.certificates import certificate_measures, certificate_row

from conftest import hard_chain_problem

#: A bound is at most the best objective up to the rounding of evaluating Eq. (4) (measured below
#: 3e-13 relative, see st_opt/solvers/sdp.py) and ipopt's feasibility tolerance (1e-9 relative).
BOUND_RTOL = 1e-8


def best_ipopt_objective(problem, n_random=6, seed=0):
    """The lowest objective ipopt reaches from st and randomly moved starts (st_opt.testing.multistart_best)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return st_opt.testing.multistart_best(problem, starts=1 + n_random, seed=seed)


@pytest.fixture(scope="module")
def virtual():
    return st_opt.synthetic.scene(4, "round", 20.0, 6, seed=1).problem()


def test_certified_frames_have_a_gap_within_the_certificate_tolerance(virtual):
    res = st_opt.solve(virtual, "newton")
    assert res.certified.all()
    # newton certifies at gap_tol = 1e-9 of max(|f|, f0); the gap is the same ratio, recomputed
    assert np.all(res.optimality_gap <= 1e-9) and np.all(res.optimality_gap >= -1e-12)
    best = best_ipopt_objective(virtual, n_random=2)
    lower = res.objective * (1 - res.optimality_gap)
    assert np.allclose(lower, res.lower_bound, rtol=1e-12, atol=0)
    assert np.all(lower <= best * (1 + BOUND_RTOL))


def test_a_method_without_bounds_has_no_gap(virtual):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = st_opt.solve(virtual, "st", fallback="none")
    assert np.all(np.isnan(res.optimality_gap)) and not res.certified.any()
    line = certificate_line(res, np.arange(virtual.n_frames))
    assert line.startswith("certified globally optimal: 0 of 6 frames") and "no lower bounds" in line


def test_the_gap_of_a_frame_that_is_not_tight_is_a_true_interval():
    problem = hard_chain_problem(123)
    res = st_opt.solve(problem, "sdp")
    assert not res.certified[0]
    gap = float(res.optimality_gap[0])
    best = float(best_ipopt_objective(problem, n_random=6, seed=123)[0])
    # the global optimum lies in [objective * (1 - gap), objective]: the best ipopt point is inside
    assert res.objective[0] * (1 - gap) <= best * (1 + BOUND_RTOL)
    assert best <= res.objective[0] * (1 + BOUND_RTOL)
    assert gap > 1e-6                                         # a real gap (tests/test_sdp.py measures it)
    line = certificate_line(res, np.array([17]))
    assert line.startswith("certified globally optimal: 0 of 1 frames") and "(frame 17;" in line
    assert f"{gap:.2e}" in line


def test_compare_reports_the_gap_column(virtual):
    rows = st_opt.compare(virtual.subset(slice(0, 2)), methods=("dlt", "newton"), reference="newton")
    by = {r["method"]: r for r in rows}
    assert np.all(np.isnan(by["dlt"]["optimality_gap"]))
    assert np.all(by["newton"]["optimality_gap"] <= 1e-9)
    assert "opt_gap" in rows.table().splitlines()[0]
    per = rows.per_frame_rows()
    assert all("optimality_gap" in r for r in per)


def test_certificate_measures_find_tight_frames_a_method_left_uncertified(virtual):
    """ipopt certifies nothing; the relaxation is tight on these frames, so every frame is 'tight but
    uncertified': the study's check can fail. newton on the same frames leaves none."""
    sub = virtual.subset(slice(0, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        m_ipopt = certificate_measures(sub, st_opt.solve(sub, "ipopt"))
        m_newton = certificate_measures(sub, st_opt.solve(sub, "newton"))
    assert m_ipopt["checked"].all() and m_ipopt["tight_uncertified"].all()
    assert certificate_row(m_ipopt)["tight_uncertified_share"] == 1.0
    # tight frames: the relaxation's bound meets ipopt's objective (Clarabel's accuracy, 1e-6 relative)
    assert np.all(m_ipopt["remaining_gap"] <= 1e-6)
    row = certificate_row(m_newton)
    assert not m_newton["checked"].any()
    assert row == {"certified_share": 1.0, "tight_uncertified_share": 0.0, "remaining_gap_median": ""}


def test_certificate_measures_of_a_frame_that_is_not_tight():
    problem = hard_chain_problem(123)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        exact = st_opt.solve(problem, "newton")
        m = certificate_measures(problem, exact)
    assert not exact.certified[0] and m["checked"][0] and not m["tight"][0]
    assert not m["tight_uncertified"][0]
    best = float(best_ipopt_objective(problem, n_random=6, seed=123)[0])
    assert m["lower_bound"][0] <= best * (1 + BOUND_RTOL) and m["objective"][0] >= best * (1 - BOUND_RTOL)
    assert certificate_row(m)["remaining_gap_median"] == pytest.approx(m["remaining_gap"][0], rel=0)
    assert m["remaining_gap"][0] > 1e-6


def test_no_frame_with_a_tight_relaxation_is_left_uncertified_at_4_cameras_20px():
    """The issue's must-show: on virtual data at 4 cameras and 20 px, every frame newton leaves uncertified
    is checked by sdp (the independent relaxation) and none of them is tight."""
    problem = st_opt.synthetic.scene(4, "round", 20.0, 200, seed=0).problem()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        m = certificate_measures(problem, st_opt.solve(problem, "newton"))
    row = certificate_row(m)
    assert row["tight_uncertified_share"] == 0.0 and not m["tight_uncertified"].any()
    assert row["certified_share"] >= 0.95                       # measured 0.995 (199 of 200)
    assert np.all(m["checked"] == ~m["certified"])              # every uncertified frame went to sdp


def test_newton_with_the_sdp_certifier_hands_its_relaxation_check_to_the_measures():
    """certifier="sdp": newton records which frames went to sdp and whether their relaxation is tight;
    the measures read that instead of solving the relaxation again, and agree with a fresh sdp run."""
    problem = hard_chain_problem(123)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        final = st_opt.solve(problem, "newton", certifier="sdp")
        fresh = st_opt.solve(problem, "sdp")
    assert final.extras["relaxation_checked"][0] and not final.extras["relaxation_tight"][0]
    assert not fresh.extras["tight"][0]
    m = certificate_measures(problem, final)
    assert m["checked"][0] and not m["tight"][0] and not m["tight_uncertified"][0]
    # the bound is at least sdp's own (newton takes the larger), and still below the best ipopt point
    assert final.lower_bound[0] >= fresh.lower_bound[0]
    assert final.lower_bound[0] <= best_ipopt_objective(problem, n_random=6, seed=123)[0] * (1 + BOUND_RTOL)
