"""Events do not depend on where time starts or on its unit: shifting t0 to 1e13 or scaling time by
1e-25 gives the same events (up to the time resolution), never a lost event or a false Zeno."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hybavg
from hybavg.simulate import SimulationStatus

# elastic ball from h = 1 at rest: impacts at t_k = (2k + 1) sqrt(2/g), k = 0, 1, ...
G = 9.81
T1 = math.sqrt(2.0 / G)


@pytest.mark.parametrize("t0", [0.0, 1e9, 1e12, 1e13, 3e13, 1e14])
def test_elastic_ball_events_at_large_absolute_times(t0: float) -> None:
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t0=t0, t_max=t0 + 5.0, params={"e": 1.0})
    assert tr.status is SimulationStatus.T_MAX, tr.message
    want = np.array([(2 * k + 1) * T1 for k in range(6)])   # 0.4515 .. 4.967 s after t0
    assert tr.n_events == 6
    # the time resolution of one event at t0: the root is located to a bracket of 2 eps |t| in time
    # (kernels._detect_events' tol_theta), and its time t + theta h is rounded (half an ulp); the
    # next flight starts from that time and from the state at the root, so the errors of the events
    # before add up: event k (1-based) is within k times that
    tol = max(1e-9, 2 * np.finfo(float).eps * (t0 + 5.0) + 0.5 * math.ulp(t0 + 5.0))
    k = np.arange(1, 7)
    assert np.all(np.abs(tr.event_times - t0 - want) <= k * tol), (tr.event_times - t0 - want) / math.ulp(t0 + 5.0)
    v = math.sqrt(2 * G)
    for e in tr.events:  # each impact on the floor (to one event's resolution) at the speed of the drop
        assert abs(e.x_minus[0]) <= v * tol + 1e-9 and abs(abs(e.x_minus[1]) - v) <= 2 * G * tol * tr.n_events + 1e-6


def test_time_too_coarse_to_resolve_the_events_is_reported_not_hidden() -> None:
    # at t0 = 1e16 the spacing of floats (2 s) exceeds the bounce period (0.9 s)
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t0=1e16, t_max=1e16 + 20.0, params={"e": 1.0})
    assert not (tr.status is SimulationStatus.T_MAX and tr.n_events < 20), (tr.status, tr.n_events)


@pytest.mark.parametrize("g", [9.81, 1e50, 1e-30])
def test_zeno_detection_does_not_depend_on_the_unit_of_time(g: float) -> None:
    """Dropped from h = 1 with restitution e = 0.8: impacts accumulate at
    t_acc = sqrt(2/g) (1 + e)/(1 - e) = 9 sqrt(2/g); the run stops at the same event count and
    the same t_acc / sqrt(2/g) whatever g."""
    unit = math.sqrt(2.0 / g)
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t_max=20.0 * unit, params={"g": g, "e": 0.8},
                         atol=1e-12 * min(1.0, math.sqrt(2.0 * g)), max_events=10_000)
    assert tr.status is SimulationStatus.ZENO, tr.message
    assert tr.zeno_time is not None and abs(tr.zeno_time / unit - 9.0) < 1e-6
    ref = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t_max=20.0 * T1, params={"g": G, "e": 0.8},
                          atol=1e-12, max_events=10_000)
    assert abs(tr.n_events - ref.n_events) <= 1


# ------------------------------------------------------------------ scales of the state and tolerances
@pytest.mark.parametrize("atol", [1e-200, 1e-300])
def test_tiny_atol_is_not_a_non_finite_flow(atol: float) -> None:
    """atol = 1e-200 at a state component that is 0 (v at the start) makes the squared error ratios
    overflow; that is a step far too large, not a non-finite flow: same impacts as at atol = 1e-12."""
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t_max=5.0, params={"e": 1.0}, atol=atol)
    assert tr.status is SimulationStatus.T_MAX, tr.message
    want = np.array([(2 * k + 1) * T1 for k in range(6)])
    np.testing.assert_allclose(tr.event_times, want, rtol=0, atol=1e-9)


@pytest.mark.parametrize(("size", "atol"), [(1e200, 1e-12), (1e-200, 1e-215)])
def test_flows_of_extreme_size(size: float, atol: float) -> None:
    """h0 = g = size: the flow is of size 1e200 (or 1e-200) and the impacts are at
    (2k + 1) sqrt(2 h0/g) = (2k + 1) sqrt(2) whatever the size, at speed sqrt(2 g h0) = sqrt(2) size."""
    tr = hybavg.simulate("bouncing-ball", {"h": size, "v": 0.0}, t_max=10.0, params={"e": 1.0, "g": size},
                         atol=atol)
    assert tr.status is SimulationStatus.T_MAX, tr.message
    want = np.array([(2 * k + 1) * math.sqrt(2.0) for k in range(4)])
    np.testing.assert_allclose(tr.event_times, want, rtol=0, atol=1e-9)
    for e in tr.events:
        assert e.x_minus[1] == pytest.approx(-math.sqrt(2.0) * size, rel=1e-8)


# ------------------------------------------------------------------ what float64 time cannot resolve
@pytest.mark.parametrize("t0", [1e15, 1e16, 1e17])
def test_events_closer_than_the_time_resolution_are_reported(t0: float) -> None:
    """A bounce period (0.9 s) below 16 ulps of t: status TIME_RESOLUTION (the orbit moved between
    the events), neither a silent T_MAX with lost events nor a false ZENO."""
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t0=t0, t_max=t0 + 20.0, params={"e": 1.0})
    assert tr.status is SimulationStatus.TIME_RESOLUTION and not tr.success, tr.message
    assert tr.zeno_time is None and "ulp" in tr.message
    assert np.all(np.diff(tr.event_times) >= 0)
    # every event found is a true impact (v = -sqrt(2 g), before the reset)
    for e in tr.events:
        assert e.x_minus[1] == pytest.approx(-math.sqrt(2 * G), rel=1e-6)


def test_events_at_one_time_without_motion_are_still_zeno() -> None:
    """A ball at rest on the floor: events at one time with nothing moving between them: ZENO."""
    tr = hybavg.simulate("bouncing-ball", {"h": 0.0, "v": 0.0}, t_max=2.0)
    assert tr.status is SimulationStatus.ZENO and tr.zeno_time == 0.0, tr.message


@pytest.mark.parametrize("t0", [0.0, 1.0])
def test_a_fast_ball_in_a_long_unit_of_time(t0: float) -> None:
    """g = 1e50: bounces every 2.8e-25 s. From t0 = 0 every impact is resolved (the run ends at t_max,
    no Zeno); from t0 = 1, where the ulp of t is 2.2e-16, float64 cannot separate them: said so."""
    unit = math.sqrt(2.0 / 1e50)
    # (from t0 = 1 the horizon is t0 + 1e-12: t0 + 10 units would round to t0 itself)
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t0=t0,
                         t_max=t0 + (10.0 * unit if t0 == 0.0 else 1e-12), params={"g": 1e50, "e": 1.0})
    if t0 == 0.0:
        assert tr.status is SimulationStatus.T_MAX and tr.n_events == 5, tr.message
        np.testing.assert_allclose(tr.event_times / unit, [1.0, 3.0, 5.0, 7.0, 9.0], rtol=1e-9)
    else:
        assert tr.status is SimulationStatus.TIME_RESOLUTION, tr.message


@pytest.mark.parametrize("t0", [0.0, 1e9, 1e13])
def test_sliding_and_multiple_roots_under_a_time_shift(t0: float) -> None:
    from ._event_models import ball, two_sided

    tr = hybavg.simulate(two_sided("-c", "c"), {"x": 1.0, "y": 0.0}, mode="above", t0=t0, t_max=t0 + 5.0)
    assert tr.status is SimulationStatus.SLIDING and tr.n_events == 1, tr.message
    tol = max(1e-12, 8 * math.ulp(t0 + 5.0))
    assert abs(tr.t_final - t0 - 1.0) <= tol
    tr = hybavg.simulate(ball("h**3"), {"h": 1.0, "v": 0.0}, t0=t0, t_max=t0 + 1.0, max_events=1)
    assert tr.status is SimulationStatus.MAX_EVENTS, tr.message
    assert abs(tr.events[0].t - t0 - T1) <= max(1e-12, 8 * math.ulp(t0 + 5.0))
