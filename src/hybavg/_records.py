"""The events and flow segments of a hybrid simulation, stored as arrays and read as records.

A run with 10^6 resets holds its events as five arrays (times, guard indices, kinds, and the
states before and after each reset, ``(n_events, n_states)``) and its segments as three index
arrays into the sample arrays ``t`` and ``x`` (start, end, mode). :class:`EventRecords` and
:class:`SegmentRecords` are sequences over those arrays: ``len``, indexing (negative indices too),
slicing (a view of the same arrays, not a copy), iteration, equality with a list of records. An
:class:`Event` or :class:`Segment` object is made only when one is asked for, so that a run
creates no Python object per event and its memory per event is a fixed number of bytes.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar, overload

import numpy as np

__all__ = ["Event", "EventRecords", "Segment", "SegmentRecords"]

_T = TypeVar("_T")
# records made per block while iterating (the scalars of a block come from one ``tolist`` each)
_BLOCK = 4096


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _new(cls: type[_T], **fields: Any) -> _T:
    """An instance of the frozen dataclass ``cls`` without its ``__init__`` (whose per-field
    ``object.__setattr__`` costs more than a microsecond). Every field must be given."""
    obj = object.__new__(cls)
    obj.__dict__.update(fields)
    return obj


def _readonly(a: Any, dtype: Any = np.float64) -> np.ndarray:
    out = np.array(a, dtype=dtype, copy=True)
    out.flags.writeable = False
    return out


def _same_array(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b))


@dataclass(frozen=True, eq=False)
class Event:
    """One reset: guard ``guard`` of mode ``mode_from`` fired at ``t``; ``x_plus = R(x_minus)``.

    Attributes
    ----------
    t : float
        The event time (located on the dense output to the integration tolerance).
    guard : str
        The guard that fired.
    guard_index : int
        Its index in the system's global guard order (:attr:`HybridSystem.guards`).
    mode_from, mode_to : str
        The mode before and after the reset.
    x_minus, x_plus : ndarray (N,)
        The state just before the reset (on the guard) and its image under the reset.

    Two events are equal when every field is (the states value by value).
    """

    t: float
    guard: str
    guard_index: int
    mode_from: str
    mode_to: str
    x_minus: np.ndarray
    x_plus: np.ndarray

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Event):
            return NotImplemented
        return (self.t == other.t and self.guard == other.guard and self.guard_index == other.guard_index
                and self.mode_from == other.mode_from and self.mode_to == other.mode_to
                and _same_array(np.asarray(self.x_minus), np.asarray(other.x_minus))
                and _same_array(np.asarray(self.x_plus), np.asarray(other.x_plus)))

    def __hash__(self) -> int:
        return hash((self.t, self.guard, self.mode_from, self.mode_to))

    def to_dict(self, state_names: Sequence[str]) -> dict[str, Any]:
        """JSON-safe form with states as name -> value."""
        return {
            "t": float(self.t), "guard": self.guard, "mode_from": self.mode_from, "mode_to": self.mode_to,
            "x_minus": {n: _finite_or_none(v) for n, v in zip(state_names, self.x_minus, strict=True)},
            "x_plus": {n: _finite_or_none(v) for n, v in zip(state_names, self.x_plus, strict=True)},
        }


@dataclass(frozen=True, eq=False)
class Segment:
    """Samples of one flow segment: ``t`` (k,), ``x`` (k, n) in mode ``mode``.

    Two segments are equal when their modes and samples are.
    """

    mode: str
    mode_index: int
    t: np.ndarray
    x: np.ndarray

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Segment):
            return NotImplemented
        return (self.mode == other.mode and self.mode_index == other.mode_index
                and _same_array(np.asarray(self.t), np.asarray(other.t))
                and _same_array(np.asarray(self.x), np.asarray(other.x)))

    def __hash__(self) -> int:
        return hash((self.mode, self.mode_index, len(self.t)))


def _position(index: Any, n: int, what: str) -> int:
    """``index`` (an integer, negative counting from the end) as a position in 0 .. n - 1."""
    try:
        i = operator.index(index)
    except TypeError:
        raise TypeError(f"{what} indices must be integers or slices, not {type(index).__name__}") from None
    j = i + n if i < 0 else i
    if not 0 <= j < n:
        raise IndexError(f"{what} index {i} out of range ({n} {what}s)")
    return j


def _sequence_eq(mine: Sequence[Any], other: object, cls: type) -> bool | Any:
    """``mine == other`` for a list or tuple of records (element by element), else NotImplemented."""
    if not isinstance(other, list | tuple):
        return NotImplemented
    return len(mine) == len(other) and all(isinstance(b, cls) and a == b for a, b in zip(mine, other, strict=True))


class EventRecords(Sequence[Event]):
    """The events of a run: a read-only sequence of :class:`Event` over arrays.

    ``records[i]`` (``i`` < 0 counts from the end) makes the :class:`Event`; ``records[a:b:c]`` is
    an :class:`EventRecords` over views of the same arrays. The arrays themselves (read-only) are
    :attr:`t`, :attr:`guard_index`, :attr:`x_minus` and :attr:`x_plus`.

    Parameters
    ----------
    t : ndarray (m,)
        Event times.
    guard_index : ndarray of int (m,)
        Index of each event's guard in the system's global guard order.
    kind : ndarray of int (m,)
        Each event's row of ``kinds``.
    x_minus, x_plus : ndarray (m, n)
        The states before and after each reset.
    kinds : sequence of (guard, mode_from, mode_to)
        The names belonging to each kind.
    """

    __slots__ = ("_t", "_g", "_kind", "_xm", "_xp", "_kinds")

    def __init__(self, t: np.ndarray, guard_index: np.ndarray, kind: np.ndarray, x_minus: np.ndarray,
                 x_plus: np.ndarray, kinds: Sequence[tuple[str, str, str]]) -> None:
        self._t = t
        self._g = guard_index
        self._kind = kind
        self._xm = x_minus
        self._xp = x_plus
        self._kinds = tuple(kinds)

    @classmethod
    def from_events(cls, events: Sequence[Event], n_states: int) -> EventRecords:
        """Records of a sequence of :class:`Event` objects (copied into arrays)."""
        events = list(events)
        kinds: dict[tuple[str, str, str], int] = {}
        code = [kinds.setdefault((e.guard, e.mode_from, e.mode_to), len(kinds)) for e in events]
        return cls(_readonly([e.t for e in events]), _readonly([e.guard_index for e in events], np.int64),
                   _readonly(code, np.int64), _readonly([e.x_minus for e in events]).reshape(-1, n_states),
                   _readonly([e.x_plus for e in events]).reshape(-1, n_states), list(kinds))

    # -- the arrays
    @property
    def t(self) -> np.ndarray:
        """Event times, shape (m,) (read-only)."""
        return self._t

    @property
    def guard_index(self) -> np.ndarray:
        """Index of each event's guard in the system's global guard order, shape (m,) (read-only)."""
        return self._g

    @property
    def x_minus(self) -> np.ndarray:
        """The state before each reset, shape (m, n) (read-only)."""
        return self._xm

    @property
    def x_plus(self) -> np.ndarray:
        """The state after each reset, shape (m, n) (read-only)."""
        return self._xp

    # -- the sequence
    def __len__(self) -> int:
        return int(self._t.shape[0])

    @overload
    def __getitem__(self, index: int) -> Event: ...

    @overload
    def __getitem__(self, index: slice) -> EventRecords: ...

    def __getitem__(self, index: int | slice) -> Event | EventRecords:
        if isinstance(index, slice):
            return EventRecords(self._t[index], self._g[index], self._kind[index], self._xm[index],
                                self._xp[index], self._kinds)
        i = _position(index, len(self), "event")
        return self._make(float(self._t[i]), int(self._g[i]), int(self._kind[i]), i)

    def _make(self, t: float, g: int, kind: int, i: int) -> Event:
        guard, mode_from, mode_to = self._kinds[kind]
        return _new(Event, t=t, guard=guard, guard_index=g, mode_from=mode_from, mode_to=mode_to,
                    x_minus=self._xm[i], x_plus=self._xp[i])

    def __iter__(self) -> Iterator[Event]:
        for a in range(0, len(self), _BLOCK):
            b = min(a + _BLOCK, len(self))
            for i, t, g, k in zip(range(a, b), self._t[a:b].tolist(), self._g[a:b].tolist(),
                                  self._kind[a:b].tolist(), strict=True):
                yield self._make(t, g, k, i)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, EventRecords):
            return (len(self) == len(other) and _same_array(self._t, other._t) and _same_array(self._g, other._g)
                    and _same_array(self._xm, other._xm) and _same_array(self._xp, other._xp)
                    and [self._kinds[k] for k in self._kind.tolist()] == [other._kinds[k] for k in
                                                                           other._kind.tolist()])
        return _sequence_eq(self, other, Event)  # type: ignore[no-any-return]

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        m = len(self)
        shown = list(range(m)) if m <= 6 else [0, 1, 2, -1, m - 2, m - 1]
        parts = ["..." if i < 0 else f"{self._kinds[int(self._kind[i])][0]} at t = {float(self._t[i]):.10g}"
                 for i in shown]
        return f"EventRecords({m} event{'' if m == 1 else 's'}{': ' if m else ''}{', '.join(parts)})"

    # -- output
    def to_dicts(self, state_names: Sequence[str]) -> list[dict[str, Any]]:
        """``[e.to_dict(state_names) for e in self]``, from the arrays."""
        names = list(state_names)
        out = []
        for t, k, xm, xp in zip(self._t.tolist(), self._kind.tolist(), self._xm.tolist(), self._xp.tolist(),
                                strict=True):
            guard, mode_from, mode_to = self._kinds[k]
            out.append({"t": t, "guard": guard, "mode_from": mode_from, "mode_to": mode_to,
                        "x_minus": {n: _finite_or_none(v) for n, v in zip(names, xm, strict=True)},
                        "x_plus": {n: _finite_or_none(v) for n, v in zip(names, xp, strict=True)}})
        return out


class SegmentRecords(Sequence[Segment]):
    """The flow segments of a run: a read-only sequence of :class:`Segment` over index arrays.

    Segment ``j`` is the samples ``t[start[j]:end[j]]``, ``x[start[j]:end[j]]`` of the run (views,
    not copies) in mode ``mode_names[mode[j]]``. ``records[a:b:c]`` is a :class:`SegmentRecords`
    over the same sample arrays.

    Parameters
    ----------
    t : ndarray (k,)
        Sample times of the run.
    x : ndarray (k, n)
        The samples.
    start, end : ndarray of int (s,)
        Each segment's first sample and one past its last.
    mode : ndarray of int (s,)
        Each segment's mode index.
    mode_names : sequence of str
        The system's modes.
    """

    __slots__ = ("_t", "_x", "_start", "_end", "_mode", "_mode_names")

    def __init__(self, t: np.ndarray, x: np.ndarray, start: np.ndarray, end: np.ndarray, mode: np.ndarray,
                 mode_names: Sequence[str]) -> None:
        self._t = t
        self._x = x
        self._start = start
        self._end = end
        self._mode = mode
        self._mode_names = tuple(mode_names)

    @classmethod
    def from_segments(cls, segments: Sequence[Segment], n_states: int) -> SegmentRecords:
        """Records of a sequence of :class:`Segment` objects (their samples copied into one array)."""
        segments = list(segments)
        lengths = np.array([len(s.t) for s in segments], dtype=np.int64)
        end = np.cumsum(lengths)
        names: dict[int, str] = {}
        for s in segments:
            names.setdefault(int(s.mode_index), s.mode)
        mode_names = [names.get(i, "") for i in range(max(names, default=-1) + 1)]
        t = _readonly(np.concatenate([s.t for s in segments]) if segments else np.empty(0))
        x = _readonly(np.concatenate([s.x for s in segments]) if segments else np.empty((0, n_states)))
        return cls(t, x, _readonly(end - lengths, np.int64), _readonly(end, np.int64),
                   _readonly([s.mode_index for s in segments], np.int64), mode_names)

    @property
    def start(self) -> np.ndarray:
        """Each segment's first sample (an index into the run's ``t`` and ``x``), shape (s,)."""
        return self._start

    @property
    def end(self) -> np.ndarray:
        """One past each segment's last sample, shape (s,)."""
        return self._end

    @property
    def mode_index(self) -> np.ndarray:
        """Each segment's mode index, shape (s,)."""
        return self._mode

    @property
    def mode_names(self) -> tuple[str, ...]:
        """The names that ``mode_index`` indexes."""
        return self._mode_names

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, x) of these segments one after the other: a view of the run's arrays when the segments
        follow each other in them (the whole run, or a slice with step 1), else a new array."""
        s = len(self)
        if s == 0:
            return self._t[:0], self._x[:0]
        if bool(np.all(self._start[1:] == self._end[:-1])):
            a, b = int(self._start[0]), int(self._end[-1])
            return self._t[a:b], self._x[a:b]
        idx = np.concatenate([np.arange(a, b) for a, b in zip(self._start.tolist(), self._end.tolist(), strict=True)])
        return _readonly(self._t[idx]), _readonly(self._x[idx])

    def __len__(self) -> int:
        return int(self._start.shape[0])

    @overload
    def __getitem__(self, index: int) -> Segment: ...

    @overload
    def __getitem__(self, index: slice) -> SegmentRecords: ...

    def __getitem__(self, index: int | slice) -> Segment | SegmentRecords:
        if isinstance(index, slice):
            return SegmentRecords(self._t, self._x, self._start[index], self._end[index], self._mode[index],
                                  self._mode_names)
        j = _position(index, len(self), "segment")
        return self._make(int(self._start[j]), int(self._end[j]), int(self._mode[j]))

    def _make(self, a: int, b: int, m: int) -> Segment:
        return _new(Segment, mode=self._mode_names[m], mode_index=m, t=self._t[a:b], x=self._x[a:b])

    def __iter__(self) -> Iterator[Segment]:
        for a in range(0, len(self), _BLOCK):
            b = min(a + _BLOCK, len(self))
            for s, e, m in zip(self._start[a:b].tolist(), self._end[a:b].tolist(), self._mode[a:b].tolist(),
                               strict=True):
                yield self._make(s, e, m)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, SegmentRecords):
            return len(self) == len(other) and all(a == b for a, b in zip(self, other, strict=True))
        return _sequence_eq(self, other, Segment)  # type: ignore[no-any-return]

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        s = len(self)
        k = int(np.sum(self._end - self._start)) if s else 0
        return f"SegmentRecords({s} segment{'' if s == 1 else 's'}, {k} samples)"
