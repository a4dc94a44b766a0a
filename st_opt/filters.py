r"""Post-hoc temporal filters of joint trajectories: the closed forms' counterpart of ``Smoothness``.

The solvers of whole sequences (``ipopt``, ``sqp``) take a temporal term in the problem
(:class:`st_opt.objectives.Smoothness`), which also bridges missing frames. The closed forms
(``st``, ``newton``, ``dlt``...) solve frames one by one; their trajectories can be smoothed
afterwards, as Pose2Sim does, with a zero-phase Butterworth low-pass filter.

A filter moves every joint on its own, so the filtered bones no longer keep their lengths
exactly (the change is small when the cut-off is above the motion's frequencies).
"""

from __future__ import annotations

import numpy as np

from ._validation import as_float_array
from .exceptions import ProblemError

__all__ = ["butterworth"]


def butterworth(joints, cutoff: float, rate: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass filtering of joint trajectories (``scipy.signal.filtfilt``).

    Parameters
    ----------
    joints : array_like, shape (F, J, 3)
        Joint positions over consecutive frames, any length unit; NaN where a joint is missing.
    cutoff : float
        Cut-off frequency in Hz, ``0 < cutoff < rate / 2``.
    rate : float
        Frame rate in Hz.
    order : int, default 4
        Order of the filter (applied forwards and backwards: the response is squared, the phase 0).

    Returns
    -------
    ndarray, shape (F, J, 3)
        Each coordinate filtered over every run of consecutive finite frames; a run too short for the
        filter's padding (``3 * (order + 1)`` frames or fewer) is returned unchanged, and missing values
        stay NaN.
    """
    from scipy import signal
    X = as_float_array(joints, "joints")
    if X.ndim != 3 or X.shape[-1] != 3:
        raise ProblemError(f"joints: expected shape (F, J, 3), got {X.shape}")
    for name, v in (("cutoff", cutoff), ("rate", rate)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v) \
                or v <= 0:
            raise ProblemError(f"{name}: expected a positive frequency in Hz, got {v!r}")
    if not cutoff < rate / 2.0:
        raise ProblemError(f"cutoff: expected a frequency below half the frame rate ({rate / 2.0:g} Hz), got {cutoff!r}")
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 10:
        raise ProblemError(f"order: expected an integer in [1, 10], got {order!r}")
    sos = signal.butter(int(order), float(cutoff), btype="low", fs=float(rate), output="sos")
    F = X.shape[0]
    flat = X.reshape(F, -1)
    out = flat.copy()
    pad = 3 * (int(order) + 1)
    finite = np.isfinite(flat)
    for col in range(flat.shape[1]):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], finite[:, col].astype(np.int8), [0]])))
        for start, stop in zip(edges[::2], edges[1::2]):
            if stop - start > pad:
                out[start:stop, col] = signal.sosfiltfilt(sos, flat[start:stop, col], padlen=pad)
    return out.reshape(X.shape)
