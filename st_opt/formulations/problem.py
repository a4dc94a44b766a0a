"""The problem: data, objective and constraints, validated once on construction."""

from __future__ import annotations

from functools import cached_property
from typing import Iterable

import numpy as np

from .._validation import as_float_array, check_finite, check_shape
from ..exceptions import ProblemError
from ..skeleton import Skeleton
from .constraints import BoneLengths, Constraint
from .objectives import AlgebraicObjective

__all__ = ["Problem"]


class Problem:
    """A multi-view pose estimation problem.

    The objective is the algebraic re-projection error of Eq. (4) (see
    :class:`~st_opt.formulations.objectives.AlgebraicObjective`); the
    constraints are the bone-length equalities of Eq. (2) when ``bone_lengths``
    is given, plus any in ``constraints``.

    Parameters
    ----------
    skeleton : Skeleton
    projections : array_like, shape (C, 3, 4) or (F, C, 3, 4)
        Camera projection matrices, mapping world points (calibration units) to pixels.
    keypoints : array_like, shape (C, J, 2) or (F, C, J, 2)
        2D keypoints, in pixels.
    confidences : array_like, shape (C, J) or (F, C, J), optional
        Non-negative weights; None means uniform (all ones). A weight of 0 marks
        an observation as missing; so does a NaN keypoint.
    bone_lengths : array_like, shape (J-1,) or (F, J-1), optional
        Bone lengths in calibration units, bones ordered by distal joint.
    constraints : iterable of Constraint
        Further constraints.

    Notes
    -----
    Arrays without the frame axis are shared by all frames. The problem is
    *batched* when any argument has the frame axis; results then keep it.
    Internally every array has the frame axis (shared ones are broadcast views).

    A joint that fewer than two views observe is not determined by the data
    (Property 1 of the paper: A is singular). Such joints are kept: the
    constrained solvers place them through their bones and a weak prior (see
    :mod:`st_opt.formulations.reduced`), the linear baselines return NaN for
    them, and ``Result.joint_status`` flags them.
    """

    def __init__(self, skeleton: Skeleton, projections, keypoints, confidences=None,
                 bone_lengths=None, constraints: Iterable[Constraint] = ()):
        if not isinstance(skeleton, Skeleton):
            raise ProblemError(f"skeleton: expected a st_opt.Skeleton, got {type(skeleton).__name__}")
        self.skeleton = skeleton
        J = skeleton.n_joints

        P = as_float_array(projections, "projections")
        P_batched = check_shape(P, "projections", [(None, 3, 4), (None, None, 3, 4)],
                                "(C, 3, 4) or (F, C, 3, 4)") == 1
        C = P.shape[-3]
        x = as_float_array(keypoints, "keypoints")
        x_batched = check_shape(x, "keypoints", [(C, J, 2), (None, C, J, 2)],
                                f"(C, J, 2) or (F, C, J, 2) with C={C} cameras (from projections) and J={J} joints") == 1
        if confidences is None:
            w = np.ones(x.shape[:-1])
            w_batched = x_batched
        else:
            w = as_float_array(confidences, "confidences")
            w_batched = check_shape(w, "confidences", [(C, J), (None, C, J)],
                                    f"(C, J) or (F, C, J) with C={C}, J={J}") == 1

        sizes = {name: arr.shape[0] for name, arr, b in
                 (("projections", P, P_batched), ("keypoints", x, x_batched), ("confidences", w, w_batched)) if b}
        if len(set(sizes.values())) > 1:
            raise ProblemError(f"frames: expected the same number of frames F in every batched argument, got {sizes}")
        self.batched = bool(sizes)
        F = next(iter(sizes.values())) if sizes else 1
        if F < 1:
            raise ProblemError("frames: expected at least one frame, got F=0")
        if C < 2:
            raise ProblemError(f"projections: expected at least 2 cameras, got {C}")

        check_finite(P, "projections")
        check_finite(w, "confidences")
        missing = np.isnan(x).any(axis=-1)
        check_finite(np.where(missing[..., None], 0.0, x), "keypoints")
        if np.any(w < 0):
            idx = tuple(int(i) for i in np.argwhere(w < 0)[0])
            raise ProblemError(f"confidences: expected non-negative weights, got {w[idx]} at index {idx}")

        self.projections = P if P_batched else np.broadcast_to(P, (F,) + P.shape)
        self.keypoints = x if x_batched else np.broadcast_to(x, (F,) + x.shape)
        self.confidences = w if w_batched else np.broadcast_to(w, (F,) + w.shape)
        if missing.any():       # NaN keypoints: missing observations (weight 0, placeholder coordinates)
            missing = np.broadcast_to(missing, self.keypoints.shape[:-1])
            self.keypoints = np.where(missing[..., None], 0.0, self.keypoints)
            self.confidences = np.where(missing, 0.0, self.confidences)
        for arr in (self.projections, self.keypoints, self.confidences):
            arr.setflags(write=False)

        bound = []
        self.bone_length_constraint = None
        if bone_lengths is not None:
            self.bone_length_constraint = BoneLengths(bone_lengths).bind(skeleton, F)
            bound.append(self.bone_length_constraint)
        for c in constraints:
            if not isinstance(c, Constraint):
                raise ProblemError(f"constraints: expected st_opt constraint objects, got {type(c).__name__}")
            if isinstance(c, BoneLengths):
                if self.bone_length_constraint is not None:
                    raise ProblemError("constraints: BoneLengths given twice (through bone_lengths= and constraints=)")
                c = c.bind(skeleton, F)
                self.bone_length_constraint = c
            else:
                c = c.bind(skeleton, F)
            bound.append(c)
        self.constraints = tuple(bound)

    # -- sizes ---------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return int(self.keypoints.shape[0])

    @property
    def n_cameras(self) -> int:
        return int(self.keypoints.shape[1])

    @property
    def n_joints(self) -> int:
        return self.skeleton.n_joints

    @property
    def bone_lengths(self) -> np.ndarray | None:
        """Bone lengths, shape (F, J-1), or None when they are not fixed."""
        c = self.bone_length_constraint
        return None if c is None else c.lengths

    # -- the objective and its derived forms ----------------------------------------
    @cached_property
    def objective(self) -> AlgebraicObjective:
        """The algebraic objective of Eq. (4)."""
        return AlgebraicObjective(self.projections, self.keypoints, self.confidences)

    @cached_property
    def reduced(self):
        """The reduced quadratic in bone vectors (Eq. 7-8); see :mod:`st_opt.formulations.reduced`."""
        from .reduced import ReducedQuadratic
        return ReducedQuadratic(self.skeleton, self.objective, self.determined_joints())

    def view_counts(self) -> np.ndarray:
        """Number of views that observe each joint (confidence > 0), shape (F, J)."""
        return np.count_nonzero(self.confidences > 0, axis=1)

    def determined_joints(self) -> np.ndarray:
        """Joints that at least two views observe, shape (F, J) bool (Property 1)."""
        return self.view_counts() >= 2

    # -- frame selection -------------------------------------------------------------
    def subset(self, frames) -> "Problem":
        """A batched problem holding only ``frames``: a slice (views, no copy), indices or a mask."""
        if isinstance(frames, slice):
            idx = frames
            rows = np.arange(self.n_frames)[frames]
        else:
            idx = np.atleast_1d(np.arange(self.n_frames)[frames])
            rows = idx
        others = [c.subset(rows) for c in self.constraints if c is not self.bone_length_constraint]
        sub = Problem(self.skeleton, self.projections[idx], self.keypoints[idx], self.confidences[idx],
                      None if self.bone_lengths is None else self.bone_lengths[idx], constraints=others)
        sub.batched = True
        return sub

    def frame(self, index: int) -> "Problem":
        """The single-frame (unbatched) problem of frame ``index``."""
        i = int(index)
        others = [c for c in self.constraints if c is not self.bone_length_constraint]
        return Problem(self.skeleton, self.projections[i], self.keypoints[i], self.confidences[i],
                       None if self.bone_lengths is None else self.bone_lengths[i],
                       constraints=[c.subset(np.array([i])) for c in others])

    def __repr__(self) -> str:
        cons = ", ".join(type(c).__name__ for c in self.constraints) or "none"
        return (f"Problem({self.n_frames} frame(s), {self.n_cameras} cameras, {self.n_joints} joints, "
                f"constraints: {cons})")
