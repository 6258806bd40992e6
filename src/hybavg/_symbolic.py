"""SymPy operations under a time budget, for the averaging analysis.

SymPy's ``integrate`` and ``simplify`` have no time limit of their own and can run for minutes on
innocent-looking input. The analysis must never hang, so each potentially slow call runs in a daemon
thread and is abandoned when its budget is spent; the caller then falls back to numerics and reports
which method produced each result. An abandoned thread keeps running in the background until SymPy
returns (it cannot be interrupted from Python); it is a daemon thread, so it never keeps the process
alive. Cheap attempts come first (``manual=True`` integration, which either succeeds or gives up
quickly) so that the budget is rarely reached.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, TypeVar

import sympy as sp

T = TypeVar("T")

#: Default budget (seconds) for one integration or simplification.
DEFAULT_BUDGET = 5.0


class _Timeout(Exception):
    pass


def run_with_budget(fn: Callable[[], T], seconds: float) -> tuple[bool, T | None]:
    """Run ``fn()`` in a daemon thread; ``(True, result)`` or ``(False, None)`` on timeout or error."""
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["value"] = fn()
        except Exception as exc:  # noqa: BLE001 - any SymPy failure means "fall back"
            box["error"] = exc

    thread = threading.Thread(target=target, name="hybavg-sympy", daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive() or "value" not in box:
        return False, None
    return True, box["value"]


def simplify(expr: sp.Basic, seconds: float = DEFAULT_BUDGET) -> sp.Basic:
    """``sp.simplify(expr)`` if it finishes within the budget, else ``expr`` unchanged."""
    ok, out = run_with_budget(lambda: sp.simplify(expr), seconds)
    return out if ok and out is not None else expr


def simplify_matrix(m: sp.Matrix, seconds: float = DEFAULT_BUDGET) -> sp.Matrix:
    """Entry-wise budgeted simplification of a matrix."""
    return m.applyfunc(lambda e: simplify(e, seconds))


def is_zero(expr: sp.Basic, seconds: float = DEFAULT_BUDGET) -> bool | None:
    """True / False when SymPy decides ``expr == 0`` within the budget, None when it cannot."""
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
                      seconds: float = DEFAULT_BUDGET) -> tuple[sp.Expr | None, str]:
    """The integral of ``expr`` over ``var`` in [lower, upper], or ``(None, why)``.

    Tries, in this order, ``manual=True`` integration of the expanded integrand (fast, and enough for
    trigonometric polynomials) and SymPy's default algorithm with ``risch=False``; each attempt has
    the full budget. A result that still contains an unevaluated ``Integral`` counts as a failure.
    """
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
