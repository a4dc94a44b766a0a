"""Bone lengths by name: estimated from a static trial, saved to and loaded from JSON.

The paper's "estimated bone lengths" protocol: triangulate a static trial with
DLT, take each bone's median length over the frames, then give both bones of
every mirrored pair the mean of their two medians.

JSON layout (units: those of the calibration the lengths were measured in,
stated in the file's ``units`` field)::

    {"units": "mm", "skeleton": "body25b",
     "bones": {"RHip": 105.2, "RKnee": 368.1, ...},      # bone named by its distal joint
     "parents": {"RHip": "CHip", ...},                  # its proximal joint, for reference
     "source": {...}}                                   # how the lengths were obtained
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._validation import as_float_array
from .exceptions import DataError, ProblemError
from .io._atomic import read_json
from .skeleton import Skeleton

__all__ = ["NamedBoneLengths", "from_static", "load", "save"]


@dataclass
class NamedBoneLengths:
    """Bone lengths keyed by the name of each bone's distal joint.

    Attributes
    ----------
    lengths : dict of str -> float
        In ``units``.
    units : str
        The calibration's length unit (e.g. ``"mm"``).
    skeleton : str
        The skeleton's name, for reference.
    parents : dict of str -> str
        Proximal joint of each bone, for reference (checked against the skeleton when given).
    source : dict
        How the lengths were obtained (method, frames, ...).
    """

    lengths: dict
    units: str = ""
    skeleton: str = ""
    parents: dict = field(default_factory=dict)
    source: dict = field(default_factory=dict)

    @classmethod
    def from_array(cls, skeleton: Skeleton, lengths, units: str = "", source: dict | None = None) -> "NamedBoneLengths":
        """Name an array of lengths, shape (J-1,), in bone order."""
        L = as_float_array(lengths, "lengths")
        if L.shape != (skeleton.n_bones,):
            raise ProblemError(f"lengths: expected shape ({skeleton.n_bones},) (one per bone), got {L.shape}")
        names = skeleton.bone_names
        parents = {n: skeleton.names[p] for n, p in zip(names, skeleton.bone_parents)}
        return cls({n: float(v) for n, v in zip(names, L)}, str(units), skeleton.name or "", parents, dict(source or {}))

    def to_array(self, skeleton: Skeleton, units: str | None = None) -> np.ndarray:
        """Lengths in ``skeleton``'s bone order, shape (J-1,).

        Parameters
        ----------
        skeleton : Skeleton
            Where the lengths name a skeleton (``self.skeleton``), it must be this one.
        units : str, optional
            The length unit of the run (the calibration's); where the lengths state theirs, they
            must agree.

        Raises
        ------
        DataError
            If the lengths were measured for another skeleton or in other units, a bone of the
            skeleton has no length, a length is not positive and finite, or a bone's recorded
            parent differs from the skeleton's.
        """
        if self.skeleton and skeleton.name and self.skeleton != skeleton.name:
            raise DataError(f"bone lengths: measured for the skeleton {self.skeleton!r}, but the run uses "
                            f"{skeleton.name!r}; expected lengths of the same skeleton")
        if units is not None and self.units and self.units != str(units):
            raise DataError(f"bone lengths: in {self.units!r}, but the calibration is in {str(units)!r}; expected "
                            f"lengths in the calibration's units")
        missing = [n for n in skeleton.bone_names if n not in self.lengths]
        if missing:
            raise DataError(f"bone lengths: no length for bone(s) {missing} of skeleton {skeleton.name or ''!s}; "
                            f"the file names {sorted(self.lengths)}")
        for n, p in zip(skeleton.bone_names, skeleton.bone_parents):
            if n in self.parents and self.parents[n] != skeleton.names[p]:
                raise DataError(f"bone lengths: bone {n!r} joins {self.parents[n]!r} in the file but "
                                f"{skeleton.names[p]!r} in the skeleton")
        L = np.array([self.lengths[n] for n in skeleton.bone_names], dtype=float)
        bad = [n for n, v in zip(skeleton.bone_names, L) if not (math.isfinite(v) and v > 0)]
        if bad:
            raise DataError(f"bone lengths: expected positive finite lengths, got {[self.lengths[n] for n in bad]} "
                            f"for {bad}")
        return L

    def to_json(self) -> dict:
        return {"units": self.units, "skeleton": self.skeleton, "bones": dict(self.lengths),
                "parents": dict(self.parents), "source": dict(self.source)}

    def save(self, path) -> Path:
        """Write the JSON file (atomically)."""
        from .io._atomic import atomic_write
        with atomic_write(path, "w") as handle:
            json.dump(self.to_json(), handle, indent=2, allow_nan=False)
            handle.write("\n")
        return Path(path)

    @classmethod
    def load(cls, path) -> "NamedBoneLengths":
        """Read a JSON file: the layout above, or a plain object mapping bone names to lengths.

        Raises
        ------
        DataError
            Missing, unreadable or malformed files; the message names the file.
        """
        path = Path(path)
        doc = read_json(path, "bone lengths")
        if not isinstance(doc, dict):
            raise DataError(f"{path}: expected a JSON object of bone lengths, got {type(doc).__name__}")
        bones = doc.get("bones", doc if "bones" not in doc else None)
        if not isinstance(bones, dict):
            raise DataError(f"{path}: 'bones' should map bone names to lengths")
        bones = {k: v for k, v in bones.items() if k not in ("units", "skeleton", "parents", "source")}
        wrong = {k: v for k, v in bones.items() if isinstance(v, bool) or not isinstance(v, (int, float))}
        if wrong:
            raise DataError(f"{path}: every bone length should be a number, got {wrong}")
        lengths = {str(k): float(v) for k, v in bones.items()}
        for key in ("units", "skeleton"):
            if not isinstance(doc.get(key, ""), str):
                raise DataError(f"{path}: {key!r} should be a string, got {doc[key]!r}")
        extra = {}
        for key in ("parents", "source"):
            value = doc.get(key, {})
            if not isinstance(value, dict):
                raise DataError(f"{path}: {key!r} should be a JSON object, got {type(value).__name__}")
            extra[key] = value
        return cls(lengths, str(doc.get("units", "")), str(doc.get("skeleton", "")), extra["parents"],
                   extra["source"])


def save(lengths: NamedBoneLengths, path) -> Path:
    """Write ``lengths`` to a JSON file (see :meth:`NamedBoneLengths.save`)."""
    return lengths.save(path)


def load(path) -> NamedBoneLengths:
    """Read a JSON file of named bone lengths (see :meth:`NamedBoneLengths.load`)."""
    return NamedBoneLengths.load(path)


def from_static(skeleton: Skeleton, projections, keypoints, confidences=None, units: str = "",
                mirror: bool = True) -> NamedBoneLengths:
    """Estimate bone lengths from a static trial (the paper's protocol).

    1. Triangulate every frame with ``dlt`` (:func:`st_opt.solve`);
    2. take each bone's median length over the frames that were solved;
    3. with ``mirror``, give both bones of each mirrored pair the mean of their medians.

    Parameters
    ----------
    skeleton : Skeleton
    projections : array_like, shape (C, 3, 4) or (F, C, 3, 4)
    keypoints : array_like, shape (F, C, J, 2)
        Undistorted pixels.
    confidences : array_like, shape (F, C, J), optional
        0 marks a missing observation.
    units : str
        The calibration's length unit, recorded in the result.

    Returns
    -------
    NamedBoneLengths
        In calibration units; ``source`` records the method and the frames used.

    Raises
    ------
    DataError
        If no frame gives a finite length for some bone.
    """
    from .formulations import Problem
    from .drivers import solve
    problem = Problem(skeleton, projections, keypoints, confidences)
    if not problem.batched:
        problem = problem.subset(slice(None))
    result = solve(problem, "dlt")
    lengths = skeleton.bone_lengths(result.joints)                    # (F, J-1)
    usable = result.frame_ok[:, None] & np.isfinite(lengths)
    counts = usable.sum(axis=0)
    if np.any(counts == 0):
        bad = [skeleton.bone_names[k] for k in np.flatnonzero(counts == 0)]
        raise DataError(f"static trial: no frame gives a length for bone(s) {bad}")
    median = np.array([np.median(lengths[usable[:, k], k]) for k in range(skeleton.n_bones)])
    if mirror:
        for a, b in skeleton.bone_pairs():
            median[a] = median[b] = 0.5 * (median[a] + median[b])
    source = {"method": "dlt, per-bone median over frames" + (", mirrored pairs averaged" if mirror else ""),
              "frames": int(problem.n_frames), "frames_used_per_bone_min": int(counts.min())}
    return NamedBoneLengths.from_array(skeleton, median, units, source)
