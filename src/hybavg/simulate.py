"""Hybrid simulation: flows, events, resets, Zeno detection.

The numerics run in the compiled engine (:mod:`hybavg._engine.kernels`, compiled once for every
model); this module drives it from event to event, applies the resets, checks them, detects Zeno
behaviour and packs the result into frozen dataclasses.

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
* A flow that starts on a guard (its value within rounding of zero, e.g. right after a reset):
  if the flow moves it strictly to one side, continuing to that side is not an event (an
  identity reset on the guard just crossed does not fire again; moving away does not fire),
  except at the very start of a run, where moving into the side a ``rising``/``falling`` guard
  fires to is an event at t0. If the flow is tangent there (d gamma/dt = 0, e.g. a ball reset onto
  the floor at rest), leaving the guard towards its firing side is an event at once (no
  tunnelling; repeated events at one time are then reported as ZENO), the other way is not. A
  guard that stays at zero never fires.
* A tangential touch of a guard (an extremum of gamma within the integration tolerance of zero,
  or a crossing pair whose excursion stays within it) ends the run with status GRAZING.
* Zeno: when the last inter-event times shrink geometrically (ratios < 0.95 that agree to 5 %),
  the accumulation time is estimated as t_k + dt_k r/(1 - r). The run goes on while the events are
  resolvable, and stops with status ZENO once the accumulation time lies within ``t_max`` and the
  time left to it is at most ``zeno_resolution`` (relative); a run whose horizon ends first is an
  ordinary T_MAX run. The work is bounded: about log(zeno_resolution)/log(r) events.
"""

from __future__ import annotations

import collections
import enum
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import FlowError, PhaseRateError, ResetError, SimulationError

if TYPE_CHECKING:  # pragma: no cover
    import pandas

__all__ = ["Event", "HybridTrajectory", "Segment", "Status", "simulate", "resolve_compiled"]

from ._engine.contract import (
    INFO_AUX,
    INFO_AUX_T,
    INFO_GUARD,
    INFO_H,
    INFO_NFEV,
    INFO_NOUT,
    INFO_NREJECT,
    INFO_NSTEPS,
    INFO_T,
    METHODS,
    SEG_BUFFER_FULL,
    SEG_FLOW_NONFINITE,
    SEG_GRAZING,
    SEG_MAX_STEPS,
    SEG_PHASE_RATE,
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


class Status(enum.Enum):
    """Why a simulation stopped."""

    T_MAX = "t_max"                          # reached t_max
    MAX_EVENTS = "max_events"                # max_events resets were applied
    GUARD_REACHED = "guard_reached"          # the guard named by `until` fired
    GUARD_NOT_REACHED = "guard_not_reached"  # `until` was given and t_max came first
    ZENO = "zeno"                            # inter-event times shrink geometrically
    GRAZING = "grazing"                      # a guard was touched tangentially
    STEP_TOO_SMALL = "step_too_small"        # step size below the time resolution
    MAX_STEPS = "max_steps"                  # the step budget is spent

    @property
    def success(self) -> bool:
        """True for the statuses that mean "ran as asked"."""
        return self in (Status.T_MAX, Status.MAX_EVENTS, Status.GUARD_REACHED)


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.flags.writeable = False
    return a


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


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
    """

    t: float
    guard: str
    guard_index: int
    mode_from: str
    mode_to: str
    x_minus: np.ndarray
    x_plus: np.ndarray

    def to_dict(self, state_names: Sequence[str]) -> dict[str, Any]:
        """JSON-safe form with states as name -> value."""
        return {
            "t": float(self.t), "guard": self.guard, "mode_from": self.mode_from, "mode_to": self.mode_to,
            "x_minus": {n: _finite_or_none(v) for n, v in zip(state_names, self.x_minus, strict=True)},
            "x_plus": {n: _finite_or_none(v) for n, v in zip(state_names, self.x_plus, strict=True)},
        }


@dataclass(frozen=True, eq=False)
class Segment:
    """Samples of one flow segment: ``t`` (k,), ``x`` (k, n) in mode ``mode``."""

    mode: str
    mode_index: int
    t: np.ndarray
    x: np.ndarray


@dataclass(frozen=True, eq=False)
class HybridTrajectory:
    """Result of :func:`simulate`.

    Attributes
    ----------
    model : str
        The model's name.
    state_names, mode_names : tuple of str
        The system's states (the columns of ``x``) and modes.
    status : Status
        Why the run stopped (``success`` tells whether that was a requested reason).
    message : str
        The same in words.
    success : bool
        Property: True for T_MAX, MAX_EVENTS and GUARD_REACHED.
    t0 : float
        The start time.
    t_final, x_final, mode_final : float, ndarray (N,), str
        Where the run stopped (for ZENO the last event, for GRAZING the touching point).
    events : tuple of Event
        Every reset applied, in order.
    segments : tuple of Segment
        Samples of each flow, in order; a segment ends at an event.
    zeno_time : float or None
        The estimated accumulation time when status is ZENO.
    grazing_guard : str or None
        The guard touched when status is GRAZING.
    n_steps, n_rejected, n_fev : int
        Solver statistics: accepted steps, rejected steps, flow evaluations.
    params : mapping str -> float
        The parameter values used.
    method : str
        The integrator ('DOP853' or 'RK45').
    rtol, atol : float
        The integration tolerances.
    """

    model: str
    state_names: tuple[str, ...]
    mode_names: tuple[str, ...]
    status: Status
    message: str
    t0: float
    t_final: float
    x_final: np.ndarray
    mode_final: str
    events: tuple[Event, ...]
    segments: tuple[Segment, ...]
    zeno_time: float | None = None
    grazing_guard: str | None = None
    n_steps: int = 0
    n_rejected: int = 0
    n_fev: int = 0
    params: Mapping[str, float] = field(default_factory=dict)
    method: str = "DOP853"
    rtol: float = 0.0
    atol: float = 0.0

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
        """All sample times (segments concatenated; an event time appears at the end of a segment
        and, with the reset state, at the start of the next)."""
        return np.concatenate([s.t for s in self.segments]) if self.segments else np.empty(0)

    @property
    def x(self) -> np.ndarray:
        """All samples, shape (k, n)."""
        if not self.segments:
            return np.empty((0, len(self.state_names)))
        return np.concatenate([s.x for s in self.segments])

    @property
    def event_times(self) -> np.ndarray:
        """Times of the events."""
        return np.array([e.t for e in self.events], dtype=np.float64)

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
            "events": [e.to_dict(names) for e in self.events],
            "zeno_time": _finite_or_none(self.zeno_time) if self.zeno_time is not None else None,
            "grazing_guard": self.grazing_guard,
            "n_steps": int(self.n_steps),
            "n_rejected": int(self.n_rejected),
            "n_fev": int(self.n_fev),
            "params": {k: _finite_or_none(float(v)) for k, v in self.params.items()},
            "solver": {"method": self.method, "rtol": float(self.rtol), "atol": float(self.atol)},
        }
        if samples:
            d["segments"] = [{"mode": s.mode, "t": [float(v) for v in s.t],
                              "x": {n: [float(v) for v in s.x[:, i]] for i, n in enumerate(names)}}
                             for s in self.segments]
        return d

    def to_pandas(self) -> pandas.DataFrame:
        """Samples as a DataFrame with columns ``t``, ``segment``, ``mode`` and one per state."""
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("HybridTrajectory.to_pandas() needs pandas; install it with "
                              "`pip install pandas`") from exc
        rows: dict[str, Any] = {"t": self.t}
        seg = np.concatenate([np.full(len(s.t), i) for i, s in enumerate(self.segments)]) \
            if self.segments else np.empty(0, dtype=int)
        rows["segment"] = seg
        rows["mode"] = [self.segments[i].mode for i in seg]
        x = self.x
        for i, n in enumerate(self.state_names):
            rows[n] = x[:, i]
        return pd.DataFrame(rows)

    def to_csv_rows(self) -> tuple[list[str], list[list[Any]]]:
        """Header and rows for CSV output (t, segment, mode, states), without pandas."""
        header = ["t", "segment", "mode", *self.state_names]
        rows: list[list[Any]] = []
        for i, s in enumerate(self.segments):
            for k in range(len(s.t)):
                rows.append([repr(float(s.t[k])), i, s.mode, *(repr(float(v)) for v in s.x[k])])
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
    p = compiled.params_array(**dict(params or {}))
    pdict = {k: float(v) for k, v in zip(compiled.param_names, p, strict=True)}
    return compiled, name, p, pdict


def _initial_state(x0: Any, names: Sequence[str]) -> np.ndarray:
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
        Initial step size of every flow segment (default: automatic).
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
    if mode is None:
        m = 0
    elif isinstance(mode, int | np.integer):
        if not 0 <= int(mode) < len(mode_names):
            raise SimulationError(f"mode index {mode} out of range (modes: {', '.join(mode_names)})")
        m = int(mode)
    else:
        if mode not in mode_names:
            raise SimulationError(f"no mode {mode!r} (modes: {', '.join(mode_names)})")
        m = mode_names.index(mode)
    until_index = -1
    if until is not None:
        if until not in guard_names:
            raise SimulationError(f"until: no guard {until!r} (guards: {', '.join(guard_names)})")
        until_index = guard_names.index(until)
    nsamp = int(max(1, min(int(samples_per_step), 64)))
    h_first = float(first_step) if first_step else 0.0
    phase_index = compiled.phase_index
    guard_target = compiled.guard_target
    md = compiled.md
    pk = compiled.kernel_params(p)
    from ._engine import kernels
    from ._engine.warmup import ensure_engine

    ensure_engine()
    W, GW, gg, info = kernels.make_workspace(md, 0)
    cap = 4096
    out_t = np.empty(cap)
    out_y = np.empty((cap, n))
    xplus = np.empty(n)
    events: list[Event] = []
    # the last event times, all that zeno_estimate reads: O(1) work per event, not O(n)
    recent_t: collections.deque[float] = collections.deque(maxlen=_ZENO_WINDOW + 2)
    segments: list[Segment] = []
    seg_t: list[np.ndarray] = []
    seg_x: list[np.ndarray] = []
    t = float(t0)
    n_steps = n_rej = n_fev = 0
    status: Status | None = None
    message = ""
    zeno_time: float | None = None
    grazing_guard: str | None = None
    fresh = 2          # first segment of the run (see _engine.kernels.segment)
    h_init = h_first
    W[W_Y, :n] = x
    meth = METHODS[method]

    def close_segment() -> None:
        if seg_t:
            tt = np.concatenate(seg_t)
            xx = np.concatenate(seg_x)
            segments.append(Segment(mode=mode_names[m], mode_index=m, t=_ro(tt), x=_ro(xx)))
        seg_t.clear()
        seg_x.clear()

    while status is None:
        info[INFO_NOUT] = 0.0
        budget = max_steps - n_steps
        code = int(kernels.segment(md, m, t, float(t_max), pk, float(rtol), float(atol), float(max_step),
                                   float(h_init), meth, 0, nsamp, budget, fresh,
                                   W, GW, gg, info, out_t, out_y))
        k = int(info[INFO_NOUT])
        if k:
            seg_t.append(out_t[:k].copy())
            seg_x.append(out_y[:k].copy())
        n_steps += int(info[INFO_NSTEPS])
        n_rej += int(info[INFO_NREJECT])
        n_fev += int(info[INFO_NFEV])
        t = float(info[INFO_T])
        x = W[W_Y, :n].copy()
        if code == SEG_BUFFER_FULL or (code == SEG_MAX_STEPS and n_steps < max_steps):
            fresh = 0
            h_init = float(info[INFO_H])
            continue
        if code == SEG_T_END:
            close_segment()
            if until_index >= 0:
                status = Status.GUARD_NOT_REACHED
                message = (f"guard {until!r} was not reached before t_max = {t_max:g} "
                           f"({len(events)} other events)")
            else:
                status = Status.T_MAX
                message = f"reached t_max = {t_max:g} after {len(events)} events"
            break
        if code == SEG_MAX_STEPS:
            close_segment()
            status = Status.MAX_STEPS
            message = f"step budget max_steps = {max_steps} spent at t = {t:.17g}"
            break
        if code == SEG_STEP_TOO_SMALL:
            close_segment()
            status = Status.STEP_TOO_SMALL
            message = (f"step size fell below the time resolution at t = {t:.17g}, "
                       f"x = {_fmt_state(names, x)} in mode {mode_names[m]!r}")
            break
        if code == SEG_FLOW_NONFINITE:
            close_segment()
            _raise(FlowError, f"the flow of mode {mode_names[m]!r} is not finite at t = {t:.17g}, "
                   f"x = {_fmt_state(names, x)}", t=t, x=x, mode=mode_names[m])
        if code == SEG_PHASE_RATE:
            close_segment()
            rate = float(info[INFO_AUX])
            t_bad = float(info[INFO_AUX_T])
            ph = names[phase_index] if 0 <= phase_index < n else "phase"
            _raise(PhaseRateError,
                   f"phase rate d{ph}/dt = {rate:.6g} is not positive at t = {t_bad:.10g} "
                   f"(step from x = {_fmt_state(names, x)}) in mode {mode_names[m]!r}; "
                   "the averaging form needs a positive phase rate (reduce eps or check the region)",
                   t=t_bad, x=x, rate=rate, mode=mode_names[m])
        g = int(info[INFO_GUARD])
        if code == SEG_GRAZING:
            close_segment()
            status = Status.GRAZING
            grazing_guard = guard_names[g]
            message = (f"guard {guard_names[g]!r} of mode {mode_names[m]!r} is touched tangentially "
                       f"(grazing) at t = {t:.17g}, x = {_fmt_state(names, x)}; not reset")
            break
        # ---- an event
        ok = bool(kernels.apply_reset(md, g, x, pk, xplus))
        if not ok:
            close_segment()
            _raise(ResetError,
                   f"reset of guard {guard_names[g]!r} gives a non-finite state "
                   f"{_fmt_state(names, xplus)} at t = {t:.17g} from x_minus = {_fmt_state(names, x)}",
                   t=t, x_minus=x, x_plus=xplus.copy(), guard=guard_names[g])
        m_to = int(guard_target[g])
        events.append(Event(t=t, guard=guard_names[g], guard_index=g, mode_from=mode_names[m],
                            mode_to=mode_names[m_to], x_minus=_ro(x), x_plus=_ro(xplus)))
        close_segment()
        m = m_to
        x = xplus.copy()
        W[W_Y, :n] = x
        fresh = 1
        h_init = h_first
        if g == until_index:
            status = Status.GUARD_REACHED
            message = f"guard {until!r} fired at t = {t:.17g}"
            break
        if len(events) >= max_events:
            status = Status.MAX_EVENTS
            message = f"stopped after max_events = {max_events} events at t = {t:.17g}"
            break
        recent_t.append(t)
        zt = zeno_estimate(recent_t)
        # Declare Zeno only when the accumulation point lies within the horizon and the run has come
        # within the time resolution of it: before that every event is still resolvable, and a run
        # whose horizon ends first is an ordinary T_MAX run.
        if zt is not None and zt <= t_max and zt - t <= zeno_resolution * (zt - float(t0)):
            status = Status.ZENO
            zeno_time = zt
            message = (f"Zeno: inter-event times shrink geometrically; accumulation time ~ {zt:.12g} "
                       f"(stopped after {len(events)} events at t = {t:.17g})")
            break
        if len(events) >= 2 and events[-1].t - events[-2].t <= _ZENO_SAME_TIME_ULPS * math.ulp(abs(t)):
            status = Status.ZENO
            zeno_time = t
            message = (f"Zeno: events {len(events) - 1} and {len(events)} are within the time "
                       f"resolution at t = {t:.17g}")
            break
    if status is Status.MAX_EVENTS or status is Status.GUARD_REACHED or status is Status.ZENO:
        # the reset state starts the next (not integrated) segment
        segments.append(Segment(mode=mode_names[m], mode_index=m, t=_ro(np.array([t])),
                                x=_ro(x.reshape(1, n))))
    assert status is not None
    return HybridTrajectory(
        model=name, state_names=names, mode_names=mode_names, status=status, message=message,
        t0=float(t0), t_final=t, x_final=_ro(x), mode_final=mode_names[m], events=tuple(events),
        segments=tuple(segments), zeno_time=zeno_time, grazing_guard=grazing_guard, n_steps=n_steps,
        n_rejected=n_rej, n_fev=n_fev, params=pdict, method=method, rtol=float(rtol), atol=float(atol))
