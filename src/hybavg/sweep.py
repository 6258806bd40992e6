r"""Parameter sweeps: the true return map's fixed point and multipliers next to the averaged prediction,
at every point of a parameter grid, locally on all cores or in chunks on a Dask cluster.

:func:`sweep` -> :class:`SweepResult`.

At each grid point p:

* **Truth.** Newton's method with the exact Jacobian on the true return map P (the compiled
  :meth:`ReturnMap.fixed_point_batch`, identical bit for bit to :meth:`ReturnMap.fixed_point`), started
  from the averaged fixed point x2*(p) (the model's ``[averaging] fixed_point`` evaluated at p), from a
  given ``guess``, or, with ``continuation=True``, from the fixed point of the previous point along the
  last grid axis. Its status, fixed point, multipliers and spectral radius.
* **Prediction** (Thm. 1). DP_bar(p) = DR_bar(x2*) (I + eps x1* Df_bar(x2*)) and its eigenvalues, and the
  leading-order verdict (:func:`hybavg.stability.leading_order_verdict`). :func:`hybavg.analyze` runs
  once, at the sweep's base parameters; when it gives closed forms for DR_bar (eq. (4) (npDRgeneral)), S0, S1
  (eq. (7) (DRtaylor)) and Df_bar (eq. (6) (AveragedSystem)), they are turned into NumPy functions of the parameters
  once and evaluated at every point, and the parameter-dependent parts of Def. 1 are checked again per
  point with numbers: (i) x1* - c > 0, (iii), (iv), (v)(b), (vi)(a)-(c) (:class:`_ClosedForm`); (ii)
  and (v)(a) concern the form of F and R and are taken from the analysis. SymPy's closed forms hold
  for one sign pattern of the parameters, so :func:`hybavg.analyze` runs once more for each other
  sign pattern met in the grid; where it gives no closed forms (numeric analysis, a multi-mode
  cycle) it runs at every such point.

Results do not depend on how the work is split: every point is computed by the same compiled code
from the same inputs, whatever ``workers``, ``chunk_size`` or the Dask cluster.
"""

from __future__ import annotations

import hashlib
import math
import pickle
import sys
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from . import stability
from .errors import HybavgError, ParameterError, ReturnMapError
from .model import HybridSystem
from .return_map import ReturnMap, ReturnMapStatus, return_map

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["SweepPlot", "SweepResult", "plot_sweep", "sweep"]

QUANTITIES = ("true", "prediction")
#: Relative tolerance of the per-point numeric Def. 1 checks (as in :mod:`hybavg.averaging`).
RTOL = 1e-9


# ====================================================================== result
@dataclass(frozen=True, eq=False)
class SweepResult:
    r"""What :func:`sweep` computed, one entry per point (flattened grid, C order).

    Attributes
    ----------
    model : str
    axes : dict name -> ndarray
        The grid axes (full product, ``indexing='ij'``), or ``{}`` for a list of points.
    shape : tuple of int
        Grid shape (``(M,)`` for a list of points).
    param_names : tuple of str
        Every parameter of the model, the columns of ``params``.
    params : ndarray (M, NP)
        Full parameter vector at each point.
    coords : tuple of str
        Section coordinates (the slow states on the reset section).
    guesses : ndarray (M, nc)
        Newton's start at each point (with continuation: the previous point's fixed point, or this
        point's own start where the previous search failed).
    status : ndarray (M,) of int
        :class:`hybavg.ReturnMapStatus` code of the true fixed-point search (0 = OK; -1 = not
        computed, ``quantities`` without 'true').
    fixed_points, eigenvalues : ndarray (M, nc), (M, nc) complex
        True fixed point (section coordinates) and multipliers (NaN where the search failed).
    spectral_radius : ndarray (M,)
    iterations, residual, flow_time : ndarray (M,)
    x2_star : ndarray (M, nc)
        The averaged fixed point x2* at each point.
    predicted_eigenvalues : ndarray (M, nc) complex
        Eigenvalues of DP_bar at each point (NaN where not available).
    predicted_spectral_radius : ndarray (M,)
    verdict : ndarray (M,) of str
        'stable', 'unstable' or 'inconclusive' (leading order in eps), '' when not computed.
    prediction_status : ndarray (M,) of str
        'ok', or why there is no prediction at the point ('Def. 1 (vi_a) fails: ...').
    prediction_method : str
        'closed form' or 'analyze per point' (or 'closed form; analyze at N points').
    continuation : bool
        Whether Newton started from the previous point along the last grid axis.
    options : dict
        Return-map and Newton options (rtol, atol, max_time, max_step, tol, maxiter, section, on).
    """

    model: str
    axes: dict[str, np.ndarray]
    shape: tuple[int, ...]
    param_names: tuple[str, ...]
    params: np.ndarray
    coords: tuple[str, ...]
    guesses: np.ndarray
    status: np.ndarray
    fixed_points: np.ndarray
    eigenvalues: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    flow_time: np.ndarray
    x2_star: np.ndarray
    predicted_eigenvalues: np.ndarray
    verdict: np.ndarray
    prediction_status: np.ndarray
    prediction_method: str
    continuation: bool
    options: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.params.shape[0])

    @property
    def x2(self) -> np.ndarray:
        """The same as :attr:`fixed_points`."""
        return self.fixed_points

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of the points whose true fixed point was found."""
        return self.status == ReturnMapStatus.OK

    @property
    def status_names(self) -> list[str]:
        """Status names ('OK', 'NEWTON_DIVERGED', ...) per point."""
        return [ReturnMapStatus(int(s)).name if s >= 0 else "NOT_COMPUTED" for s in self.status]

    @property
    def messages(self) -> list[str]:
        """A sentence per point saying what happened to the true fixed-point search."""
        return [ReturnMapStatus(int(s)).message if s >= 0 else "not computed" for s in self.status]

    @property
    def spectral_radius(self) -> np.ndarray:
        """max |multiplier| of the true fixed point per point (NaN where it failed)."""
        return _radius(self.eigenvalues)

    @property
    def predicted_spectral_radius(self) -> np.ndarray:
        """max |eigenvalue of DP_bar| per point (NaN where there is no prediction)."""
        return _radius(self.predicted_eigenvalues)

    @property
    def prediction_error(self) -> np.ndarray:
        """max_i |lambda_true,i - lambda_pred,pi(i)| over the best matching pi, per point (NaN where
        either side is missing); 0 <= error, and it is O(eps^2) where Thm. 1 applies."""
        out = np.full(len(self), np.nan)
        a, b = self.eigenvalues, self.predicted_eigenvalues
        good = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
        if a.shape[1] == 1:
            out[good] = np.abs(a[good, 0] - b[good, 0])
            return out
        from scipy.optimize import linear_sum_assignment

        for i in np.flatnonzero(good):
            cost = np.abs(a[i][:, None] - b[i][None, :])
            r, c = linear_sum_assignment(cost)
            out[i] = float(np.max(cost[r, c]))
        return out

    def grid(self, values: np.ndarray) -> np.ndarray:
        """A per-point array reshaped to the grid (``values.shape[0] == len(self)``)."""
        return np.asarray(values).reshape(self.shape + np.asarray(values).shape[1:])

    # ------------------------------------------------------------------ tables
    def columns(self) -> dict[str, Any]:
        """The table as ordered columns (what :meth:`to_pandas` and :meth:`to_csv` write)."""
        cols: dict[str, Any] = {}
        for j, name in enumerate(self.param_names):
            cols[name] = self.params[:, j]
        cols["status"] = self.status_names
        for j, c in enumerate(self.coords):
            cols[f"fixed_point.{c}"] = self.fixed_points[:, j]
        for i in range(self.eigenvalues.shape[1]):
            cols[f"eigenvalue_{i}_re"] = self.eigenvalues[:, i].real
            cols[f"eigenvalue_{i}_im"] = self.eigenvalues[:, i].imag
        cols["spectral_radius"] = self.spectral_radius
        cols["iterations"] = self.iterations
        for j, c in enumerate(self.coords):
            cols[f"x2_star.{c}"] = self.x2_star[:, j]
        for i in range(self.predicted_eigenvalues.shape[1]):
            cols[f"predicted_eigenvalue_{i}_re"] = self.predicted_eigenvalues[:, i].real
            cols[f"predicted_eigenvalue_{i}_im"] = self.predicted_eigenvalues[:, i].imag
        cols["predicted_spectral_radius"] = self.predicted_spectral_radius
        cols["verdict"] = list(self.verdict)
        cols["prediction_error"] = self.prediction_error
        cols["prediction_status"] = list(self.prediction_status)
        cols["message"] = self.messages
        return cols

    def to_pandas(self) -> Any:
        """A :class:`pandas.DataFrame`, one row per point (needs pandas)."""
        try:
            import pandas as pd
        except ImportError:  # pragma: no cover - depends on the environment
            raise ImportError("SweepResult.to_pandas needs pandas (pip install pandas)") from None
        return pd.DataFrame(self.columns())

    def to_csv(self, path: Any) -> None:
        """Write the table of :meth:`columns` as CSV (numbers with 17 significant digits; no pandas
        needed). ``path`` is a file name or an open text file."""
        import csv

        cols = self.columns()
        names = list(cols)
        rows = zip(*(cols[n] for n in names), strict=True)

        def fmt(v: Any) -> str:
            if isinstance(v, str):
                return v
            if isinstance(v, int | np.integer):
                return str(int(v))
            f = float(v)
            return repr(f) if math.isfinite(f) else ("nan" if math.isnan(f) else repr(f))

        def write(fh: Any) -> None:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(names)
            for r in rows:
                w.writerow([fmt(v) for v in r])

        if hasattr(path, "write"):
            write(path)
        else:
            with open(path, "w", newline="", encoding="utf-8") as fh:
                write(fh)

    def to_xarray(self) -> Any:
        """An :class:`xarray.Dataset` on the grid's axes (needs xarray; a grid sweep only)."""
        try:
            import xarray as xr
        except ImportError:  # pragma: no cover - depends on the environment
            raise ImportError("SweepResult.to_xarray needs xarray (pip install xarray)") from None
        if not self.axes:
            raise ParameterError("to_xarray needs a grid sweep (grid given as name -> values); this sweep "
                                 "was over a list of points")
        dims = tuple(self.axes)
        data: dict[str, Any] = {}
        for name, col in self.columns().items():
            if name in self.axes:
                continue
            data[name] = (dims, np.asarray(col).reshape(self.shape))
        return xr.Dataset(data, coords={k: np.asarray(v) for k, v in self.axes.items()},
                          attrs={"model": self.model, "prediction_method": self.prediction_method,
                                 "continuation": int(self.continuation),
                                 **{k: str(v) for k, v in self.options.items()}})

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form: model, axes, shape, options and the table's columns (non-finite -> None)."""

        def clean(v: Any) -> Any:
            if isinstance(v, str):
                return v
            if isinstance(v, int | np.integer) and not isinstance(v, bool):
                return int(v)
            f = float(v)
            return f if math.isfinite(f) else None

        return {"model": self.model, "axes": {k: [float(x) for x in v] for k, v in self.axes.items()},
                "shape": list(self.shape), "prediction_method": self.prediction_method,
                "continuation": self.continuation, "options": {k: clean(v) if not isinstance(v, str | None)
                                                                else v for k, v in self.options.items()},
                "columns": {k: [clean(x) for x in v] for k, v in self.columns().items()}}

    def plot(self, **kw: Any) -> SweepPlot:
        """:func:`plot_sweep` of this result."""
        return plot_sweep(self, **kw)


def _radius(eig: np.ndarray) -> np.ndarray:
    if eig.shape[1] == 0:
        return np.zeros(eig.shape[0])
    return np.abs(eig).max(axis=1)


# ====================================================================== the grid
@dataclass(frozen=True, eq=False)
class _Grid:
    """A grid as a list of points: its axes (``{}`` for a list of points), its shape, the parameters it
    sets and their values, one row per point (M, len(names))."""

    axes: dict[str, np.ndarray]
    shape: tuple[int, ...]
    names: list[str]
    values: np.ndarray


def _grid(system: HybridSystem, grid: Any) -> _Grid:
    """The points of a grid mapping or a list of points."""
    if isinstance(grid, Mapping):
        return _grid_of_axes(system, grid)
    if isinstance(grid, str | bytes) or not isinstance(grid, Iterable):
        raise ParameterError(f"grid must map parameter names to arrays, or be a list of points "
                             f"(mappings name -> value); got {type(grid).__name__}")
    return _grid_of_points(system, list(grid))


def _check_grid_name(system: HybridSystem, k: Any) -> None:
    names_ok = tuple(system.params)
    if k not in names_ok:
        raise ParameterError(f"grid parameter {k!r} is not a parameter of {system.name!r} "
                             f"(parameters: {', '.join(names_ok)})")


def _grid_axis(k: str, v: Any) -> np.ndarray:
    """One axis of a grid mapping: a non-empty finite 1-D float array."""
    try:
        a = np.atleast_1d(np.asarray(v, dtype=np.float64))
    except (TypeError, ValueError):
        raise ParameterError(f"grid values of {k!r} must be numbers, got {v!r}") from None
    if a.ndim != 1 or a.size == 0:
        raise ParameterError(f"grid values of {k!r} must be a non-empty 1-D array, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"grid values of {k!r} must be finite, got {a[~np.isfinite(a)][:3]}")
    return a


def _grid_of_axes(system: HybridSystem, grid: Mapping[str, Any]) -> _Grid:
    """The full product of a grid mapping's axes (first axis slowest, ``indexing='ij'``)."""
    if not grid:
        raise ParameterError("grid is empty: give at least one parameter NAME -> values")
    axes: dict[str, np.ndarray] = {}
    for k, v in grid.items():
        _check_grid_name(system, k)
        axes[k] = _grid_axis(k, v)
    shape = tuple(len(a) for a in axes.values())
    mesh = np.meshgrid(*axes.values(), indexing="ij")
    vals = np.stack([m.ravel() for m in mesh], axis=1) if mesh else np.zeros((1, 0))
    return _Grid(axes, shape, list(axes), vals)


def _point_names(points: list[Any]) -> list[str]:
    """The parameters a list of points sets, in order of first appearance."""
    names: list[str] = []
    for pt in points:
        if not isinstance(pt, Mapping):
            raise ParameterError(f"each point of a list grid must be a mapping name -> value, got {pt!r}")
        for k in pt:
            if k not in names:
                names.append(k)
    return names


def _grid_of_points(system: HybridSystem, points: list[Any]) -> _Grid:
    """A list of points (parameters a point leaves out keep the system's values)."""
    if not points:
        raise ParameterError("grid is an empty list of points")
    names = _point_names(points)
    for k in names:
        _check_grid_name(system, k)
    vals = np.empty((len(points), len(names)))
    for i, pt in enumerate(points):
        for j, k in enumerate(names):
            v = pt.get(k, system.params[k])
            try:
                vals[i, j] = float(v)
            except (TypeError, ValueError):
                raise ParameterError(f"point {i}: {k} = {v!r} is not a number") from None
    if not np.all(np.isfinite(vals)):
        raise ParameterError("grid point values must be finite")
    return _Grid({}, (len(points),), names, vals)


# ====================================================================== averaged fixed point, prediction
def _fixed_point_fn(system: HybridSystem) -> Callable[[np.ndarray], np.ndarray]:
    """x*(p) for a parameter matrix (M, NP) -> (M, n states), from the model's averaging data
    lambdified once (NaN where it is not real)."""
    assert system.averaging is not None
    psyms = [system.symbol(k) for k in system.params]
    exprs = [system.fixed_point_expr(s) for s in system.states]
    fn = sp.lambdify(psyms, exprs, modules="numpy", cse=True)

    def xstar(PP: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            vals = fn(*PP.T)
        out = np.empty((PP.shape[0], len(exprs)))
        for j, v in enumerate(vals):
            a = np.broadcast_to(np.asarray(v), (PP.shape[0],))
            if np.iscomplexobj(a):
                a = np.where(np.abs(a.imag) == 0, a.real, np.nan)
            out[:, j] = a
        return out

    return xstar


class _ClosedForm:
    """Thm. 1's prediction from the closed forms of one :func:`hybavg.analyze` report, evaluated with
    NumPy at many parameter points; the parameter-dependent parts of Def. 1 checked again per point."""

    def __init__(self, system: HybridSystem, report: Any, guard: str) -> None:
        avg = system.averaging
        assert avg is not None
        self.system = system
        self.names = tuple(system.params)
        psyms = [system.symbol(k) for k in self.names]
        slow_subs = {system.symbol(s): system.fixed_point_expr(s) for s in avg.slow}
        phase_subs = {system.symbol(avg.phase): system.fixed_point_expr(avg.phase)}

        def lam(m: sp.Matrix) -> Callable[..., Any]:
            m = sp.Matrix(m).xreplace(slow_subs).xreplace(phase_subs)
            if m.has(sp.zoo):
                m = m.xreplace({sp.zoo: sp.nan})
            # nested lists, not a Matrix: NumPy cannot stack constant entries with array entries
            return sp.lambdify(psyms, m.tolist(), modules="numpy", cse=True)

        af = report.averaged_field
        self.DR = lam(report.DRbar_expr)
        self.S0 = lam(report.S0_expr)
        self.S1 = lam(report.S1_expr)
        self.Df = lam(af.jacobian_expr)
        self.fbar = lam(sp.Matrix(af.expr))
        ip = system.states.index(avg.phase)
        x1s = phase_subs[system.symbol(avg.phase)]
        self.guard_checks: Callable[..., Any] | None = None
        self.where: list[Callable[..., Any]] = []
        self.direction = 0
        if guard in {gg.name for gg in system.guards}:
            # x1* - c: the phase period (c = pi_1 R at x*, a constant by Def. 1(v)(a))
            g = system.guard(guard)
            X = system.state_symbols
            xsub = {X[i]: system.fixed_point_expr(st) for i, st in enumerate(system.states)}
            shift = system.expand(g.reset[ip]).xreplace(xsub)
            self.L = lam(sp.Matrix([x1s - shift]))
            # Def. 1(iv): gamma(x*) = 0, D gamma . F != 0 in the guard's direction; (v)(b): pi_2 R(x*) = x2*
            gam = system.expand(g.expr)
            grad = [sp.diff(gam, x) for x in X]
            F = [system.expand(e) for e in system.modes[0].flow]
            dgf = sum((a * b for a, b in zip(grad, F, strict=True)), sp.Integer(0))
            islow = [system.states.index(st) for st in avg.slow]
            rows = [gam, dgf, *grad, *(system.expand(g.reset[j]) - X[j] for j in islow), *(X[j] for j in islow)]
            self.guard_checks = lam(sp.Matrix([[e.xreplace(xsub) for e in rows]]))
            self.n_states = len(X)
            self.where = [sp.lambdify(psyms, system.expand(w).xreplace(xsub), modules="numpy") for w in g.where]
            self.direction = g.direction_sign
        else:  # no guard: the phase circle [0, x1*], R = (0, x2) (classical averaging)
            self.L = lam(sp.Matrix([x1s]))
        self.eps_index = self.names.index(avg.eps)
        self.n = len(avg.slow)
        self.signs = np.array([(v > 0) - (v < 0) for v in system.params.values()])

    def _eval(self, fn: Callable[..., Any], PP: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        M = PP.shape[0]
        with np.errstate(all="ignore"):
            raw = fn(*PP.T)
        out = np.empty((M,) + shape)
        for i in range(shape[0]):
            for j in range(shape[1]):
                v = np.broadcast_to(np.asarray(raw[i][j]), (M,))
                if np.iscomplexobj(v):
                    v = np.where(v.imag == 0, v.real, np.nan)
                out[:, i, j] = v
        return out

    def __call__(self, PP: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(predicted eigenvalues (M, n), verdict (M,), prediction status (M,))."""
        M, n = PP.shape[0], self.n
        DR = self._eval(self.DR, PP, (n, n))
        S0 = self._eval(self.S0, PP, (n, n))
        S1 = self._eval(self.S1, PP, (n, n))
        Df = self._eval(self.Df, PP, (n, n))
        fb = self._eval(self.fbar, PP, (n, 1))[:, :, 0]
        L = self._eval(self.L, PP, (1, 1))[:, 0, 0]
        eps = PP[:, self.eps_index]
        eig = np.full((M, n), np.nan, dtype=complex)
        verdict = np.full(M, "", dtype=object)
        status = np.full(M, "ok", dtype=object)
        finite = (np.all(np.isfinite(DR), axis=(1, 2)) & np.all(np.isfinite(S0), axis=(1, 2))
                  & np.all(np.isfinite(S1), axis=(1, 2)) & np.all(np.isfinite(Df), axis=(1, 2))
                  & np.isfinite(L) & np.all(np.isfinite(fb), axis=1))
        # Thm. 1: DP_bar = DR_bar(x2*) (I + eps x1* Df_bar(x2*))
        I = np.eye(n)
        DP = DR @ (I[None] + (eps * L)[:, None, None] * Df)
        if finite.any():
            eig[finite] = np.linalg.eigvals(DP[finite])
        guard_why = self._guard(PP)
        if n == 1:
            why1, v1 = _scalar_verdicts(S0[:, 0, 0], S1[:, 0, 0], Df[:, 0, 0], fb[:, 0], L)
        for i in range(M):
            if not finite[i]:
                status[i] = "DR_bar, S0, S1, Df_bar or f_bar is not finite at x2* here"
                verdict[i] = "inconclusive"
                continue
            if n == 1:
                why, v = guard_why[i] or why1[i], v1[i]
            else:
                why = guard_why[i] or self._def1(S0[i], S1[i], Df[i], fb[i], float(L[i]))
                v = "" if why else stability.leading_order_verdict(S0[i], S1[i], Df[i], float(L[i])).verdict
            if why:
                status[i] = why
                verdict[i] = "inconclusive"
            else:
                verdict[i] = v
        return eig, verdict, status

    def _guard(self, PP: np.ndarray) -> list[str]:
        """Per point: why Def. 1(iv) or (v)(b) fails at x* ('' if they hold), with the tolerances of
        hybavg.averaging (relative to |D gamma| |x*| and |x2*|)."""
        M = PP.shape[0]
        out = [""] * M
        if self.guard_checks is None:
            return out
        n, ns = self.n_states, self.n
        v = self._eval(self.guard_checks, PP, (1, 2 + n + 2 * ns))[:, 0, :]
        gam, dgf, grad = v[:, 0], v[:, 1], v[:, 2:2 + n]
        rdiff, x2s = v[:, 2 + n:2 + n + ns], v[:, 2 + n + ns:]
        inside = np.ones(M, dtype=bool)
        for w in self.where:
            with np.errstate(all="ignore"):
                inside &= np.broadcast_to(np.asarray(w(*PP.T), dtype=bool), (M,))
        # the tests of hybavg.averaging on all points at once (fmax: a NaN norm counts as 1, as
        # Python's max(1.0, nan) did); a message only where one fails, the first failing test's
        xn = np.fmax(1.0, np.linalg.norm(x2s, axis=1))
        gtol = RTOL * np.fmax(1.0, np.linalg.norm(grad, axis=1) * xn)
        with np.errstate(invalid="ignore"):
            bad_gam = ~(np.isfinite(gam) & (np.abs(gam) <= gtol))
            bad_dgf = ~(np.isfinite(dgf) & (np.abs(dgf) > gtol))
            bad_dir = (np.sign(dgf) != self.direction) if self.direction else np.zeros(M, dtype=bool)
            bad_rd = ~(np.all(np.isfinite(rdiff), axis=1)
                       & (np.max(np.abs(rdiff), axis=1, initial=0.0) <= RTOL * xn))
        for i in np.flatnonzero(bad_gam | bad_dgf | bad_dir | ~inside | bad_rd).tolist():
            if bad_gam[i]:
                out[i] = f"Def. 1 (iv) fails: gamma(x*) = {gam[i]:.6g}"
            elif bad_dgf[i]:
                out[i] = f"Def. 1 (iv) fails: the flow is tangent to the guard at x* (D gamma . F = {dgf[i]:.3g})"
            elif bad_dir[i]:
                out[i] = "Def. 1 (iv) fails: the flow crosses the guard at x* against its direction"
            elif not inside[i]:
                out[i] = "Def. 1 (iv) fails: x* is outside the guard's 'where' region"
            else:
                out[i] = f"Def. 1 (v_b) fails: pi_2 R(x*) - x2* = {rdiff[i].tolist()}"
        return out

    @staticmethod
    def _def1(S0: np.ndarray, S1: np.ndarray, Df: np.ndarray, fb: np.ndarray, L: float) -> str:
        """Why Def. 1 fails at this point ('' if these conditions hold): (i) x1* - c > 0,
        (iii) f_bar(x2*) = 0, (vi)(a) S0 invertible, (vi)(b) unit eigenvalues of S0 semisimple,
        (vi)(c) S1 + x1* S0 Df_bar invertible (the tolerances of hybavg.averaging)."""
        if not L > 0:
            return f"Def. 1 (i) fails: phase period x1* - c = {L:.6g} is not positive"
        tol = RTOL * max(1.0, float(np.linalg.norm(Df)))
        if np.any(np.abs(fb) > tol):
            return f"Def. 1 (iii) fails: f_bar(x2*) = {fb.tolist()} is not 0"
        ok_a, smin, _ = stability.invertibility(S0)
        if not ok_a:
            return f"Def. 1 (vi_a) fails: S0 is singular (sigma_min {smin:.3g})"
        ok_b, alg, geo, _ = stability.unit_eigenvalue_blocks(S0)
        if not ok_b:
            return f"Def. 1 (vi_b) fails: eigenvalue 1 of S0 has algebraic multiplicity {alg}, geometric {geo}"
        A1 = S1 + L * S0 @ Df
        _, smin_c, _ = stability.invertibility(A1)
        tol_c = RTOL * max(1.0, float(np.linalg.norm(S1, 2)), abs(L) * float(np.linalg.norm(Df, 2)))
        if not smin_c > tol_c:
            return f"Def. 1 (vi_c) fails: S1 + x1* S0 Df_bar is singular (sigma_min {smin_c:.3g})"
        return ""


def _scalar_verdicts(s0: np.ndarray, s1: np.ndarray, df: np.ndarray, fb: np.ndarray, L: np.ndarray
                     ) -> tuple[list[str], np.ndarray]:
    """:meth:`_ClosedForm._def1` and :func:`hybavg.stability.leading_order_verdict` for one slow state,
    on arrays of points (the same tests and tolerances written out for 1 x 1 matrices, where every
    norm and singular value is an absolute value). Returns (why Def. 1 fails or '', verdict)."""
    M = s0.shape[0]
    why = [""] * M
    a0 = np.abs(s0)
    tol0 = RTOL * np.maximum(1.0, a0)
    A1 = s1 + L * s0 * df
    tol_c = RTOL * np.maximum(np.maximum(1.0, np.abs(s1)), np.abs(L) * np.abs(df))
    d1 = np.abs(s0 - 1.0)
    alg = d1 <= np.maximum(np.sqrt(tol0), 1e-6)
    geo = ~(d1 > tol0)
    bad_L = ~(L > 0)
    bad_iii = np.abs(fb) > RTOL * np.maximum(1.0, np.abs(df))
    bad_a = ~(a0 > tol0)
    bad_b = alg != geo
    bad_c = ~(np.abs(A1) > tol_c)
    for i in np.flatnonzero(bad_L | bad_iii | bad_a | bad_b | bad_c):
        if bad_L[i]:
            why[i] = f"Def. 1 (i) fails: phase period x1* - c = {L[i]:.6g} is not positive"
        elif bad_iii[i]:
            why[i] = f"Def. 1 (iii) fails: f_bar(x2*) = {[float(fb[i])]} is not 0"
        elif bad_a[i]:
            why[i] = f"Def. 1 (vi_a) fails: S0 is singular (sigma_min {a0[i]:.3g})"
        elif bad_b[i]:
            why[i] = (f"Def. 1 (vi_b) fails: eigenvalue 1 of S0 has algebraic multiplicity {int(alg[i])}, "
                      f"geometric {int(geo[i])}")
        else:
            why[i] = f"Def. 1 (vi_c) fails: S1 + x1* S0 Df_bar is singular (sigma_min {abs(A1[i]):.3g})"
    # leading_order_verdict: rule 1 (|mu| = |s0| off the unit circle), else the first-order rate:
    # W = S0^T S1 + x1* Df_bar when S0 is orthogonal (|s0^2 - 1| <= tol), else Re(conj(mu) A1) = s0 A1
    off = a0 - 1.0
    ortho = np.abs(s0 * s0 - 1.0) <= tol0
    W = s0 * s1 + L * df
    rate = np.where(ortho, W, s0 * A1)
    wtol = RTOL * np.maximum(1.0, np.abs(np.where(ortho, W, A1)))
    verdict = np.where(rate < -wtol, "stable", np.where(rate > wtol, "unstable", "inconclusive")).astype(object)
    verdict[off < -tol0] = "stable"
    verdict[off > tol0] = "unstable"
    return why, verdict


def _analyze_point(system: HybridSystem, p: np.ndarray, n: int) -> tuple[np.ndarray, str, str]:
    """The prediction at one point by a full :func:`hybavg.analyze` (the numeric fallback)."""
    from .averaging import analyze

    eig = np.full(n, np.nan, dtype=complex)
    try:
        rep = analyze(system.with_params(**dict(zip(system.params, p.tolist(), strict=True))))
    except HybavgError as exc:
        return eig, "inconclusive", f"analysis failed: {exc}"
    status = "ok"
    if not rep.averageable:
        failed = [c.id for c in rep.conditions if c.status == "fail"]
        unknown = [c.id for c in rep.conditions if c.status == "unknown"]
        status = ("Def. 1 (" + ", ".join(failed) + ") fails" if failed
                  else "Def. 1 (" + ", ".join(unknown) + ") could not be checked")
    if rep.predicted_eigenvalues is not None and len(rep.predicted_eigenvalues) == n:
        eig[:] = rep.predicted_eigenvalues
    return eig, rep.verdict, status


# ====================================================================== the true fixed points
def _fixed_point_batch(P: ReturnMap, guesses: np.ndarray, params: np.ndarray, *, tol: float, maxiter: int,
                       workers: int | None, progress: Callable[[int], Any] | None = None) -> Any:
    """:meth:`ReturnMap.fixed_point_batch` on at most ``workers`` threads (None: one per CPU): the
    one place where the sweep calls the batch engine (``progress(n)`` after each range of tasks)."""
    return P.fixed_point_batch(guesses, params, tol=tol, maxiter=maxiter, workers=workers, progress=progress)


def _empty(M: int, nc: int) -> dict[str, np.ndarray]:
    """Result arrays of :func:`_solve` for M points before anything is computed."""
    return {"x2": np.full((M, nc), np.nan), "eigenvalues": np.full((M, nc), np.nan, dtype=complex),
            "status": np.zeros(M, dtype=np.int64), "iterations": np.zeros(M, dtype=np.int64),
            "residual": np.full(M, np.nan), "flow_time": np.full(M, np.nan), "guesses": np.full((M, nc), np.nan)}


def _solve(P: ReturnMap, PP: np.ndarray, U0: np.ndarray, lines: int | None, *, tol: float, maxiter: int,
           workers: int | None, progress: Callable[[int], Any] | None = None) -> dict[str, np.ndarray]:
    """True fixed points at the parameter rows PP (M, NP) from the guesses U0 (M, nc).

    ``lines``: None, every point independent; else the points are ``lines`` consecutive lines of
    equal length, and each point after a line's first starts from its predecessor's fixed point
    (its own U0 entry if the predecessor failed). Lines are solved together, one column at a time.
    ``progress(n)`` is called as points are done.
    """
    if lines is None:
        fb = _fixed_point_batch(P, U0, PP, tol=tol, maxiter=maxiter, workers=workers, progress=progress)
        return {"x2": fb.points, "eigenvalues": fb.eigenvalues, "status": fb.status, "iterations": fb.iterations,
                "residual": fb.residual, "flow_time": fb.flow_time, "guesses": fb.guesses}
    M, nc = U0.shape
    length = M // lines
    idx = np.arange(M).reshape(lines, length)
    out = _empty(M, nc)
    prev: np.ndarray | None = None
    for j in range(length):
        rows = idx[:, j]
        U = U0[rows].copy()
        if prev is not None:
            good = out["status"][prev] == ReturnMapStatus.OK
            U[good] = out["x2"][prev[good]]
        fb = _fixed_point_batch(P, U, PP[rows], tol=tol, maxiter=maxiter, workers=workers, progress=progress)
        out["x2"][rows] = fb.points
        out["eigenvalues"][rows] = fb.eigenvalues
        out["status"][rows] = fb.status
        out["iterations"][rows] = fb.iterations
        out["residual"][rows] = fb.residual
        out["flow_time"][rows] = fb.flow_time
        out["guesses"][rows] = U
        prev = rows
    return out


# ---------------------------------------------------------------------- worker side
_WORKER_MAPS: dict[str, ReturnMap] = {}
_WORKER_LOCK = threading.Lock()


def _payload(system: HybridSystem) -> bytes:
    """The system as bytes a worker process can load (no compiled objects: the worker compiles, or
    loads from its cache, by itself)."""
    fresh = system.with_params()  # a copy without the compiled-model slot
    try:
        return pickle.dumps(fresh)
    except (TypeError, pickle.PicklingError, AttributeError):
        import cloudpickle  # shipped with dask.distributed

        return bytes(cloudpickle.dumps(fresh))


def _worker_map(payload: bytes, key: str, options: Mapping[str, Any]) -> ReturnMap:
    """The return map for a payload, built once per process."""
    P = _WORKER_MAPS.get(key)
    if P is None:
        system = pickle.loads(payload)
        P = return_map(system, **options)
        _WORKER_MAPS.clear()  # one sweep's map at a time
        _WORKER_MAPS[key] = P
    return P


def _run_chunk(payload: bytes, key: str, options: Mapping[str, Any], PP: np.ndarray, U0: np.ndarray,
               lines: int | None, tol: float, maxiter: int, workers: int | None) -> dict[str, np.ndarray]:
    """One chunk, in a Dask worker process (module-level so that it pickles by reference)."""
    # One chunk at a time per process: each chunk's batch already runs on all of the process's
    # cores (or ``workers`` threads), and Numba's default threading layer does not allow parallel
    # kernels launched from several threads at once (a Dask worker with --nthreads > 1).
    with _WORKER_LOCK:
        P = _worker_map(payload, key, options)
        return _solve(P, PP, U0, lines, tol=tol, maxiter=maxiter, workers=workers)


# ====================================================================== sweep
def sweep(model: Any, grid: Mapping[str, Any] | Sequence[Mapping[str, float]], *,
          quantities: Sequence[str] = QUANTITIES, guess: Any = None, continuation: bool = False,
          params: Mapping[str, float] | None = None, section: str | None = None,
          coords: Sequence[str] | str | None = None, on: str | None = None, tol: float = 1e-12,
          maxiter: int = 50, rtol: float = 1e-12, atol: float = 1e-14, max_time: float | None = None,
          max_step: float = math.inf, max_steps: int = 100_000, max_events: int = 1000,
          workers: int | None = None, scheduler: Any = None,
          chunk_size: int | None = None, progress: bool = True) -> SweepResult:
    r"""True fixed points and multipliers against the averaged prediction over a parameter grid.

    Parameters
    ----------
    model : HybridSystem or str
        A system, built-in model name or model-file path.
    grid : mapping name -> array, or sequence of mappings
        A mapping gives the full product of its axes (first axis slowest, ``indexing='ij'``); a
        sequence gives the points one by one (parameters a point leaves out keep the base values).
    quantities : sequence of {'true', 'prediction'}
        What to compute: the true fixed point ('true') and/or the averaged prediction ('prediction').
    guess : array-like (nc,) or (M, nc), or mapping coordinate -> value, optional
        Newton's start (one for all points or one per point; a mapping fixes some coordinates and
        leaves the others at x2*); default: x2* at each point (the model's averaging fixed point;
        the map's reference point for a model without one).
    continuation : bool
        Continuation order: along the last grid axis (a list of points: in its order), each point
        starts from the previous point's converged fixed point (from its own start if that failed);
        every line along the last axis begins at its own start. Lines are independent, so this too
        parallelises and does not depend on the chunking.
    params : mapping, optional
        Base parameter values (the grid's values replace them at each point).
    section, coords, on, rtol, atol, max_time, max_step, max_steps, max_events
        As for :func:`hybavg.return_map`; one map is built at the base parameters and every point
        replaces its parameter vector (``max_time`` and, on a guard section, the reference point from
        which the solved state is found are the base map's).
    tol, maxiter
        As for :meth:`hybavg.ReturnMap.fixed_point`.
    workers : int, optional
        Threads of the compiled parallel batch (default: all cores); with a scheduler, per chunk on
        each Dask worker.
    scheduler : str or dask.distributed.Client, optional
        ``"tcp://host:port"`` of a running Dask scheduler, or a client: chunks are computed on the
        cluster's workers (each worker process loads the model and compiles it, or loads it from
        its cache, once).
    chunk_size : int, optional
        Points per chunk (with continuation rounded to whole lines). Default: locally one chunk (one
        call of the parallel batch), on a cluster 4 chunks per Dask worker thread.
    progress : bool
        A tqdm bar on stderr, shown only when stderr is a terminal.

    Returns
    -------
    SweepResult

    Raises
    ------
    ParameterError
        Unknown grid parameters, non-finite values, bad ``workers`` or ``chunk_size``.
    ReturnMapError
        The section or coordinates do not fit the model, or a bad ``guess``.

    Notes
    -----
    The results are identical bit for bit whatever ``workers``, ``chunk_size`` or the cluster: each
    point's Newton iteration is the same compiled code (:meth:`ReturnMap.fixed_point_batch`, equal bit
    for bit to :meth:`ReturnMap.fixed_point`) on the same inputs, and chunks are whole continuation
    lines. Thm. 1's prediction is DP_bar = DR_bar(x2*) (I + eps x1* Df_bar(x2*)).
    """
    q = _check_sweep_args(quantities, workers, chunk_size)
    options: dict[str, Any] = {
        "section": section, "coords": list(coords) if isinstance(coords, list | tuple) else coords, "on": on,
        "rtol": rtol, "atol": atol, "max_time": max_time, "max_step": max_step, "max_steps": max_steps,
        "max_events": max_events}
    setup = _setup(model, grid, params, options)
    starts = _starts(setup, guess)
    line = setup.grid.shape[-1] if continuation else None
    true = _truth(setup, starts, line, q, tol=tol, maxiter=maxiter, workers=workers, scheduler=scheduler,
                  chunk_size=chunk_size, progress=progress)
    pred = _prediction(setup, q, progress=progress)
    return _result(setup, starts, true, pred, continuation=continuation, tol=tol, maxiter=maxiter)


# ---------------------------------------------------------------------- the steps of a sweep
@dataclass(frozen=True, eq=False)
class _Setup:
    """What the steps of :func:`sweep` share: the system at the base parameters, the grid, the return
    map built once at the base parameters, its options as resolved by it (a worker builds its map from
    them), and the full parameter vector at each point (M, NP)."""

    system: HybridSystem
    grid: _Grid
    map: ReturnMap
    options: dict[str, Any]
    params: np.ndarray


@dataclass(frozen=True, eq=False)
class _Starts:
    """Newton's starts: x2* at each point (the map's reference point for a model without averaging
    data) and the start of each point's search (M, nc)."""

    x2_star: np.ndarray
    guesses: np.ndarray


@dataclass(frozen=True, eq=False)
class _Prediction:
    """Thm. 1's prediction at each point: eigenvalues of DP_bar (M, nc), leading-order verdict, status of
    the prediction, and how it was computed."""

    eigenvalues: np.ndarray
    verdict: np.ndarray
    status: np.ndarray
    method: str


def _check_positive_int(name: str, value: Any) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1):
        raise ParameterError(f"{name} must be a positive integer or None, got {value!r}")


def _check_sweep_args(quantities: Sequence[str], workers: int | None, chunk_size: int | None) -> tuple[str, ...]:
    """The quantities as a tuple, after checking them, ``workers`` and ``chunk_size``."""
    q = tuple(quantities)
    bad = [x for x in q if x not in QUANTITIES]
    if bad or not q:
        raise ParameterError(f"quantities must be a non-empty subset of {list(QUANTITIES)}, got {list(q)}")
    _check_positive_int("workers", workers)
    _check_positive_int("chunk_size", chunk_size)
    return q


def _setup(model: Any, grid: Any, params: Mapping[str, float] | None, options: dict[str, Any]) -> _Setup:
    """Load the model, read the grid, build the return map at the base parameters (``options`` then
    holds what the map resolved: its section, side, coordinates and ``max_time``) and fill in the
    parameter vector of every point."""
    from .model.files import load_model

    system = load_model(model) if not isinstance(model, HybridSystem) else model
    if params:
        system = system.with_params(**params)
    g = _grid(system, grid)
    P = return_map(system, **options)
    options["max_time"] = P.max_time
    options["section"], options["on"], options["coords"] = P.section, P.on, list(P.coords)
    names = P.param_names
    PP = np.tile(np.array([P.params[k] for k in names], dtype=np.float64), (g.values.shape[0], 1))
    for j, k in enumerate(g.names):
        PP[:, names.index(k)] = g.values[:, j]
    return _Setup(system=system, grid=g, map=P, options=options, params=PP)


def _starts(setup: _Setup, guess: Any) -> _Starts:
    """x2* at each point, and Newton's starts: x2*, or the given guess."""
    system, P, PP = setup.system, setup.map, setup.params
    M, nc = PP.shape[0], P.dimension
    if system.averaging is not None:
        xs = _fixed_point_fn(system)(PP)
        x2s = xs[:, [system.states.index(c) for c in P.coords]]
    else:
        x2s = np.broadcast_to(P.default_guess(), (M, nc)).copy()
    if isinstance(guess, Mapping):
        U0 = _guess_of_mapping(P, x2s, guess)
    elif guess is None:
        U0 = _guess_x2_star(P, PP, x2s)
    else:
        U0 = _guess_of_array(guess, M, nc)
    return _Starts(x2_star=x2s, guesses=U0)


def _guess_of_mapping(P: ReturnMap, x2s: np.ndarray, guess: Mapping[str, Any]) -> np.ndarray:
    """x2* with the coordinates the mapping names replaced by its values."""
    unknown = [k for k in guess if k not in P.coords]
    if unknown:
        raise ReturnMapError(f"guess names {unknown}, which are not section coordinates "
                             f"(coordinates: {', '.join(P.coords)})")
    U0 = x2s.copy()
    for j, c in enumerate(P.coords):
        if c in guess:
            U0[:, j] = float(guess[c])
    if not np.all(np.isfinite(U0)):
        raise ReturnMapError("guess must be finite (and x2* finite for the coordinates it leaves out)")
    return U0


def _guess_x2_star(P: ReturnMap, PP: np.ndarray, x2s: np.ndarray) -> np.ndarray:
    """x2* itself, which must then be finite at every point."""
    U0 = x2s.copy()
    if not np.all(np.isfinite(U0)):
        badrows = np.flatnonzero(~np.all(np.isfinite(U0), axis=1))
        first = dict(zip(P.param_names, PP[badrows[0]].tolist(), strict=True))
        raise ReturnMapError(f"the averaged fixed point x2* is not finite (or not real) at {badrows.size} "
                             f"grid point(s), e.g. {first}: give guess=")
    return U0


def _guess_of_array(guess: Any, M: int, nc: int) -> np.ndarray:
    """One start (nc,) for all points or one per point (M, nc)."""
    g = np.asarray(guess, dtype=np.float64)
    if g.ndim == 1 and nc == 1 and g.shape[0] == M and M != 1:
        g = g[:, None]
    g = np.atleast_2d(g)
    if g.shape not in ((1, nc), (M, nc)) or not np.all(np.isfinite(g)):
        raise ReturnMapError(f"guess must be finite with shape ({nc},) or ({M}, {nc}), got {np.shape(guess)}")
    return np.ascontiguousarray(np.broadcast_to(g, (M, nc)))


def _truth(setup: _Setup, starts: _Starts, line: int | None, q: tuple[str, ...], *, tol: float, maxiter: int,
           workers: int | None, scheduler: Any, chunk_size: int | None, progress: bool) -> dict[str, np.ndarray]:
    """The true fixed-point search at every point (the columns of :func:`_empty`; not computed: status -1
    and the starts)."""
    U0 = starts.guesses
    if "true" in q:
        return _run(setup.map, setup.system, setup.options, setup.params, U0, line, tol=tol, maxiter=maxiter,
                    workers=workers, scheduler=scheduler, chunk_size=chunk_size, progress=progress)
    true = _empty(*U0.shape)
    true["guesses"][:] = U0
    true["status"][:] = -1
    return true


def _prediction(setup: _Setup, q: tuple[str, ...], *, progress: bool) -> _Prediction:
    """Thm. 1's prediction at every point, or NaN eigenvalues and "not computed"."""
    if "prediction" in q:
        pred, verdict, pstatus, method = _predict(setup.system, setup.map, setup.params, progress=progress)
        return _Prediction(eigenvalues=pred, verdict=verdict, status=pstatus, method=method)
    M, nc = setup.params.shape[0], setup.map.dimension
    return _Prediction(eigenvalues=np.full((M, nc), np.nan, dtype=complex), verdict=np.full(M, "", dtype=object),
                       status=np.full(M, "not computed", dtype=object), method="not computed")


def _result(setup: _Setup, starts: _Starts, true: Mapping[str, np.ndarray], pred: _Prediction, *,
            continuation: bool, tol: float, maxiter: int) -> SweepResult:
    options = {**{k: v for k, v in setup.options.items() if k != "coords"}, "tol": tol, "maxiter": maxiter}
    return SweepResult(model=setup.system.name, axes=setup.grid.axes, shape=setup.grid.shape,
                       param_names=setup.map.param_names, params=setup.params, coords=setup.map.coords,
                       guesses=true["guesses"], status=true["status"], fixed_points=true["x2"],
                       eigenvalues=true["eigenvalues"], iterations=true["iterations"], residual=true["residual"],
                       flow_time=true["flow_time"], x2_star=starts.x2_star, predicted_eigenvalues=pred.eigenvalues,
                       verdict=pred.verdict.astype(str), prediction_status=pred.status.astype(str),
                       prediction_method=pred.method, continuation=bool(continuation), options=options)


def _chunks(M: int, line: int | None, chunk_size: int) -> list[slice]:
    """Consecutive slices of the M points, each a whole number of lines (``line`` points each)."""
    unit = line or 1
    per = max(1, math.ceil(chunk_size / unit)) * unit
    return [slice(s, min(s + per, M)) for s in range(0, M, per)]


def _bar(total: int, progress: bool, desc: str) -> Any:
    if not progress:
        return None
    from tqdm import tqdm

    # disable=None: shown only when stderr is a terminal
    return tqdm(total=total, desc=desc, unit="pt", file=sys.stderr, disable=None, leave=False)


def _run(P: ReturnMap, system: HybridSystem, options: Mapping[str, Any], PP: np.ndarray, U0: np.ndarray,
         line: int | None, *, tol: float, maxiter: int, workers: int | None, scheduler: Any,
         chunk_size: int | None, progress: bool) -> dict[str, np.ndarray]:
    M, nc = U0.shape
    out = _empty(M, nc)
    bar = _bar(M, progress, f"sweep {system.name}")
    try:
        if scheduler is None:
            # by default one call of the parallel batch for all points (no chunk waits for its
            # slowest range while the other threads idle); the bar follows its ranges of tasks
            slices = _chunks(M, line, chunk_size or M)
            update = None if bar is None else bar.update
            for s in slices:
                lines = None if line is None else (s.stop - s.start) // line
                res = _solve(P, PP[s], U0[s], lines, tol=tol, maxiter=maxiter, workers=workers, progress=update)
                for k, v in res.items():
                    out[k][s] = v
        else:
            _run_dask(system, options, PP, U0, line, out, tol=tol, maxiter=maxiter, workers=workers,
                      scheduler=scheduler, chunk_size=chunk_size, bar=bar)
    finally:
        if bar is not None:
            bar.close()
    return out


def _run_dask(system: HybridSystem, options: Mapping[str, Any], PP: np.ndarray, U0: np.ndarray,
              line: int | None, out: dict[str, np.ndarray], *, tol: float, maxiter: int, workers: int | None,
              scheduler: Any, chunk_size: int | None, bar: Any) -> None:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:  # pragma: no cover - depends on the environment
        raise ParameterError("scheduler= needs dask.distributed (pip install 'hybavg[distributed]')") from None
    own = False
    if isinstance(scheduler, str):
        try:
            client = Client(scheduler, timeout="10s", set_as_default=False)
        except OSError as exc:
            raise ParameterError(f"cannot connect to the Dask scheduler {scheduler!r}: {exc}") from None
        own = True
    elif isinstance(scheduler, Client):
        client = scheduler
    else:
        raise ParameterError(f"scheduler must be an address 'tcp://host:port' or a dask.distributed.Client, "
                             f"got {type(scheduler).__name__}")
    try:
        M = PP.shape[0]
        if chunk_size is None:
            nthreads = sum(client.nthreads().values()) or 1
            chunk_size = max(16, math.ceil(M / (4 * nthreads)))
        payload = _payload(system)
        key = hashlib.sha256(payload + repr(sorted(options.items())).encode()).hexdigest()
        slices = _chunks(M, line, chunk_size)
        futures = {}
        for s in slices:
            lines = None if line is None else (s.stop - s.start) // line
            fut = client.submit(_run_chunk, payload, key, dict(options), PP[s].copy(), U0[s].copy(), lines,
                                tol, maxiter, workers, pure=False)
            futures[fut] = s
        for fut in as_completed(list(futures), loop=client.loop):  # this client's, not a default one
            s = futures[fut]
            res = fut.result()
            for k, v in res.items():
                out[k][s] = v
            if bar is not None:
                bar.update(s.stop - s.start)
    finally:
        if own:
            client.close()


def _closed_form(system: HybridSystem, report: Any, coords: tuple[str, ...]) -> _ClosedForm | None:
    """A :class:`_ClosedForm` from a report, or None when some closed form is missing."""
    assert system.averaging is not None
    af = report.averaged_field
    if (len(system.modes) != 1 or report.DRbar_expr is None or report.S0_expr is None or report.S1_expr is None
            or af.jacobian_expr is None or af.expr is None or tuple(system.averaging.slow) != tuple(coords)):
        return None
    return _ClosedForm(system, report, report.guard)


def _predict(system: HybridSystem, P: ReturnMap, PP: np.ndarray, *, progress: bool
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Thm. 1's prediction at every row of PP.

    SymPy's closed forms hold for one sign pattern of the parameters (:mod:`hybavg.averaging` makes
    positive parameters positive symbols), so the points are grouped by sign pattern and
    :func:`hybavg.analyze` runs once per group, at the group's first point (the base parameters for
    the base pattern); its closed forms are evaluated at every point of the group. A group whose
    analysis has no closed form (numeric quadrature, a multi-mode cycle) is analysed point by point.
    """
    from .averaging import analyze

    M, nc = PP.shape[0], P.dimension
    pred = np.full((M, nc), np.nan, dtype=complex)
    verdict = np.full(M, "inconclusive", dtype=object)
    pstatus = np.full(M, "", dtype=object)
    if system.averaging is None:
        pstatus[:] = "the model has no averaging data"
        verdict[:] = ""
        return pred, verdict, pstatus, "not available"
    names = tuple(system.params)
    base_signs = np.array([(v > 0) - (v < 0) for v in system.params.values()])
    signs = (PP > 0).astype(int) - (PP < 0).astype(int)
    patterns, inverse = np.unique(signs, axis=0, return_inverse=True)
    inverse = np.asarray(inverse).reshape(-1)
    per_point: list[int] = []
    n_closed = 0
    for gi, pat in enumerate(patterns):
        rows = np.flatnonzero(inverse == gi)
        at = system if np.array_equal(pat, base_signs) else system.with_params(
            **dict(zip(names, PP[rows[0]].tolist(), strict=True)))
        try:
            report = analyze(at)
        except HybavgError as exc:
            pstatus[rows] = f"analysis failed: {exc}"
            continue
        structural = [c.id for c in report.conditions if c.id in ("ii", "v_a") and c.status == "fail"]
        if structural:  # the form of F or of pi_1 R, not a parameter value: the same for the whole group
            pstatus[rows] = "Def. 1 (" + ", ".join(structural) + ") fails"
            continue
        cf = _closed_form(at, report, P.coords)
        if cf is None:
            per_point.extend(rows.tolist())
            continue
        e, v, st = cf(PP[rows])
        pred[rows], verdict[rows], pstatus[rows] = e, v, st
        n_closed += rows.size
    if per_point:
        bar = _bar(len(per_point), progress, f"analyze {system.name}")
        try:
            for i in per_point:
                pred[i], verdict[i], pstatus[i] = _analyze_point(system, PP[i], nc)
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
    if not per_point:
        method = "closed form"
    elif not n_closed:
        method = "analyze per point"
    else:
        method = f"closed form; analyze at {len(per_point)} point(s)"
    return pred, verdict, pstatus, method


# ====================================================================== plot
@dataclass(frozen=True)
class SweepPlot:
    """What :func:`plot_sweep` drew (for tests and for restyling).

    Attributes
    ----------
    figure : matplotlib.figure.Figure
        The figure.
    axes : tuple of two Axes
        The heat map of the true spectral radius and the panel of the prediction error.
    image, error_image : matplotlib.image.AxesImage
        The two heat maps.
    true_boundary, predicted_boundary : matplotlib.contour.QuadContourSet or None
        The contours of the true and the predicted stability boundary (spectral radius 1); None
        where the level 1 is not crossed.
    """

    figure: Figure
    axes: tuple[Axes, Axes]
    image: Any
    error_image: Any
    true_boundary: Any
    predicted_boundary: Any


def plot_sweep(result: SweepResult, *, axes: Sequence[Axes] | None = None, cmap: str = "viridis") -> SweepPlot:
    """Heat map of the true spectral radius over the first two grid axes with the true (|lambda| = 1,
    solid) and predicted (dashed) stability boundaries as contours, and a panel of the prediction error
    (log10). Other grid axes are taken at their first value.

    Parameters
    ----------
    result : SweepResult
        A grid sweep with at least two axes.
    axes : two matplotlib Axes, optional
        Where to draw (default: a new figure with two panels).
    cmap : str
        Colour map of both panels.
    """
    import matplotlib.pyplot as plt

    if len(result.axes) < 2:
        raise ParameterError("plot_sweep needs a grid sweep over at least two parameters")
    names = list(result.axes)
    xn, yn = names[0], names[1]
    x, y = result.axes[xn], result.axes[yn]
    sel = (slice(None), slice(None)) + (0,) * (len(names) - 2)
    rho = result.grid(result.spectral_radius)[sel]
    prho = result.grid(result.predicted_spectral_radius)[sel]
    err = result.grid(result.prediction_error)[sel]
    if axes is None:
        fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    else:
        a0, a1 = axes
        fig = a0.figure  # type: ignore[assignment]
    X, Y = np.meshgrid(x, y, indexing="ij")
    im = a0.pcolormesh(X, Y, rho, shading="nearest", cmap=cmap)
    fig.colorbar(im, ax=a0, label="true spectral radius")

    def boundary(ax: Axes, Z: np.ndarray, **kw: Any) -> Any:
        Zm = np.ma.masked_invalid(Z)
        if Zm.count() < 4 or Zm.min() > 1 or Zm.max() < 1 or min(Z.shape) < 2:
            return None
        return ax.contour(X, Y, Zm, levels=[1.0], **kw)

    tb = boundary(a0, rho, colors="white", linestyles="solid", linewidths=2)
    pb = boundary(a0, prho, colors="red", linestyles="dashed", linewidths=1.5)
    from matplotlib.lines import Line2D

    def label(what: str, drawn: Any, Z: np.ndarray) -> str:
        """The legend entry; a boundary that is not drawn says where the grid is instead."""
        if drawn is not None:
            return f"{what} |lambda| = 1"
        Zm = np.ma.masked_invalid(Z)
        side = "" if Zm.count() == 0 else (" (all < 1)" if Zm.max() < 1 else " (all > 1)" if Zm.min() > 1 else "")
        return f"{what} |lambda| = 1: not in the grid{side}"

    a0.legend(handles=[Line2D([], [], color="white", lw=2, label=label("true", tb, rho)),
                       Line2D([], [], color="red", ls="--", lw=1.5, label=label("predicted", pb, prho))],
              loc="upper right", framealpha=0.6, facecolor="grey")
    a0.set(xlabel=xn, ylabel=yn, title=f"{result.model}: true spectral radius")
    with np.errstate(divide="ignore", invalid="ignore"):
        lerr = np.log10(err)
    lerr = np.where(np.isfinite(lerr), lerr, np.nan)
    im2 = a1.pcolormesh(X, Y, lerr, shading="nearest", cmap=cmap)
    fig.colorbar(im2, ax=a1, label="log10 |lambda_true - lambda_predicted|")
    a1.set(xlabel=xn, ylabel=yn, title="prediction error (Thm. 1)")
    return SweepPlot(figure=fig, axes=(a0, a1), image=im, error_image=im2, true_boundary=tb,
                     predicted_boundary=pb)

