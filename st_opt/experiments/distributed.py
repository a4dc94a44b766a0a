"""Chunked execution (moved to :mod:`st_opt.drivers.executor`; kept here for the study and for users).

``solve_chunked(problem, method, chunk_frames=..., workers=|scheduler=|client=, ...)`` is
:func:`st_opt.solve` with ``executor=`` and ``chunk_frames=``.
"""

from __future__ import annotations

from ..drivers.executor import (ChunkFailure, ChunkRun, ClusterError, check_executor, frame_chunks,  # noqa: F401
                                map_chunks)

__all__ = ["ClusterError", "ChunkFailure", "ChunkRun", "map_chunks", "frame_chunks", "solve_chunked",
           "check_executor"]


def solve_chunked(problem, method: str = "st", *, chunk_frames: int = 2000, workers=None, scheduler=None,
                  client=None, progress=None, **options):
    """``st_opt.solve(problem, method, chunk_frames=chunk_frames, executor=..., progress=progress, **options)``
    with the executor given as ``workers``, ``scheduler`` or ``client`` (at most one)."""
    from ..drivers import solve
    check_executor(workers, scheduler, client)
    executor = next((v for v in (client, scheduler, workers) if v is not None), None)
    return solve(problem, method, chunk_frames=chunk_frames, executor=executor, progress=progress, **options)
