"""Solvers behind one registry. ``st_opt.solve(problem, method)`` dispatches through it.

Importing this package registers every built-in method; each family lives in its own
module. Register your own with :func:`register` (a :class:`Solver` subclass).
"""

from ..result import SolverOutput
from .base import Solver, available_solvers, diagnose, get_solver, register, run, solvers_supporting, unregister
from . import linear, closed_form, dual_newton, ipopt, sqp, lagrangian, sdp  # noqa: F401  (registration)

__all__ = ["Solver", "SolverOutput", "available_solvers", "get_solver", "register", "unregister", "run",
           "diagnose", "solvers_supporting"]
