"""Skeleton: tree validation, bone order, presets."""

from __future__ import annotations

import numpy as np
import pytest

import st_opt
from st_opt import ProblemError, Skeleton, StOptError


def test_h36m_preset_layout():
    s = st_opt.skeletons.get("h36m")
    assert s.n_joints == 17 and s.root == 6 and s.names[6] == "Hip"
    # learnable-triangulation connectivity, as (child, parent) pairs
    edges = {(0, 1), (1, 2), (2, 6), (5, 4), (4, 3), (3, 6), (7, 6), (8, 7), (16, 8), (9, 16), (12, 8),
             (11, 12), (10, 11), (13, 8), (14, 13), (15, 14)}
    assert {(int(c), int(p)) for c, p in zip(s.bones, s.bone_parents)} == edges
    assert s.bones.tolist() == [j for j in range(17) if j != 6]          # increasing, root excluded
    assert len(s.symmetric_pairs) == 6


def test_root_first_is_a_swap_of_0_and_6():
    a, b = st_opt.skeletons.get("h36m"), st_opt.skeletons.get("h36m-root-first")
    assert b.root == 0 and b.names[0] == a.names[6] and b.names[6] == a.names[0]
    rng = np.random.default_rng(0)
    X = rng.normal(size=(5, 17, 3))
    perm = list(range(17))
    perm[0], perm[6] = 6, 0
    assert np.allclose(np.sort(a.bone_lengths(X), axis=1), np.sort(b.bone_lengths(X[:, perm]), axis=1))


def test_totalcapture_preset():
    s = st_opt.skeletons.get("totalcapture")
    assert s.n_joints == 16 and s.root == 0
    assert s.names[s.parents[s.names.index("Head")]] == "Thorax"
    assert {s.names[a] for a, _ in s.symmetric_pairs} == {"LHip", "LKnee", "LAnkle", "LShoulder", "LElbow", "LWrist"}


def test_unknown_preset_lists_available():
    with pytest.raises(StOptError, match="h36m"):
        st_opt.skeletons.get("nope")


def test_bone_lengths_and_names():
    s = Skeleton([1, -1, 1, 2], names=["a", "root", "c", "d"])
    X = np.array([[0, 0, 0], [1, 0, 0], [1, 2, 0], [1, 2, 3.0]])
    assert s.bone_names == ("a", "c", "d")
    assert np.allclose(s.bone_lengths(X), [1, 2, 3])
    assert np.allclose(s.joints_from_bones(X[1], s.bone_vectors(X)), X)
    assert np.allclose(s.incidence() @ X, s.bone_vectors(X))
    assert np.allclose(X[1] + s.paths() @ s.bone_vectors(X), X)


@pytest.mark.parametrize("parents,fragment", [
    ([0, -1, 1], "its own parent"),
    ([-1, -1, 0], "exactly one root"),
    ([1, 2, 0], "exactly one root"),
    ([-1, 2, 1], "not connected to the root"),
    ([-1, 0, 7], r"\[-1, 2\]"),
    ([-1, 0.5, 0], "integer"),
    ([[-1, 0]], "1-D"),
    (["a", "b"], "numeric"),
])
def test_not_a_tree(parents, fragment):
    with pytest.raises(ProblemError, match=fragment) as err:
        Skeleton(parents)
    assert "parents" in str(err.value)


def test_bad_names_and_pairs():
    with pytest.raises(ProblemError, match="names"):
        Skeleton([-1, 0, 0], names=["a", "b"])
    with pytest.raises(ProblemError, match="unique"):
        Skeleton([-1, 0, 0], names=["a", "b", "b"])
    with pytest.raises(ProblemError, match="root"):
        Skeleton([-1, 0, 0], names=["a", "b", "c"], symmetric_pairs=[("a", "b")])
    with pytest.raises(ProblemError, match="unknown joint"):
        Skeleton([-1, 0, 0], names=["a", "b", "c"], symmetric_pairs=[("b", "x")])


def test_equality_and_hash():
    assert st_opt.skeletons.get("h36m") == st_opt.skeletons.get("h36m")
    assert hash(st_opt.skeletons.get("h36m")) == hash(st_opt.skeletons.get("h36m"))
    assert st_opt.skeletons.get("h36m") != st_opt.skeletons.get("h36m-root-first")
