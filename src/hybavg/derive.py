r"""From a physical model to the averageable form: phase-amplitude coordinates and mode folding.

This is the derivation De, Burden & Koditschek do by hand in Sec. IV-A for the vertical hopper,
carried out by SymPy for any mode of the form

    y'' + omega^2 y = eps g(y, y', other states; eps),        y = Y(x) an expression in the states.

**Phase-amplitude form** (:func:`oscillator_form`). With the paper's convention (eq. (23) (vhEPcoords), the
default ``convention='sin'``) y = a sin(psi), y' = a omega cos(psi): psi = 0 is the upward zero
crossing of y (for the hopper, y = z0 - z: touchdown, leg at rest length and compressing) and psi
increases at the rate omega. ``convention='cos'`` is the classical one (Guckenheimer & Holmes
Sec. 4.1): y = a cos(psi), y' = -a omega sin(psi), psi = 0 at the maximum of y. The new flow is not
typed in: the states solved from (y, y') are replaced by x = X(psi, a, others) and the flow is pushed
forward, (psi, a, others)' = DX^{-1} F(X). Differentiating y = a sin psi, y' = a omega cos psi
gives the rows [a cos psi, sin psi; -a omega sin psi, omega cos psi] (psi', a')^T = (y', y''),
determinant a omega, whose solution with y'' = -omega^2 y + eps g is

    psi' = omega - eps g sin(psi) / (a omega),      a' = eps g cos(psi) / omega      ('sin'),
    psi' = omega - eps g cos(psi) / (a omega),      a' = -eps g sin(psi) / omega     ('cos').

The code checks that the pushed-forward flow equals these identities (a proof of the derivation,
not its source). For the hopper this is eq. (25) (vertHopVF) with the a-equation's factor 1/omega that
the printed version lacks (docs/paper-notes.md#1). The chart is valid for a > 0 (the determinant a omega
vanishes at a = 0): the derived model's domain is a > 0.

**Mode folding** (:func:`fold_modes`). For a cycle averaged mode -> M_1 -> ... -> averaged mode,
every other mode is folded into the reset,
R = T o R_k o Phi_k(tau_k) o ... o R_1 o X with T the inverse chart (psi, a) = T(x). A mode's flow
is taken in closed form when its Lie series x(t) = sum_n t^n/n! L_F^n x terminates (a polynomial
flow such as ballistic flight; the finite series then is the exact solution), and its event time
when the guard along that flow is a polynomial of degree <= 2 in t. For the quadratic
h(t) = c0 + c1 t + c2 t^2 with c2 != 0 the two roots are t = (-c1 +- sqrt(Delta))/(2 c2),
Delta = c1^2 - 4 c0 c2, and at each root h'(t) = c1 + 2 c2 t = +-sqrt(Delta). So the root with
the sign "+" is the (only) rising crossing and the root with "-" the (only) falling crossing, for
either sign of c2; a quadratic has at most one crossing of each direction, so that root is the first
one in the guard's direction, provided that it lies ahead (t > 0), that Delta > 0 (transversal),
and that it lies in the guard's ``where`` region. These three conditions are checked at the
nominal cycle (x* at the model's parameters) and reported; they are not assumed. For ballistic
flight from liftoff h = z - z0, c2 = -g/2, c1 = zdot > 0, and the falling root
t = (zdot + sqrt(zdot^2 + 2 g (z - z0)))/g is the later one, as it must be.

When SymPy cannot do this (e.g. flight with linear drag: the Lie series does not terminate and the
event time is not elementary), the fold is **numeric**: every mode of the cycle is written in the
same chart (the other modes' flows pushed forward by the same X, their guards and resets composed
with X and T), and the resulting model, exact and symbolic in its pieces, is handed to the compiled
engine, which integrates the flight to its event with the variational equations and the saltation
correction, so the folded reset's Jacobian is exact to the integration tolerance. That model is a
multi-mode system (``Derivation.system``) that :func:`hybavg.return_map` and :func:`hybavg.simulate`
accept. For the analysis, ``Derivation.folded`` is the averaged mode alone with the reset given
numerically (:func:`folded_reset`, a :class:`hybavg.averaging.NumericReset`): a
:class:`hybavg.averaging.NumericallyFoldedModel`, which :func:`hybavg.analyze` and
:func:`hybavg.compare` accept (S0 and S1 by differences in eps, :mod:`hybavg.averaging.numeric_reset`),
with the engine on the chart model as its true map.

**Equivalence** (:meth:`Derivation.check`): the true return map of the derived model on its section
and that of the original model on the guard that re-enters the averaged mode are conjugate by the
chart, so their multipliers must agree and their fixed points must correspond; the check computes
both with their exact Jacobians and reports the differences.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import sympy as sp

from . import errors as hybavg_errors
from .averaging.folded import NumericallyFoldedModel, NumericReset
from .errors import DerivationError
from .model import Guard, HybridSystem, Mode, hybrid_system
from .model.expressions import parse_expression, to_text
from .model.system import where_margin

__all__ = ["Derivation", "EquivalenceCheck", "FoldedResetValue", "OscillatorForm", "declared_oscillator", "derive",
           "fold_modes", "folded_reset", "oscillator_form", "parse_oscillator_spec"]

CONVENTIONS = ("sin", "cos")
_LIE_ORDER = 8          # longest Lie series tried for a closed-form flow


# ====================================================================== helpers
def _simp(e: sp.Basic) -> sp.Basic:
    """Simplify a derived expression (trigonometric identities first, then the general simplifier).

    Remembered for the process (expressions are immutable and the simplification depends on the
    expression alone): a derivation with other parameter values, another phase name or convention
    meets many of the same expressions again, and their simplification is most of its time."""
    e = sp.sympify(e)
    if not isinstance(e, sp.Basic):  # a matrix: not hashable
        return sp.simplify(sp.trigsimp(sp.together(e)))
    hit = _SIMPLIFIED.get(e)
    if hit is None:
        hit = sp.simplify(sp.trigsimp(sp.together(e)))
        if len(_SIMPLIFIED) >= 4096:
            _SIMPLIFIED.pop(next(iter(_SIMPLIFIED)))
        _SIMPLIFIED[e] = hit
    return hit


# expression -> its simplified form, oldest first (see _simp)
_SIMPLIFIED: dict[sp.Basic, sp.Basic] = {}


def _is_zero(e: sp.Basic) -> bool:
    return bool(_simp(sp.expand(e)) == 0)


def _symbols_of(system: HybridSystem) -> dict[str, sp.Symbol]:
    names = [*system.states, *system.params, *system.definitions]
    return {n: system.symbol(n) for n in names}


def _lie(expr: sp.Basic, states: Sequence[sp.Symbol], F: Sequence[sp.Basic]) -> sp.Basic:
    """Lie derivative L_F expr = D expr . F."""
    return sp.Add(*[sp.diff(expr, s) * f for s, f in zip(states, F, strict=True)])


def _values(system: HybridSystem) -> dict[sp.Symbol, float]:
    return {system.symbol(p): v for p, v in system.params.items()}


# ====================================================================== oscillator form
@dataclass(frozen=True)
class OscillatorForm:
    r"""One mode of a system in phase-amplitude coordinates (see the module docstring).

    Attributes
    ----------
    source : HybridSystem
        The original system.
    mode : str
        The mode that was transformed.
    coordinate : SymPy expression
        y, in the original symbols (definitions substituted).
    omega : SymPy expression
        The nominal frequency (over the parameters).
    eps : str
        The parameter that is epsilon.
    convention : {'sin', 'cos'}
        'sin': y = a sin psi, y' = a omega cos psi (eq. (23) (vhEPcoords)); 'cos': y = a cos psi,
        y' = -a omega sin psi.
    phase, amplitude : str
        Names of psi and a.
    solved : tuple of two str
        The original states replaced by (psi, a); the other states are carried along.
    states : tuple of str
        The new states: (phase, amplitude, *other states).
    chart : dict
        X: each original state as an expression in the new states (``symbols``).
    inverse : tuple of two SymPy expressions
        T: (psi, a) as expressions in the original states (psi by atan2, in (-pi, pi]).
    flow : tuple of SymPy expressions
        The pushed-forward flow, in the order of ``states``.
    g : SymPy expression
        The perturbation g = (y'' + omega^2 y)/eps in the new states.
    symbols : dict
        Symbols of the new states (the amplitude is positive) and of the parameters.
    """

    source: HybridSystem
    mode: str
    coordinate: sp.Basic
    omega: sp.Basic
    eps: str
    convention: str
    phase: str
    amplitude: str
    solved: tuple[str, str]
    states: tuple[str, ...]
    chart: Mapping[str, sp.Basic]
    inverse: tuple[sp.Basic, sp.Basic]
    flow: tuple[sp.Basic, ...]
    g: sp.Basic
    symbols: Mapping[str, sp.Symbol]

    # ------------------------------------------------------------ maps between the charts
    def to_new(self, expr: sp.Basic) -> sp.Basic:
        """Rewrite an expression in the original states as one in the new states (x = X(u)).

        Each helper definition is rewritten and simplified once (``definitions_new``), then
        substituted, so a shared subexpression (the hopper's a = sqrt((z0 - z)^2 + (zdot/omega)^2),
        which becomes a) is simplified once, not in every expression that uses it.
        """
        return sp.sympify(expr).xreplace(_chart_subs(self))

    def chart_point(self, u: Mapping[str, float]) -> dict[str, float]:
        """X(u) numerically, at the source's parameter values."""
        vals: dict[sp.Basic, float] = {self.symbols[p]: v for p, v in self.source.params.items()}
        vals.update({self.symbols[k]: float(v) for k, v in u.items()})
        return {s: float(sp.N(self.chart[s].xreplace(vals), 17)) for s in self.source.states}

    def inverse_point(self, x: Mapping[str, float] | Sequence[float]) -> dict[str, float]:
        """T(x) numerically: the new coordinates of an original state."""
        src = self.source
        if not isinstance(x, Mapping):
            x = dict(zip(src.states, (float(v) for v in x), strict=True))
        vals = {src.symbol(p): v for p, v in src.params.items()}
        vals.update({src.symbol(s): float(x[s]) for s in src.states})
        out = {self.phase: float(sp.N(self.inverse[0].xreplace(vals), 17)),
               self.amplitude: float(sp.N(self.inverse[1].xreplace(vals), 17))}
        for s in self.states[2:]:
            out[s] = float(x[s])
        return out

    def expected_flow(self) -> tuple[sp.Basic, sp.Basic]:
        """(psi', a') from the closed-form identities of the module docstring, with this g."""
        psi, a = self.symbols[self.phase], self.symbols[self.amplitude]
        eps = self.symbols[self.eps]
        w, g = self.omega, self.g
        if self.convention == "sin":
            return w - eps * g * sp.sin(psi) / (a * w), eps * g * sp.cos(psi) / w
        return w - eps * g * sp.cos(psi) / (a * w), -eps * g * sp.sin(psi) / w

    def averaged(self) -> tuple[sp.Basic, ...]:
        r"""First-order averaged equations in real time, over one turn of the phase.

        Returns (psi_bar', a_bar', others_bar'): each component of the flow averaged over
        psi in [0, 2 pi] at fixed slow states, (1/2pi) \int_0^{2pi} F dpsi, to first order in eps
        (the flow's value and eps-derivative at eps = 0). This is classical averaging (Guckenheimer &
        Holmes Sec. 4.1); :func:`hybavg.analyze` gives the same f_bar per unit phase (divided by
        omega) when the phase period is 2 pi.
        """
        psi = self.symbols[self.phase]
        eps = self.symbols[self.eps]
        out = []
        for f in self.flow:
            first = f.subs(eps, 0) + eps * sp.diff(f, eps).subs(eps, 0)
            avg = sp.integrate(sp.expand(sp.expand_trig(first)), (psi, 0, 2 * sp.pi)) / (2 * sp.pi)
            out.append(sp.simplify(avg))
        return tuple(out)


def _chart_subs(form: OscillatorForm) -> dict[sp.Basic, sp.Basic]:
    """Original symbol -> new expression, definitions included (rewritten and simplified once, cached)."""
    cached = form.__dict__.get("_chart_subs")
    if cached is not None:
        return cached  # type: ignore[no-any-return]
    src = form.source
    subs: dict[sp.Basic, sp.Basic] = {src.symbol(s): form.chart[s] for s in src.states}
    subs.update({src.symbol(p): form.symbols[p] for p in src.params})
    done: dict[sp.Basic, sp.Basic] = {}
    pending = dict(src.definitions)
    while pending:   # definitions are acyclic (checked when the system was built)
        for name, expr in list(pending.items()):
            deps = {x for x in expr.free_symbols if x.name in pending and x.name != name}
            if deps:
                continue
            done[src.symbol(name)] = _simp(expr.xreplace(done).xreplace(subs))
            del pending[name]
    subs.update(done)
    object.__setattr__(form, "_chart_subs", subs)
    return subs


def _parse(system: HybridSystem, text: Any, what: str) -> sp.Basic:
    if isinstance(text, sp.Basic):
        known = _symbols_of(system)
        return text.xreplace({s: known[s.name] for s in text.free_symbols if getattr(s, "name", None) in known})
    # a ModelSyntaxError names the field and the position; it is raised as it is
    return parse_expression(text, _symbols_of(system), field=what)


def oscillator_form(model: HybridSystem | str, mode: str | None = None, coordinate: Any = None, *,
                    omega: Any = None, eps: str | None = None, convention: str = "sin",
                    phase: str = "psi", amplitude: str = "a") -> OscillatorForm:
    r"""Rewrite a weakly perturbed oscillator mode in phase-amplitude coordinates (psi, a).

    Parameters
    ----------
    model : HybridSystem or str
        The system (or a built-in name / model-file path).
    mode : str, optional
        The mode whose flow is y'' + omega^2 y = eps g; default: the only mode.
    coordinate : str or SymPy expression
        y as an expression in the states (``"z0 - z"`` for the hopper).
    omega : str or SymPy expression, optional
        The frequency. Default: read off the flow, omega^2 = -(y'')|_{eps=0} / y, which must be free
        of the states.
    eps : str, optional
        The small parameter; default ``'eps'`` (or the averaging data's).
    convention : {'sin', 'cos'}
        The phase convention (module docstring); 'sin' is the paper's hopper (eq. (23) (vhEPcoords)).
    phase, amplitude : str
        Names of the new coordinates.

    Returns
    -------
    OscillatorForm

    Raises
    ------
    DerivationError
        When the mode is not of the form y'' + omega^2 y = O(eps), y and y' do not determine two
        states, or a name clashes.

    Notes
    -----
    Domain: a > 0 (the chart is singular at a = 0).
    """
    from .model.files import load_model

    system = model if isinstance(model, HybridSystem) else load_model(model)
    mode, eps = _check_arguments(system, mode, coordinate, eps, convention, phase, amplitude)
    m = system.mode(mode)
    X = system.state_symbols
    F = [system.expand(f) for f in m.flow]
    y = system.expand(_parse(system, coordinate, "coordinate"))
    if not (y.free_symbols & set(X)):
        raise DerivationError(f"coordinate {to_text(y)} does not depend on the states {list(system.states)}")
    yd = sp.expand(_lie(y, X, F))
    ydd = sp.expand(_lie(yd, X, F))
    e = system.symbol(eps)
    w = _frequency(system, mode, y, ydd, e, omega)
    involved, sol = _solved_states(X, y, yd)

    # the new symbols: a > 0 (the chart's domain), everything else real
    others = [s.name for s in X if s not in involved]
    for new in (phase, amplitude):
        if new in others:
            raise DerivationError(f"new coordinate name {new!r} is a state that is carried along")
    psi = sp.Symbol(phase, real=True)
    a = sp.Symbol(amplitude, positive=True)
    syms: dict[str, sp.Symbol] = {phase: psi, amplitude: a}
    syms.update({n: sp.Symbol(n, real=True) for n in others})
    syms.update({p: system.symbol(p) for p in system.params})
    if convention == "sin":
        y_u, yd_u = a * sp.sin(psi), a * w * sp.cos(psi)
        inverse = (sp.atan2(y, yd / w), sp.sqrt(y**2 + (yd / w) ** 2))
    else:
        y_u, yd_u = a * sp.cos(psi), -a * w * sp.sin(psi)
        inverse = (sp.atan2(-yd / w, y), sp.sqrt(y**2 + (yd / w) ** 2))
    rename = {system.symbol(n): syms[n] for n in others}
    Ys, Yds = sol["placeholders"]
    chart: dict[str, sp.Basic] = {}
    for s in X:
        if s in involved:
            chart[s.name] = _simp(sol[s].xreplace(rename).xreplace({Ys: y_u, Yds: yd_u}))
        else:
            chart[s.name] = syms[s.name]
    new_states = (phase, amplitude, *others)
    U = [syms[n] for n in new_states]

    # push the flow forward: DX(u) u' = F(X(u))
    subs = {system.symbol(s): chart[s] for s in system.states}
    DX = sp.Matrix([[sp.diff(chart[s], u) for u in U] for s in system.states])
    det = _simp(DX.det())
    if det == 0:
        raise DerivationError("the chart (psi, a) -> x is singular")
    form = OscillatorForm(source=system, mode=mode, coordinate=y, omega=w, eps=eps, convention=convention,
                          phase=phase, amplitude=amplitude, solved=(involved[0].name, involved[1].name),
                          states=new_states, chart=chart, inverse=inverse, flow=(), g=sp.Integer(0), symbols=syms)
    FX = sp.Matrix([form.to_new(f) for f in m.flow])
    flow = tuple(_simp(c) for c in DX.LUsolve(FX))
    g = _simp(((ydd + w**2 * y) / e).xreplace(subs))
    object.__setattr__(form, "flow", flow)
    object.__setattr__(form, "g", g)
    _prove_flow(form, e)
    return form


def _check_arguments(system: HybridSystem, mode: str | None, coordinate: Any, eps: str | None, convention: str,
                     phase: str, amplitude: str) -> tuple[str, str]:
    """The mode and the eps parameter of :func:`oscillator_form`, after checking the arguments."""
    if convention not in CONVENTIONS:
        raise DerivationError(f"convention must be 'sin' or 'cos', got {convention!r}")
    if mode is None:
        if len(system.modes) != 1:
            raise DerivationError(f"{system.name!r} has modes {list(system.mode_names)}: name the oscillator mode")
        mode = system.modes[0].name
    system.mode(mode)
    if coordinate is None:
        raise DerivationError("give the oscillator coordinate y as an expression in the states")
    if eps is None:
        eps = system.averaging.eps if system.averaging is not None else "eps"
    if eps not in system.params:
        raise DerivationError(f"eps parameter {eps!r} is not a parameter of {system.name!r} "
                              f"(parameters: {', '.join(system.params)})")
    for new in (phase, amplitude):
        if new in system.params:
            raise DerivationError(f"new coordinate name {new!r} is already a parameter")
    if phase == amplitude:
        raise DerivationError(f"phase and amplitude need different names, got {phase!r} twice")
    return mode, eps


def _frequency(system: HybridSystem, mode: str, y: sp.Basic, ydd: sp.Basic, e: sp.Symbol, omega: Any) -> sp.Basic:
    """omega: omega^2 y = -(y'')|_{eps=0}, read off the flow or checked against it."""
    X = system.state_symbols
    ydd0 = _simp(ydd.subs(e, 0))
    if omega is None:
        w2 = _simp(-ydd0 / y)
        if w2.free_symbols & set(X):
            raise DerivationError(f"mode {mode!r} is not y'' + omega^2 y = O(eps) for y = {to_text(y)}: at eps = 0, "
                                  f"y'' = {to_text(ydd0)}")
        base, expo = w2.as_base_exp()
        w = base if expo == 2 else sp.sqrt(w2)
    else:
        w = _parse(system, omega, "omega")
        if w.free_symbols & set(X):
            raise DerivationError(f"omega = {to_text(w)} depends on the states")
    wval = float(w.xreplace(_values(system)))
    if not (wval > 0 and math.isfinite(wval)):
        raise DerivationError(f"omega = {to_text(w)} = {wval} at the model's parameters; it must be positive")
    if not _is_zero(ydd0 + w**2 * y):
        raise DerivationError(f"mode {mode!r} is not y'' + omega^2 y = O(eps) with y = {to_text(y)}, omega = "
                              f"{to_text(w)}: at eps = 0, y'' + omega^2 y = {to_text(_simp(ydd0 + w**2 * y))}")
    return w


def _solved_states(X: Sequence[sp.Symbol], y: sp.Basic, yd: sp.Basic) -> tuple[list[sp.Symbol], dict[Any, Any]]:
    """The two states that (y, y') determine, and their solution in placeholders (Y, Y') (key
    ``'placeholders'``); the rest are carried along."""
    involved = [s for s in X if s in (y.free_symbols | yd.free_symbols)]
    if len(involved) != 2:
        raise DerivationError(f"y = {to_text(y)} and y' = {to_text(yd)} involve the states "
                              f"{[s.name for s in involved]}; exactly two are needed to solve for")
    Ys, Yds = sp.Dummy("y", real=True), sp.Dummy("yd", real=True)
    sols = sp.solve([y - Ys, yd - Yds], involved, dict=True)
    if len(sols) != 1 or set(sols[0]) != set(involved):
        raise DerivationError(f"cannot solve y = {to_text(y)}, y' = {to_text(yd)} uniquely for "
                              f"{[s.name for s in involved]} (solutions: {sols})")
    return involved, {**sols[0], "placeholders": (Ys, Yds)}


def _prove_flow(form: OscillatorForm, e: sp.Symbol) -> None:
    """The proof of the derivation: the pushed-forward flow is the phase-amplitude identity, and
    (omega, 0) at eps = 0."""
    flow = form.flow
    for got, want, name in zip(flow[:2], form.expected_flow(), (form.phase, form.amplitude), strict=True):
        if not _is_zero(got - want):
            raise DerivationError(f"internal check failed: {name}' = {to_text(got)} differs from the "
                                  f"phase-amplitude identity {to_text(want)}")
    if not _is_zero(flow[0].subs(e, 0) - form.omega) or not _is_zero(flow[1].subs(e, 0)):
        raise DerivationError("at eps = 0 the phase-amplitude flow is not (omega, 0)")


# ====================================================================== folding
@dataclass(frozen=True)
class FoldStep:
    """One mode folded into the reset: how its flow and event time were obtained."""

    mode: str
    guard: str
    method: str                 # 'symbolic' | 'numeric'
    detail: str
    flight_time: sp.Basic | None = None     # tau(x) at the mode's entry state (symbolic only)


@dataclass(frozen=True)
class Derivation:
    """The derived model and how it was obtained.

    Attributes
    ----------
    form : OscillatorForm
    system : HybridSystem
        The derived model: single-mode with averaging data when every other mode folded
        symbolically (``method='symbolic'``) or when there was none (``'none'``); for
        ``method='numeric'`` the cycle in the (psi, a) chart with every mode kept (what
        :func:`hybavg.return_map`, :func:`hybavg.simulate` and the model file take).
    folded : NumericallyFoldedModel or None
        For ``method='numeric'``: the single-mode model of the averaged mode whose reset is the
        numeric flow-to-event map (:func:`folded_reset`), which :func:`hybavg.analyze` and
        :func:`hybavg.compare` accept; its true map is the compiled engine on ``system``.
    method : {'symbolic', 'numeric', 'none'}
    steps : tuple of FoldStep
    exit_guard, entry_guard : str or None
        The guard leaving the averaged mode and the one that returns to it.
    notes : tuple of str
        Conditions checked (with the numbers) and the domain restriction.
    """

    form: OscillatorForm
    system: HybridSystem
    method: str
    steps: tuple[FoldStep, ...] = ()
    exit_guard: str | None = None
    entry_guard: str | None = None
    notes: tuple[str, ...] = ()
    folded: NumericallyFoldedModel | None = None

    @property
    def averageable(self) -> HybridSystem | NumericallyFoldedModel:
        """What :func:`hybavg.analyze` and :func:`hybavg.compare` take: ``folded`` for a numeric
        fold, else ``system``."""
        return self.folded if self.folded is not None else self.system

    def equations(self) -> list[str]:
        """The derived model's equations as text lines."""
        s = self.system
        lines: list[str] = []
        for m in s.modes:
            label = f"mode {m.name}: " if len(s.modes) > 1 else ""
            lines += [f"{label}{u}' = {to_text(f)}" for u, f in zip(s.states, m.flow, strict=True)]
            for gd in m.guards:
                where = f" where {' and '.join(to_text(x) for x in gd.where)}" if gd.where else ""
                lines.append(f"guard {gd.name} ({m.name} -> {gd.target}): {to_text(gd.expr)} = 0, "
                             f"{gd.direction}{where}")
                lines += [f"  {u}+ = {to_text(r)}" for u, r in zip(s.states, gd.reset, strict=True)]
        if s.averaging is not None:
            fp = ", ".join(f"{k} = {to_text(v)}" for k, v in s.averaging.fixed_point.items())
            lines.append(f"averaging: eps = {s.averaging.eps}; x* = ({fp}); domain {self.form.amplitude} > 0")
        return lines

    def check(self, *, eps: float | None = None, rtol: float = 1e-12, atol: float = 1e-14) -> EquivalenceCheck:
        """Compare the true return maps of the derived and the original model (see the module docstring)."""
        return _check(self, eps=eps, rtol=rtol, atol=atol)


@dataclass(frozen=True, eq=False)
class EquivalenceCheck:
    """Fixed points and multipliers of the derived and the original model's true return maps.

    ``fixed_point_gap`` is |T(R(x_orig*)) - u_derived*|_inf, the original fixed point carried to the
    derived section through the entry guard's reset and the chart; ``multiplier_gap`` the largest
    distance between the sorted multipliers.
    """

    eps: float
    derived_section: str
    original_section: str
    derived_fixed_point: dict[str, float]
    original_fixed_point: dict[str, float]
    original_in_new_coordinates: dict[str, float]
    derived_multipliers: np.ndarray
    original_multipliers: np.ndarray
    fixed_point_gap: float
    multiplier_gap: float
    tolerance: float
    agree: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form."""
        def cl(v: np.ndarray) -> list[list[float]]:
            return [[float(complex(z).real), float(complex(z).imag)] for z in v]
        return {"eps": self.eps, "derived_section": self.derived_section,
                "original_section": self.original_section, "derived_fixed_point": self.derived_fixed_point,
                "original_fixed_point": self.original_fixed_point,
                "original_in_new_coordinates": self.original_in_new_coordinates,
                "derived_multipliers": cl(self.derived_multipliers),
                "original_multipliers": cl(self.original_multipliers),
                "fixed_point_gap": self.fixed_point_gap, "multiplier_gap": self.multiplier_gap,
                "tolerance": self.tolerance, "agree": self.agree}


def _mode_cycle(system: HybridSystem, start: str) -> list[Guard]:
    """The guards of the cycle start -> ... -> start; every mode but ``start`` must have one guard."""
    m = system.mode(start)
    if not m.guards:
        return []
    leaving = [g for g in m.guards if g.target != start]
    if len(leaving) > 1:
        raise DerivationError(f"mode {start!r} has several guards to other modes "
                              f"({[g.name for g in leaving]}): the cycle to fold is ambiguous")
    if not leaving:
        return []
    cycle = [leaving[0]]
    seen = {start}
    while cycle[-1].target != start:
        nxt = system.mode(cycle[-1].target)  # type: ignore[arg-type]
        if nxt.name in seen:
            raise DerivationError(f"the mode cycle from {start!r} does not return to it "
                                  f"(reached {nxt.name!r} twice)")
        seen.add(nxt.name)
        if len(nxt.guards) != 1:
            raise DerivationError(f"mode {nxt.name!r} has {len(nxt.guards)} guards; folding needs exactly one "
                                  "(which one fires is then decided by the flow)")
        cycle.append(nxt.guards[0])
    return cycle


def _closed_form_flow(F: Sequence[sp.Basic], X: Sequence[sp.Symbol], t: sp.Symbol) -> list[sp.Basic] | None:
    """x(t) = sum_n t^n/n! L_F^n x when the Lie series terminates (then it is the exact flow)."""
    out = []
    for x in X:
        term, total, done = x, sp.Integer(0), False
        for n in range(_LIE_ORDER + 1):
            total += term * t**n / sp.factorial(n)
            term = sp.expand(_lie(term, X, F))
            if term == 0:
                done = True
                break
        if not done:
            return None
        out.append(total)
    return out


def _event_root(h: sp.Basic, t: sp.Symbol, direction: str) -> tuple[sp.Basic, sp.Basic] | None:
    """The crossing of h(t) = 0 in ``direction`` when h is a polynomial of degree 1 or 2 in t.

    Returns (t*, h'(t*)) or None. Degree 2: t* = (-c1 + s sqrt(Delta))/(2 c2) with s = +1 rising,
    -1 falling, because h'(t*) = c1 + 2 c2 t* = s sqrt(Delta) (module docstring).
    """
    if direction == "either":
        return None
    s = 1 if direction == "rising" else -1
    try:
        poly = sp.Poly(sp.expand(h), t)
    except sp.PolynomialError:
        return None
    if poly.degree() == 1:
        c1, c0 = poly.all_coeffs()
        return -c0 / c1, c1
    if poly.degree() != 2:
        return None
    c2, c1, c0 = poly.all_coeffs()
    delta = sp.expand(c1**2 - 4 * c0 * c2)
    return (-c1 + s * sp.sqrt(delta)) / (2 * c2), s * sp.sqrt(delta)


def _num(e: sp.Basic, vals: Mapping[sp.Basic, float]) -> float:
    v = complex(sp.N(e.xreplace(dict(vals)), 17))
    if abs(v.imag) > 1e-12 * (1 + abs(v.real)):
        return math.nan
    return v.real


def _phase_origin(form: OscillatorForm) -> sp.Basic:
    """The phase of the upward zero crossing of y (y = 0, y' > 0): 0 ('sin'), -pi/2 ('cos')."""
    return sp.Integer(0) if form.convention == "sin" else -sp.pi / 2


def _phase_at_guard(form: OscillatorForm, gexpr: sp.Basic, where: Sequence[sp.Basic],
                    slow_vals: Mapping[sp.Basic, float], shift: sp.Basic) -> sp.Basic:
    """x1*: the zero of gamma(psi, a)|_{eps=0} in the guard's region, in (c, c + 2 pi], c = ``shift``."""
    psi = form.symbols[form.phase]
    e = form.symbols[form.eps]
    g0 = _simp(gexpr.subs(e, 0))
    try:
        roots = sp.solve(g0, psi)
    except NotImplementedError:  # SymPy has no method for this guard: the chart needs x1* in closed form
        raise DerivationError(f"the guard {to_text(g0)} = 0 (at eps = 0) has no closed-form solution for "
                              f"{form.phase} (SymPy has no method for it): the phase x1* where the cycle "
                              "meets the guard is needed in closed form; write the guard so that it can be "
                              "solved for the phase") from None
    cands = []
    for r in roots:
        if r.free_symbols - set(form.symbols[p] for p in form.source.params):
            continue
        c = _num(shift, slow_vals)
        for k in (-2, -1, 0, 1, 2):
            rk = sp.nsimplify(r + 2 * k * sp.pi) if r.is_number else r + 2 * k * sp.pi
            v = _num(rk, slow_vals)
            if not (c < v <= c + 2 * math.pi + 1e-12):
                continue
            vv = dict(slow_vals)
            vv[psi] = v
            if all(bool(w.xreplace(vv)) for w in where):
                cands.append(rk)
    uniq: list[sp.Basic] = []
    for c in cands:
        if all(abs(_num(c - d, slow_vals)) > 1e-12 for d in uniq):
            uniq.append(c)
    if len(uniq) != 1:
        raise DerivationError(f"the phase x1* where the guard {to_text(g0)} = 0 (at eps = 0) in its region is "
                              f"not unique in ({to_text(shift)}, {to_text(shift)} + 2 pi]: candidates {uniq}")
    return uniq[0]


def _slow_fixed_point(form: OscillatorForm, x1s: sp.Basic, shift: sp.Basic,
                      given: Mapping[str, Any] | None) -> dict[str, sp.Basic]:
    """x2* from f_bar(x2*) = 0, eq. (6) (AveragedSystem), with f_bar per unit phase; a* > 0."""
    psi = form.symbols[form.phase]
    e = form.symbols[form.eps]
    slow = form.states[1:]
    vals = {form.symbols[p]: v for p, v in form.source.params.items()}
    if given:
        out = {}
        for s in slow:
            if s not in given:
                raise DerivationError(f"fixed_point misses {s!r}")
            v = given[s]
            out[s] = sp.sympify(v) if not isinstance(v, str) else parse_expression(
                v, {p: form.symbols[p] for p in form.source.params}, field=f"fixed_point.{s}")
        return out
    fbar = []
    for f in form.flow[1:]:
        F2 = sp.diff(f, e).subs(e, 0) / form.omega
        fbar.append(sp.simplify(sp.integrate(sp.expand(sp.expand_trig(F2)), (psi, shift, x1s)) / (x1s - shift)))
    unknowns = [form.symbols[s] for s in slow]
    try:
        sols = sp.solve(fbar, unknowns, dict=True)
    except NotImplementedError:  # no closed-form zero of f_bar: the DerivationError below asks for
        sols = []                # fixed_point= instead
    good = []
    for sol in sols:
        if set(sol) != set(unknowns):
            continue
        v = _num(sol[unknowns[0]], vals)
        if v > 0 and all(math.isfinite(_num(sol[u], vals)) for u in unknowns):
            good.append(sol)
    if len(good) != 1:
        raise DerivationError(f"f_bar = ({', '.join(to_text(x) for x in fbar)}) = 0 has {len(good)} solutions with "
                              f"{form.amplitude} > 0 (all: {sols}); give fixed_point=")
    return {s: good[0][form.symbols[s]] for s in slow}


def fold_modes(form: OscillatorForm, *, fixed_point: Mapping[str, Any] | None = None,
               numeric: bool | None = None) -> Derivation:
    """Fold every mode of the cycle but the averaged one into the reset (module docstring).

    Parameters
    ----------
    form : OscillatorForm
        The averaged mode in phase-amplitude form.
    fixed_point : mapping, optional
        x2* (slow states -> expressions in the parameters); default: solved from f_bar = 0.
    numeric : bool, optional
        Force the numeric fold (True) or the symbolic one (False, raising when impossible);
        default: symbolic when SymPy can, numeric otherwise.

    Returns
    -------
    Derivation
    """
    src = form.source
    cycle = _mode_cycle(src, form.mode)
    U = [form.symbols[n] for n in form.states]
    vals = {form.symbols[p]: v for p, v in src.params.items()}
    notes = [f"chart: {to_text(form.coordinate)} = {form.amplitude} "
             f"{'sin' if form.convention == 'sin' else 'cos'}({form.phase}), valid for {form.amplitude} > 0"]
    name = f"{src.name}-oscillator"
    desc = f"{src.name}: mode {form.mode} in phase-amplitude form ({form.convention} convention)"
    flow = dict(zip(form.states, form.flow, strict=True))
    if not cycle:
        # no other mode: classical averaging over one turn of the phase (identity reset psi -> 0)
        same = [g for g in src.mode(form.mode).guards]
        if same:
            raise DerivationError(f"mode {form.mode!r} has guards back to itself; only cycles through other "
                                  "modes, or no guards at all, are supported")
        x1s = 2 * sp.pi
        x2s = _slow_fixed_point(form, x1s, sp.Integer(0), fixed_point)
        guard = Guard(name="turn", expr=U[0] - 2 * sp.pi, direction="rising",
                      reset={form.phase: 0, **{s: form.symbols[s] for s in form.states[1:]}})
        system = hybrid_system(name=name, description=desc + ", one turn of the phase as the guard",
                               states=form.states, params=dict(src.params), flow=flow, guards=[guard],
                               averaging={"phase": form.phase, "slow": list(form.states[1:]), "eps": form.eps,
                                          "fixed_point": {form.phase: x1s, **x2s}})
        notes.append("no other mode: the guard psi = 2 pi with the identity reset closes the phase circle")
        return Derivation(form=form, system=system, method="none", notes=tuple(notes))

    exit_g, entry_g = cycle[0], cycle[-1]
    gexpr = _simp(form.to_new(exit_g.expr))
    where = tuple(form.to_new(w) for w in exit_g.where)
    t = sp.Dummy("t", real=True)
    steps: list[FoldStep] = []
    want_numeric = bool(numeric)
    # the phase after the return is the upward zero crossing of y (checked below, and x* found again
    # if the return lands elsewhere)
    shift = _phase_origin(form)
    x1s, x2s = _fixed_point(form, gexpr, where, fixed_point, shift)
    fp_vals = dict(vals)
    fp_vals.update({form.symbols[k]: _num(v, vals) for k, v in x2s.items()})
    fp_vals[U[0]] = _num(x1s, vals)
    x = {s: form.chart[s] for s in src.states}   # state as a function of the liftoff point u
    x = _apply_reset(src, exit_g, x)
    if not want_numeric:
        for gd in cycle[1:]:
            m = src.guard_mode(gd.name)
            F = [src.expand(f) for f in m.flow]
            X = list(src.state_symbols)
            xt = _closed_form_flow(F, X, t)
            if xt is None:
                detail = f"the Lie series of mode {m.name!r}'s flow does not terminate: no closed form"
                if numeric is False:
                    raise DerivationError(detail)
                want_numeric = True
                notes.append(detail)
                break
            h = src.expand(gd.expr).xreplace(dict(zip(X, xt, strict=True)))
            root = _event_root(h, t, gd.direction)
            if root is None:
                detail = (f"guard {gd.name!r} along mode {m.name!r}'s flow is not a polynomial of degree <= 2 in t "
                          f"(or its direction is 'either'): no closed-form event time")
                if numeric is False:
                    raise DerivationError(detail)
                want_numeric = True
                notes.append(detail)
                break
            tau, hdot = root
            entry = {src.symbol(s): x[s] for s in src.states}
            tau_u = tau.xreplace(entry)
            x = {s: xt[i].xreplace({t: tau}).xreplace(entry) for i, s in enumerate(src.states)}
            steps.append(FoldStep(mode=m.name, guard=gd.name, method="symbolic", flight_time=tau_u,
                                  detail=f"Lie series terminates; {gd.direction} root of a polynomial in t: "
                                         f"tau = {to_text(tau)}"))
            _check_root(steps[-1], hdot.xreplace(entry), gd, x, form, fp_vals, notes)
            x = _apply_reset(src, gd, x)
    if want_numeric:
        der = _numeric_chart_model(form, cycle, notes, name, desc)
        folded = _numerically_folded(der, gexpr, where, x1s, x2s, shift)
        return replace(der, folded=folded)

    # back to the new coordinates: u+ = T(x)
    psub = {src.symbol(p): form.symbols[p] for p in src.params}
    yv = _simp(form.coordinate.xreplace({**psub, **{src.symbol(s): x[s] for s in src.states}}))
    ydv = _simp(_lie(form.coordinate, src.state_symbols, [src.expand(f) for f in src.mode(form.mode).flow])
                .xreplace({**psub, **{src.symbol(s): x[s] for s in src.states}}))
    w = form.omega
    # a+ = sqrt(y^2 + (y'/omega)^2) with the radicand expanded, not split into factors (a > 0 is
    # known during the derivation, but the model's symbols are only real)
    a_plus = sp.sqrt(sp.expand(_simp(yv**2 + (ydv / w) ** 2)))
    if yv == 0:
        # on the entry guard y = 0: psi+ is 0 where y' > 0 and pi where y' < 0 ('sin'); checked at x*
        yd_star = _num(ydv, fp_vals)
        if form.convention == "sin":
            psi_plus = sp.Integer(0) if yd_star > 0 else sp.pi
        else:
            psi_plus = -sp.pi / 2 if yd_star > 0 else sp.pi / 2
        notes.append(f"at the return to mode {form.mode!r}: y = 0 identically and y' = {yd_star:.12g} "
                     f"at x*, so {form.phase}+ = {to_text(psi_plus)}")
        if psi_plus != shift:
            x1s, x2s = _fixed_point(form, gexpr, where, fixed_point, psi_plus)
    else:
        psi_plus = _simp(form.inverse[0].xreplace({**psub, **{src.symbol(s): x[s] for s in src.states}}))
    others = {s: _simp(x[s]) for s in form.states[2:]}
    reset = {form.phase: psi_plus, form.amplitude: a_plus, **others}
    guard = Guard(name=exit_g.name, expr=gexpr, direction=exit_g.direction, where=where, reset=reset)
    shift_ok = psi_plus.is_number
    if not shift_ok:
        notes.append("pi_1 R is not constant: Def. 1(v)(a) fails for the derived model")
    system = hybrid_system(name=name, description=desc + ", other modes folded into the reset",
                           states=form.states, params=dict(src.params), flow=flow, guards=[guard],
                           averaging={"phase": form.phase, "slow": list(form.states[1:]), "eps": form.eps,
                                      "fixed_point": {form.phase: x1s, **x2s}})
    return Derivation(form=form, system=system, method="symbolic", steps=tuple(steps), exit_guard=exit_g.name,
                      entry_guard=entry_g.name, notes=tuple(notes))


def _apply_reset(src: HybridSystem, g: Guard, x: Mapping[str, sp.Basic]) -> dict[str, sp.Basic]:
    sub = {src.symbol(s): x[s] for s in src.states}
    return {s: src.expand(r).xreplace(sub) for s, r in zip(src.states, g.reset, strict=True)}


def _fixed_point(form: OscillatorForm, gexpr: sp.Basic, where: Sequence[sp.Basic],
                 given: Mapping[str, Any] | None, shift: sp.Basic) -> tuple[sp.Basic, dict[str, sp.Basic]]:
    """x* = (x1*, x2*) for a cycle whose phase starts at c = ``shift`` (pi_1 R = c, Def. 1(v)(a))."""
    vals = {form.symbols[p]: v for p, v in form.source.params.items()}
    # x1* does not depend on x2 at eps = 0 (Def. 1 footnote); evaluate the region at a = 1 first
    probe = dict(vals)
    probe.update({form.symbols[s]: 1.0 for s in form.states[1:]})
    x1s = _phase_at_guard(form, gexpr, where, probe, shift)
    x2s = _slow_fixed_point(form, x1s, shift, given)
    return x1s, x2s


def _check_root(step: FoldStep, hdot: sp.Basic, gd: Guard, x_event: Mapping[str, sp.Basic],
                form: OscillatorForm, fp: Mapping[sp.Basic, float], notes: list[str]) -> None:
    """Check t* > 0, h'(t*) != 0 with the guard's sign, and the guard's region, at the nominal cycle x*."""
    src = form.source
    tau = _num(step.flight_time, fp)  # type: ignore[arg-type]
    hd = _num(hdot, fp)
    sign = 1 if gd.direction == "rising" else -1
    xe = {src.symbol(s): _num(v, fp) for s, v in x_event.items()}
    xe.update({src.symbol(p): v for p, v in src.params.items()})
    in_region = all(bool(w.xreplace(xe)) for w in (src.expand(w) for w in gd.where))
    if not (tau > 0 and sign * hd > 0 and in_region):
        raise DerivationError(f"the closed-form event of guard {gd.name!r} is not the next {gd.direction} crossing at "
                              f"the nominal cycle: tau = {tau}, h'(tau) = {hd}, in its region: {in_region}")
    notes.append(f"guard {gd.name!r}: at x* the flight time is tau = {tau:.12g} > 0 and h'(tau) = {hd:.12g} "
                 f"({gd.direction}, Delta > 0), in its region: the root is the next crossing")


def _numeric_chart_model(form: OscillatorForm, cycle: Sequence[Guard], notes: list[str], name: str,
                         desc: str) -> Derivation:
    """Every mode of the cycle in the (psi, a) chart; the engine integrates the folded modes."""
    src = form.source
    U = [form.symbols[n] for n in form.states]
    modes = []
    for m in src.modes:
        if m.name == form.mode:
            fl = form.flow
        else:
            Fx = sp.Matrix([form.to_new(f) for f in m.flow])
            DX = sp.Matrix([[sp.diff(form.chart[s], u) for u in U] for s in src.states])
            fl = tuple(_simp(c) for c in DX.LUsolve(Fx))
        guards = []
        for gd in m.guards:
            xr = _apply_reset(src, gd, {s: form.chart[s] for s in src.states})
            identity = all(_is_zero(xr[s] - form.chart[s]) for s in src.states)
            if not identity:
                raise DerivationError(f"numeric folding supports identity resets in the chart only; guard "
                                      f"{gd.name!r} changes the state")
            reset: dict[str, Any] = {n: form.symbols[n] for n in form.states}
            if gd.target == form.mode:
                # the phase is continuous along the cycle and reaches 2 pi at the return (y = 0, y' > 0)
                reset[form.phase] = U[0] - 2 * sp.pi
            guards.append(Guard(name=gd.name, expr=_simp(form.to_new(gd.expr)), direction=gd.direction,
                                where=tuple(form.to_new(w) for w in gd.where), reset=reset, target=gd.target))
        modes.append(Mode(name=m.name, flow=dict(zip(form.states, fl, strict=True)), guards=tuple(guards)))
    system = hybrid_system(name=name, description=desc + ", other modes kept in the same chart (numeric fold)",
                           states=form.states, params=dict(src.params), modes=modes)
    notes.append("numeric fold: the other modes are integrated by the engine in the (psi, a) chart, with the "
                 "variational equations and the saltation correction (exact Jacobian)")
    return Derivation(form=form, system=system, method="numeric", exit_guard=cycle[0].name,
                      entry_guard=cycle[-1].name, notes=tuple(notes))


def _numerically_folded(der: Derivation, gexpr: sp.Basic, where: Sequence[sp.Basic], x1s: sp.Basic,
                        x2s: Mapping[str, sp.Basic], shift: sp.Basic) -> NumericallyFoldedModel:
    """The averaged mode alone, its exit guard's reset being :func:`folded_reset` (a numeric reset
    landing on the phase ``shift``), and the engine on the chart model as its true map."""
    form = der.form
    plan = _fold_plan(form)
    names = list(form.source.params)

    def evaluate(x: np.ndarray, params: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray]:
        out, J, _ = plan.evaluate([float(v) for v in x], [float(params[p]) for p in names],
                                  rtol=FOLD_RTOL, atol=FOLD_ATOL, t_max=100.0)
        return out, J

    exit_g = form.source.guard(str(der.exit_guard))
    placeholder = {form.phase: shift, **{s: form.symbols[s] for s in form.states[1:]}}
    system = hybrid_system(
        name=der.system.name, description=der.system.description.replace(
            "other modes kept in the same chart (numeric fold)", "other modes folded numerically into the reset"),
        states=form.states, params=dict(form.source.params), flow=dict(zip(form.states, form.flow, strict=True)),
        guards=[Guard(name=exit_g.name, expr=gexpr, direction=exit_g.direction, where=tuple(where),
                      reset=placeholder)],
        averaging={"phase": form.phase, "slow": list(form.states[1:]), "eps": form.eps,
                   "fixed_point": {form.phase: x1s, **x2s}})
    steps = " -> ".join(m.name for m in plan.modes)
    reset = NumericReset(evaluate=evaluate, phase=shift, accuracy=10 * FOLD_RTOL,
                         description=f"the flow-to-event map of mode(s) {steps} (SciPy DOP853, rtol {FOLD_RTOL:g}, "
                                     "variational equations and saltation)")
    return NumericallyFoldedModel(system=system, reset=reset, true_map=_chart_true_map(der, shift),
                                  true_map_method=f"hybavg.return_map on the chart model (section {der.entry_guard})")


FOLD_RTOL = 1e-12      # integration tolerances of the numeric folded reset
FOLD_ATOL = 1e-14


def _chart_true_map(der: Derivation, shift: sp.Basic) -> Any:
    """The true return map of the folded model: the compiled engine on the chart model, section the
    entry guard (conjugate to the folded map on {psi = c} by that guard's reset, psi -> psi - 2 pi)."""
    form = der.form
    chart = der.system
    slow = list(form.states[1:])

    def true_map(system: HybridSystem, guess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        from .return_map import return_map

        at = chart.with_params(**dict(system.params))
        ref = {form.phase: _num(shift, {form.symbols[p]: v for p, v in at.params.items()}) + 2 * math.pi,
               **{s: float(v) for s, v in zip(slow, np.atleast_1d(guess), strict=True)}}
        rm = return_map(at, section=der.entry_guard, coords=slow, on="guard", reference=ref)
        fp = rm.fixed_point([ref[c] for c in rm.coords])
        return np.asarray(fp.point, dtype=float), np.atleast_2d(np.asarray(fp.jacobian, dtype=float))
    return true_map


# ====================================================================== one call
def declared_oscillator(model: HybridSystem | str) -> dict[str, str] | None:
    """The ``[oscillator]`` table of the model's file (built-in or path), or None.

    The table (keys ``mode``, ``coordinate`` and optionally ``omega``, ``eps``, ``convention``,
    ``phase``, ``amplitude``, all strings) declares the arguments of :func:`derive`; the model file's
    system itself is the physical model as written. The file is read again as data (TOML only).
    """
    from .model.files import builtin_models, builtin_text, tomllib

    if isinstance(model, HybridSystem):
        src = model.source
        if not src:
            return None
        name = src[len("<built-in "):-1] if src.startswith("<built-in ") and src.endswith(">") else None
    else:
        src, name = str(model), (str(model) if str(model) in builtin_models() else None)
    try:
        if name is not None:
            text = builtin_text(name)
        else:
            from pathlib import Path

            text = Path(src).read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, hybavg_errors.ModelError):
        return None
    table = data.get("oscillator")
    return dict(table) if isinstance(table, dict) else None


def derive(model: HybridSystem | str, mode: str | None = None, coordinate: Any = None, *,
           omega: Any = None, eps: str | None = None, convention: str | None = None, phase: str | None = None,
           amplitude: str | None = None, fixed_point: Mapping[str, Any] | None = None,
           numeric: bool | None = None) -> Derivation:
    """:func:`oscillator_form` followed by :func:`fold_modes`: the physical model to the averageable one.

    Without ``coordinate`` the model file's ``[oscillator]`` table (:func:`declared_oscillator`) gives
    the mode, the coordinate and the options not passed here.

    Parameters
    ----------
    model : HybridSystem or str
        The physical model (a system, a built-in name or a model-file path).
    mode : str, optional
        The mode whose flow is a weakly perturbed oscillator y'' + omega^2 y = eps g (not needed for
        a single-mode model).
    coordinate : str or SymPy expression, optional
        The oscillator coordinate y as an expression in the states (the hopper's z0 - z).
    omega, eps : optional
        The nominal frequency (an expression) and the small parameter's name; found from the flow
        when not given (see :func:`oscillator_form`).
    convention : {'sin', 'cos'}, optional
        The phase convention: y = a sin(psi) (the paper's hopper) or y = a cos(psi).
    phase, amplitude : str, optional
        Names of the new states (default ``psi`` and ``a``).
    fixed_point : mapping, optional
        The averaging fixed point x* of the folded model, when it is not found by itself.
    numeric : bool, optional
        Fold the other modes numerically (a compiled flow-to-event map) instead of symbolically;
        default: symbolically when SymPy solves the flight in closed form, else numerically.

    A derivation is remembered for the process (systems are immutable): the same model (same
    structure, parameter values and name) with the same options gives the same :class:`Derivation`.
    """
    if not isinstance(model, HybridSystem):
        from .model.files import load_model

        model = load_model(model)
    key = (model.structure_key(), tuple(model.params.items()), model.name, model.description, model.source, mode,
           None if coordinate is None else str(coordinate), None if omega is None else str(omega), eps, convention,
           phase, amplitude, None if fixed_point is None else tuple((k, str(v)) for k, v in fixed_point.items()),
           numeric)
    hit = _DERIVATIONS.get(key)
    if hit is None:
        hit = _derive(model, mode, coordinate, omega=omega, eps=eps, convention=convention, phase=phase,
                      amplitude=amplitude, fixed_point=fixed_point, numeric=numeric)
        if len(_DERIVATIONS) >= 32:
            _DERIVATIONS.pop(next(iter(_DERIVATIONS)))
        _DERIVATIONS[key] = hit
    return hit


# (structure, parameter values, name, options) -> Derivation, oldest first.
_DERIVATIONS: dict[tuple[Any, ...], Derivation] = {}


def _derive(model: HybridSystem, mode: str | None, coordinate: Any, *, omega: Any, eps: str | None,
            convention: str | None, phase: str | None, amplitude: str | None,
            fixed_point: Mapping[str, Any] | None, numeric: bool | None) -> Derivation:
    """:func:`derive` without the memo."""
    if coordinate is None:
        decl = declared_oscillator(model)
        if decl is None:
            raise DerivationError("give the oscillator coordinate (MODE:EXPR), or declare it in the model file's "
                                  "[oscillator] table")
        mode = decl.get("mode") if mode is None else mode
        coordinate = decl["coordinate"]
        omega = decl.get("omega") if omega is None else omega
        eps = decl.get("eps") if eps is None else eps
        convention = decl.get("convention") if convention is None else convention
        phase = decl.get("phase") if phase is None else phase
        amplitude = decl.get("amplitude") if amplitude is None else amplitude
    form = oscillator_form(model, mode, coordinate, omega=omega, eps=eps, convention=convention or "sin",
                           phase=phase or "psi", amplitude=amplitude or "a")
    return fold_modes(form, fixed_point=fixed_point, numeric=numeric)


def parse_oscillator_spec(spec: str) -> tuple[str | None, str]:
    """'MODE:EXPR' (or just 'EXPR' for a single-mode model) -> (mode, expr)."""
    mode, sep, expr = str(spec).partition(":")
    if not sep:
        return None, mode.strip()
    if not mode.strip() or not expr.strip():
        raise DerivationError(f"--oscillator {spec!r}: expected MODE:EXPR, e.g. stance:z0-z")
    return mode.strip(), expr.strip()


# ====================================================================== equivalence
def _sorted_eigs(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=complex)
    return v[np.lexsort((v.imag, v.real))]


def _check(der: Derivation, *, eps: float | None, rtol: float, atol: float) -> EquivalenceCheck:
    from .return_map import return_map

    form = der.form
    src = form.source
    system = der.system
    if eps is not None:
        src = src.with_params(**{form.eps: float(eps)})
        system = system.with_params(**{form.eps: float(eps)})
    if der.entry_guard is None:
        raise DerivationError("the original model has no cycle through other modes: there is no pair of return "
                              "maps to compare (the derived model only adds the guard psi = 2 pi)")
    if der.method == "symbolic":
        Pd = return_map(system, rtol=rtol, atol=atol)
        fpd = Pd.fixed_point()
        u_star = dict(zip(system.states, fpd.state, strict=True))
        dsec = f"{der.exit_guard} (reset image {form.phase} = 0)"
    else:
        avg_ref = _numeric_reference(der, system)
        Pd = return_map(system, section=der.entry_guard, on="guard", reference=avg_ref, rtol=rtol, atol=atol)
        fpd = Pd.fixed_point([avg_ref[c] for c in Pd.coords])
        u_star = dict(zip(system.states, fpd.state, strict=True))
        u_star[form.phase] = u_star[form.phase] - 2 * math.pi
        dsec = f"{der.entry_guard} (guard)"
    # the original model's section: the guard re-entering the averaged mode, near X(u*)
    ref = _chart_numeric(form, u_star, src)
    Po = return_map(src, section=der.entry_guard, on="guard", reference=ref, rtol=rtol, atol=atol)
    fpo = Po.fixed_point([ref[c] for c in Po.coords])
    x_after = _reset_numeric(src, der.entry_guard, fpo.state)
    u_o = _inverse_with(form, src, x_after)
    gap = max(abs(u_o[k] - u_star[k]) for k in form.states)
    ed, eo = _sorted_eigs(fpd.eigenvalues), _sorted_eigs(fpo.eigenvalues)
    mgap = float(np.max(np.abs(ed - eo))) if ed.shape == eo.shape else math.inf
    tol = 1e-9
    return EquivalenceCheck(eps=float(system.params[form.eps]), derived_section=dsec,
                            original_section=f"{der.entry_guard} (guard)",
                            derived_fixed_point={k: float(v) for k, v in u_star.items()},
                            original_fixed_point=dict(zip(src.states, map(float, fpo.state), strict=True)),
                            original_in_new_coordinates=u_o, derived_multipliers=ed, original_multipliers=eo,
                            fixed_point_gap=float(gap), multiplier_gap=mgap, tolerance=tol,
                            agree=bool(gap <= tol and mgap <= tol))


def _numeric_reference(der: Derivation, system: HybridSystem) -> dict[str, float]:
    """A point on the entry guard of the chart model near the nominal cycle: psi = c + 2 pi, a from f_bar."""
    form = der.form
    exit_g = form.source.guard(str(der.exit_guard))
    gexpr = _simp(form.to_new(exit_g.expr))
    where = tuple(form.to_new(w) for w in exit_g.where)
    shift = _phase_origin(form)
    _, x2s = _fixed_point(form, gexpr, where, None, shift)
    vals = {form.symbols[p]: v for p, v in system.params.items()}
    out = {form.phase: _num(shift, vals) + 2 * math.pi}
    out.update({k: _num(v, vals) for k, v in x2s.items()})
    return out


def _chart_numeric(form: OscillatorForm, u: Mapping[str, float], src: HybridSystem) -> dict[str, float]:
    vals: dict[sp.Basic, float] = {form.symbols[p]: v for p, v in src.params.items()}
    vals.update({form.symbols[k]: float(v) for k, v in u.items()})
    return {s: _num(form.chart[s], vals) for s in src.states}


def _reset_numeric(src: HybridSystem, guard: str, x: Sequence[float] | np.ndarray) -> dict[str, float]:
    g = src.guard(guard)
    vals = {src.symbol(p): v for p, v in src.params.items()}
    vals.update({src.symbol(s): float(v) for s, v in zip(src.states, x, strict=True)})
    return {s: _num(src.expand(r), vals) for s, r in zip(src.states, g.reset, strict=True)}


def _inverse_with(form: OscillatorForm, src: HybridSystem, x: Mapping[str, float]) -> dict[str, float]:
    vals = {src.symbol(p): v for p, v in src.params.items()}
    vals.update({src.symbol(s): float(x[s]) for s in src.states})
    out = {form.phase: _num(form.inverse[0], vals), form.amplitude: _num(form.inverse[1], vals)}
    out.update({s: float(x[s]) for s in form.states[2:]})
    return out



# ====================================================================== numeric folded reset
@dataclass(frozen=True, eq=False)
class FoldedResetValue:
    """R(u) and its Jacobian DR(u) in the new coordinates, from :func:`folded_reset`."""

    u: dict[str, float]               # the point on the exit guard
    value: dict[str, float]           # R(u)
    jacobian: np.ndarray              # DR(u), rows and columns in the order of the new states
    flight_times: tuple[float, ...]   # the event time of each folded mode


def folded_reset(der: Derivation, u: Mapping[str, float], *, params: Mapping[str, float] | None = None,
                 rtol: float = 1e-12, atol: float = 1e-14, t_max: float = 100.0) -> FoldedResetValue:
    r"""The folded reset R = T o R_k o Phi_k(tau_k) o ... o R_1 o X and its exact Jacobian, numerically.

    Each folded mode is integrated (SciPy DOP853) together with its variational equation
    dPhi/dt = DF Phi until its guard fires in its direction and region; at the event the Jacobian
    gets the saltation factor I - F Dh / (Dh . F) (eq. (3) (gradTTI): d tau = -Dh dx / (Dh . F)), then the
    guard's reset and its Jacobian. The chart's Jacobians DX and DT close the chain, so DR is exact
    to the integration tolerance. This is the flow-to-event map of a fold that SymPy cannot do in
    closed form; for one it can, it reproduces the symbolic reset (tested).

    Parameters
    ----------
    der : Derivation
        From :func:`derive` (any method: the cycle is taken from the original model).
    u : mapping
        The point on the exit guard, in the new coordinates.
    params : mapping, optional
        Parameter values replacing the model's.
    rtol, atol, t_max : float
        Integration tolerances and the longest flight allowed.

    Raises
    ------
    DerivationError
        When a folded mode's guard is not reached within ``t_max`` or is reached tangentially.
    """
    form = der.form
    if der.exit_guard is None:
        raise DerivationError("the model has no other modes to fold")
    plan = _fold_plan(form)
    pv = [float(params[p]) if params and p in params else float(form.source.params[p]) for p in form.source.params]
    uv = [float(u[k]) for k in form.states]
    out, J, times = plan.evaluate(uv, pv, rtol=rtol, atol=atol, t_max=t_max)
    return FoldedResetValue(u=dict(zip(form.states, uv, strict=True)),
                            value=dict(zip(form.states, map(float, out), strict=True)), jacobian=J,
                            flight_times=tuple(times))


@dataclass(frozen=True)
class _FoldedMode:
    """One folded mode, lambdified over (states, parameters): flow, its Jacobian, the guard, its region."""

    name: str
    guard: str
    f: Any
    df: Any
    h: Any
    dh: Any
    region: tuple[Any, ...]  # the where margins (positive inside)
    direction: float
    reset: Any
    dreset: Any


class _FoldPlan:
    """The pieces of :func:`folded_reset`, lambdified once for a form (parameter values come per call)."""

    def __init__(self, form: OscillatorForm) -> None:
        src = form.source
        cycle = _mode_cycle(src, form.mode)
        X = list(src.state_symbols)
        P = list(src.param_symbols)
        self.n = len(X)
        U = [form.symbols[k] for k in form.states]
        Pu = [form.symbols[p] for p in src.params]
        Xu = sp.Matrix([form.chart[s] for s in src.states])
        self.chart = sp.lambdify([U, Pu], Xu, "numpy")
        self.dchart = sp.lambdify([U, Pu], Xu.jacobian(U), "numpy")

        def lam(expr: Any) -> Any:
            return sp.lambdify([X, P], expr, "numpy")

        def reset_of(g: Guard) -> tuple[Any, Any]:
            R = sp.Matrix([src.expand(r) for r in g.reset])
            return lam(R), lam(R.jacobian(X))

        self.first = reset_of(cycle[0])
        self.modes = []
        for gd in cycle[1:]:
            m = src.guard_mode(gd.name)
            F = sp.Matrix([src.expand(f) for f in m.flow])
            h = src.expand(gd.expr)
            self.modes.append(_FoldedMode(
                name=m.name, guard=gd.name, f=lam(F), df=lam(F.jacobian(X)), h=lam(h),
                dh=lam(sp.Matrix([h]).jacobian(X)), region=tuple(lam(where_margin(src.expand(w))) for w in gd.where),
                direction={"rising": 1.0, "falling": -1.0, "either": 0.0}[gd.direction], reset=reset_of(gd)[0],
                dreset=reset_of(gd)[1]))
        T = sp.Matrix([*form.inverse, *[src.symbol(s) for s in form.states[2:]]])
        self.T, self.DT = lam(T), lam(T.jacobian(X))

    def evaluate(self, uv: Sequence[float], pv: Sequence[float], *, rtol: float, atol: float, t_max: float
                 ) -> tuple[np.ndarray, np.ndarray, list[float]]:
        """(R(u), DR(u), flight times) at the chart point ``uv`` and parameter values ``pv``."""
        x = np.array(self.chart(list(uv), list(pv)), float).ravel()
        J = np.array(self.dchart(list(uv), list(pv)), float)
        J = np.array(self.first[1](list(x), list(pv)), float) @ J
        x = np.array(self.first[0](list(x), list(pv)), float).ravel()
        times = []
        for m in self.modes:
            xe, Phi, te = self._flow_to_event(m, x, pv, rtol, atol, t_max)
            Fe = np.array(m.f(list(xe), list(pv)), float).ravel()
            Dh = np.array(m.dh(list(xe), list(pv)), float).ravel()
            rate = float(Dh @ Fe)
            if rate == 0 or not math.isfinite(rate):
                raise DerivationError(f"guard {m.guard!r} reached tangentially (Dh . F = {rate})")
            saltation = np.eye(self.n) - np.outer(Fe, Dh) / rate
            J = np.array(m.dreset(list(xe), list(pv)), float) @ saltation @ Phi @ J
            x = np.array(m.reset(list(xe), list(pv)), float).ravel()
            times.append(te)
        out = np.array(self.T(list(x), list(pv)), float).ravel()
        J = np.array(self.DT(list(x), list(pv)), float) @ J
        return out, J, times

    def _flow_to_event(self, m: _FoldedMode, x: np.ndarray, pv: Sequence[float], rtol: float, atol: float,
                       t_max: float) -> tuple[np.ndarray, np.ndarray, float]:
        from scipy.integrate import solve_ivp

        n = self.n
        p = list(pv)

        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            xs, Phi = y[:n], y[n:].reshape(n, n)
            return np.concatenate([np.array(m.f(list(xs), p), float).ravel(),
                                   (np.array(m.df(list(xs), p), float) @ Phi).ravel()])

        def event(t: float, y: np.ndarray) -> float:
            return float(m.h(list(y[:n]), p))

        event.terminal = False  # type: ignore[attr-defined]
        event.direction = m.direction  # type: ignore[attr-defined]
        sol = solve_ivp(rhs, (0.0, t_max), np.concatenate([x, np.eye(n).ravel()]), method="DOP853",
                        rtol=rtol, atol=atol, events=event, dense_output=False)
        for te, ye in zip(sol.t_events[0], sol.y_events[0], strict=True):
            if te > 0 and all(float(r(list(ye[:n]), p)) > 0 for r in m.region):
                return ye[:n], ye[n:].reshape(n, n), float(te)
        raise DerivationError(f"guard {m.guard!r} of mode {m.name!r} not reached within t = {t_max}")


_PLANS: dict[int, tuple[OscillatorForm, _FoldPlan]] = {}


def _fold_plan(form: OscillatorForm) -> _FoldPlan:
    hit = _PLANS.get(id(form))
    if hit is None or hit[0] is not form:
        if len(_PLANS) >= 16:
            _PLANS.pop(next(iter(_PLANS)))
        hit = (form, _FoldPlan(form))
        _PLANS[id(form)] = hit
    return hit[1]
