"""The averaging layer: Def. 1 checked, R_bar, S0/S1, Thm. 1, Cor. 1 (see :mod:`hybavg.averaging.single`)."""

from __future__ import annotations

from .single import _CORE_CACHE as _CORE_CACHE
from .single import CONDITION_IDS as CONDITION_IDS
from .single import AveragedField as AveragedField
from .single import AveragingReport as AveragingReport
from .single import Comparison as Comparison
from .single import Condition as Condition
from .single import OrthogonalReset as OrthogonalReset
from .single import TrueMap as TrueMap
from .single import _complex_step as _complex_step
from .single import _core as _core
from .single import _eig_distance as _eig_distance
from .single import _guard_sym as _guard_sym
from .single import _jsonable as _jsonable
from .single import _Num as _Num
from .single import _prepare as _prepare
from .single import _scipy_true_fixed_point as _scipy_true_fixed_point
from .single import _true_fixed_point as _true_fixed_point
from .single import _x2_star as _x2_star
from .single import analyze as analyze
from .single import compare as compare
from .single import plot_comparison as plot_comparison
from .single import reduced_reset as reduced_reset
from .single import time_to_event as time_to_event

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
