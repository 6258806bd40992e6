"""Hybrid simulation: flows, events, resets, Zeno detection.

The numerics run in the compiled engine (:mod:`hybavg._engine.kernels`, compiled once for every
model); this module drives it from event to event, applies the resets, checks them, detects Zeno
behaviour and packs the result into a frozen :class:`HybridTrajectory`, whose events and segments
stay in the arrays the engine filled (:mod:`hybavg._records`: a record object per event is made only
when asked for; docs/simulation-results.md).

Event rules (what the engine guarantees)
----------------------------------------
* A guard fires only on a crossing in its direction (``rising``: gamma goes from < 0 to >= 0,
  ``falling`` the reverse, ``either`` both) and only if its ``where`` region holds at the crossing.
* Every step's dense-output interpolant is sampled (``samples_per_step`` points), so two crossings
  inside one step are both seen; the step after is capped so that a predicted zero of a guard
  (quadratic model of gamma along the solution) lies inside it rather than beyond.
* The root is located on the interpolant to about one ulp of t (Illinois method) and accepted only
  if gamma there is at most 1e-2 times its values at the bracket ends (or at rounding level), a test
  that does not depend on the scale of gamma: a pole (tan at pi/2) or a jump is not an event.
* The earliest crossing of all guards of the mode wins; at exactly equal times the guard listed
  first (lowest global index, i.e. the order of the model's guard list) wins.
* ``x_minus`` is the state on the far side of the crossing (gamma has just changed sign or is 0).
* After a reset the integration goes on with the step size it had reached at the event (unless
  ``first_step`` is given), capped as at any step by the guards' predicted zeros; only the run's
  first segment starts from the automatic step-size estimate.
* A flow that starts on a guard (its value within rounding of zero, e.g. right after a reset):
  if the flow moves it strictly to one side, continuing to that side is not an event (an
  identity reset on the guard just crossed does not fire again; moving away does not fire),
  except at the very start of a run, where moving into the side a ``rising``/``falling`` guard
  fires to is an event at t0. If the flow is tangent there (d gamma/dt = 0, e.g. a ball reset onto
  the floor at rest), leaving the guard towards its firing side is an event at once (no
  tunnelling; repeated events at one time are then reported as ZENO), the other way is not. A
  guard that stays at zero never fires.
* A tangential touch of a guard (an extremum of gamma within the integration tolerance of zero,
  or a crossing pair whose excursion stays within it) ends the run with status GRAZING. A sign
  change whose far side goes beyond that tolerance (measured along D gamma, in units of the
  integration tolerance) is a crossing, whatever gamma's time derivative at the root: a guard
  with a multiple root (``h**3``) is crossed transversally where the flow crosses h = 0, although
  d gamma/dt vanishes there.
* Sliding (chattering): when the state sits on a guard that the flow moves into its firing side,
  and in the mode that guard leads to the flow points back into it and fires a guard there at
  once (x' = -1 above and x' = +1 below a surface, identity resets), the two modes would switch
  without time advancing. The run stops with status SLIDING (``sliding_guard`` names the guard of
  the current mode), before that guard's reset, whichever side it started on.
* ``until``: the run stops at the first firing of the guard after t0. A run started on the guard,
  moving into its firing side, fires it at t0 (the rule above); that event is applied and recorded
  and the run goes on to the guard's next firing, so that ``simulate(..., until=g)`` from a point
  of g ends where the return map on g (``return_map(model, section=g)``) does.
* Zeno: when the last inter-event times shrink geometrically (ratios < 0.95 that agree to 5 %),
  the accumulation time is estimated as t_k + dt_k r/(1 - r). The run goes on while the events are
  resolvable, and stops with status ZENO once the accumulation time lies within ``t_max`` and the
  time left to it is at most ``zeno_resolution`` (relative); a run whose horizon ends first is an
  ordinary T_MAX run. The work is bounded: about log(zeno_resolution)/log(r) events.
* Two events within 16 ulps of t: if the orbit did not move between them (beyond ten times the
  integration tolerance), it is a cascade of events at one time (a ball at rest on the floor):
  ZENO. If it moved, float64 time is too coarse there to separate the events (a bounce period
  below 16 ulps of t, at |t| ~ 1e15 for a 1 s bounce): TIME_RESOLUTION. No event is dropped.
"""

from __future__ import annotations

import collections
import enum
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from ._records import Event, EventRecords, Segment, SegmentRecords
from .errors import FlowError, PhaseRateError, ResetError, SimulationError

if TYPE_CHECKING:  # pragma: no cover
    import pandas

__all__ = ["Event", "EventRecords", "HybridTrajectory", "Segment", "SegmentRecords", "SimulationStatus", "simulate",
           "resolve_compiled"]

from ._engine.contract import (
    INFO_AUX,
    INFO_AUX_T,
    INFO_GUARD,
    MD_HEADER,
    METHODS,
    RUN_F_H,
    RUN_F_RATIO,
    RUN_F_SAME,
    RUN_F_SIZE,
    RUN_F_T,
    RUN_I_CHUNK,
    RUN_I_FRESH,
    RUN_I_MAXEV,
    RUN_I_MODE,
    RUN_I_NEV,
    RUN_I_NFEV,
    RUN_I_NOUT,
    RUN_I_NREJ,
    RUN_I_NSEG,
    RUN_I_NSTEPS,
    RUN_I_SIZE,
    RUN_I_UNTIL,
    RUN_RESET_NONFINITE,
    RUN_ROOM,
    SEG_EVENT,
    SEG_FLOW_NONFINITE,
    SEG_GRAZING,
    SEG_MAX_STEPS,
    SEG_PHASE_RATE,
    SEG_SLIDING,
    SEG_STEP_TOO_SMALL,
    SEG_T_END,
    W_Y,
)

# Zeno detection: two events this many ulps of t apart count as simultaneous (a few of the engine's
# smallest steps, 10 ulps: relative to t, so that shifting or scaling time changes nothing)
_ZENO_SAME_TIME_ULPS = 16.0
# this many consecutive inter-event ratios must agree
_ZENO_WINDOW = 6
_ZENO_MAX_RATIO = 0.95
_ZENO_SPREAD = 0.05


class SimulationStatus(enum.Enum):
    """Why a simulation stopped."""

    T_MAX = "t_max"                          # reached t_max
    MAX_EVENTS = "max_events"                # max_events resets were applied
    GUARD_REACHED = "guard_reached"          # the guard named by `until` fired
    GUARD_NOT_REACHED = "guard_not_reached"  # `until` was given and t_max came first
    ZENO = "zeno"                            # inter-event times shrink geometrically
    GRAZING = "grazing"                      # a guard was touched tangentially
    SLIDING = "sliding"                      # a sliding (chattering) surface: both sides' flows point into a guard
    TIME_RESOLUTION = "time_resolution"      # float64 time cannot separate two events here
    STEP_TOO_SMALL = "step_too_small"        # step size below the time resolution
    MAX_STEPS = "max_steps"                  # the step budget is spent

    @property
    def success(self) -> bool:
        """True for the statuses that mean "ran as asked"."""
        return self in (SimulationStatus.T_MAX, SimulationStatus.MAX_EVENTS, SimulationStatus.GUARD_REACHED)


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.flags.writeable = False
    return a


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


@dataclass(frozen=True, eq=False)
class HybridTrajectory:
    """Result of :func:`simulate`.

    Attributes
    ----------
    model : str
        The model's name.
    state_names, mode_names : tuple of str
        The system's states (the columns of ``x``) and modes.
    status : SimulationStatus
        Why the run stopped (``success`` tells whether that was a requested reason).
    message : str
        The same in words.
    success : bool
        Property: True for T_MAX, MAX_EVENTS and GUARD_REACHED.
    t0 : float
        The start time.
    t_final, x_final, mode_final : float, ndarray (N,), str
        Where the run stopped (for ZENO the last event, for GRAZING the touching point).
    events : EventRecords (a sequence of Event)
        Every reset applied, in order: ``events[i]`` makes the :class:`Event` record (``i`` < 0
        counts from the end), a slice is a sequence over the same arrays, ``len``, iteration and
        ``==`` with a list of records work as for a tuple. Stored as arrays (see the ``event_*``
        properties); a record object is made only when asked for. A tuple or list of Event given
        here is stored the same way.
    segments : SegmentRecords (a sequence of Segment)
        Samples of each flow, in order; a segment ends at an event. Each :class:`Segment` is a view
        of ``t`` and ``x`` (see ``segment_bounds``); a tuple or list of Segment given here is
        stored the same way.
    zeno_time : float or None
        The estimated accumulation time when status is ZENO.
    grazing_guard : str or None
        The guard touched when status is GRAZING.
    sliding_guard : str or None
        The guard of the sliding surface when status is SLIDING.
    n_steps, n_rejected, n_fev : int
        Solver statistics: accepted steps, rejected steps, flow evaluations.
    params : mapping str -> float
        The parameter values used.
    method : str
        The integrator ('DOP853' or 'RK45').
    rtol, atol : float
        The integration tolerances.

    Every array a trajectory hands out (``t``, ``x``, ``event_*``, a segment's samples, an event's
    states) is a read-only view of its stored arrays, not a copy; ``np.array(traj.x)`` gives one to
    modify.
    """

    model: str
    state_names: tuple[str, ...]
    mode_names: tuple[str, ...]
    status: SimulationStatus
    message: str
    t0: float
    t_final: float
    x_final: np.ndarray
    mode_final: str
    events: Sequence[Event]
    segments: Sequence[Segment]
    zeno_time: float | None = None
    grazing_guard: str | None = None
    sliding_guard: str | None = None
    n_steps: int = 0
    n_rejected: int = 0
    n_fev: int = 0
    params: Mapping[str, float] = field(default_factory=dict)
    method: str = "DOP853"
    rtol: float = 0.0
    atol: float = 0.0

    def __post_init__(self) -> None:
        n = len(self.state_names)
        if not isinstance(self.events, EventRecords):
            object.__setattr__(self, "events", EventRecords.from_events(self.events, n))
        if not isinstance(self.segments, SegmentRecords):
            object.__setattr__(self, "segments", SegmentRecords.from_segments(self.segments, n))

    @property
    def _ev(self) -> EventRecords:
        return cast(EventRecords, self.events)

    @property
    def _seg(self) -> SegmentRecords:
        return cast(SegmentRecords, self.segments)

    @property
    def success(self) -> bool:
        """True when the run stopped for a requested reason (t_max, max_events, `until`)."""
        return self.status.success

    @property
    def n_events(self) -> int:
        """Number of resets applied."""
        return len(self.events)

    @property
    def t(self) -> np.ndarray:
        """All sample times (segments one after the other; an event time appears at the end of a
        segment and, with the reset state, at the start of the next)."""
        return self._seg.samples()[0]

    @property
    def x(self) -> np.ndarray:
        """All samples, shape (k, n)."""
        return self._seg.samples()[1]

    @property
    def event_times(self) -> np.ndarray:
        """Times of the events, shape (m,)."""
        return self._ev.t

    @property
    def event_guard_indices(self) -> np.ndarray:
        """Index of each event's guard in the system's global guard order, shape (m,)."""
        return self._ev.guard_index

    @property
    def event_x_minus(self) -> np.ndarray:
        """The state just before each reset, shape (m, n)."""
        return self._ev.x_minus

    @property
    def event_x_plus(self) -> np.ndarray:
        """The state just after each reset, shape (m, n)."""
        return self._ev.x_plus

    @property
    def segment_bounds(self) -> np.ndarray:
        """Segment j is ``t[b[j, 0]:b[j, 1]]``, ``x[b[j, 0]:b[j, 1]]``: shape (s, 2), int."""
        return np.stack([self._seg.start, self._seg.end], axis=1)

    @property
    def segment_modes(self) -> np.ndarray:
        """Each segment's mode index (into ``mode_names``), shape (s,)."""
        return self._seg.mode_index

    def state(self, name: str) -> np.ndarray:
        """Samples of one state over all segments."""
        return self.x[:, self.state_names.index(name)]

    def to_dict(self, samples: bool = False) -> dict[str, Any]:
        """JSON-safe dictionary (``samples=True`` adds every segment's samples)."""
        names = self.state_names
        d: dict[str, Any] = {
            "model": self.model,
            "status": self.status.value,
            "success": self.success,
            "message": self.message,
            "t0": float(self.t0),
            "t_final": float(self.t_final),
            "x_final": {n: _finite_or_none(v) for n, v in zip(names, self.x_final, strict=True)},
            "mode_final": self.mode_final,
            "n_events": self.n_events,
            "events": self._ev.to_dicts(names),
            "zeno_time": _finite_or_none(self.zeno_time) if self.zeno_time is not None else None,
            "grazing_guard": self.grazing_guard,
            "sliding_guard": self.sliding_guard,
            "n_steps": int(self.n_steps),
            "n_rejected": int(self.n_rejected),
            "n_fev": int(self.n_fev),
            "params": {k: _finite_or_none(float(v)) for k, v in self.params.items()},
            "solver": {"method": self.method, "rtol": float(self.rtol), "atol": float(self.atol)},
        }
        if samples:
            d["segments"] = [{"mode": s.mode, "t": s.t.tolist(),
                              "x": {n: s.x[:, i].tolist() for i, n in enumerate(names)}}
                             for s in self.segments]
        return d

    def _sample_segments(self) -> np.ndarray:
        """The segment of every sample of ``t`` (its position in ``segments``), shape (k,)."""
        seg = self._seg
        return np.repeat(np.arange(len(seg)), seg.end - seg.start)

    def to_pandas(self) -> pandas.DataFrame:
        """Samples as a DataFrame with columns ``t``, ``segment``, ``mode`` and one per state."""
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("HybridTrajectory.to_pandas() needs pandas; install it with "
                              "`pip install pandas`") from exc
        rows: dict[str, Any] = {"t": self.t}
        seg = self._sample_segments()
        rows["segment"] = seg
        names = self._seg.mode_names
        modes = [names[m] for m in self._seg.mode_index.tolist()]
        rows["mode"] = [modes[i] for i in seg.tolist()]
        x = self.x
        for i, n in enumerate(self.state_names):
            rows[n] = x[:, i]
        return pd.DataFrame(rows)

    def to_csv_rows(self) -> tuple[list[str], list[list[Any]]]:
        """Header and rows for CSV output (t, segment, mode, states), without pandas."""
        header = ["t", "segment", "mode", *self.state_names]
        rows: list[list[Any]] = []
        for i, s in enumerate(self.segments):
            for tk, xk in zip(s.t.tolist(), s.x.tolist(), strict=True):
                rows.append([repr(tk), i, s.mode, *(repr(v) for v in xk)])
        return header, rows


# ---------------------------------------------------------------------------------------------
def resolve_compiled(model: Any, params: Mapping[str, float] | None = None) -> tuple[Any, str, np.ndarray,
                                                                                     dict[str, float]]:
    """(compiled model, model name, parameter array, parameter dict) for a model argument.

    ``model`` is a HybridSystem, a built-in name or path (loaded with :func:`hybavg.load_model`), or
    an already compiled model (:class:`hybavg._codegen.CompiledModel`).
    """
    if isinstance(model, str) or hasattr(model, "__fspath__"):
        from .model.files import load_model

        model = load_model(model)
    if not hasattr(model, "md"):  # a HybridSystem (an already compiled model has its descriptor)
        from ._codegen import compile_model

        name = str(getattr(model, "name", "model"))
        compiled = compile_model(model)
    else:
        compiled = model
        name = str(getattr(model, "name", "model"))
    if not params:
        p, _, pdict = compiled.defaults
        return compiled, name, p, dict(pdict)
    p = compiled.params_array(**dict(params))
    pdict = {k: float(v) for k, v in zip(compiled.param_names, p, strict=True)}
    return compiled, name, p, pdict


def _initial_state(x0: Any, names: Sequence[str]) -> np.ndarray:
    if type(x0) is dict and len(x0) == len(names) and all(k in x0 for k in names):  # the common case, quickly
        try:
            x = np.array([float(x0[k]) for k in names], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise SimulationError(f"x0: {exc}") from None
        if all(map(math.isfinite, x.tolist())):
            return x
    if isinstance(x0, Mapping):
        unknown = [k for k in x0 if k not in names]
        if unknown:
            raise SimulationError(f"x0: unknown state {unknown[0]!r} (states: {', '.join(names)})")
        missing = [n for n in names if n not in x0]
        if missing:
            raise SimulationError(f"x0: no value for state {missing[0]!r} (states: {', '.join(names)})")
        vals = [x0[n] for n in names]
    else:
        vals = list(np.asarray(x0, dtype=np.float64).ravel())
        if len(vals) != len(names):
            raise SimulationError(f"x0 has {len(vals)} values; the model has {len(names)} states "
                                  f"({', '.join(names)})")
    try:
        x = np.array([float(v) for v in vals], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SimulationError(f"x0: {exc}") from None
    bad = [n for n, v in zip(names, x, strict=True) if not math.isfinite(v)]
    if bad:
        raise SimulationError(f"x0: state {bad[0]!r} is not finite ({x[list(names).index(bad[0])]})")
    return x


def _fmt_state(names: Sequence[str], x: np.ndarray) -> str:
    return "(" + ", ".join(f"{n} = {v:.17g}" for n, v in zip(names, x, strict=False)) + ")"


def _raise(cls: type[SimulationError], msg: str, **attrs: Any) -> None:
    err = cls(msg)
    for k, v in attrs.items():
        setattr(err, k, v)
    raise err


def zeno_estimate(event_times: Sequence[float]) -> float | None:
    """Accumulation time if the last inter-event times shrink geometrically, else None.

    With inter-event times d_k = t_{k+1} - t_k and ratios r_k = d_{k+1} / d_k over the last
    ``_ZENO_WINDOW`` ratios: all in (0, _ZENO_MAX_RATIO), spread (max - min) at most
    ``_ZENO_SPREAD`` times their mean; then the geometric tail sum_{j>=1} d_last r^j = d_last r/(1 - r)
    with r the last ratio gives t_acc = t_last + d_last r/(1 - r). Reads only the last
    ``_ZENO_WINDOW + 2`` times (O(1) per call; plain floats, no array overhead).
    """
    n = len(event_times)
    if n < _ZENO_WINDOW + 2:
        return None
    # the last ratio first (three O(1) reads): most runs are not Zeno, and one ratio outside
    # (0, _ZENO_MAX_RATIO) or a gap <= 0 rules the window out
    d1 = float(event_times[-1]) - float(event_times[-2])
    d0 = float(event_times[-2]) - float(event_times[-3])
    if not (d1 > 0.0 and d0 > 0.0 and d1 / d0 < _ZENO_MAX_RATIO):
        return None
    if isinstance(event_times, collections.deque):
        tt = [float(v) for v in itertools.islice(event_times, n - (_ZENO_WINDOW + 2), n)]
    else:
        tt = [float(v) for v in event_times[n - (_ZENO_WINDOW + 2):]]
    d = [b - a for a, b in zip(tt[:-1], tt[1:], strict=True)]
    if min(d) <= 0.0:
        return None
    r = [b / a for a, b in zip(d[:-1], d[1:], strict=True)]
    if max(r) >= _ZENO_MAX_RATIO or min(r) <= 0.0:
        return None
    rm = sum(r) / len(r)
    if max(r) - min(r) > _ZENO_SPREAD * rm:
        return None
    rl = r[-1]
    return tt[-1] + d[-1] * rl / (1.0 - rl)


def simulate(model: Any, x0: Any, mode: str | int | None = None, *, t_max: float = 10.0,
             max_events: int = 1000, rtol: float = 1e-9, atol: float = 1e-12, max_step: float = math.inf,
             method: str = "DOP853", t0: float = 0.0, params: Mapping[str, float] | None = None,
             until: str | None = None, samples_per_step: int = 4, max_steps: int = 1_000_000,
             first_step: float | None = None, zeno_resolution: float = 1e-6) -> HybridTrajectory:
    """Simulate a hybrid system from ``x0`` until ``t_max``, ``max_events`` resets, or a stop.

    Parameters
    ----------
    model : HybridSystem, str or compiled model
        The system, a built-in model name / model file path, or ``hybavg._codegen.compile_model(system)``.
    x0 : mapping state -> value, or array_like
        Initial state.
    mode : str or int, optional
        Initial mode (default: the first mode).
    t_max : float
        Final time.
    max_events : int
        Stop after this many resets (status MAX_EVENTS).
    rtol, atol, max_step : float
        Step-size control of the Runge-Kutta method (as in scipy's solve_ivp).
    method : {'DOP853', 'RK45'}
        DOP853 (order 8, dense output of order 7) or Dormand-Prince 5(4).
    t0 : float
        Initial time.
    params : mapping, optional
        Parameter overrides.
    until : str, optional
        Name of a guard; stop when it fires (GUARD_REACHED) or report GUARD_NOT_REACHED at t_max.
    samples_per_step : int
        Points of the interpolant scanned for guard sign changes (and stored) per step.
    max_steps : int
        Total step budget (status MAX_STEPS when spent).
    first_step : float, optional
        Initial step size of every flow segment. Default: automatic (Hairer, Norsett & Wanner, Solving
        ODEs I, Sec. II.4) at the start of the run; after a reset, the step size the integration had
        reached at the event (the error control's proposal there, capped by the guards).
    zeno_resolution : float
        Relative time resolution of a Zeno accumulation: when event times shrink geometrically
        towards a time within ``t_max``, the run stops with status ZENO once the time left to the
        accumulation is at most ``zeno_resolution * (t_acc - t0)`` (relative to the run's span, so
        that shifting or scaling time changes nothing).

    Returns
    -------
    HybridTrajectory

    Raises
    ------
    FlowError
        The flow is NaN/inf at the state reached (``err.t``, ``err.x``).
    ResetError
        A reset gives NaN/inf (``err.t``, ``err.x_minus``, ``err.guard``); nothing is integrated from it.
    PhaseRateError
        Averageable model whose phase rate is not positive on the trajectory (``err.t``, ``err.x``,
        ``err.rate``).
    SimulationError
        Bad arguments (unknown state, mode or guard, non-finite x0, ...).

    Notes
    -----
    See the module docstring for the event rules.
    """
    compiled, name, p, pdict = resolve_compiled(model, params)
    names = tuple(compiled.state_names)
    mode_names = tuple(compiled.mode_names)
    guard_names = tuple(compiled.guard_names)
    n = len(names)
    x = _initial_state(x0, names)
    _check_arguments(method, t0, t_max, rtol, atol, max_step, max_events)
    m = _mode_index(mode, mode_names)
    until_index = -1
    if until is not None:
        if until not in guard_names:
            raise SimulationError(f"until: no guard {until!r} (guards: {', '.join(guard_names)})")
        until_index = guard_names.index(until)
    nsamp = int(max(1, min(int(samples_per_step), 64)))
    h_first = float(first_step) if first_step else 0.0
    guard_target = compiled.guard_target
    md = compiled.md
    defaults = compiled.defaults
    pk = defaults[1] if p is defaults[0] else compiled.kernel_params(p)
    kernels = _engine_kernels()
    kernels.bind(md)
    W, GW, gg, info = kernels.make_workspace(md, 0)
    rec = _Record(n)
    t0f = float(t0)
    ictl = np.zeros(RUN_I_SIZE, dtype=np.int64)
    fctl = np.zeros(RUN_F_SIZE)
    ictl[RUN_I_MODE] = m
    ictl[RUN_I_FRESH] = 2          # first segment of the run (see _engine.kernels.segment)
    ictl[RUN_I_UNTIL] = until_index
    ictl[RUN_I_MAXEV] = max_events
    ictl[RUN_I_CHUNK] = _CHUNK
    fctl[RUN_F_T] = t0f
    fctl[RUN_F_H] = h_first
    fctl[RUN_F_RATIO] = _ZENO_MAX_RATIO
    fctl[RUN_F_SAME] = _ZENO_SAME_TIME_ULPS
    W[W_Y, :n] = x
    meth = METHODS[method]
    ctx = _Context(names, mode_names, guard_names, until, float(t_max), max_steps, compiled.phase_index)
    # The compiled event loop runs from event to event and hands back only what may end the run
    # (a stop of the flow, the `until` guard, max_events, a Zeno candidate, events at one time);
    # every status is decided here.
    while True:
        code = int(kernels.run_events(md, float(t_max), pk, float(rtol), float(atol), float(max_step), h_first,
                                      meth, nsamp, max_steps, W, GW, gg, info, rec.t, rec.x, rec.seg_end,
                                      rec.seg_mode, rec.ev_t, rec.ev_g, rec.xm, rec.xp, ictl, fctl))
        if code == RUN_ROOM:
            rec.make_room(ictl)
            continue
        t = float(fctl[RUN_F_T])
        m = int(ictl[RUN_I_MODE])
        ne = int(ictl[RUN_I_NEV])
        if code == RUN_RESET_NONFINITE:
            g = int(rec.ev_g[ne])
            xm, xp = rec.xm[ne].copy(), rec.xp[ne].copy()
            _raise(ResetError,
                   f"reset of guard {guard_names[g]!r} gives a non-finite state "
                   f"{_fmt_state(names, xp)} at t = {t:.17g} from x_minus = {_fmt_state(names, xm)}",
                   t=t, x_minus=xm, x_plus=xp, guard=guard_names[g])
        if code == SEG_EVENT:
            stop = _after_event(ctx, rec, ne, until_index, max_events, zeno_resolution, t0f, t, float(rtol),
                                float(atol))
            if stop is None:
                continue
        else:
            stop = _stop_status(ctx, code, t, W[W_Y, :n].copy(), m, info, ne)
        break
    x = W[W_Y, :n].copy()
    rec.k = int(ictl[RUN_I_NOUT])
    rec.ns = int(ictl[RUN_I_NSEG])
    rec.ne = int(ictl[RUN_I_NEV])
    if stop.after_event:
        # the reset state starts the next (not integrated) segment
        rec.single(t, x, m)
    segments, events = rec.build(md, mode_names, guard_names, guard_target)
    # every field given, events and segments already records: the dataclass' __init__ (a
    # per-field object.__setattr__ and __post_init__'s conversions) is not needed
    traj = object.__new__(HybridTrajectory)
    traj.__dict__.update(
        model=name, state_names=names, mode_names=mode_names, status=stop.status, message=stop.message,
        t0=t0f, t_final=t, x_final=_ro(x), mode_final=mode_names[m], events=events,
        segments=segments, zeno_time=stop.zeno_time, grazing_guard=stop.grazing_guard,
        sliding_guard=stop.sliding_guard, n_steps=int(ictl[RUN_I_NSTEPS]), n_rejected=int(ictl[RUN_I_NREJ]),
        n_fev=int(ictl[RUN_I_NFEV]), params=pdict, method=method, rtol=float(rtol), atol=float(atol))
    return traj


# ---------------------------------------------------------------------------------------------
# the pieces of simulate's driver loop
_kernels: list[Any] = []


def _engine_kernels() -> Any:
    """The compiled engine's kernels module, imported (and the engine compiled or loaded: numba and
    the engine are imported only when a simulation runs) on the first call of the process."""
    if not _kernels:
        from ._engine import kernels
        from ._engine.warmup import ensure_engine

        ensure_engine()
        _kernels.append(kernels)
    return _kernels[0]


_CHUNK = 4096   # samples per engine call (beyond it the engine returns SEG_BUFFER_FULL and resumes)


class _Record:
    """The samples, segments and events of one run, in a few growing arrays that the compiled event
    loop (`_engine.kernels.run_events`) fills (amortised O(1) per sample and per event).

    Each `segment` call gets a window of exactly ``_CHUNK`` free rows, the sample buffer it always
    had, so that the engine's steps (which resume after a full buffer) do not depend on how much
    the run has stored before.
    """

    def __init__(self, n: int) -> None:
        self.t = np.empty(2 * _CHUNK)
        self.x = np.empty((2 * _CHUNK, n))
        self.seg_end = np.zeros(64, dtype=np.int64)    # end (exclusive) of each closed segment
        self.seg_mode = np.zeros(64, dtype=np.int64)
        self.ev_t = np.zeros(64)
        self.ev_g = np.zeros(64, dtype=np.int64)
        self.xm = np.zeros((64, n))
        self.xp = np.zeros((64, n))
        self.k = self.ns = self.ne = 0

    def make_room(self, ictl: np.ndarray) -> None:
        """Double every buffer that the event loop found full."""
        k, ne, ns = int(ictl[RUN_I_NOUT]), int(ictl[RUN_I_NEV]), int(ictl[RUN_I_NSEG])
        if k + _CHUNK > self.t.shape[0]:
            size = max(2 * self.t.shape[0], k + _CHUNK)
            self.t = _grown(self.t, size)
            self.x = _grown(self.x, size)
        if ne >= self.ev_t.shape[0]:
            self.ev_t = _grown(self.ev_t, 2 * ne)
            self.ev_g = _grown(self.ev_g, 2 * ne)
            self.xm = _grown(self.xm, 2 * ne)
            self.xp = _grown(self.xp, 2 * ne)
        if ns >= self.seg_end.shape[0]:
            self.seg_end = _grown(self.seg_end, 2 * ns)
            self.seg_mode = _grown(self.seg_mode, 2 * ns)

    def single(self, t: float, x: np.ndarray, m: int) -> None:
        """Append a segment of one sample (the state after the last reset)."""
        if self.k + 1 > self.t.shape[0] or self.ns >= self.seg_end.shape[0]:
            ictl = np.zeros(RUN_I_SIZE, dtype=np.int64)
            ictl[RUN_I_NOUT], ictl[RUN_I_NEV], ictl[RUN_I_NSEG] = self.k, self.ne, self.ns
            self.make_room(ictl)
        self.t[self.k] = t
        self.x[self.k] = x
        self.k += 1
        self.seg_end[self.ns] = self.k
        self.seg_mode[self.ns] = m
        self.ns += 1

    def build(self, md: np.ndarray, mode_names: Sequence[str], guard_names: Sequence[str],
              guard_target: Sequence[int]) -> tuple[SegmentRecords, EventRecords]:
        """The segments and events: sequences over the buffers themselves, cut to their used part
        in place and made read-only (no copy of the samples, no object per event or segment). The
        record is spent afterwards."""
        tt = _trimmed(self.t, self.k)
        xx = _trimmed(self.x, self.k)
        end = _trimmed(self.seg_end, self.ns)
        start = np.zeros(self.ns, dtype=np.int64)
        start[1:] = end[:-1]
        start.flags.writeable = False
        segments = SegmentRecords(tt, xx, start, end, _trimmed(self.seg_mode, self.ns), mode_names)
        ne = self.ne
        guard_mode = md[MD_HEADER:MD_HEADER + len(guard_names)].tolist()
        # an event's kind is its guard: the guard names its mode and (by its reset) the next one
        kinds = [(guard_names[g], mode_names[int(guard_mode[g])], mode_names[int(guard_target[g])])
                 for g in range(len(guard_names))]
        g = _trimmed(self.ev_g, ne)
        events = EventRecords(_trimmed(self.ev_t, ne), g, g, _trimmed(self.xm, ne), _trimmed(self.xp, ne), kinds)
        return segments, events


# The buffers grow and shrink in place (``ndarray.resize``: realloc, which for large blocks remaps
# pages rather than copying them): a run's samples are never copied as a whole, and its peak memory
# is the samples themselves, not twice that. ``refcheck=False`` is safe here because no view of a
# buffer outlives the call that made it (the engine's arguments, the driver's temporary slices).
def _trimmed(a: np.ndarray, used: int) -> np.ndarray:
    """``a``'s first ``used`` rows, read-only: cut in place when the unused rows take more than
    _TRIM_BYTES, else a view (cheaper)."""
    if (a.shape[0] - used) * a.strides[0] > _TRIM_BYTES:  # the buffers are C-contiguous: a row's bytes
        a.resize((used, *a.shape[1:]), refcheck=False)
    else:
        a = a[:used]
    a.flags.writeable = False
    return a


#: unused buffer rows kept as a view's slack (at most a page per buffer: a run's memory stays its
#: samples, events and segments, and a short run's event and segment buffers are not reallocated)
_TRIM_BYTES = 4096


def _grown(a: np.ndarray, size: int) -> np.ndarray:
    """``a`` grown to ``size`` rows in place (its rows kept, the new rows zero)."""
    a.resize((size, *a.shape[1:]), refcheck=False)
    return a


@dataclass(frozen=True)
class _Context:
    """What the status messages of one run need."""

    names: tuple[str, ...]
    mode_names: tuple[str, ...]
    guard_names: tuple[str, ...]
    until: str | None
    t_max: float
    max_steps: int
    phase_index: int


@dataclass(frozen=True)
class _Stop:
    """Why and where a run stopped."""

    status: SimulationStatus
    message: str
    zeno_time: float | None = None
    grazing_guard: str | None = None
    sliding_guard: str | None = None
    after_event: bool = False


def _check_arguments(method: str, t0: float, t_max: float, rtol: float, atol: float, max_step: float,
                     max_events: int) -> None:
    if method not in METHODS:
        raise SimulationError(f"method {method!r} is not one of {', '.join(METHODS)}")
    for label, val in (("t_max", t_max), ("rtol", rtol), ("atol", atol), ("t0", t0)):
        if not math.isfinite(float(val)):
            raise SimulationError(f"{label} = {val} is not finite")
    if not (rtol > 0 and atol > 0):
        raise SimulationError(f"rtol = {rtol} and atol = {atol} must both be > 0")
    if not (max_step > 0):
        raise SimulationError(f"max_step = {max_step} must be > 0")
    if t_max < t0:
        raise SimulationError(f"t_max = {t_max} is before t0 = {t0}")
    if max_events < 0:
        raise SimulationError(f"max_events = {max_events} must be >= 0")


def _mode_index(mode: str | int | None, mode_names: Sequence[str]) -> int:
    if mode is None:
        return 0
    if isinstance(mode, int | np.integer):
        if not 0 <= int(mode) < len(mode_names):
            raise SimulationError(f"mode index {mode} out of range (modes: {', '.join(mode_names)})")
        return int(mode)
    if mode not in mode_names:
        raise SimulationError(f"no mode {mode!r} (modes: {', '.join(mode_names)})")
    return list(mode_names).index(mode)


def _stop_status(ctx: _Context, code: int, t: float, x: np.ndarray, m: int, info: np.ndarray,
                 n_events: int) -> _Stop:
    """The status of a run whose engine call ended without an event (or raise its error)."""
    names, mode_names, guard_names = ctx.names, ctx.mode_names, ctx.guard_names
    if code == SEG_T_END:
        if ctx.until is not None:
            return _Stop(SimulationStatus.GUARD_NOT_REACHED, f"guard {ctx.until!r} was not reached before t_max = "
                         f"{ctx.t_max:g} ({n_events} other events)")
        return _Stop(SimulationStatus.T_MAX, f"reached t_max = {ctx.t_max:g} after {n_events} events")
    if code == SEG_MAX_STEPS:
        return _Stop(SimulationStatus.MAX_STEPS, f"step budget max_steps = {ctx.max_steps} spent at t = {t:.17g}")
    if code == SEG_STEP_TOO_SMALL:
        return _Stop(SimulationStatus.STEP_TOO_SMALL, f"step size fell below the time resolution at t = {t:.17g}, "
                     f"x = {_fmt_state(names, x)} in mode {mode_names[m]!r}")
    if code == SEG_FLOW_NONFINITE:
        _raise(FlowError, f"the flow of mode {mode_names[m]!r} is not finite at t = {t:.17g}, "
               f"x = {_fmt_state(names, x)}", t=t, x=x, mode=mode_names[m])
    if code == SEG_PHASE_RATE:
        rate = float(info[INFO_AUX])
        t_bad = float(info[INFO_AUX_T])
        n = len(names)
        ph = names[ctx.phase_index] if 0 <= ctx.phase_index < n else "phase"
        _raise(PhaseRateError,
               f"phase rate d{ph}/dt = {rate:.6g} is not positive at t = {t_bad:.10g} "
               f"(step from x = {_fmt_state(names, x)}) in mode {mode_names[m]!r}; "
               "the averaging form needs a positive phase rate (reduce eps or check the region)",
               t=t_bad, x=x, rate=rate, mode=mode_names[m])
    g = int(info[INFO_GUARD])
    if code == SEG_SLIDING:
        to = mode_names[int(info[INFO_AUX])]
        return _Stop(SimulationStatus.SLIDING,
                     f"sliding surface at guard {guard_names[g]!r} of mode {mode_names[m]!r}: at t = {t:.17g}, "
                     f"x = {_fmt_state(names, x)} the flow moves into the guard's firing side, and in mode "
                     f"{to!r}, where it leads, the flow points back and fires at once (both sides' flows "
                     "point into the surface; the run would switch modes without time advancing); not reset",
                     sliding_guard=guard_names[g])
    if code == SEG_GRAZING:
        return _Stop(SimulationStatus.GRAZING, f"guard {guard_names[g]!r} of mode {mode_names[m]!r} is touched "
                     f"tangentially (grazing) at t = {t:.17g}, x = {_fmt_state(names, x)}; not reset",
                     grazing_guard=guard_names[g])
    raise AssertionError(f"unknown engine status {code}")  # pragma: no cover


def _after_event(ctx: _Context, rec: _Record, ne: int, until_index: int, max_events: int,
                 zeno_resolution: float, t0: float, t: float, rtol: float, atol: float) -> _Stop | None:
    """The status after event ``ne`` (counted from 1), or None to go on: `until`, max_events, Zeno,
    time resolution."""
    g = int(rec.ev_g[ne - 1])
    if g == until_index and not (ne == 1 and t == t0):
        # (an event of the `until` guard at t0 itself, a run started on the guard moving into its
        # firing side, is applied and recorded; the run goes on to the guard's next firing, as the
        # return map on that guard does)
        return _Stop(SimulationStatus.GUARD_REACHED, f"guard {ctx.until!r} fired at t = {t:.17g}", after_event=True)
    if ne >= max_events:
        return _Stop(SimulationStatus.MAX_EVENTS, f"stopped after max_events = {max_events} events at t = {t:.17g}",
                     after_event=True)
    zt = zeno_estimate(rec.ev_t[max(0, ne - (_ZENO_WINDOW + 2)):ne].tolist())
    # Declare Zeno only when the accumulation point lies within the horizon and the run has come
    # within the time resolution of it: before that every event is still resolvable, and a run
    # whose horizon ends first is an ordinary T_MAX run.
    if zt is not None and zt <= ctx.t_max and zt - t <= zeno_resolution * (zt - t0):
        return _Stop(SimulationStatus.ZENO, f"Zeno: inter-event times shrink geometrically; accumulation time ~ "
                     f"{zt:.12g} (stopped after {ne} events at t = {t:.17g})", zeno_time=zt, after_event=True)
    dt = float(rec.ev_t[ne - 1] - rec.ev_t[ne - 2]) if ne >= 2 else math.inf
    if dt <= _ZENO_SAME_TIME_ULPS * math.ulp(abs(t)):
        # two events at one time (to the resolution of t): a cascade of events at one point is Zeno;
        # when the orbit moved between them (beyond the integration tolerance), it is the floating-
        # point time that cannot separate them, which is said, not hidden
        moved = _moved(rec.xp[ne - 2], rec.xm[ne - 1], rtol, atol)
        if moved:
            return _Stop(SimulationStatus.TIME_RESOLUTION,
                         f"events {ne - 1} and {ne} at t = {t:.17g} are {dt:.3g} apart, within "
                         f"{_ZENO_SAME_TIME_ULPS:g} ulps of t (ulp = {math.ulp(abs(t)):.3g}), but the orbit moved "
                         "between them: float64 time cannot separate events here (start nearer t = 0, "
                         "or use a longer unit of time)", after_event=True)
        return _Stop(SimulationStatus.ZENO, f"Zeno: events {ne - 1} and {ne} are within the time resolution at "
                     f"t = {t:.17g}", zeno_time=t, after_event=True)
    return None


def _moved(a: np.ndarray, b: np.ndarray, rtol: float, atol: float) -> bool:
    """Does b differ from a by more than 10 times the integration tolerance in some component?"""
    tol = 10.0 * (atol + rtol * np.maximum(np.abs(a), np.abs(b)))
    return bool(np.any(np.abs(b - a) > tol))
