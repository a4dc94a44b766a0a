"""``st_opt.solve``: one entry point for every method, however the frames are run.

The solvers layer (:func:`st_opt.solvers.base.run`) solves a problem's frames with one
solver and diagnoses them. This driver adds what sits above a single solver call:

* a single-frame problem of the common case through the compiled one-frame path
  (:mod:`._one_frame`, shared with :class:`~st_opt.FrameSolver`), with the same Result;
* chunks of frames (``chunk_frames``), run in this process or on a Dask cluster
  (``executor``), with a progress callback: one chunking path for the API, the CLI and
  the experiments;
* robust solving (``robust=``: outlier rejection and a re-solve, :mod:`.robust`);
* the cheirality re-solve: a joint that lies behind a camera observing it is re-solved
  without that view (the data contradict the calibration there), and flagged.

Warnings of every chunk and block are merged into one per kind, with the true totals,
and attributed to the caller's line.
"""

from __future__ import annotations

import time

import numpy as np

from .._parallel import check_threads
from .._warnings import Notice, emit
from ..exceptions import ProblemError, UnsupportedError
from ..result import JointStatus, Result, SolverOutput, Status
from ..solvers.base import diagnose, get_solver, run_checked

__all__ = ["solve", "DEFAULT_CHUNK_FRAMES"]

#: Frames per chunk when an executor or a progress callback is given without ``chunk_frames``.
DEFAULT_CHUNK_FRAMES = 2000


def solve(problem, method: str = "st", threads: int | None = None, robust=None, executor=None,
          chunk_frames: int | None = None, progress=None, exclude_views=None, **options) -> Result:
    """Solve ``problem`` with ``method``.

    Parameters
    ----------
    problem : Problem
    method : str
        One of :func:`st_opt.available_solvers` (``"dlt"``, ``"ls"``, ``"st"``, ...), case-insensitive.
    threads : int, optional
        Threads for blocks of frames (vectorised methods only); default: the core count, or
        ``ST_OPT_THREADS``. Results do not depend on it.
    robust : bool or float, optional
        Reject outlier observations by re-projection gating and re-solve
        (:mod:`st_opt.drivers.robust`); a number sets the threshold in pixels.
    executor : optional
        Where chunks of frames run: None (this process), ``"serial"``, a number K (a local Dask
        cluster of K worker processes, started for the call), a scheduler address
        (``"tcp://host:8786"``) or a connected ``distributed.Client``. Results do not depend on it.
    chunk_frames : int, optional
        Frames per chunk (default 2000 when ``executor`` or ``progress`` is given, else one chunk).
    progress : callable, optional
        Called as ``progress(done_frames, total_frames)`` after each chunk.
    exclude_views : float, optional
        Camera exclusion, Pose2Sim's with the bones kept (:func:`st_opt.robust.exclusion_mask`): after
        the first solve, the views of a joint whose re-projection error stays above this many pixels are
        dropped (each joint keeps its best view) and the frames re-solved. Make the first solve robust
        (a robust loss such as ``Reprojection(loss="huber")``, or ``robust=``), so that the outliers do
        not drag it. The dropped observations are ``extras["excluded_views"]`` (F, C, J).
    **options
        Method options; an unknown option raises :class:`~st_opt.UnsupportedError`.

    Returns
    -------
    Result
        With the frame axis when the problem is batched. With chunks, frames of a chunk that
        failed (on a cluster: a lost worker, an exception) are NaN with status ``failed`` and
        ``extras["chunk_failures"]`` lists them. Joints re-solved without views that placed them
        behind the camera have ``joint_status`` ``"behind_camera"``; the dropped observations are
        ``extras["dropped_views"]`` (F, C, J).
    """
    from ..formulations.problem import Problem
    if not isinstance(problem, Problem):
        raise ProblemError(f"problem: expected a st_opt.Problem, got {type(problem).__name__}")
    solver = get_solver(method)
    solver.check(problem)
    opts = solver.options(options)
    if exclude_views is not None:
        return _solve_excluding(problem, solver, opts, threads, robust, executor, chunk_frames, progress,
                                exclude_views)
    if robust is not None and robust is not False:
        if executor is not None or chunk_frames is not None or progress is not None:
            raise UnsupportedError("robust: robust solving runs in this process, in one piece; expected no "
                                   "executor, chunk_frames or progress with it")
        return _solve_robust(problem, solver, opts, threads, None if robust is True else robust)
    chunked = executor is not None or chunk_frames is not None or progress is not None
    if not (chunked or problem.batched):
        check_threads(threads)                     # checked as the general path checks it (one frame: one thread)
        res = _compiled_frame(problem, solver, opts)
        if res is not None:
            return res
    notices: list = []
    if chunked:
        res = _chunked(problem, solver, opts, threads, executor, chunk_frames, progress, notices)
    else:
        res = run_checked(problem, solver, opts, threads, collect=notices)
    res = _resolve_behind_cameras(problem, solver, opts, threads, res, notices)
    emit(notices, problem.n_frames)
    return res if problem.batched else res.squeezed()


def _compiled_frame(problem, solver, opts) -> Result | None:
    """A single-frame problem of the common case through the compiled one-frame path (:mod:`._one_frame`,
    the path of :class:`~st_opt.FrameSolver`): the Result the general path gives, or None."""
    from ._one_frame import CompiledFrame
    path = CompiledFrame(solver, opts, problem)
    if not path.available:
        return None
    from .._kernels import frame_major
    return path(frame_major(problem.keypoints), frame_major(problem.confidences), lambda: problem)


def _solve_robust(problem, solver, opts, threads, threshold=None, iterations: int = 0) -> Result:
    """Outlier rejection (:mod:`st_opt.robust`), then a solve with the kept observations; with
    ``iterations > 0``, re-gate on the solution and re-solve until the kept set no longer changes."""
    from ..robust import DEFAULT_THRESHOLD, consensus_inliers, gate_views
    threshold = DEFAULT_THRESHOLD if threshold is None else threshold
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not threshold > 0:
        raise ProblemError(f"robust: expected a positive pixel threshold, got {threshold!r}")
    keep, points = consensus_inliers(problem, threshold, with_points=True)
    keep = keep & gate_views(problem, points, keep, threshold)
    result = solve(problem.drop_observations(~keep), solver.name, threads=threads, **opts)
    rounds = 1
    for _ in range(iterations):
        joints = result.joints if problem.batched else result.joints[None]
        new = gate_views(problem, joints, keep, threshold)
        if np.array_equal(new, keep):
            break
        keep = new
        result = solve(problem.drop_observations(~keep), solver.name, threads=threads, **opts)
        rounds += 1
    seen = problem.confidences > 0
    result.extras["inliers"] = keep if problem.batched else keep[0]
    result.extras["rejected"] = (seen & ~keep).sum(axis=(1, 2)) if problem.batched else int((seen & ~keep).sum())
    result.extras["robust_rounds"] = rounds
    return result


def _solve_excluding(problem, solver, opts, threads, robust, executor, chunk_frames, progress, threshold) -> Result:
    """Camera exclusion: a first solve; then, while some joint has a view whose re-projection error is above
    ``threshold`` pixels, its worst such view is dropped and the frames re-solved
    (:func:`st_opt.robust.exclusion_mask`)."""
    from ..robust import check_threshold, exclusion_mask
    check_threshold(threshold, "exclude_views")
    batched = problem if problem.batched else problem.subset(slice(None))
    result = solve(batched, solver.name, threads=threads, robust=robust, executor=executor,
                   chunk_frames=chunk_frames, progress=progress, **opts)
    base = batched.drop_observations(~result.extras["inliers"]) if "inliers" in result.extras else batched
    excluded = np.zeros(base.confidences.shape, dtype=bool)
    elapsed, notices, rounds = result.solve_time, [], 0
    for _ in range(max(problem.n_cameras - 1, 1)):       # at most one view per joint and round
        new = exclusion_mask(base.drop_observations(excluded), result.joints, threshold)
        frames = np.flatnonzero(new.any(axis=(1, 2)))
        if not frames.size:
            break
        excluded |= new
        result, again, fresh = _resolve_frames(result, base.drop_observations(excluded), frames, solver, opts,
                                               threads)
        resolved = np.arange(problem.n_frames) if again is result else frames
        notices = _without_frames(notices, resolved) + fresh      # what is said of a frame: its last solve
        elapsed += again.solve_time
        rounds += 1
    if excluded.any():
        notices.append(Notice(f"method {solver.name!r}: {{count}} frame(s) had views whose re-projection error stayed "
                              f"above {float(threshold):g} px (frames {{frames}}); they were re-solved without "
                              f"{int(excluded.sum())} of {int((base.confidences > 0).sum())} observations "
                              f"(Result.extras['excluded_views'])", np.flatnonzero(excluded.any(axis=(1, 2)))))
    emit(notices, problem.n_frames)
    result.solve_time = elapsed
    result.extras.update({"excluded_views": excluded if problem.batched else excluded[0],
                          "exclusion_threshold": float(threshold), "exclusion_rounds": rounds})
    return result if problem.batched else result.squeezed()


def _without_frames(notices, frames) -> list:
    """The notices with ``frames`` taken out of them (and those left with no frame dropped)."""
    out = []
    for n in notices:
        keep = ~np.isin(n.frames, frames)
        if keep.any():
            labels = tuple(label for label, k in zip(n.labels, keep) if k) if n.labels else ()
            out.append(Notice(n.message, n.frames[keep], n.category, labels))
    return out


def _couples_frames(problem) -> str | None:
    """The name of a term that ties the problem's frames together (shared variables, a window of frames)."""
    for t in problem.terms:
        if t.shared_size() or t.window > 1:
            return type(t).__name__
    return None


def _resolve_frames(previous, problem, frames, solver, opts, threads):
    """Re-solve ``frames`` of ``problem`` (its observations already changed): those frames alone when they
    are independent (``previous``, the result of every frame, keeps the others), the whole sequence when a
    term couples them. Returns the new result of every frame, the re-solve's own result (of ``frames``, or
    of every frame) and its notices (frame numbers of ``problem``)."""
    retry_notices: list = []
    if _couples_frames(problem) is None:
        again = run_checked(problem.subset(frames), solver, opts, threads, collect=retry_notices)
        return previous.with_frames(frames, again), again, [n.remapped(frames) for n in retry_notices]
    whole = run_checked(problem, solver, opts, threads, collect=retry_notices)
    whole.extras = {**{k: v for k, v in previous.extras.items() if k not in whole.extras}, **whole.extras}
    return whole, whole, retry_notices


def _remote(task):
    """Worker side of a chunk: the raw solver output and its run time (diagnosed by the caller)."""
    problem, method, options = task
    solver = get_solver(method)
    t = time.perf_counter()
    out = solver.run(problem, **options)
    return out, time.perf_counter() - t


def _chunked(problem, solver, opts, threads, executor, chunk_frames, progress, notices) -> Result:
    from .executor import executor_arguments, frame_chunks, map_chunks
    where = executor_arguments(executor)
    F = problem.n_frames
    slices = frame_chunks(F, DEFAULT_CHUNK_FRAMES if chunk_frames is None else chunk_frames)
    coupled = _couples_frames(problem)
    if coupled is not None and len(slices) > 1:
        raise UnsupportedError(f"chunk_frames: {coupled} couples every frame of the problem, so its frames cannot be "
                               f"solved in independent chunks; solve the whole sequence in one piece")
    parts = [problem] if len(slices) == 1 else [problem.subset(s) for s in slices]
    results, failures, elapsed = [], [], 0.0
    if not where:                              # this process: each chunk as a plain call, blocks on threads
        done = 0
        for sl, part in zip(slices, parts):
            chunk_notices: list = []
            res = run_checked(part, solver, opts, threads, collect=chunk_notices)
            notices += [n.shifted(sl.start) for n in chunk_notices]
            elapsed += res.solve_time
            results.append(res)
            done += part.n_frames
            if progress is not None:
                progress(done, F)
    else:
        sizes = {f"frames {s.start}-{s.stop - 1}": s.stop - s.start for s in slices}
        finished = [0]

        def report(done, total, label, error):
            finished[0] += sizes[label]
            if progress is not None:
                progress(finished[0], F)
        mapped = map_chunks(_remote, [(p, solver.name, opts) for p in parts], labels=list(sizes), progress=report,
                            **where)
        failures = list(mapped.failures)
        for sl, part, value in zip(slices, parts, mapped.results):
            if value is None:
                n, J = part.n_frames, part.n_joints
                out = SolverOutput(joints=np.full((n, J, 3), np.nan), status=Status.array(Status.FAILED, n),
                                   iterations=np.zeros(n, dtype=int), message="chunk failed")
            else:
                out, seconds = value
                elapsed += seconds
            res, chunk_notices = diagnose(part, solver, out, with_notices=True)
            notices += [n.shifted(sl.start) for n in list(out.notices) + chunk_notices]
            results.append(res)
        for f in failures:
            notices.append(Notice(f"method {solver.name!r}: {{count}} frame(s) of a chunk that failed ({f.error}; "
                                  f"frames {{frames}}) are NaN with status 'failed'",
                                  np.arange(slices[f.index].start, slices[f.index].stop)))
    res = results[0] if len(results) == 1 else Result.concatenate(results)
    res.solve_time = elapsed
    res.extras["chunk_failures"] = failures
    if failures:
        res.message = "; ".join(filter(None, [res.message, "failed " + "; ".join(map(str, failures))]))
    return res


def _resolve_behind_cameras(problem, solver, opts, threads, res, notices) -> Result:
    """Re-solve, without the offending views, the frames with a joint behind a camera that observes it.

    Only frames the diagnostics demoted for that reason (``inaccurate``) are re-solved: a frame its solver
    already reports failed (a diverged SCA with ``fallback="none"``, say) keeps its own status, and the
    flag on its joints says where its answer lies."""
    from ..diagnostics import behind_cameras
    demoted = Status.equal(res.status, Status.INACCURATE)
    frames = np.zeros(0, dtype=np.intp)
    if demoted.any():
        status = np.asarray(res.joint_status, dtype=str)
        frames = np.flatnonzero((status == JointStatus.BEHIND_CAMERA.value).any(axis=1) & demoted)
    dropped = np.zeros(problem.confidences.shape, dtype=bool)
    if frames.size == 0:
        res.extras["dropped_views"] = dropped
        return res
    dropped[frames] = behind_cameras(problem.subset(frames), res.joints[frames])
    out, again, retry_notices = _resolve_frames(res, problem.drop_observations(dropped), frames, solver, opts,
                                                threads)
    notices[:] = [n for n in notices if "behind a camera" not in n.message]
    notices += [n for n in retry_notices if "behind a camera" not in n.message]
    behind = np.asarray(out.joint_status, dtype=str)[frames] == JointStatus.BEHIND_CAMERA.value
    still = behind.any(axis=1)
    if still.any():
        notices.append(Notice(f"method {solver.name!r}: {{count}} frame(s) still place a joint behind a camera that "
                              f"observes it after the offending views were dropped (frames {{frames}}); they are "
                              f"flagged 'inaccurate'", frames[still]))
    notices.append(Notice(f"method {solver.name!r}: {{count}} frame(s) had joints behind a camera that observes them "
                          f"(frames {{frames}}); they were re-solved without those views (Result.extras"
                          f"['dropped_views']) and the joints are flagged 'behind_camera'", frames))
    js = np.array(out.joint_status, dtype=object)
    js[frames] = np.where(dropped[frames].any(axis=1), JointStatus.BEHIND_CAMERA.value, js[frames])
    out.joint_status = js.astype(str)
    out.extras["dropped_views"] = dropped
    out.solve_time = res.solve_time + again.solve_time
    return out
