"""The report's comparison over eps (one analysis, Thm. 1's eigenvalues from its closed forms) gives the
numbers of :func:`hybavg.compare` (one analysis per eps), without importing scipy.stats."""

from __future__ import annotations

import numpy as np
import pytest

import hybavg
from hybavg.report import _comparison


@pytest.mark.parametrize(("model", "eps"), [("hopper", [0.01, 0.02, 0.05, 0.1]),
                                            ("examples/reservoir.toml", [0.01, 0.02, 0.05, 0.1]),   # 0.1: own eps
                                            ("counterexample", [0.05, 0.2])])                     # Def. 1 fails
def test_report_comparison_equals_compare(model: str, eps: list[float]) -> None:
    system = hybavg.load_model(model)
    rep = hybavg.analyze(system)
    got = _comparison(system, rep, eps)
    want = hybavg.compare(system, eps)
    assert np.array_equal(got.eps, want.eps) and got.method == want.method
    assert (got.averageable, got.verdict, got.model) == (want.averageable, want.verdict, want.model)
    for a, b in zip(got.true_eigenvalues, want.true_eigenvalues, strict=True):
        assert np.array_equal(a, b)
    for a, b in zip(got.predicted_eigenvalues, want.predicted_eigenvalues, strict=True):
        assert np.max(np.abs(np.sort_complex(a) - np.sort_complex(b))) <= 1e-13
    assert np.allclose(got.error, want.error, rtol=1e-9, atol=1e-15)
    assert got.slope == pytest.approx(want.slope, rel=1e-12)


def test_report_comparison_does_not_import_scipy_stats() -> None:
    import subprocess
    import sys

    code = ("import sys, hybavg; from hybavg.report import _comparison; s = hybavg.load_model('hopper'); "
            "c = _comparison(s, hybavg.analyze(s), [0.01, 0.02]); assert c.slope is not None; "
            "print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
