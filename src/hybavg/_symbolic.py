"""SymPy operations under a time budget, for the averaging analysis.

SymPy's ``integrate`` and ``simplify`` have no time limit of their own and can run for minutes on
innocent-looking input. The analysis must never hang, so each potentially slow call runs in a daemon
thread; when its budget is spent the caller stops waiting and falls back to numerics (reporting which
method produced each result), and the thread is asked to stop by an asynchronous exception
(``PyThreadState_SetAsyncExc``), which takes effect at its next Python bytecode, so abandoned work
does not keep eating CPU. Cheap attempts come first (``manual=True`` integration, which either
succeeds or gives up quickly) so that the budget is rarely reached.
"""

from __future__ import annotations

import ctypes
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import sympy as sp

T = TypeVar("T")

#: Default budget (seconds) for one integration attempt.
DEFAULT_BUDGET = 5.0
#: Default budget (seconds) for one simplification (a failed one only costs a less tidy closed form).
SIMPLIFY_BUDGET = 2.0


class _Cancelled(BaseException):
    """Raised asynchronously in a worker whose budget is spent (a BaseException: SymPy's
    ``except Exception`` clauses do not swallow it)."""


# The asynchronous exception is raised at the thread's next bytecode, which may be inside a __del__
# or a weakref callback that the garbage collector runs there: Python then reports it through
# sys.unraisablehook ("Exception ignored in ...") and the work goes on. So a cancelled thread is
# asked again every _REPOST_INTERVAL seconds (by a small watchdog thread) until it has stopped, and
# hybavg's unraisable hook (installed at the first cancellation; it passes every other report to the
# hook it found) drops those reports. Under _LOCK the watchdog posts only to a thread still in
# _CANCELLED, and a finishing worker leaves _CANCELLED and clears any pending request.
_REPOST_INTERVAL = 0.02
_REPOST_LIMIT = 500
_LOCK = threading.Lock()
_CANCELLED: set[int] = set()
_previous_hook: Callable[[Any], object] | None = None


def _unraisable(unraisable: Any) -> None:
    if isinstance(unraisable.exc_value, _Cancelled):
        return
    (_previous_hook or sys.__unraisablehook__)(unraisable)


def _post(ident: int, exc: Any) -> None:
    ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(ident), exc)


def _watchdog(ident: int) -> None:
    for _ in range(_REPOST_LIMIT):
        time.sleep(_REPOST_INTERVAL)
        with _LOCK:
            if ident not in _CANCELLED:
                return
            _post(ident, ctypes.py_object(_Cancelled))


def _cancel(thread: threading.Thread) -> None:
    global _previous_hook
    if thread.ident is None or not thread.is_alive():
        return
    if sys.unraisablehook is not _unraisable:
        _previous_hook, sys.unraisablehook = sys.unraisablehook, _unraisable
    with _LOCK:
        _CANCELLED.add(thread.ident)
        _post(thread.ident, ctypes.py_object(_Cancelled))
    threading.Thread(target=_watchdog, args=(thread.ident,), name="hybavg-sympy-stop", daemon=True).start()


def _leave(ident: int) -> None:
    """The worker's last step: out of _CANCELLED, and any stop request still pending cleared."""
    while True:
        try:
            with _LOCK:
                _CANCELLED.discard(ident)
                _post(ident, None)  # NULL: clear a pending asynchronous exception
            return
        except _Cancelled:  # a request that arrived just before the lock: once more
            continue


def run_with_budget(fn: Callable[[], T], seconds: float) -> tuple[bool, T | None]:
    """Run ``fn()`` in a daemon thread; ``(True, result)`` or ``(False, None)`` on timeout or error."""
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            try:
                box["value"] = fn()
            except Exception as exc:  # noqa: BLE001 - any SymPy failure means "fall back"
                box["error"] = exc
        except _Cancelled:
            box["cancelled"] = True
        finally:
            _leave(threading.get_ident())

    thread = threading.Thread(target=target, name="hybavg-sympy", daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        _cancel(thread)
        return False, None
    if "value" not in box:
        return False, None
    return True, box["value"]


def simplify(expr: sp.Basic, seconds: float | None = None) -> sp.Basic:
    """``sp.simplify(expr)`` if it finishes within the budget, else ``expr`` unchanged."""
    seconds = min(SIMPLIFY_BUDGET, DEFAULT_BUDGET) if seconds is None else seconds
    ok, out = run_with_budget(lambda: sp.simplify(expr), seconds)
    return out if ok and out is not None else expr


def simplify_matrix(m: sp.Matrix, seconds: float | None = None) -> sp.Matrix:
    """Entry-wise budgeted simplification of a matrix."""
    return m.applyfunc(lambda e: simplify(e, seconds))


def is_zero(expr: sp.Basic, seconds: float | None = None) -> bool | None:
    """True / False when SymPy decides ``expr == 0`` within the budget, None when it cannot."""
    seconds = min(SIMPLIFY_BUDGET, DEFAULT_BUDGET) if seconds is None else seconds
    if expr == 0:
        return True
    ok, out = run_with_budget(lambda: sp.simplify(expr), seconds)
    if not ok or out is None:
        return None
    if out == 0:
        return True
    if out.is_number:
        return bool(out == 0)
    return None


def definite_integral(expr: sp.Expr, var: sp.Symbol, lower: sp.Expr, upper: sp.Expr,
                      seconds: float | None = None) -> tuple[sp.Expr | None, str]:
    """The integral of ``expr`` over ``var`` in [lower, upper], or ``(None, why)``.

    Tries, in this order, ``manual=True`` integration of the expanded integrand (fast, and enough for
    trigonometric polynomials) and SymPy's default algorithm with ``risch=False``; each attempt has
    the full budget. A result that still contains an unevaluated ``Integral`` counts as a failure.
    """
    seconds = DEFAULT_BUDGET if seconds is None else seconds
    attempts: list[tuple[str, Callable[[], sp.Expr]]] = [
        ("sympy.integrate(manual=True)",
         lambda: sp.integrate(sp.expand(expr), (var, lower, upper), manual=True)),
        ("sympy.integrate(risch=False)",
         lambda: sp.integrate(expr, (var, lower, upper), risch=False)),
    ]
    reasons = []
    for name, fn in attempts:
        ok, out = run_with_budget(fn, seconds)
        if not ok or out is None:
            reasons.append(f"{name}: no result within {seconds:g} s")
            continue
        if out.has(sp.Integral) or out.has(sp.nan, sp.zoo, sp.oo, -sp.oo):
            reasons.append(f"{name}: left an unevaluated integral")
            continue
        return out, name
    return None, "; ".join(reasons)
