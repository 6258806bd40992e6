r"""True (flow-and-reset) return maps of hybrid systems: evaluation, exact Jacobians, fixed points.

This is the Poincare map of eq. (10) (equiv) of De, Burden & Koditschek, "A Hybrid Dynamical Extension of
Averaging", the quantity whose linearisation Thm. 1 approximates by D P_bar = D R_bar (I + eps x1* D f_bar).

Sections
--------
*Reset image* (default for a model with averaging data): the section is {x1 = 0}, the image of the
reset (Def. 1(v)(a), pi_1 R = 0), in the slow coordinates x2. ``P(x2) = pi_2 R(Phi(tau, (0, x2)))``
flows from (0, x2) *until the guard* fires (not for a fixed time: docs/paper-notes.md#4, the phase rate is
1 + eps F1, not 1), resets, and, with several guards or modes, goes on through the guards in the order
they fire until the section guard (by default the last guard declared) has fired and reset.

*Guard* (``section=NAME``, any model): the section is the guard surface gamma = 0 itself; the map
goes from the guard (apply its reset, flow through the other events) to the next firing of the same
guard, before its reset. Its coordinates are all states but one, ``x_j``, which is solved from
gamma(x) = 0 (Def. 1(iv) guarantees D1 gamma != 0, so for a model with averaging data ``x_j`` is the
phase; otherwise the state with the largest |d gamma/dx_j| at the reference point, or the one state
``coords`` leaves out).

Jacobian
--------
``P.jacobian`` integrates the variational equation dX/dt = DF X with the flow and applies at every
event the saltation (event-time) correction derived from eq. (3) (gradTTI),
D(R o Phi) = DR (I - F Dgamma / (Dgamma . F)) Phi_x with F and Dgamma at the event state before the
reset; at t = 0 restricted to the slow directions this is eq. (4) (npDRgeneral). On the reset-image
section the start chart is the embedding x2 -> (0, x2) and the result is read off pi_2; on a guard
section the start chart has the tangent columns e_c - e_j (d gamma/dx_c)/(d gamma/dx_j) and the end
is the projected Jacobian (I - F Dgamma/(Dgamma . F)) X, which is tangent to the guard, read off the
coordinate rows. The result is exact up to the integration tolerance (see
:mod:`hybavg._engine.rmap`).

Examples
--------
>>> import hybavg
>>> P = hybavg.return_map("hopper")
>>> fp = P.fixed_point()
>>> round(float(fp.point[0]), 12)       # a* = k / beta
0.04
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from ._engine import contract as _c
from .errors import (
    DomainError,
    FixedPointError,
    ParameterError,
    ReturnMapError,
    SectionError,
    SectionNotReachedError,
)

if TYPE_CHECKING:
    from ._codegen import CompiledModel
    from ._described import ModelDescription, ModelText
    from .model import HybridSystem

__all__ = ["BatchResult", "FixedPoint", "FixedPointBatch", "ReturnMap", "ReturnMapResult", "ReturnMapStatus",
           "return_map"]


class ReturnMapStatus(enum.IntEnum):
    """Outcome of one return-map evaluation or fixed-point search (the ``RM_*`` codes of
    :mod:`hybavg._engine.contract`)."""

    OK = _c.RM_OK
    GUARD_NOT_REACHED = _c.RM_GUARD_NOT_REACHED
    MAX_STEPS = _c.RM_MAX_STEPS
    FLOW_NONFINITE = _c.RM_FLOW_NONFINITE
    RESET_NONFINITE = _c.RM_RESET_NONFINITE
    STEP_UNDERFLOW = _c.RM_STEP_UNDERFLOW
    MAX_EVENTS = _c.RM_MAX_EVENTS
    SECTION_START = _c.RM_SECTION_START
    OFF_SECTION = _c.RM_OFF_SECTION
    PHASE_RATE = _c.RM_PHASE_RATE
    TANGENTIAL = _c.RM_TANGENTIAL
    VAR_OVERFLOW = _c.RM_VAR_OVERFLOW
    SLIDING = _c.RM_SLIDING
    NEWTON_MAXITER = _c.RM_NEWTON_MAXITER
    NEWTON_STAGNATED = _c.RM_NEWTON_STAGNATED
    NEWTON_SINGULAR = _c.RM_NEWTON_SINGULAR
    NEWTON_DIVERGED = _c.RM_NEWTON_DIVERGED

    @property
    def message(self) -> str:
        """A sentence saying what happened."""
        return _MESSAGES[self]

    @property
    def reason(self) -> str:
        """Short category: 'ok', 'guard not reached', 'left the domain', 'off the section',
        'grazing', 'sliding', 'diverged' or 'singular'."""
        return _REASONS[self]


_MESSAGES = {
    ReturnMapStatus.OK: "success",
    ReturnMapStatus.GUARD_NOT_REACHED: "the section guard was not reached within max_time",
    ReturnMapStatus.MAX_STEPS: "the section guard was not reached within max_steps integration steps",
    ReturnMapStatus.FLOW_NONFINITE: "the vector field became non-finite (the orbit left the model's domain)",
    ReturnMapStatus.RESET_NONFINITE: "a reset gave a non-finite state (the orbit left the reset's domain)",
    ReturnMapStatus.STEP_UNDERFLOW: "the step size underflowed (singular or non-smooth vector field)",
    ReturnMapStatus.MAX_EVENTS: "more than max_events resets before the section guard fired",
    ReturnMapStatus.SECTION_START: "the point cannot be placed on the section (gamma = 0 not solvable there, or "
                          "outside the guard's 'where' region)",
    ReturnMapStatus.OFF_SECTION: "the cycle does not end on the section x1 = 0 (pi_1 R is not 0, Def. 1(v)(a))",
    ReturnMapStatus.PHASE_RATE: ("the phase rate became <= 0 (the averaging form needs it positive; "
                                 "docs/paper-notes.md#6)"),
    ReturnMapStatus.TANGENTIAL: "the orbit met a guard tangentially (Dgamma . F = 0: the saltation is undefined)",
    ReturnMapStatus.VAR_OVERFLOW: "the variational equation overflowed before the section guard was reached "
                         "(an unstable orbit that does not return?)",
    ReturnMapStatus.SLIDING: "the orbit reached a sliding (chattering) surface: both sides' flows point into a guard, "
                    "so the modes would switch without time advancing",
    ReturnMapStatus.NEWTON_MAXITER: "Newton's method did not converge within maxiter iterations",
    ReturnMapStatus.NEWTON_STAGNATED: "Newton's method stalled: no damped step reduced the residual (integration "
                             "noise above tol?)",
    ReturnMapStatus.NEWTON_SINGULAR: "DP - I is singular (a unit multiplier): Newton's step is undefined",
    ReturnMapStatus.NEWTON_DIVERGED: "Newton's method diverged",
}

_REASONS = {
    ReturnMapStatus.OK: "ok",
    ReturnMapStatus.GUARD_NOT_REACHED: "guard not reached",
    ReturnMapStatus.MAX_STEPS: "guard not reached",
    ReturnMapStatus.MAX_EVENTS: "guard not reached",
    ReturnMapStatus.VAR_OVERFLOW: "guard not reached",
    ReturnMapStatus.FLOW_NONFINITE: "left the domain",
    ReturnMapStatus.RESET_NONFINITE: "left the domain",
    ReturnMapStatus.STEP_UNDERFLOW: "left the domain",
    ReturnMapStatus.PHASE_RATE: "left the domain",
    ReturnMapStatus.SECTION_START: "off the section",
    ReturnMapStatus.OFF_SECTION: "off the section",
    ReturnMapStatus.TANGENTIAL: "grazing",
    ReturnMapStatus.SLIDING: "sliding",
    ReturnMapStatus.NEWTON_MAXITER: "diverged",
    ReturnMapStatus.NEWTON_STAGNATED: "diverged",
    ReturnMapStatus.NEWTON_DIVERGED: "diverged",
    ReturnMapStatus.NEWTON_SINGULAR: "singular",
}


def _map_error(status: ReturnMapStatus, where: str) -> ReturnMapError:
    """The exception for a failed evaluation."""
    msg = f"{where}: {status.message}"
    if status.reason == "guard not reached":
        return SectionNotReachedError(msg)
    if status.reason == "left the domain":
        return DomainError(msg)
    if status.reason == "off the section":
        return SectionError(msg)
    return ReturnMapError(msg)


# ---------------------------------------------------------------------------------- results
_T = TypeVar("_T")
_F64 = np.dtype(np.float64)


def _make(cls: type[_T], common: Mapping[str, Any], **fields: Any) -> _T:
    """An instance of the frozen dataclass ``cls`` built without its ``__init__``, whose per-field
    ``object.__setattr__`` costs a microsecond or two: a tenth of a small model's whole compiled
    cycle. ``common`` holds the fields shared by every result of one map. Every field must be
    given (tests rebuild results with ``dataclasses.replace``, which calls ``__init__``)."""
    obj = object.__new__(cls)
    obj.__dict__.update(common, **fields)
    return obj


def _fmt(v: np.ndarray) -> str:
    return np.array2string(np.asarray(v), precision=12, separator=", ")


@dataclass(frozen=True, eq=False)
class ReturnMapResult:
    """One evaluation of a return map (see :meth:`ReturnMap.evaluate`).

    Attributes
    ----------
    point : ndarray (nc,)
        The point on the section (section coordinates; the paper's x2).
    value : ndarray (nc,)
        P(point) (NaN when the evaluation failed).
    jacobian : ndarray (nc, nc) or None
        DP(point), when requested.
    flow_time : float
        Time of flight of the cycle (up to the failure, if any).
    x_end : ndarray (N,)
        The full state where the cycle ended (after the section reset for a reset-image section,
        before it for a guard section; where it stopped on failure).
    status : ReturnMapStatus
    steps, events : int
        Accepted integration steps and resets of the cycle.
    """

    point: np.ndarray
    value: np.ndarray
    jacobian: np.ndarray | None
    flow_time: float
    x_end: np.ndarray
    status: ReturnMapStatus
    steps: int
    events: int

    @property
    def x2(self) -> np.ndarray:
        """The same as :attr:`point` (the paper's name of the section coordinates)."""
        return self.point

    @property
    def x2_next(self) -> np.ndarray:
        """The same as :attr:`value`."""
        return self.value

    @property
    def success(self) -> bool:
        """True when the cycle reached the section."""
        return self.status == ReturnMapStatus.OK

    @property
    def message(self) -> str:
        """What happened, in words."""
        return self.status.message

    def _repr_html_(self) -> str:
        from ._html import return_map_result_html
        return return_map_result_html(self)


@dataclass(frozen=True, eq=False)
class FixedPoint:
    """A fixed point of a return map, with its linearisation.

    Attributes
    ----------
    point : ndarray (nc,)
        The fixed point in section coordinates (the paper's x2); ``as_dict()`` names them.
    jacobian : ndarray (nc, nc)
        DP(point) (variational equations with the saltation correction).
    eigenvalues : ndarray (nc,) complex
        The multipliers, eigenvalues of ``jacobian``.
    flow_time : float
        Period of the orbit (time of one cycle).
    residual : float
        |P(point) - point|_inf at the returned point.
    iterations : int
        Newton iterations.
    coords : tuple of str
        Names of the section coordinates.
    section : str
        The section guard; ``on`` is 'reset' or 'guard' (see :func:`return_map`).
    state : ndarray (N,)
        The full state where the cycle from the fixed point ends: on the section, after the
        section guard's reset for ``on='reset'`` (so ``state`` = (0, point) up to the tolerance), at the
        guard before its reset for ``on='guard'``.
    params : dict
        Parameter values used.
    model : str
        The model's name.
    on : {'reset', 'guard'}
        Where the section lies (see :func:`return_map`).
    steps, events : int
        Integration steps and resets of the final cycle.
    status : ReturnMapStatus
        The return map's status at the fixed point (OK when it was found).
    """

    point: np.ndarray
    jacobian: np.ndarray
    eigenvalues: np.ndarray
    flow_time: float
    residual: float
    iterations: int
    coords: tuple[str, ...]
    section: str
    on: str
    state: np.ndarray
    params: dict[str, float]
    model: str
    steps: int = 0
    events: int = 0
    status: ReturnMapStatus = ReturnMapStatus.OK

    @property
    def x2(self) -> np.ndarray:
        """The same as :attr:`point` (the paper's name of the section coordinates)."""
        return self.point

    @property
    def success(self) -> bool:
        """Always True: a failed search raises :class:`~hybavg.errors.FixedPointError`."""
        return self.status == ReturnMapStatus.OK

    @property
    def message(self) -> str:
        """What happened, in words."""
        return f"converged in {self.iterations} Newton iteration(s), residual {self.residual:.3g}"

    @property
    def spectral_radius(self) -> float:
        """Largest modulus of the multipliers."""
        return float(np.max(np.abs(self.eigenvalues))) if self.eigenvalues.size else 0.0

    @property
    def stable(self) -> bool:
        """True when every multiplier lies strictly inside the unit circle."""
        return self.spectral_radius < 1.0

    def as_dict(self) -> dict[str, float]:
        """The fixed point as coordinate name -> value."""
        return {c: float(v) for c, v in zip(self.coords, self.point, strict=True)}

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe summary (arrays become lists, complex numbers [re, im]).

        Strict JSON: a number that is not finite (a Jacobian entry that overflowed, say, and the
        multipliers and spectral radius computed from it) is ``null``, and ``"non_finite"`` then maps
        the path of each null to why (``"nan"``, ``"inf"``, ``"-inf"``); ``"status"`` is the search's
        :class:`ReturnMapStatus` name.
        """
        from ._json import json_safe

        return json_safe({
            "model": self.model,
            "status": self.status.name,
            "params": dict(self.params),
            "section": self.section,
            "on": self.on,
            "coords": list(self.coords),
            "fixed_point": self.as_dict(),
            "state": [float(v) for v in self.state],
            "jacobian": [[float(v) for v in row] for row in self.jacobian],
            "eigenvalues": [[float(z.real), float(z.imag)] for z in self.eigenvalues],
            "spectral_radius": self.spectral_radius,
            "stable": self.stable,
            "flow_time": float(self.flow_time),
            "iterations": int(self.iterations),
            "residual": float(self.residual),
        })

    def _repr_markdown_(self) -> str:
        from .formatting import fixed_point_markdown

        return fixed_point_markdown(self)

    def _repr_html_(self) -> str:
        from ._html import fixed_point_html
        return fixed_point_html(self)

    def __repr__(self) -> str:
        return (f"FixedPoint({self.as_dict()!r}, eigenvalues={_fmt(self.eigenvalues)}, "
                f"flow_time={self.flow_time!r}, residual={self.residual:.3g}, iterations={self.iterations})")


@dataclass(frozen=True, eq=False)
class BatchResult:
    """Many evaluations of one return map (see :meth:`ReturnMap.batch`).

    Attributes
    ----------
    points : ndarray (M, nc)
    params : ndarray (M, NP)
        Parameter vectors (declaration order, ``param_names``).
    values : ndarray (M, nc)
        P at each point (NaN where the evaluation failed).
    jacobians : ndarray (M, nc, nc) or None
    flow_time : ndarray (M,)
    x_end : ndarray (M, N)
    status : ndarray (M,) of int
        :class:`ReturnMapStatus` codes.
    param_names : tuple of str
    """

    points: np.ndarray
    params: np.ndarray
    values: np.ndarray
    jacobians: np.ndarray | None
    flow_time: np.ndarray
    x_end: np.ndarray
    status: np.ndarray
    param_names: tuple[str, ...]

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of the successful evaluations."""
        return self.status == ReturnMapStatus.OK

    @property
    def success(self) -> bool:
        """True when every evaluation succeeded."""
        return bool(np.all(self.ok))

    def __len__(self) -> int:
        return int(self.points.shape[0])


@dataclass(frozen=True, eq=False)
class FixedPointBatch:
    """Fixed points from many guesses and/or parameter sets (see :meth:`ReturnMap.fixed_point_batch`).

    Attributes
    ----------
    guesses, params : ndarray (M, nc), (M, NP)
    points : ndarray (M, nc)
        Fixed points (NaN where the search failed).
    jacobians : ndarray (M, nc, nc)
    eigenvalues : ndarray (M, nc) complex
    flow_time, residual : ndarray (M,)
    iterations : ndarray (M,) of int
    status : ndarray (M,) of int
        :class:`ReturnMapStatus` codes: OK, a NEWTON_* code, or the map's code where it failed.
    param_names : tuple of str
    """

    guesses: np.ndarray
    params: np.ndarray
    points: np.ndarray
    jacobians: np.ndarray
    eigenvalues: np.ndarray
    flow_time: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    param_names: tuple[str, ...]

    @property
    def x2(self) -> np.ndarray:
        """The same as :attr:`points`."""
        return self.points

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of the converged searches."""
        return self.status == ReturnMapStatus.OK

    @property
    def spectral_radius(self) -> np.ndarray:
        """Largest multiplier modulus per entry (NaN where the search failed)."""
        return np.abs(self.eigenvalues).max(axis=1) if self.eigenvalues.shape[1] else np.zeros(len(self))

    def __len__(self) -> int:
        return int(self.points.shape[0])


# ---------------------------------------------------------------------------------- the map
_I_SIZE = _c.RM_I_COORDS  # icfg header length
_OP_MAP, _OP_NEWTON = _c.RM_OP_MAP, _c.RM_OP_NEWTON


def run_batch(md: np.ndarray, op: int, U: np.ndarray, PPk: np.ndarray, icfg: np.ndarray, fcfg: np.ndarray,
              ref: np.ndarray, want_jac: bool, tol: float, maxiter: int, out_U: np.ndarray, out_J: np.ndarray,
              out_X: np.ndarray, out_info: np.ndarray, out_status: np.ndarray, *, workers: int | None = None,
              progress: Any = None) -> None:
    """Run the tasks of a batch (``rm_batch``) in ranges (:func:`batch_ranges`) on ``workers``
    threads (default: the number of CPUs): the calling thread and workers - 1 others, each taking
    the next range in turn; the compiled kernel releases the GIL. Between its ranges the calling
    thread reacts to Ctrl-C (ranges not yet started are dropped) and calls ``progress(n_done)`` for
    every range finished by then. Every task is computed by the same code whatever the split, so
    results are identical bit for bit for any number of workers.

    The calling thread works too rather than waiting for a pool of ``workers`` threads: on 2 cores
    the same kernel ran about 10% slower in two pool threads, with the calling thread blocked on
    them, than in one pool thread and the calling thread (benchmarks/RESULTS.md)."""
    import os

    rm = _rmap()
    # writable C arrays, as the single-task path passes them: a read-only U (a broadcast view)
    # would make Numba compile a second specialisation of the engine's batch entry point
    U = np.require(U, np.float64, ("C", "W"))
    PPk = np.require(PPk, np.float64, ("C", "W"))
    M = int(U.shape[0])
    if M == 0:
        return
    nw = max(1, int(workers) if workers else (os.cpu_count() or 1))
    ranges = batch_ranges(M, nw)

    def work(r: tuple[int, int]) -> int:
        rm.rm_batch(md, op, U, PPk, icfg, fcfg, ref, want_jac, tol, maxiter, out_U, out_J, out_X, out_info,
                    out_status, r[0], r[1])
        return r[1] - r[0]

    if nw == 1 or len(ranges) == 1:
        for r in ranges:
            n = work(r)
            if progress is not None:
                progress(n)
        return
    _run_shared(work, ranges, nw, progress)


def _run_shared(work: Callable[[tuple[int, int]], int], ranges: list[tuple[int, int]], nw: int,
                progress: Any) -> None:
    """``work`` over ``ranges`` on the calling thread and nw - 1 pool threads, each taking the next
    range in turn (see :func:`run_batch`); on any exception in the calling thread (Ctrl-C) no range
    is handed out any more and the pool threads finish the ones they hold."""
    import concurrent.futures as cf
    import queue

    lock = threading.Lock()
    todo = iter(ranges)
    finished: queue.SimpleQueue[int] = queue.SimpleQueue()
    stop = threading.Event()

    def take() -> tuple[int, int] | None:
        with lock:
            return None if stop.is_set() else next(todo, None)

    def helper() -> None:
        while (r := take()) is not None:
            finished.put(work(r))

    def report() -> None:
        while True:
            try:
                n = finished.get_nowait()
            except queue.Empty:
                return
            if progress is not None:
                progress(n)

    pool = cf.ThreadPoolExecutor(max_workers=nw - 1, thread_name_prefix="hybavg-batch")
    try:
        helpers = [pool.submit(helper) for _ in range(nw - 1)]
        while (own := take()) is not None:
            finished.put(work(own))
            report()
        pending = set(helpers)
        while pending:
            _, pending = cf.wait(pending, timeout=0.1)
            report()
        for f in helpers:
            f.result()
        report()
    finally:
        stop.set()
        pool.shutdown(wait=True, cancel_futures=True)


_BATCH_UNIT_MIN = 16     # tasks per call of the compiled batch kernel (one workspace each) ...
_BATCH_UNIT_MAX = 2048   # ... and at most this many, so that Ctrl-C and progress stay prompt


def batch_ranges(M: int, nw: int) -> list[tuple[int, int]]:
    """The ranges of tasks [q0, q1) of a batch of M on nw threads, in the order they are handed out.

    One thread: ranges of M/8 tasks (within the bounds above). Several: guided, each range a share
    1/(4 nw) of the tasks not yet handed out (within the same bounds), so the ranges shrink towards
    the end and the threads finish within a small range of each other. With equal ranges of M/(8 nw)
    the thread that takes the last one finishes up to a whole range after the others, half a range
    on average: by that estimate about 3% of the wall time of a batch on 2 threads (too little to
    tell from the noise of this machine's runs)."""
    if nw <= 1:
        unit = max(_BATCH_UNIT_MIN, min(_BATCH_UNIT_MAX, -(-M // 8)))
        return [(q, min(M, q + unit)) for q in range(0, M, unit)]
    ranges = []
    q = 0
    while q < M:
        unit = max(_BATCH_UNIT_MIN, min(_BATCH_UNIT_MAX, -(-(M - q) // (4 * nw))))
        ranges.append((q, min(M, q + unit)))
        q += unit
    return ranges


_RMAP: Any = None

# Output arrays of ReturnMap's lean path (P(x), DP(x)), per thread (the kernel releases the GIL, so
# threads may evaluate maps at the same time) and per (coordinates, states) shape.
_LEAN = threading.local()


def _lean_outputs(shape: tuple[int, int]) -> tuple[np.ndarray, ...]:
    """This thread's output arrays of one kernel task for maps of ``shape`` (made on first use)."""
    nc, n = shape
    outputs = (np.empty((1, nc)), np.empty((1, nc, nc)), np.empty((1, n)), np.empty((1, 6)),
               np.empty(1, dtype=np.int64))
    if not hasattr(_LEAN, "outputs"):
        _LEAN.outputs = {}
    _LEAN.outputs[shape] = outputs
    return outputs


def _rmap():  # type: ignore[no-untyped-def]
    """The compiled return-map kernels (imported, and compiled if need be, on first use)."""
    global _RMAP
    from ._engine import rmap
    from ._engine.warmup import ensure_engine

    ensure_engine()
    _RMAP = rmap
    return rmap


@dataclass(frozen=True, eq=False)
class ReturnMap:
    """The return map of a hybrid system on a section; build it with :func:`return_map`.

    Calling ``P(point)`` evaluates the map; see also :meth:`evaluate`, :meth:`jacobian`,
    :meth:`fixed_point` and :meth:`batch`. The object is immutable; :meth:`with_params` gives a new
    map with other parameter values.

    Attributes
    ----------
    system : HybridSystem
        The system (with the map's parameter values). A map of a model whose description was
        cached (:mod:`hybavg._described`) builds it from the model's text on first access.
    section : str
        The section guard.
    on : {'reset', 'guard'}
        Where the section lies: the reset image of ``section`` (x1 = 0, Def. 1(v)(a)) or the guard
        surface itself (see :func:`return_map`).
    coords : tuple of str
        The section coordinates, in the order of the map's argument and value.
    eliminated : str
        The state that is not a coordinate: the phase on a reset section, the state solved from
        gamma = 0 on a guard section.
    params : mapping str -> float
        The parameter values.
    reference : ndarray (N,)
        Values of the non-coordinate states (and Newton's start for the solved state).
    rtol, atol : float
        Integration tolerances.
    max_time, max_step : float
        Longest cycle and largest integration step.
    max_steps, max_events : int
        Step and reset budgets of one cycle.
    """

    _model: HybridSystem | ModelText = field(repr=False)
    section: str
    on: str
    coords: tuple[str, ...]
    eliminated: str
    params: Mapping[str, float]
    reference: np.ndarray
    rtol: float
    atol: float
    max_time: float
    max_step: float
    max_steps: int
    max_events: int
    _compiled: CompiledModel = field(repr=False)
    _icfg: np.ndarray = field(repr=False)
    _fcfg: np.ndarray = field(repr=False)
    _p: np.ndarray = field(repr=False)
    _pk: np.ndarray = field(repr=False)
    _options: Mapping[str, Any] = field(repr=False, default_factory=dict)

    # ------------------------------------------------------------------ basics
    @property
    def system(self) -> HybridSystem:
        """The system (with the map's parameter values); see the class docstring."""
        from ._described import ModelText

        return self._model.build() if isinstance(self._model, ModelText) else self._model

    @property
    def _name(self) -> str:
        return self._model.name

    @property
    def dimension(self) -> int:
        """Number of section coordinates."""
        return len(self.coords)

    @property
    def param_names(self) -> tuple[str, ...]:
        """Parameter names in declaration order (the columns of batch parameter arrays)."""
        return self._compiled.param_names

    def with_params(self, **values: float) -> ReturnMap:
        """The same map with some parameter values replaced (defaults that depend on the parameters,
        such as the reference point x* and max_time, are recomputed unless they were given)."""
        return return_map(self._model, self.section, list(self.coords), on=self.on,
                          params={**dict(self.params), **values}, **self._options)

    def at(self, **values: float) -> ReturnMap:
        """The same map with some parameter values replaced, cheaply (no model or section work):
        unlike :meth:`with_params`, the reference point and ``max_time`` stay those of this map.
        For continuation and sweeps, which move one parameter many times."""
        names = self.param_names
        unknown = [k for k in values if k not in names]
        if unknown:
            raise ParameterError(f"unknown parameter(s) {unknown} (parameters: {', '.join(names)})")
        p = self._p.copy()
        for k, v in values.items():
            fv = float(v)
            if not math.isfinite(fv):
                raise ParameterError(f"parameter {k} = {v!r} is not finite")
            p[names.index(k)] = fv
        return dataclasses.replace(self, params={**dict(self.params), **{k: float(v) for k, v in values.items()}},
                                   _p=p, _pk=self._compiled.kernel_params(p))

    def _point(self, point: Any, what: str = "point") -> np.ndarray:
        if type(point) is np.ndarray and point.dtype is _F64 and point.shape == (len(self.coords),):
            # fast path (Newton loops, sweeps): a float vector of the right shape
            u = point.copy()
            if not all(map(math.isfinite, u.tolist())):
                raise ReturnMapError(f"{what} must be finite, got {u}")
            return u
        if type(point) is float and len(self.coords) == 1:  # a one-dimensional map's point as a number
            if not math.isfinite(point):
                raise ReturnMapError(f"{what} must be finite, got [{point}]")
            return np.array([point])
        if isinstance(point, Mapping):
            missing = [c for c in self.coords if c not in point]
            extra = [k for k in point if k not in self.coords]
            if missing or extra:
                raise ReturnMapError(f"{what} must give the section coordinates {list(self.coords)}"
                                     + (f"; missing {missing}" if missing else "")
                                     + (f"; unknown {extra}" if extra else ""))
            u = np.array([float(point[c]) for c in self.coords], dtype=np.float64)
        else:
            u = np.array(point, dtype=np.float64, ndmin=1)  # a C-contiguous copy
        if u.shape != (self.dimension,):
            raise ReturnMapError(f"{what} must have shape ({self.dimension},) (coordinates "
                                 f"{', '.join(self.coords)}), got {np.shape(point)}")
        if not all(math.isfinite(v) for v in u.tolist()):
            raise ReturnMapError(f"{what} must be finite, got {u}")
        return u

    # ------------------------------------------------------------------ evaluation
    def _one(self, op: int, u: np.ndarray, jacobian: bool, tol: float = 1.0, maxiter: int = 0,
             ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One task of the batch kernel (a cycle, or a Newton search from u): every return-map path
        goes through that one compiled entry point, so the engine compiles it once; a batch of one
        is the same code as any other task. Returns (status code, P or x*, DP, end state, info)."""
        nc = u.shape[0]
        out_U = np.empty((1, nc))
        out_J = np.empty((1, nc, nc))
        out_X = np.empty((1, self.reference.shape[0]))
        out_X.fill(np.nan)  # kept where the cycle stops before it writes the end state
        info = np.zeros((1, 6))
        st = np.zeros(1, dtype=np.int64)
        (_RMAP or _rmap()).rm_batch(self._md, op, u.reshape(1, nc), self._pk1, self._icfg, self._fcfg,
                                    self.reference, jacobian, tol, maxiter, out_U, out_J, out_X, info, st, 0, 1)
        return int(st[0]), out_U[0], out_J[0], out_X[0], info[0]

    @functools.cached_property
    def _md(self) -> np.ndarray:
        """The model descriptor, bound to this process's engine (its md[MD_SEGMENT])."""
        _RMAP or _rmap()
        from ._engine.kernels import bind

        return bind(self._compiled.md)

    @functools.cached_property
    def _pk1(self) -> np.ndarray:
        """The kernel parameters as a batch of one."""
        return self._pk.reshape(1, -1)

    def evaluate(self, point: Any, *, jacobian: bool = False) -> ReturnMapResult:
        """Evaluate P (and DP) at ``point`` without raising on failure; see :class:`ReturnMapResult`."""
        u = self._point(point)
        code, out_u, out_J, out_x, info6 = self._one(_OP_MAP, u, bool(jacobian))
        info = info6[:3]
        st = ReturnMapStatus.OK if code == 0 else ReturnMapStatus(int(code))
        if code != 0:
            out_u[:] = np.nan
            out_J[:] = np.nan
        ft, nst, nev = info.tolist()
        return _make(ReturnMapResult, {}, point=u, value=out_u, jacobian=out_J if jacobian else None,
                     flow_time=ft, x_end=out_x, status=st, steps=int(nst), events=int(nev))

    def _cycle(self, point: Any, jacobian: bool) -> tuple[int, np.ndarray, np.ndarray]:
        """The lean path of __call__ and jacobian: (status code, point, P or DP as a new array), the
        same kernel call as :meth:`_one` with no result object, into output arrays reused by the
        thread (the kernel sets every output it is asked for; the value returned is a copy)."""
        u = self._point(point)
        shape = (u.shape[0], self.reference.shape[0])
        try:
            out_U, out_J, out_X, info, st = _LEAN.outputs[shape]
        except (AttributeError, KeyError):
            out_U, out_J, out_X, info, st = _lean_outputs(shape)
        (_RMAP or _rmap()).rm_batch(self._md, _OP_MAP, u.reshape(1, -1), self._pk1, self._icfg, self._fcfg,
                                    self.reference, jacobian, 1.0, 0, out_U, out_J, out_X, info, st, 0, 1)
        return int(st[0]), u, (out_J[0] if jacobian else out_U[0]).copy()

    def __call__(self, point: Any) -> np.ndarray:
        """P(point); raises a :class:`~hybavg.errors.ReturnMapError` subclass on failure."""
        code, u, out_u = self._cycle(point, False)
        if code != 0:
            raise _map_error(ReturnMapStatus(int(code)), f"return map of {self._name!r} at {self._named(u)}")
        return out_u

    def jacobian(self, point: Any) -> np.ndarray:
        """DP(point) from the variational equations with the saltation correction at each event."""
        code, u, out_J = self._cycle(point, True)
        if code != 0:
            raise _map_error(ReturnMapStatus(int(code)), f"Jacobian of the return map of {self._name!r} at "
                                                f"{self._named(u)}")
        return out_J

    def _named(self, u: np.ndarray) -> str:
        return ", ".join(f"{c}={v:.12g}" for c, v in zip(self.coords, u, strict=True))

    # ------------------------------------------------------------------ fixed points
    def default_guess(self) -> np.ndarray:
        """The reference point's coordinates (by default the averaging fixed point x2*)."""
        idx = [self._compiled.state_index(c) for c in self.coords]
        return self.reference[idx].copy()

    def fixed_point(self, guess: Any = None, tol: float = 1e-12, *, maxiter: int = 50) -> FixedPoint:
        """A fixed point of P by Newton's method with the exact Jacobian (damped when needed).

        Parameters
        ----------
        guess : array-like or mapping, optional
            Start (section coordinates); default :meth:`default_guess` (x2* of the averaging data).
        tol : float
            Converged when |P(u) - u|_inf <= tol max(1, |u|_inf) and Newton's correction (the
            estimated distance to the fixed point, residual / |1 - multiplier|) is as small, or
            after one more full Newton step once the residual is.
        maxiter : int
            Newton iterations allowed; each tries the full step, then halves it (up to 20 times)
            until the residual decreases.

        Raises
        ------
        FixedPointError
            With ``reason`` 'diverged', 'left the domain', 'guard not reached', 'off the section',
            'grazing', 'sliding' or 'singular', and ``status`` (a :class:`ReturnMapStatus`).
        """
        if not (tol > 0 and math.isfinite(tol)):
            raise FixedPointError(f"tol must be positive and finite, got {tol!r}")
        u0 = self._point(self.default_guess() if guess is None else guess, "guess")
        nc = self.dimension
        code, out_u, out_J, out_x, info = self._one(_OP_NEWTON, u0, True, float(tol), int(maxiter))
        if code != 0:
            st = ReturnMapStatus(int(code))
            inner = ReturnMapStatus(int(info[3])) if int(info[3]) else st
            what = (f"fixed point of the return map of {self._name!r} from "
                    f"{self._named(u0)}")
            if int(info[0]) == 0 and inner.reason not in ("diverged", "singular"):
                detail = f"the map fails at the guess: {inner.message}"
            elif st in (ReturnMapStatus.NEWTON_MAXITER, ReturnMapStatus.NEWTON_STAGNATED,
                        ReturnMapStatus.NEWTON_DIVERGED, ReturnMapStatus.NEWTON_SINGULAR):
                detail = f"{st.message} (after {int(info[0])} iteration(s), residual {info[1]:.3g})"
            else:
                detail = (f"Newton's iterates left the map's domain ({inner.message}); "
                          f"after {int(info[0])} iteration(s), residual {info[1]:.3g}")
            raise FixedPointError(f"{what}: {inner.reason}: {detail}", reason=inner.reason, status=inner)
        eig = out_J[0].astype(complex) if nc == 1 else np.linalg.eigvals(out_J).astype(complex)
        it, res, ft, _, nst, nev = info.tolist()
        return _make(FixedPoint, self._fixed_point_common, point=out_u, jacobian=out_J, eigenvalues=eig,
                     flow_time=ft, residual=res, iterations=int(it), state=out_x, params=dict(self.params),
                     steps=int(nst), events=int(nev))

    @functools.cached_property
    def _fixed_point_common(self) -> dict[str, Any]:
        """The fields of a :class:`FixedPoint` that are the same for every fixed point of this map."""
        return {"coords": self.coords, "section": self.section, "on": self.on, "model": self._name,
                "status": ReturnMapStatus.OK}

    # ------------------------------------------------------------------ batches
    def batch(self, points: Any, params: Any = None, *, jacobian: bool = False,
              workers: int | None = None, progress: Callable[[int], Any] | None = None) -> BatchResult:
        """Evaluate P (and DP) at many points and/or parameter sets, in parallel compiled code.

        Parameters
        ----------
        points : array-like (M, nc) or (nc,)
            Section points; one point is broadcast against M parameter sets.
        params : None, mapping or array-like
            None: this map's parameters. A mapping name -> value or (M,) array overrides those
            parameters (the others keep this map's values). An array (NP,) or (M, NP) gives full
            parameter vectors in declaration order (:attr:`param_names`).
        jacobian : bool
            Also compute DP at every point.
        workers : int, optional
            Threads to use (default: one per CPU); the results do not depend on it.
        progress : callable, optional
            Called as ``progress(n)`` in the calling thread each time n more points are done.

        Returns
        -------
        BatchResult
            Failures are reported per point in ``status`` (no exception). Each entry is computed
            by the same compiled code as :meth:`evaluate`, so the results are identical bit for bit.
        """
        nc = self.dimension
        U = np.asarray(points, dtype=np.float64)
        if U.ndim == 1 and nc == 1 and U.shape[0] != 1:
            U = U[:, None]
        U = np.atleast_2d(U)
        if U.ndim != 2 or U.shape[1] != nc:
            raise ReturnMapError(f"points must have shape (M, {nc}), got {np.shape(points)}")
        PP = self._param_matrix(params)
        M = max(U.shape[0], PP.shape[0])
        if U.shape[0] not in (1, M) or PP.shape[0] not in (1, M):
            raise ReturnMapError(f"{U.shape[0]} points and {PP.shape[0]} parameter sets do not broadcast")
        U = np.ascontiguousarray(np.broadcast_to(U, (M, nc)))
        PP = np.ascontiguousarray(np.broadcast_to(PP, (M, PP.shape[1])))
        if not np.all(np.isfinite(U)):
            raise ReturnMapError("points must be finite")
        n = len(self.reference)
        out_U = np.full((M, nc), np.nan)
        out_J = np.full((M, nc, nc), np.nan)
        out_X = np.full((M, n), np.nan)
        out_info = np.zeros((M, 6))
        out_status = np.zeros(M, dtype=np.int64)
        if M:
            run_batch(self._md, _OP_MAP, U, self._compiled.kernel_params(PP), self._icfg,
                      self._fcfg, self.reference, bool(jacobian), 1.0, 0, out_U, out_J, out_X, out_info,
                      out_status, workers=workers, progress=progress)
        bad = out_status != ReturnMapStatus.OK
        out_U[bad] = np.nan
        out_J[bad] = np.nan
        return BatchResult(points=U, params=PP, values=out_U, jacobians=out_J if jacobian else None,
                           flow_time=out_info[:, 0].copy(), x_end=out_X, status=out_status,
                           param_names=self.param_names)

    def fixed_point_batch(self, guesses: Any = None, params: Any = None, *, tol: float = 1e-12,
                          maxiter: int = 50, workers: int | None = None,
                          progress: Callable[[int], Any] | None = None) -> FixedPointBatch:
        """:meth:`fixed_point` for many guesses and/or parameter sets in one parallel compiled call.

        ``guesses`` (M, nc) or (nc,) (default: :meth:`default_guess`) and ``params`` broadcast as in
        :meth:`batch`. Failures are reported per entry in ``status``; each entry is computed by the
        same compiled Newton iteration as :meth:`fixed_point`, so the results are identical bit for bit
        (for any ``workers``: threads, default one per CPU). ``progress(n)``, if given, is called in
        the calling thread each time n more entries are done.
        """
        if not (tol > 0 and math.isfinite(tol)):
            raise FixedPointError(f"tol must be positive and finite, got {tol!r}")
        nc = self.dimension
        U = np.asarray(self.default_guess() if guesses is None else guesses, dtype=np.float64)
        if U.ndim == 1 and nc == 1 and U.shape[0] != 1:
            U = U[:, None]
        U = np.atleast_2d(U)
        if U.ndim != 2 or U.shape[1] != nc or not np.all(np.isfinite(U)):
            raise ReturnMapError(f"guesses must be finite with shape (M, {nc}), got {np.shape(guesses)}")
        PP = self._param_matrix(params)
        M = max(U.shape[0], PP.shape[0])
        if U.shape[0] not in (1, M) or PP.shape[0] not in (1, M):
            raise ReturnMapError(f"{U.shape[0]} guesses and {PP.shape[0]} parameter sets do not broadcast")
        U = np.ascontiguousarray(np.broadcast_to(U, (M, nc)))
        PP = np.ascontiguousarray(np.broadcast_to(PP, (M, PP.shape[1])))
        out_U = np.full((M, nc), np.nan)
        out_J = np.full((M, nc, nc), np.nan)
        out_X = np.full((M, len(self.reference)), np.nan)
        out_info = np.zeros((M, 6))
        out_status = np.zeros(M, dtype=np.int64)
        if M:
            run_batch(self._md, _OP_NEWTON, U, self._compiled.kernel_params(PP), self._icfg,
                      self._fcfg, self.reference, True, float(tol), int(maxiter), out_U, out_J, out_X,
                      out_info, out_status, workers=workers, progress=progress)
        bad = out_status != ReturnMapStatus.OK
        out_U[bad] = np.nan
        out_J[bad] = np.nan
        eig = np.full((M, nc), np.nan, dtype=complex)
        if (~bad).any():
            eig[~bad] = np.linalg.eigvals(out_J[~bad])
        return FixedPointBatch(guesses=U, params=PP, points=out_U, jacobians=out_J, eigenvalues=eig,
                               flow_time=out_info[:, 2].copy(), residual=out_info[:, 1].copy(),
                               iterations=out_info[:, 0].astype(np.int64), status=out_status,
                               param_names=self.param_names)

    def _param_matrix(self, params: Any) -> np.ndarray:
        names = self.param_names
        if params is None:
            return self._p[None, :].copy()
        if isinstance(params, Mapping):
            unknown = [k for k in params if k not in names]
            if unknown:
                raise ParameterError(f"unknown parameter(s) {unknown} (parameters: {', '.join(names)})")
            cols = {k: np.atleast_1d(np.asarray(v, dtype=np.float64)) for k, v in params.items()}
            lens = {len(v) for v in cols.values()} - {1}
            if len(lens) > 1:
                raise ReturnMapError(f"parameter arrays have different lengths {sorted(lens)}")
            M = lens.pop() if lens else 1
            PP = np.tile(self._p, (M, 1))
            for k, v in cols.items():
                if v.ndim != 1:
                    raise ReturnMapError(f"parameter {k!r} must be a scalar or a 1-D array")
                PP[:, names.index(k)] = v
        else:
            PP = np.atleast_2d(np.asarray(params, dtype=np.float64))
            if PP.ndim != 2 or PP.shape[1] != len(names):
                raise ReturnMapError(f"params must have shape (M, {len(names)}) (parameters "
                                     f"{', '.join(names)}), got {np.shape(params)}")
        if not np.all(np.isfinite(PP)):
            raise ParameterError("parameter values must be finite")
        return np.ascontiguousarray(PP)

    def __repr__(self) -> str:
        return (f"ReturnMap(model={self._name!r}, section={self.section!r}, on={self.on!r}, "
                f"coords={self.coords!r}, params={dict(self.params)!r})")


# ---------------------------------------------------------------------------------- factory
def _system_class() -> type[HybridSystem] | None:
    """:class:`~hybavg.model.HybridSystem` if its module is loaded (else no object is one: the
    check must not import the model layer, and SymPy with it)."""
    import sys

    mod = sys.modules.get("hybavg.model.system")
    return None if mod is None else mod.HybridSystem  # type: ignore[no-any-return]


def _resolve(model: Any, params: Mapping[str, float] | None,
             ) -> tuple[HybridSystem | ModelText, CompiledModel, ModelDescription]:
    """(the model as the map holds it, its compiled model, its description). A system is compiled
    as given. A model file or built-in name (or the text a map holds) is looked up by its text in
    the description cache (:mod:`hybavg._described`): on a hit nothing is parsed and SymPy is not
    imported; otherwise the system is built, compiled and its description recorded."""
    from . import _described
    from ._codegen import compile_model

    cls = _system_class()
    if cls is not None and isinstance(model, cls):
        system = model.with_params(**params) if params else model
        compiled = compile_model(system)
        return system, compiled, _described_or_raise(system, compiled, None)
    if isinstance(model, _described.ModelText):
        text, source, overrides = model.text, model.source, {**model.overrides, **(params or {})}
    else:
        from .model.source import model_text

        (text, source), overrides = model_text(model), dict(params or {})
    key = _described.description_key(text, overrides)
    desc = _described.lookup(key) if key is not None else None
    hit = _described.compiled_model(desc) if desc is not None else None
    if desc is not None and hit is not None:
        return _described.ModelText(text, source, overrides, desc.name), hit, desc
    from .model.files import loads

    system = loads(text, source=source)
    if overrides:
        system = system.with_params(**overrides)
    compiled = compile_model(system)
    return system, compiled, _described_or_raise(system, compiled, key)


def _described_or_raise(system: HybridSystem, compiled: CompiledModel, key: str | None) -> ModelDescription:
    """The description of a built system (recorded under ``key`` unless None); a model without
    guards has no return map."""
    from . import _described

    if not compiled.guard_names:
        raise ReturnMapError(f"model {system.name!r} has no guards: it has no return map")
    desc = _described.describe(system, compiled)
    if key is not None:
        _described.record(key, desc)
    return desc


def return_map(model: Any, section: str | None = None, coords: Sequence[str] | str | None = None, *,
               on: str | None = None, params: Mapping[str, float] | None = None,
               reference: Mapping[str, float] | None = None, rtol: float = 1e-12, atol: float = 1e-14,
               max_time: float | None = None, max_step: float = math.inf, max_steps: int = 100_000,
               max_events: int = 1000) -> ReturnMap:
    """The return map of a hybrid system on a section.

    Parameters
    ----------
    model : HybridSystem or str
        A system, a built-in model name or a model-file path (:func:`hybavg.load_model`).
    section : str, optional
        The section guard. Default: the last guard declared, with ``on='reset'`` (the model needs
        averaging data).
    coords : sequence of str or comma-separated str, optional
        Section coordinates. ``on='reset'``: an ordering of the slow states (default: as declared).
        ``on='guard'``: all states but one; the one left out is solved from gamma = 0 (default: the
        phase for a model with averaging data, else the state with the largest |d gamma/dx_j| at
        the reference point).
    on : {'reset', 'guard'}, optional
        'reset': the section is the reset image {x1 = 0} of the section guard (Def. 1(v)(a)), in the
        slow coordinates; the cycle ends after that guard's reset. 'guard': the section is the guard
        surface itself and the cycle ends when the guard fires again, before its reset. Default:
        'reset' without ``section``, 'guard' with it.
    params : mapping, optional
        Parameter values replacing the model's.
    reference : mapping state -> value, optional
        Values of the states that are not coordinates (and Newton's start for the solved state on a
        guard section); default: the averaging fixed point x*, or 0 for a model without one. Its
        coordinates are the default guess of :meth:`ReturnMap.fixed_point`.
    rtol, atol : float
        Integration tolerances (DOP853; the error is controlled on the state and the variational
        matrix together).
    max_time : float, optional
        Longest cycle allowed before the guard counts as not reached; default 100 nominal cycle
        times x1*/F1(x*) for a model with averaging data, else 1000 time units.
    max_step : float
        Largest integration step.
    max_steps, max_events : int
        Step and reset budgets of one cycle.

    Raises
    ------
    ReturnMapError
        When the section or coordinates do not fit the model.
    """
    options = {"reference": dict(reference) if reference else None, "rtol": rtol, "atol": atol,
               "max_time": max_time, "max_step": max_step, "max_steps": max_steps, "max_events": max_events}
    held, compiled, desc = _resolve(model, params)
    if isinstance(coords, str):
        coords = [c.strip() for c in coords.split(",") if c.strip()]
    on = ("reset" if section is None else "guard") if on is None else on
    if on not in ("reset", "guard"):
        raise ReturnMapError(f"on must be 'reset' or 'guard', got {on!r}")
    section = compiled.guard_names[-1] if section is None else section
    if section not in compiled.guard_names:
        raise ReturnMapError(f"no guard {section!r} in {desc.name!r} "
                             f"(guards: {', '.join(compiled.guard_names)})")
    values = dict(desc.params)
    p = compiled.params_array(**values)
    xstar = desc.fixed_point
    ref = _reference_point(compiled, xstar, reference)
    coords = _checked_coords(compiled, coords)
    if on == "reset":
        coords, elim = _reset_section_coords(desc, coords)
    else:
        coords, elim = _guard_section_coords(desc, compiled, section, coords, ref, p)
    if not (rtol > 0 and atol > 0):
        raise ReturnMapError(f"rtol and atol must be positive, got {rtol}, {atol}")
    if max_time is None:
        max_time = _default_max_time(desc, compiled, section, xstar, ref, p)
    if not (max_time > 0) or not (max_step > 0):
        raise ReturnMapError(f"max_time and max_step must be positive, got {max_time}, {max_step}")
    icfg = np.zeros(_I_SIZE + len(coords), dtype=np.int64)
    icfg[_c.RM_I_KIND] = 0 if on == "reset" else 1
    icfg[_c.RM_I_GUARD] = compiled.guard_index(section)
    icfg[_c.RM_I_ELIM] = compiled.state_index(elim)
    icfg[_c.RM_I_MAXSTEPS] = int(max_steps)
    icfg[_c.RM_I_MAXEVENTS] = int(max_events)
    icfg[_c.RM_I_NC] = len(coords)
    icfg[_c.RM_I_COORDS:] = [compiled.state_index(c) for c in coords]
    fcfg = np.zeros(_c.RM_F_MAXSTEP + 1, dtype=np.float64)
    fcfg[_c.RM_F_RTOL], fcfg[_c.RM_F_ATOL], fcfg[_c.RM_F_MAXTIME] = rtol, atol, float(max_time)
    fcfg[_c.RM_F_PHASE], fcfg[_c.RM_F_MAXSTEP] = 0.0, float(max_step)  # Def. 1(v)(a): x1 = 0 on the section
    return ReturnMap(_model=held, section=section, on=on, coords=tuple(coords), eliminated=elim,
                     params=dict(values), reference=ref, rtol=float(rtol), atol=float(atol),
                     max_time=float(max_time), max_step=float(max_step), max_steps=int(max_steps),
                     max_events=int(max_events), _compiled=compiled, _icfg=icfg, _fcfg=fcfg, _p=p,
                     _pk=compiled.kernel_params(p),
                     _options=options)


def _reference_point(compiled: CompiledModel, xstar: Mapping[str, float] | None,
                     reference: Mapping[str, float] | None) -> np.ndarray:
    """The full reference state: x* (or 0 without averaging data), overridden by ``reference``."""
    ref = np.zeros(len(compiled.state_names))
    if xstar is not None:
        ref[:] = [xstar[s] for s in compiled.state_names]
    for k, v in (reference or {}).items():
        ref[compiled.state_index(k)] = float(v)
    return ref


def _checked_coords(compiled: CompiledModel, coords: Sequence[str] | None) -> tuple[str, ...] | None:
    """Given coordinates: states, each once."""
    if coords is None:
        return None
    coords = tuple(coords)
    for c in coords:
        compiled.state_index(c)
    if len(set(coords)) != len(coords):
        raise ReturnMapError(f"coords {list(coords)} name a state twice")
    return coords


def _reset_section_coords(desc: ModelDescription, coords: tuple[str, ...] | None) -> tuple[tuple[str, ...], str]:
    """(coordinates, eliminated state) on the reset image {x1 = 0}: the slow states, and the phase."""
    if desc.phase is None:
        raise ReturnMapError(f"model {desc.name!r} has no averaging data, so its reset image has no "
                             "chart x1 = 0: name a guard (section=..., on='guard')")
    slow = desc.slow
    if coords is None:
        return slow, desc.phase
    if sorted(coords) != sorted(slow):
        raise ReturnMapError(f"on the reset image the coordinates are the slow states {list(slow)}; "
                             f"got {list(coords)}")
    return coords, desc.phase


def _guard_section_coords(desc: ModelDescription, compiled: CompiledModel, section: str,
                          coords: tuple[str, ...] | None, ref: np.ndarray,
                          p: np.ndarray) -> tuple[tuple[str, ...], str]:
    """(coordinates, eliminated state) on a guard section: all states but the one solved from
    gamma = 0 (the phase, or the state of the largest |d gamma/dx_j| at the reference point)."""
    states = compiled.state_names
    if coords is not None:
        left = [s for s in states if s not in coords]
        if len(left) != 1:
            raise ReturnMapError(f"on a guard section the coordinates are all states but one (solved from "
                                 f"gamma = 0); got {list(coords)} of {list(states)}")
        return coords, left[0]
    if desc.phase is not None:
        elim = desc.phase
    else:
        grad = np.zeros(len(states))
        compiled.call_direct("guard_grad", compiled.guard_index(section), ref, p, grad)
        if not np.all(np.isfinite(grad)) or not np.any(grad):
            raise ReturnMapError(f"guard {section!r} has a zero or non-finite gradient at the reference "
                                 f"point {dict(zip(states, ref, strict=True))}: give coords")
        elim = states[int(np.argmax(np.abs(grad)))]
    return tuple(s for s in states if s != elim), elim


def _default_max_time(desc: ModelDescription, compiled: CompiledModel, section: str,
                      xstar: Mapping[str, float] | None, ref: np.ndarray, p: np.ndarray) -> float:
    """100 nominal cycle times x1*/F1(x*) for a model with averaging data, else 1000 time units."""
    if xstar is None or desc.phase is None:
        return 1000.0
    out = np.zeros(len(compiled.state_names))
    compiled.call_direct("flow", desc.guard_mode_index(section), ref.copy(), p, out)
    rate = float(out[compiled.state_index(desc.phase)])
    x1s = xstar[desc.phase]
    return 100.0 * abs(x1s) / rate if rate > 0 and x1s != 0 else 1000.0
