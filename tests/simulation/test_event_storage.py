"""Events and segments stored as arrays: the same numbers, bit for bit, as the record objects the
simulation built before (tests/simulation/reference/events.json), sequences that behave like a
tuple of records, and no Python object per event until one is asked for."""

from __future__ import annotations

import gc
import hashlib
import json
import math
import pickle
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import hybavg
from hybavg.cli.main import main as cli_main
from hybavg.simulate import Event, EventRecords, Segment, SegmentRecords, SimulationStatus

from .reference.make_reference import CASES, describe, digest

REFERENCE = json.loads((Path(__file__).parent / "reference" / "events.json").read_text())
G = 9.81
T_FALL = math.sqrt(2.0 / G)   # the ball from h = 1 at rest reaches the floor at t = sqrt(2 h / g)


def _elastic(n: int, **kw) -> hybavg.HybridTrajectory:
    return hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, params={"e": 1.0}, t_max=1e12, max_events=n,
                           max_steps=100 * n, **kw)


@pytest.mark.parametrize(("key", "model", "x0", "kw"), CASES, ids=[c[0] for c in CASES])
def test_outputs_equal_the_record_objects_of_before_bit_for_bit(key, model, x0, kw) -> None:
    now = describe(hybavg.simulate(model, x0, **kw))
    assert now.keys() == REFERENCE[key].keys()
    differ = [f for f in now if now[f] != REFERENCE[key][f]]
    assert not differ, (key, differ)


def test_cli_json_is_the_text_of_before(capsys: pytest.CaptureFixture[str]) -> None:
    # `hybavg simulate` with its defaults is simulate's defaults: the "ball/zeno" case
    assert cli_main(["simulate", "bouncing-ball", "--x0", "h=1", "--x0", "v=0", "--json"]) == 1  # ZENO
    out = capsys.readouterr().out
    assert out.endswith("}\n")
    assert hashlib.sha256(out[:-1].encode()).hexdigest() == REFERENCE["ball/zeno"]["json"]


@pytest.mark.slow
def test_hundred_thousand_events_are_those_of_the_reference_and_of_the_records() -> None:
    n = 100_000
    tr = _elastic(n)
    assert tr.status is SimulationStatus.MAX_EVENTS and tr.n_events == len(tr.events) == n
    ref = REFERENCE["ball/elastic/1000"]
    # the first 1000 events are those main's code recorded for a run of 1000 events (same steps)
    assert digest(tr.event_times[:1000]) == ref["event_t"]
    assert digest(tr.event_x_minus[:1000]) == ref["event_x_minus"]
    assert digest(tr.event_x_plus[:1000]) == ref["event_x_plus"]
    # every record made from the arrays says what the arrays say, bit for bit
    recs = list(tr.events)
    assert np.array_equal(np.array([e.t for e in recs]), tr.event_times)
    assert np.array_equal(np.array([e.x_minus for e in recs]), tr.event_x_minus)
    assert np.array_equal(np.array([e.x_plus for e in recs]), tr.event_x_plus)
    assert {(e.guard, e.guard_index, e.mode_from, e.mode_to) for e in recs} == {("impact", 0, "main", "main")}
    # and the physics: impact k at t_fall (2k - 1), at speed -sqrt(2 g), reflected
    k = np.arange(1, n + 1)
    assert np.max(np.abs(tr.event_times - T_FALL * (2 * k - 1))) < 1e-6 * n * T_FALL
    np.testing.assert_allclose(tr.event_x_minus[:, 1], -math.sqrt(2 * G), rtol=1e-6)
    assert np.array_equal(tr.event_x_plus[:, 1], -tr.event_x_minus[:, 1])   # e = 1: v+ = -v-
    # segments: n flows ending at an impact, and the reset state alone after the last
    b = tr.segment_bounds
    assert b.shape == (n + 1, 2) and b[0, 0] == 0 and np.array_equal(b[1:, 0], b[:-1, 1]) and b[-1, 1] == len(tr.t)
    assert np.array_equal(tr.t[b[:-1, 1] - 1], tr.event_times) and np.array_equal(tr.t[b[1:, 0]], tr.event_times)
    assert np.array_equal(tr.x[b[:-1, 1] - 1], tr.event_x_minus) and np.array_equal(tr.x[b[1:, 0]], tr.event_x_plus)


# ------------------------------------------------------------------ the sequences
@pytest.fixture(scope="module")
def hop() -> hybavg.HybridTrajectory:
    tr = hybavg.simulate("hopper-physical", {"z": 1.0, "zdot": -2.0}, t_max=2.0, rtol=1e-10, atol=1e-12)
    assert tr.n_events == 9
    return tr


def _records_as_before(tr: hybavg.HybridTrajectory) -> list[Event]:
    """The events as the simulation built them before: one Event per row, its names from the model."""
    system = hybavg.load_model("hopper-physical")
    names = [g.name for g in system.guards]
    out = []
    for i, (t, g) in enumerate(zip(tr.event_times.tolist(), tr.event_guard_indices.tolist(), strict=True)):
        mode_from = system.guard_mode(names[g]).name
        out.append(Event(t=t, guard=names[g], guard_index=g, mode_from=mode_from,
                         mode_to=system.guards[g].target or mode_from, x_minus=tr.event_x_minus[i],
                         x_plus=tr.event_x_plus[i]))
    return out


def test_event_records_behave_like_a_tuple_of_events(hop) -> None:
    ev = hop.events
    want = _records_as_before(hop)
    assert isinstance(ev, EventRecords) and len(ev) == 9
    assert [e.guard for e in want] == ["liftoff", "touchdown"] * 4 + ["liftoff"]
    assert [e.mode_from for e in want][:2] == ["stance", "flight"]
    for i in range(-9, 9):
        assert ev[i] == want[i] and isinstance(ev[i], Event)
        assert ev[np.int64(i)] == want[i]
    assert ev == want and ev == tuple(want) and want == ev and tuple(want) == ev
    assert list(ev) == want and list(reversed(ev)) == want[::-1]
    for s in (slice(2, 5), slice(None, None, -1), slice(-3, None), slice(None, None, 2), slice(5, 2), slice(1, -1, 3),
              slice(-100, 100)):
        part = ev[s]
        assert isinstance(part, EventRecords) and part == want[s] and len(part) == len(want[s])
    assert len(ev[5:2]) == 0 and not ev[5:2] and ev
    assert ev[2:5][-1] == want[4] and ev[::-1][0] == want[8]
    assert np.shares_memory(ev[2:5].x_minus, hop.event_x_minus)             # a slice is a view
    assert want[3] in ev and ev.index(want[3]) == 3 and ev.count(want[3]) == 1
    # one state differing by one ulp is another event
    other = want[:8] + [Event(**{**want[8].__dict__, "x_plus": np.nextafter(want[8].x_plus, np.inf)})]
    assert ev != other and ev != want[:8] and ev != "liftoff" and ev != [1] * 9
    assert ev != ev[:8] and ev == hop.events[:]
    with pytest.raises(IndexError, match="event index 9 out of range"):
        ev[9]
    with pytest.raises(IndexError, match="event index -10 out of range"):
        ev[-10]
    with pytest.raises(IndexError):
        ev[2:4][2]
    with pytest.raises(TypeError, match="integers or slices, not str"):
        ev["1"]  # type: ignore[call-overload]
    with pytest.raises(TypeError):
        ev[1.0]  # type: ignore[call-overload]
    text = repr(ev)
    assert text.startswith("EventRecords(9 events: liftoff at t = ") and "..." in text and "touchdown" in text
    assert repr(ev[:1]).startswith("EventRecords(1 event: liftoff") and repr(ev[:0]) == "EventRecords(0 events)"
    assert ev[0].x_minus.flags.writeable is False and hop.event_times.flags.writeable is False


@given(data=st.data())
def test_any_index_or_slice_is_the_tuples(hop, data: st.DataObject) -> None:
    ev, seg = hop.events, hop.segments
    evs, segs = tuple(_records_as_before(hop)), tuple(seg)
    s = data.draw(st.slices(12))
    assert ev[s] == evs[s] and seg[s] == segs[s] and len(ev[s]) == len(evs[s])
    i = data.draw(st.integers(-12, 12))
    for seq, tup in ((ev, evs), (seg, segs)):
        if -len(tup) <= i < len(tup):
            assert seq[i] == tup[i]
        else:
            with pytest.raises(IndexError):
                seq[i]


def test_segment_records_are_views_of_t_and_x(hop) -> None:
    seg = hop.segments
    assert isinstance(seg, SegmentRecords) and len(seg) == 10
    b = hop.segment_bounds
    want = [Segment(mode=hop.mode_names[m], mode_index=m, t=hop.t[a:c], x=hop.x[a:c])
            for (a, c), m in zip(b.tolist(), hop.segment_modes.tolist(), strict=True)]
    assert [s.mode for s in want] == ["stance", "flight"] * 5
    assert seg == want and list(seg) == want and seg[-1] == want[-1] and seg[-10] == want[0]
    assert seg[3:7] == want[3:7] and seg[::-2] == want[::-2]
    assert all(np.shares_memory(s.x, hop.x) and np.shares_memory(s.t, hop.t) for s in seg)
    assert np.array_equal(np.concatenate([s.t for s in seg]), hop.t)
    assert np.array_equal(np.concatenate([s.x for s in seg]), hop.x)
    assert hop.t is not None and hop.x.flags.writeable is False and np.shares_memory(hop.x, hop.state("z"))
    # samples of a slice: a view for consecutive segments, the pieces joined otherwise
    t, x = seg[2:5].samples()
    assert np.shares_memory(t, hop.t) and np.array_equal(t, np.concatenate([s.t for s in want[2:5]]))
    t, x = seg[::3].samples()
    assert np.array_equal(x, np.concatenate([s.x for s in want[::3]]))
    with pytest.raises(IndexError, match="segment index 10 out of range"):
        seg[10]
    assert repr(seg) == f"SegmentRecords(10 segments, {len(hop.t)} samples)"


def test_a_trajectory_built_from_tuples_of_records_stores_them_as_arrays(hop) -> None:
    copy = hybavg.HybridTrajectory(
        model=hop.model, state_names=hop.state_names, mode_names=hop.mode_names, status=hop.status,
        message=hop.message, t0=hop.t0, t_final=hop.t_final, x_final=hop.x_final, mode_final=hop.mode_final,
        events=tuple(hop.events), segments=list(hop.segments), n_steps=hop.n_steps, n_rejected=hop.n_rejected,
        n_fev=hop.n_fev, params=hop.params, rtol=hop.rtol, atol=hop.atol)
    assert isinstance(copy.events, EventRecords) and isinstance(copy.segments, SegmentRecords)
    assert copy.events == hop.events and copy.segments == hop.segments
    assert np.array_equal(copy.t, hop.t) and np.array_equal(copy.x, hop.x)
    assert not np.shares_memory(copy.x, hop.x)
    assert copy.to_dict(samples=True) == hop.to_dict(samples=True) and copy.to_csv_rows() == hop.to_csv_rows()
    back = pickle.loads(pickle.dumps(hop))
    assert back.events == hop.events and back.segments == hop.segments and np.array_equal(back.x, hop.x)
    empty = hybavg.HybridTrajectory(model="m", state_names=("a", "b"), mode_names=("q",), status=hop.status,
                                    message="", t0=0.0, t_final=0.0, x_final=np.zeros(2), mode_final="q",
                                    events=(), segments=())
    assert empty.n_events == 0 and empty.t.shape == (0,) and empty.x.shape == (0, 2)
    assert empty.event_x_minus.shape == (0, 2) and empty.segment_bounds.shape == (0, 2)


# ------------------------------------------------------------------ no object per event
def _held_by_a_run(n: int) -> tuple[hybavg.HybridTrajectory, int, int]:
    """(trajectory, Python objects tracked by the collector, bytes allocated) that a run of n
    events leaves alive."""
    gc.collect()
    objects = len(gc.get_objects())
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tr = _elastic(n)
        gc.collect()
        held = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    return tr, len(gc.get_objects()) - objects, held


def test_a_run_creates_no_python_object_per_event() -> None:
    _elastic(10)
    small, obj_small, bytes_small = _held_by_a_run(1_000)
    big, obj_big, bytes_big = _held_by_a_run(20_000)
    assert small.n_events == 1_000 and big.n_events == 20_000
    # 19,000 more events and segments, and not one more object (the records of before were two per event)
    assert abs(obj_big - obj_small) < 50, (obj_small, obj_big)
    for arr in (big.events.t, big.events.guard_index, big.events.x_minus, big.events.x_plus, big.segments.start,
                big.segments.end, big.segments.mode_index):
        assert type(arr) is np.ndarray and arr.shape[0] in (20_000, 20_001)
    # what is kept per event beyond the samples: t, guard, x_minus, x_plus (6 x 8 bytes for 2 states)
    # and a segment's start, end, mode (3 x 8): 72 bytes; record objects would take several hundred
    samples = (len(big.t) - len(small.t)) * 3 * 8
    per_event = (bytes_big - bytes_small - samples) / 19_000
    assert 60 < per_event < 100, per_event
    # the count above does see objects: asking for the records makes them
    gc.collect()
    before = len(gc.get_objects())
    recs = list(big.events) + list(big.segments)
    assert len(gc.get_objects()) - before >= len(recs) == 40_001
