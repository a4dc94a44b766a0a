"""Executors: run work in chunks, serially, on a local Dask cluster, or on an existing one.

:func:`map_chunks` maps a function over a list of chunks and hands back the results
in the order of the chunks, whichever executor ran them:

* neither ``workers`` nor ``scheduler``: serially, in this process;
* ``workers=K``: on a :class:`distributed.LocalCluster` of K worker processes
  (``threads_per_worker=1`` by default), started for the call and closed after it;
* ``scheduler="tcp://host:8786"``: on the cluster behind that scheduler (its workers must
  be able to import st_opt);
* ``client=``: on an already connected :class:`distributed.Client`.

The executor never changes a result: each chunk is a pure function of its arguments. A
chunk that raises does not stop the run: the other chunks complete, and the failure is
returned as a :class:`ChunkFailure` (its result slot is None). Exceptions are caught
inside the task, so a failing chunk costs no traceback in the worker logs; what the task
itself cannot report (a worker that died, a result that cannot be sent back) is taken
from the future's state.

:func:`st_opt.solve` applies this to one large :class:`~st_opt.Problem` (``executor=``,
``chunk_frames=``): the frames are split into chunks, each chunk is solved where it is
sent, and the diagnostics are computed in the calling process, exactly as for a call
without an executor. Frames of a failed chunk are NaN with status ``failed``, never
dropped.
"""

from __future__ import annotations

import logging
import time
import uuid
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from ..exceptions import ProblemError, StOptError

__all__ = ["ClusterError", "ChunkFailure", "ChunkRun", "map_chunks", "frame_chunks", "check_executor",
           "executor_arguments"]


class ClusterError(StOptError):
    """The Dask cluster could not be started or reached."""


@dataclass(frozen=True)
class ChunkFailure:
    """A chunk that did not produce a result.

    Attributes
    ----------
    index : int
        Position of the chunk in the list given to :func:`map_chunks`.
    label : str
        The chunk's label (what it holds, e.g. a setting and a frame range).
    error : str
        ``"ExceptionType: message"``.
    """

    index: int
    label: str
    error: str

    def __str__(self) -> str:
        return f"chunk {self.index} ({self.label}): {self.error}"


@dataclass
class ChunkRun:
    """What :func:`map_chunks` hands back.

    Attributes
    ----------
    results : list
        One entry per chunk, in the order of the chunks; None for a failed chunk.
    failures : list of ChunkFailure
        In the order of the chunks.
    executor : str
        ``"serial"``, ``"local cluster (K workers)"`` or ``"scheduler ADDRESS"``.
    elapsed : float
        Wall-clock seconds of the whole map (cluster start and close included).
    """

    results: list
    failures: list
    executor: str
    elapsed: float

    @property
    def ok(self) -> bool:
        return not self.failures


@dataclass(frozen=True)
class _Failed:
    """Returned by a task whose function raised (instead of raising through Dask)."""

    error: str


def _describe(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ").rstrip()


def _guarded(fn: Callable, chunk: Any):
    try:
        return fn(chunk)
    except Exception as exc:  # noqa: BLE001 - every failure of a chunk is reported, none is lost
        return _Failed(_describe(exc))


def check_executor(workers=None, scheduler=None, client=None) -> None:
    """Refuse contradictory or invalid executor arguments (before any work starts)."""
    given = [name for name, v in (("workers", workers), ("scheduler", scheduler), ("client", client)) if v is not None]
    if len(given) > 1:
        raise ProblemError(f"executor: expected at most one of workers, scheduler and client, got {given}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                or workers < 1):
        raise ProblemError(f"workers: expected a positive integer number of worker processes, got {workers!r}")
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
        raise ProblemError(f"scheduler: expected a scheduler address such as 'tcp://host:8786', got {scheduler!r}")


def map_chunks(fn: Callable, chunks: Sequence, *, workers: int | None = None, scheduler: str | None = None,
               client=None, threads_per_worker: int = 1, labels: Sequence[str] | None = None,
               progress: Callable[[int, int, str, str | None], None] | None = None,
               connect_timeout: float = 30.0) -> ChunkRun:
    """Apply ``fn`` to every chunk and gather the results in order.

    Parameters
    ----------
    fn : callable
        ``fn(chunk) -> result``; a module-level function (it is pickled by reference for
        the workers) that depends on its argument only.
    chunks : sequence
        Picklable arguments, one per task.
    workers : int, optional
        Start a local cluster of this many worker processes for the call.
    scheduler : str, optional
        Address of a running Dask scheduler to use instead.
    client : distributed.Client, optional
        A connected client to use (it is left open).
    threads_per_worker : int, default 1
        Threads of each local worker process (``workers`` only).
    labels : sequence of str, optional
        A label per chunk for progress and failure messages (default: ``"chunk i"``).
    progress : callable, optional
        Called as ``progress(done, total, label, error)`` after each chunk completes
        (``error`` is None on success), in completion order.
    connect_timeout : float, default 30
        Seconds to wait for ``scheduler``.

    Returns
    -------
    ChunkRun
        ``results`` in the order of ``chunks``; failed chunks are None there and are
        listed in ``failures``.

    Raises
    ------
    ClusterError
        When the cluster cannot be started or the scheduler cannot be reached.
    """
    check_executor(workers, scheduler, client)
    chunks = list(chunks)
    labels = [f"chunk {i}" for i in range(len(chunks))] if labels is None else [str(v) for v in labels]
    if len(labels) != len(chunks):
        raise ProblemError(f"labels: expected one label per chunk ({len(chunks)}), got {len(labels)}")
    start = time.perf_counter()
    results: list = [None] * len(chunks)
    errors: dict[int, str] = {}

    def record(i: int, value, error: str | None, done: int):
        if error is None and isinstance(value, _Failed):
            error = value.error
        if error is None:
            results[i] = value
        else:
            errors[i] = error
        if progress is not None:
            progress(done, len(chunks), labels[i], error)

    if workers is None and scheduler is None and client is None:
        for i, chunk in enumerate(chunks):
            record(i, _guarded(fn, chunk), None, i + 1)
        executor = "serial"
    else:
        with _client(workers, scheduler, client, threads_per_worker, connect_timeout) as (dask_client, executor):
            _run_on_cluster(dask_client, fn, chunks, record)
    failures = [ChunkFailure(i, labels[i], errors[i]) for i in sorted(errors)]
    return ChunkRun(results, failures, executor, time.perf_counter() - start)


def _run_on_cluster(client, fn, chunks, record) -> None:
    from distributed import as_completed
    token = uuid.uuid4().hex[:12]
    keys = [f"st-opt-chunk-{token}-{i}" for i in range(len(chunks))]
    futures = client.map(_guarded, [fn] * len(chunks), chunks, key=keys, pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    done = 0
    try:
        for future, value in as_completed(futures, with_results=True, raise_errors=False):
            done += 1
            i = index[future.key]
            if future.status == "finished":
                record(i, value, None, done)
            elif future.status == "error":      # value is (type, exception, traceback)
                exc = value[1] if isinstance(value, tuple) and len(value) == 3 else value
                record(i, None, _describe(exc) if isinstance(exc, BaseException) else str(exc), done)
            else:                                # cancelled (value is the CancelledError) or lost
                record(i, None, f"{future.status}: {value}", done)
    finally:
        client.cancel(futures)


class _client:
    """Context manager yielding ``(client, description)``; closes what it opened."""

    def __init__(self, workers, scheduler, client, threads_per_worker, connect_timeout):
        self.args = (workers, scheduler, client, threads_per_worker, connect_timeout)
        self.cluster = None
        self.client = None
        self.owned = False

    def __enter__(self):
        workers, scheduler, client, threads, timeout = self.args
        if client is not None:
            return client, f"client {getattr(client, 'scheduler', None) and client.scheduler.address}"
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:   # pragma: no cover - a declared dependency
            raise ClusterError(f"dask.distributed is not installed ({exc}); install st_opt's dependencies") from None
        self.owned = True
        try:
            if workers is not None:
                self.cluster = LocalCluster(n_workers=int(workers), threads_per_worker=int(threads), processes=True,
                                            dashboard_address=None, silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
                return self.client, f"local cluster ({int(workers)} worker processes)"
            self.client = Client(scheduler, timeout=f"{float(timeout)}s")
            return self.client, f"scheduler {scheduler}"
        except (OSError, TimeoutError, RuntimeError, ValueError) as exc:
            self.__exit__(None, None, None)
            what = f"start a local cluster of {workers} workers" if workers is not None else \
                f"reach the scheduler {scheduler!r} within {timeout:g} s"
            raise ClusterError(f"{'workers' if workers is not None else 'scheduler'}: could not {what} "
                               f"({_describe(exc)})") from None

    def __exit__(self, *exc):
        if self.owned:
            for thing in (self.client, self.cluster):
                if thing is not None:
                    try:
                        thing.close()
                    except Exception:  # noqa: BLE001 - closing must not hide the run's own outcome
                        pass
        return False


def frame_chunks(n_frames: int, chunk_frames: int) -> list[slice]:
    """Contiguous slices of at most ``chunk_frames`` frames covering ``range(n_frames)``."""
    if isinstance(chunk_frames, bool) or not isinstance(chunk_frames, (int, np.integer)) or chunk_frames < 1:
        raise ProblemError(f"chunk_frames: expected a positive integer, got {chunk_frames!r}")
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 0:
        raise ProblemError(f"n_frames: expected a non-negative integer, got {n_frames!r}")
    return [slice(a, min(n_frames, a + int(chunk_frames))) for a in range(0, int(n_frames), int(chunk_frames))]


def executor_arguments(executor) -> dict:
    """``map_chunks`` keywords for ``st_opt.solve(..., executor=...)``: None or ``"serial"`` (this
    process), a number K (a local cluster of K worker processes), a scheduler address
    (``"tcp://host:8786"``), or a connected ``distributed.Client``."""
    if executor is None or (isinstance(executor, str) and executor == "serial"):
        return {}
    if isinstance(executor, (int, np.integer)) and not isinstance(executor, bool):
        check_executor(workers=int(executor))
        return {"workers": int(executor)}
    if isinstance(executor, str):
        check_executor(scheduler=executor)
        return {"scheduler": executor}
    if hasattr(executor, "map") and hasattr(executor, "scheduler"):
        return {"client": executor}
    raise ProblemError(f"executor: expected None, 'serial', a number of local Dask workers, a scheduler address "
                       f"or a distributed.Client, got {type(executor).__name__}")
