"""Shared test configuration: deterministic hypothesis, Agg backend, a per-run model cache."""

from __future__ import annotations

import os

import matplotlib
from hypothesis import settings

matplotlib.use("Agg")

settings.register_profile("hybavg", derandomize=True, database=None, deadline=None, max_examples=50)
settings.load_profile("hybavg")

# Keep generated modules out of the user's cache unless the caller chose a place.
os.environ.setdefault("HYBAVG_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".hybavg-cache"))
