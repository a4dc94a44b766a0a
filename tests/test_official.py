"""The official implementation's outputs are reproduced by ``st`` and ``ls``.

Tolerance: 1e-9 relative (||x - x_official|| / ||x_official||), and for ``st`` frame by frame the
official reference cases' own tolerance (``st_opt.testing.reference_cases("official")``: every joint
within 1e-6 mm, about 1e-9 of the poses' ~2 m extent; objectives within 1e-8). Both codes solve
the same linear systems in float64; differences come from rounding in well-conditioned 3x3 and
16x16 solves (measured about 1e-14 relative), so these leave five orders of margin while still
catching any change of algorithm (using T^(0) instead of T^(i-1) in SCA changes results by up to
~13 mm, ~1e-2 relative).
"""

from __future__ import annotations

import sys
from collections import defaultdict

import numpy as np
import pytest

import st_opt
from st_opt.testing.cases import official_cases as official_reference_cases
from conftest import OFFICIAL, ROOT, official_cases, relative_error

TOL = 1e-9
PARENTS, NAMES, CASES = official_cases()
#: The same cases as st_opt.testing reference cases (of $ST_OPT_OFFICIAL_VECTORS when it is set).
REFERENCE = {c.name: c for c in official_reference_cases(OFFICIAL)}


def test_root_first_preset_is_the_official_order():
    skel = st_opt.skeletons.get("h36m-root-first")
    assert skel.parents.tolist() == PARENTS.tolist()
    assert list(skel.names) == [str(n) for n in NAMES]


def _problem(case):
    skel = st_opt.skeletons.get("h36m-root-first")
    return st_opt.Problem(skel, case["projections"], case["keypoints_2d"], case["confidences"],
                          case["bone_lengths"])


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_frame_by_frame(case):
    reference = REFERENCE[f"official-{case['name']}"]
    # the case's method: st with max_violation=inf (the official algorithm, which never compares its result
    # with the lengths), interpolation="length" and the case's n_steps
    assert reference.method == "st" and reference.options["max_violation"] == np.inf
    st = reference.solve()
    assert st.joints.shape == (17, 3)
    reference.check(st)
    ls = st_opt.solve(_problem(case), "ls")
    assert relative_error(ls.joints, case["x_ls"]) < TOL, case["setting"]


def _groups():
    groups = defaultdict(list)
    for case in CASES:
        groups[(case["projections"].shape[0], case["n_steps"])].append(case)
    return sorted(groups.items())


@pytest.mark.parametrize("key,cases", _groups(), ids=[f"c{k[0]}-n{k[1]}" for k, _ in _groups()])
def test_batched(key, cases):
    skel = st_opt.skeletons.get("h36m-root-first")
    stack = lambda name: np.stack([c[name] for c in cases])
    problem = st_opt.Problem(skel, stack("projections"), stack("keypoints_2d"), stack("confidences"),
                             stack("bone_lengths"))
    st = st_opt.solve(problem, "st", n_steps=key[1], max_violation=np.inf)       # the official algorithm
    ls = st_opt.solve(problem, "ls")
    assert st.joints.shape == (len(cases), 17, 3)
    for f, case in enumerate(cases):
        assert relative_error(st.joints[f], case["x_st"]) < TOL, case["name"]
        assert relative_error(ls.joints[f], case["x_ls"]) < TOL, case["name"]


def test_first_inverse_variant_is_distinguishable():
    """The check can fail: SCA with T^(0) in every step (the algorithm as printed) is far away."""
    multi = [c for c in CASES if c["n_steps"] > 1]
    worst = 0.0
    for case in multi:
        problem = _problem(case)
        red = problem.reduced
        b = red.b0.copy()
        N = case["n_steps"]
        Tinv = red.A_inv[0]
        T = Tinv.copy()
        for i in range(N):
            s = np.linalg.norm(b[0], axis=1)
            target = (s * (N - i - 1) + case["bone_lengths"]) / (N - i)
            Db = np.zeros((48, 16))
            Db[np.arange(48), np.repeat(np.arange(16), 3)] = b[0].ravel()
            lam = np.linalg.solve(Db.T @ Tinv @ Db, (s**2 - target**2) / 4)
            T = T - 2 * T @ np.diag(np.repeat(lam, 3)) @ T
            b = (T @ red.beta[0].ravel()).reshape(1, 16, 3)
        worst = max(worst, relative_error(red.joints(b)[0], case["x_st"]))
    assert worst > 1e3 * TOL


def test_dense_benchmark_baseline_matches_official():
    """The benchmark's per-frame dense baseline computes the same thing (else its timing means nothing)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from dense_reference import dense_st_frame
    for case in CASES[:10]:
        x = dense_st_frame(PARENTS, case["projections"], case["keypoints_2d"], case["confidences"],
                           case["bone_lengths"], case["n_steps"])
        assert relative_error(x, case["x_st"]) < TOL


def test_tight_dense_baseline_matches_official():
    """The speed table's baseline (st_opt.experiments.timing.DenseST) computes the official outputs."""
    from st_opt.experiments.timing import DenseST
    dense = DenseST(st_opt.skeletons.get("h36m-root-first"))
    for case in CASES:
        x = dense(case["projections"], case["keypoints_2d"], case["confidences"], case["bone_lengths"], case["n_steps"])
        assert relative_error(x, case["x_st"]) < TOL
