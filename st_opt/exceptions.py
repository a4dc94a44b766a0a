"""The library's exception hierarchy.

Every error st_opt raises on purpose is an :class:`StOptError`. Messages name
the argument, what was expected and what was given, so that a user can fix the
call without reading the source.
"""

from __future__ import annotations

__all__ = [
    "StOptError",
    "ProblemError",
    "DegenerateError",
    "DataError",
    "SolverNotFound",
    "SolverError",
    "UnsupportedError",
]


class StOptError(Exception):
    """Base class of every error raised by st_opt."""


class ProblemError(StOptError, ValueError):
    """An argument of a problem (shape, value, range) is invalid."""


class DegenerateError(ProblemError):
    """The data do not determine the solution (for example a joint seen by fewer than two views)."""


class DataError(StOptError):
    """A file or a data set could not be read or is inconsistent."""


class SolverNotFound(StOptError):
    """The requested method is not registered."""


class SolverError(StOptError, RuntimeError):
    """A solver backend failed in a way that is not a property of the problem."""


class UnsupportedError(StOptError):
    """A solver was asked for something it cannot do (a constraint, an option, an objective)."""
