r"""Compiled per-frame kernels (numba), the arithmetic under ``st``, ``dlt``, ``ls`` and the diagnostics.

Every kernel computes one frame at a time from that frame's data alone, looping over the frames
inside compiled code; one frame and a batch of a hundred thousand go through the same code.
Hence a frame's numbers do not depend on the batch it is solved in, on how a batch is split
into blocks or chunks, or on the number of threads: they are the same to the last bit.

Kernels are compiled on their first call and the machine code is cached on disk
(``cache=True``: in the package's ``__pycache__``, or numba's user cache directory when that is
not writable), so later processes load it instead of compiling. They release the GIL
(``nogil=True``): :func:`st_opt.solve` runs blocks of frames on its own thread pool
(:mod:`st_opt._parallel`). numba's ``prange`` is not used: its default threading layer
(workqueue) aborts the process when parallel kernels are launched from several Python threads
at once, which the block pool and Dask's threaded workers do.

Conventions: arrays whose leading axis may be 1 instead of F (``projections``, ``keypoints``,
``confidences`` shared by all frames) are read at frame 0; see :func:`frame_major`. Bones are
indexed by their distal joint (``child[k]``, ``parent[k]``), in increasing joint order.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit

__all__ = ["frame_major", "normal_blocks", "joint_observation", "well_observed", "plain_observations",
           "observable_frames", "reduced_form", "joints_from_bones", "tree_hessian_apply", "tree_factor", "tree_solve",
           "tree_quadratic_form", "dual_newton", "kkt_polish", "dual_bounds", "rounding_margins", "near_null_space",
           "quartic_minimisers", "dense_hessian", "algebraic_objective", "objective_and_reprojection",
           "behind_cameras", "bone_length_violation", "solution_measures", "bone_kkt", "structural_triangulation",
           "structural_triangulation_checked", "st_frames", "relative_length_errors", "median_rows", "sca_diverged",
           "dlt", "sca_plan", "tree"]

_jit = njit(cache=True, nogil=True, error_model="numpy")

# The SCA plan's index arrays are unsigned (uint64): numba checks every signed index for a negative
# value to wrap around, which costs as much as the arithmetic in the SCA kernels' indirect loops. Index
# arithmetic on them stays unsigned (numba types uint64 with int64 as float64), with these offsets.
_ZERO, _ONE, _TWO, _THREE = np.uint64(0), np.uint64(1), np.uint64(2), np.uint64(3)


def frame_major(a: np.ndarray) -> np.ndarray:
    """``a`` as a C-contiguous float64 array whose leading axis is F, or 1 when ``a`` is a view
    broadcast along the frames (stride 0): shared data are then stored, and read, once."""
    if a.ndim and a.shape[0] > 1 and a.strides[0] == 0:
        a = a[:1]
    return np.ascontiguousarray(a, dtype=np.float64)


# ----------------------------------------------------------------------------------------------
# 3x3 helpers
# ----------------------------------------------------------------------------------------------
@_jit
def _inv3(M, out):
    """Inverse of a 3x3 matrix by the adjugate (as :func:`st_opt._linalg.inv3`); returns the determinant.
    A singular M gives inf/NaN entries."""
    a, b, c = M[0, 0], M[0, 1], M[0, 2]
    d, e, f = M[1, 0], M[1, 1], M[1, 2]
    g, h, i = M[2, 0], M[2, 1], M[2, 2]
    A = e * i - f * h
    B = f * g - d * i
    C = d * h - e * g
    det = a * A + b * B + c * C
    out[0, 0] = A / det
    out[0, 1] = (c * h - b * i) / det
    out[0, 2] = (b * f - c * e) / det
    out[1, 0] = B / det
    out[1, 1] = (a * i - c * g) / det
    out[1, 2] = (c * d - a * f) / det
    out[2, 0] = C / det
    out[2, 1] = (b * g - a * h) / det
    out[2, 2] = (a * e - b * d) / det
    return det


@_jit
def _det3(M):
    """The determinant of the top-left 3x3 block of ``M``."""
    return (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
            - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
            + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))


# ----------------------------------------------------------------------------------------------
# Normal blocks of the algebraic objective, Eq. (4)
# ----------------------------------------------------------------------------------------------
@_jit
def _frame_normal(P, x, w, N):
    r"""The 4x4 normal blocks of one frame: :math:`N_i = \sum_k w_{ik} (r_u r_u^T + r_v r_v^T)`,
    with :math:`r_u = u\,p_3 - p_1` and :math:`r_v = v\,p_3 - p_2` the two rows of observation
    (i, k) (``P`` (C, 3, 4), ``x`` (C, J, 2), ``w`` (C, J); ``N`` (J, 4, 4) is overwritten)."""
    for j in range(w.shape[1]):
        _joint_normal(P, x, w, j, N[j])


@_jit
def _joint_normal(P, x, w, j, Nj):
    """Joint j's normal block (see :func:`_frame_normal`) into ``Nj`` (4, 4): its ten distinct entries summed
    over the views in scalars, in this order."""
    n00 = n01 = n02 = n03 = n11 = n12 = n13 = n22 = n23 = n33 = 0.0
    for k in range(w.shape[0]):
        wk = w[k, j]
        if wk == 0.0:
            continue
        u, v = x[k, j, 0], x[k, j, 1]
        u0, u1, u2, u3 = u * P[k, 2, 0] - P[k, 0, 0], u * P[k, 2, 1] - P[k, 0, 1], \
            u * P[k, 2, 2] - P[k, 0, 2], u * P[k, 2, 3] - P[k, 0, 3]
        v0, v1, v2, v3 = v * P[k, 2, 0] - P[k, 1, 0], v * P[k, 2, 1] - P[k, 1, 1], \
            v * P[k, 2, 2] - P[k, 1, 2], v * P[k, 2, 3] - P[k, 1, 3]
        n00 += wk * (u0 * u0 + v0 * v0)
        n01 += wk * (u0 * u1 + v0 * v1)
        n02 += wk * (u0 * u2 + v0 * v2)
        n03 += wk * (u0 * u3 + v0 * v3)
        n11 += wk * (u1 * u1 + v1 * v1)
        n12 += wk * (u1 * u2 + v1 * v2)
        n13 += wk * (u1 * u3 + v1 * v3)
        n22 += wk * (u2 * u2 + v2 * v2)
        n23 += wk * (u2 * u3 + v2 * v3)
        n33 += wk * (u3 * u3 + v3 * v3)
    Nj[0, 0], Nj[0, 1], Nj[0, 2], Nj[0, 3] = n00, n01, n02, n03
    Nj[1, 0], Nj[1, 1], Nj[1, 2], Nj[1, 3] = n01, n11, n12, n13
    Nj[2, 0], Nj[2, 1], Nj[2, 2], Nj[2, 3] = n02, n12, n22, n23
    Nj[3, 0], Nj[3, 1], Nj[3, 2], Nj[3, 3] = n03, n13, n23, n33


@_jit
def normal_blocks(P, x, w):
    """The normal blocks of every frame, shape (F, J, 4, 4) (see :func:`_frame_normal`)."""
    F = max(P.shape[0], x.shape[0], w.shape[0])
    J = w.shape[2]
    N = np.empty((F, J, 4, 4))
    for f in range(F):
        _frame_normal(P[min(f, P.shape[0] - 1)], x[min(f, x.shape[0] - 1)], w[min(f, w.shape[0] - 1)], N[f])
    return N


@_jit
def joint_observation(P, x, w):
    r"""Per frame and joint, the number of views that observe it (confidence > 0) and
    :math:`\det H_i / (\mathrm{tr} H_i / 3)^3` clipped to [0, 1], 0 for a joint that fewer than two views
    observe: two arrays of shape (F, J), int64 and float. See ``Problem.view_counts`` and
    ``Problem.joint_conditioning``."""
    F = max(P.shape[0], x.shape[0], w.shape[0])
    J = w.shape[2]
    counts = np.zeros((F, J), dtype=np.int64)
    out = np.zeros((F, J))
    H = np.empty((4, 4))
    for f in range(F):
        wf = w[min(f, w.shape[0] - 1)]
        Pf, xf = P[min(f, P.shape[0] - 1)], x[min(f, x.shape[0] - 1)]
        for j in range(J):
            views = 0
            for k in range(wf.shape[0]):
                if wf[k, j] > 0.0:
                    views += 1
            counts[f, j] = views
            if views < 2:
                continue
            _joint_normal(Pf, xf, wf, j, H)                # only observed joints: no normal blocks of the rest
            det = _det3(H)
            mean = (H[0, 0] + H[1, 1] + H[2, 2]) / 3.0
            if mean > 0.0:
                ratio = det / mean ** 3
                out[f, j] = ratio if ratio != ratio else min(max(ratio, 0.0), 1.0)   # np.clip keeps NaN
    return counts, out


@_jit
def well_observed(P, x, w, threshold):
    """Whether two views observe every joint of every frame and no joint's conditioning
    (:func:`joint_observation`) is below ``threshold``: the common case of the diagnostics and of ``st``."""
    counts, conditioning = joint_observation(P, x, w)
    for f in range(counts.shape[0]):
        for j in range(counts.shape[1]):
            if counts[f, j] < 2 or conditioning[f, j] < threshold:
                return False
    return True


@_jit
def observable_frames(P, x, w, size, threshold):
    """:func:`plain_observations` and :func:`well_observed` of frame-major data, in one call."""
    C, J = w.shape[1], w.shape[2]
    return plain_observations(x.ravel(), w.ravel(), size, C, J) and well_observed(P, x, w, threshold)


@_jit
def plain_observations(x, w, size, C, J):
    """Whether every keypoint is finite (and, given image sizes ``size`` (C, 2), inside its image, bounds
    included) and every confidence finite and non-negative: nothing a :class:`~st_opt.Problem` marks
    missing or refuses. ``x`` and ``w`` are the flat (C-order) keypoints (..., C, J, 2) and confidences
    (..., C, J); ``size`` has no rows when there are no image sizes."""
    for i in range(w.size):
        if not (w[i] >= 0.0 and w[i] < np.inf):           # NaN fails both
            return False
    bounded = size.shape[0] > 0
    for i in range(x.size // 2):
        u, v = x[2 * i], x[2 * i + 1]
        if not (np.isfinite(u) and np.isfinite(v)):
            return False
        if bounded:
            k = (i // J) % C
            if u < 0.0 or u > size[k, 0] or v < 0.0 or v > size[k, 1]:
                return False
    return True


# ----------------------------------------------------------------------------------------------
# The reduced quadratic, Eq. (7)-(8), per frame
# ----------------------------------------------------------------------------------------------
@_jit
def _frame_reduced(Nf, wf, regularise, weight, child, parent, H, Hinv, Xhat, RH, RHinv, b0, prior, under):
    r"""The reduced form of one frame from its normal blocks ``Nf`` (J, 4, 4).

    :math:`H_i` is the top-left 3x3 block of :math:`N_i`, :math:`g_i` its last column. When
    ``regularise`` and some joint has fewer than two views (``wf`` (C, J) > 0), those joints get
    the weak prior of :mod:`st_opt.formulations.reduced`: :math:`H_i + \mu I`,
    :math:`g_i - \mu c`, with :math:`\mu` = ``weight`` times the mean :math:`\mathrm{tr}(H)/3` of the
    observed joints and c the centroid of their least-squares points. Then
    :math:`\hat X_i = -H_i^{-1} g_i`, the root Hessian :math:`\sum_i H_i` and its inverse, and
    :math:`b_0 = \hat X_{child} - \hat X_{parent}`. Outputs are overwritten: ``H``, ``Hinv`` (J, 3, 3),
    ``Xhat`` (J, 3), ``RH``, ``RHinv`` (3, 3), ``b0`` (J-1, 3), ``prior`` (4,) = (mu, c), ``under`` (J,);
    with the prior, so is the g column of ``Nf``.
    """
    C, J = wf.shape
    g = Nf[:, :3, 3]                                     # a view: the prior below moves g in place
    n_det = 0
    for j in range(J):
        views = 0
        for k in range(C):
            if wf[k, j] > 0.0:
                views += 1
        under[j] = 0.0 if views >= 2 else 1.0
        if views >= 2:
            n_det += 1
        for a in range(3):
            for b in range(3):
                H[j, a, b] = Nf[j, a, b]
    for a in range(4):
        prior[a] = 0.0
    if regularise and n_det < J:
        total = 0.0
        for j in range(J):
            trace = (H[j, 0, 0] + H[j, 1, 1] + H[j, 2, 2]) / 3.0
            total += trace * (1.0 - under[j])
        if n_det > 0:
            scale = total / n_det
        else:
            total = 0.0
            for j in range(J):
                total += (H[j, 0, 0] + H[j, 1, 1] + H[j, 2, 2]) / 3.0
            scale = total / J
        if not scale > 0.0:
            scale = 1.0
        mu = weight * scale
        tmp = np.empty((3, 3))
        centre = np.zeros(3)
        n_use = 0
        for j in range(J):
            if under[j] != 0.0:
                continue
            _inv3(H[j], tmp)
            X0 = -(tmp[0, 0] * g[j, 0] + tmp[0, 1] * g[j, 1] + tmp[0, 2] * g[j, 2])
            X1 = -(tmp[1, 0] * g[j, 0] + tmp[1, 1] * g[j, 1] + tmp[1, 2] * g[j, 2])
            X2 = -(tmp[2, 0] * g[j, 0] + tmp[2, 1] * g[j, 1] + tmp[2, 2] * g[j, 2])
            if np.isfinite(X0) and np.isfinite(X1) and np.isfinite(X2):
                centre[0] += X0
                centre[1] += X1
                centre[2] += X2
                n_use += 1
        if n_use > 0:
            for a in range(3):
                centre[a] /= n_use
        for j in range(J):
            if under[j] != 0.0:
                for a in range(3):
                    H[j, a, a] += mu
                    g[j, a] -= mu * centre[a]
        prior[0] = mu
        prior[1], prior[2], prior[3] = centre[0], centre[1], centre[2]
    for a in range(3):
        for b in range(3):
            RH[a, b] = 0.0
    for j in range(J):
        _inv3(H[j], Hinv[j])
        for a in range(3):
            Xhat[j, a] = -(Hinv[j, a, 0] * g[j, 0] + Hinv[j, a, 1] * g[j, 1] + Hinv[j, a, 2] * g[j, 2])
            for b in range(3):
                RH[a, b] += H[j, a, b]
    _inv3(RH, RHinv)
    for k in range(child.shape[0]):
        for a in range(3):
            b0[k, a] = Xhat[child[k], a] - Xhat[parent[k], a]


@_jit
def reduced_form(P, x, w, child, parent, regularise, weight):
    """:func:`_frame_reduced` for every frame, from the data: ``(H, Hinv, Xhat, RH, RHinv, b0, prior, under)``
    with shapes (F, J, 3, 3) x 2, (F, J, 3), (F, 3, 3) x 2, (F, J-1, 3), (F, 4), (F, J)."""
    F = max(P.shape[0], x.shape[0], w.shape[0])
    J = w.shape[2]
    nb = child.shape[0]
    H = np.empty((F, J, 3, 3))
    Hinv = np.empty((F, J, 3, 3))
    Xhat = np.empty((F, J, 3))
    RH = np.empty((F, 3, 3))
    RHinv = np.empty((F, 3, 3))
    b0 = np.empty((F, nb, 3))
    prior = np.empty((F, 4))
    under = np.empty((F, J))
    N = np.empty((J, 4, 4))
    for f in range(F):
        wf = w[min(f, w.shape[0] - 1)]
        _frame_normal(P[min(f, P.shape[0] - 1)], x[min(f, x.shape[0] - 1)], wf, N)
        _frame_reduced(N, wf, regularise, weight, child, parent, H[f], Hinv[f], Xhat[f], RH[f], RHinv[f], b0[f],
                       prior[f], under[f])
    return H, Hinv, Xhat, RH, RHinv, b0, prior, under


@_jit
def _tree_offsets(v, order, up, joint_bone, X):
    """``X`` (J, 3) = R v: every joint's offset from the root, summing bone vectors v (J-1, 3) along
    the tree from the root (``order`` root first, ``up`` the parents, ``joint_bone`` the bone ending
    at each joint)."""
    root = order[0]
    for a in range(3):
        X[root, a] = 0.0
    for t in range(1, X.shape[0]):
        j = order[t]
        k = joint_bone[j]
        for a in range(3):
            X[j, a] = X[up[j], a] + v[k, a]


@_jit
def _frame_joints(Xhat, H, RHinv, b, order, up, joint_bone, X):
    r"""Joints for bone vectors ``b`` (J-1, 3) with the optimal root of Eq. (7):
    :math:`X = x_0 + R b`, :math:`x_0 = (\sum_i H_i)^{-1} \sum_i H_i (\hat X_i - (R b)_i)`.
    ``X`` (J, 3) is overwritten."""
    J = Xhat.shape[0]
    _tree_offsets(b, order, up, joint_bone, X)
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for j in range(J):
        e0 = Xhat[j, 0] - X[j, 0]
        e1 = Xhat[j, 1] - X[j, 1]
        e2 = Xhat[j, 2] - X[j, 2]
        s0 += H[j, 0, 0] * e0 + H[j, 0, 1] * e1 + H[j, 0, 2] * e2
        s1 += H[j, 1, 0] * e0 + H[j, 1, 1] * e1 + H[j, 1, 2] * e2
        s2 += H[j, 2, 0] * e0 + H[j, 2, 1] * e1 + H[j, 2, 2] * e2
    r0 = RHinv[0, 0] * s0 + RHinv[0, 1] * s1 + RHinv[0, 2] * s2
    r1 = RHinv[1, 0] * s0 + RHinv[1, 1] * s1 + RHinv[1, 2] * s2
    r2 = RHinv[2, 0] * s0 + RHinv[2, 1] * s1 + RHinv[2, 2] * s2
    for j in range(J):
        X[j, 0] += r0
        X[j, 1] += r1
        X[j, 2] += r2


@_jit
def joints_from_bones(Xhat, H, RHinv, b, order, up, joint_bone):
    """:func:`_frame_joints` for every frame: (F, J, 3) from bone vectors (F, J-1, 3)."""
    F, J = Xhat.shape[0], Xhat.shape[1]
    X = np.empty((F, J, 3))
    for f in range(F):
        _frame_joints(Xhat[f], H[f], RHinv[f], b[f], order, up, joint_bone, X[f])
    return X


@_jit
def _frame_hessian_apply(H, RHinv, v, order, up, joint_bone, X, out):
    r""":math:`A v` for one frame's bone vectors v (J-1, 3), through the root map (Eq. 8):
    :math:`X = R v` along the tree, :math:`r = -(\sum_i H_i)^{-1} \sum_i H_i X_i`,
    :math:`A v = 2 R^T H (1 r + X)`; :math:`R^T` sums each joint's term over the subtree a bone
    carries (leaves first). ``X`` (J, 3) is scratch, ``out`` (J-1, 3) is overwritten."""
    J = H.shape[0]
    _tree_offsets(v, order, up, joint_bone, X)
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for j in range(J):
        s0 += H[j, 0, 0] * X[j, 0] + H[j, 0, 1] * X[j, 1] + H[j, 0, 2] * X[j, 2]
        s1 += H[j, 1, 0] * X[j, 0] + H[j, 1, 1] * X[j, 1] + H[j, 1, 2] * X[j, 2]
        s2 += H[j, 2, 0] * X[j, 0] + H[j, 2, 1] * X[j, 1] + H[j, 2, 2] * X[j, 2]
    r0 = -(RHinv[0, 0] * s0 + RHinv[0, 1] * s1 + RHinv[0, 2] * s2)
    r1 = -(RHinv[1, 0] * s0 + RHinv[1, 1] * s1 + RHinv[1, 2] * s2)
    r2 = -(RHinv[2, 0] * s0 + RHinv[2, 1] * s1 + RHinv[2, 2] * s2)
    for j in range(J):                                   # X <- H (1 r + X), 2x: the gradient's factor
        e0, e1, e2 = X[j, 0] + r0, X[j, 1] + r1, X[j, 2] + r2
        X[j, 0] = 2.0 * (H[j, 0, 0] * e0 + H[j, 0, 1] * e1 + H[j, 0, 2] * e2)
        X[j, 1] = 2.0 * (H[j, 1, 0] * e0 + H[j, 1, 1] * e1 + H[j, 1, 2] * e2)
        X[j, 2] = 2.0 * (H[j, 2, 0] * e0 + H[j, 2, 1] * e1 + H[j, 2, 2] * e2)
    for t in range(J - 1, 0, -1):                        # subtree sums, leaves first
        j = order[t]
        k = joint_bone[j]
        for a in range(3):
            out[k, a] = X[j, a]
            X[up[j], a] += X[j, a]


@_jit
def tree_hessian_apply(H, RHinv, V, order, up, joint_bone):
    """:math:`A V` per frame for bone vectors V (F, J-1, 3) (see :func:`_frame_hessian_apply`)."""
    F, J = H.shape[0], H.shape[1]
    out = np.empty(V.shape)
    X = np.empty((J, 3))
    for f in range(F):
        _frame_hessian_apply(H[f], RHinv[f], V[f], order, up, joint_bone, X, out[f])
    return out


# ----------------------------------------------------------------------------------------------
# The Lagrangian's Hessian in joint coordinates, factorised along the tree (newton, its hard case)
# ----------------------------------------------------------------------------------------------
@_jit
def _factor_frame(Hf, lam, child, parent, order, up, D, Dinv, lamj):
    """:func:`tree_factor` for one frame: ``Dinv`` (J, 3, 3) and ``lamj`` (J,) are overwritten, ``D`` is
    scratch; returns whether M is positive definite."""
    J = Hf.shape[0]
    for j in range(J):
        lamj[j] = 0.0
        for a in range(3):
            for c in range(3):
                D[j, a, c] = Hf[j, a, c]
    for k in range(child.shape[0]):
        lk = lam[k]
        lamj[child[k]] = lk
        for a in range(3):
            D[child[k], a, a] += lk
            D[parent[k], a, a] += lk
    good = True
    for t in range(J - 1, -1, -1):
        j = order[t]
        P = D[j]
        det = _inv3(P, Dinv[j])
        if not (P[0, 0] > 0 and P[0, 0] * P[1, 1] - P[0, 1] * P[1, 0] > 0 and det > 0):
            good = False
        if t:
            l2 = lamj[j] * lamj[j]
            p = up[j]
            for a in range(3):
                for c in range(3):
                    D[p, a, c] -= l2 * Dinv[j, a, c]
    return good


@_jit
def tree_factor(H, frames, lam, child, parent, order, up):
    r"""Per row r, the factorisation :math:`M = L D L^T` of
    :math:`M = \mathrm{blockdiag}(H_i) + (S^T \Lambda S) \otimes I_3` for the frame ``frames[r]`` of
    ``H`` (F, J, 3, 3) and multipliers ``lam[r]`` (J-1,), eliminating joints from the leaves to the root
    (``order`` reversed): each pivot :math:`D_i` is a 3x3 Schur complement, its parent's pivot
    receives :math:`-\lambda_i^2 D_i^{-1}`.

    Returns the inverse pivots (n, J, 3, 3), every joint's multiplier (that of the bone ending
    there, 0 at the root; (n, J)) and, per row, whether every pivot passes Sylvester's criterion
    (M positive definite)."""
    n = frames.shape[0]
    J = H.shape[1]
    Dinv = np.empty((n, J, 3, 3))
    lamj = np.zeros((n, J))
    ok = np.ones(n, dtype=np.bool_)
    D = np.empty((J, 3, 3))
    for r in range(n):
        ok[r] = _factor_frame(H[frames[r]], lam[r], child, parent, order, up, D, Dinv[r], lamj[r])
    return Dinv, lamj, ok


@_jit
def _tree_forward(Dinv, lamj, order, up, z):
    """:math:`L^{-1} z` in place, for one row: ``z`` (J, 3, k), children folded into their parents."""
    J, k = z.shape[0], z.shape[2]
    for t in range(J - 1, 0, -1):
        j = order[t]
        p = up[j]
        l = lamj[j]
        for c in range(k):
            z0, z1, z2 = z[j, 0, c], z[j, 1, c], z[j, 2, c]
            for a in range(3):
                z[p, a, c] += l * (Dinv[j, a, 0] * z0 + Dinv[j, a, 1] * z1 + Dinv[j, a, 2] * z2)


@_jit
def _tree_back(Dinv, lamj, order, up, z, X):
    """Back substitution, root first: ``X`` (J, 3, k) from the forward-reduced ``z`` (J, 3, k) of one row."""
    J, k = z.shape[0], z.shape[2]
    for t in range(J):
        j = order[t]
        for c in range(k):
            if t:
                p = up[j]
                l = lamj[j]
                s0, s1, s2 = z[j, 0, c] + l * X[p, 0, c], z[j, 1, c] + l * X[p, 1, c], z[j, 2, c] + l * X[p, 2, c]
            else:
                s0, s1, s2 = z[j, 0, c], z[j, 1, c], z[j, 2, c]
            for a in range(3):
                X[j, a, c] = Dinv[j, a, 0] * s0 + Dinv[j, a, 1] * s1 + Dinv[j, a, 2] * s2


@_jit
def tree_solve(Dinv, lamj, R, order, up):
    """Solve :math:`M X = R` per row with the factorisation of :func:`tree_factor`: R (n, J, 3, k) -> X."""
    n, J, _, k = R.shape
    X = np.empty(R.shape)
    z = np.empty((J, 3, k))
    for r in range(n):
        z[:] = R[r]
        _tree_forward(Dinv[r], lamj[r], order, up, z)
        _tree_back(Dinv[r], lamj[r], order, up, z, X[r])
    return X


@_jit
def _quadratic_form_frame(Dinv, lamj, order, up, z, w, out):
    """:func:`tree_quadratic_form` for one row: ``z`` (J, 3, k) holds R and is overwritten, ``w`` (3, k) is
    scratch, ``out`` (k, k) is overwritten."""
    J, k = z.shape[0], z.shape[2]
    _tree_forward(Dinv, lamj, order, up, z)
    out[:] = 0.0
    for j in range(J):
        for a in range(3):
            for c in range(k):
                w[a, c] = Dinv[j, a, 0] * z[j, 0, c] + Dinv[j, a, 1] * z[j, 1, c] + Dinv[j, a, 2] * z[j, 2, c]
        for c in range(k):
            for d in range(k):
                out[c, d] += z[j, 0, c] * w[0, d] + z[j, 1, c] * w[1, d] + z[j, 2, c] * w[2, d]


@_jit
def tree_quadratic_form(Dinv, lamj, R, order, up):
    r""":math:`R^T M^{-1} R = (L^{-1}R)^T D^{-1} (L^{-1}R)` per row: R (n, J, 3, k) -> (n, k, k)."""
    n, J, _, k = R.shape
    out = np.empty((n, k, k))
    z = np.empty((J, 3, k))
    w = np.empty((3, k))
    for r in range(n):
        z[:] = R[r]
        _quadratic_form_frame(Dinv[r], lamj[r], order, up, z, w, out[r])
    return out


@_jit
def _all_finite(v):
    """Whether every entry of the array v is finite."""
    for x in v.ravel():
        if not np.isfinite(x):
            return False
    return True


@_jit
def _newton_matrix(Dinv, lamj, b, child, parent, order, up, sub_ptr, sub_idx, z, w, N):
    r"""The dual's Newton matrix of one frame, :math:`4 D_b^T (A + 2\Lambda)^{-1} D_b = 2 R^T M^{-1} R` with
    :math:`R = S^T D_b` (column j: :math:`b_j` at the bone's child, :math:`-b_j` at its parent), as
    :func:`_quadratic_form_frame` but over the non-zeros only: after the forward pass column j is non-zero
    exactly on the path from its child to the root, so joint i contributes to the entries of the bones of
    its subtree (``sub_ptr``, ``sub_idx``: :attr:`Tree.subtree_bones`). ``z`` (J, 3, J-1) and ``w``
    (3, J-1) are scratch; ``N`` (J-1, J-1) is overwritten."""
    J = z.shape[0]
    nb = child.shape[0]
    for j in range(J):
        for q in range(sub_ptr[j], sub_ptr[j + 1]):
            c = sub_idx[q]
            for a in range(3):
                z[j, a, c] = 0.0
    for k in range(nb):
        for a in range(3):
            z[child[k], a, k] = b[k, a]
            z[parent[k], a, k] = -b[k, a]
    for t in range(J - 1, 0, -1):                                # forward pass, over the subtree's columns
        j = order[t]
        p = up[j]
        l = lamj[j]
        for q in range(sub_ptr[j], sub_ptr[j + 1]):
            c = sub_idx[q]
            z0, z1, z2 = z[j, 0, c], z[j, 1, c], z[j, 2, c]
            for a in range(3):
                z[p, a, c] += l * (Dinv[j, a, 0] * z0 + Dinv[j, a, 1] * z1 + Dinv[j, a, 2] * z2)
    for c in range(nb):
        for d in range(nb):
            N[c, d] = 0.0
    for j in range(J):
        lo, hi = sub_ptr[j], sub_ptr[j + 1]
        for q in range(lo, hi):
            c = sub_idx[q]
            for a in range(3):
                w[a, c] = Dinv[j, a, 0] * z[j, 0, c] + Dinv[j, a, 1] * z[j, 1, c] + Dinv[j, a, 2] * z[j, 2, c]
        for q in range(lo, hi):
            c = sub_idx[q]
            for r in range(lo, hi):
                d = sub_idx[r]
                N[c, d] += 2.0 * (z[j, 0, c] * w[0, d] + z[j, 1, c] * w[1, d] + z[j, 2, c] * w[2, d])


@_jit
def _primal_frame(Hf, Xhat, fmin, lam, L2, Dinv, lamj, child, parent, order, up, z, X, b):
    r"""At multipliers ``lam`` of one frame (factorised: ``Dinv``, ``lamj``): the joints X (J, 3) solving
    :math:`M X = H \hat X`, the bone vectors b (J-1, 3), and the dual value
    :math:`\varphi = f(X) + \sum_j \lambda_j (\|b_j\|^2 - L_j)` (returned); ``z`` (J, 3, 1) is scratch."""
    J = Hf.shape[0]
    for j in range(J):
        for a in range(3):
            z[j, a, 0] = Hf[j, a, 0] * Xhat[j, 0] + Hf[j, a, 1] * Xhat[j, 1] + Hf[j, a, 2] * Xhat[j, 2]
    _tree_forward(Dinv, lamj, order, up, z)
    Xk = X.reshape((J, 3, 1))
    _tree_back(Dinv, lamj, order, up, z, Xk)
    f = fmin
    for j in range(J):
        e0, e1, e2 = X[j, 0] - Xhat[j, 0], X[j, 1] - Xhat[j, 1], X[j, 2] - Xhat[j, 2]
        f += (e0 * (Hf[j, 0, 0] * e0 + Hf[j, 0, 1] * e1 + Hf[j, 0, 2] * e2)
              + e1 * (Hf[j, 1, 0] * e0 + Hf[j, 1, 1] * e1 + Hf[j, 1, 2] * e2)
              + e2 * (Hf[j, 2, 0] * e0 + Hf[j, 2, 1] * e1 + Hf[j, 2, 2] * e2))
    g = 0.0
    for k in range(child.shape[0]):
        sq = 0.0
        for a in range(3):
            b[k, a] = X[child[k], a] - X[parent[k], a]
            sq += b[k, a] * b[k, a]
        g += lam[k] * (sq - L2[k])
    return f + g


@_jit
def dual_newton(H, Xhat, fmin, L2, tol, max_iterations, handoff, n_halvings, child, parent, order, up, sub_ptr,
                sub_idx):
    r"""Damped Newton on the Lagrangian dual of Eq. (8)-(11), one frame at a time (``newton``; see
    :mod:`st_opt.solvers.dual_newton`): from :math:`\lambda = 0`, the direction solves
    :math:`4 D_b^T (A + 2\Lambda)^{-1} D_b\,\delta = \|b\|^2 - L` with
    :math:`D_b^T (A + 2\Lambda)^{-1} D_b = \tfrac12 R^T M^{-1} R`, :math:`R = S^T D_b`; the step is the
    largest of 1, 1/2, ..., :math:`2^{-n_{halvings}}` that keeps M positive definite and does not lower
    :math:`\varphi` (by more than 1e-13 of it). Stops when every :math:`|\|b_j\|^2 - L_j| \le` tol
    :math:`L_j` (converged), when no step is accepted (stuck), after ``handoff`` iterations (handed,
    when ``handoff`` < ``max_iterations``) or at ``max_iterations``.

    H (F, J, 3, 3), Xhat (F, J, 3), fmin (F,), L2 (F, J-1) squared lengths. Returns
    ``lam, b, X, phi, converged, stuck, iterations, handed``."""
    F, J = H.shape[0], H.shape[1]
    nb = child.shape[0]
    lam_out = np.zeros((F, nb))
    b_out = np.empty((F, nb, 3))
    X_out = np.empty((F, J, 3))
    phi_out = np.empty(F)
    converged = np.zeros(F, dtype=np.bool_)
    stuck = np.zeros(F, dtype=np.bool_)
    handed = np.zeros(F, dtype=np.bool_)
    iterations = np.zeros(F, dtype=np.int64)
    D = np.empty((J, 3, 3))
    Dinv = np.empty((J, 3, 3))
    Dinv_t = np.empty((J, 3, 3))
    lamj = np.empty(J)
    lamj_t = np.empty(J)
    z = np.empty((J, 3, 1))
    R = np.empty((J, 3, nb))
    w = np.empty((3, nb))
    N = np.empty((nb, nb))
    Nlu = np.empty((nb, nb))
    grad = np.empty(nb)
    delta = np.empty(nb)
    trial = np.empty(nb)
    Xt = np.empty((J, 3))
    bt = np.empty((nb, 3))
    limit = min(handoff, max_iterations)
    for f in range(F):
        lam = lam_out[f]
        b = b_out[f]
        X = X_out[f]
        _factor_frame(H[f], lam, child, parent, order, up, D, Dinv, lamj)
        phi = _primal_frame(H[f], Xhat[f], fmin[f], lam, L2[f], Dinv, lamj, child, parent, order, up, z, X, b)
        it = 0
        while True:
            worst = 0.0
            for k in range(nb):
                grad[k] = b[k, 0] * b[k, 0] + b[k, 1] * b[k, 1] + b[k, 2] * b[k, 2] - L2[f, k]   # Eq. (11)
                e = np.abs(grad[k]) / L2[f, k]
                if e > worst or e != e:
                    worst = e
            if worst <= tol:
                converged[f] = True
                break
            if it >= limit and limit < max_iterations:
                handed[f] = True
                break
            if it >= max_iterations:
                break
            _newton_matrix(Dinv, lamj, b, child, parent, order, up, sub_ptr, sub_idx, R, w, N)
            Nlu[:] = N
            _lu_solve(Nlu, grad, delta)
            if not _all_finite(delta):              # singular (a bone of length 0): a slightly damped system
                big = 0.0
                for c in range(nb):
                    big = max(big, np.abs(N[c, c]))
                Nlu[:] = N
                for c in range(nb):
                    Nlu[c, c] += 1e-12 * big
                _lu_solve(Nlu, grad, delta)
            step = 1.0
            accepted = False
            for _ in range(n_halvings + 1):
                for k in range(nb):
                    trial[k] = lam[k] + step * delta[k]
                if _factor_frame(H[f], trial, child, parent, order, up, D, Dinv_t, lamj_t):
                    phit = _primal_frame(H[f], Xhat[f], fmin[f], trial, L2[f], Dinv_t, lamj_t, child, parent, order,
                                         up, z, Xt, bt)
                    if np.isfinite(phit) and phit >= phi - 1e-13 * np.abs(phi):
                        accepted = True
                        break
                step *= 0.5
            it += 1
            if not accepted:
                stuck[f] = True                               # no step of 2^-n_halvings or more: the boundary
                break
            lam[:] = trial
            b[:] = bt
            X[:] = Xt
            phi = phit
            Dinv[:] = Dinv_t
            lamj[:] = lamj_t
        phi_out[f] = phi
        iterations[f] = it
    return lam_out, b_out, X_out, phi_out, converged, stuck, iterations, handed


@_jit
def _pivot(M, k):
    """Partial pivoting: the row r >= k with the largest |M[r, k]|, and that value."""
    p = k
    big = np.abs(M[k, k])
    for r in range(k + 1, M.shape[0]):
        if np.abs(M[r, k]) > big:
            big = np.abs(M[r, k])
            p = r
    return p, big


@_jit
def _inverse_small(E, out):
    """Inverse of a small dense matrix by Gauss-Jordan elimination with partial pivoting (E is
    overwritten); returns False when a pivot is zero or not finite."""
    n = E.shape[0]
    for r in range(n):
        for c in range(n):
            out[r, c] = 1.0 if r == c else 0.0
    for k in range(n):
        p, big = _pivot(E, k)
        if not (big > 0.0 and np.isfinite(big)):
            return False
        if p != k:
            for c in range(n):
                E[k, c], E[p, c] = E[p, c], E[k, c]
                out[k, c], out[p, c] = out[p, c], out[k, c]
        d = 1.0 / E[k, k]
        for c in range(n):
            E[k, c] *= d
            out[k, c] *= d
        for r in range(n):
            if r != k:
                g = E[r, k]
                if g != 0.0:
                    for c in range(n):
                        E[r, c] -= g * E[k, c]
                        out[r, c] -= g * out[k, c]
    return True


@_jit
def _kkt_step_tree(Hf, X, lam, L2, child, parent, order, up, joint_bone, D, r, Einv, rhs, dX, dlam, E, b, rho, h):
    r"""One Newton step on the KKT system of Eq. (8)-(9) in joint coordinates, solved along the tree.

    With :math:`\rho = H(X - \hat X) + \sum_j \lambda_j (e_{c_j} - e_{p_j}) b_j` (half the Lagrangian's
    gradient; ``rho`` holds it on entry) and :math:`h_j = \|b_j\|^2 - L_j`, it solves
    :math:`M\,dX + G^T d\lambda = -\rho`, :math:`G\,dX = -h/2` (G's row j: :math:`b_j^T` at the bone's
    child, :math:`-b_j^T` at its parent). Eliminating every joint with its bone's multiplier (a 4x4
    pivot :math:`[[D_c, b_j], [b_j^T, 0]]`) from the leaves to the root creates no fill: each parent's
    3x3 block receives :math:`-C^T E^{-1} C`, :math:`C = [[-\lambda_j I], [-b_j^T]]`. Returns False when
    a pivot is singular (the caller then solves the dense system); ``dX`` (J, 3) and ``dlam`` (J-1,) are
    overwritten."""
    J = Hf.shape[0]
    for j in range(J):
        for a in range(3):
            r[j, a] = -rho[j, a]
            for c in range(3):
                D[j, a, c] = Hf[j, a, c]
    for k in range(child.shape[0]):
        for a in range(3):
            D[child[k], a, a] += lam[k]
            D[parent[k], a, a] += lam[k]
    CE = np.empty((3, 4))
    for t in range(J - 1, 0, -1):                                # leaves first
        j = order[t]
        k = joint_bone[j]
        p = up[j]
        for a in range(3):
            for c in range(3):
                E[a, c] = D[j, a, c]
            E[a, 3] = b[k, a]
            E[3, a] = b[k, a]
            rhs[j, a] = r[j, a]
        E[3, 3] = 0.0
        rhs[j, 3] = -0.5 * h[k]
        if not _inverse_small(E, Einv[j]):
            return False
        l = lam[k]
        # C^T E^-1, C = [[-l I], [-b^T]]: row a of C^T is (-l e_a, -b_a)
        for a in range(3):
            for c in range(4):
                CE[a, c] = -l * Einv[j, a, c] - b[k, a] * Einv[j, 3, c]
        for a in range(3):
            s = 0.0
            for c in range(4):
                s += CE[a, c] * rhs[j, c]
            r[p, a] -= s
            for c in range(3):
                D[p, a, c] -= -l * CE[a, c] - CE[a, 3] * b[k, c]
    root = order[0]
    for a in range(3):
        for c in range(3):
            E[a, c] = D[root, a, c]
    R3 = np.empty((3, 3))
    if not _inverse_small(E[:3, :3], R3):
        return False
    for a in range(3):
        dX[root, a] = R3[a, 0] * r[root, 0] + R3[a, 1] * r[root, 1] + R3[a, 2] * r[root, 2]
    for t in range(1, J):                                        # back substitution, root first
        j = order[t]
        k = joint_bone[j]
        p = up[j]
        l = lam[k]
        v0 = rhs[j, 0] + l * dX[p, 0]
        v1 = rhs[j, 1] + l * dX[p, 1]
        v2 = rhs[j, 2] + l * dX[p, 2]
        v3 = rhs[j, 3] + b[k, 0] * dX[p, 0] + b[k, 1] * dX[p, 1] + b[k, 2] * dX[p, 2]
        for a in range(3):
            dX[j, a] = Einv[j, a, 0] * v0 + Einv[j, a, 1] * v1 + Einv[j, a, 2] * v2 + Einv[j, a, 3] * v3
        dlam[k] = Einv[j, 3, 0] * v0 + Einv[j, 3, 1] * v1 + Einv[j, 3, 2] * v2 + Einv[j, 3, 3] * v3
    return True


@_jit
def _kkt_residuals(Hf, Xhat, X, lam, L2, child, parent, b, rho, h):
    """``b`` (bones of X), ``rho`` (half the Lagrangian's gradient in joint coordinates) and ``h``
    (``|b|^2 - L``) at (X, lam), overwritten."""
    J = Hf.shape[0]
    for j in range(J):
        e0, e1, e2 = X[j, 0] - Xhat[j, 0], X[j, 1] - Xhat[j, 1], X[j, 2] - Xhat[j, 2]
        for a in range(3):
            rho[j, a] = Hf[j, a, 0] * e0 + Hf[j, a, 1] * e1 + Hf[j, a, 2] * e2
    for k in range(child.shape[0]):
        sq = 0.0
        for a in range(3):
            b[k, a] = X[child[k], a] - X[parent[k], a]
            sq += b[k, a] * b[k, a]
            rho[child[k], a] += lam[k] * b[k, a]
            rho[parent[k], a] -= lam[k] * b[k, a]
        h[k] = sq - L2[k]


@_jit
def _kkt_step_residual(Hf, lam, child, parent, b, rho, h, dX, dlam, r):
    r"""The relative residual of a step (dX, dlam) of :func:`_kkt_step_tree` in the full system,
    :math:`M\,dX + G^T d\lambda + \rho` and :math:`G\,dX + h/2`, each over the largest magnitude of the terms
    it sums (rounding is relative to those, not to the residual); ``r`` (J, 3) is scratch."""
    J = Hf.shape[0]
    scale = 0.0
    for j in range(J):
        for a in range(3):
            v = rho[j, a]
            m = np.abs(rho[j, a])
            for c in range(3):
                v += Hf[j, a, c] * dX[j, c]
                m += np.abs(Hf[j, a, c] * dX[j, c])
            r[j, a] = v
            scale = max(scale, m)
    cres = 0.0
    cscale = 0.0
    for k in range(child.shape[0]):
        c, p = child[k], parent[k]
        g = 0.0
        m = np.abs(h[k])
        for a in range(3):
            u = lam[k] * (dX[c, a] - dX[p, a]) + dlam[k] * b[k, a]
            r[c, a] += u
            r[p, a] -= u
            scale = max(scale, np.abs(lam[k]) * (np.abs(dX[c, a]) + np.abs(dX[p, a])) + np.abs(dlam[k] * b[k, a]))
            g += b[k, a] * (dX[c, a] - dX[p, a])
            m += np.abs(b[k, a]) * (np.abs(dX[c, a]) + np.abs(dX[p, a]))
        cres = max(cres, np.abs(g + 0.5 * h[k]))
        cscale = max(cscale, m)
    res = cres / (cscale + 1e-300)
    for j in range(J):
        for a in range(3):
            res = max(res, np.abs(r[j, a]) / (scale + 1e-300))
    return res


@_jit
def kkt_polish(H, Xhat, RHinv, frames, b0, lam0, L2, steps, tol, child, parent, order, up, joint_bone):
    r"""Newton's method on the KKT system of Eq. (8)-(9) from (b0, lam0), per row, in joint coordinates
    (the root free; its optimality is one of the equations), each step solved along the tree
    (:func:`_kkt_step_tree`). Row r is frame ``frames[r]`` of H (F, J, 3, 3), Xhat (F, J, 3), RHinv (F, 3, 3);
    b0 (n, J-1, 3) and lam0, L2 (n, J-1).

    Stops a row when its relative feasibility is at most ``tol`` after a bone step of at most 1e-8 of the
    RMS bone length (quadratic convergence: the point is then exact to rounding), or after ``steps``.
    Returns the polished bone vectors and multipliers, per row ``ok`` (every step finite, not diverging:
    a bone still off by 100% after 6 steps) and ``singular`` (a pivot of the tree elimination was singular,
    or the step's residual in the full system exceeded 1e-8 of its scale: the row is left to the dense
    solve)."""
    n = frames.shape[0]
    J = H.shape[1]
    nb = child.shape[0]
    b_out = np.empty((n, nb, 3))
    lam_out = np.empty((n, nb))
    ok = np.ones(n, dtype=np.bool_)
    singular = np.zeros(n, dtype=np.bool_)
    X = np.empty((J, 3))
    D = np.empty((J, 3, 3))
    r = np.empty((J, 3))
    Einv = np.empty((J, 4, 4))
    rhs = np.empty((J, 4))
    dX = np.empty((J, 3))
    dlam = np.empty(nb)
    E = np.empty((4, 4))
    b = np.empty((nb, 3))
    rho = np.empty((J, 3))
    h = np.empty(nb)
    lam = np.empty(nb)
    for q in range(n):
        f = frames[q]
        Hf = H[f]
        _frame_joints(Xhat[f], Hf, RHinv[f], b0[q], order, up, joint_bone, X)
        lam[:] = lam0[q]
        sb = 0.0
        for k in range(nb):
            sb += L2[q, k]
        sb = np.sqrt(sb / nb)
        good = _all_finite(X) and _all_finite(lam)
        for it in range(steps):
            if not good:
                break
            _kkt_residuals(Hf, Xhat[f], X, lam, L2[q], child, parent, b, rho, h)
            if not (_kkt_step_tree(Hf, X, lam, L2[q], child, parent, order, up, joint_bone, D, r, Einv, rhs, dX,
                                   dlam, E, b, rho, h)
                    and _kkt_step_residual(Hf, lam, child, parent, b, rho, h, dX, dlam, r) <= 1e-8):
                singular[q] = True
                good = False
                break
            step = 0.0
            for k in range(nb):
                for a in range(3):
                    step = max(step, np.abs(dX[child[k], a] - dX[parent[k], a]))
            for j in range(J):
                for a in range(3):
                    X[j, a] += dX[j, a]
            for k in range(nb):
                lam[k] += dlam[k]
            feas = 0.0
            for k in range(nb):
                sq = 0.0
                for a in range(3):
                    d = X[child[k], a] - X[parent[k], a]
                    sq += d * d
                e = np.abs(sq - L2[q, k]) / L2[q, k]
                if e > feas or e != e:
                    feas = e
            if feas <= tol and step <= 1e-8 * sb:
                break
            if not (feas <= 1.0) and it >= 5:                    # a bone still off by 100% after 6 steps
                good = False
                break
        for k in range(nb):
            for a in range(3):
                b_out[q, k, a] = X[child[k], a] - X[parent[k], a] if good else np.nan
            lam_out[q, k] = lam[k] if good else np.nan
        ok[q] = good
    return b_out, lam_out, ok, singular


@_jit
def _rounding_margin_frame(Hf, Xhat, fmin, X, lam, L2, child, parent):
    """:func:`st_opt.solvers._hard_case.rounding_margin` of one frame at joints X (J, 3)."""
    u = 0.5 * np.finfo(np.float64).eps
    quad_abs = 0.0
    quad = 0.0
    for j in range(Hf.shape[0]):
        e0, e1, e2 = X[j, 0] - Xhat[j, 0], X[j, 1] - Xhat[j, 1], X[j, 2] - Xhat[j, 2]
        for a in range(3):
            ea = e0 if a == 0 else (e1 if a == 1 else e2)
            quad_abs += np.abs(ea) * (np.abs(Hf[j, a, 0]) * np.abs(e0) + np.abs(Hf[j, a, 1]) * np.abs(e1)
                                      + np.abs(Hf[j, a, 2]) * np.abs(e2))
            quad += ea * (Hf[j, a, 0] * e0 + Hf[j, a, 1] * e1 + Hf[j, a, 2] * e2)
    s_len = 0.0
    s_res = 0.0
    for k in range(child.shape[0]):
        sq = 0.0
        for a in range(3):
            d = X[child[k], a] - X[parent[k], a]
            sq += d * d
        al = np.abs(lam[k])
        s_len += al * (sq + L2[k])
        s_res += al * np.abs(sq - L2[k])
    return 8 * u * quad_abs + 4 * u * s_len + 64 * u * (np.abs(fmin) + np.abs(quad) + s_res)


@_jit
def rounding_margins(H, Xhat, fmin, frames, X, lam, L2, child, parent):
    """:func:`_rounding_margin_frame` per row r (frame ``frames[r]``; X (n, J, 3), lam and L2 (n, J-1))."""
    n = frames.shape[0]
    out = np.empty(n)
    for r in range(n):
        f = frames[r]
        out[r] = _rounding_margin_frame(H[f], Xhat[f], fmin[f], X[r], lam[r], L2[r], child, parent)
    return out


@_jit
def dual_bounds(H, Xhat, fmin, frames, lam, L2, child, parent, order, up):
    r"""Valid values of the dual function at multipliers ``lam[r]`` of frame ``frames[r]``
    (:func:`st_opt.solvers._hard_case.dual_bound` states the bound): the factorisation, the primal
    :math:`\tilde X`, :math:`l(\tilde X, \lambda)`, the residual :math:`\rho = M \tilde X - H \hat X` and
    :math:`l - 2\max(\rho^T M^{-1} \rho, 0) -` the rounding margin; -inf where M is not positive definite
    or the value is not finite. Shape (n,)."""
    n = frames.shape[0]
    J = H.shape[1]
    nb = child.shape[0]
    out = np.empty(n)
    D = np.empty((J, 3, 3))
    Dinv = np.empty((J, 3, 3))
    lamj = np.empty(J)
    z = np.empty((J, 3, 1))
    X = np.empty((J, 3))
    b = np.empty((nb, 3))
    w = np.empty((3, 1))
    corr = np.empty((1, 1))
    for r in range(n):
        f = frames[r]
        Hf = H[f]
        if not _factor_frame(Hf, lam[r], child, parent, order, up, D, Dinv, lamj):
            out[r] = -np.inf
            continue
        Xf = Xhat[f]
        value = _primal_frame(Hf, Xf, fmin[f], lam[r], L2[r], Dinv, lamj, child, parent, order, up, z, X, b)
        for j in range(J):
            e0, e1, e2 = X[j, 0] - Xf[j, 0], X[j, 1] - Xf[j, 1], X[j, 2] - Xf[j, 2]
            for a in range(3):
                z[j, a, 0] = Hf[j, a, 0] * e0 + Hf[j, a, 1] * e1 + Hf[j, a, 2] * e2
        for k in range(nb):
            for a in range(3):
                v = lam[r, k] * b[k, a]
                z[child[k], a, 0] += v
                z[parent[k], a, 0] -= v
        _quadratic_form_frame(Dinv, lamj, order, up, z, w, corr)
        v = value - 2.0 * max(corr[0, 0], 0.0) - _rounding_margin_frame(Hf, Xf, fmin[f], X, lam[r], L2[r], child,
                                                                        parent)
        out[r] = v if np.isfinite(v) else -np.inf
    return out


@_jit
def _orthonormalise(V):
    """Modified Gram-Schmidt on the columns of V (n, k), in place (a column that vanishes stays 0)."""
    n, k = V.shape
    for c in range(k):
        for d in range(c):
            s = 0.0
            for i in range(n):
                s += V[i, d] * V[i, c]
            for i in range(n):
                V[i, c] -= s * V[i, d]
        s = 0.0
        for i in range(n):
            s += V[i, c] * V[i, c]
        s = np.sqrt(s)
        for i in range(n):
            V[i, c] = V[i, c] / s if s > 0 else 0.0


@_jit
def _symmetric_eigen(T, w, Y):
    """Eigenvalues w (ascending) and orthonormal eigenvectors Y (columns) of a small symmetric matrix T (k, k),
    by cyclic Jacobi rotations until the off-diagonal part is below 1e-15 of the matrix (T is overwritten)."""
    k = T.shape[0]
    for i in range(k):
        for j in range(k):
            Y[i, j] = 1.0 if i == j else 0.0
    scale = 0.0
    for i in range(k):
        for j in range(k):
            scale += T[i, j] * T[i, j]
    for _ in range(100):
        off = 0.0
        for i in range(k):
            for j in range(i + 1, k):
                off += T[i, j] * T[i, j]
        if not off > 1e-30 * scale:
            break
        for p in range(k):
            for q in range(p + 1, k):
                if T[p, q] == 0.0:
                    continue
                theta = (T[q, q] - T[p, p]) / (2.0 * T[p, q])
                t = (1.0 if theta >= 0 else -1.0) / (np.abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                sn = t * c
                for r in range(k):                              # columns p, q
                    a, b = T[r, p], T[r, q]
                    T[r, p], T[r, q] = c * a - sn * b, sn * a + c * b
                for r in range(k):                              # rows p, q
                    a, b = T[p, r], T[q, r]
                    T[p, r], T[q, r] = c * a - sn * b, sn * a + c * b
                for r in range(k):
                    a, b = Y[r, p], Y[r, q]
                    Y[r, p], Y[r, q] = c * a - sn * b, sn * a + c * b
    for i in range(k):
        w[i] = T[i, i]
    for i in range(k):                                          # sort ascending (selection), columns with them
        best = i
        for j in range(i + 1, k):
            if w[j] < w[best]:
                best = j
        if best != i:
            w[i], w[best] = w[best], w[i]
            for r in range(k):
                Y[r, i], Y[r, best] = Y[r, best], Y[r, i]


@_jit
def near_null_space(H, frames, lam, M, V0, iterations, child, parent, order, up):
    r"""The k smallest eigenpairs of :math:`M = A + 2\Lambda` (``M[r]`` dense, n = 3(J-1)), positive definite
    at ``lam[r]``, for frame ``frames[r]``: subspace iteration from ``V0`` (n, k) with
    :math:`M^{-1} = \tfrac12 S M_J^{-1} S^T` (the tree factorisation of :func:`tree_factor`), ``iterations``
    times, then Rayleigh-Ritz. Returns eigenvalues (m, k) ascending and orthonormal eigenvectors (m, n, k)."""
    m = frames.shape[0]
    n, k = V0.shape
    J = H.shape[1]
    nb = child.shape[0]
    w_out = np.empty((m, k))
    V_out = np.empty((m, n, k))
    D = np.empty((J, 3, 3))
    Dinv = np.empty((J, 3, 3))
    lamj = np.empty(J)
    z = np.empty((J, 3, k))
    X = np.empty((J, 3, k))
    V = np.empty((n, k))
    MV = np.empty((n, k))
    T = np.empty((k, k))
    Y = np.empty((k, k))
    for r in range(m):
        _factor_frame(H[frames[r]], lam[r], child, parent, order, up, D, Dinv, lamj)
        V[:] = V0
        _orthonormalise(V)
        _orthonormalise(V)
        for _ in range(iterations):
            z[:] = 0.0                                           # S^T V, joint coordinates
            for b in range(nb):
                for a in range(3):
                    for c in range(k):
                        z[child[b], a, c] += V[3 * b + a, c]
                        z[parent[b], a, c] -= V[3 * b + a, c]
            _tree_forward(Dinv, lamj, order, up, z)
            _tree_back(Dinv, lamj, order, up, z, X)
            for b in range(nb):                                  # 1/2 S X, bone coordinates
                for a in range(3):
                    for c in range(k):
                        V[3 * b + a, c] = 0.5 * (X[child[b], a, c] - X[parent[b], a, c])
            _orthonormalise(V)                                   # twice: the columns are nearly parallel
            _orthonormalise(V)
        Mr = M[r]
        for i in range(n):                                       # M V
            for c in range(k):
                acc = 0.0
                for q in range(n):
                    acc += Mr[i, q] * V[q, c]
                MV[i, c] = acc
        for c in range(k):                                       # T = V^T M V, symmetrised
            for d in range(c, k):
                acc = 0.0
                acc2 = 0.0
                for i in range(n):
                    acc += V[i, c] * MV[i, d]
                    acc2 += V[i, d] * MV[i, c]
                T[c, d] = T[d, c] = 0.5 * (acc + acc2)
        _symmetric_eigen(T, w_out[r], Y)
        for i in range(n):
            for c in range(k):
                acc = 0.0
                for d in range(k):
                    acc += V[i, d] * Y[d, c]
                V_out[r, i, c] = acc
    return w_out, V_out


@_jit
def quartic_minimisers(p, v, L2):
    r"""Real local minimisers z of :math:`\sum_j ((\|p_j + z v_j\|^2 - L_j)/L_j)^2` per row (p, v (m, J-1, 3),
    L2 (m, J-1)): the real roots of the derivative, a cubic (the eigenvalues of its companion matrix, real
    where the imaginary part is at most 1e-8 of max(1, |root|)), where the second derivative is >= 0.
    Shape (m, 3), NaN-padded."""
    m, nb = L2.shape
    out = np.full((m, 3), np.nan)
    comp = np.zeros((3, 3), dtype=np.complex128)
    for r in range(m):
        q4 = q3 = q2 = q1 = 0.0
        for j in range(nb):
            pp = pv = vv = 0.0
            for a in range(3):
                pp += p[r, j, a] * p[r, j, a]
                pv += p[r, j, a] * v[r, j, a]
                vv += v[r, j, a] * v[r, j, a]
            a0 = (pp - L2[r, j]) / L2[r, j]
            c = 2.0 * pv / L2[r, j]
            s = vv / L2[r, j]
            # (a + c z + s z^2)^2 = s^2 z^4 + 2cs z^3 + (c^2 + 2as) z^2 + 2ac z + a^2
            q4 += s * s
            q3 += 2.0 * c * s
            q2 += c * c + 2.0 * a0 * s
            q1 += 2.0 * a0 * c
        comp[:] = 0.0
        comp[0, 0] = -3.0 * q3 / (4.0 * q4)                     # monic cubic z^3 + d0 z^2 + d1 z + d2
        comp[0, 1] = -2.0 * q2 / (4.0 * q4)
        comp[0, 2] = -q1 / (4.0 * q4)
        comp[1, 0] = 1.0
        comp[2, 1] = 1.0
        roots = np.linalg.eigvals(comp)
        n = 0
        for i in range(3):
            z = roots[i]
            if np.abs(z.imag) <= 1e-8 * max(1.0, np.abs(z)):
                x = z.real
                if 12.0 * q4 * x * x + 6.0 * q3 * x + 2.0 * q2 >= 0:
                    out[r, n] = x
                    n += 1
    return out


@_jit
def dense_hessian(H, RHinv, child, order, up, nested):
    r"""The dense Hessian A of Eq. (8) per frame, shape (F, 3(J-1), 3(J-1)), in closed form: with the root
    eliminated (Eq. 7), :math:`A = 2 R^T (H - H \mathbf 1 (\sum_i H_i)^{-1} \mathbf 1^T H) R`, whose block
    (k, l) is :math:`2 (S_{k \cap l} - S_k (\sum_i H_i)^{-1} S_l)`, with :math:`S_k` the sum of :math:`H_i` over
    the joints bone k carries (its child's subtree) and :math:`S_{k \cap l}` the sum over the joints both carry:
    :math:`S_l` when l's child lies in k's subtree (``nested[k, l]``), :math:`S_k` when k's lies in l's, else 0.
    Blocks (l, k) are the transposes of blocks (k, l): A is symmetric to the last bit."""
    F, J = H.shape[0], H.shape[1]
    nb = child.shape[0]
    A = np.empty((F, 3 * nb, 3 * nb))
    S = np.empty((J, 3, 3))
    T = np.empty((3, 3))
    for f in range(F):
        for j in range(J):
            for a in range(3):
                for c in range(3):
                    S[j, a, c] = H[f, j, a, c]
        for t in range(J - 1, 0, -1):                           # subtree sums, leaves first
            j = order[t]
            p = up[j]
            for a in range(3):
                for c in range(3):
                    S[p, a, c] += S[j, a, c]
        R = RHinv[f]
        for k in range(nb):
            Sk = S[child[k]]
            for a in range(3):                                   # T = S_k (sum H)^-1
                for c in range(3):
                    T[a, c] = Sk[a, 0] * R[0, c] + Sk[a, 1] * R[1, c] + Sk[a, 2] * R[2, c]
            for l in range(k, nb):
                Sl = S[child[l]]
                rel = nested[k, l]
                for a in range(3):
                    for c in range(3):
                        v = -(T[a, 0] * Sl[0, c] + T[a, 1] * Sl[1, c] + T[a, 2] * Sl[2, c])
                        if rel == 1:
                            v += Sl[a, c]
                        elif rel == 2:
                            v += Sk[a, c]
                        A[f, 3 * k + a, 3 * l + c] = 2.0 * v
                        A[f, 3 * l + c, 3 * k + a] = 2.0 * v
    return A


# ----------------------------------------------------------------------------------------------
# Diagnostics
# ----------------------------------------------------------------------------------------------
@_jit
def _frame_objective(P, x, w, X, masked):
    r"""Eq. (4) for one frame, :math:`\sum_{i,k} w_{ik} \|x_{ik} (p_k^T \tilde X_i) - P_k^u \tilde X_i\|^2`,
    and the mean pixel distance :math:`\|r_{ik}\| / |p_k^T \tilde X_i|` over the observations with
    :math:`w_{ik} > 0`. With ``masked``, joints with a non-finite coordinate are left out of both
    (the objective is NaN when no joint is finite, the error NaN when nothing is seen)."""
    C, J = w.shape
    total = 0.0
    dist = 0.0
    seen = 0
    n_finite = 0
    for j in range(J):
        X0, X1, X2 = X[j, 0], X[j, 1], X[j, 2]
        if masked:
            if not (np.isfinite(X0) and np.isfinite(X1) and np.isfinite(X2)):
                continue
        n_finite += 1
        for k in range(C):
            h0 = P[k, 0, 0] * X0 + P[k, 0, 1] * X1 + P[k, 0, 2] * X2 + P[k, 0, 3]
            h1 = P[k, 1, 0] * X0 + P[k, 1, 1] * X1 + P[k, 1, 2] * X2 + P[k, 1, 3]
            h2 = P[k, 2, 0] * X0 + P[k, 2, 1] * X1 + P[k, 2, 2] * X2 + P[k, 2, 3]
            r0 = x[k, j, 0] * h2 - h0
            r1 = x[k, j, 1] * h2 - h1
            rr = r0 * r0 + r1 * r1
            total += w[k, j] * rr
            if w[k, j] > 0.0:
                dist += np.sqrt(rr) / np.abs(h2)
                seen += 1
    if masked and n_finite == 0:
        total = np.nan
    return total, dist / seen if seen > 0 else np.nan


@_jit
def algebraic_objective(P, x, w, X):
    """Eq. (4) per frame for joints X (F, J, 3), shape (F,) (non-finite joints propagate)."""
    F = X.shape[0]
    out = np.empty(F)
    for f in range(F):
        out[f] = _frame_objective(P[min(f, P.shape[0] - 1)], x[min(f, x.shape[0] - 1)],
                                  w[min(f, w.shape[0] - 1)], X[f], False)[0]
    return out


@_jit
def objective_and_reprojection(P, x, w, X):
    """Per frame, Eq. (4) and the mean re-projection error in pixels over the finite joints (see
    :func:`_frame_objective`): two arrays of shape (F,)."""
    F = X.shape[0]
    obj = np.empty(F)
    err = np.empty(F)
    for f in range(F):
        obj[f], err[f] = _frame_objective(P[min(f, P.shape[0] - 1)], x[min(f, x.shape[0] - 1)],
                                          w[min(f, w.shape[0] - 1)], X[f], True)
    return obj, err


@_jit
def behind_cameras(P, w, X):
    r"""Per frame, camera and joint (F, C, J): the camera observes the joint (``w > 0``) and the finite
    joint has a negative depth :math:`\mathrm{sign}(\det M_k)\,(P_k \tilde X)_3` (M_k the left 3x3 block of
    P_k, so that the sign of P_k does not matter)."""
    F, J = X.shape[0], X.shape[1]
    C = w.shape[1]
    out = np.zeros((F, C, J), dtype=np.bool_)
    sign = np.empty(C)
    last = -1
    for f in range(F):
        fp = min(f, P.shape[0] - 1)
        if fp != last:                                    # shared cameras: their signs once
            last = fp
            for k in range(C):
                d = _det3(P[fp, k])
                sign[k] = 1.0 if d > 0.0 else (-1.0 if d < 0.0 else 0.0)
        wf = w[min(f, w.shape[0] - 1)]
        for j in range(J):
            X0, X1, X2 = X[f, j, 0], X[f, j, 1], X[f, j, 2]
            if not (np.isfinite(X0) and np.isfinite(X1) and np.isfinite(X2)):
                continue
            for k in range(C):
                if wf[k, j] > 0.0:
                    depth = P[fp, k, 2, 0] * X0 + P[fp, k, 2, 1] * X1 + P[fp, k, 2, 2] * X2 + P[fp, k, 2, 3]
                    out[f, k, j] = depth * sign[k] < 0.0
    return out


@_jit
def solution_measures(P, x, w, X, L, child, parent):
    """The diagnostics' compiled measures of a solution in one call: per frame (F,), whether every joint is
    finite and in front of every camera that observes it (:func:`behind_cameras`), Eq. (4) and the
    re-projection error (:func:`objective_and_reprojection`), and the bone-length violation and distance
    (:func:`bone_length_violation`; zeros when ``child`` is empty)."""
    F, J, C = X.shape[0], X.shape[1], w.shape[1]
    behind = behind_cameras(P, w, X)
    clean = np.ones(F, dtype=np.bool_)
    for f in range(F):
        for j in range(J):
            if not (np.isfinite(X[f, j, 0]) and np.isfinite(X[f, j, 1]) and np.isfinite(X[f, j, 2])):
                clean[f] = False
            for k in range(C):
                if behind[f, k, j]:
                    clean[f] = False
    obj, err = objective_and_reprojection(P, x, w, X)
    feas, dist = bone_length_violation(X, L, child, parent)
    return clean, obj, err, feas, dist


@_jit
def bone_length_violation(X, L, child, parent):
    r"""Per frame, the largest ``| |x_child - x_parent| - L |`` over bones, and the largest first-order
    distance to a constraint :math:`|\,\|b\|^2 - L^2| / (2\sqrt2\,\|b\|)` (:math:`|c| / \|\nabla c\|_2`);
    NaN where any bone is NaN. Two arrays of shape (F,); ``L`` is (F, J-1) or (1, J-1)."""
    F = X.shape[0]
    out = np.empty(F)
    dist = np.empty(F)
    for f in range(F):
        Lf = L[min(f, L.shape[0] - 1)]
        worst = 0.0
        far = 0.0
        for k in range(child.shape[0]):
            d0 = X[f, child[k], 0] - X[f, parent[k], 0]
            d1 = X[f, child[k], 1] - X[f, parent[k], 1]
            d2 = X[f, child[k], 2] - X[f, parent[k], 2]
            sq = d0 * d0 + d1 * d1 + d2 * d2
            e = np.abs(np.sqrt(sq) - Lf[k])
            if e > worst or e != e:      # a NaN stays
                worst = e
            g = np.abs(sq - Lf[k] * Lf[k]) / (2.0 * np.sqrt(2.0 * sq))
            if g > far or g != g:
                far = g
        out[f] = worst
        dist[f] = far
    return out, dist


@_jit
def bone_kkt(H, RHinv, Xhat, b0, X, lam, use_lam, child, parent, order, up, joint_bone):
    r"""KKT residuals of joints X (F, J, 3) for the bone-length problem in reduced form (Eq. 8-9).

    With :math:`\nabla f = A (b - b_0)` and multipliers :math:`\lambda` (``lam`` (F, J-1) where
    ``use_lam``, else the least-squares ones :math:`-b_j^T \nabla_j f / (2\|b_j\|^2)`), the
    stationarity is :math:`\max(\|\nabla f + 2\lambda_j b_j\|_\infty, \|2\sum_i H_i (X_i - \hat X_i)\|_\infty)`
    (the second term checks the root) over :math:`\max(\|\nabla f\|_\infty, 10^{-6}\|\beta\|_\infty)`,
    :math:`\beta = A b_0`. Returns ``(stationarity (F,), least-squares multipliers (F, J-1))``.
    """
    F, J = X.shape[0], X.shape[1]
    nb = child.shape[0]
    stat = np.empty(F)
    lam_ls = np.empty((F, nb))
    b = np.empty((nb, 3))
    v = np.empty((nb, 3))
    grad = np.empty((nb, 3))
    beta = np.empty((nb, 3))
    tmp = np.empty((J, 3))
    tiny = np.finfo(np.float64).tiny
    for f in range(F):
        for k in range(nb):
            for a in range(3):
                b[k, a] = X[f, child[k], a] - X[f, parent[k], a]
                v[k, a] = b[k, a] - b0[f, k, a]
        _frame_hessian_apply(H[f], RHinv[f], v, order, up, joint_bone, tmp, grad)
        _frame_hessian_apply(H[f], RHinv[f], b0[f], order, up, joint_bone, tmp, beta)
        gmax = 0.0
        bmax = 0.0
        rmax = 0.0
        for k in range(nb):
            bg = b[k, 0] * grad[k, 0] + b[k, 1] * grad[k, 1] + b[k, 2] * grad[k, 2]
            bb = b[k, 0] * b[k, 0] + b[k, 1] * b[k, 1] + b[k, 2] * b[k, 2]
            lam_ls[f, k] = -bg / (2.0 * bb)
            lk = lam[f, k] if use_lam else lam_ls[f, k]
            for a in range(3):
                r = np.abs(grad[k, a] + 2.0 * lk * b[k, a])
                if r > rmax or r != r:
                    rmax = r
                g = np.abs(grad[k, a])
                if g > gmax or g != g:
                    gmax = g
                be = np.abs(beta[k, a])
                if be > bmax or be != be:
                    bmax = be
        for a in range(3):
            s = 0.0
            for j in range(J):
                s += (H[f, j, a, 0] * (X[f, j, 0] - Xhat[f, j, 0]) + H[f, j, a, 1] * (X[f, j, 1] - Xhat[f, j, 1])
                      + H[f, j, a, 2] * (X[f, j, 2] - Xhat[f, j, 2]))
            r = np.abs(2.0 * s)
            if r > rmax or r != r:
                rmax = r
        scale = max(gmax, max(bmax, tiny))
        if gmax != gmax or bmax != bmax:
            scale = np.nan
        stat[f] = rmax / scale
    return stat, lam_ls


# ----------------------------------------------------------------------------------------------
# Structural Triangulation with SCA, through the tree
# ----------------------------------------------------------------------------------------------
class ScaPlan:
    r"""The sparsity structure SCA needs for one skeleton and number of steps (built once, cached).

    Write :math:`T^{(0)} = A^{-1} = S K^{(0)} S^T` with :math:`K^{(0)} = \tfrac12 H^{-1}`
    block-diagonal over joints (reduced.py). An SCA update
    :math:`T^{(q+1)} = T^{(q)} - 2 T^{(q)} \Lambda_q T^{(q)}` is then
    :math:`K^{(q+1)} = K^{(q)} - 2 K^{(q)} (S^T \Lambda_q S) K^{(q)}`, where :math:`S^T \Lambda_q S` is
    the tree's Laplacian weighted by the multipliers: :math:`K^{(q)}` couples only joints at most
    :math:`d_q = 2^q - 1` edges apart. Per level q the plan lists, for every joint, the joints
    within :math:`d_q` (``nbr``); for every bone k, the joints within :math:`d_q` of either of
    its ends (``reach``) and the bones with an end among those (``rows``: the non-zero rows of
    column k of :math:`T^{(q)} D_b`). Per step i the plan holds a fill-reducing elimination
    order (minimum degree) of the step's (J-1)-square system and the sparsity of its Cholesky
    factor (``lcol``: the rows below the diagonal of every column). Arrays of ragged lists are
    flattened with pointer arrays (``*_ptr[level, item]`` .. ``*_ptr[level, item + 1]``).
    """

    def __init__(self, parents: tuple, n_steps: int):
        t = _tree(parents)
        parents, J, root, kids = t.up, t.up.size, t.root, t.kids
        child, parent = t.child, t.parent
        nb = J - 1
        dist = np.full((J, J), J + 1, dtype=np.int64)             # tree distances, by BFS from every joint
        neighbours = [kids[j] + ([int(parents[j])] if parents[j] >= 0 else []) for j in range(J)]
        for s in range(J):
            dist[s, s] = 0
            front = [s]
            while front:
                nxt = []
                for a in front:
                    for c in neighbours[a]:
                        if dist[s, c] > dist[s, a] + 1:
                            dist[s, c] = dist[s, a] + 1
                            nxt.append(c)
                front = nxt
        ends_dist = np.minimum(np.minimum(dist[child][:, child], dist[child][:, parent]),
                               np.minimum(dist[parent][:, child], dist[parent][:, parent]))   # (nb, nb)
        depth = dist[root][child]
        n_levels = max(n_steps - 1, 1)
        self.n_steps, self.n_levels = n_steps, n_levels
        self.child, self.parent, self.up, self.order, self.joint_bone = child, parent, parents, t.order, t.joint_bone
        nbr, reach, rows = [], [], []
        # 1 where K^(q) is kept as a full matrix: once it couples most pairs of joints, contiguous
        # loops beat index lists (the extra entries are exact zeros, so this changes no number)
        self.full = np.zeros(n_levels, dtype=np.int64)
        for q in range(n_levels):
            d = min(2 ** q - 1, J)
            near = dist <= d
            # never level 0: K^(0) is written on its diagonal blocks only (every other entry of its
            # buffer is stale from the previous frame)
            self.full[q] = int(q > 0 and (near.mean() >= FULL_SHARE or self.full[q - 1]))
            nbr.append([np.flatnonzero(near[a]) for a in range(J)])
            reach.append([np.flatnonzero(near[child[k]] | near[parent[k]]) for k in range(nb)])
            rows.append([np.flatnonzero(ends_dist[:, k] <= d) for k in range(nb)])
        self.nbr_ptr, self.nbr_idx = _flatten(nbr)
        self.reach_ptr, self.reach_idx = _flatten(reach)
        self.rows_ptr, self.rows_idx = _flatten(rows)
        perms, lcols = [], []
        for i in range(n_steps):
            E = (ends_dist <= min(2 ** max(i - 1, 0) - 1, J)).astype(np.int64)
            pattern = E > 0 if i == 0 else (E @ E) > 0
            perm, cols = _minimum_degree(pattern, depth)
            perms.append(perm)
            lcols.append(cols)
        self.perm = np.asarray(perms, dtype=np.int64)                    # (N, nb): position -> bone
        self.pinv = np.argsort(self.perm, axis=1).astype(np.int64)        # bone -> position
        self.lcol_ptr, self.lcol_idx = _flatten(lcols)
        self._positions(nb)

    def _positions(self, nb: int):
        r"""Where every product of a step lands in its (J-1)-square buffer (flat, row-major, elimination
        order), so that the kernels add into precomputed places instead of looking positions up:

        * ``ypos[i, t]``: the term :math:`b_m \cdot Y_{mj}` of entry t of ``rows`` (level max(i - 1, 0)),
          or -1 above the diagonal (only the lower triangle is assembled);
        * ``pair_*``: per step and bone r, the pairs (m, j) of bones in ``rows[q, r]`` (three times their
          local indices into that list, m first) and the place of :math:`Y_{rm} \cdot Y_{rj}` (lower
          triangle), one row of ``pair_idx`` each;
        * ``upd_*``: per step and factor column k, the places of the products of its below-diagonal
          entries (row t, column s <= t) that the elimination of column k subtracts."""
        N = self.n_steps
        ypos = np.full((N, self.rows_idx.size), -1, dtype=np.int64)
        pairs, updates = [], []
        for i in range(N):
            q = max(i - 1, 0)
            pinv = self.pinv[i]
            rows = [self.rows_idx[self.rows_ptr[q, j]:self.rows_ptr[q, j + 1]] for j in range(nb)]
            for j in range(nb):
                for t in range(self.rows_ptr[q, j], self.rows_ptr[q, j + 1]):
                    a, c = pinv[self.rows_idx[t]], pinv[j]
                    if a >= c:
                        ypos[i, t] = a * nb + c
            step_pairs = []
            for r in range(nb):
                a, c = np.triu_indices(rows[r].size)
                pa, pc = pinv[rows[r][a]], pinv[rows[r][c]]
                step_pairs.append(np.stack([3 * a, 3 * c, np.maximum(pa, pc) * nb + np.minimum(pa, pc)], axis=1))
            pairs.append(step_pairs)
            step_updates = []
            for k in range(nb):
                col = self.lcol_idx[self.lcol_ptr[i, k]:self.lcol_ptr[i, k + 1]]
                t, u = np.tril_indices(col.size)
                step_updates.append(col[t] * nb + col[u])
            updates.append(step_updates)
        self.ypos = ypos
        # unsigned, so that the kernels index with them without numba's negative-index wraparound
        pair_ptr, pair_idx = _flatten(pairs)                 # pair_idx: (pairs, 3)
        self.pair_ptr, self.pair_idx = pair_ptr.astype(np.uint64), pair_idx.astype(np.uint64)
        self.upd_ptr, upd_pos = _flatten(updates)
        self.upd_ptr, self.upd_pos = self.upd_ptr.astype(np.uint64), upd_pos.astype(np.uint64)
        # the kernels' copies: unsigned (see _ZERO), from here on
        self.uchild, self.uparent = self.child.astype(np.uint64), self.parent.astype(np.uint64)
        for name in ("nbr_ptr", "nbr_idx", "reach_ptr", "reach_idx", "rows_ptr", "rows_idx", "perm", "lcol_ptr",
                     "lcol_idx"):
            setattr(self, name, getattr(self, name).astype(np.uint64))
        #: The plan's arguments of :func:`structural_triangulation`, in its order (after ``squared``).
        self.arguments = (self.child, self.parent, self.up, self.order, self.joint_bone, self.uchild, self.uparent,
                          self.nbr_ptr, self.nbr_idx, self.reach_ptr, self.reach_idx, self.rows_ptr, self.rows_idx,
                          self.perm, self.lcol_ptr, self.lcol_idx, self.full, self.ypos, self.pair_ptr,
                          self.pair_idx, self.upd_ptr, self.upd_pos)


#: Share of coupled joint pairs from which a level of K is handled as a full matrix (see ScaPlan).
FULL_SHARE = 0.3


def _flatten(lists):
    """Per level, ragged lists of int arrays -> (ptr (levels, n + 1), flat indices) with global offsets."""
    ptr = np.zeros((len(lists), len(lists[0]) + 1), dtype=np.int64)
    flat = []
    offset = 0
    for q, level in enumerate(lists):
        ptr[q, 0] = offset
        for i, items in enumerate(level):
            flat.append(np.asarray(items, dtype=np.int64))
            offset += len(items)
            ptr[q, i + 1] = offset
    return ptr, (np.concatenate(flat) if flat else np.zeros(0, dtype=np.int64)).astype(np.int64)


def _minimum_degree(pattern: np.ndarray, depth: np.ndarray):
    """Greedy minimum-degree elimination of a symmetric pattern (ties: deepest bone first, then index).

    Returns the order (position -> node) and, per position, the sorted positions of the
    factor's below-diagonal non-zeros in that column (the node's neighbours when it is eliminated).
    """
    n = pattern.shape[0]
    adj = [set(np.flatnonzero(pattern[i]).tolist()) - {i} for i in range(n)]
    alive = set(range(n))
    order, cols = [], []
    while alive:
        v = min(alive, key=lambda i: (len(adj[i]), -int(depth[i]), i))
        nbrs = adj[v]
        for a in nbrs:
            adj[a] |= nbrs
            adj[a].discard(a)
            adj[a].discard(v)
        order.append(v)
        cols.append(sorted(nbrs))
        alive.discard(v)
    pos = np.empty(n, dtype=np.int64)
    pos[order] = np.arange(n)
    return np.asarray(order, dtype=np.int64), [np.sort(pos[np.asarray(c, dtype=np.int64)]) for c in cols]


@lru_cache(maxsize=64)
def sca_plan(parents: tuple, n_steps: int) -> ScaPlan:
    """The cached :class:`ScaPlan` of a tree (``parents`` as a tuple) and a number of SCA steps."""
    return ScaPlan(parents, n_steps)


@_jit
def _apply_T(K, nptr, nidx, q, full, child, parent, v, z, wv, out):
    r""":math:`T^{(q)} v = S K^{(q)} S^T v` for bone vectors v (J-1, 3): scatter to the joints, one
    sparse product with :math:`K^{(q)}` (``K`` (3J, 3J), joint pairs within :math:`d_q`; all of them
    when ``full``), gather to the bones. ``z``, ``wv`` (3J,) are scratch; ``out`` (J-1, 3) is overwritten."""
    n3 = z.shape[0]
    for r in range(n3):
        z[r] = 0.0
    for k in range(child.shape[0]):
        c3, p3 = _THREE * child[k], _THREE * parent[k]
        for c in range(_THREE):
            z[c3 + c] += v[k, c]
            z[p3 + c] -= v[k, c]
    if full:
        for r in range(n3):
            s = 0.0
            for c in range(n3):
                s += K[r, c] * z[c]
            wv[r] = s
    else:
        for a in range(n3 // 3):
            for x in range(3):
                r = 3 * a + x
                s = 0.0
                for t in range(nptr[q, a], nptr[q, a + 1]):
                    c3 = _THREE * nidx[t]
                    s += K[r, c3] * z[c3] + K[r, c3 + _ONE] * z[c3 + _ONE] + K[r, c3 + _TWO] * z[c3 + _TWO]
                wv[r] = s
    for k in range(child.shape[0]):
        c3, p3 = _THREE * child[k], _THREE * parent[k]
        for c in range(_THREE):
            out[k, c] = wv[c3 + c] - wv[p3 + c]


@_jit
def _columns_T_D(K, q, full, b, plan_i, Y, wv):
    r"""The non-zero entries of :math:`Y = T^{(q)} D_b` (D_b puts :math:`b_j` in bone j's column):
    column j is :math:`S K^{(q)} (e_{c_j} - e_{p_j}) b_j`, non-zero on the bones ``rows[q, j]``
    (K is symmetric: its block (a, c_j) is read as the transpose of (c_j, a), along a row).
    ``Y`` (J-1, J-1, 3) receives ``Y[m, j]``; ``wv`` (3J,) is scratch, zero on entry and exit."""
    child, parent, nptr, nidx, rptr, ridx, yptr, yidx = plan_i
    nb = child.shape[0]
    n3 = wv.shape[0]
    for j in range(nb):
        c3, p3 = _THREE * child[j], _THREE * parent[j]
        if full:
            for y in range(_THREE):
                by = b[j, y]
                for col in range(n3):
                    wv[col] += (K[c3 + y, col] - K[p3 + y, col]) * by
        else:
            b0, b1, b2 = b[j, 0], b[j, 1], b[j, 2]
            for t in range(nptr[q, child[j]], nptr[q, child[j] + _ONE]):
                a3 = _THREE * nidx[t]
                for x in range(_THREE):
                    wv[a3 + x] += K[c3, a3 + x] * b0 + K[c3 + _ONE, a3 + x] * b1 + K[c3 + _TWO, a3 + x] * b2
            for t in range(nptr[q, parent[j]], nptr[q, parent[j] + _ONE]):
                a3 = _THREE * nidx[t]
                for x in range(_THREE):
                    wv[a3 + x] -= K[p3, a3 + x] * b0 + K[p3 + _ONE, a3 + x] * b1 + K[p3 + _TWO, a3 + x] * b2
        for t in range(yptr[q, j], yptr[q, j + 1]):
            m = yidx[t]
            cm3, pm3 = _THREE * child[m], _THREE * parent[m]
            for c in range(_THREE):
                Y[m, j, c] = wv[cm3 + c] - wv[pm3 + c]
        if full:
            for col in range(n3):
                wv[col] = 0.0
        else:
            for t in range(rptr[q, j], rptr[q, j + 1]):
                a3 = _THREE * ridx[t]
                wv[a3] = 0.0
                wv[a3 + _ONE] = 0.0
                wv[a3 + _TWO] = 0.0


@_jit
def _update_K(Kold, Knew, q, full_old, full_new, lam, child, parent, nptr, nidx, rptr, ridx, Vt):
    r""":math:`K^{(q+1)} = K^{(q)} - 2 \sum_k \lambda_k v_k v_k^T` with
    :math:`v_k = K^{(q)} (e_{c_k} - e_{p_k})` (non-zero on the joints ``reach[q, k]``), written on the
    joint pairs within :math:`d_{q+1}` (upper triangle, then mirrored, so K stays exactly
    symmetric); ``full_*``: the level's pattern is every pair (contiguous loops). ``Vt`` (3, 3J) is
    scratch, zero on entry and exit."""
    n3 = Kold.shape[0]
    J = n3 // 3
    q1 = q + 1
    if full_new:
        if full_old:
            for r in range(n3):
                for c in range(n3):
                    Knew[r, c] = Kold[r, c]
        else:
            for r in range(n3):
                for c in range(n3):
                    Knew[r, c] = 0.0
    else:
        for a in range(J):
            for t in range(nptr[q1, a], nptr[q1, a + 1]):
                c3 = _THREE * nidx[t]
                for x in range(3):
                    for y in range(_THREE):
                        Knew[3 * a + x, c3 + y] = 0.0
    if not full_old:
        for a in range(J):
            for t in range(nptr[q, a], nptr[q, a + 1]):
                c3 = _THREE * nidx[t]
                for x in range(3):
                    for y in range(_THREE):
                        Knew[3 * a + x, c3 + y] = Kold[3 * a + x, c3 + y]
    for k in range(child.shape[0]):
        ck3, pk3 = _THREE * child[k], _THREE * parent[k]
        s = -2.0 * lam[k]
        if full_old:
            for z in range(_THREE):
                for col in range(n3):
                    Vt[z, col] = Kold[ck3 + z, col] - Kold[pk3 + z, col]
            for r in range(n3):
                v0, v1, v2 = s * Vt[0, r], s * Vt[1, r], s * Vt[2, r]
                for c in range(r, n3):
                    Knew[r, c] += v0 * Vt[0, c] + v1 * Vt[1, c] + v2 * Vt[2, c]
        else:
            for t in range(nptr[q, child[k]], nptr[q, child[k] + _ONE]):
                a3 = _THREE * nidx[t]
                for z in range(_THREE):
                    for x in range(_THREE):
                        Vt[z, a3 + x] += Kold[ck3 + z, a3 + x]
            for t in range(nptr[q, parent[k]], nptr[q, parent[k] + _ONE]):
                a3 = _THREE * nidx[t]
                for z in range(_THREE):
                    for x in range(_THREE):
                        Vt[z, a3 + x] -= Kold[pk3 + z, a3 + x]
            for t in range(rptr[q, k], rptr[q, k + 1]):
                a3 = _THREE * ridx[t]
                for x in range(_THREE):
                    r = a3 + x
                    v0, v1, v2 = s * Vt[0, r], s * Vt[1, r], s * Vt[2, r]
                    for u in range(t, rptr[q, k + 1]):
                        c3 = _THREE * ridx[u]
                        for y in range(x if u == t else _ZERO, _THREE):
                            c = c3 + y
                            Knew[r, c] += v0 * Vt[0, c] + v1 * Vt[1, c] + v2 * Vt[2, c]
            for t in range(rptr[q, k], rptr[q, k + 1]):
                a3 = _THREE * ridx[t]
                for z in range(_THREE):
                    for x in range(_THREE):
                        Vt[z, a3 + x] = 0.0
    if full_old:                                         # zero Vt (it was filled densely)
        for z in range(3):
            for col in range(n3):
                Vt[z, col] = 0.0
    if full_new:                                         # mirror: lower from upper
        for r in range(n3):
            for c in range(r + 1, n3):
                Knew[c, r] = Knew[r, c]
    else:
        for a in range(J):
            for t in range(nptr[q1, a], nptr[q1, a + 1]):
                c3 = _THREE * nidx[t]
                for x in range(3):
                    r = np.uint64(3 * a + x)
                    for y in range(_THREE):
                        if c3 + y < r:
                            Knew[r, c3 + y] = Knew[c3 + y, r]


@_jit
def _update_K_first(K0, K1, full_new, lam, child, parent, V):
    r""":func:`_update_K` from level 0, where :math:`K^{(0)}` is block-diagonal: :math:`v_k` is
    :math:`K^{(0)}_{c_k}` on joint :math:`c_k` and :math:`-K^{(0)}_{p_k}` on :math:`p_k`, so
    :math:`K^{(1)}` is 3x3 block products on the diagonal and on every parent-child pair. The same
    sums in the same order as :func:`_update_K`, hence the same numbers, without its index lists.
    ``V`` (3, 3J) is scratch, zero on entry and exit."""
    n3 = K0.shape[0]
    if full_new:
        for r in range(n3):
            for c in range(n3):
                K1[r, c] = 0.0
    for a in range(0, n3, 3):
        for x in range(3):
            for y in range(3):
                K1[a + x, a + y] = K0[a + x, a + y]
    for k in range(child.shape[0]):
        c3, p3 = _THREE * child[k], _THREE * parent[k]
        s = -2.0 * lam[k]
        for z in range(_THREE):                          # V[:, :3] = K0 block of c, V[:, 3:6] = -(K0 block of p)
            for x in range(_THREE):
                V[z, x] = K0[c3 + z, c3 + x]
                V[z, _THREE + x] = -K0[p3 + z, p3 + x]
        for a3, o in ((c3, _ZERO), (p3, _THREE)):        # diagonal blocks, upper triangle
            for x in range(_THREE):
                v0, v1, v2 = s * V[0, o + x], s * V[1, o + x], s * V[2, o + x]
                for y in range(x, _THREE):
                    K1[a3 + x, a3 + y] += v0 * V[0, o + y] + v1 * V[1, o + y] + v2 * V[2, o + y]
        lo, hi, olo, ohi = (c3, p3, _ZERO, _THREE) if c3 < p3 else (p3, c3, _THREE, _ZERO)
        for x in range(_THREE):                               # the pair's block, upper triangle, then mirrored
            v0, v1, v2 = s * V[0, olo + x], s * V[1, olo + x], s * V[2, olo + x]
            for y in range(_THREE):
                K1[lo + x, hi + y] = v0 * V[0, ohi + y] + v1 * V[1, ohi + y] + v2 * V[2, ohi + y]
                K1[hi + y, lo + x] = K1[lo + x, hi + y]
    for z in range(3):
        for x in range(6):
            V[z, x] = 0.0
    for a in range(0, n3, 3):
        for x in range(3):
            for y in range(x + 1, 3):
                K1[a + y, a + x] = K1[a + x, a + y]


@_jit
def _assemble(b, Y, lam_prev, with_update, q, i, yptr, yidx, ypos, pair_ptr, pair_idx, g, Lb):
    r"""The lower triangle (elimination order, flat in ``Lb``, which the caller zeroed) of step i's
    system :math:`D_b^T T^{(i)} D_b = D_b^T Y - 2 Y^T \Lambda Y` (the second term only
    ``with_update``, :math:`\Lambda` = ``lam_prev``), from the entries of Y on its pattern, added
    at the places the plan computed (:meth:`ScaPlan._positions`). ``g`` (3(J-1),) is scratch."""
    nb = b.shape[0]
    for j in range(nb):
        for t in range(yptr[q, j], yptr[q, j + 1]):
            p = ypos[i, t]
            if p >= 0:
                m = yidx[t]
                Lb[p] += b[m, 0] * Y[m, j, 0] + b[m, 1] * Y[m, j, 1] + b[m, 2] * Y[m, j, 2]
    if with_update:                                      # symmetric: each pair once
        for r in range(nb):
            s = -2.0 * lam_prev[r]
            n = 0
            for t in range(yptr[q, r], yptr[q, r + 1]):  # row r of Y on its pattern, contiguous
                m = yidx[t]
                g[n] = Y[r, m, 0]
                g[n + 1] = Y[r, m, 1]
                g[n + 2] = Y[r, m, 2]
                n += 3
            for e in range(pair_ptr[i, r], pair_ptr[i, r + 1]):     # unsigned: no negative-index checks
                u, v = pair_idx[e, 0], pair_idx[e, 1]
                Lb[pair_idx[e, 2]] += s * (g[u] * g[v] + g[u + _ONE] * g[v + _ONE] + g[u + _TWO] * g[v + _TWO])


@_jit
def _zero_factor(Lb, lptr, lidx, i):
    """Zero the places of step i's factor in ``Lb`` ((J-1)^2, flat): its diagonal and the below-diagonal
    entries of its columns (fill included), where the system is assembled and factored; O(fill), where
    zeroing the whole buffer would cost O(J^2) a step."""
    n = np.uint64(lptr.shape[1] - 1)
    for k in range(n):
        Lb[k * n + k] = 0.0
        for t in range(lptr[i, k], lptr[i, k + _ONE]):
            Lb[lidx[t] * n + k] = 0.0


@_jit
def _sparse_cholesky_solve(Lb, lptr, lidx, upd_ptr, upd_pos, i, perm, rhs, y, col, out):
    r"""Solve with the lower triangle of ``Lb`` ((J-1)^2, flat, row-major, elimination order) by a sparse
    Cholesky factorisation in place (column k's below-diagonal rows: ``lidx[lptr[i, k]:lptr[i, k + 1]]``,
    fill included; the places its elimination updates: ``upd_pos``, see :meth:`ScaPlan._positions`).
    ``y``, ``col`` (J-1,) are scratch. Returns False, leaving ``out`` untouched, when a pivot is not
    positive (M not positive definite)."""
    nb = rhs.shape[0]
    n = np.uint64(nb)
    for k in range(n):
        d = Lb[k * n + k]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        Lb[k * n + k] = d
        m = 0
        for t in range(lptr[i, k], lptr[i, k + _ONE]):
            v = Lb[lidx[t] * n + k] / d
            Lb[lidx[t] * n + k] = v
            col[m] = v
            m += 1
        e = upd_ptr[i, k]
        for t in range(m):
            lrk = col[t]
            for u in range(t + 1):
                Lb[upd_pos[e]] -= lrk * col[u]
                e += _ONE
    for k in range(n):
        y[k] = rhs[perm[k]]
    for k in range(n):                                   # L y = rhs
        y[k] /= Lb[k * n + k]
        for t in range(lptr[i, k], lptr[i, k + _ONE]):
            y[lidx[t]] -= Lb[lidx[t] * n + k] * y[k]
    for kk in range(n):                                  # L^T x = y
        k = n - _ONE - kk
        s = y[k]
        for t in range(lptr[i, k], lptr[i, k + _ONE]):
            s -= Lb[lidx[t] * n + k] * y[lidx[t]]
        y[k] = s / Lb[k * n + k]
    for k in range(n):
        out[perm[k]] = y[k]
    return True


@_jit
def _lu_solve(M, rhs, out):
    """Solve a dense system by LU with partial pivoting (M is overwritten); NaN when M is singular."""
    n = rhs.shape[0]
    x = rhs.copy()
    for k in range(n):
        p, big = _pivot(M, k)
        if not big > 0.0:
            for r in range(n):
                out[r] = np.nan
            return
        if p != k:
            for c in range(n):
                M[k, c], M[p, c] = M[p, c], M[k, c]
            x[k], x[p] = x[p], x[k]
        for r in range(k + 1, n):
            f = M[r, k] / M[k, k]
            if f != 0.0:
                for c in range(k + 1, n):
                    M[r, c] -= f * M[k, c]
                x[r] -= f * x[k]
    for k in range(n - 1, -1, -1):
        s = x[k]
        for c in range(k + 1, n):
            s -= M[k, c] * out[c]
        out[k] = s / M[k, k]


@_jit
def _max_length_error(b, L):
    worst = 0.0
    for k in range(b.shape[0]):
        e = np.abs(np.sqrt(b[k, 0] * b[k, 0] + b[k, 1] * b[k, 1] + b[k, 2] * b[k, 2]) - L[k])
        if e > worst or e != e:
            worst = e
    return worst


@_jit
def _frame_sca(Hinv, b, L, n_steps, squared, plan, Kbuf, Y, Lb, Md, wv, z, V, vec, vec2, vec3, rhs, sol, g, col, lam,
               viol):
    r"""Algorithm 1 (SCA, Eq. 14-16) on one frame, through the tree; ``b`` (J-1, 3) is updated in place.

    Step i (0-based) aims at target lengths (``squared``: Eq. 16; else the official code's
    length interpolation), solves :math:`(D_b^T T^{(i)} D_b)\,\lambda_i = \tfrac14(\|b\|^2 - \ell^2)`
    (Eq. 14) and sets :math:`b \leftarrow b - 2 T^{(i)} D_b \lambda_i` (Eq. 15), with
    :math:`T^{(i)} = T^{(i-1)} - 2T^{(i-1)}\Lambda_{i-1}T^{(i-1)}` the official code's current
    approximation. With :math:`Y = T^{(i-1)} D_b` the system is :math:`D_b^T Y - 2Y^T\Lambda_{i-1}Y`
    and the step :math:`Y\lambda_i - 2T^{(i-1)}\Lambda_{i-1}Y\lambda_i`, so :math:`K^{(q)}` (see
    :class:`ScaPlan`) is formed only up to q = i - 1 and every product runs over the tree's
    sparsity. The (J-1)-square system is solved by a sparse Cholesky factorisation, or by LU with
    pivoting when it is not positive definite (NaN when singular). Writes ``lam`` (N, J-1) and
    ``viol`` (N + 1,), the largest | |b_j| - L_j | before and after each step.
    """
    (child, parent, nptr, nidx, rptr, ridx, yptr, yidx, perm, lptr, lidx, full, ypos, pair_ptr, pair_idx,
     upd_ptr, upd_pos) = plan
    nb = child.shape[0]
    J = Hinv.shape[0]
    viol[0] = _max_length_error(b, L)
    K0 = Kbuf[0]
    for a in range(J):
        for x in range(3):
            for y in range(3):
                K0[3 * a + x, 3 * a + y] = 0.5 * Hinv[a, x, y]
    plan_i = (child, parent, nptr, nidx, rptr, ridx, yptr, yidx)
    for i in range(n_steps):
        q = max(i - 1, 0)
        if i == 2:
            _update_K_first(Kbuf[0], Kbuf[1], full[1] != 0, lam[0], child, parent, V)
        elif i > 2:
            _update_K(Kbuf[(i - 2) % 2], Kbuf[(i - 1) % 2], i - 2, full[i - 2] != 0, full[i - 1] != 0, lam[i - 2],
                      child, parent, nptr, nidx, rptr, ridx, V)
        K = Kbuf[q % 2]
        left = n_steps - i
        for k in range(nb):
            s2 = b[k, 0] * b[k, 0] + b[k, 1] * b[k, 1] + b[k, 2] * b[k, 2]
            if squared:
                target2 = (s2 * (left - 1) + L[k] * L[k]) / left
            else:
                t = (np.sqrt(s2) * (left - 1) + L[k]) / left
                target2 = t * t
            rhs[k] = (s2 - target2) / 4.0
        _columns_T_D(K, q, full[q] != 0, b, plan_i, Y, wv)
        _zero_factor(Lb, lptr, lidx, i)
        _assemble(b, Y, lam[i - 1], i >= 1, q, i, yptr, yidx, ypos, pair_ptr, pair_idx, g, Lb)
        if not _sparse_cholesky_solve(Lb, lptr, lidx, upd_ptr, upd_pos, i, perm[i], rhs, sol, col, lam[i]):
            Lb[:] = 0.0                                  # assembled again (the factorisation overwrote it),
                                                         # the lower triangle mirrored into the full matrix
            _assemble(b, Y, lam[i - 1], i >= 1, q, i, yptr, yidx, ypos, pair_ptr, pair_idx, g, Lb)
            pm = perm[i]
            for r in range(nb):
                for c in range(r + 1):
                    Md[pm[r], pm[c]] = Lb[r * nb + c]
                    Md[pm[c], pm[r]] = Lb[r * nb + c]
            _lu_solve(Md, rhs, lam[i])
        li = lam[i]
        for m in range(nb):                              # vec = Y lambda_i
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for t in range(yptr[q, m], yptr[q, m + 1]):
                j = yidx[t]
                s0 += Y[m, j, 0] * li[j]
                s1 += Y[m, j, 1] * li[j]
                s2 += Y[m, j, 2] * li[j]
            vec[m, 0] = s0
            vec[m, 1] = s1
            vec[m, 2] = s2
        if i >= 1:                                       # vec -= 2 T^(i-1) Lambda_(i-1) vec
            lp = lam[i - 1]
            for m in range(nb):
                for c in range(3):
                    vec2[m, c] = lp[m] * vec[m, c]
            _apply_T(K, nptr, nidx, q, full[q] != 0, child, parent, vec2, z, wv, vec3)
            for m in range(nb):
                for c in range(3):
                    vec[m, c] -= 2.0 * vec3[m, c]
            for r in range(3 * J):
                wv[r] = 0.0
        for m in range(nb):
            for c in range(3):
                b[m, c] -= 2.0 * vec[m, c]
        viol[i + 1] = _max_length_error(b, L)


@_jit
def structural_triangulation(P, x, w, L, regularise, weight, n_steps, squared, child, parent, up, order,
                             joint_bone, uchild, uparent, nptr, nidx, rptr, ridx, yptr, yidx, perm, lptr,
                             lidx, full, ypos, pair_ptr, pair_idx, upd_ptr, upd_pos):
    """ST with SCA for every frame, from the data: bone vectors (F, J-1, 3), joints (F, J, 3), the
    multipliers of every step (F, N, J-1) and the largest bone-length error before and after each
    step (F, N + 1).

    Per frame: the normal blocks, the reduced form (:func:`_frame_reduced`), SCA from
    :math:`b_0` (:func:`_frame_sca`) and the joints with the optimal root (:func:`_frame_joints`).
    Nothing of size F other than the outputs is allocated."""
    F = max(P.shape[0], x.shape[0], w.shape[0])
    J = w.shape[2]
    nb = J - 1
    bones = np.empty((F, nb, 3))
    joints = np.empty((F, J, 3))
    lam = np.empty((F, n_steps, nb))
    viol = np.empty((F, n_steps + 1))
    N = np.empty((J, 4, 4))
    H = np.empty((J, 3, 3))
    Hinv = np.empty((J, 3, 3))
    Xhat = np.empty((J, 3))
    RH = np.empty((3, 3))
    RHinv = np.empty((3, 3))
    prior = np.empty(4)
    under = np.empty(J)
    Kbuf = np.empty((2, 3 * J, 3 * J))     # every entry is written before it is read (see the plan)
    Y = np.empty((nb, nb, 3))
    Lb = np.empty(nb * nb)
    Md = np.empty((nb, nb))
    g = np.empty(3 * nb)
    col = np.empty(nb)
    wv = np.zeros(3 * J)
    z = np.zeros(3 * J)
    V = np.zeros((3, 3 * J))
    vec = np.empty((nb, 3))
    vec2 = np.empty((nb, 3))
    vec3 = np.empty((nb, 3))
    rhs = np.empty(nb)
    sol = np.empty(nb)
    plan = (uchild, uparent, nptr, nidx, rptr, ridx, yptr, yidx, perm, lptr, lidx, full, ypos, pair_ptr,
            pair_idx, upd_ptr, upd_pos)
    for f in range(F):
        wf = w[min(f, w.shape[0] - 1)]
        _frame_normal(P[min(f, P.shape[0] - 1)], x[min(f, x.shape[0] - 1)], wf, N)
        b = bones[f]
        _frame_reduced(N, wf, regularise, weight, child, parent, H, Hinv, Xhat, RH, RHinv, b, prior, under)
        _frame_sca(Hinv, b, L[min(f, L.shape[0] - 1)], n_steps, squared, plan, Kbuf, Y, Lb, Md, wv, z, V,
                   vec, vec2, vec3, rhs, sol, g, col, lam[f], viol[f])
        _frame_joints(Xhat, H, RHinv, b, order, up, joint_bone, joints[f])
    return bones, joints, lam, viol


@_jit
def structural_triangulation_checked(P, x, w, L, regularise, weight, n_steps, squared, max_violation, child,
                                     parent, up, order, joint_bone, uchild, uparent, nptr, nidx, rptr, ridx, yptr,
                                     yidx, perm, lptr, lidx, full, ypos, pair_ptr, pair_idx, upd_ptr, upd_pos):
    """:func:`structural_triangulation` and ``st``'s own checks of its frames in one call: also the relative
    bone-length errors (F,) (:func:`relative_length_errors`) and whether each frame is solved (F,): SCA did
    not diverge (:func:`sca_diverged`) and no bone misses its length by more than ``max_violation``."""
    bones, joints, lam, viol = structural_triangulation(
        P, x, w, L, regularise, weight, n_steps, squared, child, parent, up, order, joint_bone, uchild, uparent,
        nptr, nidx, rptr, ridx, yptr, yidx, perm, lptr, lidx, full, ypos, pair_ptr, pair_idx, upd_ptr, upd_pos)
    relative = relative_length_errors(bones, L)
    diverged = sca_diverged(viol)
    solved = np.empty(relative.size, dtype=np.bool_)
    for f in range(relative.size):
        solved[f] = not diverged[f] and not relative[f] > max_violation
    return bones, joints, lam, viol, relative, solved


@_jit
def median_rows(a):
    """The median of each row of a 2-D array of finite numbers (F or 1, n), shape (F,): the middle of the sorted
    row, or the mean of the two middle values (the value of ``np.median``)."""
    F, n = a.shape
    out = np.empty(F)
    row = np.empty(n)
    for f in range(F):
        for k in range(n):                                   # insertion sort: rows are short (bones)
            v = a[f, k]
            i = k
            while i > 0 and row[i - 1] > v:
                row[i] = row[i - 1]
                i -= 1
            row[i] = v
        out[f] = row[n // 2] if n % 2 else 0.5 * (row[n // 2 - 1] + row[n // 2])
    return out


@_jit
def relative_length_errors(b, L):
    r"""Per frame, the largest relative bone-length error :math:`\max_j | \|b_j\| - L_j | / L_j` of bone vectors
    ``b`` (F, J-1, 3) against lengths ``L`` (F or 1, J-1), shape (F,); NaN when any bone is not finite."""
    F, nb = b.shape[0], b.shape[1]
    out = np.empty(F)
    for f in range(F):
        Lf = L[min(f, L.shape[0] - 1)]
        worst = 0.0
        for k in range(nb):
            norm = np.sqrt(b[f, k, 0] * b[f, k, 0] + b[f, k, 1] * b[f, k, 1] + b[f, k, 2] * b[f, k, 2])
            e = np.abs(norm - Lf[k]) / Lf[k]
            if e > worst or e != e:
                worst = e
                if e != e:
                    break
        out[f] = worst
    return out


@_jit
def sca_diverged(viol):
    """Per frame, whether SCA went wrong, from the largest bone-length errors before and after each
    step (F, N + 1): a step grew it by more than half (over a floor of 1e-9), the last step ended
    above the start, or a value is not finite (see ``st_opt.solvers.closed_form``)."""
    F, n = viol.shape
    out = np.zeros(F, dtype=np.bool_)
    for f in range(F):
        v = viol[f]
        bad = not (v[n - 1] <= v[0])
        for i in range(n):
            if not np.isfinite(v[i]):
                bad = True
            if i > 0 and v[i] > 1.5 * (v[i - 1] if v[i - 1] > 1e-9 else 1e-9):
                bad = True
        out[f] = bad
    return out


# ----------------------------------------------------------------------------------------------
# DLT
# ----------------------------------------------------------------------------------------------
@_jit
def _normalising_transform(P, N):
    r"""``N`` (4, 4) with :math:`\tilde X = N \tilde Y`: Y is the world seen from the centroid c of the
    camera centres, in units of their mean distance s to it (``N = [[s I, c], [0, 1]]``). A centre
    is the null vector of P, the signed 3x3 minors; the identity when a camera is affine
    (unit null vector with :math:`|h_4| \le 10^{-12}`) or the centres coincide."""
    C = P.shape[0]
    for a in range(4):
        for c in range(4):
            N[a, c] = 1.0 if a == c else 0.0
    centres = np.empty((C, 3))
    cols = np.empty(3, dtype=np.int64)
    for k in range(C):
        h = np.empty(4)
        for i in range(4):
            n = 0
            for c in range(4):
                if c != i:
                    cols[n] = c
                    n += 1
            a0, a1, a2 = P[k, 0, cols[0]], P[k, 0, cols[1]], P[k, 0, cols[2]]
            b0, b1, b2 = P[k, 1, cols[0]], P[k, 1, cols[1]], P[k, 1, cols[2]]
            c0, c1, c2 = P[k, 2, cols[0]], P[k, 2, cols[1]], P[k, 2, cols[2]]
            det = a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0)
            h[i] = det if i % 2 == 0 else -det
        norm = np.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2] + h[3] * h[3])
        if not (norm > 0.0 and np.abs(h[3]) > 1e-12 * norm):
            return
        for a in range(3):
            centres[k, a] = h[a] / h[3]
            if not np.isfinite(centres[k, a]):
                return
    mean = np.zeros(3)
    for k in range(C):
        for a in range(3):
            mean[a] += centres[k, a]
    for a in range(3):
        mean[a] /= C
    scale = 0.0
    for k in range(C):
        d0, d1, d2 = centres[k, 0] - mean[0], centres[k, 1] - mean[1], centres[k, 2] - mean[2]
        scale += np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    scale /= C
    if scale > 0.0:
        for a in range(3):
            N[a, a] = scale
            N[a, 3] = mean[a]


@_jit
def _null_vector(A, h):
    r"""The right singular vector of the smallest singular value of A (m x 4, m >= 4, overwritten),
    ``h`` (4,) receives it (unit norm). Householder QR to a 4x4 R, then inverse iteration on
    :math:`R^T R` (two triangular solves a step), which converges at the rate
    :math:`(\sigma_4 / \sigma_3)^2` per step: a triangulated joint's rows have one small singular value,
    so two to four steps reach rounding. When R is (nearly) rank-deficient in its leading 3x3 block or
    the iteration has not settled in 8 steps (a second small singular value: fewer than two useful
    views), one-sided Jacobi on R (:func:`_jacobi_null_vector`), accurate to rounding in every case."""
    m = A.shape[0]
    for c in range(4):                                   # Householder: A <- Q^T A
        norm = 0.0
        for r in range(c, m):
            norm += A[r, c] * A[r, c]
        norm = np.sqrt(norm)
        if norm == 0.0:
            continue
        alpha = -norm if A[c, c] >= 0.0 else norm
        v0 = A[c, c] - alpha
        vnorm2 = v0 * v0
        for r in range(c + 1, m):
            vnorm2 += A[r, c] * A[r, c]
        if vnorm2 == 0.0:
            continue
        for cc in range(c + 1, 4):
            s = v0 * A[c, cc]
            for r in range(c + 1, m):
                s += A[r, c] * A[r, cc]
            s = 2.0 * s / vnorm2
            A[c, cc] -= s * v0
            for r in range(c + 1, m):
                A[r, cc] -= s * A[r, c]
        A[c, c] = alpha
        for r in range(c + 1, m):
            A[r, c] = 0.0
    scale = max(np.abs(A[0, 0]), np.abs(A[1, 1]), np.abs(A[2, 2]), np.abs(A[3, 3]))
    for a in range(3):
        if not np.abs(A[a, a]) > 1e-8 * scale:
            _jacobi_null_vector(A, h)
            return
    r33 = A[3, 3]
    # start: R^-1 e_4, scaled by r_44 (R v = r_44 e_4): within |r_44| / sigma_3 of the null vector already
    v3 = 1.0
    v2 = -(A[2, 3] * v3) / A[2, 2]
    v1 = -(A[1, 2] * v2 + A[1, 3] * v3) / A[1, 1]
    v0 = -(A[0, 1] * v1 + A[0, 2] * v2 + A[0, 3] * v3) / A[0, 0]
    n = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2 + v3 * v3)
    v0, v1, v2, v3 = v0 / n, v1 / n, v2 / n, v3 / n
    if np.abs(r33) <= 1e-30 * scale:                     # (exactly) singular: the start is the null vector
        h[0], h[1], h[2], h[3] = v0, v1, v2, v3
        return
    for step in range(8):
        # y = R^-T v (forward), then u = R^-1 y (back)
        y0 = v0 / A[0, 0]
        y1 = (v1 - A[0, 1] * y0) / A[1, 1]
        y2 = (v2 - A[0, 2] * y0 - A[1, 2] * y1) / A[2, 2]
        y3 = (v3 - A[0, 3] * y0 - A[1, 3] * y1 - A[2, 3] * y2) / r33
        u3 = y3 / r33
        u2 = (y2 - A[2, 3] * u3) / A[2, 2]
        u1 = (y1 - A[1, 2] * u2 - A[1, 3] * u3) / A[1, 1]
        u0 = (y0 - A[0, 1] * u1 - A[0, 2] * u2 - A[0, 3] * u3) / A[0, 0]
        n = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3)
        if not (n > 0.0 and n < np.inf):
            break
        if u0 * v0 + u1 * v1 + u2 * v2 + u3 * v3 < 0.0:
            n = -n
        u0, u1, u2, u3 = u0 / n, u1 / n, u2 / n, u3 / n
        d = max(np.abs(u0 - v0), np.abs(u1 - v1), np.abs(u2 - v2), np.abs(u3 - v3))
        v0, v1, v2, v3 = u0, u1, u2, u3
        if d <= 8.0 * 2.220446049250313e-16:
            h[0], h[1], h[2], h[3] = v0, v1, v2, v3
            return
    _jacobi_null_vector(A, h)


@_jit
def _jacobi_null_vector(A, h):
    """One-sided (Hestenes) Jacobi on the 4x4 upper triangle of ``A`` (R of the QR, untouched): its
    right singular vector of the smallest singular value into ``h``."""
    R = np.zeros((4, 4))
    for r in range(4):
        for c in range(r, 4):
            R[r, c] = A[r, c]
    V = np.zeros((4, 4))
    for a in range(4):
        V[a, a] = 1.0
    eps = 2.220446049250313e-16
    for sweep in range(60):
        rotated = False
        for p in range(3):
            for q in range(p + 1, 4):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for r in range(4):
                    alpha += R[r, p] * R[r, p]
                    beta += R[r, q] * R[r, q]
                    gamma += R[r, p] * R[r, q]
                if gamma == 0.0 or np.abs(gamma) <= eps * np.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = (1.0 if zeta >= 0.0 else -1.0) / (np.abs(zeta) + np.sqrt(1.0 + zeta * zeta))
                c = 1.0 / np.sqrt(1.0 + t * t)
                s = c * t
                for r in range(4):
                    rp, rq = R[r, p], R[r, q]
                    R[r, p] = c * rp - s * rq
                    R[r, q] = s * rp + c * rq
                    vp, vq = V[r, p], V[r, q]
                    V[r, p] = c * vp - s * vq
                    V[r, q] = s * vp + c * vq
        if not rotated:
            break
    best = 0
    smallest = np.inf
    for c in range(4):
        s = R[0, c] * R[0, c] + R[1, c] * R[1, c] + R[2, c] * R[2, c] + R[3, c] * R[3, c]
        if s < smallest:
            smallest = s
            best = c
    for a in range(4):
        h[a] = V[a, best]




@_jit
def dlt(P, x, w, normalize):
    r"""Per-joint weighted linear-eigen triangulation (see ``st_opt.solvers.linear.DLT``): for joint
    i the rows :math:`w_{ik} (x_{ik} p_k'^T - P_k'^u)` of every view, with :math:`P' = P N` in the
    normalised world of :func:`_normalising_transform` (the identity without ``normalize``), and
    :math:`\tilde X_i = N h`, h the null vector (:func:`_null_vector`). Joints (F, J, 3); rows of
    zero weight are kept (they change nothing)."""
    F = max(P.shape[0], x.shape[0], w.shape[0])
    C, J = w.shape[1], w.shape[2]
    X = np.empty((F, J, 3))
    N = np.eye(4)
    Pn = np.empty((C, 3, 4))
    A = np.empty((max(2 * C, 4), 4))
    h = np.empty(4)
    last = -1
    for f in range(F):
        fp = min(f, P.shape[0] - 1)
        if fp != last:                                    # shared cameras: normalise once
            last = fp
            if normalize:
                _normalising_transform(P[fp], N)
            for k in range(C):
                for r in range(3):
                    for c in range(4):
                        s = 0.0
                        for t in range(4):
                            s += P[fp, k, r, t] * N[t, c]
                        Pn[k, r, c] = s
        xf = x[min(f, x.shape[0] - 1)]
        wf = w[min(f, w.shape[0] - 1)]
        for j in range(J):
            for r in range(A.shape[0]):
                for c in range(4):
                    A[r, c] = 0.0
            for k in range(C):
                wk = wf[k, j]
                for c in range(4):
                    A[2 * k, c] = wk * (xf[k, j, 0] * Pn[k, 2, c] - Pn[k, 0, c])
                    A[2 * k + 1, c] = wk * (xf[k, j, 1] * Pn[k, 2, c] - Pn[k, 1, c])
            _null_vector(A, h)
            for a in range(3):
                X[f, j, a] = (N[a, 0] * h[0] + N[a, 1] * h[1] + N[a, 2] * h[2] + N[a, 3] * h[3]) / \
                    (N[3, 0] * h[0] + N[3, 1] * h[1] + N[3, 2] * h[2] + N[3, 3] * h[3])
    return X


def st_frames(projections, keypoints, confidences, lengths, parents: tuple, n_steps: int, squared: bool,
              prior_weight: float):
    """:func:`structural_triangulation` with the cached plan of the tree ``parents`` (a tuple).

    Inputs as in :class:`~st_opt.Problem` (leading axis F, or 1 for data shared by all frames);
    returns ``(bones (F, J-1, 3), joints (F, J, 3), step multipliers (F, N, J-1), step feasibility
    (F, N + 1))``."""
    return structural_triangulation(
        frame_major(projections), frame_major(keypoints), frame_major(confidences), frame_major(lengths), True,
        float(prior_weight), int(n_steps), bool(squared), *sca_plan(parents, int(n_steps)).arguments)


class Tree:
    """A skeleton's tree as the kernels take it (int64 arrays): ``child``, ``parent`` per bone,
    ``up`` (every joint's parent, -1 at the root), ``order`` (root first, parents before
    children) and ``joint_bone`` (the bone ending at each joint, -1 at the root); ``subtree_bones``
    (``subtree_ptr``) lists, per joint, the bones whose child lies in its subtree, in increasing order
    (compressed rows); ``nested`` (J-1, J-1) is 1 where bone l's child lies in bone k's subtree (and on the
    diagonal), 2 where k's lies in l's, 0 otherwise."""

    def __init__(self, parents: tuple):
        up = np.asarray(parents, dtype=np.int64)
        J = up.size
        root = int(np.flatnonzero(up < 0)[0])
        self.up = up
        self.root = root
        self.child = np.array([j for j in range(J) if j != root], dtype=np.int64)
        self.parent = up[self.child]
        self.joint_bone = np.full(J, -1, dtype=np.int64)
        self.joint_bone[self.child] = np.arange(J - 1)
        kids = [[] for _ in range(J)]
        for j in self.child:
            kids[up[j]].append(int(j))
        order = [root]
        for j in order:
            order.extend(kids[j])
        self.order = np.asarray(order, dtype=np.int64)
        self.kids = kids
        below = [set() for _ in range(J)]
        for j in order[:0:-1]:                                   # leaves first
            below[j].add(int(self.joint_bone[j]))
            below[up[j]] |= below[j]
        self.subtree_ptr = np.cumsum([0] + [len(x) for x in below]).astype(np.int64)
        self.subtree_bones = np.asarray([k for x in below for k in sorted(x)], dtype=np.int64)
        nb = J - 1
        self.nested = np.zeros((nb, nb), dtype=np.int64)        # see the class docstring
        for k in range(nb):
            for l in below[self.child[k]]:
                self.nested[k, l] = 1
                if l != k:
                    self.nested[l, k] = 2


@lru_cache(maxsize=64)
def _tree(parents: tuple) -> Tree:
    return Tree(parents)


def tree(skeleton) -> Tree:
    """The cached :class:`Tree` of a :class:`~st_opt.Skeleton`."""
    return _tree(skeleton.parent_tuple)
