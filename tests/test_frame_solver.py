"""``FrameSolver``: the answer of ``solve(Problem(...))`` for every frame, to the last bit.

The independent truth is ``st_opt.solve`` on the frame's own ``Problem``: every field of the Result
(numbers compared exactly, NaN equal to NaN), the KKT record's lazy measures, the extras and the
warnings. Frames are drawn where the compiled path runs (noisy synthetic frames, the real recording's
complete frames) and where it must hand over (missing keypoints, one-view joints, points behind a
camera, SCA outside max_violation, frames outside the images, bad input).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

import st_opt
from st_opt import FrameSolver, Problem, ProblemError, UnsupportedError, _kernels, skeletons, solve, synthetic
from st_opt.result import KKT, Result

from conftest import BALANCING, QCA, STATIC


def _same(a, b, where=""):
    """Exact equality of two values of a Result (arrays bitwise with NaN equal to NaN; dicts and KKT records
    entry by entry)."""
    if isinstance(a, KKT):
        assert isinstance(b, KKT), where
        for name in ("feasibility", "relative_feasibility", "stationarity", "min_eig", "multipliers",
                     "multiplier_source", "violations"):
            _same(getattr(a, name), getattr(b, name), f"{where}.{name}")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), (where, sorted(a), sorted(b))
        for key in a:
            _same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (np.ndarray, float, np.floating)) and not isinstance(a, bool):
        a_arr, b_arr = np.asarray(a), np.asarray(b)
        assert type(a) is type(b) and a_arr.dtype == b_arr.dtype and a_arr.shape == b_arr.shape, (where, a, b)
        if a_arr.dtype.kind == "f":
            assert np.array_equal(a_arr, b_arr, equal_nan=True), where
        else:
            assert np.array_equal(a_arr, b_arr), where
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


def assert_same_result(fast: Result, slow: Result):
    """Every field but ``solve_time`` (a clock) the same, with the same types."""
    names = [f.name for f in dataclasses.fields(Result)]
    assert "solve_time" in names
    for name in names:
        if name != "solve_time":
            _same(getattr(fast, name), getattr(slow, name), name)


def general_path(problem, method, **options) -> Result:
    """solve's general path for a single-frame problem (the solver's run, diagnose, the cheirality
    check): the same frame as a batched problem of one frame, solved, then squeezed, as solve squeezes
    the result of a single-frame problem."""
    return solve(problem.subset(slice(None)), method, **options).squeezed()


def _solved_both_ways(solver: FrameSolver, keypoints, confidences=None, **problem_args):
    """(FrameSolver's result, the general path's result, their warnings as text)."""
    with warnings.catch_warnings(record=True) as fast_warnings:
        warnings.simplefilter("always")
        fast = solver(keypoints, confidences)
    with warnings.catch_warnings(record=True) as slow_warnings:
        warnings.simplefilter("always")
        slow = general_path(Problem(solver.skeleton, problem_args.pop("projections"), keypoints, confidences,
                                    **problem_args), solver.method, **solver.options)
    return fast, slow, [str(w.message) for w in fast_warnings], [str(w.message) for w in slow_warnings]


class _Scene:
    """A synthetic scene with its confidences (all ones, but 0.6 on a few views)."""

    def __init__(self, n_cameras=4, sigma=4.0, n_frames=24, seed=3):
        virtual = synthetic.scene(n_cameras, "round", sigma, n_frames, seed=seed)
        self.skeleton, self.projections, self.joints = virtual.skeleton, virtual.projections, virtual.joints
        self.keypoints, self.bone_lengths = virtual.keypoints, virtual.bone_lengths
        self.confidences = np.ones(self.keypoints.shape[:-1])
        self.confidences[:, 1, ::3] = 0.6


@pytest.fixture(scope="module")
def scene():
    return _Scene()


@pytest.mark.parametrize("method, options", [("st", {}), ("st", {"n_steps": 1}),
                                             ("st", {"n_steps": 5, "interpolation": "squared"}),
                                             ("dlt", {}), ("dlt", {"normalize": False}), ("newton", {})])
def test_every_frame_is_what_solve_gives(scene, method, options):
    L = scene.bone_lengths[0]
    solver = FrameSolver(scene.skeleton, scene.projections, L, method, **options)
    for i in range(len(scene.keypoints)):
        fast, slow, fast_w, slow_w = _solved_both_ways(solver, scene.keypoints[i], scene.confidences[i],
                                                       projections=scene.projections, bone_lengths=L)
        assert_same_result(fast, slow)
        assert fast_w == slow_w


@pytest.mark.parametrize("method, options", [("st", {}), ("st", {"n_steps": 2, "fallback": "none"}), ("dlt", {}),
                                             ("newton", {})])
def test_solve_of_a_single_frame_problem_is_the_general_path(scene, method, options):
    """solve takes a single-frame problem of the common case through the same compiled path as FrameSolver;
    its Result (and warnings) are the general path's, in and out of the common case."""
    from st_opt.drivers.solve import _compiled_frame
    L = scene.bone_lengths[0]
    frames = [(scene.keypoints[i], scene.confidences[i]) for i in range(8)] + list(_frame_variants(scene).values())
    compiled = 0
    for x, w in frames:
        problem = Problem(scene.skeleton, scene.projections, x, w, L)
        with warnings.catch_warnings(record=True) as fast_w:
            warnings.simplefilter("always")
            fast = solve(problem, method, **options)
        with warnings.catch_warnings(record=True) as slow_w:
            warnings.simplefilter("always")
            slow = general_path(problem, method, **options)
        assert_same_result(fast, slow)
        assert [str(w.message) for w in fast_w] == [str(w.message) for w in slow_w]
        solver = st_opt.solvers.base.get_solver(method)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            compiled += _compiled_frame(problem, solver, solver.options(options)) is not None
    assert (compiled >= 8) == (method != "newton") and (compiled == 0) == (method == "newton")


def test_the_compiled_path_runs_where_it_should(scene):
    """Noisy synthetic frames are the common case (the test above would pass with everything sent through
    solve): st and dlt have a compiled path, every such frame takes it, and newton has none."""
    L = scene.bone_lengths[0]
    for method in ("st", "dlt"):
        solver = FrameSolver(scene.skeleton, scene.projections, L, method)
        assert "compiled" in repr(solver)
        for i in range(4):
            x, w = scene.keypoints[i][None].copy(), scene.confidences[i][None].copy()
            assert _kernels.observable_frames(solver._compiled_frame.projections, x, w, solver._compiled_frame.size,
                                              Problem.ILL_CONDITIONED)
        assert solver._compiled(scene.keypoints[0], scene.confidences[0]) is not None
    assert "through solve" in repr(FrameSolver(scene.skeleton, scene.projections, L, "newton"))


def test_lengths_optional_for_dlt(scene):
    solver = FrameSolver(scene.skeleton, scene.projections, method="dlt")
    fast, slow, _, _ = _solved_both_ways(solver, scene.keypoints[1], projections=scene.projections)
    assert_same_result(fast, slow)
    assert solver._compiled(scene.keypoints[1], None) is not None


def _frame_variants(scene):
    """Frames outside the common case, each with what makes it so."""
    x, w = scene.keypoints[2].copy(), scene.confidences[2].copy()
    out = {}
    a = x.copy()
    a[1, 5] = np.nan                                   # a missing keypoint (one view fewer)
    out["nan keypoint"] = (a, w)
    b = w.copy()
    b[:3, 7] = 0.0                                     # a joint seen by one view
    out["one view"] = (x, b)
    c = w.copy()
    c[:, 4] = 0.0                                      # an unseen joint
    out["unseen joint"] = (x, c)
    d = w.copy()
    d[:] = 0.0
    d[:2, 0] = 1.0                                     # only the root seen by two views
    out["almost nothing seen"] = (x, d)
    e = x.copy()
    e[0, 3] += 400.0                                   # a gross outlier: SCA beyond max_violation, newton
    out["outlier"] = (e, w)
    out["integer confidences"] = (x, np.ones(w.shape, dtype=int))
    out["list keypoints"] = (x.tolist(), w)
    return out


@pytest.mark.parametrize("method, options", [("st", {}), ("st", {"fallback": "none"}),
                                             ("st", {"max_violation": 1e-12}), ("dlt", {})])
def test_frames_outside_the_common_case_are_what_solve_gives(scene, method, options):
    L = scene.bone_lengths[0]
    solver = FrameSolver(scene.skeleton, scene.projections, L, method, **options)
    for label, (x, w) in _frame_variants(scene).items():
        fast, slow, fast_w, slow_w = _solved_both_ways(solver, x, w, projections=scene.projections, bone_lengths=L)
        assert_same_result(fast, slow)
        assert fast_w == slow_w, label


def test_max_violation_sends_frames_to_the_fallback(scene):
    """A tiny max_violation: every frame misses it, st's own step declines, and solve's newton fallback
    answers (extras["fallback"])."""
    L = scene.bone_lengths[0]
    solver = FrameSolver(scene.skeleton, scene.projections, L, "st", max_violation=1e-12)
    assert solver._compiled(scene.keypoints[0], scene.confidences[0]) is None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert solver(scene.keypoints[0], scene.confidences[0]).extras["fallback"]


@pytest.mark.parametrize("method", ["st", "dlt"])
def test_behind_a_camera_is_what_solve_gives(method):
    """A subject 1.5 m behind camera 0 of a ring of 4 (in front of the other three), as in
    test_cheirality: solve drops camera 0's views and re-solves; FrameSolver hands the frame over."""
    P = synthetic.camera_ring(4, "round")
    truth = synthetic.sample_poses(2, np.random.default_rng(0)) + np.array([0.0, 0.0, -3500.0])
    skel = skeletons.get("h36m")
    x = synthetic.project(P, truth)
    L = skel.bone_lengths(truth)[0]
    solver = FrameSolver(skel, P, L, method)
    fast, slow, fast_w, slow_w = _solved_both_ways(solver, x[0], None, projections=P, bone_lengths=L)
    assert_same_result(fast, slow)
    assert fast_w == slow_w and any("behind a camera" in text for text in slow_w)
    assert (np.asarray(slow.joint_status) == "behind_camera").all()


def test_image_size_marks_keypoints_missing_as_problem_does(scene):
    x, w = scene.keypoints[4], scene.confidences[4]
    L = scene.bone_lengths[0]
    width = float(np.nanmax(x[..., 0]))                # the rightmost keypoint on its border: still inside
    for size in ([width + 50.0, 1e4], [width, 1e4], [width - 1.0, 1e4]):
        solver = FrameSolver(scene.skeleton, scene.projections, L, "st", image_size=size)
        fast, slow, fast_w, slow_w = _solved_both_ways(solver, x, w, projections=scene.projections,
                                                       bone_lengths=L, image_size=size)
        assert_same_result(fast, slow)
        assert fast_w == slow_w
    inside = FrameSolver(scene.skeleton, scene.projections, L, "st", image_size=[width, 1e4])
    assert inside._compiled(x, w) is not None
    outside = FrameSolver(scene.skeleton, scene.projections, L, "st", image_size=[width - 1.0, 1e4])
    assert outside._compiled(x, w) is None


def test_bad_frames_raise_problems_errors(scene):
    solver = FrameSolver(scene.skeleton, scene.projections, scene.bone_lengths[0], "st")
    x, w = scene.keypoints[0], scene.confidences[0]
    cases = [((x[:, :5], w), "keypoints: expected shape"), ((x, -w), "confidences: expected non-negative"),
             ((x, w[:2]), "confidences: expected shape"), ((np.full_like(x, np.inf), w), "keypoints: expected finite"),
             ((x, np.where(w > 0, np.nan, w)), "confidences: expected finite"), ((x.astype(str), w), "keypoints")]
    for (keypoints, confidences), text in cases:
        with pytest.raises(ProblemError) as fast:
            solver(keypoints, confidences)
        with pytest.raises(ProblemError) as slow:
            Problem(scene.skeleton, scene.projections, keypoints, confidences, scene.bone_lengths[0])
        assert text in str(fast.value) and str(fast.value) == str(slow.value)


def test_construction_checks_the_fixed_data_and_the_options(scene):
    skel, P, L = scene.skeleton, scene.projections, scene.bone_lengths[0]
    with pytest.raises(ProblemError, match=r"projections: expected shape \(C, 3, 4\)"):
        FrameSolver(skel, np.broadcast_to(P, (2,) + P.shape), L)
    with pytest.raises(ProblemError, match="skeleton: expected a st_opt.Skeleton"):
        FrameSolver("h36m", P, L)
    with pytest.raises(ProblemError, match="bone_lengths"):
        FrameSolver(skel, P, L[:-1])
    with pytest.raises(UnsupportedError, match="needs fixed bone lengths"):
        FrameSolver(skel, P, method="st")
    with pytest.raises(UnsupportedError, match="unknown option"):
        FrameSolver(skel, P, L, "st", n_step=3)
    with pytest.raises(ProblemError, match="n_steps"):
        FrameSolver(skel, P, L, "st", n_steps=0)
    with pytest.raises(ProblemError, match="max_violation"):
        FrameSolver(skel, P, L, "st", max_violation=-1)
    with pytest.raises(st_opt.SolverNotFound):
        FrameSolver(skel, P, L, "no-such-method")


def test_constraints_reach_every_frame(scene):
    """A constraint list (here a generator, spent once) is kept for every frame; with a constraint the
    compiled KKT does not measure, dlt goes through solve."""
    skel, P = scene.skeleton, scene.projections
    constraints = (c for c in [st_opt.Symmetry()])
    solver = FrameSolver(skel, P, None, "dlt", constraints=constraints)
    assert "through solve" in repr(solver)
    for i in range(2):
        fast, slow, _, _ = _solved_both_ways(solver, scene.keypoints[i], scene.confidences[i], projections=P,
                                             constraints=[st_opt.Symmetry()])
        assert_same_result(fast, slow)
        assert set(fast.kkt.violations) == set(slow.kkt.violations) != set()


def test_reused_input_arrays_do_not_change_a_result(scene):
    """The frame is copied: overwriting the caller's arrays (as a capture loop does) changes neither the
    result nor the KKT measures computed later, on first access."""
    L = scene.bone_lengths[0]
    solver = FrameSolver(scene.skeleton, scene.projections, L, "st")
    x, w = scene.keypoints[5].copy(), scene.confidences[5].copy()
    reference = solve(Problem(scene.skeleton, scene.projections, x, w, L), "st")
    result = solver(x, w)
    x[:] = scene.keypoints[6]
    w[:] = 0.5
    assert_same_result(result, reference)


def test_observation_kernels_match_problem():
    """plain_observations and well_observed against Problem's own notions, on frames with NaN, negative,
    infinite and out-of-image entries and under-observed joints."""
    rng = np.random.default_rng(0)
    scene = _Scene(n_cameras=3, sigma=2.0, n_frames=40, seed=1)
    size = np.array([[2000.0, 1500.0]] * 3)
    for f in range(40):
        x, w = scene.keypoints[f].copy(), scene.confidences[f].copy()
        kind = f % 5
        if kind == 1:
            x[rng.integers(3), rng.integers(17), rng.integers(2)] = np.nan
        elif kind == 2:
            w[rng.integers(3), rng.integers(17)] = 0.0
            w[rng.integers(3), rng.integers(17)] = 0.0
        elif kind == 3:
            x[rng.integers(3), rng.integers(17), 0] = 2000.0 + rng.uniform(-1, 1)
        elif kind == 4:
            w[rng.integers(3), rng.integers(17)] = rng.choice([-1.0, np.inf, np.nan])
        for image_size in (None, size):
            flat = np.zeros((0, 2)) if image_size is None else image_size
            plain = _kernels.plain_observations(x.ravel(), w.ravel(), flat, 3, 17)
            with np.errstate(invalid="ignore"):
                finite_inside = np.isfinite(x).all() and (image_size is None or bool(
                    ((x >= 0) & (x <= size[:, None, :])).all()))
            expected = bool(finite_inside and np.isfinite(w).all() and (w >= 0).all())
            assert plain == expected, (f, image_size is None)
        if plain:
            problem = Problem(scene.skeleton, scene.projections, x, w)
            common = problem.all_determined and not (problem.joint_conditioning() < Problem.ILL_CONDITIONED).any()
            P = _kernels.frame_major(problem.projections)
            assert _kernels.well_observed(P, x[None], w[None], Problem.ILL_CONDITIONED) == common


def test_solution_measures_are_the_separate_kernels(scene):
    """The fused measures are the diagnostics' kernels, bit for bit (finite and in front of the cameras,
    Eq. 4 and re-projection error, bone-length violation), on good, NaN and behind-camera joints."""
    skel = scene.skeleton
    tree = _kernels.tree(skel)
    P = _kernels.frame_major(scene.projections[None])
    x, w = scene.keypoints, scene.confidences
    X = scene.joints.copy()
    X[1, 3] = np.nan
    centre = -np.linalg.solve(scene.projections[0, :, :3], scene.projections[0, :, 3])
    X[2, 5] = 2 * centre - X[2, 5]                      # mirrored through camera 0's centre: behind it
    L = _kernels.frame_major(scene.bone_lengths)
    clean, obj, err, feas, dist = _kernels.solution_measures(P, x, w, X, L, tree.child, tree.parent)
    behind = _kernels.behind_cameras(P, w, X)
    assert np.array_equal(clean, np.isfinite(X).all(axis=(1, 2)) & ~behind.any(axis=(1, 2)))
    assert not clean[1] and not clean[2] and clean[0]
    for mine, theirs in zip((obj, err, feas, dist), _kernels.objective_and_reprojection(P, x, w, X)
                            + _kernels.bone_length_violation(X, L, tree.child, tree.parent)):
        assert np.array_equal(mine, theirs, equal_nan=True)
    _, _, _, feas0, dist0 = _kernels.solution_measures(P, x, w, X, L, np.zeros(0, np.int64), np.zeros(0, np.int64))
    assert not feas0.any() and not dist0.any()


def test_real_recording_frames_are_what_solve_gives():
    """The bundled Pose2Sim trial: its frames (missing keypoints, low confidences, one-view joints) through
    FrameSolver and through solve, frame by frame, for st and dlt; most complete frames take the compiled
    path."""
    from st_opt import bone_lengths
    from st_opt.io import load_recording
    static = load_recording(QCA, STATIC, "body25b")
    skel = static.skeleton
    L = bone_lengths.from_static(skel, static.cameras.projections, static.keypoints, static.confidences,
                                 static.units).to_array(skel)
    rec = load_recording(static.cameras, BALANCING, "body25b")
    P = rec.cameras.projections
    compiled = 0
    for method in ("st", "dlt"):
        solver = FrameSolver(skel, P, L, method)
        for i in range(0, rec.keypoints.shape[0], 4):
            fast, slow, fast_w, slow_w = _solved_both_ways(solver, rec.keypoints[i], rec.confidences[i],
                                                           projections=P, bone_lengths=L)
            assert_same_result(fast, slow)
            assert fast_w == slow_w
            compiled += solver._compiled(rec.keypoints[i], rec.confidences[i]) is not None
    assert compiled > 0, "no real frame took the compiled path"


def test_other_trees_and_two_cameras():
    """Two cameras, the 25-joint body and a 40-joint chain: the compiled path's answers are still solve's."""
    from st_opt.experiments.timing import chain_skeleton, tree_scene
    for skel in (skeletons.get("body25b"), chain_skeleton(40)):
        P, x, lengths = tree_scene(skel, 4, cameras=2, sigma=1.0, seed=5)
        for method in ("st", "dlt"):
            for i in range(4):
                solver = FrameSolver(skel, P, lengths[i], method)
                fast, slow, _, _ = _solved_both_ways(solver, x[i], None, projections=P, bone_lengths=lengths[i])
                assert_same_result(fast, slow)


def test_a_frame_solver_pickles(scene):
    """A FrameSolver crosses process boundaries (pickle, as multiprocessing and Dask send it): the copy gives
    the same results, through its own compiled path."""
    import pickle
    L = scene.bone_lengths[0]
    solver = FrameSolver(scene.skeleton, scene.projections, L, "st", n_steps=2, image_size=[4000.0, 4000.0])
    copy = pickle.loads(pickle.dumps(solver))
    assert repr(copy) == repr(solver) and copy.options == solver.options
    for i in range(3):
        assert_same_result(copy(scene.keypoints[i], scene.confidences[i]), solver(scene.keypoints[i],
                                                                                  scene.confidences[i]))

