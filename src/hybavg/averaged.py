r"""The averaged system as an object: the averaged flow in phase time and the averaged return map.

:func:`averaged_system` turns an averageable single-mode model into an :class:`AveragedSystem`:

* the **averaged flow** x2' = eps f_bar(x2) in phase time s (eq. (6) (AveragedSystem); f_bar is the
  average per unit phase, the model's field divided by its constant nominal phase rate omega,
  docs/paper-notes.md#2), with :meth:`AveragedSystem.simulate` for a trajectory over a number of cycles;
* the **averaged return map** P_bar = R_bar o Q_bar (Sec. III-B), Q_bar the flow of eps f_bar for
  one phase period L = x1* - c (c = pi_1 R, 0 unless the reset shifts the phase), R_bar the reduced
  reset of eq. (2) (vftRst) (:func:`hybavg.reduced_reset`), and its Jacobian
  DP_bar = DR_bar(Q_bar(x2)) DQ_bar(x2).

Derivation of DQ_bar (not copied from the paper): Q_bar(x2) = y(L) with y' = eps f_bar(y),
y(0) = x2, so DQ_bar = Y(L) with Y' = eps Df_bar(y) Y, Y(0) = I. At an equilibrium x2* of f_bar the
coefficient is constant and DQ_bar(x2*) = expm(eps L Df_bar(x2*)) = I + eps L Df_bar + O(eps^2),
the first-order form Thm. 1 uses (eq. (19) (retMapJac1): DP_bar = DR_bar (I + eps x1* Df_bar)). Since
f_bar(x2*) = 0 (Def. 1(iii)) and R_bar(x2*) = pi_2 R(x*) = x2* (the flow time tau(x*) = 0 because x*
lies on the guard, Def. 1(iv), (v)(b)), x2* is a fixed point of P_bar for every eps.

Time axes. The averaged flow lives in phase time s. For a model with a constant nominal phase rate
omega, the stance (flow) time is s / omega (:attr:`AveragedTrajectory.stance_time`); a wall-clock
time with flight included exists only for a model with a physical form, where the caller supplies the
flight durations (:meth:`AveragedTrajectory.wall_clock`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from .errors import AnalysisError, ParameterError, UnsupportedModelError
from .model import HybridSystem

if TYPE_CHECKING:  # pragma: no cover
    from .averaging.folded import NumericallyFoldedModel
    from .averaging.results import AveragingReport

__all__ = ["AveragedSystem", "AveragedTrajectory", "averaged_system"]

ODE_RTOL = 1e-11   # solve_ivp tolerances of the averaged flow
ODE_ATOL = 1e-13


def _as_vector(x2: Any, n: int, names: Sequence[str], what: str = "x2") -> np.ndarray:
    if isinstance(x2, Mapping):
        unknown = [k for k in x2 if k not in names]
        if unknown:
            raise ParameterError(f"{what}: unknown slow state {unknown[0]!r} (slow states: {', '.join(names)})")
        missing = [k for k in names if k not in x2]
        if missing:
            raise ParameterError(f"{what}: no value for slow state {missing[0]!r}")
        vals = [x2[k] for k in names]
    else:
        vals = list(np.atleast_1d(np.asarray(x2, dtype=float)).ravel())
    if len(vals) != n:
        raise ParameterError(f"{what} has {len(vals)} values; the slow states are {', '.join(names)}")
    out = np.array([float(v) for v in vals], dtype=float)
    if not np.all(np.isfinite(out)):
        raise ParameterError(f"{what} = {out.tolist()} is not finite")
    return out


@dataclass(frozen=True, eq=False)
class AveragedTrajectory:
    """A trajectory of the averaged flow x2' = eps f_bar(x2) in phase time (:meth:`AveragedSystem.simulate`).

    Attributes
    ----------
    model : str
    slow : tuple of str
        Names of the slow states (columns of ``x2``).
    eps : float
    s : ndarray (k,)
        Phase time of the samples (cycle j covers [j L, (j + 1) L]).
    x2 : ndarray (k, n)
        The samples. With ``resets=True`` a cycle end appears twice: before and after R_bar.
    phase_period : float
        L = x1* - c, the phase length of one cycle.
    phase_rate : float
        omega, the model's constant nominal phase rate (stance time = s / omega).
    cycle_x2 : ndarray (cycles + 1, n)
        The state at the start of each cycle and at the end (after R_bar when ``resets``): with
        resets these are the iterates of P_bar, without them the averaged flow sampled once per cycle.
    resets : bool
        Whether R_bar was applied at each cycle end.
    """

    model: str
    slow: tuple[str, ...]
    eps: float
    s: np.ndarray
    x2: np.ndarray
    phase_period: float
    phase_rate: float
    cycle_x2: np.ndarray
    resets: bool
    _pieces: tuple[Any, ...] = field(default=(), repr=False, compare=False)

    @property
    def cycles(self) -> int:
        """Number of cycles simulated."""
        return len(self.cycle_x2) - 1

    @property
    def stance_time(self) -> np.ndarray:
        """Flow (stance) time of the samples, s / omega: the time of the model's own flow, no flight."""
        return self.s / self.phase_rate

    def state(self, name: str) -> np.ndarray:
        """Samples of one slow state."""
        if name not in self.slow:
            raise ParameterError(f"no slow state {name!r} (slow states: {', '.join(self.slow)})")
        return self.x2[:, self.slow.index(name)]

    def at(self, s: Any) -> np.ndarray:
        """The averaged state at phase times ``s`` (dense output), shape (len(s), n).

        A time on a cycle boundary gives the state at the start of the later cycle (after R_bar).
        """
        ss = np.atleast_1d(np.asarray(s, dtype=float))
        L = self.phase_period
        out = np.empty((ss.size, len(self.slow)))
        k = np.clip(np.floor(ss / L + 1e-12).astype(int), 0, self.cycles - 1)
        if np.any(ss < -1e-12 * L) or np.any(ss > self.cycles * L * (1 + 1e-12)):
            raise ParameterError(f"phase times must lie in [0, {self.cycles * L:.6g}] (the simulated cycles)")
        for j in np.unique(k):
            m = k == j
            out[m] = np.asarray(self._pieces[j](ss[m]), dtype=float).T
        return out

    def wall_clock(self, flight_times: Sequence[float], samples_per_cycle: int = 64
                   ) -> tuple[np.ndarray, np.ndarray]:
        """(t, x2) on a wall clock with flight inserted: cycle j's flow lasts L / omega (stance time),
        then the state is held for ``flight_times[j]`` (the flight is folded into the reset, so the
        averaged flow does not run there); with resets, the next cycle starts from R_bar's value.

        Only meaningful for a model with a physical form whose flight durations the caller knows
        (e.g. from a simulation of the physical model).
        """
        if len(flight_times) < self.cycles:
            raise ParameterError(f"need {self.cycles} flight times, got {len(flight_times)}")
        L, om = self.phase_period, self.phase_rate
        ts: list[np.ndarray] = []
        xs: list[np.ndarray] = []
        offset = 0.0
        for j in range(self.cycles):
            grid = np.linspace(j * L, (j + 1) * L, int(samples_per_cycle) + 1)
            vals = np.asarray(self._pieces[j](grid), dtype=float).T
            ts.append(offset + (grid - j * L) / om)
            xs.append(vals)
            offset += L / om
            ts.append(np.array([offset + float(flight_times[j])]))
            xs.append(vals[-1:].copy())
            offset += float(flight_times[j])
        return np.concatenate(ts), np.concatenate(xs)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form (samples as lists)."""
        return {"model": self.model, "slow": list(self.slow), "eps": float(self.eps),
                "phase_period": float(self.phase_period), "phase_rate": float(self.phase_rate),
                "resets": bool(self.resets), "s": [float(v) for v in self.s],
                "x2": {n: [float(v) for v in self.x2[:, i]] for i, n in enumerate(self.slow)},
                "cycle_x2": [[float(v) for v in row] for row in self.cycle_x2]}


@dataclass(frozen=True, eq=False)
class AveragedSystem:
    r"""The averaged system of an averageable model at one eps (see :func:`averaged_system`).

    Attributes
    ----------
    system : HybridSystem
        The model, with its eps parameter set.
    report : AveragingReport
        :func:`hybavg.analyze`'s result at this eps (f_bar, DR_bar, S0, S1, the verdict).
    eps : float
    slow : tuple of str
    x2_star : ndarray
        The equilibrium of f_bar from the averaging data, a fixed point of P_bar.
    phase_period : float
        L = x1* - c.
    phase_rate : float
        omega (the flow was divided by it: phase time).
    method : str
        How f_bar and its Jacobian were obtained (closed form or quadrature), as in the report.
    folded : NumericallyFoldedModel or None
        The model at this eps when its reset is numeric (R_bar is then taken from that reset).
    """

    system: HybridSystem
    report: AveragingReport
    eps: float
    slow: tuple[str, ...]
    x2_star: np.ndarray
    phase_period: float
    phase_rate: float
    _fbar: Callable[[np.ndarray], np.ndarray] = field(repr=False, compare=False)
    _Dfbar: Callable[[np.ndarray], np.ndarray] = field(repr=False, compare=False)
    method: str = ""
    folded: NumericallyFoldedModel | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ the averaged field
    def f_bar(self, x2: Any) -> np.ndarray:
        """f_bar(x2), the average per unit phase of eq. (6) (AveragedSystem)."""
        return self._fbar(_as_vector(x2, len(self.slow), self.slow))

    def Df_bar(self, x2: Any) -> np.ndarray:
        """The Jacobian of f_bar at x2."""
        return self._Dfbar(_as_vector(x2, len(self.slow), self.slow))

    def field(self, x2: Any) -> np.ndarray:
        """The averaged vector field eps f_bar(x2) in phase time."""
        return self.eps * self.f_bar(x2)

    # ------------------------------------------------------------------ trajectories
    def _flow_piece(self, x2: np.ndarray, s0: float, s1: float, variational: bool = False) -> Any:
        from scipy.integrate import solve_ivp

        n = len(self.slow)
        eps = self.eps
        if variational:
            def rhs(s: float, y: np.ndarray) -> np.ndarray:
                x = y[:n]
                Y = y[n:].reshape(n, n)
                return np.concatenate([eps * self._fbar(x), (eps * self._Dfbar(x) @ Y).reshape(-1)])
            y0 = np.concatenate([x2, np.eye(n).reshape(-1)])
        else:
            def rhs(s: float, y: np.ndarray) -> np.ndarray:
                return eps * self._fbar(y)
            y0 = x2
        with np.errstate(all="ignore"):
            sol = solve_ivp(rhs, (s0, s1), y0, method="DOP853", rtol=ODE_RTOL, atol=ODE_ATOL, dense_output=True)
        if sol.status != 0 or not np.all(np.isfinite(sol.y[:, -1])):
            raise AnalysisError(f"the averaged flow from x2 = {x2.tolist()} failed on phase time [{s0:g}, {s1:g}]: "
                                f"{sol.message}")
        return sol

    def simulate(self, x2_0: Any, cycles: int = 10, *, samples_per_cycle: int = 64,
                 resets: bool = False) -> AveragedTrajectory:
        """A trajectory of the averaged flow over ``cycles`` phase periods from ``x2_0``.

        Parameters
        ----------
        x2_0 : mapping slow state -> value, or array_like
            Initial slow state.
        cycles : int
            Number of phase periods L to cover.
        samples_per_cycle : int
            Samples per cycle (dense output of DOP853, rtol 1e-11, atol 1e-13).
        resets : bool
            Apply R_bar at the end of every cycle (the averaged hybrid system, whose once-per-cycle
            samples are the iterates of P_bar = R_bar o Q_bar). Without resets the trajectory is the
            averaged ODE alone, which carries f_bar's effect but not the reset's first-order term S1.

        Returns
        -------
        AveragedTrajectory
        """
        if int(cycles) < 1:
            raise ParameterError(f"cycles = {cycles} must be at least 1")
        if int(samples_per_cycle) < 2:
            raise ParameterError(f"samples_per_cycle = {samples_per_cycle} must be at least 2")
        x = _as_vector(x2_0, len(self.slow), self.slow, "x2_0")
        L = self.phase_period
        ss, xs, pieces, starts = [], [], [], [x.copy()]
        for j in range(int(cycles)):
            sol = self._flow_piece(x, j * L, (j + 1) * L)
            grid = np.linspace(j * L, (j + 1) * L, int(samples_per_cycle) + 1)
            if j > 0 and not resets:
                grid = grid[1:]
            vals = sol.sol(grid).T
            ss.append(grid)
            xs.append(vals)
            pieces.append(sol.sol)
            x = sol.y[:, -1].copy()
            if resets:
                x = self.R(x)
                ss.append(np.array([(j + 1) * L]))
                xs.append(x.reshape(1, -1))
            starts.append(x.copy())
        return AveragedTrajectory(model=self.system.name, slow=self.slow, eps=self.eps, s=np.concatenate(ss),
                                  x2=np.concatenate(xs), phase_period=L, phase_rate=self.phase_rate,
                                  cycle_x2=np.array(starts), resets=bool(resets), _pieces=tuple(pieces))

    # ------------------------------------------------------------------ the averaged return map
    def Q(self, x2: Any) -> np.ndarray:
        """Q_bar(x2): the averaged flow over one phase period L."""
        x = _as_vector(x2, len(self.slow), self.slow)
        return np.asarray(self._flow_piece(x, 0.0, self.phase_period).y[:, -1], dtype=float)

    def DQ(self, x2: Any) -> np.ndarray:
        """DQ_bar(x2) from the variational equation Y' = eps Df_bar(y) Y, Y(0) = I (module docstring)."""
        x = _as_vector(x2, len(self.slow), self.slow)
        n = len(x)
        y = self._flow_piece(x, 0.0, self.phase_period, variational=True).y[:, -1]
        return np.asarray(y[n:], dtype=float).reshape(n, n)

    def R(self, x2: Any) -> np.ndarray:
        """R_bar(x2) of eq. (2) (vftRst): the model's own flow (at this eps) from (x1*, x2) to the guard, then
        pi_2 of the reset (:func:`hybavg.reduced_reset`)."""
        from .averaging.numerics import reduced_reset

        x = _as_vector(x2, len(self.slow), self.slow)
        model = self.system if self.folded is None else self.folded
        return np.asarray(reduced_reset(model, x.tolist(), guard=self.report.guard), dtype=float)

    def DR(self, x2: Any) -> np.ndarray:
        """DR_bar(x2): eq. (4) (npDRgeneral) (exact) at x2*, central differences of R_bar elsewhere."""
        x = _as_vector(x2, len(self.slow), self.slow)
        n = len(x)
        if np.allclose(x, self.x2_star, rtol=1e-13, atol=1e-15):
            return np.atleast_2d(np.asarray(self.report.DRbar, dtype=float))
        J = np.empty((n, n))
        for j in range(n):
            h = 1e-6 * max(1.0, abs(float(x[j])))
            e = np.zeros(n)
            e[j] = h
            J[:, j] = (self.R(x + e) - self.R(x - e)) / (2 * h)
        return J

    def P(self, x2: Any) -> np.ndarray:
        """P_bar(x2) = R_bar(Q_bar(x2)), the averaged return map (Sec. III-B)."""
        return self.R(self.Q(x2))

    def DP(self, x2: Any) -> np.ndarray:
        """DP_bar(x2) = DR_bar(Q_bar(x2)) DQ_bar(x2)."""
        x = _as_vector(x2, len(self.slow), self.slow)
        return self.DR(self.Q(x)) @ self.DQ(x)

    def fixed_point(self) -> np.ndarray:
        """x2*, the fixed point of P_bar (checked: |P_bar(x2*) - x2*| small, else AnalysisError)."""
        r = self.P(self.x2_star) - self.x2_star
        scale = max(1.0, float(np.max(np.abs(self.x2_star))))
        if float(np.max(np.abs(r))) > 1e-8 * scale:
            raise AnalysisError(f"x2* = {self.x2_star.tolist()} is not a fixed point of P_bar (residual "
                                f"{np.abs(r).max():.3g}): Def. 1(iii)-(v) fail for this model")
        return self.x2_star.copy()

    def multipliers(self) -> np.ndarray:
        """Eigenvalues of DP_bar(x2*) = DR_bar(x2*) expm(eps L Df_bar(x2*)) (the averaged map's own;
        Thm. 1's first-order prediction is ``report.predicted_eigenvalues``)."""
        from scipy.linalg import expm

        Df = self.Df_bar(self.x2_star)
        DQ = expm(self.eps * self.phase_period * Df)
        return np.linalg.eigvals(self.DR(self.x2_star) @ DQ)

    def __repr__(self) -> str:
        return (f"AveragedSystem(model={self.system.name!r}, eps={self.eps!r}, slow={self.slow!r}, "
                f"x2_star={self.x2_star.tolist()!r}, phase_period={self.phase_period!r})")


def _quadrature_fbar(system: HybridSystem, phase: str, slow: Sequence[str], eps_name: str, omega: float,
                     start: float, end: float) -> Callable[[np.ndarray], np.ndarray]:
    """f_bar by adaptive quadrature of F2|_{eps=0} = (d/d eps F_slow)|_{eps=0} / omega over [c, x1*]."""
    from scipy.integrate import quad

    X = system.state_symbols
    ip = system.states.index(phase)
    islow = [system.states.index(q) for q in slow]
    eps = system.symbol(eps_name)
    subs = system.param_subs(exclude=(eps_name,))
    F = system.flow_matrix()
    h = [sp.diff(F[j], eps).subs(eps, 0).xreplace(subs) / omega for j in islow]
    fn = sp.lambdify([X], sp.Matrix(h), modules="numpy", cse=True)
    L = end - start

    def fbar(x2: np.ndarray) -> np.ndarray:
        def comp(i: int) -> float:
            def integrand(s: float) -> float:
                x = np.zeros(len(X))
                x[ip] = s
                x[islow] = x2
                return float(np.asarray(fn(x), dtype=float).reshape(-1)[i])
            return float(quad(integrand, start, end, epsabs=1e-13, epsrel=1e-12, limit=200, full_output=1)[0]) / L
        return np.array([comp(i) for i in range(len(islow))])
    return fbar


def averaged_system(model: HybridSystem | str | NumericallyFoldedModel, eps: float | None = None, *,
                    report: AveragingReport | None = None) -> AveragedSystem:
    """The averaged system of an averageable single-mode model: flow, trajectories, P_bar and DP_bar.

    Parameters
    ----------
    model : HybridSystem, str or NumericallyFoldedModel
        A model with averaging data (or a built-in name / model-file path), or one whose reset is
        numeric (:class:`hybavg.averaging.NumericallyFoldedModel`; R_bar then comes from that reset).
    eps : float, optional
        Value of the eps parameter (default: the model's own). Def. 1 needs eps >= 0.
    report : AveragingReport, optional
        :func:`hybavg.analyze`'s result for this model and eps, if already computed.

    Returns
    -------
    AveragedSystem

    Raises
    ------
    ParameterError
        eps is negative or not finite.
    UnsupportedModelError
        The model has several modes (the averaged system of a cycle of modes is not built here).
    AnalysisError
        f_bar cannot be computed (Def. 1(ii) fails).

    Examples
    --------
    >>> import hybavg
    >>> avg = hybavg.averaged_system("hopper", eps=0.5)
    >>> traj = avg.simulate({"a": 0.05}, cycles=20)
    >>> float(avg.fixed_point()[0])
    0.04
    """
    from .averaging.analysis import analyze
    from .averaging.folded import NumericallyFoldedModel
    from .averaging.numerics import _prepare

    folded = model if isinstance(model, NumericallyFoldedModel) else None
    system = _prepare(model.system if isinstance(model, NumericallyFoldedModel) else model, None)
    avgd = system.averaging
    assert avgd is not None
    if eps is not None:
        if not math.isfinite(float(eps)) or float(eps) < 0:
            raise ParameterError(f"eps = {eps}: Def. 1 needs a finite eps >= 0")
        system = system.with_params(**{avgd.eps: float(eps)})
    eps_val = float(system.params[avgd.eps])
    if not math.isfinite(eps_val) or eps_val < 0:
        raise ParameterError(f"eps = {eps_val:g} (parameter {avgd.eps!r}): Def. 1 needs eps >= 0")
    if len(system.modes) > 1:
        raise UnsupportedModelError(
            f"model {system.name!r} has {len(system.modes)} modes; the averaged system is built for a single "
            "mode (fold the other modes into the reset, as the built-in 'hopper' does for the flight)")
    if folded is not None:
        folded = folded.with_params(**{avgd.eps: eps_val})
    rep = report if report is not None else analyze(system if folded is None else folded)
    af = rep.averaged_field
    if af.phase_rate is None:
        raise AnalysisError(f"f_bar of {system.name!r} is not available: {rep.reason}")
    psub = system.param_subs()
    omega = float(sp.N(sp.sympify(af.phase_rate).xreplace(psub), 17))
    slow = tuple(avgd.slow)
    slow_syms = [system.symbol(q) for q in slow]
    fbar: Callable[[np.ndarray], np.ndarray]
    Dfbar: Callable[[np.ndarray], np.ndarray]
    if af.expr is not None:
        # f_bar in closed form (analyze's symbolic average, cross-checked there against quadrature)
        fx = sp.Matrix([sp.sympify(e).xreplace(psub) for e in af.expr])
        f_l = sp.lambdify([slow_syms], fx, modules="numpy", cse=True)
        D_l = sp.lambdify([slow_syms], fx.jacobian(sp.Matrix(slow_syms)), modules="numpy", cse=True)
        n = len(slow)

        def fbar_closed(x2: np.ndarray) -> np.ndarray:
            return np.asarray(f_l(list(x2)), dtype=float).reshape(n) + np.zeros(n)

        def Dfbar_closed(x2: np.ndarray) -> np.ndarray:
            return np.asarray(D_l(list(x2)), dtype=float).reshape(n, n) + np.zeros((n, n))
        fbar, Dfbar = fbar_closed, Dfbar_closed
        method = af.method
    else:
        fbar = _quadrature_fbar(system, avgd.phase, slow, avgd.eps, omega, af.phase_shift,
                                af.phase_shift + af.phase_period)

        def Dfbar_numeric(x2: np.ndarray) -> np.ndarray:
            n = len(x2)
            J = np.empty((n, n))
            for j in range(n):
                h = 1e-6 * max(1.0, abs(float(x2[j])))
                e = np.zeros(n)
                e[j] = h
                J[:, j] = (fbar(x2 + e) - fbar(x2 - e)) / (2 * h)
            return J
        Dfbar = Dfbar_numeric
        method = "quadrature (central differences for Df_bar)"
    from .averaging.numerics import _x2_star

    return AveragedSystem(system=system, report=rep, eps=eps_val, slow=slow, x2_star=_x2_star(system),
                          phase_period=float(af.phase_period), phase_rate=omega, _fbar=fbar, _Dfbar=Dfbar,
                          method=method, folded=folded)
