"""The log-log slope of compare(): the least-squares slope, bit for bit as scipy.stats.linregress gives
it (computed with NumPy's covariance, so that compare() does not import scipy.stats)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import linregress

from hybavg.averaging.compare import _slope


@pytest.mark.parametrize("n", [2, 3, 4, 7])
def test_slope_is_linregress_bit_for_bit(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(50):
        eps = np.sort(rng.uniform(1e-3, 0.5, n))
        err = eps ** rng.uniform(1, 3) * np.exp(rng.normal(0, 0.3, n))
        assert _slope(eps, err, None) == float(linregress(np.log(eps), np.log(err)).slope)


def test_slope_of_a_power_law_and_the_filters() -> None:
    eps = np.array([0.01, 0.02, 0.05, 0.1])
    assert _slope(eps, 3.0 * eps ** 2, None) == pytest.approx(2.0, rel=1e-13)
    # a zero or non-finite error and the eps above fit_max_eps are left out of the fit
    err = np.array([3e-4, 0.0, np.nan, 5 * 0.1 ** 3])
    assert _slope(eps, err, None) == pytest.approx(np.log(5e-3 / 3e-4) / np.log(10.0), rel=1e-13)
    assert _slope(eps, 7 * eps ** 2.5, 0.05) == pytest.approx(2.5, rel=1e-13)
    assert _slope(eps, 7 * eps ** 2.5, 0.01) is None          # one point left: no line
    assert _slope(np.array([0.1, 0.1]), np.array([1e-3, 2e-3]), None) is None
