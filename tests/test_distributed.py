"""Chunked execution on a real dask.distributed cluster (2 worker processes, started here).

The truth is the serial run in this process: the same chunks, the same functions. Results
must be *identical* (==, not close): each chunk is a pure function of its arguments, and
the workers run the same code on the same inputs. Failures are real exceptions raised
inside worker processes (math.sqrt of a negative number, a camera count the library
refuses, an invalid solver option), never mocks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import st_opt
from st_opt.experiments import study
from st_opt.experiments.distributed import ClusterError, frame_chunks, map_chunks, solve_chunked

distributed = pytest.importorskip("distributed")


def same_rows(a, b) -> bool:
    """Row lists equal value for value, NaN equal to NaN (the marks of failed settings)."""
    nan = lambda v: isinstance(v, float) and math.isnan(v)
    return len(a) == len(b) and all(x.keys() == y.keys() and all(x[k] == y[k] or (nan(x[k]) and nan(y[k]))
                                                                  for k in x) for x, y in zip(a, b))


@pytest.fixture(scope="module")
def cluster():
    import logging
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=logging.ERROR) as lc:
        yield lc


@pytest.fixture(scope="module")
def client(cluster):
    with distributed.Client(cluster) as c:
        yield c


def test_map_chunks_keeps_order_and_reports_the_failed_chunk(client):
    chunks = [4.0, -1.0, 9.0, 16.0]
    run = map_chunks(math.sqrt, chunks, client=client, labels=["a", "b", "c", "d"])
    assert run.results == [2.0, None, 3.0, 4.0]
    assert len(run.failures) == 1
    f = run.failures[0]
    assert (f.index, f.label) == (1, "b") and f.error == "ValueError: math domain error"
    serial = map_chunks(math.sqrt, chunks, labels=["a", "b", "c", "d"])
    assert serial.results == run.results and serial.failures == run.failures and serial.executor == "serial"


def test_small_sweep_on_the_cluster_is_identical_to_the_serial_run(client):
    """2 layouts x 2 camera counts (including the singular c=2 round layout, whose exact reference
    needs the IPOPT fallback on the workers) x 2 sigmas, dlt/st/newton, 2 chunks per setting."""
    kw = dict(layouts=("round", "half"), cameras=(2, 3), sigmas=(4.0, 12.0), methods=("dlt", "st", "newton"),
              n_steps=(1, 3), frames=24, chunk_frames=12, seed=11)
    progress = []
    on_cluster = study.run_study(client=client, progress=lambda *a: progress.append(a), **kw)
    serial = study.run_study(**kw)
    assert on_cluster.failures == [] and on_cluster.executor.startswith("client")
    assert len(progress) == 16 and sorted(p[0] for p in progress) == list(range(1, 17))
    assert same_rows(on_cluster.rows, serial.rows)
    assert any(r["singular"] is True for r in on_cluster.rows)


def test_failing_setting_on_the_cluster_is_reported_and_the_rest_completes(client):
    kw = dict(layouts=("round",), cameras=(1, 3), sigmas=(5.0,), methods=("dlt", "st"), n_steps=(3,), frames=40,
              chunk_frames=20, seed=0)
    on_cluster = study.run_study(client=client, **kw)
    assert [f.index for f in on_cluster.failures] == [0, 1]
    assert all("n_cameras" in f.error for f in on_cluster.failures)
    serial = study.run_study(**kw)
    assert same_rows(on_cluster.rows, serial.rows)
    assert [r["frames"] for r in on_cluster.rows] == [0, 0, 40, 40]


def test_scheduler_address_path(cluster):
    """--scheduler: connect to a running scheduler by its address (here the fixture's)."""
    run = map_chunks(math.sqrt, [1.0, 4.0], scheduler=cluster.scheduler_address)
    assert run.results == [1.0, 2.0] and run.executor == f"scheduler {cluster.scheduler_address}"


def test_unreachable_scheduler_is_a_clear_error():
    with pytest.raises(ClusterError, match="scheduler: could not reach"):
        map_chunks(math.sqrt, [1.0], scheduler="tcp://127.0.0.1:9", connect_timeout=1.0)


def test_solve_chunked_matches_solve(client):
    """solve_chunked on the cluster: the same joints, objective, statuses and certificates as one
    serial st_opt.solve call (per-frame computations; identical arithmetic)."""
    scene = st_opt.synthetic.scene(n_cameras=3, layout="half", sigma=6.0, n_frames=70, seed=8)
    problem = scene.problem()
    for method, opts in (("st", {"n_steps": 3}), ("newton", {})):
        ref = st_opt.solve(problem, method, threads=1, **opts)
        got = solve_chunked(problem, method, chunk_frames=25, client=client, **opts)
        assert got.extras["chunk_failures"] == []
        np.testing.assert_array_equal(got.joints, ref.joints)
        np.testing.assert_array_equal(got.objective, ref.objective)
        np.testing.assert_array_equal(got.certified, ref.certified)
        assert list(got.status) == list(ref.status)
        np.testing.assert_array_equal(got.kkt.feasibility, ref.kkt.feasibility)


def test_solve_chunked_flags_the_frames_of_failed_chunks(client):
    """n_steps=0 passes the option-name check and is refused inside run() on the workers: every chunk
    fails, and every frame is NaN with status 'failed' (none is dropped)."""
    problem = st_opt.synthetic.scene(n_cameras=3, sigma=4.0, n_frames=30, seed=1).problem()
    with pytest.warns(RuntimeWarning, match="no usable solution"):
        res = solve_chunked(problem, "st", chunk_frames=10, client=client, n_steps=0)
    assert res.joints.shape == (30, 17, 3) and np.isnan(res.joints).all()
    assert res.status_counts() == {"failed": 30}
    assert [f.label for f in res.extras["chunk_failures"]] == ["frames 0-9", "frames 10-19", "frames 20-29"]
    assert all("n_steps" in f.error for f in res.extras["chunk_failures"])
    assert "failed" in res.message


def test_frame_chunks_cover_every_frame_once():
    assert frame_chunks(7, 3) == [slice(0, 3), slice(3, 6), slice(6, 7)]
    assert frame_chunks(0, 3) == []
    with pytest.raises(st_opt.ProblemError, match="chunk_frames"):
        frame_chunks(7, 0)


def test_solve_chunked_refuses_frames_coupled_by_shared_lengths():
    from st_opt.constraints import SharedLengths
    from st_opt.experiments.distributed import solve_chunked
    scene = st_opt.synthetic.scene(4, "round", 4.0, 6, seed=1)
    p = st_opt.Problem(scene.skeleton, scene.projections, scene.keypoints, constraints=[SharedLengths()])
    with pytest.raises(st_opt.UnsupportedError, match="SharedLengths couples every frame"):
        solve_chunked(p, "ipopt", chunk_frames=2)
