r"""``newton``: the exact optimum of Eq. (8)-(9) by maximising the Lagrangian dual.

For multipliers :math:`\lambda` with :math:`A + 2\Lambda \succ 0`, the dual function is

.. math::

    \varphi(\lambda) = \min_b \, l(b, \lambda)
    = -\tfrac12 \beta^T (A + 2\Lambda)^{-1} \beta - \lambda^T L + d,
    \qquad b(\lambda) = (A + 2\Lambda)^{-1} \beta,

with L the squared bone lengths. It is concave, its gradient is
:math:`h(b(\lambda)) - L` (Eq. 11), :math:`\|b_j\|^2 - L_j`, and its Hessian is
:math:`-4 D_b^T (A + 2\Lambda)^{-1} D_b`. The Newton step from :math:`\lambda = 0`
is therefore exactly the ST step of Eq. (14).

By weak duality :math:`\varphi(\lambda) \le f^\star` for every such :math:`\lambda`: a
lower bound on the *global* optimum. When :math:`b(\lambda)` is feasible and
:math:`f(b) - \varphi(\lambda)` is within tolerance, b is certified globally
optimal. We maximise :math:`\varphi` by damped Newton with a backtracking line
search that keeps :math:`A + 2\Lambda` positive definite and does not let
:math:`\varphi` decrease. Everything is computed in joint coordinates with the
tree factorisation of :class:`~st_opt.formulations.reduced.TreeFactorization`
(O(J) per frame), one frame at a time in compiled code (:func:`st_opt._kernels.dual_newton`,
so a frame's iterates do not depend on its batch); :math:`\varphi` is evaluated as
:math:`f(b(\lambda)) + \sum_j \lambda_j (\|b_j\|^2 - L_j)`, which avoids the
cancellation of the closed form.

The hard case
-------------
Newton's iterates can be pinned against the boundary of the positive-definite set,
:math:`M(\lambda) = A + 2\Lambda` nearly singular, without reaching a feasible
:math:`b(\lambda)`: either the dual optimum itself lies on the boundary (the relaxation
may then have a gap), or the damped path ran into the boundary on its way to an interior
optimum. (On the bundled real recording it is mostly the second: at the 27 frames the
completion certifies, the smallest eigenvalue of :math:`A + 2\hat\Lambda` is 1e-4..2e-3 of
the largest.) Those frames (``stuck``: no acceptable step of :math:`2^{-6}` or more) are
completed as in the trust-region subproblem's hard case (Moré and Sorensen 1983), with
one multiplier per bone (:mod:`st_opt.solvers._hard_case`):

1. the near-null space N of :math:`M(\lambda)` at the last iterate: its smallest
   eigenpairs by subspace iteration with :math:`M^{-1}` (the tree factorisation; the
   iterate is strictly positive definite), the eigenvectors with eigenvalues below 1e-5
   of M's largest diagonal entry (one, generically; at most three);
2. the completion :math:`b = M^+ \beta + N z`, with z minimising
   :math:`\sum_j ((\|b_j\|^2 - L_j)/L_j)^2` (for one direction the exact local minima
   of a quartic, else Levenberg-Marquardt from five starts);
3. polishing by Newton's method on the KKT system of Eq. (8)-(9),
   :math:`(A + 2\Lambda) b = \beta`, :math:`\|b_j\|^2 = L_j`, from :math:`(b, \lambda)`
   (dense, :math:`4(J-1)` unknowns);
4. the certificate: the point scaled to the exact lengths (feasible), its least-squares
   multipliers :math:`\hat\lambda` from stationarity, and the bound
   :math:`\max_t \varphi(\hat\lambda + t\,m\mathbf 1)` over t = 0 and the shifts
   ``_hard_case.SHIFTS`` (1e-16..1e-6; m is M's largest diagonal entry) for which
   :math:`M(\hat\lambda + t\,m\mathbf 1)` is positive definite. (In the exact hard case
   :math:`M(\hat\lambda)` is singular to rounding and only a shift gives a finite,
   tight value.) The frame is certified (``OPTIMAL``, ``extras["hard_case_resolved"]``)
   when the point's objective exceeds that bound by at most ``gap_tol``
   :math:`\max(|f|, f_0)`.

Frames whose dual iterations converge but miss the certificate (an ill-conditioned joint
makes the point scaled onto the lengths lose accuracy), and the few still iterating after
20 iterations (``_HANDOFF``; none of the 100 real frames, whose converged frames take at most 14),
are polished from their iterate (step 3) and certified in the same way (step 4).

Frames that stay uncertified, and frames at the iteration limit, go on to IPOPT
(``fallback="ipopt"``) from the ST solution; IPOPT's point, polished as in step 3, is
certified the same way where it can be (``certified_by="ipopt"``), and is otherwise
``UNCERTIFIED``: a KKT point without a global certificate. With ``certifier="sdp"`` the
frames still uncertified are then given to ``sdp`` (through the registry, on those frames
only): its point is considered like IPOPT's, its multipliers as one more candidate, and
its own float64 bound (see :mod:`st_opt.solvers.sdp`) is taken where larger. On the real
recording it adds about 1 s for its 9 uncertified frames (the whole call 1.05 s, 88 times
``st``, against 6 times without it; ``python benchmarks/bench_exact.py --real --sdp``,
2-core AMD EPYC VM), hence the default ``"none"``; it lowers their gaps from 2e-4..3e-2 to
7e-6..1e-3.

What is proven, and what is not
-------------------------------
* Weak duality: for every :math:`\lambda` with :math:`M(\lambda) \succ 0`,
  :math:`\varphi(\lambda) \le f(b)` for every feasible b; so every ``lower_bound`` is
  a bound on the global optimum. It is always a value of :math:`\varphi` at a strictly
  positive-definite multiplier (the tree factorisation's pivots decide), or, with
  ``certifier="sdp"``, sdp's own recomputed bound. Each value is evaluated as
  :math:`l(\tilde X, \lambda) - \rho^T M^{-1} \rho` (exact for any :math:`\tilde X`,
  :math:`\rho` the residual of the factorised solve) and lowered by a first-order bound
  on its rounding (``_hard_case.rounding_margin``, about 1e-14 of the objective on the
  real recording), so that the bound stays below the objective of the certified point
  (before that margin, 24 of 100 real frames had a bound above their objective, by up to
  4e-15 relative).
* A feasible b that minimises the Lagrangian at multipliers with
  :math:`M(\lambda) \succeq 0` is a global minimiser (:math:`f(b) = l(b, \lambda) =
  \varphi(\lambda)`); the certificate tests this numerically, within ``gap_tol``:
  a certified point is within ``gap_tol`` :math:`\max(|f|, f_0)` of the global optimum.
* Not proven: that the completion finds a certifiable point whenever one exists.
  Step 2 is a local least-squares fit and step 3 a local method; a frame whose
  relaxation is tight may stay uncertified (then only IPOPT's point, or sdp, can
  certify it). Conversely an uncertified frame is not proven non-tight: its
  ``lower_bound`` is only the best bound found.
* Tolerances: ``gap_tol`` (1e-9 relative) against gaps of 1e-14 measured on the
  certified frames of the real recording and 2e-4 and above on the uncertified ones.

Frames with joints seen by fewer than two views are solved with the weak prior of
:mod:`st_opt.formulations.reduced`; the bound then holds for the regularised
problem, not Eq. (4), so they get no certificate and no lower bound.
"""

from __future__ import annotations

import numpy as np

from ..exceptions import ProblemError
from ..diagnostics import objective_floor
from ..formulations.constraints import BoneLengths
from .._warnings import Notice
from ..result import SolverOutput, Status
from . import _hard_case
from .base import Solver, get_solver, register

__all__ = ["DualNewton"]


@register
class DualNewton(Solver):
    """``newton``: certified exact solution through the Lagrangian dual.

    Options
    -------
    tol : float, default 1e-10
        Converged when every bone satisfies :math:`|\\,\\|b_j\\|^2 / L_j^2 - 1| \\le` tol.
    gap_tol : float, default 1e-9
        Certified when, in addition, :math:`f - \\varphi \\le` gap_tol :math:`\\max(|f|, f_0)`, with
        :math:`f_0` the objective of a 1e-3 px error in every observation.
    max_iterations : int, default 50
    fallback : {"ipopt", "none"}, default "ipopt"
        What finishes the frames Newton and the hard-case completion cannot certify.
    certifier : {"none", "sdp"}, default "none"
        ``"sdp"``: run ``sdp`` on the frames still uncertified after that (tens of milliseconds per
        frame), for a tighter bound and a certificate where its relaxation is tight.

    ``extras``: ``dual_value`` (the bound), ``duality_gap`` (objective of the point minus the bound),
    ``fallback`` (frames ipopt finished), ``hard_case_resolved`` (frames certified by the completion)
    and ``certified_by`` (where the certified point came from: ``"dual"``, ``"completion"``, ``"ipopt"``,
    ``"sdp"``; ``""`` when not certified); with ``certifier="sdp"`` also ``relaxation_checked`` (frames
    handed to sdp) and ``relaxation_tight`` (those whose relaxation sdp found tight).
    """

    name = "newton"
    supported_constraints = (BoneLengths,)
    kkt_tolerance = {"stationarity": 1e-6, "feasibility": 1e-6}
    requires_bone_lengths = True
    parallel_frames = True

    def run(self, problem, tol=1e-10, gap_tol=1e-9, max_iterations=50, fallback="ipopt",
            certifier="none") -> SolverOutput:
        if fallback not in ("ipopt", "none"):
            raise ProblemError(f"fallback: expected 'ipopt' or 'none', got {fallback!r}")
        if certifier not in ("sdp", "none"):
            raise ProblemError(f"certifier: expected 'sdp' or 'none', got {certifier!r}")
        for name, value in (("tol", tol), ("gap_tol", gap_tol)):
            if not (isinstance(value, (int, float)) and 0 < value < 1):
                raise ProblemError(f"{name}: expected a number in (0, 1), got {value!r}")
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
            raise ProblemError(f"max_iterations: expected a positive integer, got {max_iterations!r}")
        red = problem.reduced
        L2 = problem.bone_lengths ** 2
        F = problem.n_frames
        lam, b, X, phi, converged, stuck, iterations, handed = _maximise_dual(red, L2, tol, int(max_iterations),
                                                                              _HANDOFF)

        # A feasible point: each bone scaled to its exact length (the change is O(tol)).
        b_feasible = b * np.sqrt(L2 / np.einsum("fja,fja->fj", b, b))[..., None]
        f_feasible = red.value(b_feasible)
        floor = objective_floor(problem)
        determined = problem.determined_joints().all(axis=1)
        # The dual value of the last iterate, lowered by its rounding margin: a valid bound (weak duality).
        bound = phi - _hard_case.rounding_margin(red, np.arange(F), lam, X, L2)
        certified = converged & (f_feasible - bound <= gap_tol * np.maximum(np.abs(f_feasible), floor)) & determined
        joints = red.joints(b_feasible)
        status = Status.array(np.where(certified, "optimal", np.where(
            converged, "solved", np.where(stuck, "hard_case", "max_iterations"))))
        certified_by = np.where(certified, "dual", "").astype("<U10")
        resolved = np.zeros(F, dtype=bool)
        fallback_used = np.zeros(F, dtype=bool)
        hard = ~converged
        notices = []

        # The hard case (see the module notes): complete the primal in the near-null space, polish, certify.
        # Converged frames that miss the certificate (ill-conditioned joints make the point scaled onto the
        # lengths lose accuracy) are polished from their point and certified the same way.
        todo = np.flatnonzero((stuck | handed | (converged & ~certified)) & determined)
        frames = None
        settled = np.zeros(F, dtype=bool)
        if todo.size:
            frames = _hard_case.HardFrames(red.subset(todo), L2[todo], floor[todo], bound[todo], gap_tol)
            near = stuck[todo]
            if near.any():
                frames.complete(lam[todo], np.flatnonzero(near))
            if (~near).any():
                rows = np.flatnonzero(~near)
                frames.offer_points(rows, b_feasible[todo[rows]], "dual")
            done = frames.certified(gap_tol)
            resolved[todo[done & near]] = True
            settled[todo[done]] = True

        def current():
            """Certified frames of ``todo`` now."""
            return frames.certified(gap_tol) if frames is not None else np.zeros(0, dtype=bool)

        left = hard & ~settled
        if left.any():
            then = ("finished with ipopt (status 'uncertified' unless ipopt's point is certified)" if fallback == "ipopt"
                    else "no certificate")
            if stuck.any():
                notices.append(Notice(f"newton: {{count}} frame(s) in the hard case that the completion does not "
                                      f"certify (frames {{frames}}): {then}", np.flatnonzero(stuck & left)))
            if (left & ~stuck).any():
                notices.append(Notice(f"newton: {{count}} frame(s) not converged and not certified "
                                      f"(frames {{frames}}): {then}", np.flatnonzero(left & ~stuck)))
            notices = [n for n in notices if len(n.frames)]
        if fallback == "ipopt" and left.any():
            idx = np.flatnonzero(left)
            solver = get_solver("ipopt")
            # each frame alone: newton's numbers do not depend on the other frames of the call
            out = solver.run(problem.subset(idx), **dict(solver.defaults, **solver.frame_independent_options))
            notices += [n.remapped(idx) for n in out.notices]
            joints[idx] = out.joints
            lam[idx] = out.multipliers
            iterations[idx] += out.iterations
            fallback_status = Status.array(out.status)
            status[idx] = Status.array([Status.UNCERTIFIED if s.ok else s for s in fallback_status])
            fallback_used[idx] = True
            if frames is not None:                       # certify ipopt's point where the multipliers allow
                pos = np.searchsorted(todo, idx)
                here = (pos < todo.size) & (todo[np.minimum(pos, todo.size - 1)] == idx)
                frames.offer_points(pos[here], problem.skeleton.bone_vectors(out.joints[here]), "ipopt")
        relaxation_checked = np.zeros(F, dtype=bool)
        relaxation_tight = np.zeros(F, dtype=bool)
        if certifier == "sdp" and frames is not None and not current().all():
            rows = np.flatnonzero(~current())
            solver = get_solver("sdp")
            out = solver.run(problem.subset(todo[rows]), **solver.defaults)
            relaxation_checked[todo[rows]] = True
            relaxation_tight[todo[rows]] = (np.asarray(out.extras["tight"], dtype=bool)
                                            & Status.usable(Status.array(out.status)))
            frames.offer_points(rows, problem.skeleton.bone_vectors(out.joints), "sdp",
                                None if out.multipliers is None else np.asarray(out.multipliers, dtype=float))
            if out.lower_bound is not None:               # sdp's own bound, recomputed in float64 by sdp
                sb = np.full(frames.n, -np.inf)
                sb[rows] = np.where(np.isfinite(out.lower_bound), out.lower_bound, -np.inf)
                up = sb > frames.bound
                frames.bound[up] = sb[up]

        if frames is not None:
            have = np.isfinite(frames.f)
            sel = todo[have]
            joints[sel] = frames.red.joints(np.where(have[:, None, None], frames.b, frames.red.b0))[have]
            lam[sel] = frames.lam[have]
            f_feasible[todo] = np.where(have, frames.f, f_feasible[todo])
            bound[todo] = frames.bound
            done = frames.certified(gap_tol)
            certified[todo] = done
            status[todo[done]] = Status.OPTIMAL
            certified_by[todo[done]] = frames.source[done]
        lower = np.where(determined, bound, np.nan)
        extras = {"dual_value": lower, "duality_gap": np.where(determined, f_feasible - bound, np.nan),
                  "fallback": fallback_used, "hard_case_resolved": resolved, "certified_by": certified_by}
        if certifier == "sdp":
            extras.update(relaxation_checked=relaxation_checked, relaxation_tight=relaxation_tight)
        message = "; ".join(n.text() for n in notices if n.message.startswith("newton"))
        return SolverOutput(joints=joints, status=status, iterations=iterations, multipliers=lam,
                            lower_bound=lower, certified=certified, extras=extras, message=message,
                            notices=notices)


#: Frames still unconverged after this many dual iterations (crawling near the boundary) are finished by
#: Newton-KKT polishing from their iterate and certified like the hard ones. (It was 10 when the iterations
#: ran batched in numpy, where every iteration cost the whole batch; each frame now iterates on its own in
#: compiled code, about 10 us per iteration on the real recording, and the 5 of 100 frames that 10 handed
#: off there converge by iteration 14.)
_HANDOFF = 20

#: No acceptable step of at least this (after halving) means the iterates are pinned against the
#: boundary of the positive-definite set: the frame goes to the hard-case completion. (It was 2^-30,
#: with 1e-3 for crawling; the completion resolves such frames, so they need not be followed further.)
_MIN_STEP = 2.0 ** -6


def _maximise_dual(red, L2, tol, max_iterations, handoff):
    """Damped Newton on the dual for every frame of ``red`` (compiled, one frame at a time:
    :func:`st_opt._kernels.dual_newton`); frames still running after ``handoff`` iterations (when below
    ``max_iterations``) stop there, flagged ``handed``. Returns ``lam, b, X, phi, converged, stuck,
    iterations, handed``."""
    from .. import _kernels
    t = red._tree
    return _kernels.dual_newton(red.H, red.joint_minimisers, np.ascontiguousarray(red.minimum, dtype=float),
                                np.ascontiguousarray(L2, dtype=float), float(tol), int(max_iterations), int(handoff),
                                int(round(-np.log2(_MIN_STEP))), t.child, t.parent, t.order, t.up, t.subtree_ptr,
                                t.subtree_bones)
