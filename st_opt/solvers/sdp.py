r"""``sdp``: Shor's semidefinite relaxation of Eq. (8)-(9), through cvxpy.

Lifting :math:`B = b b^T` turns the reduced problem into a linear one in
:math:`Z = [[B, b], [b^T, 1]]`; dropping :math:`\mathrm{rank}\, Z = 1` leaves the
convex relaxation

.. math::

    \min_{Z \succeq 0} \; \tfrac12 \mathrm{tr}(A B) - \beta^T b + d
    \quad \text{s.t.} \quad \mathrm{tr}(B_{jj}) = L_j^2 \;\; (j = 1..J-1), \quad Z_{nn} = 1,

with :math:`B_{jj}` bone j's 3x3 diagonal block and n = 3(J-1). Every feasible b
of (8)-(9) gives a feasible rank-1 Z of the same cost, so the relaxation's value
is a lower bound on the global optimum. Where the optimal Z has rank 1 the
relaxation is *tight*: its b is the global optimum.

Two forms of the same relaxation
--------------------------------
``form="dense"`` solves it as written: a dense (n+1)^2 PSD variable (49x49 for h36m).

``form="chordal"`` (the default) solves the same relaxation in joint coordinates. There
the objective is block diagonal, :math:`f = f_{\min} + \sum_i (X_i - \hat X_i)^T H_i
(X_i - \hat X_i)` (:mod:`st_opt.formulations.reduced`), and bone k = (j, p) couples only
its two joints, so the lifted matrix, (3J+1)^2, is needed only on the joints' 3x3 blocks,
the bones' (j, p) blocks and the homogenising row: the tree plus one node joined to all, a
chordal graph whose cliques are {joint, parent, 1}. By Grone's theorem, a matrix given on
these blocks, each PSD, completes to a PSD matrix, and to a rank-one one when each block is
rank one; so this relaxation over the blocks is *exactly* the dense one (the invertible map
between joints and root + bones is a congruence of the lifted matrices, and the free root
is eliminated by a Schur complement, which is how A is made). The solver is given its dual,

.. math::

    \max_{\tilde\lambda, \tilde\nu} -\tilde\lambda^T \ell^2 - \tilde\nu \quad \text{s.t.}\quad
    \mathrm{blkdiag}(\tilde H_i, 0) + \sum_k \tilde\lambda_k E_k + \tilde\nu\, e e^T \succeq 0,

(:math:`E_k` bone k's constraint as a homogeneous quadratic form), one LMI whose matrix has
that chordal pattern; Clarabel's chordal decomposition splits it into small clique cones
(for h36m it reports 48 cliques merged into 25 cones, those it lists 6x6), and the LMI's
dual variable is the lifted matrix W, which Clarabel completes. Its per-bone blocks (rows:
child joint, parent joint, 1; 7x7) carry every entry the problem uses. Coordinates are
centred at the joint minimisers and scaled like the dense form's
(:math:`v_i = (X_i - \hat X_i)/s`, :math:`\tilde H_i = H_i/(\mu c)`, :math:`u_0 = b_0/s`),
so the objective has no constant to cancel and :math:`(\tilde\lambda, \tilde\nu)` are the
very numbers the dense form's dual has (both forms' duals are the multipliers of the same
homogeneous constraints on congruent matrices).

Why this form (measured, h36m, 4 cameras, sigma 10-20 px, Clarabel, on the 2-core development
machine under the load of another job):

* the small dual (a) in bone coordinates, one 49x49 LMI in 17 variables: 2.4-3.4 s per frame,
  no faster than the dense primal (in both, Clarabel's KKT system carries the PSD cone's
  dense 1225x1225 scaling block);
* explicit clique variables (b): with one 7x7 PSD variable per bone and its shared entries
  tied by equalities, 15-25 ms per frame, but "optimal_inaccurate" on 2 of 50 frames (4
  cameras, 10 px) and rank ratios of tight frames up to 8.8e-7 (2 cameras, 20 px), at the
  edge of ``rank_tol``; with the shared entries as single variables, Clarabel stalled near a
  1e-8 gap ("optimal_inaccurate") on 12 of 12 frames;
* the dual LMI in centred joint coordinates (this form): 15-60 ms per frame, "optimal" on
  510/510 frames (2 cameras on a half circle and 4 on a circle, 2-20 px, seeds 3, 7, 11),
  bounds within 3e-9 relative of the dense form's, rank ratios of tight frames <= 3.2e-8,
  joints within 8.4e-4 mm of newton's certified optima on 6 frames at 20 px (the dense
  form's within 1.2e-2 mm).

Scaling
-------
The raw data are badly scaled (A has entries of 1e5 and far up; lengths are in
mm). Per frame, with :math:`\mu = \mu_{\max}(A)`, :math:`s` the RMS bone length,
:math:`u = b/s`, :math:`u_0 = b_0/s` and :math:`G = [I, -u_0]`, the solver sees

.. math::

    \min_{Z \succeq 0} \mathrm{tr}(\tilde C Z), \quad
    \tilde C = \frac{1}{2 c}\, G^T (A/\mu)\, G, \quad
    \mathrm{tr}(Z_{jj}) = (L_j/s)^2, \quad Z_{nn} = 1,

the same objective centred at :math:`b_0` (since :math:`\beta = A b_0` and
:math:`d = f_{\min} + \tfrac12 b_0^T A b_0`, the cost is
:math:`f_{\min} + \tfrac12 \mathrm{tr}(A (B - b b_0^T - b_0 b^T + b_0 b_0^T))`,
which avoids the cancellation of the large constant d). The divisor c is the
scaled cost of a feasible point (:math:`b_0` with each bone rescaled to its
length), floored at 1e-6, so the optimal value is of order one and the solver's
absolute tolerances become relative ones. Values map back exactly:
:math:`f = f_{\min} + \mu s^2 c \cdot \mathrm{tr}(\tilde C Z)` and
:math:`\lambda_j = \mu c \tilde\lambda_j`. The chordal form uses the same
:math:`\mu`, s and c (its cost :math:`\sum_i v_i^T \tilde H_i v_i` equals
:math:`\mathrm{tr}(\tilde C Z)` at corresponding points), so the same maps apply.

The lower bound
---------------
A solver's reported optimum is only accurate to its tolerances, and may lie on
either side of the true value (with Clarabel's defaults it is typically a few
1e-8 *above* the objective of the recovered point). ``lower_bound`` is therefore
not the solver's number: it is recomputed here, in float64, from the solver's
dual variables, by weak duality, so it is a valid bound up to rounding whatever
the solver's accuracy. It is the larger of

* :math:`\varphi(\lambda) = \min_b l(b, \lambda)`, the Lagrangian dual function at
  the multipliers of the trace constraints, where :math:`A + 2\Lambda` is positive
  definite (a Cholesky factorisation decides), evaluated as
  :math:`f(b_\lambda) + \sum_j \lambda_j(\|b_{\lambda j}\|^2 - L_j^2)` with
  :math:`b_\lambda = (A + 2\Lambda)^{-1}\beta`; and
* the SDP dual objective corrected for an infeasible dual slack:
  :math:`-\tilde\lambda^T \ell^2 - \tilde\nu + (1 + \sum_j \ell_j^2)\min(0, \sigma_{\min}(\tilde S))`
  with :math:`\tilde S = \tilde C + \sum_j \tilde\lambda_j E_j + \tilde\nu e_n e_n^T`,
  valid because every feasible Z has trace :math:`1 + \sum_j \ell_j^2`, and lowered
  by the rounding of the eigenvalue and of :math:`\tilde C` (without that margin it
  was measured above the truth's objective on noise-free data, where
  :math:`\tilde C` is large and the optimum is 0).

:math:`\varphi` is evaluated without cancellation (joint coordinates), so both are
valid up to the rounding of evaluating an objective, measured below 3e-13 relative.

The second bound matters where the relaxation is not tight (there
:math:`A + 2\Lambda` is singular at the optimum and :math:`\varphi` is poor). The
solver's own optimum is returned as ``extras["relaxation_value"]``.

Both bounds hold for *any* multipliers, so the chordal form's
:math:`(\tilde\lambda, \tilde\nu)` go through the same two functions, on the same dense
bone-coordinate :math:`\tilde C` and A (one 49x49 eigenvalue problem and one Cholesky
factorisation per frame, about a millisecond): nothing of the chordal solve has to be trusted.
The clique cones' own dual pieces are not used: a correction like the one above needs a bound
on the trace of each block, and in joint coordinates the free root leaves it unbounded, while
in bone coordinates every feasible Z has the fixed trace used above.

Recovery, tightness and certificate
-----------------------------------
Dense form: the returned solution is the leading eigenvector of Z (signed so that its last
entry is positive), each bone rescaled to its exact length, mapped to joints with
the optimal root. ``extras["rank_ratio"]`` is the ratio of Z's second to first
eigenvalue and ``extras["tight"]`` is ``rank_ratio <= rank_tol`` (default 1e-6:
tight frames measure 1e-11..1e-7 with both solvers, and Z's leading eigenvalue
is :math:`1 + \sum_j \ell_j^2 \approx 17`).

Chordal form: each bone's 7x7 block of W gives, from its leading eigenvector divided by its
homogenising entry, the centred points of the bone's two joints, hence the bone
:math:`s (v_j - v_p + u_{0k})`, rescaled to its exact length and mapped to joints as above.
``rank_ratio`` is the largest second-to-first eigenvalue ratio over the blocks, and the frame
is tight when every block is rank one: the blocks cover every entry the problem uses and are
the cliques of a chordal pattern, so they complete to a rank-one W, a feasible point of the
same cost (Grone's theorem). Measured on the 510 frames above: at most 3.2e-8 on the 505
tight frames, 6e-3..6e-2 on the 5 that are not; a block's leading eigenvalue is
:math:`1 + \|v_j\|^2 + \|v_p\|^2 \approx 1`.

A frame is ``certified`` (status ``OPTIMAL``) when it is tight and the recovered feasible
point's objective exceeds ``lower_bound`` by at most ``gap_tol`` times
:math:`\max(|f|, f_0)`, with :math:`f_0` the objective of a 1e-3 pixel error in
every observation. Since both numbers are computed here, the certificate
does not rest on the solver's accuracy claims. Frames with a joint seen by fewer than two
views get no bound (NaN) and no certificate, in both forms.

Cost
----
One conic solve per frame, frames in a loop, on a cvxpy problem built and canonicalised
once per skeleton (chordal) or number of bones (dense): a new frame only loads parameter
values (cvxpy's compilation time on a re-solve is about 1-2 ms, against 12-23 ms for the
chordal form's first canonicalisation; its cached parametrised program stays the same object).
Measured by ``benchmarks/bench_sdp.py`` (both forms on the same frames in one run, Clarabel,
after a one-frame warm-up per form; the 2-core development machine, another job running)::

    python benchmarks/bench_sdp.py --frames 6 --real-frames 3

=========================================  ============  ==========  =======  ================
frames                                     chordal s/fr  dense s/fr  ratio    bound difference
=========================================  ============  ==========  =======  ================
h36m, 4 cameras, sigma 10 px (6 frames)    0.018         1.42        80x      2.0e-9
h36m, 4 cameras, sigma 20 px (6 frames)    0.016         2.04        128x     9.4e-10
real recording, BODY_25B, 22 joints (3)    0.021         4.86        231x     7.1e-10
=========================================  ============  ==========  =======  ================

Bound difference: the largest relative difference of the two forms' lower bounds; both forms
certify every frame. An earlier run under heavier load (``--frames 4``) measured 0.027-0.057
s against 2.8-10.6 s per frame, ratios 67-273x, bound differences <= 2.2e-9. The dense
form's cost is Clarabel's: 14-21 iterations, each factorising a dense block of 1225
variables (2080 for 22 joints). The chordal form takes 8-18 iterations (median 11 over the
510 frames below) on 25 clique cones (h36m); of its 18 ms per frame (30 frames, 4 cameras,
10 px, a quieter moment), Clarabel's own solve is 14 ms, cvxpy's parameter loading 1 ms, and
the rest cvxpy's set-up and retrieval and the float64 bounds and recovery here. The first
call for a skeleton also builds the problem (chordal: 0.4-1.2 s including its first solve;
dense: 1.2-2.0 s). With ``solver="scs"`` (``--solver scs``, 3 frames): 0.05 s per frame
chordal (about 200 SCS iterations on one dense 52x52 cone, which SCS does not decompose)
against 0.47-0.53 s dense (1300-3600 iterations), a ratio of about 10, bounds equal to
4e-14.

How often it is tight (chordal form, Clarabel; these are "the 510 frames"): every frame with
4 cameras on a circle at sigma 2, 10 and 20 px (20 frames each, seed 7); at 20 px, 99/100
with 4 cameras (seeds 7 and 11) and 98/100, 99/100 with 2 cameras on a half circle (seeds 7,
11); 50/50 with 4 cameras at 10 px (seed 3). The frames that are not tight (rank ratio
6e-3..6e-2; e.g. 4 cameras, 20 px, 100 frames, seed 7, frame 20: relative gap 9e-4) are not
tight with the dense form either (dense rank ratio 3e-3 there), and neither form certifies
them.
"""

from __future__ import annotations

import threading
import time
import warnings

import numpy as np

from ..exceptions import ProblemError, UnsupportedError
from ..formulations.constraints import BoneLengths
from ..diagnostics import objective_floor
from .._warnings import Notice
from ..result import SolverOutput, Status
from .base import Solver, register

__all__ = ["ShorRelaxation", "STATUS_MAP"]

#: cvxpy's status strings mapped onto the shared vocabulary. ``SOLVED`` and
#: ``UNCERTIFIED`` frames are promoted to ``OPTIMAL`` when the certificate holds.
STATUS_MAP = {
    "optimal": Status.SOLVED,                    # solved to the solver's tolerances
    "optimal_inaccurate": Status.UNCERTIFIED,    # reduced accuracy: the (recomputed) bound and the feasible
                                                 # point are valid, the solver's optimum and rank are not trusted
    "infeasible": Status.INFEASIBLE,             # cannot happen for positive lengths: flagged as the solver says
    "infeasible_inaccurate": Status.INFEASIBLE,
    "unbounded": Status.NUMERICAL_ERROR,         # the relaxation is bounded (A is positive definite): numerics
    "unbounded_inaccurate": Status.NUMERICAL_ERROR,
    "infeasible_or_unbounded": Status.FAILED,
    "user_limit": Status.MAX_ITERATIONS,         # iteration or time limit, last iterate kept when present
    "solver_error": Status.FAILED,               # the backend failed (cvxpy raises SolverError)
}

#: cvxpy's names of the backends this method offers, and their default options.
SOLVERS = {"clarabel": "CLARABEL", "scs": "SCS"}
SOLVER_DEFAULTS = {
    "clarabel": {},                                                  # its defaults: 1e-8 gap and feasibility
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 100000},  # first order: tight enough to certify
}

#: The formulations (module notes): the clique blocks of the sparse joint-coordinate lifting, or the
#: dense matrix in bone coordinates.
FORMS = ("chordal", "dense")

#: Backend options a form relies on, under the user's solver_options. The chordal form's speed is
#: Clarabel's chordal decomposition, and its rank test reads W's completed entries (both Clarabel's
#: defaults today, stated so that a change of defaults cannot silently slow it down or blank them).
#: A Clarabel too old to have them (before 0.7) solves the undecomposed LMI, whose W is complete:
#: slower, equally right (see :func:`_form_defaults`).
FORM_DEFAULTS = {
    ("chordal", "clarabel"): {"chordal_decomposition_enable": True, "chordal_decomposition_complete_dual": True},
}


def _form_defaults(form: str, solver: str) -> dict:
    """FORM_DEFAULTS[form, solver], less the settings the installed backend does not have."""
    wanted = FORM_DEFAULTS.get((form, solver), {})
    if not wanted or solver != "clarabel":
        return dict(wanted)
    import clarabel
    settings = clarabel.DefaultSettings()
    return {name: value for name, value in wanted.items() if hasattr(settings, name)}

_OBJECTIVE_SCALE_FLOOR = 1e-6


@register
class ShorRelaxation(Solver):
    """``sdp``: Shor's semidefinite relaxation, a lower bound and (when tight) the global optimum.

    Options
    -------
    form : {"chordal", "dense"}, default "chordal"
        ``"chordal"``: the relaxation on one 7x7 block per bone in joint coordinates, solved as its
        dual LMI (the module notes; exactly the dense relaxation by Grone's theorem, 80-230x faster
        in benchmarks/bench_sdp.py); ``"dense"``: the (3(J-1)+1)^2 PSD variable in bone coordinates.
    solver : {"clarabel", "scs"}, default "clarabel"
    solver_options : dict, optional
        Passed to ``cvxpy.Problem.solve`` on top of the defaults (SCS: ``eps_abs = eps_rel = 1e-9``,
        ``max_iters = 100000``; Clarabel: its own defaults, with its chordal decomposition and the
        completion of its dual stated explicitly for the chordal form).
    rank_tol : float, default 1e-6
        Z is rank 1 (the relaxation tight) when its second eigenvalue is at most this
        fraction of its first (chordal form: in every clique block).
    gap_tol : float, default 1e-6
        Relative gap between the recovered objective and the lower bound for a certificate.

    Extras (per frame, shape (F,))
    ------------------------------
    tight : bool
        Whether Z is numerically rank 1 (``rank_ratio <= rank_tol``).
    rank_ratio : float
        Second over first eigenvalue of Z (chordal form: the largest such ratio over the clique
        blocks); NaN where the solver returned no Z.
    relaxation_value : float
        The solver's optimum mapped back to Eq. (8): accurate to its tolerances only, not a bound.
    dual_function, dual_objective : float
        The two bounds of the module notes (``-inf`` where :math:`A + 2\\Lambda` is not positive
        definite, NaN where the solver returned no duals); ``lower_bound`` is the larger.
    duality_gap : float
        Objective of the recovered point minus ``lower_bound``.
    cvxpy_status : str
        cvxpy's status string, before mapping.
    solve_seconds : float
        Wall-clock seconds of the conic solve (parameter update included).
    """

    name = "sdp"
    supported_constraints = (BoneLengths,)
    requires_bone_lengths = True
    parallel_frames = False          # one cached cvxpy problem, solved frame after frame

    def run(self, problem, form="chordal", solver="clarabel", solver_options=None, rank_tol=1e-6,
            gap_tol=1e-6) -> SolverOutput:
        if not isinstance(form, str) or form.lower() not in FORMS:
            raise UnsupportedError(f"form: expected one of {list(FORMS)}, got {form!r}")
        form = form.lower()
        key = str(solver).lower()
        if key not in SOLVERS:
            raise UnsupportedError(f"solver: expected one of {sorted(SOLVERS)}, got {solver!r}")
        if solver_options is not None and not isinstance(solver_options, dict):
            raise ProblemError(f"solver_options: expected a dict of cvxpy solve() options, got "
                               f"{type(solver_options).__name__}")
        for name, value in (("rank_tol", rank_tol), ("gap_tol", gap_tol)):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not 0 < value < 1:
                raise ProblemError(f"{name}: expected a number in (0, 1), got {value!r}")
        opts = dict(SOLVER_DEFAULTS[key])
        opts.update(_form_defaults(form, key))
        opts.update(solver_options or {})

        red = problem.reduced
        L = problem.bone_lengths
        F, nb = L.shape
        n = 3 * nb
        A = red.A
        b0 = red.b0.reshape(F, n)
        mu = np.linalg.eigvalsh(A)[:, -1]
        s = np.sqrt(np.mean(L**2, axis=1))
        ell2 = (L / s[:, None]) ** 2
        feasible = _rescale(red.b0, L, red.b0)                       # b0 with exact lengths
        relaxation = _relaxation(nb) if form == "dense" else _chordal_relaxation(problem.skeleton)

        bones = np.full((F, nb, 3), np.nan)
        lam = np.full((F, nb), np.nan)
        rank_ratio = np.full(F, np.nan)
        relax_value = np.full(F, np.nan)
        sdp_bound = np.full(F, -np.inf)
        iterations = np.zeros(F, dtype=int)
        seconds = np.zeros(F)
        statuses = np.empty(F, dtype=object)
        native = np.empty(F, dtype=object)
        for f in range(F):
            G = np.hstack([np.eye(n), -b0[f, :, None] / s[f]])
            C = 0.5 * G.T @ (A[f] / mu[f]) @ G
            C = 0.5 * (C + C.T)
            z = np.append(feasible[f].ravel() / s[f], 1.0)
            c = max(float(z @ C @ z), _OBJECTIVE_SCALE_FLOOR)
            C /= c
            start = time.perf_counter()
            if form == "dense":
                sol = relaxation.solve(C, ell2[f], SOLVERS[key], opts)
            else:                                                    # the same scaling, in joint coordinates
                sol = relaxation.solve(red.H[f] / (mu[f] * c), red.b0[f] / s[f], ell2[f], SOLVERS[key], opts)
            seconds[f] = time.perf_counter() - start
            native[f] = sol["status"]
            statuses[f] = STATUS_MAP.get(sol["status"], Status.FAILED)
            iterations[f] = sol["iterations"]
            if sol["Z"] is None or (not statuses[f].ok and statuses[f] is not Status.MAX_ITERATIONS):
                continue
            if form == "dense":
                rank_ratio[f], v = _leading(sol["Z"])
                bones[f] = _rescale(v[:n].reshape(1, nb, 3), L[f:f + 1], red.b0[f:f + 1])[0]
            else:
                rank_ratio[f], centred = _clique_bones(sol["Z"])
                bones[f] = _rescale((centred + red.b0[f] / s[f])[None], L[f:f + 1], red.b0[f:f + 1])[0]
            scale = mu[f] * s[f] ** 2 * c                               # f - f_min = scale * tr(C Z)
            relax_value[f] = red.minimum[f] + scale * sol["value"]
            y, nu = sol["dual_traces"], sol["dual_corner"]
            if y is not None and nu is not None:
                lam[f] = mu[f] * c * y
                sdp_bound[f] = red.minimum[f] + scale * _corrected_dual_objective(C, y, nu, ell2[f])

        phi = _dual_function(red, lam, L)
        lower = np.fmax(phi, sdp_bound)
        lower[~np.isfinite(lower)] = np.nan
        has_point = np.all(np.isfinite(bones), axis=(1, 2))
        objective = np.full(F, np.nan)
        joints = np.full((F, problem.n_joints, 3), np.nan)
        if has_point.any():
            safe = np.where(has_point[:, None, None], bones, red.b0)
            objective = np.where(has_point, red.value(safe), np.nan)
            joints[has_point] = red.joints(safe)[has_point]
        floor = objective_floor(problem, np.where(has_point[:, None, None], joints, np.nan))
        with np.errstate(invalid="ignore"):
            tight = rank_ratio <= rank_tol
            gap = objective - lower
            certified = tight & (gap <= gap_tol * np.fmax(np.abs(objective), floor)) & has_point
        determined = problem.determined_joints().all(axis=1)
        certified &= determined
        lower[~determined] = np.nan
        for f in np.flatnonzero(certified):
            if statuses[f] in (Status.SOLVED, Status.UNCERTIFIED):
                statuses[f] = Status.OPTIMAL

        notices = []
        bad = np.array([not st.ok for st in statuses])
        if bad.any():
            for kind in sorted({str(st) for st in statuses[bad]}):
                notices.append(Notice(f"method 'sdp': {{count}} of {{total}} frame(s) not solved by {key} (status {kind}; frames "
                                      f"{{frames}}); see Result.status and extras['cvxpy_status']",
                                      np.flatnonzero([str(st) == kind for st in statuses])))
        inaccurate = np.array([st is Status.UNCERTIFIED for st in statuses])
        if inaccurate.any():
            notices.append(Notice(f"method 'sdp': {{count}} of {{total}} frame(s) solved by {key} to reduced accuracy only (cvxpy "
                                  f"'optimal_inaccurate'; frames {{frames}}); their lower bound is valid, their "
                                  f"tightness is not trusted (status uncertified)", np.flatnonzero(inaccurate)))
        message = "; ".join(n.text() for n in notices)
        return SolverOutput(
            joints=joints, status=statuses, iterations=iterations, multipliers=lam, kkt_multipliers=True,
            lower_bound=lower, certified=certified, message=message, notices=notices,
            extras={"tight": tight, "rank_ratio": rank_ratio, "relaxation_value": relax_value,
                    "dual_function": np.where(np.isnan(lam).any(axis=1), np.nan, phi),
                    "dual_objective": np.where(np.isfinite(sdp_bound), sdp_bound, np.nan),
                    "duality_gap": gap, "cvxpy_status": native, "solve_seconds": seconds, "solver": key,
                    "form": form})


def _leading(Z: np.ndarray):
    """Second over first eigenvalue of Z, and its leading eigenvector signed so its last entry is >= 0."""
    w, V = np.linalg.eigh(0.5 * (Z + Z.T))
    ratio = max(w[-2], 0.0) / w[-1] if w[-1] > 0 else np.inf
    return ratio, V[:, -1] * (1.0 if V[-1, -1] >= 0 else -1.0)


def _clique_bones(Y: np.ndarray):
    """The largest rank ratio over the clique blocks Y (J-1, 7, 7), and each bone's centred vector (J-1, 3).

    A block's rank-one part :math:`w v v^T` gives the point :math:`v / v_6` (its homogenising entry
    made 1), and the bone is its child part minus its parent part; a block whose leading eigenvector
    has no homogenising component falls back on its first moments (the last column).
    """
    w, V = np.linalg.eigh(0.5 * (Y + Y.transpose(0, 2, 1)))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(w[:, -1] > 0, np.maximum(w[:, -2], 0.0) / w[:, -1], np.inf)
    v = V[:, :, -1]
    corner = v[:, 6:7]
    usable = np.abs(corner) > 1e-6
    point = np.where(usable, v / np.where(usable, corner, 1.0), Y[:, :, 6])
    return float(ratios.max()), point[:, 0:3] - point[:, 3:6]


def _rescale(b: np.ndarray, L: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Bone vectors b (F, J-1, 3) scaled to lengths L; a zero bone takes the direction of ``fallback``."""
    norm = np.linalg.norm(b, axis=-1, keepdims=True)
    alt = fallback / np.maximum(np.linalg.norm(fallback, axis=-1, keepdims=True), np.finfo(float).tiny)
    direction = np.where(norm > 0, b / np.where(norm > 0, norm, 1.0), alt)
    return direction * L[..., None]


def _corrected_dual_objective(C: np.ndarray, y: np.ndarray, nu: float, ell2: np.ndarray) -> float:
    r"""A lower bound on :math:`\min \mathrm{tr}(\tilde C Z)` over the feasible Z, for any duals (y, nu).

    For feasible Z, :math:`\mathrm{tr}(\tilde C Z) = \mathrm{tr}(\tilde S Z) - y^T \ell^2 - \nu
    \ge -y^T \ell^2 - \nu + \tau \min(0, \sigma_{\min}(\tilde S))` with :math:`\tau = 1 + \sum \ell^2`
    the trace of every feasible Z. Rounding is accounted for: the computed smallest eigenvalue is
    lowered by :math:`(n+1)\,\varepsilon\,\|\tilde S\|` (a backward-stable eigensolver's error), and
    :math:`\tau (n+1)\,\varepsilon\,\|\tilde C\|` is subtracted for the rounding of :math:`\tilde C`
    itself; both matter only when :math:`\tilde C` is large (noise-free data, small objective scale).
    """
    n1 = C.shape[0]
    eps = np.finfo(float).eps
    S = C.copy()
    S[np.arange(n1 - 1), np.arange(n1 - 1)] += np.repeat(y, 3)
    S[n1 - 1, n1 - 1] += nu
    w = np.linalg.eigvalsh(S)
    tau = 1.0 + float(ell2.sum())
    sigma_min = w[0] - n1 * eps * max(abs(w[0]), abs(w[-1]))
    c_norm = float(np.max(np.abs(np.linalg.eigvalsh(C))))
    dual = -float(ell2 @ y) - nu
    rounding = 4.0 * eps * (float(np.abs(ell2) @ np.abs(y)) + abs(nu)) + tau * n1 * eps * c_norm
    return dual + tau * min(0.0, sigma_min) - rounding


def _dual_function(red, lam: np.ndarray, L: np.ndarray) -> np.ndarray:
    """:math:`\\varphi(\\lambda)` per frame where :math:`A + 2\\Lambda \\succ 0`, else -inf; shape (F,)."""
    F, nb = lam.shape
    out = np.full(F, -np.inf)
    ok = np.all(np.isfinite(lam), axis=1)
    b = np.zeros((F, nb, 3))
    for f in np.flatnonzero(ok):
        M = red.A[f] + np.diag(np.repeat(2.0 * lam[f], 3))
        try:
            chol = np.linalg.cholesky(M)
        except np.linalg.LinAlgError:
            ok[f] = False
            continue
        y = np.linalg.solve(chol, red.beta[f].ravel())
        b[f] = np.linalg.solve(chol.T, y).reshape(nb, 3)
    if ok.any():
        value = red.value(b) + np.einsum("fj,fj->f", lam, np.einsum("fja,fja->fj", b, b) - L**2)
        out[ok] = value[ok]
    return out


def _solve_backend(problem, solver: str, options: dict):
    """Solve a cached cvxpy problem with the backend ``solver``; (cvxpy status, iterations)."""
    import cvxpy as cp
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")       # inaccuracy is reported through the status
            # No warm start: cvxpy would reuse the previous frame's backend object, with its
            # settings (options would leak between calls) and, for SCS, its iterate (results
            # would depend on the order of the frames).
            problem.solve(solver=solver, warm_start=False, **options)
        status = problem.status
    except cp.error.SolverError:
        status = "solver_error"
    except (TypeError, ValueError) as exc:           # the backend refused an option
        raise UnsupportedError(f"solver_options: {solver.lower()} refused {options!r}: {exc}") from exc
    stats = problem.solver_stats if status != "solver_error" else None
    iterations = int(stats.num_iters) if stats is not None and stats.num_iters is not None else 0
    return status, iterations


class _Relaxation:
    """The relaxation for one number of bones, built once with cvxpy parameters (DPP) and reused.

    Parameters are the scaled cost matrix and the scaled squared lengths; the compiled
    problem is cached by cvxpy per backend, so a new frame only re-fills the parameters.
    """

    def __init__(self, n_bones: int):
        import cvxpy as cp
        n = 3 * n_bones
        self.Z = cp.Variable((n + 1, n + 1), symmetric=True)
        self.C = cp.Parameter((n + 1, n + 1), symmetric=True)
        self.ell2 = cp.Parameter(n_bones, nonneg=True)
        traces = cp.hstack([cp.trace(self.Z[3 * j:3 * j + 3, 3 * j:3 * j + 3]) for j in range(n_bones)])
        self.trace_constraint = traces == self.ell2
        self.corner_constraint = self.Z[n, n] == 1
        self.problem = cp.Problem(cp.Minimize(cp.trace(self.C @ self.Z)),
                                  [self.Z >> 0, self.trace_constraint, self.corner_constraint])
        self.lock = threading.Lock()

    def solve(self, C: np.ndarray, ell2: np.ndarray, solver: str, options: dict) -> dict:
        with self.lock:
            self.C.value = C
            self.ell2.value = ell2
            status, iterations = _solve_backend(self.problem, solver, options)
            present = status in ("optimal", "optimal_inaccurate", "user_limit") and self.Z.value is not None
            trace_dual = self.trace_constraint.dual_value if present else None
            corner_dual = self.corner_constraint.dual_value if present else None
            return {
                "status": status, "iterations": iterations,
                "Z": np.array(self.Z.value) if present else None,
                "value": float(self.problem.value) if present else np.nan,
                "dual_traces": None if trace_dual is None else np.array(trace_dual, dtype=float).ravel(),
                "dual_corner": None if corner_dual is None else float(np.asarray(corner_dual).ravel()[0]),
            }


_CACHE: dict[int, _Relaxation] = {}
_CACHE_LOCK = threading.Lock()


def _relaxation(n_bones: int) -> _Relaxation:
    """The cached relaxation for ``n_bones`` bones (built on first use)."""
    with _CACHE_LOCK:
        if n_bones not in _CACHE:
            _CACHE[n_bones] = _Relaxation(n_bones)
        return _CACHE[n_bones]


class _ChordalRelaxation:
    r"""The relaxation in centred joint coordinates for one tree, as its dual LMI, built once (DPP).

    In the centred scaled joint coordinates :math:`v_i = (X_i - \hat X_i)/s` (homogenised with
    :math:`\tau`) the scaled cost is :math:`\sum_i v_i^T \tilde H_i v_i` and bone k = (j, p) reads
    :math:`\|v_j - v_p + \tau u_{0k}\|^2 = \ell_k^2 \tau^2` at :math:`\tau = 1`. The dual of the
    relaxation is

    .. math::

        \max_{\tilde\lambda, \tilde\nu} \; -\tilde\lambda^T \ell^2 - \tilde\nu \quad \text{s.t.} \quad
        S = \mathrm{blkdiag}(\tilde H_i, 0) + \sum_k \tilde\lambda_k E_k + \tilde\nu\, e e^T \succeq 0,

    with :math:`E_k` the homogeneous form of bone k's constraint: S (3J+1 square) is non-zero only on
    the joints' 3x3 blocks, the bones' (j, p) blocks and the homogenising row, a chordal pattern
    (the tree plus one node joined to all), which Clarabel decomposes into small clique cones
    (chordal decomposition, on by default; 25 cones for h36m). The LMI's dual variable is the
    lifted matrix W; Clarabel completes it to a PSD matrix, and only its entries on the pattern
    (inside the per-bone blocks) are used.

    Parameters are the stacked scaled Hessian blocks :math:`\tilde H_i` (9J), :math:`u_0 = b_0/s`
    (3(J-1)), :math:`\|u_{0k}\|^2` and the scaled squared lengths.
    """

    def __init__(self, parents: tuple):
        import cvxpy as cp
        import scipy.sparse as sp
        parents = np.asarray(parents)
        J = parents.size
        root = int(np.flatnonzero(parents < 0)[0])
        children = np.array([j for j in range(J) if j != root])   # the skeleton's bone order
        nb = children.size
        N = 3 * J + 1
        self.n_joints, self.n_bones = J, nb
        self.pairs = np.stack([children, parents[children]], axis=1)   # (child, parent) of each bone
        self.y = cp.Variable(nb)
        self.nu = cp.Variable()
        self.H = cp.Parameter(9 * J)
        self.u0 = cp.Parameter(3 * nb)
        self.u0sq = cp.Parameter(nb, nonneg=True)
        self.ell2 = cp.Parameter(nb, nonneg=True)

        def entries(rows, cols, vals, width):
            return sp.csr_matrix((vals, (np.asarray(rows) * N + np.asarray(cols), np.asarray(width[0]))),
                                 shape=(N * N, width[1]))

        i3 = np.arange(3)
        r = np.repeat(3 * np.arange(J)[:, None] + i3, 3, axis=1).ravel()       # H_i's (a, b) entry
        c = np.tile(3 * np.arange(J)[:, None] + i3, (1, 3)).ravel()
        H_map = entries(r, c, np.ones(9 * J), (np.arange(9 * J), 9 * J))
        rows, cols, vals, idx = [], [], [], []
        lrows, lcols, lvals, lidx = [], [], [], []
        for k, (j, p) in enumerate(self.pairs):
            for a in range(3):
                for (u, w, v) in ((j, j, 1.0), (p, p, 1.0), (j, p, -1.0), (p, j, -1.0)):  # ||v_j - v_p||^2
                    rows.append(3 * u + a); cols.append(3 * w + a); vals.append(v); idx.append(k)
                for (u, v) in ((j, 1.0), (p, -1.0)):                                     # 2 u0 . (v_j - v_p)
                    lrows += [3 * u + a, N - 1]; lcols += [N - 1, 3 * u + a]; lvals += [v, v]
                    lidx += [3 * k + a, 3 * k + a]
        Y_map = entries(rows, cols, vals, (idx, nb))
        L_map = entries(lrows, lcols, lvals, (lidx, 3 * nb))
        C_map = entries(np.full(nb, N - 1), np.full(nb, N - 1), np.ones(nb), (np.arange(nb), nb))
        repeat = sp.csr_matrix((np.ones(3 * nb), (np.arange(3 * nb), np.repeat(np.arange(nb), 3))),
                               shape=(3 * nb, nb))
        corner = np.zeros(N * N)
        corner[-1] = 1.0
        S = (H_map @ self.H + Y_map @ self.y + L_map @ cp.multiply(self.u0, repeat @ self.y)
             + C_map @ cp.multiply(self.u0sq, self.y) + corner * self.nu)
        self.lmi = cp.reshape(S, (N, N), order="C") >> 0
        self.problem = cp.Problem(cp.Maximize(-self.ell2 @ self.y - self.nu), [self.lmi])
        # per bone: the rows/columns (child joint, parent joint, homogenising) of its block of W
        self.blocks = np.concatenate([3 * self.pairs[:, :1] + i3, 3 * self.pairs[:, 1:] + i3,
                                      np.full((nb, 1), N - 1)], axis=1)
        self.lock = threading.Lock()

    def solve(self, H: np.ndarray, u0: np.ndarray, ell2: np.ndarray, solver: str, options: dict) -> dict:
        """Solve for one frame: H (J, 3, 3) scaled Hessian blocks, u0 (J-1, 3) and ell2 (J-1,) scaled.

        ``Z`` of the answer is the stack of the per-bone 7x7 blocks of W, shape (J-1, 7, 7).
        """
        with self.lock:
            self.H.value = (0.5 * (H + H.transpose(0, 2, 1))).ravel()
            self.u0.value = u0.ravel()
            self.u0sq.value = np.einsum("ka,ka->k", u0, u0)
            self.ell2.value = ell2
            status, iterations = _solve_backend(self.problem, solver, options)
            present = (status in ("optimal", "optimal_inaccurate", "user_limit") and self.lmi.dual_value is not None
                       and self.y.value is not None and self.nu.value is not None)
            if not present:
                return {"status": status, "iterations": iterations, "Z": None, "value": np.nan,
                        "dual_traces": None, "dual_corner": None}
            W = np.array(self.lmi.dual_value, dtype=float)
            b = self.blocks
            return {
                "status": status, "iterations": iterations,
                "Z": W[b[:, :, None], b[:, None, :]],
                "value": float(self.problem.value),
                "dual_traces": np.array(self.y.value, dtype=float).ravel(),
                "dual_corner": float(np.asarray(self.nu.value).ravel()[0]),
            }


_CHORDAL_CACHE: dict[tuple, _ChordalRelaxation] = {}


def _chordal_relaxation(skeleton) -> _ChordalRelaxation:
    """The cached clique relaxation for the skeleton's tree (built on first use; keyed by its parents)."""
    key = tuple(int(p) for p in skeleton.parents)
    with _CACHE_LOCK:
        if key not in _CHORDAL_CACHE:
            _CHORDAL_CACHE[key] = _ChordalRelaxation(key)
        return _CHORDAL_CACHE[key]
