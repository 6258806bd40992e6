r"""The averaging analysis of De, Burden & Koditschek: Def. 1 checked, R_bar, S0/S1, Thm. 1, Cor. 1.

:func:`analyze` takes a :class:`~hybavg.model.HybridSystem` with averaging data and returns an
:class:`AveragingReport`; :func:`compare` sets Thm. 1's prediction against the true return map.

Conventions (each derived again here, not copied from the paper's printed formulas):

* **Phase time.** Def. 1(ii) wants F = e1 + eps [F1; F2]. A model may have a constant nominal phase
  rate omega, F|_{eps=0} = (omega, 0, ..., 0) with omega free of the state; the analysis divides F by
  omega (docs/paper-notes.md#2), so F2|_{eps=0} = (d/d eps F_slow)|_{eps=0} / omega and f_bar is an average per
  unit phase. (Dividing by omega does not change orbits, guards or resets, so R_bar and DR_bar are the
  same in real and phase time: eq. (npDRgeneral) is homogeneous of degree 0 in F.)
* **Averaged field**, eq. (AveragedSystem): f_bar(x2) = (1/x1*) \int_0^{x1*} F2(sigma, x2)|_{eps=0}
  dsigma, with x1* the phase period. When pi_1 R is a non-zero constant c (Def. 1(v)(a), footnote),
  the phase is shifted by c: the period is x1* - c and the integral runs over [c, x1*].
* **Time-to-event and R_bar**, eqs. (TTI), (vftRst): tau solves gamma(Phi(tau, (x1*, x2))) = 0 near
  tau = 0 (forward or backward: tau < 0 when the guard is crossed before the phase reaches x1*,
  docs/paper-notes.md#4); R_bar(x2) = pi_2 R(Phi(tau, (x1*, x2))).
* **DR_bar at x2***, eq. (npDRgeneral): differentiating gamma(Phi(tau(x), x)) = 0 at x* (tau = 0,
  D2 Phi = I, D1 Phi = F) gives D tau = -D gamma / (D gamma . F), hence
  DR_bar = pi_2 (D_2 R - (DR . F)(D_2 gamma) / (D gamma . F)), D_2 = derivative in x2, exact in eps
  because x* lies on the guard for every eps (Def. 1(iv)).
* **Taylor coefficients**, eq. (DRtaylor): S0 = DR_bar|_{eps=0}, S1 = d/d eps DR_bar|_{eps=0}. At
  eps = 0 the flow is omega e1, so for any x2 near x2* the reset point is (s(x2), x2) with
  gamma_0(s, x2) = 0 and S0(x2) = pi_2 (D_2 R_0 - D_1 R_0 D_2 gamma_0 / D_1 gamma_0); the footnote
  to eq. (DRtaylor) asks that this not depend on x2, which is checked.
* **Thm. 1**: DP_bar = DR_bar(x2*) (I + eps x1* Df_bar(x2*)).
* **Cor. 1**: W = S0^T S1 + x1* Df_bar (the proof's form, docs/paper-notes.md#3; the printed definition has
  S0 S1). See :mod:`hybavg.stability` for the verdict rules.
* **No guard**: a model with averaging data and no guard is the classical case (Remark "Relation to
  classical averaging"): the phase lives on the circle [0, x1*]/(0 ~ x1*), i.e. gamma = x1 - x1* and
  R = (0, x2), so R_bar = id, S0 = I, S1 = 0 and Thm. 1 reduces to classical averaging.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from . import _symbolic as sym
from . import stability
from .errors import (
    AnalysisError,
    GuardNotReachedError,
    NoAveragingDataError,
    ParameterError,
    UnsupportedModelError,
)
from .model import HybridSystem

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = [
    "AveragedField",
    "AveragingReport",
    "Comparison",
    "Condition",
    "OrthogonalReset",
    "analyze",
    "compare",
    "plot_comparison",
    "reduced_reset",
    "time_to_event",
]

CONDITION_IDS = ("i", "ii", "iii", "iv", "v_a", "v_b", "vi_a", "vi_b", "vi_c")
RTOL = 1e-9            # relative tolerance of the numeric condition tests
ODE_RTOL = 1e-12       # solve_ivp tolerances for tau, R_bar and the reference true map
ODE_ATOL = 1e-14
COMPLEX_STEP = 1e-20   # step of the complex-step derivative in eps (numeric fallback for S1)

#: ``true_map(system, x2_guess) -> (x2_fixed_point, jacobian)`` of the true return map.
TrueMap = Callable[[HybridSystem, np.ndarray], tuple[np.ndarray, np.ndarray]]


# ====================================================================== result objects
def _mat(m: np.ndarray | None) -> list[list[float]] | None:
    if m is None:
        return None
    return [[float(v) for v in row] for row in np.atleast_2d(np.asarray(m, dtype=float))]


def _cplx(v: Iterable[complex] | None) -> list[list[float]] | None:
    if v is None:
        return None
    return [[float(np.real(z)), float(np.imag(z))] for z in v]


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict | MappingProxyType):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, complex | np.complexfloating):
        return [float(np.real(v)), float(np.imag(v))]  # type: ignore[arg-type]
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, sp.Basic):
        return sp.sstr(v)
    return v if v is None or isinstance(v, str) else str(v)


@dataclass(frozen=True)
class Condition:
    """One hypothesis of Def. 1 with its status, the numbers behind it and the tolerance used."""

    id: str
    status: str               # 'pass' | 'fail' | 'unknown'
    detail: str
    values: Mapping[str, Any] = field(default_factory=dict)
    tolerance: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form: ``id``, ``status``, ``detail``, ``values``, ``tolerance``."""
        return {"id": self.id, "status": self.status, "detail": self.detail,
                "values": _jsonable(dict(self.values)), "tolerance": self.tolerance}


@dataclass(frozen=True)
class AveragedField:
    """f_bar (eq. AveragedSystem), per unit phase, and its Jacobian at x2*."""

    expr: tuple[sp.Expr, ...] | None      # f_bar(x2) over slow states and parameters (None: numeric)
    method: str
    jacobian_at_fixed_point: np.ndarray | None
    jacobian_expr: sp.Matrix | None
    phase_rate: sp.Expr | None            # omega = F_1|_{eps=0}, divided out (docs/paper-notes.md#2)
    phase_period: float                   # x1* - c
    phase_shift: float                    # c = pi_1 R (0 unless shifted)
    modes: tuple[Mapping[str, Any], ...] = ()   # several modes: one entry per mode of the cycle

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form (with ``modes``, one entry per mode, for a multi-mode cycle)."""
        out = {
            "expr": None if self.expr is None else [sp.sstr(e) for e in self.expr],
            "method": self.method,
            "jacobian_at_fixed_point": _mat(self.jacobian_at_fixed_point),
            "phase_rate": None if self.phase_rate is None else sp.sstr(self.phase_rate),
            "phase_period": _jsonable(self.phase_period),
            "phase_shift": _jsonable(self.phase_shift),
        }
        if self.modes:
            out["modes"] = [_jsonable(dict(m)) for m in self.modes]
        return out


@dataclass(frozen=True)
class OrthogonalReset:
    """Cor. 1: S0 orthogonal?, W = S0^T S1 + x1* Df_bar, and whether W + W^T is negative definite."""

    applies: bool
    W: np.ndarray | None
    W_expr: sp.Matrix | None
    negative_definite: bool | None
    W_printed: np.ndarray | None           # S0 S1 + x1* Df_bar as printed (display only)
    eig_sym: np.ndarray | None             # eigenvalues of W + W^T

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form (``W_expr`` as strings SymPy can parse, or null)."""
        return {
            "applies": bool(self.applies),
            "W": _mat(self.W),
            "W_expr": None if self.W_expr is None else [[sp.sstr(e) for e in self.W_expr.row(i)]
                                                         for i in range(self.W_expr.rows)],
            "negative_definite": self.negative_definite,
        }


@dataclass(frozen=True)
class AveragingReport:
    """Result of :func:`analyze`. Matrices are NumPy arrays at the model's parameter values; the
    ``*_expr`` fields hold the SymPy forms where they could be computed.

    Attributes
    ----------
    verdict : {'stable', 'unstable', 'inconclusive'}
        Leading-order verdict for eps small enough (see :func:`hybavg.stability.leading_order_verdict`).
    reason : str
        Which rule decided, in words.
    predicted_eigenvalues : ndarray
        Eigenvalues of DP_bar at the model's own eps (Thm. 1's prediction there).
    """

    model: str
    params: Mapping[str, float]
    eps: float
    guard: str
    conditions: tuple[Condition, ...]
    averageable: bool
    averaged_field: AveragedField
    DRbar: np.ndarray
    S0: np.ndarray
    S1: np.ndarray
    DPbar: np.ndarray | None
    predicted_eigenvalues: np.ndarray | None
    orthogonal_reset: OrthogonalReset
    verdict: str
    reason: str
    DRbar_expr: sp.Matrix | None = None
    S0_expr: sp.Matrix | None = None
    S1_expr: sp.Matrix | None = None
    taylor_method: str = ""
    notes: tuple[str, ...] = ()
    true_eigenvalues: np.ndarray | None = None
    gap: float | None = None

    def condition(self, cid: str) -> Condition:
        """The condition with id ``cid`` (one of ``i, ii, iii, iv, v_a, v_b, vi_a, vi_b, vi_c``)."""
        for c in self.conditions:
            if c.id == cid:
                return c
        raise KeyError(cid)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict (``true_eigenvalues`` and ``gap`` only when the
        true map was evaluated, ``analyze(..., true_map=True)``)."""
        out = {
            "model": self.model,
            "params": {k: float(v) for k, v in self.params.items()},
            "eps": float(self.eps),
            "conditions": [c.to_dict() for c in self.conditions],
            "averageable": bool(self.averageable),
            "averaged_field": self.averaged_field.to_dict(),
            "DRbar": _mat(self.DRbar),
            "S0": _mat(self.S0),
            "S1": _mat(self.S1),
            "DPbar": _mat(self.DPbar),
            "predicted_eigenvalues": _cplx(self.predicted_eigenvalues),
            "orthogonal_reset": self.orthogonal_reset.to_dict(),
            "verdict": self.verdict,
            "reason": self.reason,
        }
        if self.true_eigenvalues is not None:
            out["true_eigenvalues"] = _cplx(self.true_eigenvalues)
            out["gap"] = _jsonable(self.gap)
        return _jsonable(out)

    def __str__(self) -> str:
        """The text ``hybavg analyze`` prints."""
        from .formatting import format_report

        return format_report(self)

    def _repr_markdown_(self) -> str:
        from .formatting import report_markdown

        return report_markdown(self)

    def _repr_html_(self) -> str:
        from ._html import report_html
        return report_html(self)

    def to_latex(self) -> str:
        """The closed forms f_bar, Df_bar, DR_bar, S0, S1, W (and their values) as a LaTeX align* block."""
        from .formatting import report_latex

        return report_latex(self)


# ====================================================================== symbolic core
@dataclass
class _GuardSym:
    name: str
    expr: sp.Expr
    direction: str
    reset: tuple[sp.Expr, ...]
    where: tuple[sp.Basic, ...]
    synthetic: bool
    cache: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Core:
    system: HybridSystem
    X: tuple[sp.Symbol, ...]
    ip: int
    islow: tuple[int, ...]
    eps: sp.Symbol
    x1s: sp.Expr
    x2s: tuple[sp.Expr, ...]
    F: sp.Matrix
    omega: sp.Expr
    guards: tuple[_GuardSym, ...]
    psyms: dict[str, sp.Symbol] = field(default_factory=dict)     # parameter name -> analysis symbol
    back: dict[sp.Symbol, sp.Symbol] = field(default_factory=dict)  # analysis symbol -> model symbol
    cache: dict[str, Any] = field(default_factory=dict)

    def to_model(self, e: Any) -> Any:
        """An analysis expression (or matrix / tuple) over the model's own symbols."""
        if e is None:
            return None
        if isinstance(e, tuple):
            return tuple(x.xreplace(self.back) for x in e)
        return e.xreplace(self.back)

    @property
    def xs_subs(self) -> dict[sp.Symbol, sp.Expr]:
        d = {self.X[self.ip]: self.x1s}
        d.update({self.X[j]: v for j, v in zip(self.islow, self.x2s, strict=True)})
        return d

    @property
    def slow_syms(self) -> tuple[sp.Symbol, ...]:
        return tuple(self.X[j] for j in self.islow)


_CORE_CACHE: dict[tuple[str, ...], _Core] = {}


def _core(system: HybridSystem) -> _Core:
    avg = system.averaging
    if avg is None:
        raise NoAveragingDataError(
            f"model {system.name!r} has no averaging data: give [state] phase/slow and [averaging] eps and "
            "fixed_point (Def. 1 needs the phase x1, the slow states x2, eps and x*)")
    if len(system.modes) != 1:  # pragma: no cover - analyze() splits cycles into single modes first
        raise UnsupportedModelError(f"model {system.name!r} has {len(system.modes)} modes")
    # Parameters with positive (negative) values become positive (negative) symbols, so that SymPy can
    # simplify e.g. sqrt((k/beta)**2) = k/beta; the closed forms are valid for that sign pattern only
    # and are mapped back to the model's real symbols in the report.
    signs = tuple((k, (v > 0) - (v < 0)) for k, v in system.params.items())
    key = (system.structure_key(), repr(avg.slow), avg.eps,
           repr(sorted((k, sp.srepr(v)) for k, v in avg.fixed_point.items())), repr(signs))
    hit = _CORE_CACHE.get(key)
    if hit is not None:
        return hit
    psyms: dict[str, sp.Symbol] = {}
    for k, sgn in signs:
        if sgn > 0:
            psyms[k] = sp.Symbol(k, positive=True)
        elif sgn < 0:
            psyms[k] = sp.Symbol(k, negative=True)
        else:
            psyms[k] = system.symbol(k)
    to_sign = {system.symbol(k): v for k, v in psyms.items()}

    def ex(e: sp.Basic) -> sp.Basic:
        return system.expand(e).xreplace(to_sign)

    X = system.state_symbols
    ip = system.states.index(avg.phase)
    islow = tuple(system.states.index(s) for s in avg.slow)
    mode = system.modes[0]
    F = sp.Matrix([ex(e) for e in mode.flow])
    eps = psyms[avg.eps]
    omega = sym.simplify(F[ip].subs(eps, 0))
    x1s = ex(avg.fixed_point[avg.phase])
    x2s = tuple(ex(avg.fixed_point[s]) for s in avg.slow)
    if mode.guards:
        guards = tuple(_GuardSym(g.name, ex(g.expr), g.direction, tuple(ex(r) for r in g.reset),
                                 tuple(ex(w) for w in g.where), False) for g in mode.guards)
    else:
        reset = [sp.Integer(0) if j == ip else X[j] for j in range(len(X))]
        guards = (_GuardSym("phase_circle", X[ip] - x1s, "rising", tuple(reset), (), True),)
    core = _Core(system, X, ip, islow, eps, x1s, x2s, F, omega, guards, psyms=psyms,
                 back={v: system.symbol(k) for k, v in psyms.items()})
    _CORE_CACHE[key] = core
    return core


def _guard_sym(core: _Core, g: _GuardSym) -> dict[str, Any]:
    """Symbolic pieces that depend on the guard: DR_bar at x*, S0, S1, S0(x), the phase shift, f_bar."""
    c = g.cache
    if c:
        return c
    X, ip, islow, eps = core.X, core.ip, core.islow, core.eps
    xs = core.xs_subs
    Xm = sp.Matrix(X)
    gam = sp.Matrix([g.expr])
    Dg = gam.jacobian(Xm)                       # 1 x (n+1)
    R = sp.Matrix(g.reset)
    DR = R.jacobian(Xm)                         # (n+1) x (n+1)
    DR2 = DR.extract(list(islow), list(range(len(X))))   # pi_2 rows
    D2R = DR2.extract(list(range(len(islow))), list(islow))
    D2g = Dg.extract([0], list(islow))
    F = core.F
    # eq. (npDRgeneral): DR_bar = pi_2 (D2 R - (DR F)(D2 gamma)/(D gamma F)), at x*
    DgF = (Dg * F)[0, 0]
    DRbar_x = D2R - (DR2 * F) * D2g / DgF
    DRbar = DRbar_x.xreplace(xs)
    c["DRbar"] = sym.simplify_matrix(DRbar)
    # eq. (DRtaylor): S0, S1 (series in eps to first order)
    S0 = c["DRbar"].subs(eps, 0)
    S1 = sp.diff(c["DRbar"], eps).subs(eps, 0)
    bad = any(e.has(sp.nan, sp.zoo, sp.oo, -sp.oo) for e in (*S0, *S1))
    if bad:
        c["S0"] = c["S1"] = None
    else:
        c["S0"] = sym.simplify_matrix(S0)
        c["S1"] = sym.simplify_matrix(S1)
    # S0 at a general guard point (s(x2), x2) with the eps = 0 flow omega e1 (footnote to DRtaylor)
    D1R0 = DR2.extract(list(range(len(islow))), [ip]).subs(eps, 0)
    D1g0 = Dg[0, ip].subs(eps, 0)
    S0_gen = (D2R.subs(eps, 0) - D1R0 * D2g.subs(eps, 0) / D1g0)
    S0_gen = sym.simplify_matrix(S0_gen)
    c["S0_general"] = S0_gen
    c["S0_general_free"] = not any(e.free_symbols & set(X) for e in S0_gen)
    c["gamma0"] = g.expr.subs(eps, 0)
    c["D1gamma0"] = D1g0
    # Def. 1(v)(a): pi_1 R; a constant is a phase shift
    r1 = sym.simplify(g.reset[ip])
    c["R1_given"] = r1
    c["R1_on_guard"] = False
    if r1.free_symbols & set(X):
        # Def. 1(v)(a) is a statement on the guard G: pi_1 R need only be constant there (e.g.
        # psi - 2 pi on the guard psi = 2 pi). Restrict it to G by solving gamma = 0 for the phase.
        on_g = _restrict_to_guard(core, g, r1)
        if on_g is not None:
            r1 = on_g
            c["R1_on_guard"] = True
    c["R1"] = r1
    c["R1_state_dependent"] = bool(r1.free_symbols & set(X))
    shift = sp.Integer(0) if c["R1_state_dependent"] else r1
    c["shift"] = shift
    c["gamma_at_xs"] = sym.simplify(g.expr.xreplace(xs))
    c["R2_at_xs_minus_x2s"] = [sym.simplify(g.reset[j].xreplace(xs) - v)
                               for j, v in zip(islow, core.x2s, strict=True)]
    c["Dgamma"] = Dg
    c["DR"] = DR
    # eq. (AveragedSystem), in phase time (docs/paper-notes.md#2)
    c.update(_averaged_field_sym(core, shift))
    return c


def _restrict_to_guard(core: _Core, g: _GuardSym, expr: sp.Expr) -> sp.Expr | None:
    """``expr`` on the guard: gamma = 0 solved for the phase x1 (the branch through x*), substituted.

    None when SymPy finds no such branch within its time budget or the result still depends on
    the state. Only a branch with x1 = x1* at x2 = x2* is used (checked symbolically).
    """
    x1 = core.X[core.ip]
    ok, sols = sym.run_with_budget(lambda: sp.solve(g.expr, x1, dict=False), sym.SIMPLIFY_BUDGET)
    if not ok or not sols:
        return None
    slow_at = {core.X[j]: v for j, v in zip(core.islow, core.x2s, strict=True)}
    for sol in sols:
        if sym.is_zero(sp.sympify(sol).xreplace(slow_at) - core.x1s) is not True:
            continue
        val = sym.simplify(expr.xreplace({x1: sol}))
        if not (val.free_symbols & set(core.X)):
            return val
    return None


def _normal_form_sym(core: _Core) -> dict[str, Any]:
    c = core.cache
    if "normal_form" in c:
        return c["normal_form"]
    X, eps = core.X, core.eps
    omega = core.omega
    dep = sorted(s.name for s in omega.free_symbols & set(X))
    slow_zero = []
    singular = []
    for j in core.islow:
        e0 = core.F[j].subs(eps, 0)
        slow_zero.append((core.system.states[j], e0, sym.is_zero(e0)))
        d = sp.diff(core.F[j], eps).subs(eps, 0)
        if d.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            singular.append(f"d{core.system.states[j]}/dt = {sp.sstr(core.F[j])} is not eps times a smooth "
                            "function (its eps-derivative at eps = 0 is infinite)")
    nf = {"omega_state_dependent": dep, "slow_at_eps0": slow_zero, "singular": singular}
    c["normal_form"] = nf
    return nf


def _averaged_field_sym(core: _Core, shift: sp.Expr) -> dict[str, Any]:
    key = f"fbar:{sp.srepr(shift)}"
    if key in core.cache:
        return core.cache[key]
    X, eps, ip = core.X, core.eps, core.ip
    nf = _normal_form_sym(core)
    out: dict[str, Any] = {}
    if nf["omega_state_dependent"] or nf["singular"] or any(z is False for _, _, z in nf["slow_at_eps0"]):
        out.update(fbar_expr=None, fbar_method="not computed (Def. 1(ii) fails)", integrand=None,
                   Df_expr=None)
        core.cache[key] = out
        return out
    x1 = X[ip]
    # F2|_{eps=0} of Def. 1(ii) in phase time: (d/d eps F_slow)|_{eps=0} / omega
    h = sp.Matrix([sp.diff(core.F[j], eps).subs(eps, 0) / core.omega for j in core.islow])
    out["integrand"] = h
    L = core.x1s - shift
    exprs = []
    why = ""
    for hj in h:
        val, how = sym.definite_integral(hj, x1, shift, core.x1s)
        if val is None:
            why = how
            break
        exprs.append(sym.simplify(val / L))
    if len(exprs) == len(h):
        fbar = sp.Matrix(exprs)
        Df = sym.simplify_matrix(fbar.jacobian(sp.Matrix(core.slow_syms)).xreplace(
            {X[j]: v for j, v in zip(core.islow, core.x2s, strict=True)}))
        out.update(fbar_expr=tuple(fbar), fbar_method=f"symbolic ({how})", Df_expr=Df)
    else:
        out.update(fbar_expr=None, fbar_method="quadrature (scipy.integrate.quad, adaptive Gauss-Kronrod; "
                   f"symbolic integration failed: {why})", Df_expr=None)
    core.cache[key] = out
    return out


# ====================================================================== numerics
def _lam(args: Sequence[sp.Symbol], expr: Any) -> Callable[..., Any]:
    # complex infinity (e.g. log(0) or 1/0 met symbolically) has no NumPy printer: make it NaN
    if isinstance(expr, sp.Basic | sp.MatrixBase) and expr.has(sp.zoo):
        expr = expr.xreplace({sp.zoo: sp.nan})
    return sp.lambdify(args, expr, modules="numpy", cse=True)


class _Num:
    """Numeric form of the core at one parameter vector (parameters substituted, states free)."""

    def __init__(self, core: _Core, params: Mapping[str, float], g: _GuardSym) -> None:
        self.core = core
        self.p = {core.psyms[k]: sp.Float(v, 17) for k, v in params.items()}
        X = core.X
        self.n1 = len(X)
        sub = self.p
        Xm = sp.Matrix(X)
        F = core.F.xreplace(sub)
        self._F = _lam([X], F)
        self._DF = _lam([X], F.jacobian(Xm))
        self._g = _lam([X], g.expr.xreplace(sub))
        self._Dg = _lam([X], sp.Matrix([g.expr]).jacobian(Xm).xreplace(sub))
        R = sp.Matrix(g.reset).xreplace(sub)
        self._R = _lam([X], R)
        self._DR = _lam([X], R.jacobian(Xm))
        margins = []
        for w in g.where:
            if isinstance(w, sp.StrictGreaterThan | sp.GreaterThan):
                margins.append(w.lhs - w.rhs)
            else:
                margins.append(w.rhs - w.lhs)
        self._margins = [_lam([X], m.xreplace(sub)) for m in margins]
        self.direction = {"rising": 1, "falling": -1, "either": 0}[g.direction]
        self.ip, self.islow = core.ip, core.islow

    def value(self, expr: sp.Basic) -> float:
        e = sp.N(expr.xreplace(self.p), 17)
        if e.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            return math.nan
        v = complex(e)
        if abs(v.imag) > 1e-12 * max(1.0, abs(v.real)):
            raise AnalysisError(f"{expr} is not real at these parameters ({v})")
        return v.real

    def F(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self._F(x), dtype=float).reshape(-1)

    def DF(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self._DF(x), dtype=float).reshape(self.n1, self.n1)

    def gamma(self, x: np.ndarray) -> float:
        return float(self._g(x))

    def Dgamma(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self._Dg(x), dtype=float).reshape(-1)

    def R(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self._R(x), dtype=float).reshape(-1)

    def DR(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self._DR(x), dtype=float).reshape(self.n1, self.n1)

    def in_region(self, x: np.ndarray) -> bool:
        return all(float(m(x)) > 0 for m in self._margins)

    def point(self, x1: float, x2: Sequence[float] | np.ndarray) -> np.ndarray:
        x = np.empty(self.n1)
        x[self.ip] = x1
        x[list(self.islow)] = x2
        return x


def _flow_to_guard_near(num: _Num, x0: np.ndarray, t_max: float) -> tuple[float, np.ndarray]:
    """eq. (TTI): the root tau of gamma(Phi(t, x0)) nearest t = 0, |tau| <= t_max (forward or backward)."""
    from scipy.integrate import solve_ivp

    g0 = num.gamma(x0)
    scale = max(1.0, float(np.linalg.norm(num.Dgamma(x0))) * max(1.0, float(np.linalg.norm(x0))))
    if abs(g0) <= 1e-15 * scale:
        return 0.0, x0.copy()
    rate = float(num.Dgamma(x0) @ num.F(x0))
    # gamma(Phi(t)) ~ g0 + rate t: the root is forward when g0 and rate have opposite signs
    order = [1.0, -1.0] if g0 * rate < 0 else [-1.0, 1.0]
    for sign in order:
        def ev(t: float, x: np.ndarray) -> float:
            return num.gamma(x)
        ev.terminal = True  # type: ignore[attr-defined]
        sol = solve_ivp(lambda t, x: num.F(x), (0.0, sign * t_max), x0, method="DOP853", events=ev,
                        rtol=ODE_RTOL, atol=ODE_ATOL)
        if sol.t_events[0].size:
            tau = float(sol.t_events[0][0])
            y = np.asarray(sol.y_events[0][0], dtype=float)
            if abs(num.gamma(y)) <= 1e-6 * scale:    # a genuine root, not a pole of gamma
                return tau, y
    raise GuardNotReachedError(f"no crossing of the guard within |t| <= {t_max:.3g} of the point "
                               f"{[float(v) for v in x0]}")


def _nominal_time(core: _Core, num: _Num, shift: float) -> float:
    om = abs(num.value(core.omega)) if core.omega != 0 else 1.0
    return abs(num.value(core.x1s) - shift) / max(om, 1e-300)


# ====================================================================== public numeric helpers
def _prepare(model: HybridSystem | str, eps: float | None) -> HybridSystem:
    if isinstance(model, str):
        from .modelfile import load_model

        model = load_model(model)
    if not isinstance(model, HybridSystem):
        raise AnalysisError(f"expected a HybridSystem or a model name, got {type(model).__name__}")
    if model.averaging is None:
        _core(model)  # raises NoAveragingDataError
    if not model.averaging.slow:  # type: ignore[union-attr]
        raise UnsupportedModelError(f"model {model.name!r} has no slow states: Def. 1 needs x2 in R^n, n >= 1")
    if eps is not None:
        model = model.with_params(**{model.averaging.eps: float(eps)})  # type: ignore[union-attr]
    return model


def _x2_star(system: HybridSystem) -> np.ndarray:
    """x2* of the averaging data at the system's parameter values."""
    avg = system.averaging
    assert avg is not None
    subs = {system.symbol(k): sp.Float(v, 17) for k, v in system.params.items()}
    return np.array([float(sp.N(system.expand(avg.fixed_point[s]).xreplace(subs), 17)) for s in avg.slow])


def _choose_guard(core: _Core, num_for: Callable[[_GuardSym], _Num], xs: np.ndarray) -> tuple[_GuardSym, str]:
    guards = core.guards
    if len(guards) == 1:
        return guards[0], ""
    exact = [g for g in guards if _guard_sym(core, g)["gamma_at_xs"] == 0]
    if len(exact) == 1:
        return exact[0], f"guard {exact[0].name!r} chosen (gamma(x*) = 0); other guards ignored"
    vals = []
    for g in guards:
        num = num_for(g)
        vals.append((abs(num.gamma(xs)) if num.in_region(xs) else math.inf, g))
    vals.sort(key=lambda t: t[0])
    return vals[0][1], (f"guard {vals[0][1].name!r} chosen (smallest |gamma(x*)| = {vals[0][0]:.3g} among "
                        f"{', '.join(g.name for g in guards)})")


_NUM_CACHE: dict[tuple[Any, ...], tuple[_Core, _Num]] = {}


def _setup(model: HybridSystem | str, eps: float | None, guard: str | None = None
           ) -> tuple[HybridSystem, _Core, _GuardSym, _Num, str]:
    system = _prepare(model, eps)
    core = _core(system)
    params = dict(system.params)
    nums: dict[str, _Num] = {}

    def num_for(g: _GuardSym) -> _Num:
        if g.name not in nums:
            # the numeric form (lambdified F, gamma, R and their Jacobians) depends only on the core,
            # the guard and the parameter values: reuse it across calls (reduced_reset per point)
            key = (id(core), g.name, tuple(sorted(params.items())))
            hit = _NUM_CACHE.get(key)
            if hit is None or hit[0] is not core:
                if len(_NUM_CACHE) >= 64:
                    _NUM_CACHE.pop(next(iter(_NUM_CACHE)))
                hit = (core, _Num(core, params, g))
                _NUM_CACHE[key] = hit
            nums[g.name] = hit[1]
        return nums[g.name]

    if guard is not None:
        matches = [g for g in core.guards if g.name == guard]
        if not matches:
            raise UnsupportedModelError(f"no guard {guard!r} in {system.name!r}")
        g, note = matches[0], ""
    else:
        probe = num_for(core.guards[0])
        xs = probe.point(probe.value(core.x1s), [probe.value(v) for v in core.x2s])
        g, note = _choose_guard(core, num_for, xs)
    return system, core, g, num_for(g), note


def time_to_event(model: HybridSystem | str, x2: Sequence[float], *, eps: float | None = None,
                  guard: str | None = None) -> float:
    """tau(x1*, x2) of eq. (TTI): the flow time from (x1*, x2) to the guard (negative: backward flow).

    Parameters
    ----------
    model : HybridSystem or str
        An averageable model (or a built-in name / model-file path).
    x2 : sequence of float
        Slow coordinates, in the model's ``averaging.slow`` order.
    eps : float, optional
        Overrides the model's eps parameter.
    guard : str, optional
        Guard name (default: the guard through x*).

    Returns
    -------
    float
        tau, in the model's own (real) time.

    Raises
    ------
    GuardNotReachedError
        When no crossing is found within a quarter of the nominal period.
    """
    system, core, g, num, _ = _setup(model, eps, guard)
    x0 = num.point(num.value(core.x1s), x2)
    t_max = 0.25 * _nominal_time(core, num, num.value(_guard_sym(core, g)["shift"]))
    return _flow_to_guard_near(num, x0, t_max)[0]


def reduced_reset(model: HybridSystem | str, x2: Sequence[float], *, eps: float | None = None,
                  guard: str | None = None) -> np.ndarray:
    """R_bar(x2) = pi_2 R(Phi(tau(x1*, x2), (x1*, x2))), eq. (vftRst), by root finding on eq. (TTI).

    Parameters
    ----------
    model : HybridSystem or str
        An averageable model.
    x2 : sequence of float
        Slow coordinates, in ``averaging.slow`` order.
    eps : float, optional
        Overrides the model's eps parameter.
    guard : str, optional
        Guard name (default: the guard through x*).

    Returns
    -------
    ndarray
        R_bar(x2), in ``averaging.slow`` order.

    Notes
    -----
    The flow runs backward when tau < 0 (the guard is crossed before the phase reaches x1*,
    docs/paper-notes.md#4). Tolerances: ``solve_ivp(method='DOP853', rtol=1e-12, atol=1e-14)``.
    """
    system, core, g, num, _ = _setup(model, eps, guard)
    x0 = num.point(num.value(core.x1s), x2)
    t_max = 0.25 * _nominal_time(core, num, num.value(_guard_sym(core, g)["shift"]))
    _, y = _flow_to_guard_near(num, x0, t_max)
    return num.R(y)[list(core.islow)]


# ====================================================================== analysis
def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _fmt_mat(m: np.ndarray) -> str:
    m = np.atleast_2d(m)
    if m.size == 1:
        return _fmt(float(m[0, 0]))
    return "[" + "; ".join(" ".join(_fmt(float(v)) for v in row) for row in m) + "]"


def _mat_value(num: _Num, m: sp.Matrix) -> np.ndarray:
    """Entries at the parameter values; NaN where an entry is not a finite real number."""
    def one(e: sp.Basic) -> float:
        try:
            v = num.value(e)
        except (AnalysisError, TypeError, ValueError, ArithmeticError):
            return math.nan
        return v if math.isfinite(v) else math.nan
    return np.array([[one(m[i, j]) for j in range(m.cols)] for i in range(m.rows)], dtype=float)


def _fbar_numeric(num: _Num, core: _Core, h: sp.Matrix, x2: Sequence[float] | np.ndarray, shift: float, x1s: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """f_bar(x2) and Df_bar(x2) by adaptive Gauss-Kronrod quadrature (differentiating under the integral)."""
    from scipy.integrate import quad

    X = core.X
    hs = h.xreplace(num.p)
    Dh = hs.jacobian(sp.Matrix(core.slow_syms))
    fh = _lam([X], hs)
    fD = _lam([X], Dh)
    L = x1s - shift
    n = len(core.islow)

    def comp(fn: Callable[..., Any], i: int, j: int | None) -> float:
        def integrand(s: float) -> float:
            arr = np.asarray(fn(num.point(s, x2)), dtype=float).reshape(n, -1)
            return float(arr[i, 0 if j is None else j])
        # full_output: QUADPACK's roundoff message (harmless for integrands that vanish) is not a warning
        out = quad(integrand, shift, x1s, epsabs=1e-13, epsrel=1e-12, limit=200, full_output=1)
        return float(out[0]) / L

    fbar = np.array([comp(fh, i, None) for i in range(n)])
    Df = np.array([[comp(fD, i, j) for j in range(n)] for i in range(n)])
    return fbar, Df


def _sample_phase_rate(num: _Num, core: _Core, shift: float, x1s: float, x2s: np.ndarray
                       ) -> tuple[float, bool]:
    """Min of the phase rate along the nominal orbit (sigma, x2*), and whether the flow is finite there."""
    mn = math.inf
    finite = True
    for s in np.linspace(shift, x1s, 65):
        with np.errstate(all="ignore"):
            f = num.F(num.point(float(s), x2s))
        if not np.all(np.isfinite(f)):
            finite = False
            continue
        mn = min(mn, float(f[core.ip]))
    return mn, finite


def analyze(model: HybridSystem | str, eps: float | None = None, *, guard: str | None = None,
            true_map: bool | TrueMap = False) -> AveragingReport:
    r"""Check Def. 1, build R_bar and DR_bar, expand in eps, and give Thm. 1's and Cor. 1's conclusions.

    Parameters
    ----------
    model : HybridSystem or str
        A model with averaging data (or a built-in name / model-file path).
    eps : float, optional
        Value of the model's eps parameter (default: the model's own value).
    guard : str, optional
        The guard through x* (default: the only guard, or the one with gamma(x*) = 0).
    true_map : bool or callable
        Also evaluate the true return map at this eps and report its eigenvalues and the gap
        max |lambda_true - lambda_predicted| (see :func:`compare`). A callable
        ``true_map(system, x2_guess) -> (x2_fixed_point, jacobian)`` replaces the default
        (``hybavg.return_map``).

    Returns
    -------
    AveragingReport

    Raises
    ------
    NoAveragingDataError
        The model has no averaging data.
    UnsupportedModelError
        The model has several modes.
    ParameterError
        eps is negative (Def. 1 needs eps >= 0) or not finite.

    Notes
    -----
    Closed forms are computed with SymPy under a time budget (see :mod:`hybavg._symbolic`); where
    SymPy does not finish, numerics are used and ``averaged_field.method`` / ``taylor_method`` say so.
    The verdict is decided at leading order in eps (Thm. 1 is an eps -> 0 statement), never by
    comparing DP_bar's eigenvalues at the model's own eps with 1.

    Examples
    --------
    >>> import hybavg
    >>> rep = hybavg.analyze(hybavg.load_model("hopper"))
    >>> rep.verdict
    'stable'
    """
    prepared = _prepare(model, eps)
    eps_name = prepared.averaging.eps  # type: ignore[union-attr]
    eps_value = float(prepared.params[eps_name])
    if not (math.isfinite(eps_value) and eps_value >= 0):
        raise ParameterError(f"eps = {eps_value:g} (parameter {eps_name!r}): Def. 1 is stated for eps >= 0, so "
                             "the averaging theorem does not apply; give a non-negative eps")
    # Non-finite values are detected and reported explicitly; NumPy's warnings about them are noise.
    with np.errstate(all="ignore"):
        if len(_prepare(model, None).modes) > 1:
            return _analyze_cycle(_prepare(model, eps), true_map=true_map)
        return _analyze_one(model, eps, guard, true_map)


def _analyze_one(model: HybridSystem | str, eps: float | None, guard: str | None,
                 true_map: bool | TrueMap) -> AveragingReport:
    system, core, g, num, note = _setup(model, eps, guard)
    gs = _guard_sym(core, g)
    notes: list[str] = [note] if note else []
    if g.synthetic:
        notes.append("no guard: classical case, phase on the circle [0, x1*]/(0 ~ x1*), R_bar = id "
                     "(Remark 'Relation to classical averaging')")
    eps_name = system.averaging.eps  # type: ignore[union-attr]
    eps_val = float(system.params[eps_name])
    conds: dict[str, Condition] = {}

    x1s = num.value(core.x1s)
    x2s = np.array([num.value(v) for v in core.x2s])
    xs = num.point(x1s, x2s)
    n = len(core.islow)
    shift = num.value(gs["shift"]) if not gs["R1_state_dependent"] else 0.0
    L = x1s - shift
    L_expr = core.x1s - gs["shift"]

    # ---- (ii) normal form
    nf = _normal_form_sym(core)
    omega_val = None
    nf_ok = True
    if nf["omega_state_dependent"]:
        nf_ok = False
        conds["ii"] = Condition("ii", "fail", f"phase rate at eps = 0 is {sp.sstr(core.omega)}, which depends on "
                                f"the state ({', '.join(nf['omega_state_dependent'])}): Def. 1(ii) needs a "
                                "constant nominal phase rate", {"phase_rate": sp.sstr(core.omega)})
    else:
        bad = []
        undecided = []
        for name, e0, z in nf["slow_at_eps0"]:
            if z is False:
                bad.append(f"d{name}/dt = {sp.sstr(e0)}")
            elif z is None:
                undecided.append((name, e0))
        num_bad = []
        for name, e0 in undecided:
            f0 = _lam([core.X], e0.xreplace(num.p))
            samples = [abs(float(f0(num.point(s, x2s * (1 + d) + d))))
                       for s in np.linspace(shift, x1s, 9) for d in (0.0, 0.01)]
            if max(samples) > RTOL * max(1.0, float(np.max(np.abs(x2s)))):
                num_bad.append(f"d{name}/dt = {sp.sstr(e0)} (|value| up to {max(samples):.3g})")
        bad += num_bad
        bad += nf["singular"]
        try:
            omega_val = num.value(core.omega)
        except (AnalysisError, TypeError, ValueError) as exc:
            bad.append(f"phase rate {sp.sstr(core.omega)} cannot be evaluated ({exc})")
        if omega_val is not None and not omega_val > 0:
            bad.append(f"nominal phase rate omega = {sp.sstr(core.omega)} = {_fmt(omega_val)} is not positive")
        if bad:
            nf_ok = False
            conds["ii"] = Condition("ii", "fail", "not in Def. 1(ii)'s normal form: at eps = 0 the slow field "
                                    "must vanish and the phase rate be a positive constant; offending term(s): "
                                    + "; ".join(bad), {"phase_rate": sp.sstr(core.omega)})
        else:
            how = ("already in normal form (omega = 1)" if core.omega == 1 else
                   f"F|_(eps=0) = ({sp.sstr(core.omega)}, 0) with constant omega = {_fmt(omega_val or 0.0)}; F divided "
                   "by omega to reach phase time (Def. 1(ii), docs/paper-notes.md#2): f_bar is per unit phase")
            conds["ii"] = Condition("ii", "pass", how, {"phase_rate": sp.sstr(core.omega),
                                                        "phase_rate_value": omega_val})

    # ---- (i) domain holds the orbit
    try:
        mn, finite = _sample_phase_rate(num, core, shift, x1s, x2s)
        in_reg = num.in_region(xs)
        problems = []
        if not L > 0:
            problems.append(f"phase period x1* - pi_1 R = {_fmt(L)} is not positive")
        if not finite:
            problems.append("the flow is not finite somewhere on the nominal orbit")
        if not mn > 0:
            problems.append(f"the phase rate is not positive on the nominal orbit at eps = {_fmt(eps_val)} "
                            f"(min {_fmt(mn)}; docs/paper-notes.md#6)")
        if not in_reg:
            problems.append(f"x* is outside the region of guard {g.name!r}")
        vals: dict[str, Any] = {"phase_period": L, "min_phase_rate": mn, "x_star_in_guard_region": in_reg}
        if problems:
            conds["i"] = Condition("i", "fail", "; ".join(problems), vals, 0.0)
        else:
            conds["i"] = Condition("i", "pass", f"nominal orbit (x1, x2*), x1 in [{_fmt(shift)}, {_fmt(x1s)}]: flow "
                                   f"finite, phase rate positive (min {_fmt(mn)} at eps = {_fmt(eps_val)}), x* in "
                                   f"the region of guard {g.name!r}", vals, 0.0)
    except (ArithmeticError, ValueError, TypeError) as exc:
        conds["i"] = Condition("i", "unknown", f"could not evaluate the flow on the nominal orbit: {exc}")

    # ---- (iii) averaged field
    fbar_expr = gs["fbar_expr"] if nf_ok else None
    Df = None
    fbar_at = None
    method = gs["fbar_method"] if nf_ok else "not computed (Def. 1(ii) fails)"
    fbar_tol = RTOL
    if nf_ok and gs["integrand"] is not None:
        try:
            fq, Dq = _fbar_numeric(num, core, gs["integrand"], x2s, shift, x1s)
            if fbar_expr is not None:
                Df = _mat_value(num, gs["Df_expr"])
                fbar_at = np.array([num.value(e.xreplace(dict(zip(core.slow_syms, core.x2s, strict=True))))
                                    for e in fbar_expr])
                # cross-check the closed form against quadrature
                scale = max(1.0, float(np.max(np.abs(fq))), float(np.max(np.abs(Dq))) * max(1.0, float(
                    np.max(np.abs(x2s)))))
                if (not np.allclose(Df, Dq, rtol=1e-7, atol=1e-9 * scale)
                        or not np.allclose(fbar_at, fq, rtol=1e-7, atol=1e-9 * scale)):
                    notes.append(f"closed-form f_bar disagrees with quadrature (Df_bar {Df.tolist()} vs "
                                 f"{Dq.tolist()}); the quadrature value is used")
                    Df, fbar_at, fbar_expr = Dq, fq, None
                    method = "quadrature (closed form rejected by the numerical cross-check)"
            else:
                Df, fbar_at = Dq, fq
            fbar_tol = RTOL * max(1.0, float(np.linalg.norm(Df)) * max(1.0, float(np.linalg.norm(x2s))))
            zero_sym = None
            if fbar_expr is not None:
                zero_sym = all(sym.is_zero(e.xreplace(dict(zip(core.slow_syms, core.x2s, strict=True))))
                               for e in fbar_expr)
            ok = bool(np.all(np.abs(fbar_at) <= fbar_tol))
            how = " (0 symbolically)" if zero_sym else ""
            conds["iii"] = Condition("iii", "pass" if ok else "fail",
                                     f"f_bar(x2*) = {_fmt_mat(fbar_at)}{how}; Df_bar(x2*) = {_fmt_mat(Df)}; "
                                     f"method: {method}", {"f_bar_at_fixed_point": fbar_at.tolist(),
                                                           "Df_bar": Df.tolist()}, fbar_tol)
        except (ArithmeticError, ValueError, TypeError, AnalysisError) as exc:
            conds["iii"] = Condition("iii", "unknown", f"could not evaluate f_bar: {exc}")
    else:
        conds["iii"] = Condition("iii", "unknown", "f_bar not computed because Def. 1(ii) fails")

    # ---- (iv) guard
    try:
        gx = num.gamma(xs)
        Dgx = num.Dgamma(xs)
        Fx = num.F(xs)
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
        if not num.in_region(xs):
            probs.append("x* is outside the guard's 'where' region")
        vals = {"gamma_at_x_star": gx, "D1_gamma": d1, "Dgamma_dot_F": DgF,
                "symbolic_gamma_at_x_star": sp.sstr(gs["gamma_at_xs"])}
        conds["iv"] = Condition("iv", "fail" if probs else "pass",
                                "; ".join(probs) if probs else
                                (f"gamma(x*) = 0 symbolically (numerical residual {_fmt(gx)})" if gs["gamma_at_xs"] == 0
                                 else f"gamma(x*) = {_fmt(gx)}") + ", "
                                f"D1 gamma(x*) = {_fmt(d1)} != 0, D gamma . F = {_fmt(DgF)} (guard {g.name!r})",
                                vals, gtol)
    except (ArithmeticError, ValueError, TypeError) as exc:
        conds["iv"] = Condition("iv", "unknown", f"could not evaluate the guard at x*: {exc}")

    # ---- (v)(a), (v)(b) reset
    if gs["R1_state_dependent"]:
        conds["v_a"] = Condition("v_a", "fail", f"pi_1 R = {sp.sstr(gs['R1'])} depends on the state; the "
                                 "footnote's remedy (augment R with a flow-to-event map) is not automated",
                                 {"pi1_R": sp.sstr(gs["R1"])})
    elif gs["R1"] == 0 and gs["R1_on_guard"]:
        conds["v_a"] = Condition("v_a", "pass", f"pi_1 R = {sp.sstr(gs['R1_given'])} is 0 on the guard "
                                 f"(gamma = 0 solved for {core.system.states[core.ip]}; Def. 1(v)(a) is decided "
                                 "on G)", {"pi1_R": sp.sstr(gs["R1_given"]), "on_guard": "0"})
    elif gs["R1"] == 0:
        conds["v_a"] = Condition("v_a", "pass", "pi_1 R = 0 identically", {"pi1_R": "0"})
    else:
        conds["v_a"] = Condition("v_a", "pass", f"pi_1 R = {sp.sstr(gs['R1'])} = {_fmt(shift)} is a non-zero "
                                 "constant: the phase is shifted by it (footnote to Def. 1(v)(a)); the period is "
                                 f"x1* - pi_1 R = {_fmt(L)}", {"pi1_R": sp.sstr(gs["R1"]), "shift": shift})
    try:
        Rx = num.R(xs)[list(core.islow)]
        rtol_v = RTOL * max(1.0, float(np.linalg.norm(x2s)))
        diff = float(np.max(np.abs(Rx - x2s))) if n else 0.0
        exact = all(d == 0 for d in gs["R2_at_xs_minus_x2s"])
        conds["v_b"] = Condition("v_b", "pass" if diff <= rtol_v else "fail",
                                 f"pi_2 R(x*) - x2* = {_fmt_mat(Rx - x2s)}{' (0 symbolically)' if exact else ''}",
                                 {"pi2_R_at_x_star": Rx.tolist(), "x2_star": x2s.tolist()}, rtol_v)
    except (ArithmeticError, ValueError, TypeError) as exc:
        conds["v_b"] = Condition("v_b", "unknown", f"could not evaluate the reset at x*: {exc}")

    # ---- (vi) DR_bar, S0, S1
    DRbar = _mat_value(num, gs["DRbar"])
    taylor_method = "symbolic (eps-series of eq. (4) (npDRgeneral))"
    if gs["S0"] is not None:
        S0 = _mat_value(num, gs["S0"])
        S1 = _mat_value(num, gs["S1"])
    else:
        taylor_method = f"numeric (complex step in eps, h = {COMPLEX_STEP:g})"
        S0, S1 = _complex_step(core, gs, num)
    finite = bool(np.all(np.isfinite(DRbar)) and np.all(np.isfinite(S0)) and np.all(np.isfinite(S1)))
    if Df is not None and not np.all(np.isfinite(Df)):
        Df = None
    if not finite:
        why = (f"DR_bar(x2*) = {_fmt_mat(DRbar)}, S0 = {_fmt_mat(S0)}, S1 = {_fmt_mat(S1)} are not all finite "
               "(eq. (4) (npDRgeneral) needs D gamma . F != 0 and a reset that is differentiable at x*)")
        for cid in ("vi_a", "vi_b", "vi_c"):
            conds[cid] = Condition(cid, "unknown", why)
    else:
        ok_a, smin, tol_a = stability.invertibility(S0)
        s0_const, s0_detail, s0_var = _S0_constancy(core, gs, num, x1s, x2s, S0)
        det_a = f"sigma_min(S0) = {_fmt(smin)} (S0 = {_fmt_mat(S0)}); {s0_detail}"
        conds["vi_a"] = Condition("vi_a", "pass" if ok_a and s0_const else "fail", det_a,
                                  {"sigma_min": smin, "S0_variation": s0_var}, tol_a)
        ok_b, alg, geo, tol_b = stability.unit_eigenvalue_blocks(S0)
        conds["vi_b"] = Condition("vi_b", "pass" if ok_b else "fail",
                                  f"eigenvalue 1 of S0: algebraic multiplicity {alg}, geometric {geo}"
                                  + ("" if ok_b else " (a non-diagonal Jordan block)"),
                                  {"algebraic": alg, "geometric": geo}, tol_b)
        if Df is not None:
            A1 = S1 + L * S0 @ Df
            ok_c, smin_c, _ = stability.invertibility(A1)
            tol_c = RTOL * max(1.0, float(np.linalg.norm(S1, 2)), abs(L) * float(np.linalg.norm(Df, 2)))
            ok_c = smin_c > tol_c
            conds["vi_c"] = Condition("vi_c", "pass" if ok_c else "fail",
                                      f"S1 + x1* S0 Df_bar = {_fmt_mat(A1)}, sigma_min = {_fmt(smin_c)}"
                                      + ("" if ok_c else " (singular: the rank condition fails)"),
                                      {"matrix": A1.tolist(), "sigma_min": smin_c}, tol_c)
        else:
            conds["vi_c"] = Condition("vi_c", "unknown", "Df_bar is not available")


    conditions = tuple(conds[c] for c in CONDITION_IDS)
    averageable = all(c.status == "pass" for c in conditions)

    # ---- Thm. 1: DP_bar at the model's eps
    DPbar = pred = None
    if Df is not None and finite:
        DPbar = DRbar @ (np.eye(n) + eps_val * L * Df)
        pred = np.linalg.eigvals(DPbar)

    # ---- Cor. 1
    ortho = stability.is_orthogonal(S0)[0] if finite else False
    W = Wp = eig_sym = None
    negdef = None
    W_expr = None
    if Df is not None and finite:
        W = stability.W_matrix(S0, S1, Df, L)
        Wp = stability.W_printed(S0, S1, Df, L)
        negdef, eig_sym, _ = stability.negative_definite(W)
        if gs["S0"] is not None and gs.get("Df_expr") is not None and fbar_expr is not None:
            W_expr = sym.simplify_matrix(gs["S0"].T * gs["S1"] + L_expr * gs["Df_expr"])
    orth = OrthogonalReset(applies=bool(ortho), W=W, W_expr=core.to_model(W_expr), negative_definite=negdef,
                           W_printed=Wp, eig_sym=eig_sym)

    # ---- verdict
    failed = [c for c in conditions if c.status == "fail"]
    unknown = [c for c in conditions if c.status == "unknown"]
    if failed:
        verdict = "inconclusive"
        reason = ("Def. 1 fails, so Thm. 1 does not apply: "
                  + "; ".join(f"({c.id.replace('_', ')(')}) {c.detail}" for c in failed))
    elif Df is None:
        verdict, reason = "inconclusive", "f_bar could not be computed"
    elif not finite:
        verdict, reason = "inconclusive", "DR_bar, S0 or S1 is not finite at x*"
    else:
        v = stability.leading_order_verdict(S0, S1, Df, L)
        verdict, reason = v.verdict, v.reason
        if v.rule == "orthogonal" and negdef is not None:
            reason += (f". Cor. 1's certificate W + W^T negative definite: {'yes' if negdef else 'no'} "
                       f"(eigenvalues {', '.join(_fmt(x) for x in np.asarray(eig_sym))})")
        if unknown:
            reason += (". Provided Def. 1 " + ", ".join(c.id for c in unknown)
                       + " holds (could not be checked)")
    true_eig = gap = None
    if true_map is not False and true_map is not None and Df is not None:
        if callable(true_map):
            _, J = true_map(system, x2s)
        else:
            _, J, _ = _true_fixed_point(system, x2s)
        true_eig = np.linalg.eigvals(np.atleast_2d(J))
        gap = _eig_distance(true_eig, pred)
    return AveragingReport(
        model=system.name, params=MappingProxyType(dict(system.params)), eps=eps_val, guard=g.name,
        conditions=conditions, averageable=averageable,
        averaged_field=AveragedField(expr=core.to_model(fbar_expr), method=method, jacobian_at_fixed_point=Df,
                                     jacobian_expr=core.to_model(gs.get("Df_expr")) if fbar_expr is not None
                                     else None,
                                     phase_rate=core.to_model(core.omega) if nf_ok else None, phase_period=L,
                                     phase_shift=shift),
        DRbar=DRbar, S0=S0, S1=S1, DPbar=DPbar, predicted_eigenvalues=pred, orthogonal_reset=orth,
        verdict=verdict, reason=reason, DRbar_expr=core.to_model(gs["DRbar"]), S0_expr=core.to_model(gs["S0"]),
        S1_expr=core.to_model(gs["S1"]),
        taylor_method=taylor_method, notes=tuple(notes), true_eigenvalues=true_eig, gap=gap)


def _complex_step(core: _Core, gs: dict[str, Any], num: _Num) -> tuple[np.ndarray, np.ndarray]:
    """S0 = Re DR_bar(i h), S1 = Im DR_bar(i h) / h (complex step in eps; numeric fallback)."""
    p = {k: v for k, v in num.p.items() if k != core.eps}
    M = gs["DRbar"].xreplace(p)
    f = _lam([core.eps], M)
    val = np.asarray(f(1j * COMPLEX_STEP), dtype=complex)
    return val.real.copy(), (val.imag / COMPLEX_STEP)


def _S0_constancy(core: _Core, gs: dict[str, Any], num: _Num, x1s: float, x2s: np.ndarray, S0: np.ndarray
                  ) -> tuple[bool, str, float]:
    """Footnote to eq. (DRtaylor): S0 must not vary with x2. Symbolic when possible, else sampled."""
    if gs["S0_general_free"]:
        return True, "S0 does not depend on x2 (symbolically)", 0.0
    from scipy.optimize import brentq

    X = core.X
    g0 = _lam([X], gs["gamma0"].xreplace(num.p))
    S0f = _lam([X], gs["S0_general"].xreplace(num.p))
    n = len(x2s)
    delta = 1e-3 * max(1.0, float(np.linalg.norm(x2s)))
    width = 0.05 * max(abs(x1s), 1.0)
    worst = 0.0
    try:
        for j in range(n):
            for sgn in (1.0, -1.0):
                x2 = x2s.copy()
                x2[j] += sgn * delta
                def fn(s: float, x2: np.ndarray = x2) -> float:
                    return float(g0(num.point(s, x2)))
                a, b = x1s - width, x1s + width
                if fn(a) * fn(b) > 0:
                    return False, "could not locate the eps = 0 guard near x1* to check that S0 is constant", math.nan
                s = brentq(fn, a, b, xtol=1e-14)
                S = np.asarray(S0f(num.point(s, x2)), dtype=np.float64).reshape(n, n)
                worst = max(worst, float(np.linalg.norm(S - S0)) / delta)
    except (ArithmeticError, ValueError) as exc:
        return False, f"could not check that S0 is constant ({exc})", math.nan
    ok = worst <= 1e-6
    return ok, ("S0 does not depend on x2 (sampled: |dS0/dx2| <= " + _fmt(worst) + ")" if ok else
                f"S0 varies with x2 (|dS0/dx2| ~ {_fmt(worst)}), against the footnote to eq. (7) (DRtaylor)"), worst


# ====================================================================== true return map (reference)
def _section_map(num: _Num, core: _Core, shift: float, x2: np.ndarray, t_max: float,
                 variational: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """P(x2): from (c, x2) flow to the guard (direction and region respected), reset; and DP(x2).

    DP = pi_2 DR(x-) (I - F(x-) D gamma(x-) / (D gamma(x-) . F(x-))) Phi_x iota_2, Phi_x from the
    variational equation d/dt Phi_x = DF Phi_x (the derivative of the event time is eq. (gradTTI)).
    """
    from scipy.integrate import solve_ivp

    n1 = num.n1
    x0 = num.point(shift, x2)
    sgn = num.direction

    def guard_ev(t: float, y: np.ndarray) -> float:
        x = y[:n1]
        if not num.in_region(x):
            return -1.0 if sgn >= 0 else 1.0
        return num.gamma(x)
    guard_ev.terminal = True  # type: ignore[attr-defined]
    guard_ev.direction = sgn  # type: ignore[attr-defined]

    if variational:
        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            x = y[:n1]
            Phi = y[n1:].reshape(n1, n1)
            return np.concatenate([num.F(x), (num.DF(x) @ Phi).reshape(-1)])
        y0 = np.concatenate([x0, np.eye(n1).reshape(-1)])
    else:
        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            return num.F(y)
        y0 = x0
    t0 = 0.0
    for _ in range(20):
        sol = solve_ivp(rhs, (t0, t_max), y0, method="DOP853", events=guard_ev, rtol=ODE_RTOL, atol=ODE_ATOL)
        if not sol.t_events[0].size:
            raise GuardNotReachedError(f"the guard is not reached from x2 = {[float(v) for v in x2]} "
                                       f"within t = {t_max:.3g}")
        y = np.asarray(sol.y_events[0][0], dtype=float)
        x = y[:n1]
        if abs(num.gamma(x)) <= 1e-6 * max(1.0, float(np.linalg.norm(num.Dgamma(x)))):
            break
        # a jump of gamma (a pole), not a root: continue from just after it
        t0 = float(sol.t_events[0][0]) * (1 + 1e-12) + 1e-14
        y0 = y
    else:
        raise GuardNotReachedError("the guard function only jumps, it is never crossed")
    x_minus = y[:n1]
    x_plus = num.R(x_minus)
    P = x_plus[list(core.islow)]
    if not variational:
        return P, None
    Phi = y[n1:].reshape(n1, n1)
    Fm = num.F(x_minus)
    Dg = num.Dgamma(x_minus)
    sal = np.eye(n1) - np.outer(Fm, Dg) / float(Dg @ Fm)
    J = (num.DR(x_minus) @ sal @ Phi)[np.ix_(list(core.islow), list(core.islow))]
    return P, J


def _scipy_true_fixed_point(system: HybridSystem, guess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fixed point of the true return map on the section x1 = c by Newton's method, and its Jacobian.

    This is hybavg's own SciPy reference of the true map (used by :func:`compare` when
    :mod:`hybavg.return_map` is not available): DOP853 with rtol 1e-12, atol 1e-14, the Jacobian from
    the variational equation and the event-time correction.
    """
    core = _core(system)
    _, _, g, num, _ = _setup(system, None)
    gs = _guard_sym(core, g)
    shift = num.value(gs["shift"]) if not gs["R1_state_dependent"] else 0.0
    t_max = 10.0 * _nominal_time(core, num, shift)
    x2 = np.array(guess, dtype=float)
    n = len(x2)
    for _ in range(50):
        P, J = _section_map(num, core, shift, x2, t_max, True)
        assert J is not None
        r = P - x2
        step = np.linalg.solve(J - np.eye(n), -r)
        x2 = x2 + step
        if np.linalg.norm(step) <= 1e-14 * max(1.0, float(np.linalg.norm(x2))):
            break
    P, J = _section_map(num, core, shift, x2, t_max, True)
    return x2, J  # type: ignore[return-value]


def _true_fixed_point(system: HybridSystem, guess: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """(x2 fixed point, Jacobian, which implementation) of the true return map.

    ``hybavg.return_map`` (compiled) on its reset-image section {x1 = 0}; hybavg's own SciPy
    reference (:func:`_scipy_true_fixed_point`) where that does not apply: a model without a guard
    (the phase circle) or with a phase shift pi_1 R = c != 0 (section {x1 = c}).
    """
    section = None
    if len(system.modes) > 1:
        section = _mode_cycle(system)[-1][1].name
        own = False
    else:
        core = _core(system)
        g0 = core.guards[0]
        own = g0.synthetic or _guard_sym(core, g0)["shift"] != 0
    if not own:
        try:
            from .return_map import return_map as _rm
        except ImportError:  # pragma: no cover - return_map ships with hybavg
            _rm = None  # type: ignore[assignment]
        if _rm is not None:
            rm = _rm(system) if section is None else _rm(system, section, on="reset")
            fp = rm.fixed_point(guess=np.asarray(guess, dtype=float))
            return (np.asarray(fp.x2, dtype=float), np.atleast_2d(np.asarray(fp.jacobian, dtype=float)),
                    "hybavg.return_map")
    x2, J = _scipy_true_fixed_point(system, guess)
    return x2, J, "hybavg.averaging (SciPy reference)"


def _eig_distance(a: np.ndarray, b: np.ndarray | None) -> float:
    """max |a_i - b_pi(i)| over the best matching pi (linear_sum_assignment)."""
    from scipy.optimize import linear_sum_assignment

    if b is None:
        return math.nan
    a = np.asarray(a, dtype=complex)
    b = np.asarray(b, dtype=complex)
    cost = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(cost)
    return float(np.max(cost[r, c]))


# ====================================================================== compare
@dataclass(frozen=True)
class Comparison:
    """Thm. 1's prediction against the true return map at several eps (result of :func:`compare`)."""

    model: str
    eps: np.ndarray
    true_eigenvalues: tuple[np.ndarray, ...]
    predicted_eigenvalues: tuple[np.ndarray, ...]
    error: np.ndarray
    slope: float | None
    true_fixed_points: tuple[np.ndarray, ...]
    method: str
    averageable: bool = True           # Def. 1 holds (at the smallest eps); else Thm. 1 does not apply
    verdict: str = ""                  # analyze()'s leading-order verdict (at the smallest eps)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form: ``model``, ``eps``, ``true_eigenvalues``, ``predicted_eigenvalues`` (lists of
        ``[re, im]`` pairs per eps), ``error``, ``slope``, ``true_fixed_points``, ``method``,
        ``averageable``, ``verdict``."""
        return _jsonable({
            "model": self.model,
            "eps": [float(e) for e in self.eps],
            "true_eigenvalues": [_cplx(v) for v in self.true_eigenvalues],
            "predicted_eigenvalues": [_cplx(v) for v in self.predicted_eigenvalues],
            "error": [float(e) for e in self.error],
            "slope": self.slope,
            "true_fixed_points": [v.tolist() for v in self.true_fixed_points],
            "method": self.method,
            "averageable": self.averageable,
            "verdict": self.verdict,
        })

    def plot(self, ax: Axes | None = None, **line_kw: Any) -> Axes:
        """Log-log error against eps with a slope-2 guide; see :func:`plot_comparison`."""
        return plot_comparison(self, ax=ax, **line_kw)

    def __str__(self) -> str:
        """The table ``hybavg compare`` prints."""
        from .formatting import format_comparison

        return format_comparison(self)

    def _repr_markdown_(self) -> str:
        from .formatting import comparison_markdown

        return comparison_markdown(self)

    def _repr_html_(self) -> str:
        from ._html import comparison_html
        return comparison_html(self)

    def to_latex(self) -> str:
        """The comparison as a LaTeX tabular (eps, true and predicted eigenvalues, error)."""
        from .formatting import comparison_latex

        return comparison_latex(self)


def compare(model: HybridSystem | str, eps_values: Sequence[float], *,
            true_map: TrueMap | None = None, fit_max_eps: float | None = None) -> Comparison:
    """Thm. 1's predicted eigenvalues against the true return map's, at each eps.

    Parameters
    ----------
    model : HybridSystem or str
        An averageable model.
    eps_values : sequence of float
        Values of the eps parameter (positive).
    true_map : callable, optional
        ``true_map(system, x2_guess) -> (x2_fixed_point, jacobian)``; default: the fixed point of
        ``hybavg.return_map(system)`` when that module exists, else hybavg's own SciPy reference.
    fit_max_eps : float, optional
        Fit the slope only over the points with eps <= fit_max_eps (default: all points).

    Returns
    -------
    Comparison
        ``error[k]`` = max |lambda_true - lambda_pred| (eigenvalues matched optimally) and the slope of
        log(error) against log(eps) fitted over the points with error > 0 (and eps <= fit_max_eps);
        theory (Thm. 1): 2.
    """
    from scipy.stats import linregress

    system = _prepare(model, None)
    eps_arr = np.asarray([float(e) for e in eps_values], dtype=float)
    if eps_arr.size == 0 or not np.all(np.isfinite(eps_arr)) or np.any(eps_arr <= 0):
        raise ParameterError(f"eps values must be positive and finite, got {list(eps_values)}")
    trues, preds, fps, errs = [], [], [], []
    reports = []
    method = "user-supplied true map" if true_map is not None else ""
    for e in eps_arr:
        rep = analyze(system, eps=float(e))
        reports.append(rep)
        if rep.predicted_eigenvalues is None:
            raise AnalysisError(f"no prediction for {system.name!r}: {rep.reason}")
        sys_e = system.with_params(**{system.averaging.eps: float(e)})  # type: ignore[union-attr]
        guess = _x2_star(sys_e)
        if true_map is not None:
            x2f, J = true_map(sys_e, guess)
        else:
            x2f, J, method = _true_fixed_point(sys_e, guess)
        t = np.linalg.eigvals(np.atleast_2d(J))
        trues.append(t)
        preds.append(rep.predicted_eigenvalues)
        fps.append(np.asarray(x2f, dtype=float))
        errs.append(_eig_distance(t, rep.predicted_eigenvalues))
    err = np.array(errs)
    good = (err > 0) & np.isfinite(err)
    if fit_max_eps is not None:
        good &= eps_arr <= float(fit_max_eps)
    slope = None
    if np.unique(eps_arr[good]).size >= 2:  # a line needs two distinct eps (repeated values are allowed)
        slope = float(linregress(np.log(eps_arr[good]), np.log(err[good])).slope)
    first = reports[int(np.argmin(eps_arr))]
    return Comparison(model=system.name, eps=eps_arr, true_eigenvalues=tuple(trues),
                      predicted_eigenvalues=tuple(preds), error=err, slope=slope, true_fixed_points=tuple(fps),
                      method=method, averageable=first.averageable, verdict=first.verdict)


def plot_comparison(result: Comparison, *, ax: Axes | None = None, **line_kw: Any) -> Axes:
    """Log-log plot of the prediction error against eps, with a slope-2 guide (Thm. 1: O(eps^2)).

    Parameters
    ----------
    result : Comparison
        From :func:`compare`.
    ax : matplotlib Axes, optional
        Where to draw (default: the current Axes).
    **line_kw
        Passed to ``ax.loglog`` for the error line.

    Returns
    -------
    Axes
        The Axes drawn on (``plt.show()`` is never called).
    """
    import matplotlib.pyplot as plt

    ax = plt.gca() if ax is None else ax
    eps, err = result.eps, result.error
    ok = (err > 0) & np.isfinite(err)
    kw = {"marker": "o", "label": r"$\max|\lambda_{true}-\lambda_{pred}|$"}
    kw.update(line_kw)
    ax.loglog(eps[ok], err[ok], **kw)
    if np.any(ok):
        e0, r0 = eps[ok][0], err[ok][0]
        guide = r0 * (eps[ok] / e0) ** 2
        ax.loglog(eps[ok], guide, ls="--", color="gray", label=r"slope 2 ($O(\varepsilon^2)$)")
    title = result.model if result.slope is None else f"{result.model}: fitted slope {result.slope:.3f}"
    if not result.averageable:
        title += "\nDef. 1 fails: Thm. 1 does not apply (no guarantee)"
    ax.set(xlabel=r"$\varepsilon$", ylabel="eigenvalue error", title=title)
    ax.legend()
    return ax



# ====================================================================== several modes (Remark "Multiple hybrid modes")
def _mode_cycle(system: HybridSystem) -> list[tuple[Any, Any]]:
    """The cycle of (mode, guard) from the first mode through each mode's single guard back to it."""
    start = system.modes[0]
    cycle: list[tuple[Any, Any]] = []
    m = start
    seen: set[str] = set()
    while True:
        if len(m.guards) != 1:
            raise UnsupportedModelError(
                f"mode {m.name!r} of {system.name!r} has {len(m.guards)} guards; the multi-mode analysis "
                "(Remark 'Multiple hybrid modes') needs one guard per mode, forming a cycle")
        g = m.guards[0]
        cycle.append((m, g))
        seen.add(m.name)
        m = system.mode(str(g.target))
        if m.name == start.name:
            return cycle
        if m.name in seen:
            raise UnsupportedModelError(f"the guards of {system.name!r} do not lead back to the first mode "
                                        f"{start.name!r}")


def _first_guard_root(system: HybridSystem, guard: Any, x2: Sequence[float] | np.ndarray, start: float,
                      period: float,
                      eps_name: str) -> float:
    """x1*_i: the first phase s > start where the eps = 0 guard gamma_i(s, x2*_i) = 0 is crossed in its
    direction inside its region (the nominal eps = 0 flow moves the phase only)."""
    from scipy.optimize import brentq

    avg = system.averaging
    assert avg is not None
    subs = {system.symbol(k): sp.Float(v, 17) for k, v in system.params.items()}
    subs[system.symbol(eps_name)] = sp.Integer(0)
    X = system.state_symbols
    ip = system.states.index(avg.phase)
    islow = [system.states.index(q) for q in avg.slow]
    gam = _lam([X], system.expand(guard.expr).xreplace(subs))
    margins = []
    for w in guard.where:
        e = (w.lhs - w.rhs) if isinstance(w, sp.StrictGreaterThan | sp.GreaterThan) else (w.rhs - w.lhs)
        margins.append(_lam([X], system.expand(e).xreplace(subs)))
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


def _analyze_cycle(system: HybridSystem, *, true_map: bool | TrueMap = False) -> AveragingReport:
    """Remark "Multiple hybrid modes": modes m_1 -> ... -> m_N -> m_1 in one space, one guard each.

    Convention: the averaging fixed point x* = (x1*, x2*) lies on the guard leaving the first mode.
    Mode i starts at the phase c_i = pi_1 R_{i-1} (a constant) with x2*_i = pi_2 R_{i-1}(x*_{i-1}) at
    eps = 0, and x1*_i is where the eps = 0 flow from (c_i, x2*_i) meets guard i. Each mode is analysed
    as a single-mode system (its own Def. 1(i)-(iv), f_bar_i over [c_i, x1*_i], DR_bar_i by eq.
    (npDRgeneral)); then (Remark) the composition R_N o ... o R_1 must satisfy Def. 1(v) and the
    product DR_bar_N ... DR_bar_1 Def. 1(vi). The averaged return map is the composition of
    R_bar_i o Q_bar_i, so (Thm. 1 per mode) DP_bar = prod_i DR_bar_i (I + eps L_i Df_bar_i),
    L_i = x1*_i - c_i, whose eps-expansion is S0 + eps A1 with S0 = S0_N ... S0_1 and
    A1 = sum_j (S0_N..S0_{j+1}) (S1_j + L_j S0_j Df_bar_j) (S0_{j-1}..S0_1); W = S0^T A1.
    """
    from .model import Guard, hybrid_system

    avg = system.averaging
    assert avg is not None
    cycle = _mode_cycle(system)
    eps_val = float(system.params[avg.eps])
    n = len(avg.slow)
    subs0 = {system.symbol(k): sp.Float(v, 17) for k, v in system.params.items()}
    subs0[system.symbol(avg.eps)] = sp.Integer(0)
    ip = system.states.index(avg.phase)
    islow = [system.states.index(q) for q in avg.slow]
    x1s = float(sp.N(system.expand(avg.fixed_point[avg.phase]).xreplace(subs0)))
    x2s0 = _x2_star(system)
    fp_exprs: dict[str, Any] = dict(avg.fixed_point)
    prev_reset = cycle[-1][1].reset
    reports: list[AveragingReport] = []
    points: list[tuple[float, np.ndarray]] = []
    x2 = x2s0
    for i, (mode, g) in enumerate(cycle):
        start_phase = prev_reset[ip]
        if i > 0:
            c_num = float(sp.N(system.expand(start_phase).xreplace(subs0))) \
                if not (system.expand(start_phase).free_symbols & set(system.state_symbols)) else 0.0
            x1 = _first_guard_root(system, g, x2, c_num, x1s, avg.eps)
            fp_exprs = {avg.phase: sp.Float(x1, 17), **{q: sp.Float(v, 17) for q, v in zip(avg.slow, x2, strict=True)}}
        else:
            x1 = x1s
        points.append((x1, np.array(x2)))
        # the single-mode system of mode i: its flow, its guard with the reset's phase replaced by the
        # start phase of mode i (so that f_bar_i integrates over [c_i, x1*_i]); pi_2 R_i unchanged
        reset = {q: (start_phase if j == ip else g.reset[j]) for j, q in enumerate(system.states)}
        sub = hybrid_system(
            name=f"{system.name}[{mode.name}]", states=list(system.states), params=dict(system.params),
            definitions=dict(system.definitions), flow=dict(zip(system.states, mode.flow, strict=True)),
            guards=[Guard(name=g.name, expr=g.expr, direction=g.direction, reset=reset, where=list(g.where))],
            averaging={"phase": avg.phase, "slow": list(avg.slow), "eps": avg.eps, "fixed_point": fp_exprs})
        reports.append(analyze(sub))
        # x2*_{i+1} = pi_2 R_i(x*_i) at eps = 0
        xs = {system.state_symbols[ip]: sp.Float(x1, 17)}
        xs.update({system.state_symbols[j]: sp.Float(v, 17) for j, v in zip(islow, x2, strict=True)})
        x2 = np.array([float(sp.N(system.expand(g.reset[j]).xreplace(subs0).xreplace(xs))) for j in islow])
        prev_reset = g.reset

    # ---- conditions: per mode for (i)-(v)(a), composed for (v)(b) and (vi)
    conds: list[Condition] = []
    for cid in ("i", "ii", "iii", "iv", "v_a"):
        parts = [(m.name, r.condition(cid)) for (m, _), r in zip(cycle, reports, strict=True)]
        statuses = [c.status for _, c in parts]
        status = "fail" if "fail" in statuses else ("unknown" if "unknown" in statuses else "pass")
        conds.append(Condition(cid, status, "; ".join(f"mode {name}: {c.detail}" for name, c in parts),
                               {name: dict(c.values) for name, c in parts},
                               max((c.tolerance or 0.0) for _, c in parts)))
    # (v)(b) for the composition: back to x2* after the last reset (at the model's eps)
    mN, gN = cycle[-1]
    subs = {system.symbol(k): sp.Float(v, 17) for k, v in system.params.items()}
    x1N, x2N = points[-1]
    xs = {system.state_symbols[ip]: sp.Float(x1N, 17)}
    xs.update({system.state_symbols[j]: sp.Float(v, 17) for j, v in zip(islow, x2N, strict=True)})
    back = np.array([float(sp.N(system.expand(gN.reset[j]).xreplace(subs).xreplace(xs))) for j in islow])
    tol_vb = RTOL * max(1.0, float(np.linalg.norm(x2s0)))
    dvb = float(np.max(np.abs(back - x2s0))) if n else 0.0
    conds.append(Condition("v_b", "pass" if dvb <= tol_vb else "fail",
                           f"pi_2 (R_N o ... o R_1)(x*) - x2* = {_fmt_mat(back - x2s0)} (through "
                           + " -> ".join(f"{m.name} at x1* = {_fmt(p[0])}, x2* = {_fmt_mat(p[1])}"
                                         for (m, _), p in zip(cycle, points, strict=True)) + ")",
                           {"back": back.tolist(), "x2_star": x2s0.tolist()}, tol_vb))
    S0s = [r.S0 for r in reports]
    S1s = [r.S1 for r in reports]
    DRs = [r.DRbar for r in reports]
    Dfs_opt = [r.averaged_field.jacobian_at_fixed_point for r in reports]
    have_f = all(d is not None for d in Dfs_opt)
    Dfs = [np.zeros((n, n)) if d is None else d for d in Dfs_opt]
    Ls = [r.averaged_field.phase_period for r in reports]

    def prod(ms: Sequence[np.ndarray]) -> np.ndarray:
        out = np.eye(n)
        for m in ms:          # ms in cycle order; later modes act on the left
            out = m @ out
        return out

    S0 = prod(S0s)
    DRbar = prod(DRs)
    S1 = sum((prod(S0s[j + 1:]) @ S1s[j] @ prod(S0s[:j]) for j in range(len(cycle))), np.zeros((n, n)))
    A1 = None
    if have_f:
        A1 = sum((prod(S0s[j + 1:]) @ (S1s[j] + Ls[j] * S0s[j] @ Dfs[j]) @ prod(S0s[:j])
                  for j in range(len(cycle))), np.zeros((n, n)))
    ok_a, smin, tol_a = stability.invertibility(S0)
    # footnote to eq. (DRtaylor) per mode: each S0_i constant in x2 makes the product constant
    const = all(float(r.condition("vi_a").values.get("S0_variation", math.nan)) <= 1e-6 for r in reports)
    const_detail = "; ".join(
        f"mode {m.name}: S0_{m.name} = {_fmt_mat(r.S0)}, variation in x2 "
        f"{_fmt(float(r.condition('vi_a').values.get('S0_variation', math.nan)))}"
        for (m, _), r in zip(cycle, reports, strict=True))
    conds.append(Condition("vi_a", "pass" if ok_a and const else "fail",
                           f"S0 = S0_N ... S0_1 = {_fmt_mat(S0)}, sigma_min = {_fmt(smin)}; {const_detail}",
                           {"sigma_min": smin}, tol_a))
    ok_b, alg, geo, tol_b = stability.unit_eigenvalue_blocks(S0)
    conds.append(Condition("vi_b", "pass" if ok_b else "fail",
                           f"eigenvalue 1 of S0: algebraic multiplicity {alg}, geometric {geo}",
                           {"algebraic": alg, "geometric": geo}, tol_b))
    if A1 is not None:
        ok_c, smin_c, _ = stability.invertibility(A1)
        tol_c = RTOL * max(1.0, float(np.linalg.norm(A1, 2)))
        ok_c = smin_c > tol_c
        conds.append(Condition("vi_c", "pass" if ok_c else "fail",
                               f"first-order term A1 = sum_j S0..(S1_j + L_j S0_j Df_bar_j)..S0 = {_fmt_mat(A1)}, "
                               f"sigma_min = {_fmt(smin_c)}" + ("" if ok_c else " (singular)"),
                               {"matrix": A1.tolist(), "sigma_min": smin_c}, tol_c))
    else:
        conds.append(Condition("vi_c", "unknown", "Df_bar is not available in every mode"))
    conditions = tuple(conds)
    averageable = all(c.status == "pass" for c in conditions)
    DPbar = pred = W = Wp = eig_sym = negdef = None
    if have_f:
        DPbar = prod([DRs[i] @ (np.eye(n) + eps_val * Ls[i] * Dfs[i]) for i in range(len(cycle))])
        pred = np.linalg.eigvals(DPbar)
        W = S0.T @ A1
        Wp = S0 @ A1
        negdef, eig_sym, _ = stability.negative_definite(W)
    ortho, _, _ = stability.is_orthogonal(S0)
    failed = [c for c in conditions if c.status == "fail"]
    if failed:
        verdict = "inconclusive"
        reason = ("Def. 1 fails, so Thm. 1 does not apply: "
                  + "; ".join(f"({c.id.replace('_', ')(')}) {c.detail}" for c in failed))
    elif A1 is None:
        verdict, reason = "inconclusive", "f_bar could not be computed in every mode"
    else:
        v = stability.leading_order_verdict(S0, A1, np.zeros((n, n)), 0.0)
        verdict = v.verdict
        reason = (f"{len(cycle)} modes (Remark 'Multiple hybrid modes'): DP_bar = prod_i DR_bar_i (I + eps L_i "
                  f"Df_bar_i) = S0 + eps A1 + O(eps^2); "
                  + v.reason.replace("(W = S0^T S1 + x1* Df_bar)", "(W = S0^T A1)")
                  .replace("A1 = S1 + x1* S0 Df_bar", "A1 as above"))
        if v.rule == "orthogonal" and negdef is not None:
            reason += f". Cor. 1's certificate W + W^T negative definite: {'yes' if negdef else 'no'}"
    true_eig = gap = None
    if true_map is not False and true_map is not None and pred is not None:
        if callable(true_map):
            _, Jt = true_map(system, x2s0)
        else:
            _, Jt, _ = _true_fixed_point(system, x2s0)
        true_eig = np.linalg.eigvals(np.atleast_2d(Jt))
        gap = _eig_distance(true_eig, pred)
    per_mode = tuple({
        "mode": m.name, "guard": g.name,
        "expr": None if r.averaged_field.expr is None else [sp.sstr(e) for e in r.averaged_field.expr],
        "method": r.averaged_field.method, "jacobian_at_fixed_point": _mat(r.averaged_field.jacobian_at_fixed_point),
        "phase_rate": None if r.averaged_field.phase_rate is None else sp.sstr(r.averaged_field.phase_rate),
        "phase_period": r.averaged_field.phase_period, "phase_start": r.averaged_field.phase_shift,
        "fixed_point": [p[0], *p[1].tolist()], "DRbar": _mat(r.DRbar), "S0": _mat(r.S0), "S1": _mat(r.S1),
    } for (m, g), r, p in zip(cycle, reports, points, strict=True))
    return AveragingReport(
        model=system.name, params=MappingProxyType(dict(system.params)), eps=eps_val,
        guard=" -> ".join(g.name for _, g in cycle), conditions=conditions, averageable=averageable,
        averaged_field=AveragedField(expr=None, method="per mode (see modes)", jacobian_at_fixed_point=None,
                                     jacobian_expr=None, phase_rate=None, phase_period=float(sum(Ls)),
                                     phase_shift=0.0, modes=per_mode),
        DRbar=DRbar, S0=S0, S1=S1, DPbar=DPbar, predicted_eigenvalues=pred,
        orthogonal_reset=OrthogonalReset(applies=bool(ortho), W=W, W_expr=None, negative_definite=negdef,
                                         W_printed=Wp, eig_sym=eig_sym),
        verdict=verdict, reason=reason, taylor_method="per mode: " + ", ".join(r.taylor_method for r in reports),
        notes=(f"cycle of {len(cycle)} modes: " + " -> ".join(m.name for m, _ in cycle)
               + "; x* lies on the guard leaving the first mode",),
        true_eigenvalues=true_eig, gap=gap)
