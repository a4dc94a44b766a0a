r"""Bone lengths from the recording itself: one length per bone, estimated jointly with the poses.

``SharedLengths`` makes the lengths unknowns shared by every frame: the exact counterpart of
aniposelib's soft length penalty. For a recording of up to ``max_frames`` frames, the whole
sequence is one problem, solved exactly by a method that supports it (``ipopt`` or ``sqp``):
the joints and the lengths are its optimum. A longer recording is solved in two passes:

1. the lengths are estimated on ``max_frames`` frames spread evenly over the recording
   (frames whose joints two views see, where there are enough), as one sequence problem;
2. every frame is then solved with those lengths fixed, by the requested method (``st`` by
   default on the CLI's closed-form path), in chunks, here or on a Dask cluster.

Both passes minimise the same objective (the problem's). In pass 2 each frame's optimum with
the lengths fixed to the pass-1 estimate is the sequence optimum restricted to that frame
when the frame was in pass 1 (the KKT conditions coincide), so the two passes differ from a
whole-sequence solve only through the subsample's lengths.
"""

from __future__ import annotations

import numpy as np

from ..exceptions import ProblemError, UnsupportedError
from ..formulations.constraints import SharedLengths
from ..solvers.base import get_solver
from .solve import solve

__all__ = ["DEFAULT_LENGTH_FRAMES", "length_frames", "solve_with_sequence_lengths"]

#: Frames of the sequence problem that estimates the lengths (all frames of shorter recordings).
DEFAULT_LENGTH_FRAMES = 300


def _rebuilt(problem, frames=None, bone_lengths=None, shared=False):
    """``problem`` restricted to ``frames``, with fixed ``bone_lengths`` or with ``SharedLengths``."""
    from ..formulations.problem import Problem
    idx = np.arange(problem.n_frames) if frames is None else np.asarray(frames, dtype=np.intp)
    sub = problem.subset(idx) if frames is not None else problem
    others = [t for t in sub.constraints + sub.soft_terms if t is not sub.bone_length_constraint
              and not isinstance(t, SharedLengths)]
    out = Problem(problem.skeleton, sub.projections, sub.keypoints, sub.confidences, bone_lengths,
                  constraints=others + ([SharedLengths()] if shared else []), image_size=problem.image_size,
                  objective=sub.objective)
    out.batched = True
    return out


def length_frames(problem, max_frames: int = DEFAULT_LENGTH_FRAMES) -> np.ndarray:
    """The frames that estimate the lengths: all of them when there are at most ``max_frames``; else
    ``max_frames`` spread evenly over those whose every joint two views see (over those with any such
    joint when fewer than ``max_frames`` are complete). Sorted indices."""
    F = problem.n_frames
    if F <= max_frames:
        return np.arange(F)
    determined = problem.determined_joints()
    pool = np.flatnonzero(determined.all(axis=1))
    if pool.size < max_frames:
        pool = np.flatnonzero(determined.any(axis=1))
    if pool.size <= max_frames:
        return pool
    return pool[np.unique(np.round(np.linspace(0, pool.size - 1, max_frames)).astype(int))]


def solve_with_sequence_lengths(problem, method: str = "ipopt", max_frames: int = DEFAULT_LENGTH_FRAMES,
                                length_method: str | None = None, executor=None, chunk_frames=None, progress=None,
                                threads=None, exclude_views=None, **options):
    """Solve ``problem`` with one length per bone estimated from the sequence (``SharedLengths``).

    Parameters
    ----------
    problem : Problem
        Without fixed bone lengths (and without ``SharedLengths``: it is added here).
    method : str
        The method that gives the joints. When it supports ``SharedLengths`` and the recording has at most
        ``max_frames`` frames, one exact solve of the whole sequence gives joints and lengths; otherwise
        the two passes of the module notes.
    max_frames : int
        Frames of the sequence problem that estimates the lengths.
    length_method : str, optional
        The method of that problem: ``method`` when it supports ``SharedLengths``, else ``"ipopt"``.
    executor, chunk_frames, progress, threads
        As for :func:`st_opt.solve`, for the frames solved with fixed lengths (pass 2).
    exclude_views : float, optional
        Camera exclusion (as for :func:`st_opt.solve`), in both passes.
    **options
        Options of ``method``.

    Returns
    -------
    Result
        ``extras["shared_lengths"]``: the lengths (J-1,), calibration units; ``extras["length_frames"]``:
        the frames that estimated them; ``extras["length_status"]``: the status counts of that solve;
        ``extras["two_pass"]``: whether the joints come from a second pass with the lengths fixed.
    """
    from ..formulations.problem import Problem
    if not isinstance(problem, Problem):
        raise ProblemError(f"problem: expected a st_opt.Problem, got {type(problem).__name__}")
    if problem.bone_lengths is not None:
        raise ProblemError("problem: the lengths are to be estimated from the sequence; expected a problem without "
                           "fixed bone_lengths")
    if isinstance(max_frames, bool) or not isinstance(max_frames, (int, np.integer)) or max_frames < 2:
        raise ProblemError(f"max_frames: expected an integer >= 2, got {max_frames!r}")
    if problem.n_frames < 2:
        raise ProblemError(f"problem: lengths from the sequence need at least 2 frames, got {problem.n_frames}")
    solver = get_solver(method)
    supports = issubclass(SharedLengths, solver.supported_constraints) and not solver.requires_bone_lengths
    length_method = length_method or (solver.name if supports else "ipopt")
    frames = length_frames(problem, int(max_frames))
    one_pass = supports and frames.size == problem.n_frames and length_method == solver.name
    estimate_problem = _rebuilt(problem, None if frames.size == problem.n_frames else frames, shared=True)
    if not one_pass:                 # refuse what pass 2 cannot do before the estimate runs
        solver.check(_rebuilt(problem, frames[:2], bone_lengths=np.ones(problem.skeleton.n_bones)))
    first = solve(estimate_problem, length_method, threads=threads, exclude_views=exclude_views,
                  **(options if length_method == solver.name else {}))
    lengths = first.extras.get("shared_lengths")
    if lengths is None:
        raise UnsupportedError(f"length_method: {length_method!r} returned no shared lengths")
    lengths = SharedLengths.lengths(lengths)
    if not (np.all(np.isfinite(lengths)) and np.all(lengths > 0)):
        bad = int(np.argmax(~(np.isfinite(lengths) & (lengths > 0))))
        raise UnsupportedError(f"lengths from the sequence: {length_method!r} estimated {lengths[bad]:g} for bone "
                               f"{problem.skeleton.bone_names[bad]!r} (status {first.status_counts()}); expected "
                               f"positive lengths")
    if one_pass:
        result = first
    else:
        result = solve(_rebuilt(problem, bone_lengths=lengths), solver.name, threads=threads, executor=executor,
                       chunk_frames=chunk_frames, progress=progress, exclude_views=exclude_views, **options)
    result.extras.update({"shared_lengths": lengths, "length_frames": frames,
                          "length_status": first.status_counts(), "two_pass": not one_pass})
    return result
