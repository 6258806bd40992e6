"""Shared test configuration: deterministic hypothesis, Agg backend, a per-run model cache, and the
engine compiled once before the first test."""

from __future__ import annotations

import os

import matplotlib
import pytest
from hypothesis import settings

matplotlib.use("Agg")

settings.register_profile("hybavg", derandomize=True, database=None, deadline=None, max_examples=50)
settings.load_profile("hybavg")

# Keep generated modules out of the user's cache unless the caller chose a place.
os.environ.setdefault("HYBAVG_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".hybavg-cache"))


@pytest.fixture(scope="session", autouse=True)
def compiled_engine() -> None:
    """Compile (or load) the engine once, before the first test, so that no test's time or log
    records include the one-time engine compile."""
    from hybavg._engine.warmup import ensure_engine

    ensure_engine()
