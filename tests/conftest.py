"""Shared test configuration: deterministic hypothesis, Agg backend, a per-run model cache, and the
engine compiled once before the first test (by one process: see :func:`compiled_engine`)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import matplotlib
import pytest
from hypothesis import settings

matplotlib.use("Agg")

settings.register_profile("hybavg", derandomize=True, database=None, deadline=None, max_examples=50)
settings.load_profile("hybavg")

# Keep generated modules out of the user's cache unless the caller chose a place.
os.environ.setdefault("HYBAVG_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".hybavg-cache"))


@contextlib.contextmanager
def _engine_lock() -> Iterator[None]:
    """An exclusive lock on a file beside the engine's cache, held while the engine is compiled (POSIX
    only; elsewhere no lock: each process then compiles the engine itself, as without this)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    from hybavg import _cache

    path = _cache.engine_dir() / "compile.lock"
    with open(path, "a+b") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@pytest.fixture(scope="session", autouse=True)
def compiled_engine() -> None:
    """Compile (or load) the engine once, before the first test, so that no test's time or log
    records include the one-time engine compile.

    With xdist every worker is a process of its own and would compile the whole engine at the same
    time as the others (twice the CPU for the same cache files). The first worker to take the lock
    compiles; the others wait for it and then find the engine in the cache.
    """
    from hybavg._engine.warmup import ensure_engine

    with _engine_lock():
        ensure_engine()


# ---------------------------------------------------------------------------------- xdist scheduling
# `--dist loadfile` sends whole files to workers, so that a module fixture is computed once. Two changes
# to it, both for the wall time of a run on few cores:
#
# * files that share per-process results form one unit: the derive tests meet the same SymPy
#   derivations and simplifications (remembered per process by hybavg.derive) in three files;
# * units are handed out costliest first (CPU seconds of a warm run, below; the other files after them,
#   in collection order), so that the run does not end with one worker on a long file while the
#   other idles. xdist's own order (most tests first) puts a file of 180 quick tests before one of 32
#   slow ones.
_GROUPS = {
    "tests/studies/test_derive.py": "derive",
    "tests/studies/test_derive_numeric_fold.py": "derive",
    "tests/cli/test_derive.py": "derive",
}
_COSTLIEST_FIRST = (
    "derive",                                           # about 80 s CPU together
    "tests/studies/test_continuation_def1.py",          # 60 s
    "tests/studies/test_continuation.py",               # 27 s
    "tests/averaging/test_averaging.py",                # 12 s
    "tests/report/test_report.py",
    "tests/project/test_benchmarks_smoke.py",           # a subprocess: its CPU is not the worker's
    "tests/engine/test_compile_cache.py",               # subprocesses
    "tests/cli/test_sweep.py",                          # subprocesses
    "tests/engine/test_event_throughput.py",
    "tests/cli/test_continuation.py",
    "tests/averaging/test_averaging_compare.py",
    "tests/averaging/test_averaging_models.py",
    "tests/simulation/test_simulate.py",
    "tests/studies/test_continuation_bifurcations.py",
    "tests/studies/test_sweep.py",
    "tests/engine/test_codegen.py",
    "tests/studies/test_sweep_dask.py",
)


def _unit(nodeid: str) -> str:
    path = nodeid.split("::", 1)[0]
    return _GROUPS.get(path, path)


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    """Items in the order their units are handed out (see above); within a file, as written."""
    rank = {u: i for i, u in enumerate(_COSTLIEST_FIRST)}
    order = {id(it): (rank.get(_unit(it.nodeid), len(rank)), k) for k, it in enumerate(items)}
    items.sort(key=lambda it: order[id(it)])


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config: pytest.Config, log: object) -> object:
    """`--dist loadfile` with the units above, in collection order."""
    if config.getvalue("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class _Units(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return _unit(nodeid)

    config.option.loadscopereorder = False
    return _Units(config, log)
