"""The corrector at a map's noise floor (hybavg.continuation._Engine.correct).

A one-dimensional family P(x; p) = x0 + lam (x - x0) + delta(x) with a fixed point x0 = p and a
"noise" delta that is not smooth at the scale of Newton's last steps (delta(x) = A sin(1e13 x),
like an adaptive integration whose steps change with x): Newton's corrections at the fixed point
are |delta| / |1 - lam|, and the residual cannot be brought below |delta| ~ A. With A between tol
and 10 tol the point is accepted at the noise floor, counted in ``noise_floor``; with A above 10 tol
it is not; without noise it is accepted at tol, with nothing counted.
"""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

cont = importlib.import_module("hybavg.continuation")

TOL = 1e-12
LAM = 0.7


class _NoisyFamily:
    def __init__(self, amp: float) -> None:
        self.amp = amp
        self.rm = type("RM", (), {"dimension": 1})()

    def delta(self, x: float) -> float:
        return self.amp * math.sin(1e13 * x)

    def evaluate(self, x: np.ndarray, p: float, jacobian: bool) -> tuple[np.ndarray, np.ndarray, float]:
        v = p + LAM * (x[0] - p) + self.delta(x[0])
        return np.array([v]), np.array([[LAM]]), 1.0

    def dP_dp(self, x: np.ndarray, p: float) -> np.ndarray:
        return np.array([1.0 - LAM])


def _correct(amp: float) -> tuple[cont._Engine, cont._State]:
    eng = cont._Engine(_NoisyFamily(amp), TOL)
    st, _ = eng.correct(np.array([2.0 + 1e-3, 1.0]), None, None, 0.0, fixed_p=2.0)
    return eng, st


def test_without_noise_the_point_is_accepted_at_tol() -> None:
    eng, st = _correct(0.0)
    assert abs(st.y[0] - 2.0) <= 1e-15 and eng.noise_floor == []


def test_noise_between_tol_and_ten_tol_is_accepted_at_the_floor_and_counted() -> None:
    amp = 4e-12                       # above tol max(1, |x|) = 2e-12, within 10 tol max(1, |x|) = 2e-11
    eng, st = _correct(amp)
    res = abs(float(st.P[0]) - float(st.y[0]))
    assert len(eng.noise_floor) == 1
    assert eng.noise_floor[0] == pytest.approx(res / 2.0, rel=1e-15)
    assert res <= 10 * TOL * 2.0      # within 10 tol
    # the distance to the fixed point is Newton's estimate |delta| / |1 - lam|, within 10 tol / (1 - lam)
    assert abs(st.y[0] - 2.0) <= amp / (1 - LAM) + 1e-15


def test_noise_above_ten_tol_is_not_accepted() -> None:
    with pytest.raises(cont._CorrectorFailure):
        _correct(1e-10)
