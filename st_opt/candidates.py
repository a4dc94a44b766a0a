r"""Several candidate detections per view: choose, per frame and joint, the ones that fit the bones.

A detector run on every view of a scene with several people gives, per view, several
candidate detections of each joint (one per detected person, in an order that differs
from view to view and from frame to frame, with a limb now and then attached to the
wrong person). :func:`choose_candidates` picks, per frame and joint, which candidate of
which view to use, as aniposelib's ``triangulate_possible`` does, and uses the skeleton
to decide what the views alone cannot.

For each frame it minimises, exactly over a set of hypotheses, the cost

.. math::

    \sum_i u_i(h_i) + \sum_{\text{bones } (i, p)} b_i(h_i, h_p),

where :math:`h_i` is a *hypothesis* for joint i: a choice of one candidate or none in each
view, with the joint's position triangulated from the chosen ones.

- **Hypotheses.** Every pair of views and pair of candidates seeds a two-view point; each
  view then takes its candidate closest to that point if it re-projects within
  ``threshold`` pixels, and the point is refitted on them (twice). A hypothesis is kept only
  if every view it uses re-projects within ``threshold`` of its final point. Besides them:
  each single candidate alone (a joint seen in one view, placed later through its bone), and
  *unobserved* (no view). The ``max_hypotheses`` cheapest are kept per frame and joint.
- **Views** (:math:`u_i`, the MSAC score, in units of one view): a used view costs
  :math:`(e / \tau)^2`, with e its re-projection error in pixels and :math:`\tau` the
  threshold; a view that holds a candidate of the joint but is not used costs 1; a view
  without one costs nothing. More agreeing views are therefore better, and a disagreeing
  view is left out. A single-view hypothesis counts its one view as half unused (1/2): no
  second view checks it.
- **Bones** (:math:`b_i`): :math:`(\|X_i - X_p\| - L_i)^2 / ((\text{tol}\, L_i)^2 + 2 n^2)`
  between two triangulated hypotheses, with :math:`L_i` the bone's length, tol
  ``length_tolerance`` and n the length that :math:`\tau / 2` pixels span at the joints'
  depth (the detection noise of each end, so that a toe is not held tighter than the views
  can tell). For a single-view hypothesis, the distance from the other joint's point to the
  view's ray takes the place of :math:`\|X_i - X_p\|`, counted only when it exceeds
  :math:`L_i` (the ray then misses the bone's sphere). Each view in which the two joints take
  candidates of different index adds ``switch_cost``: a joint stays with its person unless
  the views or the bones say otherwise.

The tree of the skeleton makes the minimisation exact (dynamic programming from the leaves
to the root, vectorised over frames). Without lengths, they are estimated from the
sequence: the per-bone median over frames of a first choice made without bones. That first
choice has only the views and ``switch_cost`` to go by, so a body part that another person
shows in more views in most frames (hidden on the subject, visible on a bystander) is taken
from that person: give the lengths in such scenes.

Unlike aniposelib's ``triangulate_possible``, which takes per joint the combination of
smallest mean re-projection error, the score also counts the views each hypothesis leaves
unexplained (so that fewer views do not win by fitting more easily), and the bones tie the
joints of a frame together.

Use :func:`choose_candidates` on undistorted arrays, or
``st_opt.io.load_recording(..., candidates=True)`` on files (``st-opt triangulate
--candidates``).
"""

from __future__ import annotations

import contextlib
import warnings
from dataclasses import dataclass

import numpy as np

from ._linalg import inv3
from ._validation import as_float_array
from .exceptions import ProblemError
from .formulations.objectives import observation_rows
from .skeleton import Skeleton

__all__ = ["CandidateChoice", "choose_candidates"]

#: Frames handled at once (memory grows with frames x view pairs x candidates^2 x joints).
BLOCK_FRAMES = 100


@dataclass
class CandidateChoice:
    """The candidates chosen per frame, view and joint (:func:`choose_candidates`).

    Attributes
    ----------
    keypoints : ndarray, shape (F, C, J, 2)
        The chosen candidates' pixels (as given, undistorted); 0 where no candidate is used.
    confidences : ndarray, shape (F, C, J)
        Their confidences; 0 where no candidate is used. With ``keypoints``, the input of a
        :class:`~st_opt.Problem`.
    chosen : ndarray of int, shape (F, C, J)
        Index of the candidate used (on the candidate axis of the input), -1 where the view
        is not used for the joint.
    points : ndarray, shape (F, J, 3)
        The chosen hypotheses' triangulated points (calibration units); NaN for joints left
        with one view or none.
    cost : ndarray, shape (F,)
        The minimised cost of each frame (units of one view).
    bone_lengths : ndarray, shape (J-1,) or (F, J-1)
        The lengths the bones were held to (calibration units); NaN for a bone without one.
    lengths_estimated : bool
        True when ``bone_lengths`` were estimated from the sequence.
    """

    keypoints: np.ndarray
    confidences: np.ndarray
    chosen: np.ndarray
    points: np.ndarray
    cost: np.ndarray
    bone_lengths: np.ndarray
    lengths_estimated: bool

    @property
    def n_views(self) -> np.ndarray:
        """Views used per frame and joint, shape (F, J)."""
        return np.count_nonzero(self.chosen >= 0, axis=1)


def choose_candidates(skeleton: Skeleton, projections, keypoints, confidences, bone_lengths=None, *,
                      threshold: float = 40.0, length_tolerance: float = 0.25, switch_cost: float = 0.5,
                      max_hypotheses: int = 12) -> CandidateChoice:
    """Choose, per frame and joint, the candidate detections most consistent with the views and the bones.

    See the module documentation for the cost and how it is minimised.

    Parameters
    ----------
    skeleton : Skeleton
    projections : array_like, shape (C, 3, 4)
        Projection matrices to undistorted pixels.
    keypoints : array_like, shape (F, C, P, J, 2)
        Undistorted pixels of P candidates per view (P = the most people in any view; pad
        with confidence 0). NaN entries are missing candidates.
    confidences : array_like, shape (F, C, P, J)
        Candidate confidences, used as the weights of the triangulation; 0 marks a missing
        candidate.
    bone_lengths : array_like, shape (J-1,) or (F, J-1), optional
        Calibration units, bones ordered by distal joint; NaN entries leave a bone without a
        length term. Default: estimated from the sequence.
    threshold : float
        Pixels: the largest re-projection error of a used view (:math:`\\tau`).
    length_tolerance : float
        Relative bone-length error that costs as much as one unused view.
    switch_cost : float
        Cost of a view in which a joint and its parent take different candidates (units of one
        view: a detector's person grouping is believed unless half a view's worth of evidence
        says otherwise).
    max_hypotheses : int
        Hypotheses kept per frame and joint, at least 2 (the cheapest by their views' cost).

    Returns
    -------
    CandidateChoice

    Raises
    ------
    ProblemError
        Arguments of the wrong shape or value, named.
    """
    P = as_float_array(projections, "projections")
    if P.ndim != 3 or P.shape[1:] != (3, 4):
        raise ProblemError(f"projections: expected shape (C, 3, 4), got {P.shape}")
    C = P.shape[0]
    J = skeleton.n_joints
    x = as_float_array(keypoints, "keypoints")
    if x.ndim != 5 or x.shape[1] != C or x.shape[3] != J or x.shape[4] != 2:
        raise ProblemError(f"keypoints: expected shape (F, {C}, P, {J}, 2) (frames, cameras, candidates, joints), "
                           f"got {x.shape}")
    w = as_float_array(confidences, "confidences")
    if w.shape != x.shape[:-1]:
        raise ProblemError(f"confidences: expected shape {x.shape[:-1]}, got {w.shape}")
    if np.any(w < 0) or np.any(np.isnan(w)):
        raise ProblemError("confidences: expected weights >= 0 (0 = no candidate), got negative or NaN values")
    for name, value, low in (("threshold", threshold, 0.0), ("length_tolerance", length_tolerance, 0.0)):
        if not (isinstance(value, (int, float, np.number)) and np.isfinite(value) and value > low):
            raise ProblemError(f"{name}: expected a positive number, got {value!r}")
    if not (isinstance(switch_cost, (int, float, np.number)) and np.isfinite(switch_cost) and switch_cost >= 0):
        raise ProblemError(f"switch_cost: expected a number >= 0, got {switch_cost!r}")
    if isinstance(max_hypotheses, bool) or not isinstance(max_hypotheses, (int, np.integer)) or max_hypotheses < 2:
        raise ProblemError(f"max_hypotheses: expected an integer >= 2, got {max_hypotheses!r}")
    F = x.shape[0]
    present = (w > 0) & np.all(np.isfinite(x), axis=-1)
    x = np.where(present[..., None], x, 0.0)
    w = np.where(present, w, 0.0)
    options = dict(threshold=float(threshold), tolerance=float(length_tolerance), switch=float(switch_cost),
                   keep=int(max_hypotheses))
    frame = _dlt_frame(P)
    nb = skeleton.n_bones
    estimated = bone_lengths is None
    if estimated:                      # a first choice without bones gives the lengths
        first = _choose(skeleton, P, frame, x, w, np.full((F, nb), np.nan), **options)
        measured = skeleton.bone_lengths(first[1])                                   # (F, nb), NaN where unknown
        enough = np.isfinite(measured).sum(axis=0) >= 3
        with _quiet():
            lengths = np.where(enough, np.nanmedian(measured, axis=0), np.nan)
    else:
        lengths = _check_lengths(skeleton, bone_lengths, F)
    per_frame = np.broadcast_to(lengths, (F, nb))
    chosen, points, cost = _choose(skeleton, P, frame, x, w, per_frame, **options)
    take = np.maximum(chosen, 0)[:, :, None]                                     # (F, C, 1, J)
    kp = np.take_along_axis(x, take[..., None], axis=2)[:, :, 0]
    conf = np.take_along_axis(w, take, axis=2)[:, :, 0]
    used = chosen >= 0
    return CandidateChoice(keypoints=np.where(used[..., None], kp, 0.0), confidences=np.where(used, conf, 0.0),
                           chosen=chosen, points=points, cost=cost,
                           bone_lengths=lengths, lengths_estimated=estimated)


# -- implementation ----------------------------------------------------------------------------
@contextlib.contextmanager
def _quiet():
    """Silence numpy's all-NaN warnings inside a block (a bone never seen has no median)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def _check_lengths(skeleton, bone_lengths, F) -> np.ndarray:
    L = as_float_array(bone_lengths, "bone_lengths")
    nb = skeleton.n_bones
    if L.shape not in ((nb,), (F, nb)):
        raise ProblemError(f"bone_lengths: expected shape ({nb},) or ({F}, {nb}), got {L.shape}")
    if np.any(L[np.isfinite(L)] <= 0) or np.any(np.isinf(L)):
        raise ProblemError("bone_lengths: expected positive lengths (NaN for a bone without one)")
    return L


def _dlt_frame(P):
    """What every block needs from the cameras.

    - the projections in a world frame centred on the cameras and scaled by their spread (the
      two-view points and their refits solve the algebraic least squares of Eq. (4) for one
      joint there, which keeps the 3x3 systems well scaled whatever the units), with the centre
      and the spread that map back;
    - the camera centres (world);
    - per camera, the depth row (third row of P scaled to a unit direction: depth = row . [X, 1])
      and the focal length in pixels (from K K^T = M M^T, with M the left 3x3 block so scaled),
      which give the length a pixel spans at a point.
    """
    M = P[:, :, :3]
    centres = -np.einsum("cij,cj->ci", np.linalg.inv(M), P[:, :, 3])
    centre = centres.mean(axis=0)
    spread = float(np.linalg.norm(centres - centre, axis=1).mean()) or 1.0
    N = np.eye(4)
    N[:3, :3] *= spread
    N[:3, 3] = centre
    scale = np.linalg.norm(M[:, 2], axis=1)
    depth_rows = P[:, 2] / scale[:, None] * np.sign(np.linalg.det(M))[:, None]
    KKt = np.einsum("cij,ckj->cik", M, M) / scale[:, None, None] ** 2
    focal = np.sqrt(np.maximum(KKt[:, 1, 1] - KKt[:, 1, 2] ** 2, 0.0))
    return P @ N, centre, spread, centres, depth_rows, focal


def _choose(skeleton, P, frame, x, w, lengths, threshold, tolerance, switch, keep):
    """Blocks of frames through :func:`_choose_block`: (F, C, J) chosen, (F, J, 3) points, (F,) cost."""
    F = x.shape[0]
    out = [_choose_block(skeleton, P, frame, x[s:s + BLOCK_FRAMES], w[s:s + BLOCK_FRAMES],
                         lengths[s:s + BLOCK_FRAMES], threshold, tolerance, switch, keep)
           for s in range(0, F, BLOCK_FRAMES)]
    if not out:
        C, J = x.shape[1], x.shape[3]
        return np.zeros((0, C, J), int), np.zeros((0, J, 3)), np.zeros(0)
    return tuple(np.concatenate(parts) for parts in zip(*out))


def _fit(blocks):
    """Least-squares points of summed 4x4 normal blocks (..., 4, 4) -> (..., 3), NaN where singular."""
    H, det = inv3(blocks[..., :3, :3], with_det=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        X = -np.einsum("...ab,...b->...a", H, blocks[..., :3, 3])
    ok = np.isfinite(X).all(-1) & (np.abs(det) > 1e-12 * np.abs(blocks[..., :3, :3]).max(axis=(-1, -2)) ** 3)
    return np.where(ok[..., None], X, np.nan)


def _pixel_errors(Pn, X, x):
    """Distances (F, S, C, P, J) from candidates x (F, C, P, J, 2) to the projections of X (F, S, J, 3)."""
    h = np.tensordot(X, Pn[:, :, :3], axes=([-1], [-1])) + Pn[:, :, 3]                     # (F, S, J, C, 3)
    h = np.moveaxis(h, 3, 2)                                                              # (F, S, C, J, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        u, v = h[..., 0] / h[..., 2], h[..., 1] / h[..., 2]
    d = np.hypot(u[:, :, :, None] - x[:, None, ..., 0], v[:, :, :, None] - x[:, None, ..., 1])
    return np.where((h[..., 2] > 0)[:, :, :, None], d, np.inf)


def _choose_block(skeleton, P, frame, x, w, lengths, threshold, tolerance, switch, keep):
    Pn, centre, spread, centres, depth_rows, focal = frame
    F, C, Pc, J = w.shape
    present = w > 0
    # 4x4 normal block of every candidate observation: w r^T r with r the two rows of Eq. (4)
    rows = observation_rows(np.broadcast_to(Pn, (F, C, 3, 4)), x.reshape(F, C, Pc * J, 2))
    blocks = np.einsum("fcn,fcnra,fcnrb->fcnab", w.reshape(F, C, Pc * J), rows, rows, optimize=True)
    blocks = blocks.reshape(F, C, Pc, J, 4, 4)
    available = present.any(axis=2)                                                       # (F, C, J)
    n_available = available.sum(axis=1)                                                   # (F, J)
    cam = np.arange(C)

    # seeds: one candidate in each of two views
    filled = present.any(axis=(0, 3))                      # (C, P): slots some frame of the block fills
    seeds = [(a, i, b, k) for a in range(C) for b in range(a + 1, C) for i in range(Pc) for k in range(Pc)
             if filled[a, i] and filled[b, k]]
    S = len(seeds)
    chosen = np.full((F, S, C, J), -1, dtype=int)
    X = np.full((F, S, J, 3), np.nan)
    if S:
        sa, si, sb, sk = (np.array(v) for v in zip(*seeds))
        X = _fit(blocks[:, sa, si] + blocks[:, sb, sk])                                   # (F, S, J, 3)
        X[~(present[:, sa, si] & present[:, sb, sk])] = np.nan
        for _ in range(2):                                  # each view takes its closest candidate; refit
            err = _pixel_errors(Pn, np.nan_to_num(X), x)                                   # (F, S, C, P, J)
            err = np.where(present[:, None], err, np.inf)
            best = np.argmin(err, axis=3)                                                 # (F, S, C, J)
            close = np.take_along_axis(err, best[:, :, :, None], axis=3)[:, :, :, 0] <= threshold
            chosen = np.where(close & np.isfinite(X).all(-1)[:, :, None], best, -1)
            X = _fit(_summed_blocks(blocks, chosen))
        err = _pixel_errors(Pn, np.nan_to_num(X), x)
        used_err = np.take_along_axis(err, np.maximum(chosen, 0)[:, :, :, None], axis=3)[:, :, :, 0]
        used_err = np.where(chosen >= 0, used_err, 0.0)                                   # (F, S, C, J)
        valid = (np.isfinite(X).all(-1) & ((chosen >= 0).sum(axis=2) >= 2)
                 & np.all((chosen < 0) | (used_err <= threshold), axis=2))                # (F, S, J)
        unary = (np.where(chosen >= 0, (used_err / threshold) ** 2, available[:, None].astype(float))).sum(axis=2)
        unary = np.where(valid, unary, np.inf)
        chosen = np.where(valid[:, :, None], chosen, -1)
    else:
        unary = np.zeros((F, 0, J))
    # single views, then "unobserved"
    single = np.full((F, C * Pc, C, J), -1, dtype=int)
    for c in range(C):
        for p in range(Pc):
            single[:, c * Pc + p, c] = np.where(present[:, c, p], p, -1)
    single_cost = np.where(present.reshape(F, C * Pc, J), n_available[:, None] - 0.5, np.inf)
    chosen = np.concatenate([chosen, single, np.full((F, 1, C, J), -1, dtype=int)], axis=1)   # (F, H0, C, J)
    unary = np.concatenate([unary, single_cost, n_available[:, None].astype(float)], axis=1)  # (F, H0, J)
    X = np.concatenate([X, np.full((F, C * Pc + 1, J, 3), np.nan)], axis=1)
    # one hypothesis per distinct choice, the cheapest `keep` of them
    key = ((chosen + 1) * (Pc + 1) ** cam[None, None, :, None]).sum(axis=2)                 # (F, H0, J)
    order = _sort_by(key, unary)
    key_sorted = np.take_along_axis(key, order, axis=1)
    repeat = np.zeros_like(key_sorted, dtype=bool)
    repeat[:, 1:] = key_sorted[:, 1:] == key_sorted[:, :-1]
    unary_sorted = np.where(repeat, np.inf, np.take_along_axis(unary, order, axis=1))
    H = min(keep, unary.shape[1])
    top = np.argsort(unary_sorted, axis=1, kind="stable")[:, :H]                          # (F, H, J)
    pick = np.take_along_axis(order, top, axis=1)
    unary = np.take_along_axis(unary_sorted, top, axis=1).transpose(0, 2, 1)              # (F, J, H)
    chosen = np.take_along_axis(chosen, pick[:, :, None], axis=1).transpose(0, 3, 1, 2)   # (F, J, H, C)
    X = np.take_along_axis(X, pick[..., None], axis=1).transpose(0, 2, 1, 3)             # (F, J, H, 3), normalised
    X = X * spread + centre                                                               # world units
    # rays of single-view hypotheses: origin (camera centre) and unit direction, world units
    n_used = (chosen >= 0).sum(axis=-1)
    view = np.argmax(chosen >= 0, axis=-1)                                                # (F, J, H)
    cand = np.take_along_axis(chosen, view[..., None], axis=-1)[..., 0]
    fi, ji = np.meshgrid(np.arange(F), np.arange(J), indexing="ij")
    pix = x[fi[..., None], view, np.maximum(cand, 0), ji[..., None]]                      # (F, J, H, 2)
    direction = np.einsum("fjhab,fjhb->fjha", np.linalg.inv(P[:, :, :3])[view],
                          np.concatenate([pix, np.ones(pix.shape[:-1] + (1,))], -1))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    is_ray = n_used == 1
    origin = np.where(is_ray[..., None], centres[view], np.nan)
    direction = np.where(is_ray[..., None], direction, np.nan)
    # the length that threshold / 2 pixels span at the hypotheses' depth: detection noise seen in 3D
    with np.errstate(invalid="ignore", divide="ignore"), _quiet():
        span = (np.einsum("ca,fjha->fjhc", depth_rows[:, :3], X) + depth_rows[:, 3]) / focal
        noise = 0.5 * threshold * np.nanmedian(np.where(span > 0, span, np.nan))
    noise = float(noise) if np.isfinite(noise) else 0.0
    # dynamic programming from the leaves to the root
    to_go = unary.copy()                                                                  # (F, J, H)
    argbest = {}
    for j in skeleton.order[::-1]:
        parent = skeleton.parents[j]
        if parent < 0:
            continue
        bone = int(np.flatnonzero(skeleton.bones == j)[0])
        pair = _bone_cost(X[:, j], X[:, parent], origin[:, j], direction[:, j], origin[:, parent],
                          direction[:, parent], lengths[:, bone], tolerance, noise)       # (F, Hj, Hp)
        differ = ((chosen[:, j, :, None, :] >= 0) & (chosen[:, parent, None, :, :] >= 0)
                  & (chosen[:, j, :, None, :] != chosen[:, parent, None, :, :])).sum(axis=-1)
        total = to_go[:, j, :, None] + pair + switch * differ                             # (F, Hj, Hp)
        argbest[j] = np.argmin(total, axis=1)                                             # (F, Hp)
        to_go[:, parent] += np.min(total, axis=1)
    state = np.zeros((F, J), dtype=int)
    root = skeleton.root
    state[:, root] = np.argmin(to_go[:, root], axis=1)
    cost = np.min(to_go[:, root], axis=1)
    for j in skeleton.order:
        if j != root:
            state[:, j] = np.take_along_axis(argbest[j], state[:, skeleton.parents[j], None], axis=1)[:, 0]
    final = np.take_along_axis(chosen, state[:, :, None, None], axis=2)[:, :, 0]          # (F, J, C)
    points = np.take_along_axis(X, state[:, :, None, None], axis=2)[:, :, 0]             # (F, J, 3)
    return final.transpose(0, 2, 1), points, cost


def _summed_blocks(blocks, chosen):
    """Sum over views of the chosen candidates' normal blocks: (F, C, P, J, 4, 4), (F, S, C, J) -> (F, S, J, 4, 4)."""
    F, C, _, J = blocks.shape[:4]
    fi = np.arange(F)[:, None, None]
    ji = np.arange(J)[None, None, :]
    total = np.zeros(chosen.shape[:2] + (J, 4, 4))
    for c in range(C):
        k = chosen[:, :, c]                                                               # (F, S, J)
        total += np.where((k >= 0)[..., None, None], blocks[fi, c, np.maximum(k, 0), ji], 0.0)
    return total


def _sort_by(key, unary):
    """Per frame and joint, hypotheses ordered by key, then by cost: (F, H0, J) indices."""
    by_cost = np.argsort(unary, axis=1, kind="stable")
    by_key = np.argsort(np.take_along_axis(key, by_cost, axis=1), axis=1, kind="stable")
    return np.take_along_axis(by_cost, by_key, axis=1)


def _bone_cost(Xc, Xp, oc, dc, op, dp, L, tolerance, noise):
    """Bone term between every child and parent hypothesis, (F, Hc, Hp); 0 where it cannot be told.

    The residual is scaled by sqrt((tolerance L)^2 + 2 noise^2): the length tolerance, and the
    detection noise of the two ends (``noise``: the length ``threshold / 2`` pixels span at the
    joints' depth), so that a short bone (a toe) is not held tighter than the views can tell.
    """
    with np.errstate(invalid="ignore"):
        both = np.linalg.norm(Xc[:, :, None] - Xp[:, None], axis=-1)                      # (F, Hc, Hp)
        child_ray = _ray_distance(oc[:, :, None], dc[:, :, None], Xp[:, None])            # child seen once
        parent_ray = _ray_distance(op[:, None], dp[:, None], Xc[:, :, None])              # parent seen once
        Lb = L[:, None, None]
        r = np.where(np.isfinite(both), both - Lb,
                     np.where(np.isfinite(child_ray), np.maximum(child_ray - Lb, 0.0),
                              np.where(np.isfinite(parent_ray), np.maximum(parent_ray - Lb, 0.0), 0.0)))
        cost = r ** 2 / ((tolerance * Lb) ** 2 + 2 * noise ** 2)
    return np.where(np.isfinite(cost), cost, 0.0)


def _ray_distance(origin, direction, point):
    """Distance from ``point`` to the line ``origin + s direction`` (unit direction), broadcast."""
    v = point - origin
    return np.linalg.norm(v - np.sum(v * direction, axis=-1, keepdims=True) * direction, axis=-1)
