"""Sliding (chattering) surfaces: both sides' flows point into a guard. The run stops with status
SLIDING at the surface, whichever side it starts on, instead of flowing through the guard it
should fire (or firing it and then crossing the other mode's guard silently)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hybavg
from hybavg.return_map import ReturnMapStatus as RMStatus
from hybavg.simulate import SimulationStatus

from ._event_models import two_sided


@pytest.fixture(scope="module")
def sliding() -> hybavg.HybridSystem:
    return two_sided("-c", "c")


def test_sliding_from_above_stops_on_the_surface(sliding) -> None:
    tr = hybavg.simulate(sliding, {"x": 1.0, "y": 0.0}, mode="above", t_max=5.0)
    assert tr.status is SimulationStatus.SLIDING and not tr.success, tr.message
    # the guard `down` fired once where x reaches 0 (t = 1); in `below`, `up` would fire at once
    # and `above` would fire `down` at once again: stopped there, not reset
    assert tr.n_events == 1 and tr.events[0].guard == "down"
    assert tr.t_final == pytest.approx(1.0, abs=1e-12) and abs(tr.x_final[0]) <= 1e-12
    assert tr.mode_final == "below" and tr.sliding_guard == "up"
    assert tr.x_final[1] == pytest.approx(1.0, abs=1e-12)   # the clock: no time lost or gained
    assert "sliding" in tr.message and "'up'" in tr.message
    assert tr.to_dict()["status"] == "sliding" and tr.to_dict()["sliding_guard"] == "up"


def test_sliding_from_below_agrees(sliding) -> None:
    """Started on the surface in `below` (where `up` would fire at t = 0): the same status at the
    same surface, without an event; started below it, the same as from above, mirrored."""
    on = hybavg.simulate(sliding, {"x": 0.0, "y": 0.0}, mode="below", t_max=5.0)
    assert on.status is SimulationStatus.SLIDING, on.message
    assert on.n_events == 0 and on.t_final == 0.0 and on.mode_final == "below" and on.sliding_guard == "up"
    np.testing.assert_array_equal(on.x_final, [0.0, 0.0])
    under = hybavg.simulate(sliding, {"x": -1.0, "y": 0.0}, mode="below", t_max=5.0)
    assert under.status is SimulationStatus.SLIDING and under.n_events == 1 and under.events[0].guard == "up"
    assert under.mode_final == "above" and under.sliding_guard == "down"
    assert under.t_final == pytest.approx(1.0, abs=1e-12) and abs(under.x_final[0]) <= 1e-12
    top = hybavg.simulate(sliding, {"x": 0.0, "y": 0.0}, mode="above", t_max=5.0)
    assert top.status is SimulationStatus.SLIDING and top.n_events == 0 and top.sliding_guard == "down"


def test_a_surface_both_flows_cross_is_not_sliding() -> None:
    """x' = -1 on both sides: `down` fires at t = 1 and the orbit goes on below (the guard `up` of
    `below` is not fired by a flow moving down); no false SLIDING."""
    crossing = two_sided("-c", "-c")
    tr = hybavg.simulate(crossing, {"x": 1.0, "y": 0.0}, mode="above", t_max=5.0)
    assert tr.status is SimulationStatus.T_MAX and tr.n_events == 1 and tr.mode_final == "below"
    assert tr.x_final[0] == pytest.approx(-4.0, abs=1e-9)
    # x' = +1 on both sides, identity resets: from below, `up` fires at t = 1 and the orbit goes on
    rising = two_sided("c", "c")
    tr = hybavg.simulate(rising, {"x": -1.0, "y": 0.0}, mode="below", t_max=5.0)
    assert tr.status is SimulationStatus.T_MAX and tr.n_events == 1 and tr.x_final[0] == pytest.approx(4.0, abs=1e-9)


def test_a_bounce_is_not_sliding() -> None:
    """A ball started on the floor moving down bounces at once (its reset reverses the velocity, so
    the flow leaves the floor upwards and fires nothing): an event at t0, not SLIDING."""
    tr = hybavg.simulate("bouncing-ball", {"h": 0.0, "v": -1.0}, params={"e": 1.0}, t_max=0.3)
    assert tr.status is SimulationStatus.T_MAX, tr.message
    assert tr.events[0].t == 0.0 and tr.events[1].t == pytest.approx(2.0 / 9.81, abs=1e-12)


@pytest.mark.parametrize("c", [1e-30, 1.0, 1e30])
def test_sliding_time_scales_with_the_flow(sliding, c: float) -> None:
    tr = hybavg.simulate(sliding, {"x": 1.0, "y": 0.0}, mode="above", t_max=5.0 / c, params={"c": c},
                         atol=1e-12 * min(1.0, c))
    assert tr.status is SimulationStatus.SLIDING and tr.n_events == 1, tr.message
    assert tr.t_final == pytest.approx(1.0 / c, rel=1e-12)


@pytest.mark.parametrize("t0", [1e6, 1e12])
def test_sliding_at_large_absolute_times(sliding, t0: float) -> None:
    tr = hybavg.simulate(sliding, {"x": 1.0, "y": 0.0}, mode="above", t0=t0, t_max=t0 + 5.0)
    assert tr.status is SimulationStatus.SLIDING and tr.n_events == 1, tr.message
    assert abs(tr.t_final - (t0 + 1.0)) <= max(1e-12, 8 * math.ulp(t0))


def test_return_map_reports_sliding(sliding) -> None:
    """A cycle from the guard `down` (on x = 0, coordinate y) reaches the surface at once: status
    SLIDING (reason 'sliding'), and P(x) raises a ReturnMapError naming it."""
    P = hybavg.return_map(sliding, section="down", coords=["y"], max_time=5.0)
    res = P.evaluate([0.0])
    assert res.status is RMStatus.SLIDING and res.status.reason == "sliding"
    assert np.all(np.isnan(res.value))
    with pytest.raises(hybavg.errors.ReturnMapError, match="sliding"):
        P([0.0])
