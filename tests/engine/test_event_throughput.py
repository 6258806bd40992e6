"""Many events: every one kept, in order, with bounded memory per event (the compiled event loop
and the growing result arrays of hybavg.simulate; timings are in benchmarks/bench_events.py)."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

import hybavg
from hybavg.simulate import SimulationStatus

G = 9.81


@pytest.mark.slow
def test_hundred_thousand_events_with_bounded_memory() -> None:
    n = 100_000
    hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, params={"e": 1.0}, t_max=1e9, max_events=10)
    tracemalloc.start()
    try:
        tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, params={"e": 1.0}, t_max=1e9, max_events=n)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert tr.status is SimulationStatus.MAX_EVENTS and tr.n_events == n
    t_fall = math.sqrt(2.0 / G)
    k = np.arange(1, n + 1)
    assert np.max(np.abs(tr.event_times - t_fall * (2 * k - 1))) < 1e-6 * n * t_fall
    assert np.all(np.diff(tr.event_times) > 0)
    assert len(tr.segments) == n + 1 and all(len(s.t) >= 2 for s in tr.segments[:-1])
    samples = sum(len(s.t) for s in tr.segments)
    # the samples themselves take (1 + N) * 8 bytes each; everything else (events, segment
    # objects, the buffers' doubling) is a bounded amount per event
    per_event = (peak - samples * 3 * 8) / n
    assert per_event < 3000, per_event
    assert tr.events[-1].x_minus.flags.writeable is False and tr.segments[5].t.flags.writeable is False


def test_after_a_reset_into_the_same_mode_the_step_size_is_carried_over() -> None:
    # the elastic ball: every impact resets into the same mode, so each flight goes on with the step
    # the integration had reached (about 3 steps per bounce: the flight of 0.9 s at rtol 1e-9), where
    # an automatic first step after every impact grows back over about 7 (7.0 per bounce before);
    # a given first_step starts every segment, as documented
    kw = {"params": {"e": 1.0}, "t_max": 1e12, "max_events": 1000, "max_steps": 10**6}
    carried = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, **kw)
    fixed = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, first_step=1e-3, **kw)
    assert carried.n_events == fixed.n_events == 1000
    assert carried.n_steps <= 3.5 * 1000 < 6 * 1000 <= fixed.n_steps
    # the same impacts, to the integration's accuracy (rtol 1e-9, 1000 flights)
    np.testing.assert_allclose(carried.event_times, fixed.event_times, rtol=1e-8)
    t_fall = math.sqrt(2.0 / G)
    k = np.arange(1, 1001)
    assert np.max(np.abs(carried.event_times - t_fall * (2 * k - 1))) < 1e-6 * t_fall
