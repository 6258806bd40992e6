"""Numbers: the core at one parameter vector, flows to the guard, R_bar and tau, f_bar by quadrature.

:class:`_Num` lambdifies F, gamma, R and their Jacobians at the parameter values; :func:`_setup`
prepares a model and picks the guard through x*; :func:`time_to_event` (eq. (1) (TTI)) and
:func:`reduced_reset` (eq. (2) (vftRst)) are the public numeric helpers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from ..errors import AnalysisError, GuardNotReachedError, UnsupportedModelError
from ..model import HybridSystem
from ..model.system import where_margin
from .core import GuardPieces, _Core, _core, _guard_sym, _GuardSym
from .results import _fmt

if TYPE_CHECKING:
    from .folded import NumericallyFoldedModel, NumericReset

ODE_RTOL = 1e-12       # solve_ivp tolerances for tau, R_bar and the reference true map
ODE_ATOL = 1e-14
COMPLEX_STEP = 1e-20   # step of the complex-step derivative in eps (numeric fallback for S1)


def _lam(args: Sequence[sp.Symbol], expr: Any) -> Callable[..., Any]:
    # complex infinity (e.g. log(0) or 1/0 met symbolically) has no NumPy printer: make it NaN
    if isinstance(expr, sp.Basic | sp.MatrixBase) and expr.has(sp.zoo):
        expr = expr.xreplace({sp.zoo: sp.nan})
    return sp.lambdify(args, expr, modules="numpy", cse=True)


class _Num:
    """Numeric form of the core at one parameter vector (parameters substituted, states free)."""

    def __init__(self, core: _Core, params: Mapping[str, float], g: _GuardSym,
                 reset: NumericReset | None = None) -> None:
        self.core = core
        self.params = dict(params)
        self.numeric_reset = reset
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
        if reset is None:
            R = sp.Matrix(g.reset).xreplace(sub)
            self._R = _lam([X], R)
            self._DR = _lam([X], R.jacobian(Xm))
        self._margins = [_lam([X], where_margin(w).xreplace(sub)) for w in g.where]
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
        if self.numeric_reset is not None:
            return np.asarray(self.numeric_reset.evaluate(np.asarray(x, dtype=float), self.params)[0],
                              dtype=float).reshape(-1)
        return np.asarray(self._R(x), dtype=float).reshape(-1)

    def DR(self, x: np.ndarray) -> np.ndarray:
        if self.numeric_reset is not None:
            return np.asarray(self.numeric_reset.evaluate(np.asarray(x, dtype=float), self.params)[1],
                              dtype=float).reshape(self.n1, self.n1)
        return np.asarray(self._DR(x), dtype=float).reshape(self.n1, self.n1)

    def in_region(self, x: np.ndarray) -> bool:
        return all(float(m(x)) > 0 for m in self._margins)

    def point(self, x1: float, x2: Sequence[float] | np.ndarray) -> np.ndarray:
        x = np.empty(self.n1)
        x[self.ip] = x1
        x[list(self.islow)] = x2
        return x


def _flow_to_guard_near(num: _Num, x0: np.ndarray, t_max: float) -> tuple[float, np.ndarray]:
    """eq. (1) (TTI): the root tau of gamma(Phi(t, x0)) nearest t = 0, |tau| <= t_max (forward or backward)."""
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


def _shift(core: _Core, g: _GuardSym, num: _Num) -> sp.Expr:
    """c = pi_1 R (the numeric reset's phase when the reset is numeric)."""
    reset = num.numeric_reset
    return _guard_sym(core, g, numeric_shift=None if reset is None else reset.phase).shift


def _nominal_time(core: _Core, num: _Num, shift: float) -> float:
    om = abs(num.value(core.omega)) if core.omega != 0 else 1.0
    return abs(num.value(core.x1s) - shift) / max(om, 1e-300)


# ====================================================================== public numeric helpers
def _prepare(model: HybridSystem | str, eps: float | None) -> HybridSystem:
    if isinstance(model, str):
        from ..model.files import load_model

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
    return np.array([system.fixed_point_value(s) for s in avg.slow])


def _choose_guard(core: _Core, num_for: Callable[[_GuardSym], _Num], xs: np.ndarray) -> tuple[_GuardSym, str]:
    guards = core.guards
    if len(guards) == 1:
        return guards[0], ""
    exact = [g for g in guards if _guard_sym(core, g).gamma_at_xs == 0]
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


def _unwrap(model: HybridSystem | str | NumericallyFoldedModel) -> tuple[HybridSystem | str, NumericReset | None]:
    """(the model, its numeric reset or None)."""
    from .folded import NumericallyFoldedModel

    if isinstance(model, NumericallyFoldedModel):
        return model.system, model.reset
    return model, None


def _setup(model: HybridSystem | str, eps: float | None, guard: str | None = None,
           reset: NumericReset | None = None) -> tuple[HybridSystem, _Core, _GuardSym, _Num, str]:
    """The prepared model, its core, the guard through x*, its numeric form and a note on the choice.

    With ``reset`` the guard's reset is that numeric one (:class:`~.folded.NumericReset`)."""
    system = _prepare(model, eps)
    core = _core(system)
    params = dict(system.params)
    nums: dict[str, _Num] = {}

    def num_for(g: _GuardSym) -> _Num:
        if g.name not in nums:
            # the numeric form (lambdified F, gamma, R and their Jacobians) depends only on the core,
            # the guard and the parameter values: reuse it across calls (reduced_reset per point)
            key = (id(core), g.name, tuple(sorted(params.items())), id(reset))
            hit = _NUM_CACHE.get(key)
            if hit is None or hit[0] is not core or hit[1].numeric_reset is not reset:
                if len(_NUM_CACHE) >= 64:
                    _NUM_CACHE.pop(next(iter(_NUM_CACHE)))
                hit = (core, _Num(core, params, g, reset))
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


def time_to_event(model: HybridSystem | str | NumericallyFoldedModel, x2: Sequence[float], *, eps: float | None = None,
                  guard: str | None = None) -> float:
    """tau(x1*, x2) of eq. (1) (TTI): the flow time from (x1*, x2) to the guard (negative: backward flow).

    Parameters
    ----------
    model : HybridSystem, str or NumericallyFoldedModel
        An averageable model (or a built-in name / model-file path, or a model whose reset is
        numeric).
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
    base, reset = _unwrap(model)
    system, core, g, num, _ = _setup(base, eps, guard, reset)
    x0 = num.point(num.value(core.x1s), x2)
    t_max = 0.25 * _nominal_time(core, num, num.value(_shift(core, g, num)))
    return _flow_to_guard_near(num, x0, t_max)[0]


def reduced_reset(model: HybridSystem | str | NumericallyFoldedModel, x2: Sequence[float], *, eps: float | None = None,
                  guard: str | None = None) -> np.ndarray:
    """R_bar(x2) = pi_2 R(Phi(tau(x1*, x2), (x1*, x2))), eq. (2) (vftRst), by root finding on eq. (1) (TTI).

    Parameters
    ----------
    model : HybridSystem, str or NumericallyFoldedModel
        An averageable model (a numerically folded one: R from its numeric reset).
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
    base, reset = _unwrap(model)
    system, core, g, num, _ = _setup(base, eps, guard, reset)
    x0 = num.point(num.value(core.x1s), x2)
    t_max = 0.25 * _nominal_time(core, num, num.value(_shift(core, g, num)))
    _, y = _flow_to_guard_near(num, x0, t_max)
    return num.R(y)[list(core.islow)]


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


def _complex_step(core: _Core, gs: GuardPieces, num: _Num) -> tuple[np.ndarray, np.ndarray]:
    """S0 = Re DR_bar(i h), S1 = Im DR_bar(i h) / h (complex step in eps; numeric fallback)."""
    assert gs.reset is not None
    p = {k: v for k, v in num.p.items() if k != core.eps}
    M = gs.reset.DRbar.xreplace(p)
    f = _lam([core.eps], M)
    val = np.asarray(f(1j * COMPLEX_STEP), dtype=complex)
    return val.real.copy(), (val.imag / COMPLEX_STEP)


def _S0_constancy(core: _Core, gs: GuardPieces, num: _Num, x1s: float, x2s: np.ndarray, S0: np.ndarray
                  ) -> tuple[bool, str, float]:
    """Footnote to eq. (7) (DRtaylor): S0 must not vary with x2. Symbolic when possible, else sampled."""
    assert gs.reset is not None
    if gs.reset.S0_general_free:
        return True, "S0 does not depend on x2 (symbolically)", 0.0
    from scipy.optimize import brentq

    X = core.X
    g0 = _lam([X], gs.gamma0.xreplace(num.p))
    S0f = _lam([X], gs.reset.S0_general.xreplace(num.p))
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


