"""A per-frame dense Structural Triangulation: the baseline of the core benchmark.

It builds, for one frame at a time, the full matrices of the formulation the
official implementation uses: the stacked camera matrix (3JC x 3J), the
block-diagonal weighted observation matrix (3JC x 3JC), the 3J x 3J Hessian D
of Eq. (4) in joint coordinates, the joint-from-bone map G, the root elimination of
Eq. (7), A and beta of Eq. (8), and the dense inverse of A; then runs SCA
with dense (J-1) x (J-1) and 3(J-1) x 3(J-1) matrices. Nothing is batched or
tree-structured. It is written from the equations, for timing and as an
independent check of the batched solver.
"""

from __future__ import annotations

import numpy as np


def dense_st_frame(parents, projections, keypoints, confidences, lengths, n_steps=3):
    """ST + SCA (length interpolation, as the official code) for one frame; joints (J, 3)."""
    parents = np.asarray(parents)
    J = parents.size
    root = int(np.flatnonzero(parents < 0)[0])
    C = projections.shape[0]
    # Eq. (4) with the full matrices: stacked camera blocks KR (3JC x 3J), the weighted
    # observation matrix W (3JC x 3JC, block-diagonal), D = 2 KR^T W KR and the linear term m.
    KR = np.zeros((3 * J * C, 3 * J))
    KT = np.zeros(3 * J * C)
    W = np.zeros((3 * J * C, 3 * J * C))
    for i in range(J):
        for k in range(C):
            r = 3 * (i * C + k)
            KR[r:r + 3, 3 * i:3 * i + 3] = projections[k, :, :3]
            KT[r:r + 3] = projections[k, :, 3]
            u, v = keypoints[k, i]
            E = np.array([[1.0, 0.0, -u], [0.0, 1.0, -v]])
            W[r:r + 3, r:r + 3] = confidences[k, i] * (E.T @ E)
    D = 2.0 * KR.T @ W @ KR
    m = -2.0 * KR.T @ W @ KT
    # Coordinates z = (root, bones in distal-joint order); X = G z.
    bones = [j for j in range(J) if j != root]
    Jb = np.zeros((3 * J, 3 * J))       # z = Jb X
    Jb[0:3, 3 * root:3 * root + 3] = np.eye(3)
    for k, j in enumerate(bones):
        r = 3 + 3 * k
        Jb[r:r + 3, 3 * j:3 * j + 3] = np.eye(3)
        Jb[r:r + 3, 3 * parents[j]:3 * parents[j] + 3] -= np.eye(3)
    G = np.linalg.inv(Jb)
    H = G.T @ D @ G
    g = G.T @ m
    # Eq. (7): the root minimiser for given bones, x0 = H00^-1 (g0 - H0b b).
    H00, H0b = H[:3, :3], H[:3, 3:]
    H00_inv = np.linalg.inv(H00)
    Qmap = np.vstack([-H00_inv @ H0b, np.eye(3 * J - 3)])
    pvec = np.concatenate([H00_inv @ g[:3], np.zeros(3 * J - 3)])
    A = Qmap.T @ H @ Qmap                                   # Eq. (8)
    beta = Qmap.T @ (g - H @ pvec)
    A_inv = np.linalg.inv(A)
    b = A_inv @ beta
    nb = J - 1
    E31 = np.kron(np.eye(nb), np.ones((3, 1)))             # (3nb, nb): bone -> its 3 coordinates
    T = A_inv
    for i in range(n_steps):
        s = np.linalg.norm(b.reshape(nb, 3), axis=1)
        target = (s * (n_steps - i - 1) + lengths) / (n_steps - i)
        Db = np.diag(b)
        lam = np.linalg.inv(E31.T @ Db @ T @ Db @ E31) @ (s**2 - target**2) / 4.0   # Eq. (14)
        T = T - 2.0 * T @ np.diag(E31 @ lam) @ T                                     # Eq. (15)
        b = T @ beta
    z = Qmap @ b + pvec
    return (G @ z).reshape(J, 3)
