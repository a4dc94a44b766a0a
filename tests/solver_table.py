"""Every registered method, the options it is tested with, and its tolerances.

``recovery_mm``: max joint error on noise-free data with exact lengths (all methods recover
the truth; the slack covers each solver's own stopping tolerance).
``exact``: whether the method claims an exact (KKT) solution of Eq. (4) with bone lengths,
with its stationarity and feasibility tolerances.
``frames``: how many frames the generic tests use (slow methods use few).
"""

SOLVERS = {
    "dlt": dict(options={}, recovery_mm=1e-6, exact=None, frames=20),
    "ls": dict(options={}, recovery_mm=1e-6, exact=None, frames=20),
    "st": dict(options={"n_steps": 3}, recovery_mm=1e-6, exact=None, frames=20),
    "newton": dict(options={}, recovery_mm=1e-6, exact=dict(stationarity=1e-8, feasibility_mm=1e-6), frames=20),
    "lagrangian": dict(options={}, recovery_mm=1e-6, exact=dict(stationarity=2e-8, feasibility_mm=1e-6), frames=20),
    "sdp": dict(options={}, recovery_mm=1e-3, exact=None, frames=2),
    "ipopt": dict(options={}, recovery_mm=1e-6, exact=dict(stationarity=1e-8, feasibility_mm=1e-6), frames=10),
    "sqp": dict(options={}, recovery_mm=1e-6, exact=dict(stationarity=1e-8, feasibility_mm=1e-6), frames=10),
}
