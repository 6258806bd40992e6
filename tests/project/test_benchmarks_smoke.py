"""``python -m benchmarks --quick`` runs and prints its one table (tiny sizes; the script itself
asserts every answer: each batch within 1e-10 of the plain loop at rtol 1e-13, scipy's results
next to hybavg's)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from .._paths import ROOT

ROWS = ("one map P(a0)", "fixed point + Jacobian", "4 x 4 sweep",
        "fixed points with multipliers, 1 core (fixed_point_batch from x2*",
        "fixed points with multipliers, 2 cores (fixed_point_batch from 1.25 x2*",
        "maps/s, 1 core: plain Numba prange loop (arrays",
        "maps/s, 2 cores: plain Numba prange loop (written out", "maps/s, 1 core: P.batch, tan guard (model file",
        "maps/s, 2 cores: P.batch, pole-free guard", "maps/s, 1 core: P.batch, tan guard with its pole in its region")


@pytest.mark.slow
def test_quick_benchmark_prints_one_table() -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-m", "benchmarks", "--quick"], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=1800)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.splitlines()
    assert lines.count("| measurement | hybavg | reference | ratio | check |") == 1
    rows = [line for line in lines if line.startswith("| ") and not line.startswith("| ---")][1:]
    for name in ROWS:
        assert sum(name in r for r in rows) == 1, name
    # every row has its five cells, and the ratios against the plain loop are numbers
    assert all(r.count("|") == 6 for r in rows)
    batch = [r for r in rows if "P.batch" in r]
    assert len(batch) == 6 and all("x arrays loop" in r and "x written-out loop" in r for r in batch)
