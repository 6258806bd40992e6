"""The step cap's quadratic model of a guard moving away from zero uses the guard's own curvature.

`_step_cap` models gamma over the next step as q(s) = gamma + gamma' s + c s^2/2, c = (gamma'_1 -
gamma'_0)/h; for a guard moving away from zero it also bounds the nonlinear part of its Hermite cubic
on the last step (coefficients in units of that step). Both are invariant under scaling time: a guard
g(t/T) sampled at steps h T must get the cap T times the cap of g(t) at steps h. Take the guard
gamma(t) = -1 - t/T + (t/T)^2, negative, falling and decelerating (it turns back and crosses zero at
t/T = (1 + sqrt 5)/2 = 1.618), sampled at t = 0 and t = 0.1 T:

    gamma = -1.09, gamma' = -0.8/T, c = 2/T^2, so the time-scale cap is
    max(|gamma'|/c, sqrt(|gamma|/c)) = T sqrt(1.09/2) = 0.7382 T,

the Hermite cubic's quadratic coefficient is 0.01 (|gamma| / 0.01 gives 0.1 T sqrt(109) = 1.044 T,
not lower), its cubic one 0 (an exact parabola), and q's root ahead, (0.8 + sqrt 5)/2 T = 1.518 T
(the crossing at 1.618 T, 0.1 T later), gives 3 x 1.518 T: the cap is 0.7382 T for every T. (When
the Hermite coefficient took the curvature's name, the root came from 0.01 s^2 instead of c s^2/2: a
cap of 32.5 = 0.33 T at T = 100, and 0.738 T only for T <= 1.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from hybavg._engine import kernels as K
from hybavg._engine.contract import GW_COLS, GW_CURV, GW_DOT, GW_NOISE, GW_SIGN, GW_VAL, GW_WCURV


@njit(cache=False)
def _cap(GW, gval, gdot, h):
    return K._step_cap(0, GW, gval, gdot, h)


@pytest.mark.parametrize("T", [1e-3, 1.0, 100.0, 1e4])
def test_step_cap_of_a_turning_guard_scales_with_time(T: float) -> None:
    GW = np.zeros((1, GW_COLS))
    GW[0, GW_SIGN] = -1.0
    GW[0, GW_VAL] = -1.0
    GW[0, GW_DOT] = -1.0 / T
    GW[0, GW_NOISE] = 1e-14
    GW[0, GW_CURV] = 0.0
    GW[0, GW_WCURV] = -1.0
    h = 0.1 * T
    s = h / T
    gval = -1.0 - s + s * s
    gdot = (-1.0 + 2.0 * s) / T
    cap = _cap(GW, gval, gdot, h)
    assert cap == pytest.approx(T * math.sqrt(1.09 / 2.0), rel=1e-12)
