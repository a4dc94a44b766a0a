"""Solvers behind one registry: ``solve(problem, method)``.

Importing this package registers every built-in method; each family lives in
its own module.
"""

from .base import Solver, available_solvers, get_solver, register, solve, solvers_supporting
from . import linear, closed_form  # noqa: F401  (registration)
from . import lagrangian  # noqa: F401  (registration)
from . import sdp  # noqa: F401  (registration)

__all__ = ["Solver", "available_solvers", "get_solver", "register", "solve", "solvers_supporting"]
