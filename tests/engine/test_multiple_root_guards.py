"""A guard with a multiple root is crossed transversally where the flow crosses its zero set:
grazing is decided from the sign change and the state (the far side of the crossing beyond the
integration tolerance), not from d gamma/dt, which vanishes at a multiple root."""

from __future__ import annotations

import math

import pytest

import hybavg
from hybavg.simulate import SimulationStatus

from ._event_models import ball

G = 9.81


@pytest.mark.parametrize(("expr", "h0", "h_hit"), [
    ("h", 1.0, 0.0),
    ("h**3", 1.0, 0.0),
    ("h**2*h", 1.0, 0.0),
    ("h**5", 1.0, 0.0),
    ("h**7", 1.0, 0.0),
    ("(h - 1)**3", 2.0, 1.0),
    ("1e-30*h**3", 1.0, 0.0),
    ("1e30*(h - 0.5)**5", 1.0, 0.5),
    ("h**3*(1 + v**2)", 1.0, 0.0),     # a multiple root whose factor depends on the state
])
def test_impact_through_a_multiple_root(expr: str, h0: float, h_hit: float) -> None:
    """Dropped from h0 at rest: the impact where h reaches h_hit, at t = sqrt(2 (h0 - h_hit)/g) with
    v = -sqrt(2 g (h0 - h_hit)); one reset, no GRAZING."""
    tr = hybavg.simulate(ball(expr, reset_h=repr(h_hit)), {"h": h0, "v": 0.0}, t_max=2.0, max_events=1)
    assert tr.status is SimulationStatus.MAX_EVENTS, tr.message
    ev = tr.events[0]
    drop = h0 - h_hit
    assert ev.t == pytest.approx(math.sqrt(2.0 * drop / G), abs=1e-12)
    assert ev.x_minus[0] == pytest.approx(h_hit, abs=1e-11)
    assert ev.x_minus[1] == pytest.approx(-math.sqrt(2.0 * G * drop), rel=1e-11)


def test_elastic_bounces_on_a_cubic_guard_keep_every_impact() -> None:
    """e = 1 with guard h**3: impacts at (2k + 1) sqrt(2/g), as with the guard h."""
    tr = hybavg.simulate(ball("h**3"), {"h": 1.0, "v": 0.0}, t_max=10.0)
    ref = hybavg.simulate(ball("h"), {"h": 1.0, "v": 0.0}, t_max=10.0)
    assert tr.status is SimulationStatus.T_MAX and tr.n_events == ref.n_events == 11
    t1 = math.sqrt(2.0 / G)
    for k, e in enumerate(tr.events):
        assert e.t == pytest.approx((2 * k + 1) * t1, abs=1e-9)


@pytest.mark.parametrize("g", [1e-30, 1e50])
def test_multiple_root_under_time_scaling(g: float) -> None:
    """The same drop in another unit of time: impact at sqrt(2/g), not GRAZING."""
    tr = hybavg.simulate(ball("h**3"), {"h": 1.0, "v": 0.0}, t_max=2.0 * math.sqrt(2.0 / g), max_events=1,
                         params={"g": g}, atol=1e-12 * min(1.0, math.sqrt(2.0 * g)))
    assert tr.status is SimulationStatus.MAX_EVENTS, tr.message
    assert tr.events[0].t == pytest.approx(math.sqrt(2.0 / g), rel=1e-11)


def test_a_true_graze_is_still_grazing() -> None:
    """Thrown up to exactly h = 1 (v0 = sqrt(2 g)) under the falling guard h - 1 ... it touches the
    guard's zero set from below at its apex, tangentially: GRAZING at t = sqrt(2/g), not an event."""
    sys = ball("1 - h")   # falling through 0 means h rising through 1
    tr = hybavg.simulate(sys, {"h": 0.0, "v": math.sqrt(2.0 * G)}, t_max=1.0)
    assert tr.status is SimulationStatus.GRAZING, tr.message
    assert tr.t_final == pytest.approx(math.sqrt(2.0 / G), abs=1e-4) and tr.n_events == 0
