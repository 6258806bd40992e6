r"""The averaging analysis of De, Burden & Koditschek: Def. 1 checked, R_bar, S0/S1, Thm. 1, Cor. 1.

:func:`analyze` takes a :class:`~hybavg.model.HybridSystem` with averaging data and returns an
:class:`AveragingReport`; :func:`compare` sets Thm. 1's prediction against the true return map.

The package, in the order data flows through it:

* :mod:`~hybavg.averaging.core`: the symbolic core (the mode over analysis symbols; DR_bar, S0, S1,
  pi_1 R and f_bar in closed form, as typed records);
* :mod:`~hybavg.averaging.numerics`: the core at a parameter vector, flows to the guard,
  :func:`time_to_event`, :func:`reduced_reset`, quadrature;
* :mod:`~hybavg.averaging.conditions`: one function per Def. 1 condition;
* :mod:`~hybavg.averaging.single` and :mod:`~hybavg.averaging.cycle`: the single-mode and the cycle
  analysis, sharing :mod:`~hybavg.averaging.verdict` (verdict and true-map step);
* :mod:`~hybavg.averaging.truemap`: the true return map (reference);
* :mod:`~hybavg.averaging.folded` and :mod:`~hybavg.averaging.numeric_reset`: a reset given
  numerically (R and DR as a callable), S0 and S1 from it by differences in eps;
* :mod:`~hybavg.averaging.results`: the report objects; :mod:`~hybavg.averaging.compare`.

Conventions (each derived again here, not copied from the paper's printed formulas):

* **Phase time.** Def. 1(ii) wants F = e1 + eps [F1; F2]. A model may have a constant nominal phase
  rate omega, F|_{eps=0} = (omega, 0, ..., 0) with omega free of the state; the analysis divides F by
  omega (docs/paper-notes.md#2), so F2|_{eps=0} = (d/d eps F_slow)|_{eps=0} / omega and f_bar is an average per
  unit phase. (Dividing by omega does not change orbits, guards or resets, so R_bar and DR_bar are the
  same in real and phase time: eq. (4) (npDRgeneral) is homogeneous of degree 0 in F.)
* **Averaged field**, eq. (6) (AveragedSystem): f_bar(x2) = (1/x1*) \int_0^{x1*} F2(sigma, x2)|_{eps=0}
  dsigma, with x1* the phase period. When pi_1 R is a non-zero constant c (Def. 1(v)(a), footnote),
  the phase is shifted by c: the period is x1* - c and the integral runs over [c, x1*].
* **Time-to-event and R_bar**, eqs. (1) (TTI), (vftRst): tau solves gamma(Phi(tau, (x1*, x2))) = 0 near
  tau = 0 (forward or backward: tau < 0 when the guard is crossed before the phase reaches x1*,
  docs/paper-notes.md#4); R_bar(x2) = pi_2 R(Phi(tau, (x1*, x2))).
* **DR_bar at x2***, eq. (4) (npDRgeneral): differentiating gamma(Phi(tau(x), x)) = 0 at x* (tau = 0,
  D2 Phi = I, D1 Phi = F) gives D tau = -D gamma / (D gamma . F), hence
  DR_bar = pi_2 (D_2 R - (DR . F)(D_2 gamma) / (D gamma . F)), D_2 = derivative in x2, exact in eps
  because x* lies on the guard for every eps (Def. 1(iv)).
* **Taylor coefficients**, eq. (7) (DRtaylor): S0 = DR_bar|_{eps=0}, S1 = d/d eps DR_bar|_{eps=0}. At
  eps = 0 the flow is omega e1, so for any x2 near x2* the reset point is (s(x2), x2) with
  gamma_0(s, x2) = 0 and S0(x2) = pi_2 (D_2 R_0 - D_1 R_0 D_2 gamma_0 / D_1 gamma_0); the footnote
  to eq. (7) (DRtaylor) asks that this not depend on x2, which is checked.
* **Thm. 1**: DP_bar = DR_bar(x2*) (I + eps x1* Df_bar(x2*)).
* **Cor. 1**: W = S0^T S1 + x1* Df_bar (the proof's form, docs/paper-notes.md#3; the printed definition has
  S0 S1). See :mod:`hybavg.stability` for the verdict rules.
* **No guard**: a model with averaging data and no guard is the classical case (Remark "Relation to
  classical averaging"): the phase lives on the circle [0, x1*]/(0 ~ x1*), i.e. gamma = x1 - x1* and
  R = (0, x2), so R_bar = id, S0 = I, S1 = 0 and Thm. 1 reduces to classical averaging.
"""


from __future__ import annotations

from .analysis import analyze as analyze
from .compare import compare as compare
from .compare import plot_comparison as plot_comparison
from .conditions import RTOL as RTOL
from .core import _CORE_CACHE as _CORE_CACHE
from .core import _core as _core
from .core import _guard_sym as _guard_sym
from .folded import NumericallyFoldedModel as NumericallyFoldedModel
from .folded import NumericReset as NumericReset
from .numerics import COMPLEX_STEP as COMPLEX_STEP
from .numerics import ODE_ATOL as ODE_ATOL
from .numerics import ODE_RTOL as ODE_RTOL
from .numerics import _complex_step as _complex_step
from .numerics import _Num as _Num
from .numerics import _prepare as _prepare
from .numerics import _x2_star as _x2_star
from .numerics import reduced_reset as reduced_reset
from .numerics import time_to_event as time_to_event
from .results import CONDITION_IDS as CONDITION_IDS
from .results import AveragedField as AveragedField
from .results import AveragingReport as AveragingReport
from .results import Comparison as Comparison
from .results import Condition as Condition
from .results import ConditionStatus as ConditionStatus
from .results import OrthogonalReset as OrthogonalReset
from .results import Stability as Stability
from .results import _jsonable as _jsonable
from .truemap import TrueMap as TrueMap
from .truemap import _eig_distance as _eig_distance
from .truemap import _scipy_true_fixed_point as _scipy_true_fixed_point
from .truemap import _true_fixed_point as _true_fixed_point

__all__ = [
    "AveragedField",
    "AveragingReport",
    "Comparison",
    "Condition",
    "ConditionStatus",
    "NumericReset",
    "NumericallyFoldedModel",
    "OrthogonalReset",
    "Stability",
    "analyze",
    "compare",
    "plot_comparison",
    "reduced_reset",
    "time_to_event",
]
