r"""Joints seen by fewer than two views, placed by their bones: the closed form's cheap path.

A joint that one view sees (or none) makes the Hessian A of Eq. (8) singular (Property 1),
and the linearisation behind ST's Eq. (14) no longer holds. When such joints hang off the
well-observed part of the skeleton (every joint below an under-observed one is itself
under-observed, and the root is seen by two views), the frame separates:

1. ST (with SCA and its own checks) solves the well-observed part, a sub-skeleton rooted at
   the same joint with the same bone lengths;
2. each under-observed joint is then placed from its parent outwards, on the sphere of its
   bone length around its parent:

   * seen by one view: where the view's ray meets the sphere (the algebraic residual of that
     view vanishes there), the intersection in front of the camera nearest the frame's prior
     centre (the centroid of its well-observed joints, which the weak prior of
     :mod:`st_opt.formulations.reduced` pulls towards and which breaks the tie as the exact
     optimum does); when the ray misses the sphere, the sphere's point nearest the ray;
   * seen by no view: the sphere's point nearest the prior centre (the weak prior's own
     minimiser on the sphere).

The under-observed joints do not pull the well-observed part here (with one view, they
reach a zero residual wherever the ray meets the sphere, which the exact optimum uses too;
when the ray misses, their small residual is left out). Frames where under-observed joints
sit between well-observed ones are not separable this way; ``st`` leaves them to the exact
solver. The frames stay flagged ``partial`` by the shared diagnostics.
"""

from __future__ import annotations

import numpy as np

from ..skeleton import Skeleton

__all__ = ["separable_frames", "place_under_observed"]


def separable_frames(problem) -> np.ndarray:
    """Frames (F,) with under-observed joints that all hang off the well-observed part: the root and at
    least one other joint seen by two views, and no well-observed joint below an under-observed one."""
    skel = problem.skeleton
    determined = problem.determined_joints()
    under = ~determined
    child = skel.bones
    below_under = determined[:, child] & under[:, skel.parents[child]]          # a seen joint under an unseen one
    return under.any(axis=1) & determined[:, skel.root] & ~below_under.any(axis=1) & (determined.sum(axis=1) >= 2)


def place_under_observed(problem, frames, solve_part):
    """Solve ``frames`` (indices of separable frames) by ST on the well-observed part, then place the rest.

    Parameters
    ----------
    problem : Problem
        With fixed bone lengths.
    frames : ndarray of int
    solve_part : callable
        ``solve_part(sub_problem) -> SolverOutput``: ST on a problem whose joints are all well observed.

    Returns
    -------
    joints : ndarray (F', J, 3)
    outputs : list of (indices into ``frames``, kept joints (J,) bool, SolverOutput)
        One per pattern of well-observed joints: the sub-problems' outputs, for their statuses,
        multipliers and notices.
    """
    from ..formulations.problem import Problem
    skel = problem.skeleton
    frames = np.asarray(frames, dtype=np.intp)
    determined = problem.determined_joints()[frames]
    joints = np.full((frames.size, skel.n_joints, 3), np.nan)
    outputs = []
    patterns, which = np.unique(determined, axis=0, return_inverse=True)
    for p, keep in enumerate(patterns):
        rows = np.flatnonzero(which.ravel() == p)
        idx = frames[rows]
        sub_skel, sub_bones = _sub_skeleton(skel, keep)
        lengths = problem.bone_lengths[idx][:, sub_bones]
        sub = Problem(sub_skel, problem.projections[idx], problem.keypoints[idx][:, :, keep],
                      problem.confidences[idx][:, :, keep], lengths)
        out = solve_part(sub)
        joints[rows[:, None], np.flatnonzero(keep)[None, :]] = out.joints
        outputs.append((rows, keep, out))
    _place(problem, frames, joints, determined)
    return joints, outputs


def _sub_skeleton(skel, keep):
    """The skeleton of the joints ``keep`` (a subtree holding the root), and the original bone index of each
    of its bones."""
    kept = np.flatnonzero(keep)
    new = np.full(skel.n_joints, -1, dtype=np.intp)
    new[kept] = np.arange(kept.size)
    parents = np.where(skel.parents[kept] >= 0, new[np.maximum(skel.parents[kept], 0)], -1)
    sub = Skeleton(parents, [skel.names[j] for j in kept], name=f"{skel.name or 'skeleton'} (well observed)")
    return sub, np.array([skel.bone_index(int(kept[j])) for j in sub.bones], dtype=np.intp)


def _place(problem, frames, joints, determined):
    """Place the under-observed joints of ``joints`` (F', J, 3; the others filled) from parent to child."""
    skel = problem.skeleton
    P = problem.projections[frames]                                               # (F', C, 3, 4)
    x, w = problem.keypoints[frames], problem.confidences[frames]
    X0 = problem.algebraic.per_joint_minimisers_or_zero()[frames]                 # per-joint LS points
    n = np.maximum(determined.sum(axis=1), 1)
    centre = np.einsum("fj,fja->fa", determined, X0) / n[:, None]                  # the weak prior's centre
    M, p4 = P[..., :3], P[..., 3]
    Minv = np.linalg.inv(M)
    cam = -np.einsum("fcab,fcb->fca", Minv, p4)                                   # camera centres (F', C, 3)
    orient = np.sign(np.linalg.det(M))                                            # (F', C)
    L = problem.bone_lengths[frames]
    F = frames.size
    for j in skel.order[1:]:
        todo = ~determined[:, j]
        if not todo.any():
            continue
        parent = joints[:, skel.parents[j]]                                       # placed already
        length = L[:, skel.bone_index(int(j))]
        toward = _towards(centre - parent, joints, skel, j)
        placed = parent + length[:, None] * toward                                # no view: nearest the centre
        views = w[:, :, j] > 0
        one = todo & views.any(axis=1)
        if one.any():
            k = np.argmax(views, axis=1)                                          # the view that sees it
            r = np.arange(F)
            pix = np.concatenate([x[r, k, j], np.ones((F, 1))], axis=1)
            d = np.einsum("fab,fb->fa", Minv[r, k], pix) * orient[r, k][:, None]
            d /= np.linalg.norm(d, axis=1, keepdims=True)                         # the ray, forwards
            placed = np.where(one[:, None], _on_ray(cam[r, k], d, parent, length, centre, toward), placed)
        joints[todo, j] = placed[todo]


def _towards(v, joints, skel, j):
    """Unit vectors along v (F', 3); where v vanishes, along the parent's own bone (or the vertical)."""
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    p = skel.parents[j]
    fallback = np.tile([0.0, 0.0, 1.0], (v.shape[0], 1))
    if skel.parents[p] >= 0:
        b = joints[:, p] - joints[:, skel.parents[p]]
        bn = np.linalg.norm(b, axis=1, keepdims=True)
        fallback = np.where(bn > 0, b / np.where(bn > 0, bn, 1.0), fallback)
    return np.where(norm > 1e-12 * np.maximum(np.abs(v).max(axis=1, keepdims=True), 1.0),
                    v / np.where(norm > 0, norm, 1.0), fallback)


def _on_ray(origin, d, centre_sphere, radius, prior, toward):
    """Per frame, the point of the ray ``origin + t d`` on the sphere (centre, radius): the intersection in
    front of the camera (t > 0) nearest ``prior``, or either nearest ``prior`` when none is in front; where
    the ray misses the sphere, the sphere's point nearest the ray. Shape (F', 3)."""
    o = origin - centre_sphere
    b = np.einsum("fa,fa->f", d, o)
    c = np.einsum("fa,fa->f", o, o) - radius ** 2
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    t = np.stack([-b - root, -b + root], axis=1)                                  # (F', 2)
    points = origin[:, None] + t[..., None] * d[:, None]
    dist = np.linalg.norm(points - prior[:, None], axis=-1)
    dist = np.where(t > 0, dist, dist + np.inf)
    dist = np.where(np.isfinite(dist).any(axis=1, keepdims=True), dist, np.linalg.norm(points - prior[:, None], axis=-1))
    hit = points[np.arange(len(t)), np.argmin(dist, axis=1)]
    q = origin + (-b)[:, None] * d - centre_sphere                               # nearest point of the line
    qn = np.linalg.norm(q, axis=1, keepdims=True)
    miss = centre_sphere + radius[:, None] * np.where(qn > 0, q / np.where(qn > 0, qn, 1.0), toward)
    return np.where((disc >= 0)[:, None], hit, miss)
