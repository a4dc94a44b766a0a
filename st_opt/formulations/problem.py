"""The problem: data, objective and constraints, validated once on construction."""

from __future__ import annotations

from functools import cached_property
from typing import Iterable

import numpy as np

from .._validation import as_float_array, check_finite, check_shape, with_frames
from ..exceptions import ProblemError
from ..skeleton import Skeleton
from .constraints import BoneLengths, Constraint, JointAngle
from .objectives import Algebraic, AlgebraicObjective, resolve_objective
from .terms import ObjectiveTerm, Term

__all__ = ["Problem"]

_NO_IMAGES = np.zeros((0, 2))                   # plain_observations without image sizes


class Problem:
    """A multi-view pose estimation problem.

    The objective is the algebraic re-projection error of Eq. (4) by default (see
    :class:`~st_opt.formulations.objectives.Algebraic`), or any objective term; the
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
        Further constraints (:mod:`st_opt.constraints`, including your own
        :class:`~st_opt.constraints.Expression`). Soft terms given here
        (:class:`~st_opt.constraints.BoneLengthPrior`, any objective term) add to the objective.
    image_size : array_like, shape (2,) or (C, 2), optional
        Width and height of each camera's image, in pixels. Keypoints outside
        ``[0, width] x [0, height]`` are then missing observations.
    objective : str, objective term or list of terms, default "algebraic"
        ``"algebraic"`` (Eq. 4), ``"reprojection"`` (Eq. 1), a term of
        :mod:`st_opt.objectives` (``Algebraic()``, ``Reprojection(loss=..., f_scale=...)``,
        ``Expression(fn)``, your own subclass), or a list of them, summed. Solvers
        declare which objectives they solve; ``st``, ``newton``, ``sdp`` and
        ``lagrangian`` take the algebraic one only.

    Notes
    -----
    The problem keeps its own copies of writeable ``projections``, ``keypoints``, ``confidences`` and
    ``bone_lengths``: writing into your arrays afterwards (reusing a buffer for the next frame) changes
    neither the problem nor the diagnostics of a result computed later, on first access.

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
                 bone_lengths=None, constraints: Iterable[Constraint] = (), image_size=None, objective="algebraic"):
        if not isinstance(skeleton, Skeleton):
            raise ProblemError(f"skeleton: expected a st_opt.Skeleton, got {type(skeleton).__name__}")
        self.skeleton = skeleton
        J = skeleton.n_joints

        P = as_float_array(projections, "projections", owned=True)
        P_batched = check_shape(P, "projections", [(None, 3, 4), (None, None, 3, 4)],
                                "(C, 3, 4) or (F, C, 3, 4)") == 1
        C = P.shape[-3]
        x = as_float_array(keypoints, "keypoints", owned=True)
        x_batched = check_shape(x, "keypoints", [(C, J, 2), (None, C, J, 2)],
                                f"(C, J, 2) or (F, C, J, 2) with C={C} cameras (from projections) and J={J} joints") == 1
        if confidences is None:
            w = np.ones(x.shape[:-1])
            w_batched = x_batched
        else:
            w = as_float_array(confidences, "confidences", owned=True)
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
        from .. import _kernels                 # one compiled pass: finite keypoints, finite non-negative weights
        if image_size is None and _kernels.plain_observations(x.ravel(), w.ravel(), _NO_IMAGES, C, J):
            missing = None
        else:                                   # what is missing, or the first bad entry named
            check_finite(w, "confidences")
            if np.isfinite(x).all():
                missing = None
            else:
                missing = np.isnan(x).any(axis=-1)
                check_finite(np.where(missing[..., None], 0.0, x), "keypoints")
            if not (w >= 0).all():
                idx = tuple(int(i) for i in np.argwhere(w < 0)[0])
                raise ProblemError(f"confidences: expected non-negative weights, got {w[idx]} at index {idx}")

        self.projections = P if P_batched else with_frames(P, F)
        self.keypoints = x if x_batched else with_frames(x, F)
        self.confidences = w if w_batched else with_frames(w, F)
        self.image_size = None
        if image_size is not None:
            size = as_float_array(image_size, "image_size")
            check_shape(size, "image_size", [(2,), (C, 2)], f"(2,) or (C, 2) with C={C} (width, height in pixels)")
            check_finite(size, "image_size")
            if np.any(size <= 0):
                raise ProblemError(f"image_size: expected positive widths and heights in pixels, got {size.tolist()}")
            self.image_size = np.broadcast_to(size, (C, 2)).copy()
            with np.errstate(invalid="ignore"):
                outside = ((x < 0) | (x > self.image_size[:, None, :])).any(axis=-1)
            missing = outside if missing is None else missing | outside
        if missing is not None and missing.any():       # NaN or out-of-image keypoints: missing observations (weight 0)
            missing = np.broadcast_to(missing, self.keypoints.shape[:-1])
            self.keypoints = np.where(missing[..., None], 0.0, self.keypoints)
            self.confidences = np.where(missing, 0.0, self.confidences)
        for arr in (self.projections, self.keypoints, self.confidences):
            arr.setflags(write=False)

        self.bone_length_constraint = None
        if isinstance(constraints, Term):
            constraints = [constraints]
        try:
            given = list(constraints)
        except TypeError:
            raise ProblemError(f"constraints: expected a list of st_opt constraints, got "
                               f"{type(constraints).__name__}") from None
        for c in given:
            if not isinstance(c, (Constraint, ObjectiveTerm)):
                raise ProblemError(f"constraints: expected st_opt constraint objects, got {type(c).__name__}")
        fixed = [c for c in given if isinstance(c, BoneLengths)]
        if bone_lengths is not None:
            fixed.insert(0, BoneLengths(bone_lengths))
        if len(fixed) > 1:
            raise ProblemError("constraints: BoneLengths given twice (through bone_lengths= and constraints=)")
        bound = []
        if fixed:
            self.bone_length_constraint = self._bind(fixed[0])
            bound.append(self.bone_length_constraint)
        for c in given:
            if isinstance(c, Constraint) and not isinstance(c, BoneLengths):
                bound.append(self._bind(c))
        _check_combination(bound)
        self.constraints = tuple(bound)
        terms = resolve_objective(objective)
        soft = [c for c in given if isinstance(c, ObjectiveTerm)]
        self.objective = self._bind(terms[0])
        self.soft_terms = tuple(self._bind(t) for t in terms[1:] + soft)
        coupled = [t for t in self.terms if t.shared_size()]
        if len(coupled) > 1:
            raise ProblemError(f"constraints: {coupled[0]!r} and {coupled[1]!r} both introduce variables shared by "
                               f"every frame; expected at most one such term")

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

    def _bind(self, term):
        """A term bound to this problem: terms already bound to these frames (subsets) are kept."""
        if isinstance(term, Algebraic):
            return Algebraic().bind(self)
        if term.bound and term.n_frames == self.n_frames and term.skeleton == self.skeleton:
            return term._refreshed(self)
        return term.bind(self)

    # -- the objective and its derived forms ----------------------------------------
    @property
    def objective_terms(self) -> tuple:
        """The terms of the objective: the main one, then the soft ones (priors)."""
        return (self.objective,) + self.soft_terms

    @property
    def terms(self) -> tuple:
        """Every term of the problem: objective terms, then constraints."""
        return self.objective_terms + self.constraints

    @cached_property
    def algebraic(self) -> AlgebraicObjective:
        """The numeric structure of Eq. (4) (normal blocks; whatever the objective): the closed forms
        and every warm start are built from it."""
        return AlgebraicObjective(self.projections, self.keypoints, self.confidences)

    @cached_property
    def reduced(self):
        """The reduced quadratic in bone vectors (Eq. 7-8); see :mod:`st_opt.formulations.reduced`."""
        from .reduced import ReducedQuadratic
        return ReducedQuadratic(self.skeleton, self.algebraic, self.determined_joints())

    def pixel_scale(self) -> np.ndarray:
        """Per frame, the value of Eq. (4) for a 1-pixel error in one average observation, shape (F,).

        Eq. (4) weighs a pixel error by the weight and the squared projective depth
        :math:`p_k^T \\tilde X_i`; this is the mean of :math:`w_{ik} (p_k^T \\tilde X_i)^2` over the
        observations, at the per-joint least-squares points (or the camera-centroid depth when
        a joint has none).
        """
        from .objectives import _homogeneous_projections
        X = np.nan_to_num(self.algebraic.per_joint_minimisers_or_zero())
        depth = _homogeneous_projections(self.projections, X)[..., 2]
        w = self.confidences
        n = np.maximum((w > 0).sum(axis=(1, 2)), 1)
        return np.einsum("fcj,fcj->f", w, depth * depth) / n

    def view_counts(self) -> np.ndarray:
        """Number of views that observe each joint (confidence > 0), shape (F, J)."""
        return self._observation[0]

    @cached_property
    def _observation(self):
        """(view counts, conditioning), both (F, J) and read-only, from one compiled pass over the frames."""
        from .. import _kernels
        fm = _kernels.frame_major
        counts, conditioning = _kernels.joint_observation(fm(self.projections), fm(self.keypoints),
                                                          fm(self.confidences))
        counts.setflags(write=False)
        conditioning.setflags(write=False)
        return counts, conditioning

    #: Below this ``joint_conditioning()`` (about an eigenvalue ratio of 1e-4: rays within ~0.6 deg
    #: of parallel), a joint that two or more views see is still not determined by the data.
    ILL_CONDITIONED = 3e-4

    def joint_conditioning(self) -> np.ndarray:
        """Per frame and joint, :math:`\\det H_i / (\\mathrm{tr} H_i / 3)^3` in [0, 1], shape (F, J).

        1 for views all around a joint, about 3.4 times the smallest-to-largest eigenvalue
        ratio of :math:`H_i` when it is small: near 0 when the views' rays are nearly
        parallel (for example a joint on the line between two opposite cameras). 0 for joints
        fewer than two views see.
        """
        return self._observation[1]

    def determined_joints(self) -> np.ndarray:
        """Joints that at least two views observe, shape (F, J) bool (Property 1)."""
        return self._determined

    @cached_property
    def observed(self) -> np.ndarray:
        """Observations with a positive confidence, shape (F, C, J) bool."""
        out = self.confidences > 0
        out.setflags(write=False)
        return out

    @cached_property
    def camera_orientation(self) -> np.ndarray:
        """Per frame and camera, the sign of the determinant of the left 3x3 block of the projection matrix,
        (F, C): the sign that makes :math:`(P \tilde X)_3` the depth in front of the camera."""
        P = self.projections
        if P.strides[0] == 0:                               # shared cameras: one determinant each
            return np.broadcast_to(np.sign(np.linalg.det(P[0, :, :, :3])), P.shape[:2])
        return np.sign(np.linalg.det(P[..., :3]))

    @cached_property
    def length_scale(self) -> np.ndarray:
        """Per frame, the median given bone length (F,), calibration units; None without fixed lengths."""
        if self.bone_lengths is None:
            return None
        from .. import _kernels        # compiled: a sort of each frame's few lengths
        L = self.bone_lengths
        median = _kernels.median_rows(_kernels.frame_major(L))     # one row when every frame shares the lengths
        return median if median.shape[0] == L.shape[0] else np.repeat(median, L.shape[0])

    @cached_property
    def all_determined(self) -> bool:
        """Whether every joint of every frame is seen by at least two views."""
        return bool(self.determined_joints().all())

    @cached_property
    def _determined(self) -> np.ndarray:
        out = self.view_counts() >= 2
        out.setflags(write=False)
        return out

    # -- frame selection -------------------------------------------------------------
    def subset(self, frames) -> "Problem":
        """A batched problem holding only ``frames``: a slice (views, no copy), indices or a mask."""
        if isinstance(frames, slice):
            idx = frames
            rows = np.arange(self.n_frames)[frames]
        else:
            idx = np.atleast_1d(np.arange(self.n_frames)[frames])
            rows = idx
        sub = Problem(self.skeleton, self.projections[idx], self.keypoints[idx], self.confidences[idx],
                      None if self.bone_lengths is None else self.bone_lengths[idx],
                      constraints=self._other_terms(idx), image_size=self.image_size,
                      objective=self.objective.subset(idx))
        sub.batched = True
        return sub

    def _other_terms(self, idx):
        """Every term but the objective and the fixed lengths, restricted to frames ``idx``."""
        return [t.subset(idx) for t in self.constraints + self.soft_terms if t is not self.bone_length_constraint]

    def drop_observations(self, mask) -> "Problem":
        """The same problem with the observations ``mask`` (F, C, J) bool missing (weight 0)."""
        mask = np.broadcast_to(np.asarray(mask, dtype=bool), self.confidences.shape)
        out = Problem(self.skeleton, self.projections, self.keypoints, np.where(mask, 0.0, self.confidences),
                      self.bone_lengths, constraints=self._other_terms(slice(None)), image_size=self.image_size,
                      objective=self.objective)
        out.batched = self.batched
        return out

    def frame(self, index: int) -> "Problem":
        """The single-frame (unbatched) problem of frame ``index``."""
        i = int(index)
        return Problem(self.skeleton, self.projections[i], self.keypoints[i], self.confidences[i],
                       None if self.bone_lengths is None else self.bone_lengths[i],
                       constraints=self._other_terms(np.array([i])), image_size=self.image_size,
                       objective=self.objective.subset(np.array([i])))

    def __repr__(self) -> str:
        cons = ", ".join(repr(c) for c in self.constraints) or "none"
        objective = " + ".join(repr(t) for t in self.objective_terms)
        return (f"Problem({self.n_frames} frame(s), {self.n_cameras} cameras, {self.n_joints} joints, "
                f"objective: {objective}, constraints: {cons})")


#: Built-in constraints that make no sense twice in one problem (a repeat would only duplicate rows).
_ONCE = ("Symmetry", "SharedLengths")


def _check_combination(constraints) -> None:
    """Refuse duplicated or contradictory built-in constraints (``Expression`` may repeat freely)."""
    angles, seen = {}, set()
    for c in constraints:
        if isinstance(c, JointAngle):
            key = tuple(c.ids)
            other = angles.get(key)
            if other is not None:
                lo, hi = max(c.min_deg, other.min_deg), min(c.max_deg, other.max_deg)
                if lo > hi:
                    raise ProblemError(f"constraints: contradictory JointAngle limits at {c.name}: "
                                       f"{other.min_deg:g}..{other.max_deg:g} and {c.min_deg:g}..{c.max_deg:g} deg")
            angles[key] = c
        elif type(c).__name__ in _ONCE:
            if type(c).__name__ in seen:
                raise ProblemError(f"constraints: {type(c).__name__} given twice; expected it once")
            seen.add(type(c).__name__)
