"""The single-mode analysis: Def. 1 checked condition by condition, Thm. 1's prediction, Cor. 1.

:func:`_analyze_one` only calls named steps: the nominal point, one function per Def. 1 condition
(:mod:`hybavg.averaging.conditions`), the reset's eps-series, Thm. 1's DP_bar, Cor. 1's W, and the
verdict / true-map step it shares with the cycle analysis (:mod:`hybavg.averaging.verdict`).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np

from .. import _symbolic as sym
from .. import stability
from ..model import HybridSystem
from .conditions import (
    AveragedFieldValue,
    Nominal,
    Taylor,
    condition_i,
    condition_ii,
    condition_iii,
    condition_iv,
    condition_v_a,
    condition_v_b,
    conditions_vi,
    finite_or_none,
    nominal,
    not_finite_vi,
)
from .core import GuardPieces, _Core, _guard_sym
from .numeric_reset import numeric_taylor
from .numerics import COMPLEX_STEP, _complex_step, _mat_value, _Num, _S0_constancy, _setup
from .results import (
    AveragedField,
    AveragingReport,
    Condition,
    ConditionStatus,
    OrthogonalReset,
    Stability,
    _fmt,
)
from .truemap import TrueMap
from .verdict import certificate, def1_failure, true_eigenvalues

if TYPE_CHECKING:
    from .folded import NumericReset


def _analyze_one(model: HybridSystem | str, eps: float | None, guard: str | None,
                 true_map: bool | TrueMap, reset: NumericReset | None = None) -> AveragingReport:
    system, core, g, num, note = _setup(model, eps, guard, reset)
    gs = _guard_sym(core, g, numeric_shift=None if reset is None else reset.phase)
    notes: list[str] = [note] if note else []
    if g.synthetic:
        notes.append("no guard: classical case, phase on the circle [0, x1*]/(0 ~ x1*), R_bar = id "
                     "(Remark 'Relation to classical averaging')")
    nom = nominal(core, num, gs, float(system.params[system.averaging.eps]))  # type: ignore[union-attr]
    c_ii = condition_ii(core, num, nom)
    nf_ok = c_ii.status == ConditionStatus.PASS
    c_i = condition_i(core, num, g, nom)
    fv = condition_iii(core, num, gs.fbar, nom, nf_ok)
    notes += fv.notes
    c_iv = condition_iv(core, num, g, gs, nom)
    if reset is None:
        c_va = condition_v_a(core, gs, nom)
        c_vb = condition_v_b(core, num, gs, nom)
        taylor = reset_taylor(core, gs, num)
    else:
        c_vb = condition_v_b(core, num, gs, nom)
        taylor, c_va = numeric_taylor(core, g, gs, system, reset, nom)
        notes.append(f"the reset is numeric ({reset.description}): DR_bar by eq. (4) (npDRgeneral) with its "
                     f"Jacobian, S1 by central differences in eps (estimated error {taylor.S1_error:.1e})")
    Df = finite_or_none(fv.Df)
    vi = (conditions_vi(taylor, Df, nom.period, _s0_constancy(core, gs, num, nom, taylor))
          if taylor.finite else not_finite_vi(taylor))
    conditions = (c_i, c_ii, fv.condition, c_iv, c_va, c_vb, *vi)
    DPbar, pred = _thm1(taylor, Df, nom)
    orth = _cor1(core, gs, taylor, Df, nom, fv)
    verdict, reason = _verdict(conditions, taylor, Df, nom, orth)
    true_eig, gap = true_eigenvalues(system, nom.x2s, pred, true_map, Df is not None)
    return AveragingReport(
        model=system.name, params=MappingProxyType(dict(system.params)), eps=nom.eps, guard=g.name,
        conditions=conditions, averageable=all(c.status == ConditionStatus.PASS for c in conditions),
        averaged_field=AveragedField(expr=core.to_model(fv.expr), method=fv.method, jacobian_at_fixed_point=Df,
                                     jacobian_expr=core.to_model(gs.fbar.Df_expr) if fv.expr is not None
                                     else None,
                                     phase_rate=core.to_model(core.omega) if nf_ok else None,
                                     phase_period=nom.period, phase_shift=nom.shift),
        DRbar=taylor.DRbar, S0=taylor.S0, S1=taylor.S1, DPbar=DPbar, predicted_eigenvalues=pred,
        orthogonal_reset=orth, verdict=verdict, reason=reason, DRbar_expr=core.to_model(taylor.DRbar_expr),
        S0_expr=core.to_model(taylor.S0_expr), S1_expr=core.to_model(taylor.S1_expr),
        taylor_method=taylor.method, notes=tuple(notes), true_eigenvalues=true_eig, gap=gap,
        S1_error=taylor.S1_error)


def reset_taylor(core: _Core, gs: GuardPieces, num: _Num) -> Taylor:
    """DR_bar(x2*) (eq. (4) (npDRgeneral)) and S0, S1 (eq. (7) (DRtaylor)): the closed forms at the parameter
    values, or S0, S1 by a complex step in eps where the closed-form series is not finite."""
    r = gs.reset
    assert r is not None
    DRbar = _mat_value(num, r.DRbar)
    if r.S0 is not None and r.S1 is not None:
        return Taylor(DRbar, _mat_value(num, r.S0), _mat_value(num, r.S1),
                      "symbolic (eps-series of eq. (4) (npDRgeneral))", r.DRbar, r.S0, r.S1)
    S0, S1 = _complex_step(core, gs, num)
    return Taylor(DRbar, S0, S1, f"numeric (complex step in eps, h = {COMPLEX_STEP:g})", r.DRbar, None, None)


def _s0_constancy(core: _Core, gs: GuardPieces, num: _Num, nom: Nominal, taylor: Taylor
                  ) -> tuple[bool, str, float]:
    if taylor.S0_constant is not None:
        return taylor.S0_constant
    return _S0_constancy(core, gs, num, nom.x1s, nom.x2s, taylor.S0)


def _thm1(taylor: Taylor, Df: np.ndarray | None, nom: Nominal) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Thm. 1: DP_bar = DR_bar(x2*) (I + eps L Df_bar(x2*)) at the model's eps, and its eigenvalues."""
    if Df is None or not taylor.finite:
        return None, None
    DPbar = taylor.DRbar @ (np.eye(nom.n) + nom.eps * nom.period * Df)
    return DPbar, np.linalg.eigvals(DPbar)


def _cor1(core: _Core, gs: GuardPieces, taylor: Taylor, Df: np.ndarray | None, nom: Nominal,
          fv: AveragedFieldValue) -> OrthogonalReset:
    """Cor. 1: S0 orthogonal?, W = S0^T S1 + L Df_bar (closed form where every piece has one)."""
    finite = taylor.finite
    ortho = stability.is_orthogonal(taylor.S0)[0] if finite else False
    W = Wp = eig_sym = None
    negdef = None
    W_expr = None
    if Df is not None and finite:
        L = nom.period
        W = stability.W_matrix(taylor.S0, taylor.S1, Df, L)
        Wp = stability.W_printed(taylor.S0, taylor.S1, Df, L)
        negdef, eig_sym, _ = stability.negative_definite(W)
        if taylor.S0_expr is not None and taylor.S1_expr is not None and gs.fbar.Df_expr is not None \
                and fv.expr is not None:
            W_expr = sym.simplify_matrix(taylor.S0_expr.T * taylor.S1_expr + nom.period_expr * gs.fbar.Df_expr)
    return OrthogonalReset(applies=bool(ortho), W=W, W_expr=core.to_model(W_expr), negative_definite=negdef,
                           W_printed=Wp, eig_sym=eig_sym)


def _verdict(conditions: tuple[Condition, ...], taylor: Taylor, Df: np.ndarray | None, nom: Nominal,
             orth: OrthogonalReset) -> tuple[Stability, str]:
    """The leading-order verdict (:func:`hybavg.stability.leading_order_verdict`) when Def. 1 holds."""
    failure = def1_failure(conditions)
    if failure is not None:
        return failure
    if Df is None:
        return Stability.INCONCLUSIVE, "f_bar could not be computed"
    if not taylor.finite:
        return Stability.INCONCLUSIVE, "DR_bar, S0 or S1 is not finite at x*"
    v = stability.leading_order_verdict(taylor.S0, taylor.S1, Df, nom.period)
    reason = v.reason
    if v.rule == "orthogonal" and orth.negative_definite is not None:
        reason += (certificate(orth.negative_definite) + " "
                   f"(eigenvalues {', '.join(_fmt(x) for x in np.asarray(orth.eig_sym))})")
    unknown = [c for c in conditions if c.status == ConditionStatus.UNKNOWN]
    if unknown:
        reason += (". Provided Def. 1 " + ", ".join(c.id for c in unknown)
                   + " holds (could not be checked)")
    return Stability(v.verdict), reason
