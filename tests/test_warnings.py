"""Warnings point at the user's call and count every frame of the call, however it was split."""

import warnings

import numpy as np

import st_opt


def _two_view_problem(n_frames):
    """Two opposite cameras (SCA diverges in some frames) with a wrist that one view misses in frame 0."""
    scene = st_opt.synthetic.scene(2, "round", 8.0, n_frames, seed=3)
    w = np.ones(scene.keypoints.shape[:-1])
    w[0, 1, scene.skeleton.joint_index("RWrist")] = 0.0
    return st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, w, scene.bone_lengths)


def test_a_solver_warning_points_at_the_callers_line():
    problem = _two_view_problem(8)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        st_opt.solve(problem, "st", fallback="none")
    assert record, "expected warnings about the under-observed wrist"
    for w in record:
        assert w.filename == __file__, (w.filename, str(w.message))


def test_warnings_of_blocks_are_merged_with_true_totals():
    """600 frames on 2 threads run as several blocks; each notice is one warning counting every frame."""
    problem = _two_view_problem(600)
    with warnings.catch_warnings(record=True) as split:
        warnings.simplefilter("always")
        res = st_opt.solve(problem, "st", threads=2, fallback="none")
    with warnings.catch_warnings(record=True) as whole:
        warnings.simplefilter("always")
        st_opt.solve(problem, "st", threads=1, fallback="none")
    texts = sorted(str(w.message) for w in split)
    assert texts == sorted(str(w.message) for w in whole)
    assert len(texts) == len(set(texts))
    flagged = int(np.count_nonzero(np.isin(np.asarray([str(s) for s in res.status]), ["numerical_error",
                                                                                     "inaccurate"])))
    assert flagged > 100                  # opposite cameras: SCA fails in many of the 600 frames, in both blocks
    counts = [int(t.split(" in ")[1].split(" frame")[0]) for t in texts if t.startswith("st: ")]
    assert sum(counts) == flagged         # diverged + singular + lengths missed = every flagged frame, counted once
