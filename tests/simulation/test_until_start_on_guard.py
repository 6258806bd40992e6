"""`until` stops at the first firing of the guard after t0. A run started on the guard, moving into its
firing side, fires it at t0 (an event, applied and recorded) and goes on to the next firing: where
the return map on that guard ends (the rule in hybavg.simulate's docstring and docs/errors.md)."""

from __future__ import annotations

import pytest

import hybavg
from hybavg.simulate import SimulationStatus

G = 9.81
E = 0.8


def test_until_from_a_start_on_the_guard_goes_on_to_the_next_firing() -> None:
    tr = hybavg.simulate("bouncing-ball", {"h": 0.0, "v": -1.0}, t_max=5.0, until="impact")
    assert tr.status is SimulationStatus.GUARD_REACHED, tr.message
    # the bounce at t0 = 0 (v = -1 -> +e), then the impact after a flight of 2 e / g
    assert tr.n_events == 2 and tr.events[0].t == 0.0
    assert tr.events[0].x_plus[1] == pytest.approx(E, abs=1e-15)
    assert tr.t_final == pytest.approx(2.0 * E / G, abs=1e-12)
    assert tr.events[1].x_minus[1] == pytest.approx(-E, abs=1e-11)


def test_until_agrees_with_the_return_map_on_the_guard() -> None:
    """P on the guard `impact` (coordinate v) from v = -1: the next arrival at the guard, before
    its reset, and the flow time: the last event of simulate(until='impact') from (0, -1)."""
    P = hybavg.return_map("bouncing-ball", section="impact", coords=["v"], rtol=1e-9, atol=1e-12)
    res = P.evaluate([-1.0])
    assert res.success, res.message
    tr = hybavg.simulate("bouncing-ball", {"h": 0.0, "v": -1.0}, t_max=5.0, until="impact")
    last = tr.events[-1]
    assert last.t == pytest.approx(res.flow_time, abs=1e-12)
    assert last.x_minus[1] == pytest.approx(res.value[0], abs=1e-11)
    assert last.x_minus[0] == pytest.approx(res.x_end[0], abs=1e-11)


@pytest.mark.parametrize("t0", [0.0, 1e6])
def test_until_from_above_the_guard_stops_at_its_first_impact(t0: float) -> None:
    """Unchanged for a run that does not start on the guard: the first impact ends it."""
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t0=t0, t_max=t0 + 5.0, until="impact")
    assert tr.status is SimulationStatus.GUARD_REACHED and tr.n_events == 1
    assert tr.t_final - t0 == pytest.approx((2.0 / G) ** 0.5, abs=1e-9)


def test_without_until_the_start_on_the_guard_still_bounces() -> None:
    tr = hybavg.simulate("bouncing-ball", {"h": 0.0, "v": -1.0}, t_max=0.2, params={"e": 1.0})
    assert tr.events[0].t == 0.0 and tr.status is SimulationStatus.T_MAX
