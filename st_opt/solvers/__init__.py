"""Solvers behind one registry: ``solve(problem, method)``.

Importing this package registers every built-in method; each family lives in
its own module.
"""

from .base import Solver, available_solvers, get_solver, register, solve, solvers_supporting
from . import linear, closed_form, dual_newton, ipopt, sqp, lagrangian, sdp  # noqa: F401  (registration)

__all__ = ["Solver", "available_solvers", "get_solver", "register", "solve", "solvers_supporting"]
