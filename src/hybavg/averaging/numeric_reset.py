r"""DR_bar, S0, S1 and Def. 1(v)(a) for a reset given numerically (:class:`~.folded.NumericReset`).

**DR_bar(x2*)** is eq. (4) (npDRgeneral) with the numeric Jacobian DR(x*) of the reset at the given eps:

    DR_bar = pi_2 (D_2 R - (DR F)(D_2 gamma) / (D gamma . F)),

F and gamma (symbolic) evaluated at x* and eps. x* lies on the guard for every eps (Def. 1(iv)), so
this is exact in eps and only DR carries the integration error.

**S0** = DR_bar at eps = 0 (eq. (7) (DRtaylor)).

**S1** = d/d eps DR_bar at eps = 0, by central differences with one Richardson step:
D(h) = (DR_bar(h) - DR_bar(-h)) / (2h) = S1 + c h^2 + O(h^4), so
S1 = (4 D(h/2) - D(h)) / 3 + O(h^4). The error estimate is |D(h/2) - D(h)| / 3 (the size of the h^2
term at h/2, which bounds the extrapolated value's truncation error for smooth DR_bar) plus the
round-off 2 delta |DR_bar| / h, delta the relative accuracy of DR (the integration tolerance).
The callable must accept eps in [-h, h] (a numerical device; the model itself needs eps >= 0).

**S0 constant in x2** (footnote to eq. (7) (DRtaylor)) and **pi_1 R constant on the guard** (Def.
1(v)(a)): sampled at the eps = 0 guard points (s(x2), x2), x2 = x2* +- delta e_j, where
S0(x2) = pi_2 (D_2 R_0 - D_1 R_0 D_2 gamma_0 / D_1 gamma_0) (the eps = 0 flow is omega e_1).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import sympy as sp

from ..errors import AnalysisError
from ..model import HybridSystem
from .conditions import FAIL, PASS, UNKNOWN, Nominal, Taylor
from .core import GuardPieces, _Core, _GuardSym
from .folded import NumericReset
from .numerics import _lam
from .results import Condition, _fmt, _fmt_mat

PHASE_TOL = 1e-8        # |pi_1 R - c| allowed for a numerically evaluated reset (relative to max(1, |x1*|))
S0_VARIATION_TOL = 1e-6  # |dS0/dx2| allowed (as for a symbolic reset whose S0 is sampled)


@dataclass(frozen=True, eq=False)
class _Pieces:
    """F and D gamma over (x, eps) with the other parameters substituted; gamma at eps = 0."""

    F: Callable[..., object]
    Dg: Callable[..., object]
    gamma0: Callable[..., object]
    params: dict[str, float]
    eps_name: str


def _pieces(core: _Core, g: _GuardSym, gs: GuardPieces, system: HybridSystem) -> _Pieces:
    eps_name = system.averaging.eps  # type: ignore[union-attr]
    p = {core.psyms[k]: sp.Float(v, 17) for k, v in system.params.items() if k != eps_name}
    X = core.X
    Dg = sp.Matrix([g.expr]).jacobian(sp.Matrix(X))
    return _Pieces(F=_lam([X, core.eps], core.F.xreplace(p)), Dg=_lam([X, core.eps], Dg.xreplace(p)),
                   gamma0=_lam([X], gs.gamma0.xreplace(p)), params=dict(system.params), eps_name=eps_name)


def _reset_at(reset: NumericReset, pc: _Pieces, x: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    value, jac = reset.evaluate(np.asarray(x, dtype=float), {**pc.params, pc.eps_name: float(eps)})
    n1 = len(x)
    R = np.asarray(value, dtype=float).reshape(-1)
    DR = np.asarray(jac, dtype=float).reshape(n1, n1)
    if R.shape != (n1,) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(DR))):
        raise AnalysisError(f"the numeric reset ({reset.description}) gave a non-finite value at x = "
                            f"{[float(v) for v in x]}, eps = {eps:g}")
    return R, DR


def _drbar(core: _Core, pc: _Pieces, reset: NumericReset, xs: np.ndarray, eps: float) -> np.ndarray:
    """eq. (4) (npDRgeneral) at x*, with the numeric DR(x*) at ``eps``."""
    islow = list(core.islow)
    F = np.asarray(pc.F(xs, eps), dtype=float).reshape(-1)
    Dg = np.asarray(pc.Dg(xs, eps), dtype=float).reshape(-1)
    _, DR = _reset_at(reset, pc, xs, eps)
    DR2 = DR[islow, :]
    return DR2[:, islow] - np.outer(DR2 @ F, Dg[islow]) / float(Dg @ F)


def numeric_taylor(core: _Core, g: _GuardSym, gs: GuardPieces, system: HybridSystem, reset: NumericReset,
                   nom: Nominal) -> tuple[Taylor, Condition]:
    """DR_bar(x2*) at the model's eps, S0 and S1 with its error estimate, and Def. 1(v)(a)."""
    pc = _pieces(core, g, gs, system)
    xs = nom.xs
    h = float(reset.eps_step)
    DRbar = _drbar(core, pc, reset, xs, nom.eps)
    S0 = _drbar(core, pc, reset, xs, 0.0)
    Dh = (_drbar(core, pc, reset, xs, h) - _drbar(core, pc, reset, xs, -h)) / (2 * h)
    Dh2 = (_drbar(core, pc, reset, xs, h / 2) - _drbar(core, pc, reset, xs, -h / 2)) / h
    S1 = (4 * Dh2 - Dh) / 3
    err = float(np.max(np.abs(Dh2 - Dh))) / 3 + 2 * reset.accuracy * max(1.0, float(np.max(np.abs(S0)))) / h
    samples = _guard_samples(core, pc, reset, nom)
    method = (f"numeric (reset Jacobian from {reset.description}; S0 = DR_bar at eps = 0, S1 by central "
              f"differences with one Richardson step, (4 D(h/2) - D(h))/3 with D(h) = (DR_bar(h) - DR_bar(-h))/(2h), "
              f"h = {h:g}; estimated error of S1 {err:.1e})")
    taylor = Taylor(DRbar, S0, S1, method, S0_constant=_s0_constancy(core, pc, samples, S0), S1_error=err)
    return taylor, _condition_v_a(core, reset, samples, nom)


@dataclass(frozen=True, eq=False)
class _Samples:
    """The reset at eps = 0 at x* and at guard points (s(x2), x2) near it, and the step delta."""

    points: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]   # (x, R(x), DR(x)); x* first
    delta: float
    problem: str = ""


def _guard_samples(core: _Core, pc: _Pieces, reset: NumericReset, nom: Nominal) -> _Samples:
    from scipy.optimize import brentq

    x2s, x1s = nom.x2s, nom.x1s
    delta = 1e-3 * max(1.0, float(np.linalg.norm(x2s)))
    width = 0.05 * max(abs(x1s), 1.0)
    pts = [(nom.xs, *_reset_at(reset, pc, nom.xs, 0.0))]
    for j in range(nom.n):
        for sgn in (1.0, -1.0):
            x2 = x2s.copy()
            x2[j] += sgn * delta

            def fn(s: float, x2: np.ndarray = x2) -> float:
                x = nom.xs.copy()
                x[core.ip] = s
                x[list(core.islow)] = x2
                return float(pc.gamma0(x))  # type: ignore[arg-type]
            if not fn(x1s - width) * fn(x1s + width) < 0:
                return _Samples(tuple(pts), delta, "could not locate the eps = 0 guard near x1*")
            x = nom.xs.copy()
            x[core.ip] = brentq(fn, x1s - width, x1s + width, xtol=1e-14)
            x[list(core.islow)] = x2
            pts.append((x, *_reset_at(reset, pc, x, 0.0)))
    return _Samples(tuple(pts), delta)


def _s0_at(core: _Core, pc: _Pieces, x: np.ndarray, DR: np.ndarray) -> np.ndarray:
    """S0 at a guard point: pi_2 (D_2 R_0 - D_1 R_0 D_2 gamma_0 / D_1 gamma_0)."""
    islow, ip = list(core.islow), core.ip
    Dg = np.asarray(pc.Dg(x, 0.0), dtype=float).reshape(-1)
    DR2 = DR[islow, :]
    return DR2[:, islow] - np.outer(DR2[:, ip], Dg[islow]) / Dg[ip]


def _s0_constancy(core: _Core, pc: _Pieces, samples: _Samples, S0: np.ndarray) -> tuple[bool, str, float]:
    if samples.problem:
        return False, f"{samples.problem} to check that S0 is constant", math.nan
    worst = 0.0
    for x, _, DR in samples.points[1:]:
        worst = max(worst, float(np.linalg.norm(_s0_at(core, pc, x, DR) - S0)) / samples.delta)
    ok = worst <= S0_VARIATION_TOL
    return ok, ("S0 does not depend on x2 (sampled with the numeric reset: |dS0/dx2| <= " + _fmt(worst) + ")"
                if ok else f"S0 varies with x2 (|dS0/dx2| ~ {_fmt(worst)}), against the footnote to eq. "
                "(DRtaylor)"), worst


def _condition_v_a(core: _Core, reset: NumericReset, samples: _Samples, nom: Nominal) -> Condition:
    """Def. 1(v)(a) for a numeric reset: pi_1 R = c at x* and at the sampled guard points."""
    c = nom.shift
    phases = [float(R[core.ip]) for _, R, _ in samples.points]
    dev = max(abs(p - c) for p in phases)
    tol = PHASE_TOL * max(1.0, abs(nom.x1s))
    vals = {"pi1_R": sp.sstr(reset.phase), "pi1_R_sampled": phases, "max_deviation": dev}
    if samples.problem:
        return Condition("v_a", UNKNOWN, f"{samples.problem}; pi_1 R(x*) = {_fmt(phases[0])}", vals, tol)
    ok = dev <= tol
    where = f"at x* and {len(phases) - 1} guard points near it (eps = 0)"
    if ok:
        shift = "" if c == 0 else (f": a non-zero constant, the phase is shifted by it (footnote to Def. "
                                   f"1(v)(a)); the period is x1* - pi_1 R = {_fmt(nom.period)}")
        return Condition("v_a", PASS, f"pi_1 R = {sp.sstr(reset.phase)} {where} (numeric reset, largest "
                         f"deviation {_fmt(dev)}){shift}", vals, tol)
    return Condition("v_a", FAIL, f"pi_1 R is not the constant {sp.sstr(reset.phase)} {where}: values "
                     f"{_fmt_mat(np.array(phases))}", vals, tol)


__all__ = ["numeric_taylor"]
