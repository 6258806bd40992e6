"""Def. 1's hypotheses for one mode and one guard, one function per condition.

Each function takes the symbolic core, its numeric form at the parameter values and the nominal
point (:class:`Nominal`), and returns a :class:`~hybavg.averaging.results.Condition` (or, for (iii)
and (vi), a small record that also carries the numbers the later steps need). A condition that
cannot be evaluated is ``unknown`` with the reason, never an exception.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy as sp

from .. import _symbolic as sym
from .. import stability
from ..errors import AnalysisError
from .core import AveragedFieldSym, GuardPieces, NormalForm, _Core, _GuardSym, _normal_form_sym
from .numerics import _fbar_numeric, _lam, _mat_value, _Num, _sample_phase_rate
from .results import Condition, ConditionStatus, _fmt, _fmt_mat

PASS, FAIL, UNKNOWN = ConditionStatus.PASS, ConditionStatus.FAIL, ConditionStatus.UNKNOWN
RTOL = 1e-9            # relative tolerance of the numeric condition tests


@dataclass(frozen=True, eq=False)
class Nominal:
    """x* and the nominal orbit at the parameter values: x1*, x2*, the phase shift c and period L."""

    eps: float
    x1s: float
    x2s: np.ndarray
    xs: np.ndarray
    shift: float              # c = pi_1 R (0 unless the reset shifts the phase)
    period: float             # L = x1* - c
    period_expr: sp.Expr

    @property
    def n(self) -> int:
        return len(self.x2s)


def nominal(core: _Core, num: _Num, gs: GuardPieces, eps: float) -> Nominal:
    """The numbers of x* and of the phase period at the parameter values of ``num``."""
    x1s = num.value(core.x1s)
    x2s = np.array([num.value(v) for v in core.x2s])
    shift = num.value(gs.shift)  # 0 when pi_1 R depends on the state
    return Nominal(eps=eps, x1s=x1s, x2s=x2s, xs=num.point(x1s, x2s), shift=shift, period=x1s - shift,
                   period_expr=core.x1s - gs.shift)


# ---------------------------------------------------------------------------------------------- (ii)
def condition_ii(core: _Core, num: _Num, nom: Nominal) -> Condition:
    """Def. 1(ii): at eps = 0 the slow field vanishes and the phase rate is a positive constant."""
    nf = _normal_form_sym(core)
    if nf.omega_state_dependent:
        return Condition("ii", FAIL, f"phase rate at eps = 0 is {sp.sstr(core.omega)}, which depends on "
                         f"the state ({', '.join(nf.omega_state_dependent)}): Def. 1(ii) needs a "
                         "constant nominal phase rate", {"phase_rate": sp.sstr(core.omega)})
    bad = _normal_form_offenders(core, num, nom, nf)
    omega_val = None
    try:
        omega_val = num.value(core.omega)
    except (AnalysisError, TypeError, ValueError) as exc:
        bad.append(f"phase rate {sp.sstr(core.omega)} cannot be evaluated ({exc})")
    if omega_val is not None and not omega_val > 0:
        bad.append(f"nominal phase rate omega = {sp.sstr(core.omega)} = {_fmt(omega_val)} is not positive")
    if bad:
        return Condition("ii", FAIL, "not in Def. 1(ii)'s normal form: at eps = 0 the slow field "
                         "must vanish and the phase rate be a positive constant; offending term(s): "
                         + "; ".join(bad), {"phase_rate": sp.sstr(core.omega)})
    how = ("already in normal form (omega = 1)" if core.omega == 1 else
           f"F|_(eps=0) = ({sp.sstr(core.omega)}, 0) with constant omega = {_fmt(omega_val or 0.0)}; F divided "
           "by omega to reach phase time (Def. 1(ii), docs/paper-notes.md#2): f_bar is per unit phase")
    return Condition("ii", PASS, how, {"phase_rate": sp.sstr(core.omega), "phase_rate_value": omega_val})


def _normal_form_offenders(core: _Core, num: _Num, nom: Nominal, nf: NormalForm) -> list[str]:
    """Slow fields that do not vanish at eps = 0 (symbolically, or sampled where SymPy cannot decide)."""
    bad = []
    undecided = []
    for name, e0, z in nf.slow_at_eps0:
        if z is False:
            bad.append(f"d{name}/dt = {sp.sstr(e0)}")
        elif z is None:
            undecided.append((name, e0))
    x2s = nom.x2s
    for name, e0 in undecided:
        f0 = _lam([core.X], e0.xreplace(num.p))
        samples = [abs(float(f0(num.point(s, x2s * (1 + d) + d))))
                   for s in np.linspace(nom.shift, nom.x1s, 9) for d in (0.0, 0.01)]
        if max(samples) > RTOL * max(1.0, float(np.max(np.abs(x2s)))):
            bad.append(f"d{name}/dt = {sp.sstr(e0)} (|value| up to {max(samples):.3g})")
    bad += nf.singular
    return bad


# ----------------------------------------------------------------------------------------------- (i)
def condition_i(core: _Core, num: _Num, g: _GuardSym, nom: Nominal) -> Condition:
    """Def. 1(i): the domain holds the nominal orbit (finite flow, positive phase rate, x* in the region)."""
    try:
        mn, finite = _sample_phase_rate(num, core, nom.shift, nom.x1s, nom.x2s)
        in_reg = num.in_region(nom.xs)
    except (ArithmeticError, ValueError, TypeError) as exc:
        return Condition("i", UNKNOWN, f"could not evaluate the flow on the nominal orbit: {exc}")
    L = nom.period
    problems = []
    if not L > 0:
        problems.append(f"phase period x1* - pi_1 R = {_fmt(L)} is not positive")
    if not finite:
        problems.append("the flow is not finite somewhere on the nominal orbit")
    if not mn > 0:
        problems.append(f"the phase rate is not positive on the nominal orbit at eps = {_fmt(nom.eps)} "
                        f"(min {_fmt(mn)}; docs/paper-notes.md#6)")
    if not in_reg:
        problems.append(f"x* is outside the region of guard {g.name!r}")
    vals: dict[str, Any] = {"phase_period": L, "min_phase_rate": mn, "x_star_in_guard_region": in_reg}
    if problems:
        return Condition("i", FAIL, "; ".join(problems), vals, 0.0)
    return Condition("i", PASS, f"nominal orbit (x1, x2*), x1 in [{_fmt(nom.shift)}, {_fmt(nom.x1s)}]: flow "
                     f"finite, phase rate positive (min {_fmt(mn)} at eps = {_fmt(nom.eps)}), x* in "
                     f"the region of guard {g.name!r}", vals, 0.0)


# --------------------------------------------------------------------------------------------- (iii)
@dataclass(frozen=True, eq=False)
class AveragedFieldValue:
    """f_bar at the parameter values: closed form (or None), Df_bar(x2*), method, Def. 1(iii)."""

    expr: tuple[sp.Expr, ...] | None
    Df: np.ndarray | None
    method: str
    condition: Condition
    notes: tuple[str, ...] = ()


@dataclass(eq=False)
class _FbarSoFar:
    """What the f_bar step has computed when an evaluation fails (kept, as the report shows it)."""

    expr: tuple[sp.Expr, ...] | None
    method: str
    Df: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)


def condition_iii(core: _Core, num: _Num, fb: AveragedFieldSym, nom: Nominal, nf_ok: bool) -> AveragedFieldValue:
    """Def. 1(iii): f_bar(x2*) = 0, the closed form cross-checked against quadrature."""
    if not (nf_ok and fb.integrand is not None):
        return AveragedFieldValue(None if not nf_ok else fb.expr,
                                  None, "not computed (Def. 1(ii) fails)" if not nf_ok else fb.method,
                                  Condition("iii", UNKNOWN, "f_bar not computed because Def. 1(ii) fails"))
    so_far = _FbarSoFar(fb.expr, fb.method)
    try:
        cond = _averaged_field_condition(core, num, fb, nom, so_far)
    except (ArithmeticError, ValueError, TypeError, AnalysisError) as exc:
        cond = Condition("iii", UNKNOWN, f"could not evaluate f_bar: {exc}")
    return AveragedFieldValue(so_far.expr, so_far.Df, so_far.method, cond, tuple(so_far.notes))


def _averaged_field_condition(core: _Core, num: _Num, fb: AveragedFieldSym, nom: Nominal,
                              so_far: _FbarSoFar) -> Condition:
    assert fb.integrand is not None
    x2s = nom.x2s
    fq, Dq = _fbar_numeric(num, core, fb.integrand, x2s, nom.shift, nom.x1s)
    at_x2s = dict(zip(core.slow_syms, core.x2s, strict=True))
    if so_far.expr is not None:
        assert fb.Df_expr is not None
        Df = so_far.Df = _mat_value(num, fb.Df_expr)
        fbar_at = np.array([num.value(e.xreplace(at_x2s)) for e in so_far.expr])
        # cross-check the closed form against quadrature
        scale = max(1.0, float(np.max(np.abs(fq))), float(np.max(np.abs(Dq))) * max(1.0, float(
            np.max(np.abs(x2s)))))
        if (not np.allclose(Df, Dq, rtol=1e-7, atol=1e-9 * scale)
                or not np.allclose(fbar_at, fq, rtol=1e-7, atol=1e-9 * scale)):
            so_far.notes.append(f"closed-form f_bar disagrees with quadrature (Df_bar {Df.tolist()} vs "
                                f"{Dq.tolist()}); the quadrature value is used")
            Df, fbar_at, so_far.expr = Dq, fq, None
            so_far.Df = Df
            so_far.method = "quadrature (closed form rejected by the numerical cross-check)"
    else:
        Df, fbar_at = Dq, fq
        so_far.Df = Df
    fbar_tol = RTOL * max(1.0, float(np.linalg.norm(Df)) * max(1.0, float(np.linalg.norm(x2s))))
    zero_sym = None
    if so_far.expr is not None:
        zero_sym = all(sym.is_zero(e.xreplace(at_x2s)) for e in so_far.expr)
    ok = bool(np.all(np.abs(fbar_at) <= fbar_tol))
    how = " (0 symbolically)" if zero_sym else ""
    return Condition("iii", PASS if ok else FAIL,
                     f"f_bar(x2*) = {_fmt_mat(fbar_at)}{how}; Df_bar(x2*) = {_fmt_mat(Df)}; "
                     f"method: {so_far.method}", {"f_bar_at_fixed_point": fbar_at.tolist(), "Df_bar": Df.tolist()},
                     fbar_tol)


# ---------------------------------------------------------------------------------------------- (iv)
def condition_iv(core: _Core, num: _Num, g: _GuardSym, gs: GuardPieces, nom: Nominal) -> Condition:
    """Def. 1(iv): x* on the guard, D1 gamma(x*) != 0, crossed transversally in the guard's direction."""
    xs = nom.xs
    try:
        gx = num.gamma(xs)
        Dgx = num.Dgamma(xs)
        Fx = num.F(xs)
        in_region = num.in_region(xs)
    except (ArithmeticError, ValueError, TypeError) as exc:
        return Condition("iv", UNKNOWN, f"could not evaluate the guard at x*: {exc}")
    DgF = float(Dgx @ Fx)
    gtol = RTOL * max(1.0, float(np.linalg.norm(Dgx)) * max(1.0, float(np.linalg.norm(xs))))
    d1 = float(Dgx[core.ip])
    probs = []
    if abs(gx) > gtol:
        probs.append(f"x* is not on the guard: gamma(x*) = {_fmt(gx)}")
    if abs(d1) <= gtol:
        probs.append(f"D1 gamma(x*) = {_fmt(d1)} vanishes")
    if abs(DgF) <= gtol:
        probs.append(f"the flow is tangent to the guard at x* (D gamma . F = {_fmt(DgF)})")
    elif num.direction and np.sign(DgF) != num.direction:
        probs.append(f"the flow crosses the guard {'falling' if DgF < 0 else 'rising'} at x*, but the "
                     f"guard fires on {g.direction} crossings")
    if not in_region:
        probs.append("x* is outside the guard's 'where' region")
    vals = {"gamma_at_x_star": gx, "D1_gamma": d1, "Dgamma_dot_F": DgF,
            "symbolic_gamma_at_x_star": sp.sstr(gs.gamma_at_xs)}
    on = (f"gamma(x*) = 0 symbolically (numerical residual {_fmt(gx)})" if gs.gamma_at_xs == 0
          else f"gamma(x*) = {_fmt(gx)}")
    return Condition("iv", FAIL if probs else PASS,
                     "; ".join(probs) if probs else
                     on + f", D1 gamma(x*) = {_fmt(d1)} != 0, D gamma . F = {_fmt(DgF)} (guard {g.name!r})",
                     vals, gtol)


# ----------------------------------------------------------------------------------------- (v)(a), (b)
def condition_v_a(core: _Core, gs: GuardPieces, nom: Nominal) -> Condition:
    """Def. 1(v)(a): pi_1 R = 0 on the guard, or a constant c (a phase shift, footnote)."""
    r = gs.reset
    assert r is not None
    if r.R1_state_dependent:
        return Condition("v_a", FAIL, f"pi_1 R = {sp.sstr(r.R1)} depends on the state; the "
                         "footnote's remedy (augment R with a flow-to-event map) is not automated",
                         {"pi1_R": sp.sstr(r.R1)})
    if r.R1 == 0 and r.R1_on_guard:
        return Condition("v_a", PASS, f"pi_1 R = {sp.sstr(r.R1_given)} is 0 on the guard "
                         f"(gamma = 0 solved for {core.system.states[core.ip]}; Def. 1(v)(a) is decided "
                         "on G)", {"pi1_R": sp.sstr(r.R1_given), "on_guard": "0"})
    if r.R1 == 0:
        return Condition("v_a", PASS, "pi_1 R = 0 identically", {"pi1_R": "0"})
    return Condition("v_a", PASS, f"pi_1 R = {sp.sstr(r.R1)} = {_fmt(nom.shift)} is a non-zero "
                     "constant: the phase is shifted by it (footnote to Def. 1(v)(a)); the period is "
                     f"x1* - pi_1 R = {_fmt(nom.period)}", {"pi1_R": sp.sstr(r.R1), "shift": nom.shift})


def condition_v_b(core: _Core, num: _Num, gs: GuardPieces, nom: Nominal) -> Condition:
    """Def. 1(v)(b): pi_2 R(x*) = x2*."""
    x2s = nom.x2s
    try:
        Rx = num.R(nom.xs)[list(core.islow)]
    except (ArithmeticError, ValueError, TypeError) as exc:
        return Condition("v_b", UNKNOWN, f"could not evaluate the reset at x*: {exc}")
    rtol_v = RTOL * max(1.0, float(np.linalg.norm(x2s)))
    diff = float(np.max(np.abs(Rx - x2s))) if nom.n else 0.0
    exact = gs.reset is not None and all(d == 0 for d in gs.reset.R2_at_xs_minus_x2s)
    return Condition("v_b", PASS if diff <= rtol_v else FAIL,
                     f"pi_2 R(x*) - x2* = {_fmt_mat(Rx - x2s)}{' (0 symbolically)' if exact else ''}",
                     {"pi2_R_at_x_star": Rx.tolist(), "x2_star": x2s.tolist()}, rtol_v)


# ---------------------------------------------------------------------------------------------- (vi)
@dataclass(frozen=True, eq=False)
class Taylor:
    """DR_bar(x2*) and its eps-series S0 + eps S1 (eq. (7) (DRtaylor)) at the parameter values."""

    DRbar: np.ndarray
    S0: np.ndarray
    S1: np.ndarray
    method: str
    DRbar_expr: sp.Matrix | None = None
    S0_expr: sp.Matrix | None = None
    S1_expr: sp.Matrix | None = None
    S0_constant: tuple[bool, str, float] | None = None   # footnote to DRtaylor, when decided already
    S1_error: float | None = None                        # error estimate of S1 (numeric reset only)

    @property
    def finite(self) -> bool:
        return bool(np.all(np.isfinite(self.DRbar)) and np.all(np.isfinite(self.S0))
                    and np.all(np.isfinite(self.S1)))


def conditions_vi(taylor: Taylor, Df: np.ndarray | None, L: float,
                  s0_constancy: tuple[bool, str, float]) -> tuple[Condition, Condition, Condition]:
    """Def. 1(vi)(a)-(c): S0 invertible and constant in x2, unit eigenvalues semisimple, A1 invertible."""
    S0, S1 = taylor.S0, taylor.S1
    ok_a, smin, tol_a = stability.invertibility(S0)
    s0_const, s0_detail, s0_var = s0_constancy
    det_a = f"sigma_min(S0) = {_fmt(smin)} (S0 = {_fmt_mat(S0)}); {s0_detail}"
    vi_a = Condition("vi_a", PASS if ok_a and s0_const else FAIL, det_a,
                     {"sigma_min": smin, "S0_variation": s0_var}, tol_a)
    ok_b, alg, geo, tol_b = stability.unit_eigenvalue_blocks(S0)
    vi_b = Condition("vi_b", PASS if ok_b else FAIL,
                     f"eigenvalue 1 of S0: algebraic multiplicity {alg}, geometric {geo}"
                     + ("" if ok_b else " (a non-diagonal Jordan block)"),
                     {"algebraic": alg, "geometric": geo}, tol_b)
    if Df is None:
        return vi_a, vi_b, Condition("vi_c", UNKNOWN, "Df_bar is not available")
    A1 = S1 + L * S0 @ Df
    _, smin_c, _ = stability.invertibility(A1)
    tol_c = RTOL * max(1.0, float(np.linalg.norm(S1, 2)), abs(L) * float(np.linalg.norm(Df, 2)))
    ok_c = smin_c > tol_c
    vi_c = Condition("vi_c", PASS if ok_c else FAIL,
                     f"S1 + x1* S0 Df_bar = {_fmt_mat(A1)}, sigma_min = {_fmt(smin_c)}"
                     + ("" if ok_c else " (singular: the rank condition fails)"),
                     {"matrix": A1.tolist(), "sigma_min": smin_c}, tol_c)
    return vi_a, vi_b, vi_c


def not_finite_vi(taylor: Taylor) -> tuple[Condition, Condition, Condition]:
    """Def. 1(vi) cannot be decided: DR_bar, S0 or S1 is not finite."""
    why = (f"DR_bar(x2*) = {_fmt_mat(taylor.DRbar)}, S0 = {_fmt_mat(taylor.S0)}, S1 = {_fmt_mat(taylor.S1)} "
           "are not all finite (eq. (4) (npDRgeneral) needs D gamma . F != 0 and a reset that is differentiable at x*)")
    return tuple(Condition(cid, UNKNOWN, why) for cid in ("vi_a", "vi_b", "vi_c"))  # type: ignore[return-value]


def finite_or_none(m: np.ndarray | None) -> np.ndarray | None:
    """``m`` when every entry is finite, else None."""
    return m if m is not None and np.all(np.isfinite(m)) else None


__all__ = ["RTOL", "AveragedFieldValue", "Nominal", "Taylor", "condition_i", "condition_ii", "condition_iii",
           "condition_iv", "condition_v_a", "condition_v_b", "conditions_vi", "finite_or_none", "nominal",
           "not_finite_vi"]
