"""Thread-level parallelism over blocks of frames.

numpy releases the GIL inside its array loops, BLAS and LAPACK calls, and the
compiled kernels (:mod:`st_opt._kernels`) release it too, so the vectorised
solvers run blocks of frames on several threads in one process. The number of
threads defaults to the machine's cores (at most 8) and can be set with the
``ST_OPT_THREADS`` environment variable or per call. While blocks run, even one,
BLAS is limited to one thread (threadpoolctl): otherwise every small matrix
product would also start BLAS threads, the two levels would fight over the same
cores, and results would depend on the thread count in their last bits. A call
that is a single block (a single frame, a small batch, one thread) runs on the
caller's thread without the pool.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

from .exceptions import ProblemError

__all__ = ["default_threads", "thread_map", "frame_blocks", "single_threaded_blas"]

_POOLS: dict[int, ThreadPoolExecutor] = {}
_LOCK = threading.Lock()


_CORES = max(1, min(8, os.cpu_count() or 1))       # read once: os.cpu_count() costs ~10 us a call


def default_threads() -> int:
    """Threads used when a call does not say: ``ST_OPT_THREADS`` or the core count (1 to 8)."""
    env = os.environ.get("ST_OPT_THREADS")
    if env:
        try:
            n = int(env)
        except ValueError:
            raise ProblemError(f"ST_OPT_THREADS: expected a positive integer, got {env!r}") from None
        if n < 1:
            raise ProblemError(f"ST_OPT_THREADS: expected a positive integer, got {env!r}")
        return n
    return _CORES


def check_threads(threads) -> int:
    if threads is None:
        return default_threads()
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ProblemError(f"threads: expected a positive integer or None, got {threads!r}")
    return threads


def thread_map(fn, items, threads: int):
    """``[fn(x) for x in items]``, on up to ``threads`` threads, in order; exceptions propagate."""
    items = list(items)
    if threads <= 1 or len(items) <= 1 or threading.current_thread().name.startswith("st_opt"):
        return [fn(x) for x in items]
    with _LOCK:
        pool = _POOLS.get(threads)
        if pool is None:
            pool = _POOLS[threads] = ThreadPoolExecutor(threads, thread_name_prefix="st_opt")
    return list(pool.map(fn, items))


_BLAS = None


class _SingleThreadedBlas:
    """The context of :func:`single_threaded_blas`: each BLAS library (threadpoolctl's controllers of the
    libraries loaded, found once) set to one thread on entry and given back its count on exit. The same
    calls as threadpoolctl's ``limit``, without its per-call inspection (a tenth of a one-frame solve)."""

    def __enter__(self):
        self._restore = [(lib, n) for lib, n in ((lib, lib.get_num_threads()) for lib in _BLAS) if n != 1]
        for lib, _ in self._restore:
            lib.set_num_threads(1)
        return self

    def __exit__(self, *exc):
        for lib, n in reversed(self._restore):
            lib.set_num_threads(n)
        return False


def single_threaded_blas():
    """A context in which BLAS uses one thread (threadpoolctl; its libraries are inspected once).

    Entered once per :func:`st_opt.solve`, so that the arithmetic, and the results to the last
    bit, are the same for any number of threads and blocks. (Also for a single block: solvers
    that use BLAS, sdp through cvxpy for one, give other last bits with BLAS on two threads.)
    """
    global _BLAS
    if _BLAS is None:
        from threadpoolctl import ThreadpoolController
        with _LOCK:
            if _BLAS is None:
                _BLAS = ThreadpoolController().select(user_api="blas").lib_controllers
    return _SingleThreadedBlas()


def frame_blocks(n_frames: int, threads: int, min_block: int = 256) -> list[slice]:
    """Split frames into contiguous blocks: about two per thread, none smaller than ``min_block``."""
    if threads <= 1 or n_frames < 2 * min_block:
        return [slice(0, n_frames)]
    n = max(1, min(2 * threads, n_frames // min_block))
    edges = [round(i * n_frames / n) for i in range(n + 1)]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]
