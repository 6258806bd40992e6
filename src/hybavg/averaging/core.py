"""The symbolic core of the analysis: the mode over analysis symbols, and the closed forms derived from it.

:func:`_core` turns a single-mode :class:`~hybavg.model.HybridSystem` with averaging data into a
:class:`_Core` (cached by structure, averaging data and parameter signs); :func:`_guard_sym` derives,
for one guard, DR_bar at x* by eq. (4) (npDRgeneral) and its eps-series S0, S1 (eq. (7) (DRtaylor)), S0 at a
general guard point (footnote to DRtaylor), pi_1 R (Def. 1(v)(a)) and f_bar (eq. (6) (AveragedSystem)).
Each result is a typed, frozen record; the numbers at a parameter vector come later
(:mod:`hybavg.averaging.numerics`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import sympy as sp

from .. import _symbolic as sym
from ..errors import NoAveragingDataError, UnsupportedModelError
from ..model import HybridSystem


@dataclass(frozen=True, eq=False)
class NormalForm:
    """What Def. 1(ii) needs of the flow: a constant nominal phase rate, a slow field O(eps)."""

    omega_state_dependent: tuple[str, ...]                       # states the phase rate depends on
    slow_at_eps0: tuple[tuple[str, sp.Expr, bool | None], ...]   # (state, F_j|eps=0, is it zero?)
    singular: tuple[str, ...]                                    # slow fields not eps times a smooth one

    @property
    def fails(self) -> bool:
        """Def. 1(ii) fails symbolically (then f_bar is not computed)."""
        return bool(self.omega_state_dependent or self.singular
                    or any(z is False for _, _, z in self.slow_at_eps0))


@dataclass(frozen=True, eq=False)
class AveragedFieldSym:
    """f_bar (eq. (6) (AveragedSystem)) in phase time: closed form, or the integrand for quadrature."""

    expr: tuple[sp.Expr, ...] | None
    method: str
    integrand: sp.Matrix | None       # F2|_{eps=0} / omega; None when Def. 1(ii) fails
    Df_expr: sp.Matrix | None         # Df_bar at x2* (closed form only)


@dataclass(frozen=True, eq=False)
class ResetSym:
    """The reset's closed forms: DR_bar(x2*) (eq. (4) (npDRgeneral)), S0, S1 (eq. (7) (DRtaylor)), S0 on the
    guard at eps = 0 (footnote to DRtaylor) and pi_1 R (Def. 1(v)(a))."""

    DRbar: sp.Matrix
    S0: sp.Matrix | None              # None: the eps-series is not finite (numeric fallback)
    S1: sp.Matrix | None
    S0_general: sp.Matrix
    S0_general_free: bool             # S0_general does not depend on the state
    R1_given: sp.Expr                 # pi_1 R as the model writes it
    R1: sp.Expr                       # pi_1 R, restricted to the guard where that was needed
    R1_on_guard: bool
    R1_state_dependent: bool
    R2_at_xs_minus_x2s: tuple[sp.Expr, ...]


@dataclass(frozen=True, eq=False)
class GuardPieces:
    """Everything :func:`_guard_sym` derives for one guard."""

    gamma0: sp.Expr                   # gamma at eps = 0
    gamma_at_xs: sp.Expr              # gamma(x*), simplified
    shift: sp.Expr                    # c = pi_1 R when constant, else 0
    reset: ResetSym | None            # None: the reset is given numerically (no closed forms)
    fbar: AveragedFieldSym


@dataclass(eq=False)
class _GuardSym:
    """One guard of the mode over the analysis symbols (``synthetic``: the phase circle of a model
    without a guard); ``pieces`` caches :func:`_guard_sym`."""

    name: str
    expr: sp.Expr
    direction: str
    reset: tuple[sp.Expr, ...]
    where: tuple[sp.Basic, ...]
    synthetic: bool
    pieces: GuardPieces | None = None
    numeric_pieces: dict[str, GuardPieces] = field(default_factory=dict)   # by srepr of the numeric phase


@dataclass(eq=False)
class _Core:
    """The model's single mode over analysis symbols (parameters signed by their values), with x*."""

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
    normal_form: NormalForm | None = None
    fbar_by_shift: dict[str, AveragedFieldSym] = field(default_factory=dict)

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
            "fixed_point (Def. 1 needs the phase x1, the slow states x2, eps and x*); for a physical model, "
            "derive the averageable form first (hybavg.derive(model).averageable, or `hybavg analyze|compare "
            "MODEL --oscillator MODE:EXPR`, which also read the model file's [oscillator] table)")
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


def _guard_sym(core: _Core, g: _GuardSym, *, numeric_shift: sp.Expr | None = None) -> GuardPieces:
    """Symbolic pieces that depend on the guard: DR_bar at x*, S0, S1, S0(x), the phase shift, f_bar.

    With ``numeric_shift`` the guard's reset is not used (it is given numerically, with the constant
    phase ``numeric_shift``): only the guard's own pieces and f_bar are derived.
    """
    if numeric_shift is not None:
        key = sp.srepr(numeric_shift)
        if key not in g.numeric_pieces:
            g.numeric_pieces[key] = GuardPieces(
                gamma0=g.expr.subs(core.eps, 0), gamma_at_xs=sym.simplify(g.expr.xreplace(core.xs_subs)),
                shift=numeric_shift, reset=None, fbar=_averaged_field_sym(core, numeric_shift))
        return g.numeric_pieces[key]
    if g.pieces is None:
        reset, gamma_at_xs = _reset_sym(core, g)
        shift = sp.Integer(0) if reset.R1_state_dependent else reset.R1
        # eq. (6) (AveragedSystem), in phase time (docs/paper-notes.md#2)
        g.pieces = GuardPieces(gamma0=g.expr.subs(core.eps, 0), gamma_at_xs=gamma_at_xs, shift=shift,
                               reset=reset, fbar=_averaged_field_sym(core, shift))
    return g.pieces


def _reset_sym(core: _Core, g: _GuardSym) -> tuple[ResetSym, sp.Expr]:
    """The reset's closed forms and gamma(x*) (simplified, in the order the analysis always used)."""
    X, ip, islow, eps = core.X, core.ip, core.islow, core.eps
    xs = core.xs_subs
    Xm = sp.Matrix(X)
    Dg = sp.Matrix([g.expr]).jacobian(Xm)                 # 1 x (n+1)
    DR = sp.Matrix(g.reset).jacobian(Xm)                  # (n+1) x (n+1)
    DR2 = DR.extract(list(islow), list(range(len(X))))   # pi_2 rows
    D2R = DR2.extract(list(range(len(islow))), list(islow))
    D2g = Dg.extract([0], list(islow))
    # eq. (4) (npDRgeneral): DR_bar = pi_2 (D2 R - (DR F)(D2 gamma)/(D gamma F)), at x*
    DgF = (Dg * core.F)[0, 0]
    DRbar = sym.simplify_matrix((D2R - (DR2 * core.F) * D2g / DgF).xreplace(xs))
    # eq. (7) (DRtaylor): S0, S1 (series in eps to first order)
    S0 = DRbar.subs(eps, 0)
    S1 = sp.diff(DRbar, eps).subs(eps, 0)
    if any(e.has(sp.nan, sp.zoo, sp.oo, -sp.oo) for e in (*S0, *S1)):
        S0 = S1 = None
    else:
        S0 = sym.simplify_matrix(S0)
        S1 = sym.simplify_matrix(S1)
    # S0 at a general guard point (s(x2), x2) with the eps = 0 flow omega e1 (footnote to DRtaylor)
    D1R0 = DR2.extract(list(range(len(islow))), [ip]).subs(eps, 0)
    D1g0 = Dg[0, ip].subs(eps, 0)
    S0_gen = sym.simplify_matrix(D2R.subs(eps, 0) - D1R0 * D2g.subs(eps, 0) / D1g0)
    # Def. 1(v)(a): pi_1 R; a constant is a phase shift
    r1_given = r1 = sym.simplify(g.reset[ip])
    on_guard = False
    if r1.free_symbols & set(X):
        # Def. 1(v)(a) is a statement on the guard G: pi_1 R need only be constant there (e.g.
        # psi - 2 pi on the guard psi = 2 pi). Restrict it to G by solving gamma = 0 for the phase.
        on_g = _restrict_to_guard(core, g, r1)
        if on_g is not None:
            r1, on_guard = on_g, True
    gamma_at_xs = sym.simplify(g.expr.xreplace(xs))
    r2 = tuple(sym.simplify(g.reset[j].xreplace(xs) - v) for j, v in zip(islow, core.x2s, strict=True))
    return ResetSym(DRbar=DRbar, S0=S0, S1=S1, S0_general=S0_gen,
                    S0_general_free=not any(e.free_symbols & set(X) for e in S0_gen), R1_given=r1_given, R1=r1,
                    R1_on_guard=on_guard, R1_state_dependent=bool(r1.free_symbols & set(X)),
                    R2_at_xs_minus_x2s=r2), gamma_at_xs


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


def _normal_form_sym(core: _Core) -> NormalForm:
    if core.normal_form is not None:
        return core.normal_form
    X, eps = core.X, core.eps
    dep = tuple(sorted(s.name for s in core.omega.free_symbols & set(X)))
    slow_zero = []
    singular = []
    for j in core.islow:
        e0 = core.F[j].subs(eps, 0)
        slow_zero.append((core.system.states[j], e0, sym.is_zero(e0)))
        d = sp.diff(core.F[j], eps).subs(eps, 0)
        if d.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            singular.append(f"d{core.system.states[j]}/dt = {sp.sstr(core.F[j])} is not eps times a smooth "
                            "function (its eps-derivative at eps = 0 is infinite)")
    core.normal_form = NormalForm(dep, tuple(slow_zero), tuple(singular))
    return core.normal_form


def _averaged_field_sym(core: _Core, shift: sp.Expr) -> AveragedFieldSym:
    key = sp.srepr(shift)
    if key in core.fbar_by_shift:
        return core.fbar_by_shift[key]
    out = _averaged_field_uncached(core, shift)
    core.fbar_by_shift[key] = out
    return out


def _averaged_field_uncached(core: _Core, shift: sp.Expr) -> AveragedFieldSym:
    X, eps, ip = core.X, core.eps, core.ip
    if _normal_form_sym(core).fails:
        return AveragedFieldSym(None, "not computed (Def. 1(ii) fails)", None, None)
    x1 = X[ip]
    # F2|_{eps=0} of Def. 1(ii) in phase time: (d/d eps F_slow)|_{eps=0} / omega
    h = sp.Matrix([sp.diff(core.F[j], eps).subs(eps, 0) / core.omega for j in core.islow])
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
        return AveragedFieldSym(tuple(fbar), f"symbolic ({how})", h, Df)
    return AveragedFieldSym(None, "quadrature (scipy.integrate.quad, adaptive Gauss-Kronrod; "
                            f"symbolic integration failed: {why})", h, None)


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
