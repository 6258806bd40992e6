r"""Pseudo-arclength continuation of fixed points of the true return map, with Thm. 1's prediction.

:func:`continuation` follows a fixed point x(p) of the true return map P(x; p) (:mod:`hybavg.return_map`)
in one parameter p (the model's eps by default), the way Lemma 2 of De, Burden & Koditschek follows the
fixed point rho(eps) from eps = 0, but without the eps-small assumption: it goes on until the parameter
interval ends, the map stops existing, or ``max_points``. Along the branch it records the multipliers
(eigenvalues of DP), the cycle's flow time and, for a model with averaging data, Thm. 1's prediction
DP_bar = DR_bar (I + eps x1* Df_bar) at the same parameters, so that :class:`Branch` says where the
prediction stops holding.

Method (Keller's pseudo-arclength continuation; e.g. Kuznetsov, "Elements of Applied Bifurcation
Theory", 3rd ed., Sec. 10.2; Allgower & Georg, "Introduction to Numerical Continuation Methods", Ch. 2)
-------------------------------------------------------------------------------------------------
The unknown is y = (x, p) in R^(n+1) and the branch is the zero set of G(x, p) = P(x; p) - x, whose
derivative is DG = [DP - I, dP/dp]. With the unit tangent t_i at the accepted point y_i (the null vector
of DG(y_i), oriented like t_(i-1)), one step of arclength ds predicts y_i + ds t_i and corrects by Newton's
method on the n+1 equations G(y) = 0, t_i . (y - y_i) = ds. Its Jacobian [[DP - I, dP/dp], [t_i^T]] stays
regular at a fold (where DP - I is singular but dP/dp is not in its range), so folds are passed, not
stopped at. The step adapts: it grows after a corrector that converged in at most 3 evaluations, shrinks
after one that needed 6 or more, and is halved and retried when the corrector fails, the map fails, or
the tangent turns by more than ``MAX_TURN`` radians in one step (which keeps a fold resolved).

Derivatives
-----------
DP is exact (the variational equations with the saltation correction, :meth:`ReturnMap.jacobian`).
dP/dp is not provided by the engine; it is the central difference (P(x; p + h) - P(x; p - h)) / (2h) with
h = ``FD_REL_STEP`` max(1, |p|) = 1e-4 max(1, |p|). Its error is h^2/6 |d^3P/dp^3| (truncation) plus
about delta/h from the integration error delta ~ rtol max(1, |x|) ~ 1e-12 of each evaluation (which is
not smooth in p: the adaptive steps change with p); the sum is smallest near h = (3 delta/M3)^(1/3) ~
1.4e-4 for M3 = |d^3P/dp^3| ~ 1, and with h = 1e-4 it is about 1e-8 (M3/6 + 1) in the units of x per unit
p. This error enters only the corrector's Jacobian and the tangent, never the equations solved: a point
is accepted when |G(x, p)|_inf <= ``tol`` max(1, |x|_inf), whatever dP/dp was, so the fixed points and
their multipliers are as accurate as the map itself; the inexact column turns Newton's quadratic
convergence into a linear one with rate about 1e-8, and tilts the tangent (and so the arclength values)
by about 1e-8. The special points below are roots of functions of the exact DP at points with G = 0, so
their location does not depend on h either. Where p - h or p + h is outside the map's domain, a one-sided
difference (error O(h)) is used.

Special points
--------------
Between two accepted points the test functions below are checked for a sign change; a change is
located by Brent's method in the arclength sigma of the segment, each evaluation a corrector solve of
G = 0, t_i . (y - y_i) = sigma, so the located point lies on the branch.

* ``fold``: phi = det(DP - I) = prod(lambda - 1): a real multiplier through +1 (a turn of the branch in
  p when dp/ds changes sign there; otherwise a branch point).
* ``period_doubling``: phi = det(DP + I) = prod(lambda + 1): a real multiplier through -1.
* ``neimark_sacker``: phi = prod_(i<j) (lambda_i lambda_j - 1) (the bialternate-product test function,
  Kuznetsov Sec. 10.2.2), kept only when the located pair is complex (a real pair with lambda_i lambda_j
  = 1 is a neutral saddle, not a bifurcation).
* ``multiplier_zero``: phi = det(DP) = prod(lambda): a real multiplier through 0, where the approach to
  the fixed point turns from monotone to oscillatory (alternating).
* ``validity_limit`` (first only): phi = e(p) - (eig_atol + eig_rtol max|lambda_true|), e = max_i
  |lambda_true,i - lambda_pred,pi(i)| over the best matching pi; before it the prediction is within the
  tolerance.
* ``verdict_mismatch`` (first only): phi = (rho_pred - 1)(rho_true - 1), rho the spectral radii: the
  stability that Thm. 1's eigenvalues at this parameter imply first disagrees with the true map's.
* ``phase_rate_zero`` (first only): phi = min of the phase rate F1 over the nominal orbit {(x1, x2(p)) :
  x1 in [c, x1*]} through the branch's fixed point (Def. 1(i), docs/paper-notes.md item 6).
* ``condition_change``: the status of a Def. 1 condition in :func:`hybavg.analyze` at the branch's
  parameter values changes (every condition the analysis evaluates: (i)-(vi)(c)). The analysis runs at the
  start, every ``def1_stride``-th point and the last; a change between two checks is found by bisection
  over the points in between, then located by bisection in the parameter alone (the conditions are about
  the averaging data at the parameters, not the true fixed point) to ``def1_xtol``; the special point
  carries ``condition`` with the condition's id, the two statuses, the bracket and the analysis' evidence
  (detail, values, tolerance) either side.
* ``end``: the last point of the branch, with ``stop_reason``.

Ends of a branch: the parameter leaves [start, stop] (the last point is solved at the end value), or
``max_points``, or no step can be taken (the map fails: guard not reached, phase rate not positive,
grazing, domain left; a phase rate that reaches zero just past the last point is then located with the
fixed point frozen there), or (``stop_on_def1``) a condition that held at the start fails: a located
``condition_change`` to 'fail' (the points beyond are dropped), or the sign change of det S0 (Def.
1(vi)(a)) or of det(S1 + x1* S0 Df_bar) (Def. 1(vi)(c)), followed at every point with the closed-form
prediction and located like the special points.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from . import stability
from .errors import AnalysisError, HybavgError, ParameterError, ReturnMapError
from .model import HybridSystem

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .return_map import ReturnMap

__all__ = ["Branch", "BranchPoint", "BranchPlot", "SpecialPoint", "ValidityRange", "continuation",
           "plot_branch", "validity_range"]

#: Default absolute tolerance on |lambda_true - lambda_pred| for the validity range.
EIG_ATOL = 1e-2
#: Default relative tolerance (times the true spectral radius) for the validity range.
EIG_RTOL = 1e-2
#: Relative step of the central difference dP/dp: h = FD_REL_STEP max(1, |p|) (see the module notes).
FD_REL_STEP = 1e-4
#: Largest turn of the tangent in one step (radians) before the step is halved.
MAX_TURN = 0.25
#: Corrector: Newton iterations allowed per step.
MAX_CORRECTOR_ITER = 12
#: Default stride of the Def. 1 re-check: the analysis runs at every DEF1_STRIDE-th point (and the last).
DEF1_STRIDE = 4
#: Default bisection tolerance of a Def. 1 change: |b - a| <= DEF1_XTOL max(1, |a|, |b|) in the parameter.
DEF1_XTOL = 1e-10

KINDS = ("fold", "period_doubling", "neimark_sacker", "multiplier_zero", "validity_limit",
         "verdict_mismatch", "phase_rate_zero", "condition_change", "end")


class _MapFailure(Exception):
    """The map could not be evaluated (status message in args[0])."""


class _CorrectorFailure(Exception):
    """The corrector did not converge."""


# ====================================================================== results
@dataclass(frozen=True, eq=False)
class BranchPoint:
    """One point of a branch.

    Attributes
    ----------
    value : float
        The continuation parameter's value.
    params : mapping
        Every parameter value at this point.
    fixed_point : ndarray (n,)
        The fixed point in section coordinates.
    eigenvalues : ndarray (n,) complex
        Multipliers of the true return map (eigenvalues of the exact DP).
    flow_time : float
        Time of one cycle of the true orbit.
    arclength : float
        Pseudo-arclength from the start (in the Euclidean norm of (x, p)).
    tangent : ndarray (n+1,)
        Unit tangent (dx/ds, dp/ds).
    predicted_eigenvalues : ndarray or None
        Thm. 1's eigenvalues of DP_bar at these parameters (None without averaging data).
    verdict : str or None
        The leading-order verdict of the averaging analysis at these parameters (Thm. 1 for eps small
        enough: it does not change with eps; 'inconclusive' where Def. 1 fails at the start).
    predicted_fixed_point : ndarray or None
        The averaging fixed point x2* at these parameters (section coordinates).
    def1_checks : mapping
        Signed test functions of the Def. 1 conditions that held at the start: ``vi_a`` = det S0,
        ``vi_c`` = det(S1 + x1* S0 Df_bar) (closed-form prediction only).
    min_phase_rate : float or None
        Smallest phase rate F1 on the nominal orbit through the fixed point.
    """

    value: float
    params: Mapping[str, float]
    fixed_point: np.ndarray
    eigenvalues: np.ndarray
    flow_time: float
    arclength: float
    tangent: np.ndarray
    predicted_eigenvalues: np.ndarray | None = None
    verdict: str | None = None
    min_phase_rate: float | None = None
    predicted_fixed_point: np.ndarray | None = None
    def1_checks: Mapping[str, float] = field(default_factory=dict)

    @property
    def spectral_radius(self) -> float:
        """max |lambda| of the true multipliers."""
        return float(np.max(np.abs(self.eigenvalues))) if self.eigenvalues.size else 0.0

    @property
    def predicted_spectral_radius(self) -> float | None:
        """max |lambda| of the predicted multipliers."""
        if self.predicted_eigenvalues is None:
            return None
        return float(np.max(np.abs(self.predicted_eigenvalues)))

    @property
    def eigenvalue_error(self) -> float | None:
        """max |lambda_true - lambda_pred| over the best matching."""
        if self.predicted_eigenvalues is None:
            return None
        return _eig_distance(self.eigenvalues, self.predicted_eigenvalues)

    def to_dict(self, coords: Sequence[str]) -> dict[str, Any]:
        """JSON-safe form (complex numbers as [re, im], non-finite numbers as None)."""
        out: dict[str, Any] = {
            "params": dict(self.params),
            "fixed_point": {c: float(v) for c, v in zip(coords, self.fixed_point, strict=True)},
            "eigenvalues": _cplx(self.eigenvalues),
            "spectral_radius": self.spectral_radius,
            "flow_time": self.flow_time,
            "arclength": self.arclength,
        }
        if self.predicted_eigenvalues is not None:
            out["predicted_eigenvalues"] = _cplx(self.predicted_eigenvalues)
            out["predicted_spectral_radius"] = self.predicted_spectral_radius
            out["eigenvalue_error"] = self.eigenvalue_error
            out["verdict"] = self.verdict
        if self.predicted_fixed_point is not None:
            out["predicted_fixed_point"] = {c: float(v) for c, v in
                                            zip(coords, self.predicted_fixed_point, strict=True)}
        if self.min_phase_rate is not None:
            out["min_phase_rate"] = self.min_phase_rate
        return _json(out)


@dataclass(frozen=True)
class SpecialPoint:
    """A located special point (see the module notes for each ``kind``).

    Attributes
    ----------
    kind : str
        One of ``fold, period_doubling, neimark_sacker, multiplier_zero, validity_limit,
        verdict_mismatch, phase_rate_zero, condition_change, end``.
    point : BranchPoint
        The point on the branch.
    message : str
        What happens there, in words.
    segment : int
        Index i of the branch segment (points i and i+1) it lies in.
    condition : mapping or None
        For ``condition_change``: ``id`` (``i, ii, iii, iv, v_a, v_b, vi_a, vi_b, vi_c``), ``label``
        (e.g. ``(v)(b)``), ``from`` and ``to`` (statuses), ``bracket`` [a, b] (the parameter values
        either side of the change; the point is at b) and the evidence ``before`` / ``after``
        ({``status``, ``detail``, ``values``, ``tolerance``} of the analysis at a and at b).
    """

    kind: str
    point: BranchPoint
    message: str
    segment: int
    condition: Mapping[str, Any] | None = None

    @property
    def value(self) -> float:
        """The continuation parameter's value."""
        return self.point.value

    def to_dict(self, coords: Sequence[str]) -> dict[str, Any]:
        """JSON-safe form with ``kind, params, fixed_point, eigenvalues, message``."""
        d = self.point.to_dict(coords)
        return _json({"kind": self.kind, "params": d["params"], "fixed_point": d["fixed_point"],
                      "eigenvalues": d["eigenvalues"], "message": self.message,
                      **({"predicted_eigenvalues": d["predicted_eigenvalues"]} if "predicted_eigenvalues" in d
                         else {}),
                      **({"condition": dict(self.condition)} if self.condition is not None else {})})


@dataclass(frozen=True)
class ValidityRange:
    """How far Thm. 1's prediction holds along a branch (None: not reached on the branch).

    Attributes
    ----------
    parameter : str
    start, reached : float
        Where the branch started and the farthest parameter value it reached.
    eig_atol, eig_rtol : float
        The tolerance: |lambda_true - lambda_pred| <= eig_atol + eig_rtol max|lambda_true|.
    validity_limit : float or None
        First parameter value where the tolerance is exceeded.
    verdict_mismatch : float or None
        First parameter value where the predicted and the true stability disagree.
    phase_rate_zero : float or None
        First parameter value where the phase rate reaches zero on the nominal orbit.
    """

    parameter: str
    start: float
    reached: float
    eig_atol: float
    eig_rtol: float
    validity_limit: float | None
    verdict_mismatch: float | None
    phase_rate_zero: float | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form."""
        return _json(dataclasses.asdict(self))

    def text(self) -> str:
        """One line: the three limits."""
        par = self.parameter

        def at(v: float | None, yes: str, no: str) -> str:
            return f"{yes} {par} = {v:.10g}" if v is not None else no

        whole = f"on the whole range {par} = {self.start:.6g} .. {self.reached:.6g}"
        tol = f"{self.eig_atol:g} + {self.eig_rtol:g} max|lambda|"
        return "; ".join([
            f"validity range in {par}: eigenvalues within {tol} "
            + at(self.validity_limit, "up to", whole),
            at(self.verdict_mismatch, "predicted and true stability first disagree at",
               f"predicted and true stability agree {whole}"),
            at(self.phase_rate_zero, "phase rate first zero at", f"phase rate positive {whole}"),
        ])


@dataclass(frozen=True)
class Branch:
    """A continued branch of fixed points of the true return map (see :func:`continuation`).

    Attributes
    ----------
    model : str
    parameter : str
        The continuation parameter.
    coords : tuple of str
        The section coordinates (names of ``fixed_point``'s entries).
    start, stop : float
        The requested parameter interval (the branch may turn and end at either end).
    points : tuple of BranchPoint
    special_points : tuple of SpecialPoint
        Located special points in branch order, the ``end`` point last.
    stop_reason : str
    validity : ValidityRange or None
        None for a model without averaging data.
    eig_atol, eig_rtol : float
        The tolerance of the validity range: |lambda_true - lambda_pred| <= eig_atol + eig_rtol
        max|lambda_true|.
    fd_step : float
        Relative step of the central differences in the parameter (the branch's tangent).
    notes : tuple of str
    """

    model: str
    parameter: str
    coords: tuple[str, ...]
    start: float
    stop: float
    points: tuple[BranchPoint, ...]
    special_points: tuple[SpecialPoint, ...]
    stop_reason: str
    validity: ValidityRange | None
    eig_atol: float
    eig_rtol: float
    fd_step: float
    notes: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.points)

    @property
    def values(self) -> np.ndarray:
        """The parameter along the branch."""
        return np.array([q.value for q in self.points])

    @property
    def fixed_points(self) -> np.ndarray:
        """(M, n) fixed points along the branch."""
        return np.array([q.fixed_point for q in self.points])

    @property
    def spectral_radius(self) -> np.ndarray:
        """True spectral radius along the branch."""
        return np.array([q.spectral_radius for q in self.points])

    @property
    def predicted_spectral_radius(self) -> np.ndarray | None:
        """Predicted spectral radius along the branch (None without averaging data)."""
        if not self.points or self.points[0].predicted_eigenvalues is None:
            return None
        return np.array([q.predicted_spectral_radius for q in self.points], dtype=float)

    def special(self, kind: str) -> tuple[SpecialPoint, ...]:
        """The special points of one kind."""
        if kind not in KINDS:
            raise ValueError(f"unknown kind {kind!r} (kinds: {', '.join(KINDS)})")
        return tuple(s for s in self.special_points if s.kind == kind)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict: ``parameter, branch, special_points, stop_reason`` and more."""
        return _json({
            "model": self.model,
            "parameter": self.parameter,
            "coords": list(self.coords),
            "start": self.start,
            "stop": self.stop,
            "branch": [q.to_dict(self.coords) for q in self.points],
            "special_points": [s.to_dict(self.coords) for s in self.special_points],
            "stop_reason": self.stop_reason,
            "validity": None if self.validity is None else self.validity.to_dict(),
            "eig_atol": self.eig_atol,
            "eig_rtol": self.eig_rtol,
            "fd_step": self.fd_step,
            "notes": list(self.notes),
        })

    def plot(self, fig: Figure | None = None) -> BranchPlot:
        """:func:`plot_branch` of this branch."""
        return plot_branch(self, fig=fig)

    def _repr_html_(self) -> str:
        from ._html import branch_html

        return branch_html(self)


# ====================================================================== small helpers
def _cplx(v: np.ndarray) -> list[list[float]]:
    return [[float(np.real(z)), float(np.imag(z))] for z in np.asarray(v)]


def _json(v: Any) -> Any:
    from .averaging import _jsonable

    return _jsonable(v)


def _eig_distance(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.optimize import linear_sum_assignment

    a = np.asarray(a, dtype=complex)
    b = np.asarray(b, dtype=complex)
    cost = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(cost)
    return float(np.max(cost[r, c])) if cost.size else 0.0


def _eigvals(J: np.ndarray) -> np.ndarray:
    return np.linalg.eigvals(np.atleast_2d(J)).astype(complex)


# ====================================================================== the map at other parameters
class _Family:
    """P(x; p) for one map and one parameter, at any p, without regenerating code.

    :meth:`ReturnMap.with_params` rebuilds the map through :func:`hybavg.return_map`, which regenerates
    the model's source (a fraction of a second); a parameter is only an entry of the compiled
    parameter array, so the map at another value is the same map with that entry replaced. The test
    suite checks that the result agrees with ``with_params`` bit for bit. What the factory derives from
    the parameters stays as at the start: ``max_time`` (100 nominal cycles there, unless given) and the
    reference point (only the start of the solve for the eliminated state on a guard section; on the
    reset image it is overwritten by the chart).
    """

    def __init__(self, rm: ReturnMap, pname: str) -> None:
        self.rm = rm
        self.pname = pname
        self.index = rm.param_names.index(pname)
        self._cache: dict[float, ReturnMap] = {}

    def at(self, p: float) -> ReturnMap:
        m = self._cache.get(p)
        if m is None:
            if len(self._cache) > 64:
                self._cache.clear()
            m = self.rm.at(**{self.pname: float(p)})
            self._cache[p] = m
        return m

    def evaluate(self, x: np.ndarray, p: float, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None, float]:
        if not (math.isfinite(p) and np.all(np.isfinite(x))):
            raise _MapFailure(f"non-finite point {self.pname} = {p}, x = {x}")
        res = self.at(float(p)).evaluate(np.ascontiguousarray(x, dtype=np.float64), jacobian=jacobian)
        if not res.success:
            raise _MapFailure(f"at {self.pname} = {p:.12g}, x = {list(map(float, x))}: {res.message}")
        return res.value, res.jacobian, float(res.flow_time)

    def dP_dp(self, x: np.ndarray, p: float) -> np.ndarray:
        """Central difference in p (one-sided where one side leaves the map's domain)."""
        h = FD_REL_STEP * max(1.0, abs(p))
        try:
            up = self.evaluate(x, p + h, False)[0]
        except _MapFailure:
            up = None
        try:
            dn = self.evaluate(x, p - h, False)[0]
        except _MapFailure:
            dn = None
        if up is not None and dn is not None:
            return (up - dn) / (2 * h)
        mid = self.evaluate(x, p, False)[0]
        if up is not None:
            return (up - mid) / h
        if dn is not None:
            return (mid - dn) / h
        raise _MapFailure(f"P cannot be evaluated at {self.pname} = {p:.12g} +- {h:.3g}")


# ====================================================================== the averaged prediction
class _Prediction:
    """Thm. 1's prediction at any parameter values of one model.

    Fast path: the closed forms of the analysis at the start (DR_bar(x2*), Df_bar(x2*), S0, S1, in the
    parameters only) and x1* - c from the averaging data and the guard's phase reset, lambdified once;
    DP_bar = DR_bar (I + eps (x1* - c) Df_bar) (Thm. 1) and the verdict by
    :func:`hybavg.stability.leading_order_verdict`. Checked against :func:`hybavg.analyze` at the start;
    without closed forms (or when the check fails) :func:`hybavg.analyze` runs at every point.
    ``report``: :func:`hybavg.analyze`'s result for ``system`` if already computed.
    """

    def __init__(self, system: HybridSystem, report: Any = None) -> None:
        from .averaging import analyze

        self.system = system
        self.report = analyze(system) if report is None else report
        self.available = self.report.predicted_eigenvalues is not None
        self.averageable = self.report.averageable
        self.method = "analyze at every point"
        self.start_pass = {c.id for c in self.report.conditions if c.status == "pass"}
        self._fast: Callable[[Mapping[str, float]], tuple[np.ndarray, str, dict[str, float]]] | None = None
        if self.available:
            try:
                self._fast = self._build_fast()
            except (HybavgError, TypeError, ValueError, KeyError, ArithmeticError):
                self._fast = None
            if self._fast is not None:
                got = self._fast(system.params)[0]
                want = np.asarray(self.report.predicted_eigenvalues)
                scale = max(1.0, float(np.max(np.abs(want))))
                if not (got.shape == want.shape and _eig_distance(got, want) <= 1e-10 * scale):
                    self._fast = None
                else:
                    self.method = "closed forms of the analysis (DR_bar, Df_bar, S0, S1 in the parameters)"
        self._cache: dict[tuple[float, ...], tuple[np.ndarray | None, str | None, dict[str, float]]] = {}
        avg = system.averaging
        assert avg is not None
        names = list(system.params)
        self._x2 = {q: sp.lambdify([[system.symbol(k) for k in names]], system.fixed_point_expr(q),
                                   modules="numpy") for q in avg.slow}

    def fixed_point(self, params: Mapping[str, float], coords: Sequence[str]) -> np.ndarray | None:
        """x2* of the averaging data at these parameters, in the order of ``coords``."""
        pv = [float(params[k]) for k in self.system.params]
        try:
            with np.errstate(all="ignore"):
                out = np.array([float(self._x2[c](pv)) for c in coords])
        except (KeyError, TypeError, ValueError):
            return None
        return out if np.all(np.isfinite(out)) else None

    def _build_fast(self) -> Callable[[Mapping[str, float]], tuple[np.ndarray, str, dict[str, float]]] | None:
        rep, system = self.report, self.system
        avg = system.averaging
        if avg is None or len(system.modes) > 1:
            return None
        mats = [rep.DRbar_expr, rep.averaged_field.jacobian_expr, rep.S0_expr, rep.S1_expr]
        if any(m is None for m in mats):
            return None
        names = list(system.params)
        syms = [system.symbol(k) for k in names]
        allowed = set(syms)
        guard = next((g for g in system.guards if g.name == rep.guard), None)
        if guard is None:
            return None
        ip = system.states.index(avg.phase)
        L_expr = system.fixed_point_expr(avg.phase) - system.expand(guard.reset[ip])
        exprs = [sp.Matrix(m) for m in mats] + [sp.Matrix([[L_expr]])]
        for m in exprs:
            # model symbols may be created with assumptions: compare by name
            free = {s.name for s in m.free_symbols}
            if not free <= {s.name for s in allowed}:
                return None
        byname = {s.name: s for s in syms}
        exprs = [m.xreplace({s: byname[s.name] for s in m.free_symbols}) for m in exprs]
        fns = [sp.lambdify(syms, m, modules="numpy") for m in exprs]
        eps_name = avg.eps

        def fast(params: Mapping[str, float]) -> tuple[np.ndarray, str, dict[str, float]]:
            args = [float(params[k]) for k in names]
            DR, Df, S0, S1, L = (np.atleast_2d(np.asarray(f(*args), dtype=float)) for f in fns)
            n = DR.shape[0]
            Lv = float(L[0, 0])
            DP = DR @ (np.eye(n) + float(params[eps_name]) * Lv * Df)   # Thm. 1
            if not self.averageable:
                verdict = "inconclusive"
            else:
                verdict = stability.leading_order_verdict(S0, S1, Df, Lv).verdict
            # Def. 1(vi)(a) (S0 invertible) and (vi)(c) (A1 = S1 + x1* S0 Df_bar invertible) as signed test
            # functions, for the conditions that hold at the start
            A1 = S1 + Lv * S0 @ Df
            checks = {k: v for k, v in (("vi_a", float(np.linalg.det(S0))), ("vi_c", float(np.linalg.det(A1))))
                      if k in self.start_pass}
            return np.linalg.eigvals(DP).astype(complex), verdict, checks

        return fast

    def at(self, params: Mapping[str, float]) -> tuple[np.ndarray | None, str | None, dict[str, float]]:
        """(predicted eigenvalues, leading-order verdict, Def. 1 test functions) at these parameters."""
        if not self.available:
            return None, None, {}
        key = tuple(float(params[k]) for k in self.system.params)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        out: tuple[np.ndarray | None, str | None, dict[str, float]]
        if self._fast is not None:
            with np.errstate(all="ignore"):
                out = self._fast(params)
        else:
            from .averaging import analyze

            try:
                rep = analyze(self.system.with_params(**dict(params)))
                out = (None if rep.predicted_eigenvalues is None else
                       np.asarray(rep.predicted_eigenvalues, dtype=complex), rep.verdict, {})
            except HybavgError:
                out = (None, None, {})
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[key] = out
        return out


class _PhaseRate:
    """min over x1 in [c, x1*] of the phase rate F1(x1, x2; p) (Def. 1(i) on the nominal orbit)."""

    def __init__(self, system: HybridSystem, guard_name: str) -> None:
        avg = system.averaging
        assert avg is not None
        self.system = system
        ip = system.states.index(avg.phase)
        self.islow = [system.states.index(s) for s in avg.slow]
        self.ip = ip
        guard = system.guard(guard_name)
        names = list(system.params)
        syms = [system.symbol(k) for k in names]
        X = list(system.state_symbols)
        self.names = names
        self.rate = sp.lambdify([X, syms], system.flow_matrix(system.guard_mode(guard_name).name)[ip],
                                modules="numpy")
        self.x1s = sp.lambdify([syms], system.fixed_point_expr(avg.phase), modules="numpy")
        self.c = sp.lambdify([syms], system.expand(guard.reset[ip]), modules="numpy")
        if set(system.expand(guard.reset[ip]).free_symbols) & set(X):
            raise AnalysisError("the phase reset depends on the state")

    def __call__(self, x2: np.ndarray, params: Mapping[str, float]) -> float:
        from scipy.optimize import minimize_scalar

        pv = [float(params[k]) for k in self.names]
        a, b = float(self.c(pv)), float(self.x1s(pv))
        n = len(self.system.states)
        grid = np.linspace(a, b, 257)
        X = np.zeros((n, grid.size))
        X[self.ip] = grid
        for j, v in zip(self.islow, x2, strict=True):
            X[j] = v
        with np.errstate(all="ignore"):
            vals = np.broadcast_to(np.asarray(self.rate(X, pv), dtype=float), grid.shape)
        if not np.all(np.isfinite(vals)):
            return math.nan
        k = int(np.argmin(vals))
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        best = float(vals[k])
        if hi > lo:
            def f(s: float) -> float:
                x = np.zeros(n)
                x[self.ip] = s
                x[self.islow] = x2
                return float(self.rate(x, pv))

            r = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12 * max(1, abs(b))})
            if r.success and math.isfinite(float(r.fun)):
                best = min(best, float(r.fun))
        return best


def _label(cid: str) -> str:
    """'v_b' -> '(v)(b)'."""
    return "(" + cid.replace("_", ")(") + ")"


class _Def1Monitor:
    """Def. 1 re-checked at any value of the continuation parameter: the condition table of
    :func:`hybavg.analyze` there (every condition it evaluates, with its own tests and tolerances).

    The conditions are statements about the averaging data (x*, f_bar, R, S0, S1) at the parameter values,
    not about the true fixed point, so a change is located by bisection in the parameter alone (no map
    evaluation), to |b - a| <= xtol max(1, |a|, |b|).
    """

    def __init__(self, system: HybridSystem, report: Any, param: str, stride: int, xtol: float) -> None:
        self.system = system
        self.guard = report.guard if len(system.modes) == 1 else None
        self.param = param
        self.stride = stride
        self.xtol = xtol
        self.ids = tuple(c.id for c in report.conditions)
        self.start = {c.id: c.status for c in report.conditions}
        self._cache: dict[float, tuple[Any, ...]] = {float(system.params[param]): tuple(report.conditions)}
        self.calls = 0

    def conditions(self, p: float) -> tuple[Any, ...]:
        """The analysis' Condition objects at ``param = p`` (all 'unknown' where the analysis fails)."""
        from .averaging import Condition, ConditionStatus, analyze

        p = float(p)
        hit = self._cache.get(p)
        if hit is None:
            self.calls += 1
            try:
                rep = analyze(self.system.with_params(**{self.param: p}), guard=self.guard)
                by_id = {c.id: c for c in rep.conditions}
                hit = tuple(by_id.get(cid) or Condition(cid, ConditionStatus.UNKNOWN, "not evaluated")
                            for cid in self.ids)
            except (HybavgError, ArithmeticError, ValueError, TypeError) as exc:
                why = f"the analysis failed at {self.param} = {p:.12g}: {exc}"
                hit = tuple(Condition(cid, ConditionStatus.UNKNOWN, why) for cid in self.ids)
            if len(self._cache) > 4096:
                self._cache.clear()
            self._cache[p] = hit
        return hit

    def status(self, p: float) -> tuple[str, ...]:
        return tuple(c.status for c in self.conditions(p))

    def changes(self, a: float, b: float) -> list[tuple[float, float]]:
        """Brackets (lo, hi) of the status changes met going from ``a`` to ``b``, in that order: the status
        at lo is that before the change, at hi the one after."""
        out: list[tuple[float, float]] = []
        target = self.status(b)
        lo = a
        for _ in range(len(self.ids) + 1):
            s_lo = self.status(lo)
            if s_lo == target:
                break
            hi = b
            while abs(hi - lo) > self.xtol * max(1.0, abs(lo), abs(hi)):
                mid = 0.5 * (lo + hi)
                if mid in (lo, hi):
                    break
                if self.status(mid) == s_lo:
                    lo = mid
                else:
                    hi = mid
            out.append((lo, hi))
            lo = hi
        return out

    def evidence(self, a: float, b: float) -> list[dict[str, Any]]:
        """One record per condition whose status differs between a and b."""
        out = []
        for ca, cb in zip(self.conditions(a), self.conditions(b), strict=True):
            if ca.status == cb.status:
                continue
            out.append({"id": ca.id, "label": _label(ca.id), "from": ca.status, "to": cb.status,
                        "held_at_start": self.start.get(ca.id) == "pass", "bracket": [float(a), float(b)],
                        "before": _json({"status": ca.status, "detail": ca.detail, "values": dict(ca.values),
                                         "tolerance": ca.tolerance}),
                        "after": _json({"status": cb.status, "detail": cb.detail, "values": dict(cb.values),
                                        "tolerance": cb.tolerance})})
        return out


def _condition_message(ev: Mapping[str, Any], param: str) -> str:
    a, b = ev["bracket"]
    what = (f"Def. 1{ev['label']} {ev['from']} -> {ev['to']} between {param} = {a:.12g} and {b:.12g}: before: "
            f"{ev['before']['detail']}; after: {ev['after']['detail']}")
    if ev["to"] == "fail":
        what += "; Thm. 1 does not apply beyond"
    return what


# ====================================================================== the continuation engine
@dataclass(eq=False)
class _State:
    y: np.ndarray            # (x, p)
    P: np.ndarray            # P(x; p)
    J: np.ndarray            # DP
    Gp: np.ndarray           # dP/dp
    flow_time: float


class _Engine:
    def __init__(self, family: _Family, tol: float) -> None:
        self.f = family
        self.n = family.rm.dimension
        self.tol = tol
        #: relative residuals of the points accepted at the map's noise floor (above tol, within 10 tol)
        self.noise_floor: list[float] = []

    def state(self, y: np.ndarray) -> _State:
        x, p = y[:-1], float(y[-1])
        Pv, J, ft = self.f.evaluate(x, p, True)
        assert J is not None
        return _State(y=y.copy(), P=Pv, J=J, Gp=self.f.dP_dp(x, p), flow_time=ft)

    def converged(self, st: _State) -> bool:
        x = st.y[:-1]
        return float(np.max(np.abs(st.P - x))) <= self.tol * max(1.0, float(np.max(np.abs(x))))

    def tangent(self, st: _State, prev: np.ndarray) -> np.ndarray:
        n = self.n
        A = np.zeros((n + 1, n + 1))
        A[:n, :n] = st.J - np.eye(n)
        A[:n, n] = st.Gp
        A[n] = prev
        rhs = np.zeros(n + 1)
        rhs[n] = 1.0
        try:
            z = np.linalg.solve(A, rhs)
        except np.linalg.LinAlgError:
            z = np.linalg.svd(A[:n])[2][-1]
        z = z / np.linalg.norm(z)
        return z if float(z @ prev) >= 0 else -z

    def correct(self, y0: np.ndarray, anchor: np.ndarray | None, t: np.ndarray | None, sigma: float,
                fixed_p: float | None = None) -> tuple[_State, int]:
        """Newton on G = 0 and t . (y - anchor) = sigma (or p = fixed_p)."""
        n = self.n
        y = y0.copy()
        if fixed_p is not None:
            y[-1] = fixed_p
        last = math.inf
        settled = False
        floor: list[tuple[float, _State]] = []
        for it in range(1, MAX_CORRECTOR_ITER + 1):
            st = self.state(y)
            G = st.P - y[:-1]
            A = np.zeros((n + 1, n + 1))
            A[:n, :n] = st.J - np.eye(n)
            A[:n, n] = st.Gp
            r = np.zeros(n + 1)
            r[:n] = G
            if fixed_p is not None:
                A[n, n] = 1.0
                r[n] = y[-1] - fixed_p
            else:
                assert t is not None and anchor is not None
                A[n] = t
                r[n] = float(t @ (y - anchor)) - sigma
            try:
                dy = np.linalg.solve(A, -r)
            except np.linalg.LinAlgError:
                raise _CorrectorFailure("singular corrector matrix") from None
            if not np.all(np.isfinite(dy)):
                raise _CorrectorFailure("non-finite Newton step")
            sx = 10 * self.tol * max(1.0, float(np.max(np.abs(y[:-1]))))
            sp_ = 10 * self.tol * max(1.0, abs(float(y[-1])))
            small_step = float(np.max(np.abs(dy[:-1]))) <= sx and abs(float(dy[-1])) <= sp_
            if self.converged(st) and abs(float(r[n])) <= sp_:
                # residual at tolerance: accept when Newton's estimate of the remaining error is as small,
                # or after one more full Newton step (like ReturnMap.fixed_point): near a multiplier 1
                # the estimate is the integration noise amplified by 1/|1 - lambda| and may stay above it
                if small_step or settled:
                    return st, it
                settled = True
                floor = []
            else:
                settled = False
                # the map's noise floor: a full Newton step of size h changes the residual by
                # (DP - I) h + O(h^2), so after a step within 10 tol the new residual is the map's own
                # error at that scale; when it stays above tol (but within 10 tol) Newton cannot reduce it
                # further. Two such iterations in a row: accept the one with the smaller residual.
                res = float(np.max(np.abs(G)))
                if small_step and res <= sx and abs(float(r[n])) <= sp_:
                    floor.append((res, st))
                    if len(floor) >= 2:
                        res, best = min(floor[-2:], key=lambda e: e[0])
                        self.noise_floor.append(res / max(1.0, float(np.max(np.abs(best.y[:-1])))))
                        return best, it
                else:
                    floor = []
            size = float(np.linalg.norm(dy))
            if it > 3 and size > 2 * last:
                raise _CorrectorFailure("Newton's corrections grow")
            last = size
            y = y + dy
        raise _CorrectorFailure(f"no convergence in {MAX_CORRECTOR_ITER} Newton iterations")


def _test_functions(eig: np.ndarray, pred: np.ndarray | None, rate: float | None, atol: float,
                    rtol: float) -> dict[str, float]:
    """The test functions of the module notes (real numbers; NaN where not defined)."""
    lam = np.asarray(eig, dtype=complex)
    out = {
        "fold": float(np.real(np.prod(lam - 1.0))),
        "period_doubling": float(np.real(np.prod(lam + 1.0))),
        "multiplier_zero": float(np.real(np.prod(lam))),
    }
    if lam.size >= 2:
        prods = [lam[i] * lam[j] - 1.0 for i in range(lam.size) for j in range(i + 1, lam.size)]
        out["neimark_sacker"] = float(np.real(np.prod(prods)))
    rho = float(np.max(np.abs(lam))) if lam.size else 0.0
    if pred is not None:
        err = _eig_distance(lam, pred)
        out["validity_limit"] = err - (atol + rtol * rho)
        out["verdict_mismatch"] = (float(np.max(np.abs(pred))) - 1.0) * (rho - 1.0)
    if rate is not None:
        out["phase_rate_zero"] = rate
    return out


_FIRST_ONLY = ("validity_limit", "verdict_mismatch", "phase_rate_zero")
#: Test functions of Def. 1 conditions (closed-form prediction only); a sign change ends the branch.
_DEF1_KINDS = {
    "def1_vi_a": "Def. 1(vi)(a) fails at {at}: S0 = DR_bar|eps=0 is singular; Thm. 1 does not apply beyond "
                 "(the branch stops, stop_on_def1=True)",
    "def1_vi_c": "Def. 1(vi)(c) fails at {at}: S1 + x1* S0 Df_bar is singular (the rank condition of Sec. V); "
                 "Thm. 1 does not apply beyond (the branch stops, stop_on_def1=True)",
}


def _crossed(kind: str, a: float, b: float) -> bool:
    if not (math.isfinite(a) and math.isfinite(b)):
        return False
    if kind == "validity_limit":
        return a <= 0 < b
    if kind == "verdict_mismatch":
        return a >= 0 > b
    if kind == "phase_rate_zero":
        return a > 0 >= b
    return (a < 0 < b) or (a > 0 > b) or (b == 0 and a != 0)


# ---------------------------------------------------------------------- continuation, step by step
def _resolve_param(system: HybridSystem, param: str | None) -> str:
    """The continuation parameter: ``param``, by default the model's eps."""
    avg = system.averaging
    if param is None:
        if avg is None:
            raise ParameterError(f"model {system.name!r} has no averaging data, so no eps: name the parameter")
        param = avg.eps
    if param not in system.params:
        raise ParameterError(f"unknown parameter {param!r} (parameters: {', '.join(system.params)})")
    return param


def _resolve_interval(system: HybridSystem, param: str, start: float | None, stop: float | None,
                      notes: list[str]) -> tuple[float, float]:
    """The interval (start, stop) with its defaults; a start at eps = 0 is moved to 1e-3 |stop| (said in
    ``notes``)."""
    avg = system.averaging
    own = float(system.params[param])
    if stop is None:
        stop = own
    if start is None:
        start = 1e-3 * stop if (avg is not None and param == avg.eps) else own
    start, stop = float(start), float(stop)
    if not (math.isfinite(start) and math.isfinite(stop)) or start == stop:
        raise ParameterError(f"the interval {param} = {start}:{stop} must have two different finite ends")
    if avg is not None and param == avg.eps and start == 0.0:
        start = 1e-3 * abs(stop) * (1 if stop > 0 else -1)
        notes.append(f"start moved from eps = 0 to {start:g} (at eps = 0 the averaging form's map has no "
                     "isolated fixed point to start from)")
    return start, stop


def _check_options(tol: float, eig_atol: float, eig_rtol: float, max_points: int, def1_stride: int,
                   def1_xtol: float) -> None:
    """ParameterError for a tolerance, ``max_points`` or Def. 1 re-check setting out of range."""
    for name, v in (("tol", tol), ("eig_atol", eig_atol)):
        if not (v > 0 and math.isfinite(v)):
            raise ParameterError(f"{name} must be positive and finite, got {v!r}")
    if not (eig_rtol >= 0 and math.isfinite(eig_rtol)):
        raise ParameterError(f"eig_rtol must be >= 0 and finite, got {eig_rtol!r}")
    if int(max_points) < 2:
        raise ParameterError(f"max_points must be at least 2, got {max_points!r}")
    if isinstance(def1_stride, bool) or not isinstance(def1_stride, int | np.integer) or def1_stride < 1:
        raise ParameterError(f"def1_stride must be an integer >= 1, got {def1_stride!r}")
    if not (def1_xtol > 0 and math.isfinite(def1_xtol)):
        raise ParameterError(f"def1_xtol must be positive and finite, got {def1_xtol!r}")


def _resolve_steps(span: float, step: float | None, max_step: float | None,
                   min_step: float | None) -> tuple[float, float, float]:
    """(first, largest, smallest) arclength step: defaults span/100, max(span/50, first), 1e-9 span."""
    ds = float(step) if step is not None else span / 100
    ds_max = float(max_step) if max_step is not None else max(span / 50, ds)
    ds_min = float(min_step) if min_step is not None else 1e-9 * span
    if not (0 < ds_min <= ds <= ds_max) or not all(map(math.isfinite, (ds, ds_max, ds_min))):
        raise ParameterError(f"steps must satisfy 0 < min_step <= step <= max_step, got {ds_min}, {ds}, {ds_max}")
    return ds, ds_max, ds_min


def _prediction_for(system: HybridSystem, rm: ReturnMap, notes: list[str]) -> tuple[_Prediction | None, Any]:
    """Thm. 1's prediction along the branch (None without one, the reason in ``notes``) and the analysis at
    the start (Def. 1's table; also where the prediction is not available; None off the reset image)."""
    avg = system.averaging
    pred: _Prediction | None = None
    report0 = None
    if avg is not None and rm.on != "reset":
        notes.append("no averaged prediction: Thm. 1 is about the reset-image section x1 = 0, not a guard section")
    if avg is not None and rm.on == "reset":
        try:
            pred = _Prediction(system)
        except HybavgError as exc:
            notes.append(f"no averaged prediction: {exc}")
        if pred is not None:
            report0 = pred.report
            if not pred.available:
                notes.append(f"no averaged prediction: {pred.report.reason}")
                pred = None
            else:
                notes.append(f"prediction: {pred.method}")
                if not pred.averageable:
                    notes.append("Def. 1 fails at the start (see hybavg analyze): Thm. 1's prediction is "
                                 "shown but carries no guarantee")
    return pred, report0


def _phase_rate_for(system: HybridSystem, rm: ReturnMap) -> _PhaseRate | None:
    """The nominal-orbit phase rate of Def. 1(i) (one-mode models with averaging data on the reset image)."""
    if system.averaging is None or rm.on != "reset" or len(system.modes) != 1:
        return None
    try:
        return _PhaseRate(system, rm.section)
    except (HybavgError, TypeError, ValueError, KeyError):
        return None


@dataclass(frozen=True)
class _Setup:
    """The checked arguments of one run: the system at ``param = start``, the interval, the arclength
    steps (first, largest, smallest) and the settings the steps read."""

    system: HybridSystem
    param: str
    start: float
    stop: float
    ds: float
    ds_max: float
    ds_min: float
    max_points: int
    eig_atol: float
    eig_rtol: float
    stop_on_def1: bool

    @property
    def span(self) -> float:
        return abs(self.stop - self.start)

    @property
    def lo(self) -> float:
        return min(self.start, self.stop)

    @property
    def hi(self) -> float:
        return max(self.start, self.stop)


@dataclass(eq=False)
class _Cut:
    """Where a Def. 1 re-check stops the branch: the segment, the located point (its corrector state and
    tangent; None where the point is not a new solve) and the stop reason."""

    segment: int
    state: _State | None
    point: BranchPoint
    tangent: np.ndarray | None
    message: str


@dataclass(eq=False)
class _Def1Hit:
    """The located sign change of a Def. 1 test function (``_DEF1_KINDS``) where the branch stops."""

    point: BranchPoint
    message: str


@dataclass(eq=False)
class _Trace:
    """The branch as it grows: the accepted points with their corrector states and tangents, the current
    arclength step, the special points found so far and the Def. 1 bookkeeping (the last point the
    re-check has seen, a located stop)."""

    points: list[BranchPoint]
    states: list[_State]
    tangents: list[np.ndarray]
    ds: float
    stop_reason: str
    specials: list[SpecialPoint] = field(default_factory=list)
    first_done: set[str] = field(default_factory=set)
    def1_hit: _Def1Hit | None = None
    checked: int = 0
    cut: _Cut | None = None


class _Tracer:
    """One run of :func:`continuation`: the first point, the predictor-corrector loop with its adaptive
    step, the special points of each segment, the Def. 1 re-check, the :class:`Branch`."""

    def __init__(self, setup: _Setup, rm: ReturnMap, eng: _Engine, pred: _Prediction | None,
                 rate: _PhaseRate | None, monitor: _Def1Monitor | None, notes: list[str]) -> None:
        self.setup = setup
        self.system = setup.system
        self.param = setup.param
        self.rm = rm
        self.eng = eng
        self.pred = pred
        self.rate = rate
        self.monitor = monitor
        self.notes = notes
        self.bar: Any = None
        self.tr: _Trace

    # ---- points and their test functions
    def make_point(self, st: _State, s: float, t: np.ndarray) -> BranchPoint:
        """The branch point of the corrector state ``st`` at arclength s with tangent t."""
        pred, rate = self.pred, self.rate
        p = float(st.y[-1])
        values = {**dict(self.system.params), self.param: p}
        eig = _eigvals(st.J)
        pe, verdict, checks = pred.at(values) if pred is not None else (None, None, {})
        pfp = pred.fixed_point(values, self.rm.coords) if pred is not None else None
        mr = None
        if rate is not None:
            v = rate(st.y[:-1], values)
            mr = v if math.isfinite(v) else None
        return BranchPoint(value=p, params=MappingProxyType(values), fixed_point=st.y[:-1].copy(), eigenvalues=eig,
                           flow_time=st.flow_time, arclength=s, tangent=t.copy(), predicted_eigenvalues=pe,
                           verdict=verdict, min_phase_rate=mr, predicted_fixed_point=pfp,
                           def1_checks=MappingProxyType(dict(checks)))

    def tests(self, q: BranchPoint) -> dict[str, float]:
        """The test functions of the module notes at q, with the Def. 1 ones (``def1_vi_a``, ``def1_vi_c``)."""
        out = _test_functions(q.eigenvalues, q.predicted_eigenvalues, q.min_phase_rate, self.setup.eig_atol,
                              self.setup.eig_rtol)
        out.update({f"def1_{k}": v for k, v in q.def1_checks.items()})
        return out

    def _append(self, st: _State, s: float, t: np.ndarray) -> None:
        self.tr.points.append(self.make_point(st, s, t))
        self.tr.states.append(st)
        self.tr.tangents.append(t)

    # ---- the first point
    def start(self, guess: Any) -> None:
        """The first point: Newton at p = start, its tangent heading towards stop; the trace begins."""
        rm, eng, param, start, stop = self.rm, self.eng, self.param, self.setup.start, self.setup.stop
        x0 = rm.default_guess() if guess is None else rm._point(guess, "guess")
        y0 = np.append(np.asarray(x0, dtype=float), start)
        try:
            st0, _ = eng.correct(y0, None, None, 0.0, fixed_p=start)
        except (_MapFailure, _CorrectorFailure) as exc:
            raise ReturnMapError(f"no fixed point of the return map of {self.system.name!r} at {param} = {start:g} "
                                 f"from {rm._named(np.asarray(x0, dtype=float))}: {exc}") from None
        direction = np.zeros(len(y0))
        direction[-1] = 1.0 if stop > start else -1.0
        t0 = eng.tangent(st0, direction)
        if abs(t0[-1]) < 1e-12:
            self.notes.append("the start point is at a fold (dp/ds = 0)")
        self.tr = _Trace(points=[self.make_point(st0, 0.0, t0)], states=[st0], tangents=[t0], ds=self.setup.ds,
                         stop_reason=f"max_points = {self.setup.max_points} reached")
        self._start_specials()

    def _start_specials(self) -> None:
        """A prediction already outside the tolerance (or of the other stability) at the start: the limit is
        the start itself, not "never"."""
        tr = self.tr
        t_start = self.tests(tr.points[0])
        for kind, beyond, what in (
                ("validity_limit", t_start.get("validity_limit", -1.0) > 0,
                 "the predicted eigenvalues differ from the true ones by more than the tolerance already at the "
                 "start"),
                ("verdict_mismatch", t_start.get("verdict_mismatch", 1.0) < 0,
                 "the predicted and the true stability disagree already at the start")):
            if beyond:
                tr.first_done.add(kind)
                tr.specials.append(SpecialPoint(kind=kind, point=tr.points[0], segment=0,
                                                message=f"{what} ({self.param} = {self.setup.start:.12g})"))

    # ---- points inside a segment
    def point_at(self, i: int, p: float) -> tuple[_State | None, BranchPoint, np.ndarray | None, str]:
        """The branch point at parameter value p in segment i (a corrector solve at fixed p)."""
        tr = self.tr
        ya, yb = tr.states[i].y, tr.states[i + 1].y
        frac = (p - ya[-1]) / (yb[-1] - ya[-1]) if yb[-1] != ya[-1] else 0.5
        try:
            st, _ = self.eng.correct(ya + frac * (yb - ya), None, None, 0.0, fixed_p=p)
            t = self.eng.tangent(st, tr.tangents[i])
            return st, self.make_point(st, tr.points[i].arclength + float(np.linalg.norm(st.y - ya)), t), t, ""
        except (_MapFailure, _CorrectorFailure) as exc:
            k = i if abs(p - ya[-1]) <= abs(p - yb[-1]) else i + 1
            return None, tr.points[k], None, (f" (shown at the nearest branch point: no fixed point solved at "
                                              f"{self.param} = {p:.12g}: {exc})")

    def on_segment(self, i: int, sigma: float) -> tuple[_State, BranchPoint]:
        """The branch point at arclength sigma of segment i: G = 0, t_i . (y - y_i) = sigma."""
        y_i, t_i = self.tr.states[i].y, self.tr.tangents[i]
        st, _ = self.eng.correct(y_i + sigma * t_i, y_i, t_i, sigma)
        return st, self.make_point(st, self.tr.points[i].arclength + sigma, self.eng.tangent(st, t_i))

    # ---- the Def. 1 re-check
    def recheck(self, k: int) -> None:
        """Def. 1 re-checked from the last checked point to point k; each change located and reported."""
        monitor, tr = self.monitor, self.tr
        assert monitor is not None
        while tr.checked < k and tr.cut is None:
            j = tr.checked
            s_j = monitor.status(tr.points[j].value)
            if monitor.status(tr.points[k].value) == s_j:
                tr.checked = k
                return
            a = self._changed_segment(j, k, s_j)
            self._report_changes(a)
            if tr.cut is not None:
                return
            tr.checked = a + 1

    def _changed_segment(self, j: int, k: int, s_j: tuple[str, ...]) -> int:
        """The first segment between points j and k with a status change, by bisection on the index."""
        assert self.monitor is not None
        points = self.tr.points
        a, b = j, k
        while b - a > 1:
            m = (a + b) // 2
            a, b = (m, b) if self.monitor.status(points[m].value) == s_j else (a, m)
        return a

    def _report_changes(self, a: int) -> None:
        """The status changes in segment a, located and reported; with ``stop_on_def1`` the first failure of a
        condition that held at the start sets the cut."""
        monitor, tr, param = self.monitor, self.tr, self.param
        assert monitor is not None
        last_seg = tr.def1_hit is not None and a == len(tr.points) - 2
        for pa, pb in monitor.changes(tr.points[a].value, tr.points[a + 1].value):
            st, q, t, how = self.point_at(a, pb)
            for ev in monitor.evidence(pa, pb):
                if last_seg and f"def1_{ev['id']}" in _DEF1_KINDS and ev["to"] == "fail":
                    st, q, how = None, tr.points[-1], ""   # the sign change of the test function, located
                msg = _condition_message(ev, param) + how
                tr.specials.append(SpecialPoint(kind="condition_change", point=q, message=msg, segment=a,
                                                condition=MappingProxyType(ev)))
                if (self.setup.stop_on_def1 and tr.cut is None and ev["to"] == "fail" and ev["held_at_start"]
                        and not (last_seg and st is None and q is tr.points[-1])):
                    tr.cut = _Cut(a, st, q, t, f"Def. 1{ev['label']} fails at {param} = {q.value:.12g}: "
                                               f"{ev['after']['detail']}; Thm. 1 does not apply beyond (the "
                                               f"branch stops, stop_on_def1=True)")
            if tr.cut is not None:
                return

    def apply_cut(self) -> str:
        """Drop the branch beyond the point where a re-check found a condition failing; its stop reason."""
        tr, cut = self.tr, self.tr.cut
        assert cut is not None
        seg, q_c = cut.segment, cut.point
        keep = seg + 1 if cut.state is not None or q_c is tr.points[seg] else seg + 2
        del tr.points[keep:], tr.states[keep:], tr.tangents[keep:]
        if cut.state is not None:
            assert cut.tangent is not None
            tr.points.append(q_c)
            tr.states.append(cut.state)
            tr.tangents.append(cut.tangent)
        tr.specials[:] = [s for s in tr.specials if s.segment < seg or (s.segment == seg
                                                                        and s.point.arclength <= q_c.arclength)]
        return str(cut.message)

    # ---- special points of a segment
    def locate(self, i: int) -> None:
        """Special points between points i and i+1."""
        tr = self.tr
        a, b = self.tests(tr.points[i]), self.tests(tr.points[i + 1])
        sig1 = float(tr.tangents[i] @ (tr.states[i + 1].y - tr.states[i].y))
        for kind in (*_DEF1_KINDS, *KINDS[:-1]):
            if kind not in a or kind not in b or (kind in _FIRST_ONLY and kind in tr.first_done):
                continue
            if not _crossed(kind, a[kind], b[kind]):
                continue
            q = self._root(i, kind, a[kind], b[kind], sig1)
            if q is None:
                continue
            if kind in _DEF1_KINDS:
                self._def1_root(i, kind, q)
            else:
                self._special(i, kind, q)

    def _root(self, i: int, kind: str, fa: float, fb: float, sig1: float) -> BranchPoint | None:
        """The zero of the test function ``kind`` in segment i (values fa, fb at its ends): Brent's method in
        the arclength sigma in [0, sig1], each evaluation a corrector solve on the branch. None (said in
        the notes) when it cannot be located."""
        from scipy.optimize import brentq

        cache: dict[float, BranchPoint] = {}

        def phi(sig: float) -> float:
            if sig <= 0:
                return fa
            if sig >= sig1:
                return fb
            q = self.on_segment(i, sig)[1]
            cache[sig] = q
            return self.tests(q)[kind]

        try:
            if fb == 0:
                return self.tr.points[i + 1]
            root = brentq(phi, 0.0, sig1, xtol=1e-15 * max(1.0, abs(sig1)), rtol=4 * np.finfo(float).eps,
                          maxiter=200)
            return cache.get(root) or self.on_segment(i, root)[1]
        except (_MapFailure, _CorrectorFailure, ValueError, RuntimeError) as exc:
            points = self.tr.points
            self.notes.append(f"{kind} between {self.param} = {points[i].value:.8g} and {points[i + 1].value:.8g} "
                              f"not located: {exc}")
            return None

    def _def1_root(self, i: int, kind: str, q: BranchPoint) -> None:
        """A located root q of a Def. 1 test function (det S0 or det A1) in segment i: the branch stops at
        the first one (``stop_on_def1``), or it is reported as a condition change."""
        tr = self.tr
        if self.setup.stop_on_def1:
            if tr.def1_hit is None or q.arclength < tr.def1_hit.point.arclength:
                tr.def1_hit = _Def1Hit(q, _DEF1_KINDS[kind].format(at=f"{self.param} = {q.value:.12g}"))
        elif self.monitor is not None:
            # a root of det S0 or det A1 without a stop: the condition fails at this point (the
            # determinant changes sign through it), which a re-check at a stride would not see
            for ev in self.monitor.evidence(tr.points[i].value, q.value):
                if ev["id"] == kind[len("def1_"):]:
                    tr.specials.append(SpecialPoint(
                        kind="condition_change", point=q, segment=i, condition=MappingProxyType(ev),
                        message=_condition_message(ev, self.param) + " (the determinant changes sign here: "
                                "the condition fails at this point)"))

    def _special(self, i: int, kind: str, q: BranchPoint) -> None:
        """A located special point q of segment i, kept when it is genuine and before a Def. 1 stop."""
        tr = self.tr
        if tr.def1_hit is not None and q.arclength > tr.def1_hit.point.arclength:
            return            # beyond the point where the branch stops
        msg = _message(kind, q, tr.points[i], tr.points[i + 1], self.param)
        if msg is None:
            return
        if kind in _FIRST_ONLY:
            tr.first_done.add(kind)
        tr.specials.append(SpecialPoint(kind=kind, point=q, message=msg, segment=i))

    # ---- the loop
    def _advance(self, i: int) -> tuple[_State, int, np.ndarray]:
        """One step from point i: predictor y_i + ds t_i, corrector on G = 0, t_i . (y - y_i) = ds (module
        notes); ds is halved and the step retried when the corrector or the map fails or the tangent turns
        by more than MAX_TURN. Returns the state, the corrector's evaluations and the new tangent."""
        tr, eng = self.tr, self.eng
        y_i, t_i = tr.states[i].y, tr.tangents[i]
        while True:
            try:
                st, iters = eng.correct(y_i + tr.ds * t_i, y_i, t_i, tr.ds)
                t_new = eng.tangent(st, t_i)
                if float(t_new @ t_i) < math.cos(MAX_TURN):
                    raise _CorrectorFailure("the tangent turned too far")
                return st, iters, t_new
            except (_MapFailure, _CorrectorFailure) as exc:
                tr.ds *= 0.5
                if tr.ds < self.setup.ds_min:
                    raise _Stop(f"step below min_step = {self.setup.ds_min:.3g}: {exc}") from None

    def _finish_at_end(self, i: int, st: _State) -> None:
        """The interval ends inside the step from point i to ``st``: the last point exactly at the end."""
        tr, lo, hi = self.tr, self.setup.lo, self.setup.hi
        y_i, t_i = tr.states[i].y, tr.tangents[i]
        p_new = float(st.y[-1])
        end = hi if p_new > hi else lo
        frac = (end - y_i[-1]) / (p_new - y_i[-1])
        guess_y = y_i + frac * (st.y - y_i)
        st, _ = self.eng.correct(guess_y, None, None, 0.0, fixed_p=end)
        t_new = self.eng.tangent(st, t_i)
        self._append(st, tr.points[i].arclength + float(np.linalg.norm(st.y - y_i)), t_new)
        self.locate(i)
        which = "stop" if end == self.setup.stop else "start"
        tr.stop_reason = f"reached {which} = {end:g} ({self.param} = {end:g})"

    def _adapt_step(self, iters: int) -> None:
        """Grow the step after a corrector of at most 3 evaluations, shrink it after one of 6 or more."""
        tr = self.tr
        if iters <= 3:
            tr.ds = min(tr.ds * 1.6, self.setup.ds_max)
        elif iters >= 6:
            tr.ds = max(tr.ds * 0.6, self.setup.ds_min)

    def _grow(self) -> None:
        """Steps until the interval ends, ``max_points``, a Def. 1 stop or (raised) a failure."""
        tr, monitor = self.tr, self.monitor
        while len(tr.points) < self.setup.max_points:
            i = len(tr.points) - 1
            st, iters, t_new = self._advance(i)
            if not (self.setup.lo <= float(st.y[-1]) <= self.setup.hi):
                self._finish_at_end(i, st)
                break
            self._append(st, tr.points[i].arclength + tr.ds, t_new)
            if self.bar is not None:
                self.bar.update(1)
            self.locate(i)
            if tr.def1_hit is not None:
                break
            if monitor is not None and (len(tr.points) - 1) % monitor.stride == 0:
                self.recheck(len(tr.points) - 1)
                if tr.cut is not None:
                    break
            self._adapt_step(iters)
        if tr.def1_hit is not None:
            # the branch ends where the condition fails: the located point replaces the last one
            tr.points[-1] = tr.def1_hit.point
            tr.stop_reason = tr.def1_hit.message

    def _ended_by_failure(self, exc: Exception) -> None:
        """The stop reason of a branch that ended because no step could be taken, and a zero of the phase
        rate just past its last point (:func:`_phase_rate_at_end`)."""
        tr, param, s = self.tr, self.param, self.setup
        tr.stop_reason = f"the branch ends near {param} = {tr.points[-1].value:.10g}: {exc}"
        if self.rate is not None and "phase_rate_zero" not in tr.first_done:
            sp_end = _phase_rate_at_end(tr.points[-1], self.rate, param, s.span, s.lo, s.hi)
            if sp_end is not None:
                tr.first_done.add("phase_rate_zero")
                tr.specials.append(SpecialPoint(kind="phase_rate_zero", point=sp_end, segment=len(tr.points) - 1,
                                                message=f"the phase rate reaches zero on the nominal orbit at "
                                                        f"{param} = {sp_end.value:.12g}, where the branch ends (the "
                                                        f"cycle time grows without bound; Def. 1(i) fails beyond; "
                                                        f"fixed point frozen at the last point of the branch)"))

    def run(self, progress: bool) -> None:
        """The loop (with a progress counter on a terminal), then the last Def. 1 re-check and its cut."""
        if progress and sys.stderr.isatty():
            from tqdm import tqdm

            # a counter: the length of a branch is unknown
            self.bar = tqdm(desc=f"continuation in {self.param}", unit="pt", file=sys.stderr, leave=False)
            self.bar.update(1)
        try:
            self._grow()
        except (_Stop, _MapFailure, _CorrectorFailure) as exc:
            self._ended_by_failure(exc)
        finally:
            if self.bar is not None:
                self.bar.close()
        if self.monitor is not None:
            self.recheck(len(self.tr.points) - 1)
            if self.tr.cut is not None:
                self.tr.stop_reason = self.apply_cut()

    # ---- the result
    def _validity(self) -> ValidityRange:
        """The validity range: the first validity limit, verdict mismatch and phase-rate zero."""
        s, tr = self.setup, self.tr

        def first(kind: str) -> float | None:
            got = [sp_.value for sp_ in tr.specials if sp_.kind == kind]
            return got[0] if got else None

        far = max((q.value for q in tr.points), key=lambda v: abs(v - s.start))
        return ValidityRange(parameter=self.param, start=s.start, reached=far, eig_atol=float(s.eig_atol),
                             eig_rtol=float(s.eig_rtol), validity_limit=first("validity_limit"),
                             verdict_mismatch=first("verdict_mismatch"), phase_rate_zero=first("phase_rate_zero"))

    def branch(self) -> Branch:
        """The :class:`Branch`: special points in order along it, the end point last."""
        s, tr = self.setup, self.tr
        tr.specials.sort(key=lambda sp_: (sp_.segment, sp_.point.arclength))
        tr.specials.append(SpecialPoint(kind="end", point=tr.points[-1], message=tr.stop_reason,
                                        segment=len(tr.points) - 2))
        validity = self._validity() if self.pred is not None else None
        if self.eng.noise_floor:
            self.notes.append(f"{len(self.eng.noise_floor)} corrector solution(s) accepted at the map's noise floor "
                              f"(residual up to {max(self.eng.noise_floor):.3g} max(1, |x|), above tol: the "
                              f"integration error exceeds it; Newton's steps there were within 10 tol)")
        return Branch(model=self.system.name, parameter=self.param, coords=tuple(self.rm.coords), start=s.start,
                      stop=s.stop, points=tuple(tr.points), special_points=tuple(tr.specials),
                      stop_reason=tr.stop_reason, validity=validity, eig_atol=float(s.eig_atol),
                      eig_rtol=float(s.eig_rtol), fd_step=FD_REL_STEP, notes=tuple(self.notes))


def continuation(model: Any, param: str | None = None, start: float | None = None, stop: float | None = None, *,
                 params: Mapping[str, float] | None = None, guess: Any = None, step: float | None = None,
                 max_step: float | None = None, min_step: float | None = None, max_points: int = 400,
                 tol: float = 1e-12, eig_atol: float = EIG_ATOL, eig_rtol: float = EIG_RTOL,
                 section: str | None = None, coords: Sequence[str] | str | None = None, on: str | None = None,
                 rtol: float = 1e-12, atol: float = 1e-14, max_time: float | None = None,
                 stop_on_def1: bool = True, def1_stride: int = DEF1_STRIDE, def1_xtol: float = DEF1_XTOL,
                 progress: bool = True) -> Branch:
    r"""Pseudo-arclength continuation of a fixed point of the true return map in one parameter.

    Parameters
    ----------
    model : HybridSystem or str
        A system, a built-in model name or a model-file path.
    param : str, optional
        The continuation parameter; default the model's eps (averaging data needed).
    start, stop : float, optional
        The parameter interval. The branch starts at ``start``, heads towards ``stop`` and ends when the
        parameter leaves the interval at either end (after a fold it may come back to ``start``).
        Default: from 1e-3 times the model's value to the model's value. For eps, a start at 0 (where
        the hopper-like maps are the identity and every point is fixed) is moved to 1e-3 |stop|.
    params : mapping, optional
        Other parameter values.
    guess : array-like or mapping, optional
        Start of the first Newton solve at ``start``; default the map's default guess (the averaging
        fixed point x2* at ``start``).
    step, max_step, min_step : float, optional
        First, largest and smallest arclength step; defaults |stop - start|/100, /50 (or ``step`` if
        larger) and 1e-9 times.
    max_points : int
        Most points on the branch.
    tol : float
        A point is on the branch when |P(x) - x|_inf <= tol max(1, |x|_inf) and Newton's next correction
        (the estimated distance to the branch) is at most 10 tol max(1, |x|_inf) in x and 10 tol
        max(1, |p|) in p, or, when that estimate is above (integration noise over |1 - lambda| near a
        multiplier 1), after one more full Newton step with the residual still within tol. Where the
        map's own integration error keeps the residual above tol (within 10 tol), two successive Newton
        steps within 10 tol accept the point with the smaller residual (the map's noise floor; the
        branch's ``notes`` say how many and how large).
    eig_atol, eig_rtol : float
        Tolerance of the validity range: |lambda_true - lambda_pred| <= eig_atol + eig_rtol max|lambda_true|
        (defaults :data:`EIG_ATOL` = 1e-2, :data:`EIG_RTOL` = 1e-2).
    section, coords, on, rtol, atol, max_time
        Passed to :func:`hybavg.return_map`.
    stop_on_def1 : bool
        End the branch where a Def. 1 condition that holds at the start fails: (vi)(a) det S0 = 0 or
        (vi)(c) det(S1 + x1* S0 Df_bar) = 0 at every point (signed test functions of the closed-form
        prediction, located like the special points), and any condition the analysis reports as
        failing at a re-check (see ``def1_stride``). The map failing (guard not reached, phase rate not
        positive, grazing: Def. 1(i), (iv)) always ends the branch.
    def1_stride : int
        Def. 1 re-check: :func:`hybavg.analyze` (every condition it evaluates at a parameter point) runs at
        the start, at every ``def1_stride``-th point and at the last; a change of any condition's status
        between two checks is located by bisection in the parameter (to ``def1_xtol``) and reported as a
        ``condition_change`` special point with the evidence either side. A condition that fails and
        holds again between two checks is not seen: ``def1_stride=1`` checks every point (each check
        costs one analysis, about a second for a small model).
    def1_xtol : float
        Bisection tolerance of a Def. 1 change: |b - a| <= def1_xtol max(1, |a|, |b|).
    progress : bool
        Show a tqdm progress counter over the points on stderr, when stderr is a terminal (never in
        a pipe, a log file or a notebook without one).

    Returns
    -------
    Branch

    Raises
    ------
    ParameterError
        Unknown parameter, bad interval or tolerances.
    ReturnMapError
        The first fixed point cannot be found.
    """
    from .model.files import load_model
    from .return_map import return_map

    system = model if isinstance(model, HybridSystem) else load_model(model)
    if params:
        system = system.with_params(**dict(params))
    notes: list[str] = []
    param = _resolve_param(system, param)
    start, stop = _resolve_interval(system, param, start, stop, notes)
    _check_options(tol, eig_atol, eig_rtol, max_points, def1_stride, def1_xtol)
    ds, ds_max, ds_min = _resolve_steps(abs(stop - start), step, max_step, min_step)
    setup = _Setup(system=system.with_params(**{param: start}), param=param, start=start, stop=stop, ds=ds,
                   ds_max=ds_max, ds_min=ds_min, max_points=max_points, eig_atol=eig_atol, eig_rtol=eig_rtol,
                   stop_on_def1=stop_on_def1)
    system = setup.system
    rm = return_map(system, section, coords, on=on, rtol=rtol, atol=atol, max_time=max_time)
    eng = _Engine(_Family(rm, param), tol)
    pred, report0 = _prediction_for(system, rm, notes)
    monitor = (_Def1Monitor(system, report0, param, int(def1_stride), float(def1_xtol))
               if report0 is not None else None)
    tracer = _Tracer(setup, rm, eng, pred, _phase_rate_for(system, rm), monitor, notes)
    tracer.start(guess)
    tracer.run(progress)
    return tracer.branch()


class _Stop(Exception):
    pass


def _phase_rate_at_end(q: BranchPoint, rate: _PhaseRate, param: str, span: float, lo: float,
                       hi: float) -> BranchPoint | None:
    """Where a branch that ended by failure meets a zero of the phase rate just beyond its last point.

    The nominal-orbit phase rate needs no cycle, so it can be evaluated past the end of the branch, with
    the fixed point frozen at the last point: the first zero of p -> rate(x2_last, p) in the direction
    the branch was heading, within 1e-3 |stop - start| of the last point (a farther zero did not end the
    branch). None when there is none.
    """
    from scipy.optimize import brentq

    if q.min_phase_rate is None or not q.min_phase_rate > 0:
        return None
    sgn = 1.0 if q.tangent[-1] >= 0 else -1.0
    x2 = q.fixed_point

    def f(p: float) -> float:
        return rate(x2, {**dict(q.params), param: p})

    a = q.value
    d = 1e-9 * span
    while d <= 1e-3 * span:
        b = a + sgn * d
        if not (lo <= b <= hi):
            b = hi if sgn > 0 else lo
        fb = f(b)
        if math.isfinite(fb) and fb <= 0:
            root = brentq(f, min(a, b), max(a, b), xtol=1e-15 * max(1.0, abs(a)), rtol=4 * np.finfo(float).eps)
            return dataclasses.replace(q, value=float(root), params=MappingProxyType({**dict(q.params),
                                                                                      param: float(root)}),
                                       min_phase_rate=f(root), predicted_eigenvalues=q.predicted_eigenvalues)
        if b in (lo, hi):
            return None
        d *= 4
    return None


def _fmt_eig(v: np.ndarray) -> str:
    parts = []
    for z in np.asarray(v, dtype=complex):
        parts.append(f"{z.real:.10g}" if abs(z.imag) <= 1e-12 * max(1.0, abs(z)) else f"{z.real:.8g}{z.imag:+.8g}j")
    return ", ".join(parts)


def _message(kind: str, q: BranchPoint, a: BranchPoint, b: BranchPoint, param: str) -> str | None:
    """The message of a located special point (None: not a genuine one, e.g. a neutral saddle)."""
    at = f"{param} = {q.value:.12g}"
    lam = q.eigenvalues
    if kind == "fold":
        turns = (a.tangent[-1] > 0) != (b.tangent[-1] > 0)
        return (f"fold at {at}: a multiplier through +1 ({_fmt_eig(lam)}); "
                + ("the branch turns back in " + param if turns else
                   "the branch does not turn in the parameter (a branch point?)"))
    if kind == "period_doubling":
        return f"period doubling at {at}: a multiplier through -1 ({_fmt_eig(lam)})"
    if kind == "neimark_sacker":
        k = int(np.argmin(np.abs(np.abs(lam) - 1.0)))
        if abs(lam[k].imag) <= 1e-8 or abs(abs(lam[k]) - 1.0) > 1e-6:
            return None
        theta = math.atan2(abs(lam[k].imag), lam[k].real)
        return (f"Neimark-Sacker at {at}: a complex pair on the unit circle (angle {theta:.10g} rad; "
                f"multipliers {_fmt_eig(lam)})")
    if kind == "multiplier_zero":
        beyond = np.real(np.asarray(b.eigenvalues))
        how = "oscillatory (alternating)" if np.any(beyond < 0) else "monotone"
        return f"a real multiplier crosses zero at {at}: the approach to the fixed point turns {how} beyond it"
    if kind == "validity_limit":
        assert q.predicted_eigenvalues is not None
        return (f"validity limit at {at}: beyond it the predicted eigenvalues ({_fmt_eig(q.predicted_eigenvalues)}) "
                f"differ from the true ones ({_fmt_eig(lam)}) by more than the tolerance "
                f"(error {q.eigenvalue_error:.6g})")
    if kind == "verdict_mismatch":
        rp, rt = q.predicted_spectral_radius, q.spectral_radius
        bp, bt = b.predicted_spectral_radius or 0.0, b.spectral_radius
        return (f"verdict mismatch from {at}: Thm. 1's eigenvalues say {'stable' if bp < 1 else 'unstable'} "
                f"(spectral radius {bp:.6g} just beyond), the true map {'stable' if bt < 1 else 'unstable'} "
                f"({bt:.6g}); at the point: predicted {rp:.10g}, true {rt:.10g}; leading-order verdict "
                f"{q.verdict}")
    if kind == "phase_rate_zero":
        return f"the phase rate reaches zero on the nominal orbit at {at} (Def. 1(i) fails beyond)"
    return None


# ====================================================================== validity range on its own
def validity_range(model: Any, stop: float | None = None, *, start: float | None = None,
                   eig_atol: float = EIG_ATOL, eig_rtol: float = EIG_RTOL, **kwargs: Any) -> ValidityRange:
    """The validity range of Thm. 1's prediction in eps: :func:`continuation` in eps, its ``validity``.

    Parameters
    ----------
    model : HybridSystem or str
        A system with averaging data, a built-in name or a model-file path.
    stop : float, optional
        The largest eps (default: the model's eps).
    start : float, optional
        The smallest eps (default: 1e-3 times the model's eps).
    eig_atol, eig_rtol : float
        The tolerance: the prediction holds while |lambda_true - lambda_pred| <= eig_atol +
        eig_rtol max|lambda_true|.
    **kwargs
        Passed to :func:`continuation` (step sizes, tolerances, section).

    Raises
    ------
    ParameterError
        For a model without averaging data.
    AnalysisError
        When the model has no averaged prediction on its section.
    """
    system = model if isinstance(model, HybridSystem) else None
    if system is None:
        from .model.files import load_model

        system = load_model(model)
    if system.averaging is None:
        raise ParameterError(f"model {system.name!r} has no averaging data: no prediction to validate")
    br = continuation(system, None, start, stop, eig_atol=eig_atol, eig_rtol=eig_rtol, **kwargs)
    if br.validity is None:
        raise AnalysisError(f"no averaged prediction for {system.name!r}: " + "; ".join(br.notes))
    return br.validity


# ====================================================================== plotting
@dataclass(frozen=True)
class BranchPlot:
    """The figure of :func:`plot_branch`: ``figure``, ``axes`` (fixed point, spectral radius, multipliers)."""

    figure: Figure
    axes: tuple[Axes, ...]
    lines: dict[str, Any] = field(default_factory=dict)


_SPECIAL_COLORS = {"fold": "C3", "period_doubling": "C4", "neimark_sacker": "C5", "multiplier_zero": "C2",
                   "validity_limit": "C1", "verdict_mismatch": "C6", "phase_rate_zero": "C7",
                   "condition_change": "C8", "end": "k"}


def _plot_fixed_points(ax: Axes, branch: Branch, lines: dict[str, Any]) -> None:
    """The true fixed point (solid) and the averaging fixed point x2* (dashed) on ``ax``."""
    p = branch.values
    X = branch.fixed_points
    for j, c in enumerate(branch.coords):
        lines[f"fixed_point:{c}"] = ax.plot(p, X[:, j], "-", color=f"C{j}", label=f"{c} (true)")[0]
    if branch.points and branch.points[0].predicted_fixed_point is not None:
        Xp = np.array([np.full(len(branch.coords), np.nan) if q.predicted_fixed_point is None
                       else q.predicted_fixed_point for q in branch.points])
        for j, c in enumerate(branch.coords):
            lines[f"predicted_fixed_point:{c}"] = ax.plot(p, Xp[:, j], "--", color=f"C{j}",
                                                          label=f"{c}* (averaged)")[0]
    ax.set_ylabel("fixed point")


def _plot_spectral_radius(ax: Axes, branch: Branch, lines: dict[str, Any]) -> float:
    """True and predicted spectral radius on ``ax`` (logarithmic when every value is positive); the floor
    at which a special point with rho = 0 is drawn (0 on a linear axis)."""
    p = branch.values
    lines["spectral_radius"] = ax.plot(p, branch.spectral_radius, "-", color="C0", label="true")[0]
    prs = branch.predicted_spectral_radius
    if prs is not None:
        lines["predicted_spectral_radius"] = ax.plot(p, prs, "--", color="C1", label="predicted (Thm. 1)")[0]
    ax.axhline(1.0, color="gray", lw=0.8, ls=":")
    ax.set_ylabel("spectral radius")
    rho_all = np.concatenate([branch.spectral_radius, prs if prs is not None else []])
    rho_all = rho_all[np.isfinite(rho_all)]
    floor = 0.0
    if rho_all.size and np.all(rho_all > 0):
        ax.set_yscale("log")
        floor = 0.5 * float(np.min(rho_all))   # a special point with rho = 0 is drawn at the bottom
    return floor


def _plot_multipliers(ax: Axes, branch: Branch, lines: dict[str, Any]) -> None:
    """Real parts of the true (solid) and predicted (dashed) multipliers on ``ax``, with 0 and +-1 marked."""
    p = branch.values
    eig = np.array([np.sort_complex(q.eigenvalues) for q in branch.points])
    for j in range(eig.shape[1]):
        lines[f"multiplier:{j}"] = ax.plot(p, eig[:, j].real, "-", color="C0",
                                           label="true (real part)" if j == 0 else None)[0]
    if branch.predicted_spectral_radius is not None:
        pe = np.array([np.sort_complex(np.asarray(q.predicted_eigenvalues)) for q in branch.points])
        for j in range(pe.shape[1]):
            lines[f"predicted_multiplier:{j}"] = ax.plot(p, pe[:, j].real, "--", color="C1",
                                                         label="predicted (real part)" if j == 0 else None)[0]
    for yv in (0.0, 1.0, -1.0):
        ax.axhline(yv, color="gray", lw=0.8, ls=":")
    ax.set_ylabel("multipliers")
    ax.set_xlabel(branch.parameter)


def _mark_special_points(axes: Sequence[Axes], branch: Branch, floor: float, lines: dict[str, Any]) -> None:
    """Each special point but the end: a vertical line on every axis, a labelled dot on the spectral radius
    (at least ``floor``) and dots on the fixed point."""
    colors = _SPECIAL_COLORS
    for k, s in enumerate(branch.special_points):
        if s.kind == "end":
            continue
        for ax in axes:
            ax.axvline(s.value, color=colors[s.kind], lw=1.0, ls="-.")
        what = s.kind if s.condition is None else f"{s.kind} {s.condition['label']} -> {s.condition['to']}"
        lines[f"special:{k}:{s.kind}"] = axes[1].plot([s.value], [max(s.point.spectral_radius, floor)], "o",
                                                      color=colors[s.kind], label=f"{what} ({s.value:.6g})")[0]
        for j in range(len(branch.coords)):
            axes[0].plot([s.value], [s.point.fixed_point[j]], "o", color=colors[s.kind])


def plot_branch(branch: Branch, *, fig: Figure | None = None) -> BranchPlot:
    """Fixed point, spectral radius and real parts of the multipliers along the branch: true (solid) and
    averaged (dashed: x2* of the averaging data, Thm. 1's DP_bar), special points marked (vertical lines,
    labelled dots). The spectral radius axis is logarithmic when every value is positive.

    Returns a :class:`BranchPlot`; ``plt.show()`` is never called.
    """
    import matplotlib.pyplot as plt

    if fig is None:
        fig = plt.figure(figsize=(7, 8))
    axes = fig.subplots(3, 1, sharex=True)
    lines: dict[str, Any] = {}
    _plot_fixed_points(axes[0], branch, lines)
    floor = _plot_spectral_radius(axes[1], branch, lines)
    _plot_multipliers(axes[2], branch, lines)
    _mark_special_points(axes, branch, floor, lines)
    for ax in axes:
        ax.legend(fontsize=7, loc="best")
    axes[0].set_title(f"{branch.model}: fixed points of the true return map in {branch.parameter}")
    fig.tight_layout()
    return BranchPlot(figure=fig, axes=tuple(axes), lines=lines)
