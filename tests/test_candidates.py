"""Several candidates per view: constructed scenes whose right choice is known (bystanders, people in a
different order in every view, a limb attached to the wrong person, a joint seen once), the OpenPose
reader keeping every person, and st-opt triangulate --candidates."""

from __future__ import annotations

import json

import numpy as np
import pytest

import st_opt
from st_opt import io
from st_opt.candidates import choose_candidates
from st_opt.cameras import Cameras
from st_opt.cli import main
from st_opt.exceptions import DataError, ProblemError

SKEL = st_opt.skeletons.get("h36m")
NAMES = SKEL.names
C = 4
P = st_opt.synthetic.camera_ring(C, "round", 3000.0)          # mm, 900 px focal length


class Scene:
    """A subject and a bystander (0.8 times the subject's size, 0.8 m aside) seen by C cameras.

    ``slot[f, c]`` is the subject's place on the candidate axis of view c in frame f (drawn at
    random: detectors list people in any order); the bystander takes the other slot.
    """

    def __init__(self, frames=30, sigma=2.0, seed=1):
        rng = np.random.default_rng(seed)
        poses = st_opt.synthetic.sample_poses(2 * frames, rng)
        self.subject = poses[:frames]
        self.bystander = poses[frames:] * 0.8 + np.array([800.0, 0.0, 200.0])
        self.lengths = np.median(SKEL.bone_lengths(self.subject), axis=0)
        noise = lambda shape: rng.normal(0.0, sigma, shape)  # noqa: E731
        self.x_subject = st_opt.synthetic.project(P, self.subject) + noise((frames, C, SKEL.n_joints, 2))
        self.x_bystander = st_opt.synthetic.project(P, self.bystander) + noise((frames, C, SKEL.n_joints, 2))
        self.slot = rng.integers(0, 2, (frames, C))
        self.F = frames

    def candidates(self, subject_seen=None, bystander_seen=None):
        """Keypoints (F, C, 2, J, 2) and confidences (F, C, 2, J); ``*_seen`` (F, C, J) masks, default all."""
        shape = (self.F, C, SKEL.n_joints)
        subject_seen = np.ones(shape) if subject_seen is None else subject_seen
        bystander_seen = np.ones(shape) if bystander_seen is None else bystander_seen
        kp = np.zeros((self.F, C, 2, SKEL.n_joints, 2))
        w = np.zeros((self.F, C, 2, SKEL.n_joints))
        f, c = np.meshgrid(np.arange(self.F), np.arange(C), indexing="ij")
        kp[f, c, self.slot] = self.x_subject
        w[f, c, self.slot] = 0.9 * subject_seen
        kp[f, c, 1 - self.slot] = self.x_bystander
        w[f, c, 1 - self.slot] = 0.8 * bystander_seen
        return kp, w

    def truth(self, subject_seen=None):
        """The subject's slot wherever the subject is seen, (F, C, J); -1 where it is not."""
        right = np.broadcast_to(self.slot[:, :, None], (self.F, C, SKEL.n_joints))
        return right if subject_seen is None else np.where(subject_seen > 0, right, -1)


@pytest.fixture(scope="module")
def scene():
    return Scene()


def _seen_except(scene, cameras, joints):
    seen = np.ones((scene.F, C, SKEL.n_joints))
    seen[:, np.asarray(cameras)[:, None], np.asarray(joints)[None, :]] = 0
    return seen


@pytest.mark.parametrize("with_lengths", [True, False])
def test_bystander_in_three_views_and_people_in_any_order(scene, with_lengths):
    """Every observation of the subject is taken, in whatever slot each view lists it, and no bystander's;
    the chosen points are the subject's (2 px noise, 3 m away: within 25 mm)."""
    kp, w = scene.candidates(bystander_seen=_seen_except(scene, [3], range(SKEL.n_joints)))
    choice = choose_candidates(SKEL, P, kp, w, scene.lengths if with_lengths else None)
    np.testing.assert_array_equal(choice.chosen, scene.truth())
    assert np.abs(choice.points - scene.subject).max() < 25.0
    np.testing.assert_array_equal(choice.keypoints, scene.x_subject)
    assert (choice.confidences == 0.9).all() and choice.lengths_estimated is (not with_lengths)
    if not with_lengths:                         # the lengths estimated from the sequence are the subject's
        assert np.abs(choice.bone_lengths - scene.lengths).max() < 15.0


def test_a_smaller_bystander_in_every_view_loses_by_the_bones(scene):
    """Both people fully seen: the views cannot tell; the subject's lengths pick the subject in every frame."""
    kp, w = scene.candidates()
    choice = choose_candidates(SKEL, P, kp, w, scene.lengths)
    np.testing.assert_array_equal(choice.chosen, scene.truth())


def test_each_frame_takes_one_person_when_nothing_tells_them_apart(scene):
    """Without lengths and with both people fully seen, a frame may take either person, but all of one."""
    kp, w = scene.candidates()
    chosen = choose_candidates(SKEL, P, kp, w).chosen
    subject = (chosen == scene.truth()).all(axis=(1, 2))
    bystander = (chosen == 1 - scene.truth()).all(axis=(1, 2))
    assert (subject | bystander).all()


def test_a_limb_attached_to_the_other_person_is_taken_from_there(scene):
    """In view 0 the detector gave the subject's right arm to the bystander's detection and vice versa:
    per joint, the arm is taken from the other slot there, the rest of the body from the subject's."""
    kp, w = scene.candidates()
    arm = [NAMES.index("RElbow"), NAMES.index("RWrist")]
    f = np.arange(scene.F)
    s = scene.slot[:, 0]
    subject_arm = kp[f, 0, s][:, arm].copy()
    kp[f[:, None], 0, s[:, None], np.array(arm)[None]] = kp[f, 0, 1 - s][:, arm]
    kp[f[:, None], 0, 1 - s[:, None], np.array(arm)[None]] = subject_arm
    truth = scene.truth().copy()
    truth[:, 0, arm] = 1 - s[:, None]
    choice = choose_candidates(SKEL, P, kp, w, scene.lengths)
    np.testing.assert_array_equal(choice.chosen, truth)


def test_the_bones_keep_a_hidden_arm_off_the_bystander(scene):
    """The subject's left arm is hidden in views 0 and 1, where the bystander's is seen (three views in
    all): the views alone prefer the bystander's arm; the subject's lengths keep it on the subject (at most
    one wrong observation in the 30 frames, where the two arms overlap in a view)."""
    arm = [NAMES.index("LElbow"), NAMES.index("LWrist")]
    subject_seen = _seen_except(scene, [0, 1], arm)
    kp, w = scene.candidates(subject_seen, _seen_except(scene, [3], range(SKEL.n_joints)))
    chosen = choose_candidates(SKEL, P, kp, w, scene.lengths).chosen
    truth = scene.truth(subject_seen)
    wrong = chosen[:, :, arm] != truth[:, :, arm]
    assert wrong.sum() <= 1
    np.testing.assert_array_equal(np.delete(chosen, arm, axis=2), np.delete(truth, arm, axis=2))


def test_a_joint_seen_by_one_view_takes_the_subjects_candidate_there(scene):
    """The subject's left wrist is seen by view 0 only (the bystander's by views 0-2): the single candidate
    whose ray meets the bone's sphere around the subject's elbow is taken, nothing else; st then solves the
    frames with that wrist flagged one_view."""
    wrist = NAMES.index("LWrist")
    subject_seen = _seen_except(scene, [1, 2, 3], [wrist])
    kp, w = scene.candidates(subject_seen, _seen_except(scene, [3], range(SKEL.n_joints)))
    choice = choose_candidates(SKEL, P, kp, w, scene.lengths)
    np.testing.assert_array_equal(choice.chosen, scene.truth(subject_seen))
    assert (choice.n_views[:, wrist] == 1).all() and np.isnan(choice.points[:, wrist]).all()
    with pytest.warns(RuntimeWarning) as record:           # one-view joints: partial frames, newton fallback
        result = st_opt.solve(st_opt.Problem(SKEL, P, choice.keypoints, choice.confidences,
                                             bone_lengths=SKEL.bone_lengths(scene.subject)), "st")
    assert any("fewer than two views" in str(r.message) for r in record)
    assert (np.asarray(result.joint_status)[:, wrist] == "one_view").all()


def test_the_choice_does_not_depend_on_units_or_candidate_order(scene):
    """Invariances: the same scene in metres gives the same choice; swapping the two slots of every view
    swaps the chosen indices."""
    kp, w = scene.candidates(bystander_seen=_seen_except(scene, [3], range(SKEL.n_joints)))
    mm = choose_candidates(SKEL, P, kp, w, scene.lengths)
    metres = P.copy()
    metres[:, :, 3] /= 1000.0
    m = choose_candidates(SKEL, metres, kp, w, scene.lengths / 1000.0)
    np.testing.assert_array_equal(m.chosen, mm.chosen)
    np.testing.assert_allclose(m.points * 1000.0, mm.points, rtol=0, atol=1e-6)
    swapped = choose_candidates(SKEL, P, kp[:, :, ::-1], w[:, :, ::-1], scene.lengths)
    np.testing.assert_array_equal(swapped.chosen, np.where(mm.chosen >= 0, 1 - mm.chosen, -1))


def test_views_beyond_the_threshold_are_left_out(scene):
    """A view whose only candidate is 100 px off (beyond the 40 px threshold) is not used for that joint."""
    kp, w = scene.candidates(bystander_seen=np.zeros((scene.F, C, SKEL.n_joints)))
    head = NAMES.index("Head")
    f = np.arange(scene.F)
    kp[f, 2, scene.slot[:, 2], head] += [100.0, 0.0]
    chosen = choose_candidates(SKEL, P, kp, w, scene.lengths).chosen
    assert (chosen[:, 2, head] == -1).all()
    np.testing.assert_array_equal(np.delete(chosen[:, 2], head, axis=1),
                                  np.delete(scene.truth()[:, 2], head, axis=1))


@pytest.mark.parametrize("kwargs, message", [
    ({"keypoints": np.zeros((2, C, 1, 17))}, r"keypoints: expected shape \(F, 4, P, 17, 2\)"),
    ({"confidences": -np.ones((2, C, 1, 17))}, "confidences: expected weights >= 0"),
    ({"confidences": np.ones((2, C, 2, 17))}, r"confidences: expected shape \(2, 4, 1, 17\)"),
    ({"projections": P[:, :2]}, r"projections: expected shape \(C, 3, 4\)"),
    ({"bone_lengths": np.ones(5)}, r"bone_lengths: expected shape \(16,\)"),
    ({"bone_lengths": -np.ones(16)}, "positive lengths"),
    ({"threshold": 0.0}, "threshold: expected a positive number"),
    ({"switch_cost": -1.0}, "switch_cost: expected a number >= 0"),
    ({"max_hypotheses": 1}, "max_hypotheses: expected an integer >= 2"),
])
def test_bad_arguments_are_named(kwargs, message):
    args = dict(skeleton=SKEL, projections=P, keypoints=np.zeros((2, C, 1, 17, 2)), confidences=np.ones((2, C, 1, 17)))
    args.update(kwargs)
    with pytest.raises(ProblemError, match=message):
        choose_candidates(**args)


# -- files: OpenPose folders, load_recording, the CLI ------------------------------------------------
def _write_openpose(root, scene, kp, w):
    """One folder per camera, one JSON file per frame, the people in slot order (empty slots left out)."""
    for c in range(C):
        folder = root / f"cam{c + 1}_json"
        folder.mkdir(parents=True)
        for f in range(scene.F):
            people = []
            for p in range(kp.shape[2]):
                if w[f, c, p].any():
                    flat = np.concatenate([kp[f, c, p], w[f, c, p, :, None]], axis=1).ravel()
                    people.append({"person_id": [-1], "pose_keypoints_2d": flat.tolist()})
            (folder / f"trial_{f:012d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": people}))
    return root


@pytest.fixture(scope="module")
def files(tmp_path_factory, scene):
    """The bystander-in-three-views scene as OpenPose folders and a TOML calibration (no distortion)."""
    root = tmp_path_factory.mktemp("candidates")
    kp, w = scene.candidates(bystander_seen=_seen_except(scene, [3], range(SKEL.n_joints)))
    _write_openpose(root / "keypoints", scene, kp, w)
    cams = Cameras.from_projections(P, names=[f"cam{c + 1}" for c in range(C)], units="mm")
    io.write_toml(cams, root / "calibration.toml")
    return root


def test_openpose_reader_keeps_every_person(files, scene):
    kp = io.read_openpose(files / "keypoints", candidates=True)
    assert kp.has_candidates and kp.keypoints.shape == (scene.F, C, 2, SKEL.n_joints, 2)
    assert (kp.subject == -1).all() and kp.n_people.tolist() == [[2, 2, 2, 1]] * scene.F
    f = np.arange(scene.F)
    np.testing.assert_allclose(kp.keypoints[f, 0, scene.slot[:, 0]], scene.x_subject[:, 0], rtol=1e-12)
    assert (kp.confidences[:, 3, 1] == 0).all()                     # view 4 has one person: slot 2 is empty


def test_load_recording_chooses_and_reports_the_candidates(files, scene):
    rec = io.load_recording(files / "calibration.toml", files / "keypoints", SKEL, candidates=True)
    truth = scene.truth()
    truth = np.where(np.arange(C)[None, :, None] == 3, 0, truth)   # view 4 lists the subject alone, first
    np.testing.assert_array_equal(rec.choice.chosen, truth)
    assert rec.choice.lengths_estimated
    again = rec.choose_candidates(scene.lengths)
    np.testing.assert_array_equal(again.choice.chosen, truth)
    result = st_opt.solve(again.problem(scene.lengths), "st")
    assert result.status_counts() == {"solved": scene.F}
    with pytest.raises(DataError, match="holds one subject per view"):
        io.load_recording(files / "calibration.toml", files / "keypoints", SKEL).choose_candidates()


def test_npz_keypoints_hold_no_candidates(tmp_path, files, scene):
    kp = io.read_openpose(files / "keypoints", cameras=io.read_calibration(files / "calibration.toml"))
    path = io.write_keypoints_npz(kp, tmp_path / "kp.npz")
    with pytest.raises(DataError, match="holds one subject per view"):
        io.load_recording(files / "calibration.toml", path, SKEL, candidates=True)


def test_cli_candidates_option(files, scene, tmp_path, capsys):
    """--candidates: the npz output holds 'candidate' (F, C, J); other formats get <name>.candidates.npz."""
    truth = np.where(np.arange(C)[None, :, None] == 3, 0, scene.truth())
    args = ["triangulate", "--calibration", str(files / "calibration.toml"), "--keypoints", str(files / "keypoints"),
            "--skeleton", "h36m", "--candidates", "--method", "dlt"]
    assert main(args + ["--output", str(tmp_path / "r.npz")]) == 0
    out = capsys.readouterr().out
    assert "candidates: several people in a view in 30 of 30 frames" in out
    back = io.read_npz(tmp_path / "r.npz")
    np.testing.assert_array_equal(back.extras["candidate"], truth)
    assert back.extras["camera_names"].tolist() == ["cam1", "cam2", "cam3", "cam4"]        # the calibration's
    assert main(args + ["--output", str(tmp_path / "r.csv")]) == 0
    side = io.read_npz(tmp_path / "r.candidates.npz")
    np.testing.assert_array_equal(side.extras["candidate"], truth)
