"""Skeleton presets.

``get(name)`` returns a fresh :class:`~st_opt.skeleton.Skeleton`; ``available()``
lists the names. Every preset carries its mirrored (left, right) bone pairs.
"""

from __future__ import annotations

from typing import Callable

from .exceptions import ProblemError
from .skeleton import Skeleton

__all__ = ["get", "available", "register"]

_LIMB_PAIRS = [("LHip", "RHip"), ("LKnee", "RKnee"), ("LAnkle", "RAnkle"),
               ("LShoulder", "RShoulder"), ("LElbow", "RElbow"), ("LWrist", "RWrist")]


def _h36m() -> Skeleton:
    # Human3.6M, 17 joints, in the order of learnable-triangulation (pelvis "Hip" at 6).
    # Joint 16 is the neck/nose point and joint 9 the head top, as in that order.
    names = ["RAnkle", "RKnee", "RHip", "LHip", "LKnee", "LAnkle", "Hip", "Spine", "Thorax",
             "Head", "RWrist", "RElbow", "RShoulder", "LShoulder", "LElbow", "LWrist", "Nose"]
    parents = [1, 2, 6, 6, 3, 4, -1, 6, 7, 16, 11, 12, 8, 8, 13, 14, 8]
    return Skeleton(parents, names, _LIMB_PAIRS, name="h36m")


def _h36m_root_first() -> Skeleton:
    # The order of the official Structural Triangulation code: joints 0 and 6 swapped.
    order = list(range(17))
    order[0], order[6] = 6, 0
    return _h36m().permuted(order, name="h36m-root-first")


def _totalcapture() -> Skeleton:
    # The 16-joint subset used for Total Capture in the paper (Human3.6M without the
    # neck/nose point; the head hangs from the thorax), in the official code's order.
    names = ["Hip", "RKnee", "RHip", "LHip", "LKnee", "LAnkle", "RAnkle", "Spine", "Thorax",
             "Head", "RWrist", "RElbow", "RShoulder", "LShoulder", "LElbow", "LWrist"]
    parents = [-1, 2, 0, 0, 3, 4, 1, 0, 7, 8, 11, 12, 8, 8, 13, 14]
    return Skeleton(parents, names, _LIMB_PAIRS, name="totalcapture")


_PRESETS: dict[str, Callable[[], Skeleton]] = {
    "h36m": _h36m,
    "h36m-root-first": _h36m_root_first,
    "totalcapture": _totalcapture,
}


def register(name: str, factory: Callable[[], Skeleton]) -> None:
    """Add a preset under ``name`` (lower-case)."""
    _PRESETS[name.lower()] = factory


def available() -> list[str]:
    """Names of the presets."""
    return sorted(_PRESETS)


def get(name: str) -> Skeleton:
    """The preset skeleton called ``name``.

    Raises
    ------
    ProblemError
        If there is no such preset; the message lists the available ones.
    """
    try:
        factory = _PRESETS[str(name).lower()]
    except KeyError:
        raise ProblemError(f"skeleton: unknown preset {name!r}; expected one of {available()}") from None
    return factory()


def _register_detector_presets() -> None:
    # Hook: the detector skeletons (body25b, coco17, halpe26) live in st_opt.detectors.
    from .detectors import PRESETS
    for name, preset in PRESETS.items():
        register(name, preset.skeleton)


_register_detector_presets()
