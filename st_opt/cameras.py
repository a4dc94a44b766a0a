"""Calibrated cameras: intrinsics, lens distortion, extrinsics and projection matrices.

Two lens models of OpenCV, chosen per camera:

- the pinhole camera with its lens-distortion polynomial (``cv2.projectPoints``,
  ``cv2.undistortPoints``): a world point ``X`` (calibration units) maps to the camera
  frame as ``R X + t`` (world to camera), then through the distortion coefficients
  ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])`` and the intrinsic matrix ``K`` to pixels;
- the fisheye (equidistant) model of ``cv2.fisheye`` (aniposelib's ``fisheye = true``
  cameras): the angle ``theta`` between the ray and the optical axis is distorted as
  ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``, and the
  point lands at radius ``theta_d`` (times the focal length) from the principal point.

The projection matrices ``K [R | t]`` describe the *undistorted* (ideal pinhole) image of
either model, so 2D keypoints are undistorted (:meth:`Cameras.undistort`) before they are
solved with them.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ._validation import as_float_array, check_finite, describe
from .exceptions import DataError, ProblemError

__all__ = ["Cameras"]


class Cameras:
    """A set of C calibrated cameras.

    Parameters
    ----------
    names : sequence of str, shape (C,)
        Camera names, unique.
    K : array_like, shape (C, 3, 3)
        Intrinsic matrices, in pixels; focal lengths ``K[c, 0, 0]`` and ``K[c, 1, 1]`` positive.
    R : array_like, shape (C, 3, 3)
        Rotations, world to camera.
    t : array_like, shape (C, 3)
        Translations, world to camera, in calibration units (``units``).
    distortion : array_like, shape (C, n), optional
        OpenCV distortion coefficients ``k1, k2, p1, p2[, k3, ...]`` (n = 4, 5, 8, 12 or 14);
        None means no distortion. For a fisheye camera: ``k1, k2, k3, k4`` of the fisheye
        model in the first four entries, the others 0.
    image_sizes : array_like, shape (C, 2), optional
        ``(width, height)`` in pixels; None when unknown.
    units : str
        Length unit of ``t`` and of every 3D point in this calibration (e.g. ``"mm"``, ``"m"``).
    fisheye : bool or array_like of bool, shape (C,), optional
        Which cameras follow OpenCV's fisheye model (``cv2.fisheye``); default none.

    Attributes
    ----------
    projections : ndarray, shape (C, 3, 4)
        ``K [R | t]``: world points (calibration units) to undistorted pixels.
    """

    def __init__(self, names: Sequence[str], K, R, t, distortion=None, image_sizes=None, units: str = "mm",
                 fisheye=None):
        names = [str(n) for n in names]
        C = len(names)
        if C < 1:
            raise ProblemError("names: expected at least one camera, got none")
        if len(set(names)) != C:
            raise ProblemError(f"names: expected unique camera names, got {names}")
        self.names = tuple(names)
        self.K = _shaped(K, "K", (C, 3, 3))
        for c in range(C):                    # a zero focal length maps every point to the principal point
            fx, fy = self.K[c, 0, 0], self.K[c, 1, 1]
            if not (fx > 0 and fy > 0):
                raise ProblemError(f"K: camera {names[c]!r} has focal lengths fx = {fx:g}, fy = {fy:g} px; "
                                   f"expected positive focal lengths")
        self.R = _shaped(R, "R", (C, 3, 3))
        self.t = _shaped(t, "t", (C, 3))
        if distortion is None:
            distortion = np.zeros((C, 5))
        d = as_float_array(distortion, "distortion")
        if d.ndim != 2 or d.shape[0] != C or d.shape[1] not in (4, 5, 8, 12, 14):
            raise ProblemError(f"distortion: expected shape ({C}, n) with n in (4, 5, 8, 12, 14), got {d.shape}")
        check_finite(d, "distortion")
        self.distortion = d
        self.fisheye = _fisheye_flags(fisheye, C)
        extra = self.fisheye & np.any(d[:, 4:] != 0, axis=1)
        if extra.any():
            c = int(np.flatnonzero(extra)[0])
            raise ProblemError(f"distortion: camera {names[c]!r} is a fisheye camera; expected the fisheye model's "
                               f"k1..k4 followed by zeros, got {d[c].tolist()}")
        skewed = self.fisheye & (self.K[:, 0, 1] != 0)
        if skewed.any():        # cv2.fisheye reads fx, fy, cx, cy from K and ignores K[0, 1]
            c = int(np.flatnonzero(skewed)[0])
            raise ProblemError(f"K: camera {names[c]!r} is a fisheye camera; expected no skew (K[0, 1] = 0), "
                               f"got {self.K[c, 0, 1]!r}")
        if image_sizes is None:
            self.image_sizes = None
        else:
            self.image_sizes = _shaped(image_sizes, "image_sizes", (C, 2))
        self.units = str(units)
        err = np.abs(np.einsum("cij,ckj->cik", self.R, self.R) - np.eye(3)).max()
        if err > 1e-6:
            raise ProblemError(f"R: expected rotation matrices (R R^T = I), got a deviation of {err:.3g}")

    # -- derived -----------------------------------------------------------------------
    @property
    def n_cameras(self) -> int:
        return len(self.names)

    def __len__(self) -> int:
        return len(self.names)

    @property
    def projections(self) -> np.ndarray:
        """Projection matrices ``K [R | t]``, shape (C, 3, 4)."""
        Rt = np.concatenate([self.R, self.t[:, :, None]], axis=2)
        return self.K @ Rt

    @property
    def rotation_vectors(self) -> np.ndarray:
        """Rodrigues vectors of ``R`` (world to camera), shape (C, 3), radians."""
        import cv2
        return np.stack([cv2.Rodrigues(np.ascontiguousarray(r))[0].ravel() for r in self.R])

    @property
    def centres(self) -> np.ndarray:
        """Camera centres in world coordinates, shape (C, 3), calibration units."""
        return -np.einsum("cji,cj->ci", self.R, self.t)

    @property
    def has_distortion(self) -> bool:
        """True unless every camera is an ideal pinhole (a fisheye camera always distorts)."""
        return bool(np.any(self.distortion != 0) or np.any(self.fisheye))

    # -- construction ------------------------------------------------------------------
    @classmethod
    def from_rotation_vectors(cls, names, K, rotation_vectors, t, **kwargs) -> "Cameras":
        """Cameras from OpenCV Rodrigues vectors (world to camera), shape (C, 3)."""
        import cv2
        rv = as_float_array(rotation_vectors, "rotation_vectors")
        if rv.ndim != 2 or rv.shape[1] != 3:
            raise ProblemError(f"rotation_vectors: expected shape (C, 3), got {rv.shape}")
        check_finite(rv, "rotation_vectors")
        R = np.stack([cv2.Rodrigues(np.ascontiguousarray(v))[0] for v in rv])
        return cls(names, K, R, t, **kwargs)

    @classmethod
    def from_projections(cls, projections, names=None, image_sizes=None, units: str = "mm") -> "Cameras":
        """Cameras from projection matrices alone (no distortion), by RQ decomposition.

        Parameters
        ----------
        projections : array_like, shape (C, 3, 4)
            Each defined up to scale; ``K[2, 2]`` is normalised to 1 and the sign fixed
            so that ``K`` has a positive diagonal.
        """
        import cv2
        P = as_float_array(projections, "projections")
        if P.ndim != 3 or P.shape[1:] != (3, 4):
            raise ProblemError(f"projections: expected shape (C, 3, 4), got {P.shape}")
        check_finite(P, "projections")
        C = P.shape[0]
        names = [f"cam{i + 1}" for i in range(C)] if names is None else list(names)
        if len(names) != C:
            raise ProblemError(f"names: expected {C} camera names, got {len(names)}")
        Ks, Rs, ts = [], [], []
        for c in range(C):
            M = P[c, :, :3]
            if abs(np.linalg.det(M)) < 1e-12 * np.abs(M).max() ** 3:
                raise ProblemError(f"projections: camera {c} has a singular 3x3 block (a zero focal length?); "
                                   f"expected a finite camera")
            if np.linalg.det(M) < 0:          # P is defined up to scale; pick the sign with det(M) > 0
                M, p4 = -M, -P[c, :, 3]
            else:
                p4 = P[c, :, 3]
            K, R = cv2.RQDecomp3x3(np.ascontiguousarray(M))[1:3]
            S = np.diag(np.sign(np.diag(K)))  # make K's diagonal positive: K R = (K S)(S R)
            K, R = K @ S, S @ R
            t = np.linalg.solve(K, p4)
            scale = K[2, 2]
            Ks.append(K / scale)
            Rs.append(R)
            ts.append(t)
        if any(np.linalg.det(r) < 0 for r in Rs):
            raise ProblemError("projections: a camera's rotation has determinant -1; expected proper cameras")
        return cls(names, np.array(Ks), np.array(Rs), np.array(ts), None, image_sizes, units)

    # -- operations --------------------------------------------------------------------
    def undistort(self, keypoints) -> np.ndarray:
        """Remove lens distortion from pixel keypoints.

        Pinhole cameras: OpenCV ``undistortPoints``. Fisheye cameras: ``cv2.fisheye.undistortPoints``,
        then each result is distorted again (``cv2.fisheye.distortPoints``) and kept only where it
        lands within 1e-4 px of the input: a pixel beyond the range where the fisheye model can be
        inverted (``theta_d`` past pi/2, or past the maximum of a decreasing polynomial) comes
        back NaN instead of a wrong point.

        Parameters
        ----------
        keypoints : array_like, shape (..., C, J, 2)
            Detected pixel coordinates, camera axis third from the end.

        Returns
        -------
        ndarray, shape (..., C, J, 2)
            Pixel coordinates of the ideal pinhole camera ``K [R | t]``
            (i.e. consistent with :attr:`projections`). Non-finite inputs stay non-finite.
        """
        import cv2
        x = as_float_array(keypoints, "keypoints")
        if x.ndim < 3 or x.shape[-3] != self.n_cameras or x.shape[-1] != 2:
            raise ProblemError(f"keypoints: expected shape (..., {self.n_cameras}, J, 2), got {x.shape}")
        out = np.array(x, dtype=float, copy=True)
        if not self.has_distortion:
            return out
        moved = np.moveaxis(out, -3, 0)                       # (C, ..., J, 2) view into out
        for c in range(self.n_cameras):
            pts = moved[c].reshape(-1, 2)
            ok = np.all(np.isfinite(pts), axis=1)
            if ok.any():
                src = np.ascontiguousarray(pts[ok]).reshape(-1, 1, 2)
                if self.fisheye[c]:
                    pts[ok] = _undistort_fisheye(src, self.K[c], self.distortion[c, :4])
                else:
                    und = cv2.undistortPoints(src, self.K[c], self.distortion[c], P=self.K[c])
                    pts[ok] = und.reshape(-1, 2)
            moved[c] = pts.reshape(moved[c].shape)
        return out

    def project(self, joints, distort: bool = False) -> np.ndarray:
        """Project world points into every camera.

        Parameters
        ----------
        joints : array_like, shape (..., J, 3)
            World points, calibration units.
        distort : bool
            False: ideal pinhole pixels (``K [R | t]``, what :meth:`undistort` gives).
            True: apply the lens distortion as well (what a detector sees; OpenCV ``projectPoints``,
            ``cv2.fisheye.projectPoints`` for fisheye cameras, where points not in front of the
            camera, outside the model's 180-degree field, are NaN).

        Returns
        -------
        ndarray, shape (..., C, J, 2), pixels
        """
        X = as_float_array(joints, "joints")
        if X.ndim < 2 or X.shape[-1] != 3:
            raise ProblemError(f"joints: expected shape (..., J, 3), got {X.shape}")
        if not distort or not self.has_distortion:
            h = np.einsum("cab,...jb->...cja", self.projections, np.concatenate([X, np.ones(X.shape[:-1] + (1,))], -1))
            with np.errstate(divide="ignore", invalid="ignore"):
                return h[..., :2] / h[..., 2:3]
        import cv2
        flat = X.reshape(-1, 3)
        out = np.empty((self.n_cameras, flat.shape[0], 2))
        rv = self.rotation_vectors
        for c in range(self.n_cameras):
            src = np.ascontiguousarray(flat).reshape(-1, 1, 3)
            if self.fisheye[c]:
                p, _ = cv2.fisheye.projectPoints(src, rv[c].reshape(3, 1), self.t[c].reshape(3, 1), self.K[c],
                                                 self.distortion[c, :4])
                depth = flat @ self.R[c, 2] + self.t[c, 2]
                p = np.where((depth > 0)[:, None, None], p, np.nan)
            else:
                p, _ = cv2.projectPoints(src, rv[c], self.t[c], self.K[c], self.distortion[c])
            out[c] = p.reshape(-1, 2)
        out = out.reshape((self.n_cameras,) + X.shape[:-1] + (2,))
        return np.moveaxis(out, 0, -3)

    def subset(self, cameras) -> "Cameras":
        """Some of the cameras, in the order given (names or indices): subset and reorder."""
        idx = []
        for cam in cameras:
            if isinstance(cam, (str, np.str_)):
                if str(cam) not in self.names:
                    raise ProblemError(f"cameras: unknown camera {str(cam)!r}; expected one of {list(self.names)}")
                idx.append(self.names.index(str(cam)))
            elif isinstance(cam, (int, np.integer)) and not isinstance(cam, bool) and -self.n_cameras <= cam < self.n_cameras:
                idx.append(int(cam) % self.n_cameras)
            else:
                raise ProblemError(f"cameras: expected camera names or indices in [0, {self.n_cameras - 1}], "
                                   f"got {describe(cam)}")
        if not idx:
            raise ProblemError("cameras: expected at least one camera, got none")
        if len(set(idx)) != len(idx):
            raise ProblemError(f"cameras: a camera is selected twice in {list(cameras)}")
        sizes = None if self.image_sizes is None else self.image_sizes[idx]
        return Cameras([self.names[i] for i in idx], self.K[idx], self.R[idx], self.t[idx], self.distortion[idx],
                       sizes, self.units, self.fisheye[idx])

    def scaled(self, factor: float, units: str) -> "Cameras":
        """The same cameras with lengths multiplied by ``factor`` (e.g. 1000 for m -> mm)."""
        return Cameras(self.names, self.K, self.R, self.t * float(factor), self.distortion, self.image_sizes, units,
                       self.fisheye)

    def __eq__(self, other) -> bool:
        return (isinstance(other, Cameras) and self.names == other.names and self.units == other.units
                and all(np.array_equal(a, b) for a, b in ((self.K, other.K), (self.R, other.R), (self.t, other.t),
                                                          (self.distortion, other.distortion),
                                                          (self.fisheye, other.fisheye)))
                and ((self.image_sizes is None and other.image_sizes is None)
                     or (self.image_sizes is not None and other.image_sizes is not None
                         and np.array_equal(self.image_sizes, other.image_sizes))))

    def __repr__(self) -> str:
        fisheye = f", fisheye {[n for n, f in zip(self.names, self.fisheye) if f]}" if self.fisheye.any() else ""
        return f"Cameras({self.n_cameras}: {list(self.names)}, units {self.units!r}{fisheye})"


#: Pixels: a fisheye undistortion is kept only if distorting it again lands this close to the input.
FISHEYE_ROUND_TRIP = 1e-4


def _undistort_fisheye(points, K, D) -> np.ndarray:
    """``cv2.fisheye.undistortPoints`` to pinhole pixels (P = K), NaN where the model cannot be inverted.

    points: (N, 1, 2) distorted pixels; returns (N, 2).
    """
    import cv2
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    normalised = cv2.fisheye.undistortPoints(points, K, D, criteria=criteria)          # (N, 1, 2), K^-1 space
    again = cv2.fisheye.distortPoints(normalised, K, D).reshape(-1, 2)
    pixels = normalised.reshape(-1, 2) @ K[:2, :2].T + K[:2, 2]
    ok = np.linalg.norm(again - points.reshape(-1, 2), axis=1) <= FISHEYE_ROUND_TRIP
    return np.where(ok[:, None], pixels, np.nan)


def _fisheye_flags(value, C: int) -> np.ndarray:
    if value is None:
        return np.zeros(C, dtype=bool)
    if isinstance(value, (bool, np.bool_)):
        return np.full(C, bool(value))
    arr = np.asarray(value)
    if arr.shape != (C,) or arr.dtype.kind not in "bi" or not np.isin(arr, (0, 1)).all():
        raise ProblemError(f"fisheye: expected {C} booleans (one per camera), got {describe(value)}")
    return arr.astype(bool)


def _shaped(value, name, shape) -> np.ndarray:
    arr = as_float_array(value, name)
    if arr.shape != shape:
        raise ProblemError(f"{name}: expected shape {shape}, got {arr.shape}")
    check_finite(arr, name)
    return arr.copy()


def check_camera_count(cameras: "Cameras", n: int, what: str) -> None:
    """Refuse keypoints whose camera count differs from the calibration's."""
    if cameras.n_cameras != n:
        raise DataError(f"{what}: holds {n} camera(s) but the calibration has {cameras.n_cameras} "
                        f"({list(cameras.names)}); expected the same cameras")
