r"""Virtual multi-camera data, after Sec. 4.1 of the paper.

Cameras stand on a circle of radius ``distance`` around the vertical axis,
all looking at the origin, with the paper's intrinsics
:math:`K = [[900, 0.5, 500], [0, 900, 500], [0, 0, 1]]`. Camera k of C is
rotated by :math:`\theta_k = k \cdot \mathrm{range} / C` about the vertical
axis, with range :math:`2\pi` (``"round"``) or :math:`\pi` (``"half"``).

The study frame has its Y axis pointing *down* (as image rows do) and its origin
at the pelvis. Units: millimetres and pixels.

The base poses are real: 125 rigid poses derived from the Pose2Sim demo
(BSD-3, see ``st_opt/data/NOTICE.txt``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

from ._validation import as_float_array, check_int, check_number
from .exceptions import ProblemError
from .formulations.objectives import project as _project
from .skeleton import Skeleton
from . import skeletons

__all__ = ["PAPER_K", "camera_ring", "project", "add_noise", "add_outliers", "base_poses", "subject_bone_lengths",
           "sample_poses", "VirtualScene", "scene"]

#: The intrinsics of the paper's virtual cameras (pixels).
PAPER_K = np.array([[900.0, 0.5, 500.0], [0.0, 900.0, 500.0], [0.0, 0.0, 1.0]])

_LAYOUTS = {"round": 2.0 * np.pi, "half": np.pi}


def camera_ring(n_cameras: int, layout: str = "round", distance: float = 2000.0, K=PAPER_K) -> np.ndarray:
    """Projection matrices of cameras on a circle looking at the origin.

    Parameters
    ----------
    n_cameras : int, >= 2
    layout : {"round", "half"}
        Cameras spread over :math:`2\\pi` or :math:`\\pi`.
    distance : float
        Distance of every camera centre to the origin, in mm.
    K : array_like, shape (3, 3)

    Returns
    -------
    ndarray, shape (C, 3, 4)
        ``K [R_k | t]`` with :math:`R_k` the rotation by :math:`\\theta_k` about Y
        and :math:`t = (0, 0, \\mathrm{distance})`.
    """
    check_int(n_cameras, "n_cameras", 2)
    check_number(distance, "distance", 0, exclusive=True, what="a distance in mm")
    if layout not in _LAYOUTS:
        raise ProblemError(f"layout: expected one of {sorted(_LAYOUTS)}, got {layout!r}")
    K = as_float_array(K, "K")
    if K.shape != (3, 3):
        raise ProblemError(f"K: expected a (3, 3) intrinsic matrix, got shape {K.shape}")
    theta = np.arange(n_cameras) * _LAYOUTS[layout] / n_cameras
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros((n_cameras, 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
    Rt = np.concatenate([R, np.broadcast_to([[[0.0], [0.0], [float(distance)]]], (n_cameras, 3, 1))], axis=2)
    return K @ Rt


def project(projections, joints) -> np.ndarray:
    """Pixel projections: (C,3,4) or (F,C,3,4) with joints (F,J,3) or (J,3) -> (F,C,J,2) or (C,J,2)."""
    P = as_float_array(projections, "projections")
    X = as_float_array(joints, "joints")
    single = X.ndim == 2
    X = X[None] if single else X
    P = np.broadcast_to(P, (X.shape[0],) + P.shape[-3:]) if P.ndim == 3 else P
    x = _project(P, X)
    return x[0] if single else x


def add_noise(keypoints, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Keypoints plus isotropic Gaussian noise of standard deviation ``sigma`` pixels."""
    x = as_float_array(keypoints, "keypoints")
    if not np.isfinite(sigma) or sigma < 0:
        raise ProblemError(f"sigma: expected a non-negative pixel standard deviation, got {sigma!r}")
    return x + sigma * rng.standard_normal(x.shape)


def add_outliers(keypoints, skeleton: Skeleton, fraction: float, rng: np.random.Generator,
                 far=(100.0, 400.0)):
    """Replace a share of observations by gross errors, as detectors make them.

    Each chosen observation becomes, with equal odds, a *far point* (moved by a uniform
    100-400 px in each image axis, random signs) or a *left/right swap* (the keypoint of
    its mirrored joint in the same view); joints without a mirror always get a far point.

    Parameters
    ----------
    keypoints : ndarray, shape (F, C, J, 2), pixels
    skeleton : Skeleton (its ``symmetric_pairs`` define the mirrors)
    fraction : float in [0, 1]
    rng : numpy Generator

    Returns
    -------
    keypoints : ndarray, shape (F, C, J, 2)
    outlier : ndarray of bool, shape (F, C, J)
    """
    x = as_float_array(keypoints, "keypoints")
    if not 0.0 <= fraction <= 1.0:
        raise ProblemError(f"fraction: expected a share in [0, 1], got {fraction!r}")
    mirror = np.arange(skeleton.n_joints)
    for a, b in skeleton.symmetric_pairs:
        mirror[a], mirror[b] = b, a
    outlier = rng.random(x.shape[:-1]) < fraction
    swap = outlier & (rng.random(x.shape[:-1]) < 0.5) & (mirror != np.arange(skeleton.n_joints))
    out = x.copy()
    out[swap] = x[:, :, mirror][swap]
    shift = rng.uniform(*far, size=x.shape) * rng.choice([-1.0, 1.0], size=x.shape)
    farpts = outlier & ~swap
    out[farpts] = x[farpts] + shift[farpts]
    return out, outlier


@lru_cache(maxsize=1)
def _bundled():
    with resources.files("st_opt").joinpath("data/pose2sim_poses_h36m.npz").open("rb") as fh:
        data = np.load(fh)
        return data["joints"].copy(), data["bone_lengths"].copy()


def _to_study_frame(joints_opensim: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    # OpenSim (X fwd, Y up, Z right) -> study frame (Y down), a rotation by pi about X.
    X = joints_opensim * np.array([1.0, -1.0, -1.0])
    return X - X[:, skeleton.root:skeleton.root + 1]


def base_poses() -> np.ndarray:
    """The bundled real poses in the h36m layout, study frame, pelvis at the origin: (125, 17, 3), mm."""
    return _to_study_frame(_bundled()[0], skeletons.get("h36m"))


def subject_bone_lengths() -> np.ndarray:
    """The bundled subject's bone lengths in h36m bone order, shape (16,), mm."""
    return _bundled()[1].copy()


def _mirror(joints: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    perm = np.arange(skeleton.n_joints)
    for a, b in skeleton.symmetric_pairs:
        perm[a], perm[b] = b, a
    return joints[:, perm] * np.array([-1.0, 1.0, 1.0])


def sample_poses(n_frames: int, rng: np.random.Generator, rotate: bool = True, mirror: bool = True) -> np.ndarray:
    """Draw ``n_frames`` poses from the bundled set, varied by a random rotation about the vertical
    axis and a random left/right mirror; shape (n_frames, 17, 3), mm, pelvis at the origin."""
    check_int(n_frames, "n_frames", 0)
    skel = skeletons.get("h36m")
    base = base_poses()
    X = base[rng.integers(0, base.shape[0], size=int(n_frames))]
    if mirror:
        flip = rng.random(int(n_frames)) < 0.5
        X[flip] = _mirror(X[flip], skel)
    if rotate:
        a = rng.uniform(0, 2 * np.pi, size=int(n_frames))
        c, s = np.cos(a), np.sin(a)
        R = np.zeros((int(n_frames), 3, 3))
        R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
        X = np.einsum("fab,fjb->fja", R, X)
    return X


@dataclass
class VirtualScene:
    """A synthetic data set: truth, cameras and noisy keypoints.

    Attributes
    ----------
    skeleton : Skeleton (h36m)
    projections : ndarray (C, 3, 4)
    joints : ndarray (F, J, 3), the ground truth in mm
    bone_lengths : ndarray (F, J-1), the true lengths of each frame (mirroring swaps left and right)
    keypoints : ndarray (F, C, J, 2), noisy pixels
    sigma : float, pixels
    """

    skeleton: Skeleton
    projections: np.ndarray
    joints: np.ndarray
    bone_lengths: np.ndarray
    keypoints: np.ndarray
    sigma: float

    def problem(self, bone_lengths=None, confidences=None):
        """The :class:`~st_opt.Problem` of this scene (true lengths unless others are given)."""
        from .formulations.problem import Problem
        return Problem(self.skeleton, self.projections, self.keypoints, confidences,
                       self.bone_lengths if bone_lengths is None else bone_lengths)


def scene(n_cameras: int = 4, layout: str = "round", sigma: float = 4.0, n_frames: int = 100,
          seed: int = 0, distance: float = 2000.0) -> VirtualScene:
    """A seeded virtual scene: sampled poses, a camera ring and noisy projections.

    Parameters
    ----------
    n_cameras : int, >= 2
    layout : {"round", "half"}
    sigma : float, >= 0
        Pixel noise (standard deviation).
    n_frames : int, >= 1
    seed : int, >= 0
        Seed of :func:`numpy.random.default_rng`.
    distance : float, > 0
        Camera distance to the origin, mm.
    """
    check_int(n_frames, "n_frames", 1)
    check_int(seed, "seed", 0)
    rng = np.random.default_rng(seed)
    skel = skeletons.get("h36m")
    P = camera_ring(n_cameras, layout, distance)
    X = sample_poses(n_frames, rng)
    x = add_noise(project(P, X), sigma, rng)
    return VirtualScene(skel, P, X, skel.bone_lengths(X), x, float(sigma))
