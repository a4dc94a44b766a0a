"""Input checks shared by the public entry points.

Each helper raises :class:`~st_opt.exceptions.ProblemError` with a message of
the form ``"<name>: expected <what>, got <what was given>"``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .exceptions import ProblemError

__all__ = ["as_float_array", "check_finite", "check_shape", "describe", "check_int", "check_number"]


def describe(value) -> str:
    """A short description of ``value`` for error messages."""
    if isinstance(value, np.ndarray):
        return f"array of shape {value.shape} and dtype {value.dtype}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def as_float_array(value, name: str, owned: bool = False) -> np.ndarray:
    """Convert ``value`` to a float64 array, refusing text, objects and complex numbers.

    With ``owned``, the array shares no memory with a writeable ``value`` (a copy where it would): whoever
    keeps it (a :class:`~st_opt.Problem`) is not changed by later writes to the caller's array. Read-only
    arrays (a problem's own, when it takes a subset of its frames) are taken as they are."""
    if value is None:
        raise ProblemError(f"{name}: expected a numeric array, got None")
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise ProblemError(f"{name}: expected a numeric array, got {describe(value)} ({exc})") from None
    if arr.dtype == object:
        try:
            arr = arr.astype(np.float64)
        except (TypeError, ValueError):
            raise ProblemError(f"{name}: expected a numeric array, got an object array holding non-numbers") from None
    if arr.dtype.kind not in "biuf":
        raise ProblemError(f"{name}: expected a real numeric array, got dtype {arr.dtype}")
    out = np.asarray(arr, dtype=np.float64)
    if owned and isinstance(value, np.ndarray) and value.flags.writeable and np.may_share_memory(out, value):
        out = out.copy()
    return out


def check_shape(arr: np.ndarray, name: str, allowed: Sequence[tuple], text: str) -> int:
    """Check ``arr.shape`` against a list of patterns and return the index of the one that fits.

    A pattern is a tuple of ints (a fixed size) and ``None`` (any size).
    ``text`` is the human description of the expected shapes.
    """
    for index, pattern in enumerate(allowed):
        if arr.ndim == len(pattern) and all(p is None or p == s for p, s in zip(pattern, arr.shape)):
            return index
    raise ProblemError(f"{name}: expected shape {text}, got {arr.shape}")


def check_finite(arr: np.ndarray, name: str) -> None:
    """Refuse NaN and infinite entries, naming the first offending index."""
    if np.isfinite(arr).all():
        return
    bad = ~np.isfinite(arr)
    first = tuple(int(i) for i in np.argwhere(bad)[0])
    raise ProblemError(f"{name}: expected finite values, got {arr[first]} at index {first} ({int(bad.sum())} non-finite entries)")


def with_frames(arr: np.ndarray, n_frames: int) -> np.ndarray:
    """A read-only view of ``arr`` with a leading frame axis of ``n_frames`` (a broadcast view; for one
    frame a plain ``arr[None]``, which costs a fraction of ``np.broadcast_to``)."""
    out = arr[None] if n_frames == 1 else np.broadcast_to(arr, (n_frames,) + arr.shape)
    out.flags.writeable = False
    return out


def check_int(value, name: str, minimum: int | None = None, maximum: int | None = None) -> int:
    """Refuse anything but an integer (not a bool) within ``[minimum, maximum]``; return it as int."""
    ok = not isinstance(value, bool) and isinstance(value, (int, np.integer))
    if not ok or (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        bounds = (f"from {minimum} to {maximum}" if minimum is not None and maximum is not None else
                  f">= {minimum}" if minimum is not None else f"<= {maximum}" if maximum is not None else "")
        raise ProblemError(f"{name}: expected an integer {bounds}".rstrip() + f", got {describe(value)}")
    return int(value)


def check_number(value, name: str, minimum: float | None = None, exclusive: bool = False, what: str = "a number"
                 ) -> float:
    """Refuse anything but a finite real number (not a bool) ``>= minimum`` (``> minimum`` if exclusive)."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating)) \
        and bool(np.isfinite(value))
    if ok and minimum is not None:
        ok = value > minimum if exclusive else value >= minimum
    if not ok:
        bound = "" if minimum is None else f" {'>' if exclusive else '>='} {minimum:g}"
        raise ProblemError(f"{name}: expected {what}, finite{bound}, got {describe(value)}")
    return float(value)
