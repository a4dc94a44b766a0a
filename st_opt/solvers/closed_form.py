r"""Structural Triangulation (ST) with the Step Constraint Algorithm (SCA).

Eq. (14)-(15): linearising :math:`(A + 2\Lambda)^{-1} \approx T - 2 T \Lambda T`
around the current inverse approximation T and the current bone vectors
:math:`b = T\beta`, the squared lengths change to first order by
:math:`-4\,(D_b^T T D_b)\,\lambda`, where :math:`D_b` places each :math:`b_j`
in its bone's column. ST solves the 16x16 (J-1 square) system

.. math::

    (D_b^T T D_b)\,\lambda = \tfrac14 (\|b\|^2 - \ell^2)          \qquad (14)

for the target lengths :math:`\ell`, then updates
:math:`T \leftarrow T - 2 T \Lambda T` and :math:`b \leftarrow T \beta
= b - 2 T \Lambda b` (Eq. 15).

SCA (Algorithm 1) reaches the target lengths in ``n_steps`` steps. Step i
(0-based) aims at

* ``interpolation="length"`` (the official code):
  :math:`\ell = (\|b\| (N-i-1) + L) / (N-i)`;
* ``interpolation="squared"`` (Eq. 16 as printed):
  :math:`\ell^2 = (\|b\|^2 (N-i-1) + L^2) / (N-i)`.

As in the official code, each step's multipliers use the current
approximation :math:`T^{(i-1)}` (not :math:`T^{(0)} = A^{-1}`).

Every step runs through the tree, frame by frame in compiled code
(:func:`st_opt._kernels.structural_triangulation`): with :math:`T^{(i)} = S K^{(i)} S^T`,
:math:`K^{(0)} = \tfrac12 H^{-1}` is block-diagonal over joints and an update only couples
joints further apart along the tree, :math:`K^{(q+1)} = K^{(q)} - 2 K^{(q)} (S^T\Lambda_q S) K^{(q)}`
(distance :math:`2^q - 1`); each step needs :math:`K^{(i-1)}` only (the system is
:math:`D_b^T Y - 2 Y^T \Lambda_{i-1} Y` with :math:`Y = T^{(i-1)} D_b`), all products run over
that sparsity, and the (J-1)-square system of Eq. (14) is solved by a sparse Cholesky
factorisation in a fill-reducing order (LU with pivoting where it is not positive definite). Once
the coupling reaches most pairs of joints (after about :math:`\log_2` of the tree's diameter
steps: 3 on h36m), that level is handled as a full (3J)-square matrix, which the algorithm then
is; the default 3 steps never get there on trees of 17 joints or more.
"""

from __future__ import annotations

import numpy as np

from .._validation import check_int
from ..exceptions import ProblemError
from ..formulations.constraints import BoneLengths
from .._warnings import Notice
from ..result import SolverOutput, Status
from ._placement import place_under_observed, separable_frames
from .base import Solver, get_solver, register

__all__ = ["StructuralTriangulation"]

@register
class StructuralTriangulation(Solver):
    """``st``: Structural Triangulation, with SCA when ``n_steps > 1``.

    Options
    -------
    n_steps : int, default 3
        Number of SCA steps, from 1 (plain ST, Eq. 14-15) to :attr:`MAX_STEPS` (100). The
        bound only stops a typo from running for minutes: each step costs about as much as
        the first, and in the virtual study (docs/virtual-study) 9 steps already give the
        same joints as 3 to 0.1 mm wherever SCA converges.
    interpolation : {"length", "squared"}, default "length"
        How the intermediate target lengths are interpolated (see the module docs).
    fallback : {"newton", "none"}, default "newton"
        What happens to a frame whose SCA result cannot be trusted:

        * SCA *diverged*: a step grew the largest bone-length error by more than half, the
          last step ended with a larger error than the unconstrained start, or a value
          turned non-finite;
        * A is (nearly) singular (Property 1): a joint is seen by views whose rays are nearly
          parallel, or a joint seen by fewer than two views sits between well-observed ones,
          where the linearisation of Eq. (14) does not hold;
        * the result misses the given lengths: some bone's relative error
          ``| |b_j| - L_j | / L_j`` exceeds ``max_violation``.

        With ``"newton"`` such frames are re-solved by the exact solver (recorded in
        ``extras["fallback"]``). With ``"none"`` they keep the SCA result, flagged
        ``numerical_error`` (diverged or singular) or ``inaccurate`` (lengths missed).
    max_violation : float, default 0.05
        The largest relative bone-length error a ``solved`` frame may keep: 0.05 is 5% of
        that bone's given length. ``float("inf")`` turns the check off (the official
        algorithm's behaviour). Each frame's worst relative error before any fallback is in
        ``extras["relative_violation"]``.

    Notes
    -----
    Joints seen by one view or none, when they hang off the well-observed part (nothing seen
    by two views below them), do not send the frame to the exact solver: ST solves the
    well-observed part and each such joint is placed on its bone's sphere, on its view's ray
    (:mod:`st_opt.solvers._placement`). Those frames are ``extras["single_view_rule"]``; they
    are flagged ``partial`` as before.
    """

    #: The largest number of SCA steps ``n_steps`` accepts.
    MAX_STEPS = 100

    name = "st"
    supported_constraints = (BoneLengths,)
    requires_bone_lengths = True
    parallel_frames = True

    def run(self, problem, n_steps=3, interpolation="length", fallback="newton", max_violation=0.05) -> SolverOutput:
        n_steps = self._checked(n_steps, interpolation, fallback, max_violation)
        L = problem.bone_lengths
        F = problem.n_frames
        from .. import _kernels
        bones, joints, lam, violation = _sca(problem, int(n_steps), interpolation)
        diverged = _diverged(violation)
        relative = _kernels.relative_length_errors(bones, _kernels.frame_major(L))           # (F,)
        # Property 1: where a joint is under-observed or its views are nearly parallel, A is (nearly)
        # singular and the linearisation behind Eq. (14) is not valid: those frames go to the exact solver.
        determined = problem.determined_joints()
        ill = (problem.joint_conditioning() < problem.ILL_CONDITIONED) & determined
        ill_frames = ill.any(axis=1)
        if problem.all_determined:                                    # the common case: nothing under-observed
            rule = np.zeros(F, dtype=bool)
        else:
            rule = separable_frames(problem) & ~ill_frames            # placed by the single-view rule
        if rule.any():
            # ST alone on the well-observed part; frames it cannot solve there join the others that go to the
            # exact solver below, in one call (newton's cost is per call as much as per frame)
            placed = self._place(problem, rule, joints, relative, dict(
                n_steps=n_steps, interpolation=interpolation, fallback="none", max_violation=max_violation))
            if fallback == "newton":
                rule[placed["frames"][~placed["solved"]]] = False
                placed = {k: (v[rule[placed["frames"]]] if k != "notices" else v) for k, v in placed.items()}
                placed["notices"] = [n for n in (_only(n, placed["frames"]) for n in placed["notices"]) if n]
        if problem.all_determined:
            singular = ill_frames
            diverged |= singular
        else:
            singular = (~determined.all(axis=1) | ill_frames) & ~rule
            diverged |= singular & determined.any(axis=1)
            diverged &= ~rule
        # The result is compared with the lengths it was given: a frame that still misses a bone by more
        # than max_violation of its length is not a solution, however smoothly SCA got there.
        missed = ~diverged & (relative > max_violation) & ~rule
        if (diverged | missed).any():
            status = Status.array(np.where(diverged, Status.NUMERICAL_ERROR.value,
                                           np.where(missed, Status.INACCURATE.value, Status.SOLVED.value)))
        else:
            status = Status.array(Status.SOLVED, F)
        out = _output(joints, lam, violation, relative, status, rule, n_steps, interpolation, max_violation)
        multipliers, extras = out.multipliers, out.extras
        message = ""
        notices = []
        lower = certified = None             # st itself proves nothing; the frames newton re-solves keep its bound
        if rule.any():
            idx = np.flatnonzero(rule)
            status[idx], multipliers[idx], extras["fallback"][idx] = placed["status"], placed["multipliers"], \
                placed["fallback"]
            notices += placed["notices"]
        if (diverged | missed).any():
            idx = np.flatnonzero(diverged | missed)
            parts = []
            resolved = "re-solved with newton (extras['fallback'])"
            then = resolved if fallback == "newton" else "flagged 'numerical_error' (fallback='none')"
            if (diverged & ~singular).any():
                parts.append(f"SCA diverged in {int((diverged & ~singular).sum())} frame(s)")
                notices.append(Notice(f"st: SCA diverged in {{count}} frame(s) (frames {{frames}}); {then}",
                                      np.flatnonzero(diverged & ~singular)))
            if (diverged & singular).any():
                parts.append(f"A is (nearly) singular in {int((diverged & singular).sum())} frame(s) "
                             f"(under-observed or ill-conditioned joints)")
                notices.append(Notice(f"st: A is (nearly) singular in {{count}} frame(s) (under-observed or "
                                      f"ill-conditioned joints; frames {{frames}}); {then}",
                                      np.flatnonzero(diverged & singular)))
            if missed.any():
                limit = f"{100 * float(max_violation):g}%"
                parts.append(f"a bone misses its given length by more than {limit} in {int(missed.sum())} frame(s)")
                notices.append(Notice(
                    f"st: a bone misses its given length by more than {limit} (max_violation) in {{count}} frame(s) "
                    f"(frames {{frames}}); " + (resolved if fallback == "newton"
                                                 else "flagged 'inaccurate' (fallback='none')"),
                    np.flatnonzero(missed)))
            message = "st: " + " and ".join(parts)
            if fallback == "newton":
                newton = get_solver("newton")
                exact = newton.run(problem.subset(idx), **newton.defaults)
                joints[idx], multipliers[idx] = exact.joints, exact.multipliers
                status[idx] = Status.array(exact.status)
                # newton's bound and certificate of the frames it solved (status 'optimal' means certified)
                lower = np.full(F, np.nan) if lower is None else lower
                certified = np.zeros(F, dtype=bool) if certified is None else certified
                lower[idx] = np.nan if exact.lower_bound is None else exact.lower_bound
                certified[idx] = False if exact.certified is None else exact.certified
                extras["fallback"][idx] = True
                notices += [n.remapped(idx) for n in exact.notices]
                message += "; re-solved with newton (extras['fallback'])"
        out.message, out.notices, out.lower_bound, out.certified = message, notices, lower, certified
        return out

    def _checked(self, n_steps, interpolation, fallback, max_violation) -> int:
        """Refuse bad option values (naming the option); returns ``n_steps``."""
        n_steps = check_int(n_steps, "n_steps", 1, self.MAX_STEPS)
        if isinstance(max_violation, bool) or not isinstance(max_violation, (int, float, np.integer, np.floating)) \
                or not max_violation > 0:
            raise ProblemError(f"max_violation: expected a relative bone-length error > 0 (0.05 = 5%; inf: no check), "
                               f"got {max_violation!r}")
        if interpolation not in ("length", "squared"):
            raise ProblemError(f"interpolation: expected 'length' or 'squared', got {interpolation!r}")
        if fallback not in ("newton", "none"):
            raise ProblemError(f"fallback: expected 'newton' or 'none', got {fallback!r}")
        return n_steps

    def frame_step(self, problem, options):
        """The compiled one-frame ST (see :meth:`Solver.frame_step`): the same kernel and checks as :meth:`run`;
        None for a frame SCA did not solve (diverged, or a bone beyond ``max_violation``), which :meth:`run`
        hands to the fallback or flags."""
        n_steps = self._checked(**options)
        interpolation, max_violation = options["interpolation"], options["max_violation"]
        from .. import _kernels
        from ..formulations.reduced import ReducedQuadratic
        fm = _kernels.frame_major
        P, L = fm(problem.projections), fm(problem.bone_lengths)
        fixed = (bool(interpolation == "squared"), float(max_violation)) + \
            _kernels.sca_plan(problem.skeleton.parent_tuple, n_steps).arguments
        weight = float(ReducedQuadratic.PRIOR_WEIGHT)
        status, rule = Status.array(Status.SOLVED, 1), np.zeros(1, dtype=bool)

        def step(keypoints, confidences):
            # the kernel of _sca, with the checks of run() (diverged, or beyond max_violation) in the same call
            _, joints, lam, violation, relative, solved = _kernels.structural_triangulation_checked(
                P, keypoints, confidences, L, True, weight, n_steps, *fixed)
            if not solved[0]:
                return None
            return _output(joints, lam, violation, relative, status.copy(), rule.copy(), n_steps, interpolation,
                           max_violation)
        return step


    def _place(self, problem, rule, joints, relative, options):
        """Frames ``rule`` (separable, see :mod:`._placement`): ST (with ``options``) on their well-observed joints,
        the others placed by their bones. Fills ``joints`` and ``relative`` of those frames; returns their
        statuses, multipliers, fallback flags and notices."""
        idx = np.flatnonzero(rule)
        placed, parts = place_under_observed(problem, idx, lambda sub: self.run(sub, **options))
        joints[idx] = placed
        L = problem.bone_lengths[idx]
        with np.errstate(invalid="ignore", divide="ignore"):
            relative[idx] = np.max(np.abs(problem.skeleton.bone_lengths(placed) - L) / L, axis=-1)
        status = Status.array(Status.SOLVED, idx.size)
        multipliers = np.zeros((idx.size, problem.skeleton.n_bones))   # a placed bone: no multiplier (0)
        used = np.zeros(idx.size, dtype=bool)
        notices = []
        for rows, keep, out in parts:
            status[rows] = Status.array(out.status)
            sub_bones = [problem.skeleton.bone_index(int(j)) for j in np.flatnonzero(keep) if j != problem.skeleton.root]
            multipliers[rows[:, None], np.asarray(sub_bones, dtype=np.intp)[None, :]] = out.multipliers
            used[rows] = out.extras["fallback"]
            notices += [n.remapped(idx[rows]) for n in out.notices]
        return {"frames": idx, "status": status, "multipliers": multipliers, "fallback": used, "notices": notices,
                "solved": np.array([st is Status.SOLVED for st in status], dtype=bool)}


def _output(joints, lam, violation, relative, status, rule, n_steps, interpolation, max_violation) -> SolverOutput:
    """ST's output for its frames as SCA left them (joints (F, J, 3), the multipliers of every step (F, N, J-1)
    and the largest bone-length errors before and after each step (F, N + 1), the relative bone-length
    errors (F,)), with ``status``; the multipliers are the last step's (a copy: the fallbacks replace some)."""
    F = len(joints)
    extras = {"step_multipliers": lam, "step_feasibility": violation, "n_steps": int(n_steps),
              "interpolation": interpolation, "fallback": np.zeros(F, dtype=bool), "relative_violation": relative,
              "max_violation": float(max_violation), "single_view_rule": rule}
    return SolverOutput(joints=joints, status=status, iterations=np.full(F, int(n_steps)),
                        multipliers=lam[:, -1].copy(), kkt_multipliers=False, extras=extras)


def _only(notice, frames):
    """``notice`` restricted to ``frames``, or None when it concerns none of them."""
    keep = np.isin(notice.frames, frames)
    if not keep.any():
        return None
    labels = tuple(label for label, k in zip(notice.labels, keep) if k) if notice.labels else ()
    return Notice(notice.message, notice.frames[keep], notice.category, labels)


def _diverged(violation: np.ndarray) -> np.ndarray:
    """Frames whose SCA went wrong, from the (F, N + 1) largest bone-length errors per step: a step
    grew the error by more than half, the last ended above the start, or a value is not finite."""
    from .. import _kernels
    return _kernels.sca_diverged(violation)


def _sca(problem, N: int, interpolation: str):
    """N steps of Algorithm 1 on every frame, from the data (see the module notes).

    Returns the bone vectors (F, J-1, 3), the joints (F, J, 3) with the optimal root, the
    multipliers of every step (F, N, J-1) and the largest | |b_j| - L_j | before and after each
    step (F, N + 1)."""
    from .. import _kernels
    from ..formulations.reduced import ReducedQuadratic
    return _kernels.st_frames(problem.projections, problem.keypoints, problem.confidences, problem.bone_lengths,
                              problem.skeleton.parent_tuple, N, interpolation == "squared",
                              ReducedQuadratic.PRIOR_WEIGHT)
