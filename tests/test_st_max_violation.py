"""``st`` compares its result with the lengths it was given (issue 14, "silently wrong solved").

The truth here is independent of the solver: each frame's bone lengths are measured from the
returned joints with :meth:`Skeleton.bone_lengths` and compared with the given lengths.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import st_opt
from st_opt import bone_lengths
from st_opt.experiments.real_sample import sample_files
from st_opt.io import load_recording
from st_opt.result import Status


@pytest.fixture(scope="module")
def real():
    """The bundled real recording (100 frames, 4 cameras) with the static trial's lengths (mm)."""
    files = sample_files()
    static = load_recording(files["calibration"], files["static"], "body25b")
    skel = static.skeleton
    L = bone_lengths.from_static(skel, static.cameras.projections, static.keypoints, static.confidences,
                                 static.units).to_array(skel)
    rec = load_recording(static.cameras, files["balancing"], "body25b")
    return rec.problem(L), L


def _worst_relative_error(problem, joints, L):
    return st_opt.metrics.relative_bone_errors(problem.skeleton, joints, L).max(axis=-1)


def _solve(problem, **options):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = st_opt.solve(problem, "st", **options)
    return res, [str(w.message) for w in caught]


def test_no_solved_frame_of_the_real_recording_misses_a_bone_by_more_than_5_percent(real):
    problem, L = real
    res, _ = _solve(problem)
    worst = _worst_relative_error(problem, res.joints, L)
    solved = np.array([s in (Status.SOLVED, Status.OPTIMAL) for s in res.status])
    assert solved.sum() >= 90                        # the check re-solves a few frames, it does not drop them
    assert np.all(worst[solved] <= 0.05), worst[solved].max()
    assert res.frame_ok.all()                         # newton finished the re-solved frames
    assert np.all(worst <= 0.05)


def test_without_fallback_the_frames_that_miss_their_lengths_are_inaccurate(real):
    problem, L = real
    raw, messages = _solve(problem, fallback="none")
    worst = _worst_relative_error(problem, raw.joints, L)
    inaccurate = np.array([s == Status.INACCURATE for s in raw.status])
    assert inaccurate.any()                           # the bundled recording has such frames (139% at worst)
    np.testing.assert_array_equal(inaccurate, worst > 0.05)
    assert not raw.frame_ok[inaccurate].any()
    assert any("more than 5% (max_violation)" in m and f"in {int(inaccurate.sum())} frame(s)" in m for m in messages)
    # the default re-solves exactly these frames
    fixed, _ = _solve(problem)
    np.testing.assert_array_equal(fixed.extras["fallback"], inaccurate)
    np.testing.assert_allclose(fixed.extras["relative_violation"], worst, rtol=1e-9)


def test_max_violation_sets_the_threshold_and_inf_turns_the_check_off(real):
    problem, L = real
    raw, _ = _solve(problem, fallback="none", max_violation=np.inf)
    assert all(s == Status.SOLVED for s in raw.status)
    worst = _worst_relative_error(problem, raw.joints, L)
    strict, _ = _solve(problem, fallback="none", max_violation=0.01)
    np.testing.assert_array_equal(np.array([s == Status.INACCURATE for s in strict.status]), worst > 0.01)
    np.testing.assert_array_equal(strict.joints, raw.joints)           # flagged, not changed


def test_plain_st_frames_far_off_their_lengths_are_re_solved():
    """One ST step on noisy data misses many bones by more than 5%: those frames go to newton."""
    scene = st_opt.synthetic.scene(n_cameras=3, layout="half", sigma=20.0, n_frames=60, seed=2)
    problem = scene.problem()
    raw, _ = _solve(problem, n_steps=1, fallback="none", max_violation=np.inf)
    far = _worst_relative_error(problem, raw.joints, scene.bone_lengths) > 0.05
    assert far.any()
    res, _ = _solve(problem, n_steps=1)
    np.testing.assert_array_equal(res.extras["fallback"], far)
    assert np.all(_worst_relative_error(problem, res.joints, scene.bone_lengths)[res.frame_ok] <= 0.05)


@pytest.mark.parametrize("value", [0, -0.1, np.nan, "5%", True, None])
def test_max_violation_is_validated(clean_scene, value):
    with pytest.raises(st_opt.StOptError, match="max_violation"):
        st_opt.solve(clean_scene.problem(), "st", max_violation=value)


def test_n_steps_has_an_upper_bound(clean_scene):
    from st_opt.solvers.closed_form import StructuralTriangulation
    bound = StructuralTriangulation.MAX_STEPS
    with pytest.raises(st_opt.StOptError, match=f"n_steps: expected an integer from 1 to {bound}, got 1000000"):
        st_opt.solve(clean_scene.problem(), "st", n_steps=10**6)
    res = st_opt.solve(clean_scene.problem().subset(slice(0, 2)), "st", n_steps=bound)
    assert res.success
