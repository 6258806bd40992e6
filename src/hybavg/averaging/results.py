"""Result objects of the averaging analysis: Def. 1's conditions, f_bar, Cor. 1, the report, the comparison.

Condition status and verdict are string-valued enums (:class:`ConditionStatus`, :class:`Stability`):
they compare equal to their strings (``rep.verdict == "stable"``) and are written as those strings in
JSON. The result classes that hold arrays compare by identity (``eq=False``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

if TYPE_CHECKING:
    from matplotlib.axes import Axes

CONDITION_IDS = ("i", "ii", "iii", "iv", "v_a", "v_b", "vi_a", "vi_b", "vi_c")


class _StrEnum(str, Enum):
    """A str-valued enum whose ``str()`` and format are its value on every supported Python."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


class ConditionStatus(_StrEnum):
    """The status of one hypothesis of Def. 1."""

    PASS = "pass"
    FAIL = "fail"
    UNKNOWN = "unknown"


class Stability(_StrEnum):
    """The leading-order (eps -> 0) verdict of Thm. 1 / Cor. 1."""

    STABLE = "stable"
    UNSTABLE = "unstable"
    INCONCLUSIVE = "inconclusive"


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _fmt_mat(m: np.ndarray) -> str:
    m = np.atleast_2d(m)
    if m.size == 1:
        return _fmt(float(m[0, 0]))
    return "[" + "; ".join(" ".join(_fmt(float(v)) for v in row) for row in m) + "]"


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
    if isinstance(v, Enum):
        return v.value
    return v if v is None or isinstance(v, str) else str(v)


@dataclass(frozen=True)
class Condition:
    """One hypothesis of Def. 1 with its status, the numbers behind it and the tolerance used."""

    id: str
    status: ConditionStatus   # 'pass' | 'fail' | 'unknown' (a str given is converted)
    detail: str
    values: Mapping[str, Any] = field(default_factory=dict)
    tolerance: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", ConditionStatus(self.status))

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form: ``id``, ``status``, ``detail``, ``values``, ``tolerance``."""
        return {"id": self.id, "status": self.status.value, "detail": self.detail,
                "values": _jsonable(dict(self.values)), "tolerance": self.tolerance}


@dataclass(frozen=True, eq=False)
class AveragedField:
    """f_bar (eq. (6) (AveragedSystem)), per unit phase, and its Jacobian at x2*."""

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


@dataclass(frozen=True, eq=False)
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


@dataclass(frozen=True, eq=False)
class AveragingReport:
    """Result of :func:`analyze`. Matrices are NumPy arrays at the model's parameter values; the
    ``*_expr`` fields hold the SymPy forms where they could be computed.

    Attributes
    ----------
    model : str
        The model's name.
    params : mapping str -> float
        The parameter values analysed.
    eps : float
        The model's eps (the value of its eps parameter).
    guard : str
        The guard whose reset is averaged (the section of the return map).
    conditions : tuple of Condition
        Def. 1's conditions (i) ... (vi)(c), each with its status, evidence and tolerance
        (:meth:`condition` looks one up by id).
    averageable : bool
        Whether every condition of Def. 1 holds (none fails or is unknown).
    averaged_field : AveragedField
        f_bar (eq. (2)), its Jacobian at x2* and how they were computed.
    DRbar, S0, S1 : ndarray
        DR_bar(x2*) = S0 + eps S1 + O(eps^2) (eq. (4) (npDRgeneral), with the flow-time correction).
    DPbar : ndarray or None
        Thm. 1's DP_bar = DR_bar (I + eps x1* Df_bar) at the model's eps.
    predicted_eigenvalues : ndarray or None
        Eigenvalues of DP_bar at the model's own eps (Thm. 1's prediction there).
    orthogonal_reset : OrthogonalReset
        Cor. 1: whether S0 is orthogonal, W = S0^T S1 + x1* Df_bar and whether W + W^T < 0.
    verdict : {'stable', 'unstable', 'inconclusive'}
        Leading-order verdict for eps small enough (see :func:`hybavg.stability.leading_order_verdict`).
    reason : str
        Which rule decided, in words.
    DRbar_expr, S0_expr, S1_expr : sympy.Matrix or None
        The closed forms, where SymPy could compute them.
    taylor_method : str
        How S1 was obtained (symbolic Taylor coefficient, or numeric differences).
    notes : tuple of str
        Remarks on the analysis (fallbacks, conventions applied).
    true_eigenvalues : ndarray or None
        Eigenvalues of the true return map's Jacobian (``analyze(..., true_map=True)`` only).
    gap : float or None
        Distance between the true and the predicted eigenvalues (with ``true_map=True``).
    S1_error : float or None
        Error estimate of S1 when it is computed by differences (a numerically folded reset).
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
    verdict: Stability
    reason: str
    DRbar_expr: sp.Matrix | None = None
    S0_expr: sp.Matrix | None = None
    S1_expr: sp.Matrix | None = None
    taylor_method: str = ""
    notes: tuple[str, ...] = ()
    true_eigenvalues: np.ndarray | None = None
    gap: float | None = None
    S1_error: float | None = None         # error estimate of S1 when it is computed by differences

    def __post_init__(self) -> None:
        object.__setattr__(self, "verdict", Stability(self.verdict))

    def condition(self, cid: str) -> Condition:
        """The condition with id ``cid`` (one of ``i, ii, iii, iv, v_a, v_b, vi_a, vi_b, vi_c``)."""
        for c in self.conditions:
            if c.id == cid:
                return c
        raise KeyError(cid)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict (``true_eigenvalues`` and ``gap`` only when the
        true map was evaluated, ``analyze(..., true_map=True)``; ``S1_error`` only for a numeric reset)."""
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
            "verdict": self.verdict.value,
            "reason": self.reason,
        }
        if self.true_eigenvalues is not None:
            out["true_eigenvalues"] = _cplx(self.true_eigenvalues)
            out["gap"] = _jsonable(self.gap)
        if self.S1_error is not None:
            out["S1_error"] = self.S1_error
        return _jsonable(out)

    def __str__(self) -> str:
        """The text ``hybavg analyze`` prints."""
        from ..formatting import format_report

        return format_report(self)

    def _repr_markdown_(self) -> str:
        from ..formatting import report_markdown

        return report_markdown(self)

    def _repr_html_(self) -> str:
        from .._html import report_html

        return report_html(self)

    def to_latex(self) -> str:
        """The closed forms f_bar, Df_bar, DR_bar, S0, S1, W (and their values) as a LaTeX align* block."""
        from ..formatting import report_latex

        return report_latex(self)

@dataclass(frozen=True, eq=False)
class Comparison:
    """Thm. 1's prediction against the true return map at several eps (result of :func:`compare`).

    Attributes
    ----------
    model : str
        The model's name.
    eps : ndarray
        The eps values compared.
    true_eigenvalues, predicted_eigenvalues : tuple of ndarray
        Per eps: the true return map's multipliers and Thm. 1's eigenvalues of DP_bar, paired.
    error : ndarray
        Per eps: the largest distance between paired true and predicted eigenvalues.
    slope : float or None
        The fitted log-log slope of ``error`` against eps (theory: 2), or None with too few points.
    true_fixed_points : tuple of ndarray
        Per eps: the true fixed point in section coordinates.
    method : str
        How the predictions were computed (closed forms or numeric analysis per eps).
    averageable : bool
        Whether Def. 1 holds (at the smallest eps); if not, Thm. 1 does not apply.
    verdict : str
        :func:`analyze`'s leading-order verdict (at the smallest eps).
    """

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
        from .compare import plot_comparison

        return plot_comparison(self, ax=ax, **line_kw)

    def __str__(self) -> str:
        """The table ``hybavg compare`` prints."""
        from ..formatting import format_comparison

        return format_comparison(self)

    def _repr_markdown_(self) -> str:
        from ..formatting import comparison_markdown

        return comparison_markdown(self)

    def _repr_html_(self) -> str:
        from .._html import comparison_html

        return comparison_html(self)

    def to_latex(self) -> str:
        """The comparison as a LaTeX tabular (eps, true and predicted eigenvalues, error)."""
        from ..formatting import comparison_latex

        return comparison_latex(self)

