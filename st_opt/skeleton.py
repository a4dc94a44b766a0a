"""The kinematic tree of a subject: joints, bones, names and mirrored pairs."""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from ._validation import as_float_array, describe
from .exceptions import ProblemError

__all__ = ["Skeleton"]


class Skeleton:
    """A skeleton: a tree of joints.

    Parameters
    ----------
    parents : sequence of int, shape (J,)
        ``parents[i]`` is the parent joint of joint ``i``; exactly one entry is
        ``-1``, the root, which may sit at any index.
    names : sequence of str, shape (J,), optional
        Joint names. Defaults to ``"j0", "j1", ...``.
    symmetric_pairs : sequence of (joint, joint), optional
        Mirrored (left, right) bones, each bone named by its distal joint
        (a name or an index).
    name : str, optional
        A label for the skeleton (used in reprs and caches).

    Notes
    -----
    Bones are indexed by their distal (child) joint, in increasing joint order,
    root excluded: bone ``k`` joins ``bones[k]`` to ``parents[bones[k]]``.

    Raises
    ------
    ProblemError
        If the parents do not form a single tree (no root or several, an index
        out of range, a self-parent, a cycle), or if names or pairs are invalid.
    """

    def __init__(self, parents, names: Sequence[str] | None = None,
                 symmetric_pairs: Iterable[tuple] | None = None, name: str | None = None):
        parents = _as_parents(parents)
        n = parents.size
        self._parents = parents
        self._parents.setflags(write=False)
        self.parent_tuple = tuple(parents.tolist())         # hashable: the key of caches of compiled plans
        self.name = name
        roots = np.flatnonzero(parents == -1)
        if roots.size != 1:
            raise ProblemError(
                f"parents: expected exactly one root (an entry equal to -1), got {roots.size}"
                + (f" at joints {roots.tolist()}" if roots.size else f" in {parents.tolist()}"))
        self.root = int(roots[0])
        bad = np.flatnonzero((parents < -1) | (parents >= n))
        if bad.size:
            raise ProblemError(f"parents: expected indices in [-1, {n - 1}], got {int(parents[bad[0]])} at joint {int(bad[0])}")
        selfp = np.flatnonzero(parents == np.arange(n))
        if selfp.size:
            raise ProblemError(f"parents: joint {int(selfp[0])} is its own parent; expected a tree")
        self.order = _topological_order(parents, self.root)

        if names is None:
            names = [f"j{i}" for i in range(n)]
        names = [str(x) for x in names]
        if len(names) != n:
            raise ProblemError(f"names: expected {n} joint names (one per parent entry), got {len(names)}")
        if len(set(names)) != n:
            dup = sorted({x for x in names if names.count(x) > 1})
            raise ProblemError(f"names: expected unique joint names, got duplicates {dup}")
        self.names = tuple(names)
        self._index = {x: i for i, x in enumerate(self.names)}

        self.bones = np.array([i for i in range(n) if i != self.root], dtype=np.intp)
        self.bones.setflags(write=False)
        self.bone_parents = parents[self.bones]
        self.bone_parents.setflags(write=False)
        self._bone_of_joint = np.full(n, -1, dtype=np.intp)
        self._bone_of_joint[self.bones] = np.arange(self.bones.size)

        pairs = []
        seen = set()
        for pair in symmetric_pairs or ():
            if len(pair) != 2:
                raise ProblemError(f"symmetric_pairs: expected pairs of joints, got {describe(pair)}")
            a, b = (self.joint_index(p, "symmetric_pairs") for p in pair)
            for j in (a, b):
                if j == self.root:
                    raise ProblemError(f"symmetric_pairs: the root {self.names[j]!r} has no bone and cannot be mirrored")
                if j in seen:
                    raise ProblemError(f"symmetric_pairs: the bone of {self.names[j]!r} appears in two pairs")
                seen.add(j)
            if a == b:
                raise ProblemError(f"symmetric_pairs: a bone cannot mirror itself ({self.names[a]!r})")
            pairs.append((a, b))
        self.symmetric_pairs = tuple(pairs)

    # -- structure -----------------------------------------------------------------
    @property
    def parents(self) -> np.ndarray:
        """Parent index of every joint, ``-1`` for the root (read-only array)."""
        return self._parents

    @property
    def n_joints(self) -> int:
        return int(self._parents.size)

    @property
    def n_bones(self) -> int:
        return int(self._parents.size) - 1

    @property
    def bone_names(self) -> tuple[str, ...]:
        """Bone names: the name of each bone's distal joint, in bone order."""
        return tuple(self.names[j] for j in self.bones)

    def joint_index(self, joint, argument: str = "joint") -> int:
        """Index of a joint given by name or index."""
        if isinstance(joint, (str, np.str_)):
            try:
                return self._index[str(joint)]
            except KeyError:
                raise ProblemError(f"{argument}: unknown joint {str(joint)!r}; expected one of {list(self.names)}") from None
        if isinstance(joint, (int, np.integer)) and not isinstance(joint, bool) and 0 <= int(joint) < self.n_joints:
            return int(joint)
        raise ProblemError(f"{argument}: expected a joint name or an index in [0, {self.n_joints - 1}], got {describe(joint)}")

    def bone_index(self, joint, argument: str = "bone") -> int:
        """Position in bone order of the bone whose distal joint is ``joint``."""
        j = self.joint_index(joint, argument)
        if j == self.root:
            raise ProblemError(f"{argument}: the root {self.names[j]!r} ends no bone")
        return int(self._bone_of_joint[j])

    def bone_pairs(self) -> np.ndarray:
        """The mirrored pairs as bone positions, shape (P, 2)."""
        if not self.symmetric_pairs:
            return np.zeros((0, 2), dtype=np.intp)
        return self._bone_of_joint[np.asarray(self.symmetric_pairs, dtype=np.intp)]

    def incidence(self) -> np.ndarray:
        """Bone-joint incidence S, shape (J-1, J): ``b = S @ X`` gives bone vectors."""
        S = np.zeros((self.n_bones, self.n_joints))
        k = np.arange(self.n_bones)
        S[k, self.bones] = 1.0
        S[k, self.bone_parents] = -1.0
        return S

    def paths(self) -> np.ndarray:
        """Root-path matrix R, shape (J, J-1): ``X = X_root + R @ b``."""
        R = np.zeros((self.n_joints, self.n_bones))
        for j in self.order[1:]:
            p = self._parents[j]
            R[j] = R[p]
            R[j, self._bone_of_joint[j]] = 1.0
        return R

    # -- geometry ------------------------------------------------------------------
    def bone_vectors(self, joints) -> np.ndarray:
        """Bone vectors ``x_j - x_parent(j)``.

        Parameters
        ----------
        joints : array_like, shape (..., J, 3)

        Returns
        -------
        ndarray, shape (..., J-1, 3), in the units of ``joints``.
        """
        X = self._check_joints(joints)
        return X[..., self.bones, :] - X[..., self.bone_parents, :]

    def bone_lengths(self, joints) -> np.ndarray:
        """Bone lengths ``|x_j - x_parent(j)|``, shape (..., J-1), in the units of ``joints``."""
        return np.linalg.norm(self.bone_vectors(joints), axis=-1)

    def joints_from_bones(self, root, bone_vectors) -> np.ndarray:
        """Forward kinematics: joint positions from the root position and bone vectors.

        Parameters
        ----------
        root : array_like, shape (..., 3)
        bone_vectors : array_like, shape (..., J-1, 3)

        Returns
        -------
        ndarray, shape (..., J, 3)
        """
        root = np.asarray(root, dtype=float)
        b = np.asarray(bone_vectors, dtype=float)
        X = np.empty(b.shape[:-2] + (self.n_joints, 3))
        X[..., self.root, :] = root
        for j in self.order[1:]:
            X[..., j, :] = X[..., self._parents[j], :] + b[..., self._bone_of_joint[j], :]
        return X

    def _check_joints(self, joints) -> np.ndarray:
        X = as_float_array(joints, "joints")
        if X.ndim < 2 or X.shape[-2:] != (self.n_joints, 3):
            raise ProblemError(f"joints: expected shape (..., {self.n_joints}, 3), got {X.shape}")
        return X

    # -- derived skeletons -----------------------------------------------------------
    def permuted(self, order, name: str | None = None) -> "Skeleton":
        """The same tree with joints renumbered: new joint ``i`` is old joint ``order[i]``."""
        order = np.asarray(order, dtype=np.intp)
        if sorted(order.tolist()) != list(range(self.n_joints)):
            raise ProblemError(f"order: expected a permutation of 0..{self.n_joints - 1}, got {order.tolist()}")
        new_of_old = np.empty_like(order)
        new_of_old[order] = np.arange(order.size)
        parents = [-1 if self._parents[o] < 0 else int(new_of_old[self._parents[o]]) for o in order]
        names = [self.names[o] for o in order]
        pairs = [(self.names[a], self.names[b]) for a, b in self.symmetric_pairs]
        return Skeleton(parents, names, pairs, name=name)

    # -- identity (used as a cache key by compiled solvers) ---------------------------
    def _key(self):
        return (self.parent_tuple, self.names, self.symmetric_pairs)

    def __eq__(self, other) -> bool:
        return isinstance(other, Skeleton) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        label = f"{self.name!r}, " if self.name else ""
        return f"Skeleton({label}{self.n_joints} joints, root {self.names[self.root]!r})"


def _as_parents(parents) -> np.ndarray:
    arr = as_float_array(parents, "parents")
    if arr.ndim != 1 or arr.size < 2:
        raise ProblemError(f"parents: expected a 1-D sequence of at least 2 joint indices, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
        raise ProblemError(f"parents: expected integer indices, got {arr.tolist()}")
    return arr.astype(np.intp)


def _topological_order(parents: np.ndarray, root: int) -> np.ndarray:
    """Joints ordered root first, every parent before its children; refuses cycles."""
    n = parents.size
    children = [[] for _ in range(n)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    order = [root]
    for j in order:
        order.extend(children[j])
    if len(order) != n:
        unreached = sorted(set(range(n)) - set(order))
        raise ProblemError(f"parents: joints {unreached} are not connected to the root {root} (a cycle); expected a tree")
    return np.asarray(order, dtype=np.intp)
