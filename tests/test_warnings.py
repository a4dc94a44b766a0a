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



def _copy_real_frames(tmp_path, n=3):
    """The first n frames of the bundled recording (raw OpenPose folders), copied."""
    import shutil
    from conftest import BALANCING, frame_files
    root = tmp_path / "balancing"
    for cam in sorted(BALANCING.iterdir()):
        (root / cam.name).mkdir(parents=True)
        for f in frame_files(cam, n)[:n]:
            shutil.copy(f, root / cam.name / f.name)
    return root


def _caller_only(record):
    assert record, "expected a warning"
    for w in record:
        assert w.filename == __file__, (w.filename, w.lineno, str(w.message))


def test_reader_warnings_point_at_the_callers_line(tmp_path):
    """Each of the OpenPose reader's warnings (a corrupt frame file, a frame with another keypoint count,
    several people and no calibration) names this file, whether the reader is called directly or
    through load_recording."""
    from conftest import QCA
    from st_opt import io
    root = _copy_real_frames(tmp_path)
    cams = io.read_qca(QCA)
    corrupt = sorted((root / "cam2_json").glob("*.json"))[1]
    corrupt.write_text(corrupt.read_text()[:100])
    other = sorted((root / "cam3_json").glob("*.json"))[2]
    other.write_text('{"people": [{"pose_keypoints_2d": [1.0, 2.0, 0.9, 3.0, 4.0, 0.8]}]}')
    with warnings.catch_warnings(record=True) as direct:
        warnings.simplefilter("always")
        io.read_openpose(root, cameras=cams)
    assert {str(corrupt), str(other)} <= {str(w.message).split(": ")[0] for w in direct}
    _caller_only(direct)
    with warnings.catch_warnings(record=True) as loaded:
        warnings.simplefilter("always")
        io.load_recording(cams, root, "body25b")
    assert len(loaded) == len(direct)
    _caller_only(loaded)
    with warnings.catch_warnings(record=True) as uncalibrated:
        warnings.simplefilter("always")
        io.read_openpose(root)
    assert any("no calibration" in str(w.message) for w in uncalibrated)
    _caller_only(uncalibrated)
