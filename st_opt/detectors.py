"""Skeletons of common 2D detectors, and how to build their keypoints from raw detections.

A detector (OpenPose BODY_25B, COCO-17, HALPE-26) outputs K keypoints per person;
a :class:`DetectorPreset` says which of them become the joints of its
:class:`~st_opt.skeleton.Skeleton` and how. None of these detectors has a pelvis
keypoint usable as the root, so every preset derives one, the mid-hip ``CHip``:
its 2D point is the midpoint of the two hip detections in each view, and its
confidence is the smaller of the two (so it is missing when either hip is).
Joint names follow Pose2Sim's.

>>> from st_opt import detectors
>>> preset = detectors.get("body25b")
>>> keypoints, confidences = preset.build(raw_xy, raw_confidence)   # (..., K, 2), (..., K) -> (..., J, 2), (..., J)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validation import as_float_array
from .exceptions import ProblemError
from .skeleton import Skeleton

__all__ = ["DetectorPreset", "get", "available", "PRESETS"]


@dataclass(frozen=True)
class DetectorPreset:
    """A detector's keypoint layout mapped onto a skeleton.

    Attributes
    ----------
    name : str
        Preset name (``"body25b"``, ...), also the skeleton preset's name.
    detector : str
        Human-readable detector name.
    n_keypoints : int
        K, the number of keypoints the detector outputs per person.
    joints : tuple of (name, parent name or None, source)
        In joint order. ``source`` is a raw keypoint index, or a pair of indices whose
        midpoint (confidence: the smaller one) gives the joint.
    symmetric_pairs : tuple of (left name, right name)
        Mirrored bones, each named by its distal joint.
    """

    name: str
    detector: str
    n_keypoints: int
    joints: tuple
    symmetric_pairs: tuple

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j[0] for j in self.joints)

    def skeleton(self) -> Skeleton:
        """The skeleton of this preset (root: the derived mid-hip)."""
        names = self.joint_names
        parents = [-1 if p is None else names.index(p) for _, p, _ in self.joints]
        return Skeleton(parents, names, self.symmetric_pairs, name=self.name)

    def sources(self) -> np.ndarray:
        """Raw keypoint indices of each joint, shape (J, 2) (twice the same index for a direct joint)."""
        return np.array([(s, s) if np.ndim(s) == 0 else tuple(s) for _, _, s in self.joints], dtype=np.intp)

    def build(self, keypoints, confidences):
        """Skeleton keypoints from raw detector keypoints.

        Parameters
        ----------
        keypoints : array_like, shape (..., K, 2)
            Raw detector keypoints, pixels.
        confidences : array_like, shape (..., K)
            Detector confidences; 0 marks a missing keypoint.

        Returns
        -------
        keypoints : ndarray, shape (..., J, 2), pixels
            A derived joint is the midpoint of its two sources.
        confidences : ndarray, shape (..., J)
            A derived joint gets the smaller of its two sources' confidences.
        """
        x = as_float_array(keypoints, "keypoints")
        w = as_float_array(confidences, "confidences")
        K = self.n_keypoints
        if x.ndim < 2 or x.shape[-2:] != (K, 2):
            raise ProblemError(f"keypoints: expected shape (..., {K}, 2) for {self.detector}, got {x.shape}")
        if w.shape != x.shape[:-1]:
            raise ProblemError(f"confidences: expected shape {x.shape[:-1]} (that of keypoints without the last "
                               f"axis), got {w.shape}")
        src = self.sources()
        xy = 0.5 * (x[..., src[:, 0], :] + x[..., src[:, 1], :])
        conf = np.minimum(w[..., src[:, 0]], w[..., src[:, 1]])
        return xy, conf


def _lower_body(hips, knees, ankles, big_toes=None, small_toes=None, heels=None):
    """Joints of the legs, right side first. Each argument: (left id, right id)."""
    out = []
    for side, k in (("R", 1), ("L", 0)):
        out += [(f"{side}Hip", "CHip", hips[k]), (f"{side}Knee", f"{side}Hip", knees[k]),
                (f"{side}Ankle", f"{side}Knee", ankles[k])]
        if big_toes is not None:
            out += [(f"{side}BigToe", f"{side}Ankle", big_toes[k]), (f"{side}SmallToe", f"{side}BigToe", small_toes[k]),
                    (f"{side}Heel", f"{side}Ankle", heels[k])]
    return out


def _arms(shoulders, elbows, wrists, parent="Neck"):
    out = []
    for side, k in (("R", 1), ("L", 0)):
        out += [(f"{side}Shoulder", parent, shoulders[k]), (f"{side}Elbow", f"{side}Shoulder", elbows[k]),
                (f"{side}Wrist", f"{side}Elbow", wrists[k])]
    return out


def _pairs(*stems):
    return tuple((f"L{s}", f"R{s}") for s in stems)


_FEET = ("Hip", "Knee", "Ankle", "BigToe", "SmallToe", "Heel")
_ARMS = ("Shoulder", "Elbow", "Wrist")

#: OpenPose BODY_25B: 0 nose, 1-4 eyes/ears, 5/6 shoulders, 7/8 elbows, 9/10 wrists, 11/12 hips,
#: 13/14 knees, 15/16 ankles, 17 neck, 18 head top, 19/20 left big/small toe, 21 left heel,
#: 22/23 right big/small toe, 24 right heel (left id first in each pair).
BODY25B = DetectorPreset(
    name="body25b", detector="OpenPose BODY_25B", n_keypoints=25,
    joints=tuple([("CHip", None, (11, 12))]
                 + _lower_body((11, 12), (13, 14), (15, 16), (19, 22), (20, 23), (21, 24))
                 + [("Neck", "CHip", 17), ("Head", "Neck", 18), ("Nose", "Head", 0)]
                 + _arms((5, 6), (7, 8), (9, 10))),
    symmetric_pairs=_pairs(*_FEET, *_ARMS))

#: HALPE-26 (AlphaPose): 0 nose, 1-4 eyes/ears, 5/6 shoulders, 7/8 elbows, 9/10 wrists, 11/12 hips,
#: 13/14 knees, 15/16 ankles, 17 head, 18 neck, 19 hip (not used: the root is derived from 11/12
#: like the other presets), 20/21 big toes, 22/23 small toes, 24/25 heels.
HALPE26 = DetectorPreset(
    name="halpe26", detector="HALPE-26", n_keypoints=26,
    joints=tuple([("CHip", None, (11, 12))]
                 + _lower_body((11, 12), (13, 14), (15, 16), (20, 21), (22, 23), (24, 25))
                 + [("Neck", "CHip", 18), ("Head", "Neck", 17), ("Nose", "Head", 0)]
                 + _arms((5, 6), (7, 8), (9, 10))),
    symmetric_pairs=_pairs(*_FEET, *_ARMS))

#: COCO-17: 0 nose, 1-4 eyes/ears, 5/6 shoulders, 7/8 elbows, 9/10 wrists, 11/12 hips, 13/14 knees,
#: 15/16 ankles. COCO has no neck either: ``Neck`` is derived as the mid-shoulder, by the same rule
#: as the mid-hip root; the nose hangs from it.
COCO17 = DetectorPreset(
    name="coco17", detector="COCO-17", n_keypoints=17,
    joints=tuple([("CHip", None, (11, 12))]
                 + _lower_body((11, 12), (13, 14), (15, 16))
                 + [("Neck", "CHip", (5, 6)), ("Nose", "Neck", 0)]
                 + _arms((5, 6), (7, 8), (9, 10))),
    symmetric_pairs=_pairs("Hip", "Knee", "Ankle", *_ARMS))

PRESETS: dict[str, DetectorPreset] = {p.name: p for p in (BODY25B, COCO17, HALPE26)}


def available() -> list[str]:
    """Names of the detector presets."""
    return sorted(PRESETS)


def get(name: str) -> DetectorPreset:
    """The detector preset called ``name`` (case-insensitive).

    Raises
    ------
    ProblemError
        If there is none; the message lists the available presets.
    """
    try:
        return PRESETS[str(name).lower()]
    except KeyError:
        raise ProblemError(f"skeleton: {name!r} is not a detector preset; expected one of {available()}") from None
