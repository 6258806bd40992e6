"""Event bookkeeping in simulate.py: linear in the number of events; the Zeno estimator's thresholds."""

from __future__ import annotations

import collections
import importlib
import math

import numpy as np
import pytest

import hybavg
from hybavg.simulate import _ZENO_MAX_RATIO, _ZENO_SPREAD, _ZENO_WINDOW, SimulationStatus, zeno_estimate

simulate_module = importlib.import_module("hybavg.simulate")
G = 9.81


def _geometric(r: float, n: int = _ZENO_WINDOW + 2, t_acc: float = 3.0, c: float = 1.0) -> list[float]:
    """t_k = t_acc - c r^k: inter-event times c r^k (1 - r), ratio r, accumulation at t_acc."""
    return [t_acc - c * r**k for k in range(n)]


# ------------------------------------------------------------------ Zeno estimator (thresholds)
@pytest.mark.parametrize("r", [0.2, 0.5, 0.8, 0.9, 0.94, 0.949])
def test_zeno_estimate_of_a_geometric_sequence_is_its_limit(r: float) -> None:
    t_acc = 3.0
    est = zeno_estimate(_geometric(r, t_acc=t_acc))
    assert est is not None
    # t_last + d_last r/(1 - r) = t_acc exactly for an exact geometric sequence
    assert est == pytest.approx(t_acc, rel=0, abs=50 * math.ulp(t_acc) / (1 - r))


@pytest.mark.parametrize("r", [0.951, 0.96, 0.99, 0.998, 1.0, 1.1])
def test_zeno_estimate_refuses_ratios_at_or_above_the_threshold(r: float) -> None:
    assert _ZENO_MAX_RATIO == 0.95
    times = [1.0 + k for k in range(_ZENO_WINDOW + 2)] if r == 1.0 else _geometric(r)
    if r > 1.0:
        times = [1.0 + (r**k - 1) for k in range(_ZENO_WINDOW + 2)]  # growing gaps
    assert zeno_estimate(times) is None


def test_zeno_estimate_needs_a_full_window_and_agreeing_ratios() -> None:
    assert zeno_estimate(_geometric(0.5)[1:]) is None  # one time short
    times = _geometric(0.5)
    assert zeno_estimate(times) is not None
    # ratios 0.5 and 0.5 * (1 + 2 spread) alternate: spread about twice the allowed one
    d = [1.0]
    for k in range(_ZENO_WINDOW + 1):
        d.append(d[-1] * (0.5 if k % 2 == 0 else 0.5 * (1 + 2 * _ZENO_SPREAD)))
    alt = list(np.cumsum([0.0, *d]))[: _ZENO_WINDOW + 2]
    assert zeno_estimate(alt) is None
    # within the spread: accepted
    d = [1.0]
    for k in range(_ZENO_WINDOW + 1):
        d.append(d[-1] * (0.5 if k % 2 == 0 else 0.5 * (1 + 0.5 * _ZENO_SPREAD)))
    ok = list(np.cumsum([0.0, *d]))[: _ZENO_WINDOW + 2]
    assert zeno_estimate(ok) is not None
    # equal or decreasing times are not a geometric tail
    assert zeno_estimate([*times[:-1], times[-2]]) is None


def test_zeno_estimate_reads_only_the_tail() -> None:
    head = [0.0, 0.1, 0.7, 0.75]  # not geometric
    tail = _geometric(0.5, t_acc=10.0)
    both = [*head, *tail]
    assert zeno_estimate(both) == zeno_estimate(tail)
    dq = collections.deque(both, maxlen=_ZENO_WINDOW + 2)
    assert zeno_estimate(dq) == zeno_estimate(tail)


# ------------------------------------------------------------------ linear bookkeeping (finding 7)
def test_zeno_bookkeeping_is_constant_per_event(monkeypatch: pytest.MonkeyPatch) -> None:
    """simulate hands the Zeno estimator a bounded window, not the growing list of all event times;
    an event that cannot be a Zeno candidate (last inter-event ratio >= 0.95, the elastic ball's 1)
    never leaves the compiled event loop."""
    sizes: list[int] = []
    real = simulate_module.zeno_estimate

    def spy(times):  # type: ignore[no-untyped-def]
        sizes.append(len(times))
        return real(times)

    monkeypatch.setattr(simulate_module, "zeno_estimate", spy)
    traj = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, params={"e": 1.0}, t_max=1e9, max_events=300)
    assert traj.status is SimulationStatus.MAX_EVENTS and traj.n_events == 300
    assert sizes == []
    traj = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, params={"e": 0.8}, t_max=100.0)
    assert traj.status is SimulationStatus.ZENO
    # every event from the third on (ratio 0.8) is a candidate: the estimator sees each, with a window
    assert len(sizes) == traj.n_events - 2 and max(sizes) <= _ZENO_WINDOW + 2


def test_many_elastic_bounces_keep_every_event() -> None:
    """e = 1: impacts at t_k = sqrt(2 h0/g) (2k - 1), k = 1..n, all kept and in order."""
    n = 20_000
    traj = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, params={"e": 1.0, "g": G}, t_max=1e9,
                           max_events=n)
    assert traj.status is SimulationStatus.MAX_EVENTS and traj.n_events == n
    t_fall = math.sqrt(2.0 / G)
    k = np.arange(1, n + 1)
    assert np.max(np.abs(traj.event_times - t_fall * (2 * k - 1))) < 1e-6 * n * t_fall
    assert np.all(np.diff(traj.event_times) > 0)
