"""Events do not depend on where time starts or on its unit: shifting t0 to 1e13 or scaling time by
1e-25 gives the same events (up to the time resolution), never a lost event or a false Zeno."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hybavg
from hybavg.simulate import Status

# elastic ball from h = 1 at rest: impacts at t_k = (2k + 1) sqrt(2/g), k = 0, 1, ...
G = 9.81
T1 = math.sqrt(2.0 / G)


@pytest.mark.parametrize("t0", [0.0, 1e9, 1e12, 1e13, 3e13, 1e14])
def test_elastic_ball_events_at_large_absolute_times(t0: float) -> None:
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t0=t0, t_max=t0 + 5.0, params={"e": 1.0})
    assert tr.status is Status.T_MAX, tr.message
    want = np.array([(2 * k + 1) * T1 for k in range(6)])   # 0.4515 .. 4.967 s after t0
    assert tr.n_events == 6
    tol = max(1e-9, 8 * math.ulp(t0 + 5.0))  # the time resolution at t0
    np.testing.assert_allclose(tr.event_times - t0, want, rtol=0, atol=tol)
    v = math.sqrt(2 * G)
    for e in tr.events:  # each impact on the floor at the speed of the drop, to the time resolution
        assert abs(e.x_minus[0]) <= v * tol + 1e-9 and abs(abs(e.x_minus[1]) - v) <= 2 * G * tol * tr.n_events + 1e-6


def test_time_too_coarse_to_resolve_the_events_is_reported_not_hidden() -> None:
    # at t0 = 1e16 the spacing of floats (2 s) exceeds the bounce period (0.9 s)
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t0=1e16, t_max=1e16 + 20.0, params={"e": 1.0})
    assert not (tr.status is Status.T_MAX and tr.n_events < 20), (tr.status, tr.n_events)


@pytest.mark.parametrize("g", [9.81, 1e50, 1e-30])
def test_zeno_detection_does_not_depend_on_the_unit_of_time(g: float) -> None:
    """Dropped from h = 1 with restitution e = 0.8: impacts accumulate at
    t_acc = sqrt(2/g) (1 + e)/(1 - e) = 9 sqrt(2/g); the run stops at the same event count and
    the same t_acc / sqrt(2/g) whatever g."""
    unit = math.sqrt(2.0 / g)
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t_max=20.0 * unit, params={"g": g, "e": 0.8},
                         atol=1e-12 * min(1.0, math.sqrt(2.0 * g)), max_events=10_000)
    assert tr.status is Status.ZENO, tr.message
    assert tr.zeno_time is not None and abs(tr.zeno_time / unit - 9.0) < 1e-6
    ref = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t_max=20.0 * T1, params={"g": G, "e": 0.8},
                          atol=1e-12, max_events=10_000)
    assert abs(tr.n_events - ref.n_events) <= 1
