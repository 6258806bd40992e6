"""Sweeps on a real Dask cluster (dask.distributed.LocalCluster, two worker processes on loopback):
the same bits as the local run and as workers=1, whatever the chunking."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

import hybavg

distributed = pytest.importorskip("dask.distributed")

GRID = {"k": np.linspace(0.25, 0.75, 4), "beta": np.linspace(6.0, 18.0, 5)}
GUESS = [0.03]  # away from a* = k/beta: Newton iterates at every point


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


def assert_same_bits(a: hybavg.SweepResult, b: hybavg.SweepResult) -> None:
    for name in ("x2", "eigenvalues", "status", "iterations", "residual", "flow_time", "guesses",
                 "predicted_eigenvalues", "params"):
        assert _bits(getattr(a, name)) == _bits(getattr(b, name)), name
    assert list(a.verdict) == list(b.verdict)


@pytest.fixture(scope="module")
def client() -> Iterator[object]:
    # no dashboard; the scheduler's own HTTP server (which dashboard_address=None leaves on port 8787) on a
    # free port, so that a cluster someone else runs on this machine cannot fail the fixture
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                       silence_logs=50)
    # not the default client: a sweep given an address must work without one
    cl = distributed.Client(cluster, set_as_default=False)
    try:
        yield cl
    finally:
        cl.close()
        cluster.close()


@pytest.fixture(scope="module")
def local() -> hybavg.SweepResult:
    return hybavg.sweep("hopper", GRID, guess=GUESS, progress=False)


def test_cluster_has_two_worker_processes(client: object) -> None:
    info = client.scheduler_info()  # type: ignore[attr-defined]
    assert len(info["workers"]) == 2
    assert all(addr.startswith("tcp://127.0.0.1:") for addr in info["workers"])
    pids = client.run(__import__("os").getpid)  # type: ignore[attr-defined]
    assert len(set(pids.values())) == 2 and __import__("os").getpid() not in pids.values()


def test_dask_client_equals_local_and_workers_one(client: object, local: hybavg.SweepResult) -> None:
    assert np.all(local.ok) and np.all(local.iterations > 0)
    one = hybavg.sweep("hopper", GRID, guess=GUESS, workers=1, progress=False)
    assert_same_bits(local, one)
    for chunk in (None, 3, 7):
        dk = hybavg.sweep("hopper", GRID, guess=GUESS, scheduler=client, chunk_size=chunk, progress=False)
        assert_same_bits(local, dk)
    # the chunks really ran in the worker processes: each built its return map there
    built = client.run(lambda: len(__import__("hybavg.sweep", fromlist=["_WORKER_MAPS"])._WORKER_MAPS))  # type: ignore[attr-defined]
    assert sorted(built.values()) == [1, 1]


def test_dask_by_address_with_continuation(client: object) -> None:
    address = client.scheduler.address  # type: ignore[attr-defined]
    assert address.startswith("tcp://127.0.0.1:")
    here = hybavg.sweep("hopper", GRID, guess=GUESS, continuation=True, progress=False)
    there = hybavg.sweep("hopper", GRID, guess=GUESS, continuation=True, scheduler=address, chunk_size=2,
                         progress=False)
    assert_same_bits(here, there)
    assert _bits(here.grid(here.guesses)[:, 1:, 0]) == _bits(here.grid(here.fixed_points)[:, :-1, 0])


def test_model_from_python_goes_to_the_workers(client: object) -> None:
    # a system that is not a built-in: the workers get it by value (no file to read there)
    system = hybavg.load_model("hopper").with_params(omega=40.0)
    here = hybavg.sweep(system, {"k": [0.3, 0.5]}, progress=False)
    there = hybavg.sweep(system, {"k": [0.3, 0.5]}, scheduler=client, chunk_size=1, progress=False)
    assert_same_bits(here, there)
    assert here.params[0, here.param_names.index("omega")] == 40.0


def test_unreachable_scheduler_is_a_clear_error() -> None:
    with pytest.raises(hybavg.errors.ParameterError, match="cannot connect"):
        hybavg.sweep("hopper", {"k": [0.4]}, scheduler="tcp://127.0.0.1:9", progress=False)
