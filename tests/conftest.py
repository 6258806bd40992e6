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

