r"""The cycle analysis (Remark "Multiple hybrid modes"): modes m_1 -> ... -> m_N -> m_1, one guard each.

Convention: the averaging fixed point x* = (x1*, x2*) lies on the guard leaving the first mode.
Mode i starts at the phase c_i = pi_1 R_{i-1} (a constant) with x2*_i = pi_2 R_{i-1}(x*_{i-1}) at
eps = 0, and x1*_i is where the eps = 0 flow from (c_i, x2*_i) meets guard i. Each mode is analysed
as a single-mode system (its own Def. 1(i)-(iv), f_bar_i over [c_i, x1*_i], DR_bar_i by eq. (4)
(npDRgeneral)); then (Remark) the composition R_N o ... o R_1 must satisfy Def. 1(v) and the product
DR_bar_N ... DR_bar_1 Def. 1(vi). The averaged return map is the composition of R_bar_i o Q_bar_i, so
(Thm. 1 per mode) DP_bar = prod_i DR_bar_i (I + eps L_i Df_bar_i),
L_i = x1*_i - c_i, whose eps-expansion is S0 + eps A1 with S0 = S0_N ... S0_1 and
A1 = sum_j (S0_N..S0_{j+1}) (S1_j + L_j S0_j Df_bar_j) (S0_{j-1}..S0_1); W = S0^T A1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
import sympy as sp

from .. import stability
from ..errors import GuardNotReachedError
from ..model import HybridSystem
from ..model.system import where_margin
from .conditions import FAIL, PASS, RTOL, UNKNOWN
from .core import _mode_cycle
from .numerics import _lam, _x2_star
from .results import (
    AveragedField,
    AveragingReport,
    Condition,
    ConditionStatus,
    OrthogonalReset,
    Stability,
    _fmt,
    _fmt_mat,
    _mat,
)
from .single import _analyze_one
from .truemap import TrueMap
from .verdict import certificate, def1_failure, true_eigenvalues


def _first_guard_root(system: HybridSystem, guard: Any, x2: Sequence[float] | np.ndarray, start: float,
                      period: float,
                      eps_name: str) -> float:
    """x1*_i: the first phase s > start where the eps = 0 guard gamma_i(s, x2*_i) = 0 is crossed in its
    direction inside its region (the nominal eps = 0 flow moves the phase only)."""
    from scipy.optimize import brentq

    avg = system.averaging
    assert avg is not None
    subs = system.param_subs(exclude=(eps_name,))
    subs[system.symbol(eps_name)] = sp.Integer(0)
    X = system.state_symbols
    ip = system.states.index(avg.phase)
    islow = [system.states.index(q) for q in avg.slow]
    gam = _lam([X], system.expand(guard.expr).xreplace(subs))
    margins = [_lam([X], system.expand(where_margin(w)).xreplace(subs)) for w in guard.where]
    sign = {"rising": 1, "falling": -1, "either": 0}[guard.direction]

    def point(x1: float) -> np.ndarray:
        x = np.zeros(len(X))
        x[ip] = x1
        x[islow] = x2
        return x

    def val(x1: float) -> float:
        with np.errstate(all="ignore"):
            return float(gam(point(x1)))

    grid = np.linspace(start, start + 4 * max(abs(period), 1.0), 4001)
    prev = val(float(grid[0]))
    for a, b in zip(grid[:-1], grid[1:], strict=True):
        cur = val(float(b))
        ok_sign = (sign >= 0 and prev < 0 <= cur) or (sign <= 0 and prev > 0 >= cur)
        if ok_sign and np.isfinite(prev) and np.isfinite(cur):
            root = brentq(val, float(a), float(b), xtol=1e-15, rtol=4 * np.finfo(float).eps)
            if all(float(m(point(root))) > 0 for m in margins):
                return float(root)
        prev = cur
    raise GuardNotReachedError(f"guard {guard.name!r} is not reached by the eps = 0 flow from phase "
                               f"{start:g} (slow state {[float(v) for v in x2]})")


@dataclass(frozen=True, eq=False)
class _ModeStep:
    """One mode of the cycle: its guard, its single-mode report and its nominal point (x1*_i, x2*_i)."""

    mode: Any
    guard: Any
    report: AveragingReport
    x1: float
    x2: np.ndarray


@dataclass(frozen=True, eq=False)
class _CycleSeries:
    """The products over the cycle: S0, S1, DR_bar, A1 (None without every Df_bar_i), L_i, Df_bar_i."""

    S0: np.ndarray
    S1: np.ndarray
    DRbar: np.ndarray
    A1: np.ndarray | None
    periods: tuple[float, ...]
    Dfs: tuple[np.ndarray, ...]


def _prod(ms: Sequence[np.ndarray], n: int) -> np.ndarray:
    out = np.eye(n)
    for m in ms:          # ms in cycle order; later modes act on the left
        out = m @ out
    return out


def _reset_slow(system: HybridSystem, g: Any, x1: float, x2: np.ndarray, subs: dict[sp.Symbol, sp.Basic]
                ) -> np.ndarray:
    """pi_2 R(x1, x2) of guard ``g`` at the parameter values ``subs``."""
    avg = system.averaging
    assert avg is not None
    ip = system.states.index(avg.phase)
    islow = [system.states.index(q) for q in avg.slow]
    xs = {system.state_symbols[ip]: sp.Float(x1, 17)}
    xs.update({system.state_symbols[j]: sp.Float(v, 17) for j, v in zip(islow, x2, strict=True)})
    return np.array([float(sp.N(system.expand(g.reset[j]).xreplace(subs).xreplace(xs))) for j in islow])


def _mode_systems(system: HybridSystem) -> list[_ModeStep]:
    """Each mode of the cycle as a single-mode system, analysed (x*_i carried through the resets)."""
    from ..model import Guard, hybrid_system

    avg = system.averaging
    assert avg is not None
    cycle = _mode_cycle(system)
    subs0 = system.param_subs(eps_zero=True)
    ip = system.states.index(avg.phase)
    x1s = system.fixed_point_value(avg.phase, eps_zero=True)
    fp_exprs: dict[str, Any] = dict(avg.fixed_point)
    prev_reset = cycle[-1][1].reset
    steps: list[_ModeStep] = []
    x2 = _x2_star(system)
    for i, (mode, g) in enumerate(cycle):
        start_phase = prev_reset[ip]
        if i > 0:
            c_num = float(sp.N(system.expand(start_phase).xreplace(subs0))) \
                if not (system.expand(start_phase).free_symbols & set(system.state_symbols)) else 0.0
            x1 = _first_guard_root(system, g, x2, c_num, x1s, avg.eps)
            fp_exprs = {avg.phase: sp.Float(x1, 17), **{q: sp.Float(v, 17) for q, v in zip(avg.slow, x2, strict=True)}}
        else:
            x1 = x1s
        # the single-mode system of mode i: its flow, its guard with the reset's phase replaced by the
        # start phase of mode i (so that f_bar_i integrates over [c_i, x1*_i]); pi_2 R_i unchanged
        reset = {q: (start_phase if j == ip else g.reset[j]) for j, q in enumerate(system.states)}
        sub = hybrid_system(
            name=f"{system.name}[{mode.name}]", states=list(system.states), params=dict(system.params),
            definitions=dict(system.definitions), flow=dict(zip(system.states, mode.flow, strict=True)),
            guards=[Guard(name=g.name, expr=g.expr, direction=g.direction, reset=reset, where=list(g.where))],
            averaging={"phase": avg.phase, "slow": list(avg.slow), "eps": avg.eps, "fixed_point": fp_exprs})
        steps.append(_ModeStep(mode, g, _analyze_one(sub, None, None, False), x1, np.array(x2)))
        # x2*_{i+1} = pi_2 R_i(x*_i) at eps = 0
        x2 = _reset_slow(system, g, x1, x2, subs0)
        prev_reset = g.reset
    return steps


def _per_mode_conditions(steps: Sequence[_ModeStep]) -> list[Condition]:
    """Def. 1(i)-(v)(a) hold for the cycle when they hold in every mode."""
    conds: list[Condition] = []
    for cid in ("i", "ii", "iii", "iv", "v_a"):
        parts = [(s.mode.name, s.report.condition(cid)) for s in steps]
        statuses = [c.status for _, c in parts]
        status = FAIL if FAIL in statuses else (UNKNOWN if UNKNOWN in statuses else PASS)
        conds.append(Condition(cid, status, "; ".join(f"mode {name}: {c.detail}" for name, c in parts),
                               {name: dict(c.values) for name, c in parts},
                               max((c.tolerance or 0.0) for _, c in parts)))
    return conds


def _condition_v_b(system: HybridSystem, steps: Sequence[_ModeStep], x2s0: np.ndarray) -> Condition:
    """Def. 1(v)(b) for the composition: back to x2* after the last reset (at the model's eps)."""
    last = steps[-1]
    back = _reset_slow(system, last.guard, last.x1, last.x2, system.param_subs())
    tol_vb = RTOL * max(1.0, float(np.linalg.norm(x2s0)))
    dvb = float(np.max(np.abs(back - x2s0))) if len(x2s0) else 0.0
    return Condition("v_b", PASS if dvb <= tol_vb else FAIL,
                     f"pi_2 (R_N o ... o R_1)(x*) - x2* = {_fmt_mat(back - x2s0)} (through "
                     + " -> ".join(f"{s.mode.name} at x1* = {_fmt(s.x1)}, x2* = {_fmt_mat(s.x2)}" for s in steps)
                     + ")", {"back": back.tolist(), "x2_star": x2s0.tolist()}, tol_vb)


def _series(steps: Sequence[_ModeStep], n: int) -> _CycleSeries:
    reports = [s.report for s in steps]
    S0s = [r.S0 for r in reports]
    S1s = [r.S1 for r in reports]
    Dfs_opt = [r.averaged_field.jacobian_at_fixed_point for r in reports]
    Dfs = [np.zeros((n, n)) if d is None else d for d in Dfs_opt]
    Ls = [r.averaged_field.phase_period for r in reports]
    N = len(steps)
    S1 = sum((_prod(S0s[j + 1:], n) @ S1s[j] @ _prod(S0s[:j], n) for j in range(N)), np.zeros((n, n)))
    A1 = None
    if all(d is not None for d in Dfs_opt):
        A1 = sum((_prod(S0s[j + 1:], n) @ (S1s[j] + Ls[j] * S0s[j] @ Dfs[j]) @ _prod(S0s[:j], n)
                  for j in range(N)), np.zeros((n, n)))
    return _CycleSeries(S0=_prod(S0s, n), S1=S1, DRbar=_prod([r.DRbar for r in reports], n), A1=A1,
                        periods=tuple(Ls), Dfs=tuple(Dfs))


def _conditions_vi(steps: Sequence[_ModeStep], ser: _CycleSeries) -> list[Condition]:
    """Def. 1(vi) for the product S0 = S0_N ... S0_1 and the first-order term A1."""
    S0, A1 = ser.S0, ser.A1
    ok_a, smin, tol_a = stability.invertibility(S0)
    # footnote to eq. (7) (DRtaylor) per mode: each S0_i constant in x2 makes the product constant
    def variation(r: AveragingReport) -> float:
        return float(r.condition("vi_a").values.get("S0_variation", math.nan))
    const = all(variation(s.report) <= 1e-6 for s in steps)
    const_detail = "; ".join(
        f"mode {s.mode.name}: S0_{s.mode.name} = {_fmt_mat(s.report.S0)}, variation in x2 "
        f"{_fmt(variation(s.report))}" for s in steps)
    conds = [Condition("vi_a", PASS if ok_a and const else FAIL,
                       f"S0 = S0_N ... S0_1 = {_fmt_mat(S0)}, sigma_min = {_fmt(smin)}; {const_detail}",
                       {"sigma_min": smin}, tol_a)]
    ok_b, alg, geo, tol_b = stability.unit_eigenvalue_blocks(S0)
    conds.append(Condition("vi_b", PASS if ok_b else FAIL,
                           f"eigenvalue 1 of S0: algebraic multiplicity {alg}, geometric {geo}",
                           {"algebraic": alg, "geometric": geo}, tol_b))
    if A1 is None:
        conds.append(Condition("vi_c", UNKNOWN, "Df_bar is not available in every mode"))
        return conds
    _, smin_c, _ = stability.invertibility(A1)
    tol_c = RTOL * max(1.0, float(np.linalg.norm(A1, 2)))
    ok_c = smin_c > tol_c
    conds.append(Condition("vi_c", PASS if ok_c else FAIL,
                           f"first-order term A1 = sum_j S0..(S1_j + L_j S0_j Df_bar_j)..S0 = {_fmt_mat(A1)}, "
                           f"sigma_min = {_fmt(smin_c)}" + ("" if ok_c else " (singular)"),
                           {"matrix": A1.tolist(), "sigma_min": smin_c}, tol_c))
    return conds


def _cycle_verdict(conditions: Sequence[Condition], ser: _CycleSeries, N: int, negdef: bool | None
                   ) -> tuple[Stability, str]:
    failure = def1_failure(conditions)
    if failure is not None:
        return failure
    if ser.A1 is None:
        return Stability.INCONCLUSIVE, "f_bar could not be computed in every mode"
    n = ser.S0.shape[0]
    v = stability.leading_order_verdict(ser.S0, ser.A1, np.zeros((n, n)), 0.0)
    reason = (f"{N} modes (Remark 'Multiple hybrid modes'): DP_bar = prod_i DR_bar_i (I + eps L_i "
              f"Df_bar_i) = S0 + eps A1 + O(eps^2); "
              + v.reason.replace("(W = S0^T S1 + x1* Df_bar)", "(W = S0^T A1)")
              .replace("A1 = S1 + x1* S0 Df_bar", "A1 as above"))
    if v.rule == "orthogonal" and negdef is not None:
        reason += certificate(negdef)
    return Stability(v.verdict), reason


def _per_mode_entry(s: _ModeStep) -> dict[str, Any]:
    r = s.report
    af = r.averaged_field
    return {
        "mode": s.mode.name, "guard": s.guard.name,
        "expr": None if af.expr is None else [sp.sstr(e) for e in af.expr],
        "method": af.method, "jacobian_at_fixed_point": _mat(af.jacobian_at_fixed_point),
        "phase_rate": None if af.phase_rate is None else sp.sstr(af.phase_rate),
        "phase_period": af.phase_period, "phase_start": af.phase_shift,
        "fixed_point": [s.x1, *s.x2.tolist()], "DRbar": _mat(r.DRbar), "S0": _mat(r.S0), "S1": _mat(r.S1),
    }


def _analyze_cycle(system: HybridSystem, *, true_map: bool | TrueMap = False) -> AveragingReport:
    """The cycle analysis of the module docstring, for a model with several modes."""
    avg = system.averaging
    assert avg is not None
    eps_val = float(system.params[avg.eps])
    n = len(avg.slow)
    x2s0 = _x2_star(system)
    steps = _mode_systems(system)
    N = len(steps)
    ser = _series(steps, n)
    conditions = (*_per_mode_conditions(steps), _condition_v_b(system, steps, x2s0), *_conditions_vi(steps, ser))
    DPbar = pred = W = Wp = eig_sym = negdef = None
    if ser.A1 is not None:
        DPbar = _prod([s.report.DRbar @ (np.eye(n) + eps_val * ser.periods[i] * ser.Dfs[i])
                       for i, s in enumerate(steps)], n)
        pred = np.linalg.eigvals(DPbar)
        W = ser.S0.T @ ser.A1
        Wp = ser.S0 @ ser.A1
        negdef, eig_sym, _ = stability.negative_definite(W)
    ortho, _, _ = stability.is_orthogonal(ser.S0)
    verdict, reason = _cycle_verdict(conditions, ser, N, negdef)
    true_eig, gap = true_eigenvalues(system, x2s0, pred, true_map, pred is not None)
    return AveragingReport(
        model=system.name, params=MappingProxyType(dict(system.params)), eps=eps_val,
        guard=" -> ".join(s.guard.name for s in steps), conditions=conditions,
        averageable=all(c.status == ConditionStatus.PASS for c in conditions),
        averaged_field=AveragedField(expr=None, method="per mode (see modes)", jacobian_at_fixed_point=None,
                                     jacobian_expr=None, phase_rate=None, phase_period=float(sum(ser.periods)),
                                     phase_shift=0.0, modes=tuple(_per_mode_entry(s) for s in steps)),
        DRbar=ser.DRbar, S0=ser.S0, S1=ser.S1, DPbar=DPbar, predicted_eigenvalues=pred,
        orthogonal_reset=OrthogonalReset(applies=bool(ortho), W=W, W_expr=None, negative_definite=negdef,
                                         W_printed=Wp, eig_sym=eig_sym),
        verdict=verdict, reason=reason,
        taylor_method="per mode: " + ", ".join(s.report.taylor_method for s in steps),
        notes=(f"cycle of {N} modes: " + " -> ".join(s.mode.name for s in steps)
               + "; x* lies on the guard leaving the first mode",),
        true_eigenvalues=true_eig, gap=gap)
