"""Every registered method, the options it is tested with, and its tolerances.

``recovery_mm``: max joint error on noise-free data with exact lengths (all methods recover
the truth; the slack covers each solver's own stopping tolerance).
``exact``: whether the method claims an exact (KKT) solution of Eq. (4) with bone lengths,
with its stationarity and feasibility tolerances.
``frames``: how many frames the generic tests use (slow methods use few).
``batch_tol``: the ``batch_tol`` of ``st_opt.testing.check_solver`` (a frame's joints in two batches, in
units of the frame's length scale). 1e-12 for the methods whose batched arithmetic per frame is the same
as alone (measured <= 3e-13 mm, ~1e-15 of the length scale); sdp keeps check_solver's default 1e-7 (its
answers differ by up to 6e-7 mm with the frames solved before them in one call, against an accuracy of
~1e-3 mm; see st_opt/testing/solver_checks.py).
"""

SOLVERS = {
    "dlt": dict(options={}, recovery_mm=1e-6, exact=None, frames=20, batch_tol=1e-12),
    "ls": dict(options={}, recovery_mm=1e-6, exact=None, frames=20, batch_tol=1e-12),
    "st": dict(options={"n_steps": 3}, recovery_mm=1e-6, exact=None, frames=20, batch_tol=1e-12),
    "newton": dict(options={}, recovery_mm=1e-6, exact=dict(stationarity=1e-8, feasibility_mm=1e-6), frames=20, batch_tol=1e-12),
    "lagrangian": dict(options={}, recovery_mm=1e-6, exact=dict(stationarity=2e-8, feasibility_mm=1e-6), frames=20, batch_tol=1e-12),
    "sdp": dict(options={}, recovery_mm=1e-3, exact=None, frames=2, batch_tol=1e-7),
    "ipopt": dict(options={}, recovery_mm=1e-6, exact=dict(stationarity=1e-8, feasibility_mm=1e-6), frames=10, batch_tol=1e-12),
    "sqp": dict(options={}, recovery_mm=1e-6, exact=dict(stationarity=1e-8, feasibility_mm=1e-6), frames=10, batch_tol=1e-12),
}
