"""Bad input raises a StOptError subclass whose message names the argument, the expectation and the value."""

from __future__ import annotations

import numpy as np
import pytest

import st_opt
from st_opt import DegenerateError, ProblemError, SolverNotFound, StOptError, UnsupportedError


@pytest.fixture()
def data(clean_scene):
    s = clean_scene
    return dict(skeleton=s.skeleton, projections=s.projections, keypoints=s.keypoints[0],
                bone_lengths=s.bone_lengths[0])


def _make(data, **changes):
    kw = dict(data)
    kw.update(changes)
    return st_opt.Problem(**kw)


def _nan_at(a, index):
    a = np.array(a, dtype=float)
    a[index] = np.nan
    return a


CASES = [
    # (changes, exception, fragments that must appear in the message)
    ({"projections": np.zeros((4, 3, 3))}, ProblemError, ["projections", "(C, 3, 4)", "(4, 3, 3)"]),
    ({"keypoints": np.zeros((4, 16, 2))}, ProblemError, ["keypoints", "J=17", "(4, 16, 2)"]),
    ({"keypoints": np.zeros((3, 17, 2))}, ProblemError, ["keypoints", "C=4", "(3, 17, 2)"]),
    ({"keypoints": np.zeros((4, 17, 3))}, ProblemError, ["keypoints", "(4, 17, 3)"]),
    ({"confidences": np.ones((4, 16))}, ProblemError, ["confidences", "(C, J)", "(4, 16)"]),
    ({"confidences": -np.ones((4, 17))}, ProblemError, ["confidences", "non-negative", "-1.0"]),
    ({"confidences": np.full((4, 17), np.inf)}, ProblemError, ["confidences", "finite", "inf"]),
    ({"bone_lengths": np.ones(15)}, ProblemError, ["bone_lengths", "(16,)", "(15,)"]),
    ({"bone_lengths": np.r_[np.ones(15), 0.0]}, ProblemError, ["bone_lengths", "strictly positive", "0.0", "Nose"]),
    ({"bone_lengths": np.r_[-1.0, np.ones(15)]}, ProblemError, ["bone_lengths", "positive", "-1.0", "RAnkle"]),
    ({"bone_lengths": np.full(16, np.nan)}, ProblemError, ["bone_lengths", "finite", "nan"]),
    ({"projections": np.full((4, 3, 4), np.nan)}, ProblemError, ["projections", "finite", "nan"]),
    ({"keypoints": np.full((4, 17, 2), "a")}, ProblemError, ["keypoints", "numeric", "<U1"]),
    ({"keypoints": np.array([[1.0, 2.0], [3.0]], dtype=object)}, ProblemError, ["keypoints", "numeric"]),
    ({"projections": np.zeros((1, 3, 4)), "keypoints": np.zeros((1, 17, 2))}, ProblemError,
     ["projections", "at least 2 cameras", "1"]),
    ({"keypoints": np.zeros((5, 4, 17, 2)), "confidences": np.ones((6, 4, 17))}, ProblemError,
     ["frames", "'keypoints': 5", "'confidences': 6"]),
    ({"skeleton": "h36m"}, ProblemError, ["skeleton", "Skeleton", "str"]),
]


@pytest.mark.parametrize("changes,exc,fragments", CASES, ids=[str(i) for i in range(len(CASES))])
def test_bad_problem(data, changes, exc, fragments):
    with pytest.raises(exc) as err:
        _make(data, **changes)
    for fragment in fragments:
        assert fragment in str(err.value), (fragment, str(err.value))


def test_infinite_keypoint_names_its_index(data):
    x = np.array(data["keypoints"])
    x[2, 5, 1] = np.inf
    with pytest.raises(ProblemError, match=r"keypoints: expected finite values, got inf at index \(2, 5, 1\)"):
        _make(data, keypoints=x)


def test_nan_keypoint_is_a_missing_observation(data):
    problem = _make(data, keypoints=_nan_at(data["keypoints"], (2, 5, 1)))
    assert problem.confidences[0, 2, 5] == 0.0 and problem.confidences[0, 2, 4] == 1.0
    assert problem.view_counts()[0, 5] == 3


def test_missing_bone_lengths_for_st(data):
    problem = _make(data, bone_lengths=None)
    with pytest.raises(UnsupportedError, match="bone_lengths") as err:
        st_opt.solve(problem, "st")
    assert "dlt" in str(err.value) and "ls" in str(err.value)
    assert st_opt.solve(problem, "ls").status == "solved"       # the baselines need no lengths


def test_joint_seen_by_one_view_is_named_and_flagged(data):
    w = np.ones((4, 17))
    w[1:, 10] = 0.0                       # RWrist only in camera 0
    problem = _make(data, confidences=w)
    for method in ("st", "ls", "dlt"):
        with pytest.warns(RuntimeWarning, match=r"fewer than two views \(first: joint 'RWrist', frame 0;"):
            res = st_opt.solve(problem, method)
        assert res.status == "partial" and res.joint_status[10] == "one_view"
        assert list(res.joint_status).count("observed") == 16


def test_unknown_method_lists_available(data):
    with pytest.raises(SolverNotFound) as err:
        st_opt.solve(_make(data), "sst")
    assert "'sst'" in str(err.value)
    for name in ("dlt", "ls", "st"):
        assert name in str(err.value)


@pytest.mark.parametrize("options,exc,fragment", [
    ({"n_step": 3}, UnsupportedError, "unknown option(s) ['n_step']"),
    ({"n_steps": 0}, ProblemError, "n_steps: expected an integer from 1 to 100, got 0"),
    ({"n_steps": 101}, ProblemError, "n_steps: expected an integer from 1 to 100, got 101"),
    ({"n_steps": 2.5}, ProblemError, "n_steps"),
    ({"interpolation": "cubic"}, ProblemError, "interpolation: expected 'length' or 'squared', got 'cubic'"),
    ({"threads": 0}, ProblemError, "threads: expected a positive integer"),
])
def test_bad_options(data, options, exc, fragment):
    with pytest.raises(exc) as err:
        st_opt.solve(_make(data), "st", **options)
    assert fragment in str(err.value)


def test_not_a_problem():
    with pytest.raises(ProblemError, match="problem: expected a st_opt.Problem"):
        st_opt.solve({"keypoints": 1}, "st")


def test_all_errors_share_the_base():
    for exc in (ProblemError, DegenerateError, SolverNotFound, UnsupportedError, st_opt.DataError, st_opt.SolverError):
        assert issubclass(exc, StOptError)


def test_a_problem_keeps_its_data_when_the_callers_arrays_change():
    """A Problem copies writeable inputs: what the caller writes into its arrays afterwards (a capture loop
    reusing its buffers) reaches neither the solve nor the diagnostics computed later, on first access (the
    KKT stationarity and min_eig, from the problem's reduced form). The truth: the same problem built from
    private copies."""
    scene = st_opt.synthetic.scene(4, "round", 4.0, 3, seed=2)
    P, x, L = scene.projections.copy(), scene.keypoints.copy(), scene.bone_lengths.copy()
    w = np.ones(x.shape[:-1])
    kept = st_opt.Problem(scene.skeleton, P, x, w, L)
    fresh = st_opt.Problem(scene.skeleton, P.copy(), x.copy(), w.copy(), L.copy())
    early = st_opt.solve(kept, "st")
    x[:] += 50.0
    w[:] = 0.5
    P[:, :, 3] += 100.0
    L *= 1.1
    late, truth = st_opt.solve(kept, "st"), st_opt.solve(fresh, "st")
    for res in (early, late):
        assert np.array_equal(res.joints, truth.joints) and np.array_equal(res.objective, truth.objective)
        assert np.array_equal(res.kkt.stationarity, truth.kkt.stationarity)
        assert np.array_equal(res.kkt.min_eig, truth.kkt.min_eig)
    shared = st_opt.Problem(scene.skeleton, kept.projections, kept.keypoints, kept.confidences, kept.bone_lengths)
    assert shared.keypoints.base is kept.keypoints.base or np.shares_memory(shared.keypoints, kept.keypoints)
