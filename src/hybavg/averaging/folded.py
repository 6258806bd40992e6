r"""A model whose reset is given numerically: R and DR as a callable (a mode folded numerically).

When a flow cannot be solved in closed form (a flight with drag), folding it into the reset gives a
reset R = T o Phi(tau) o X that only a flow-to-event map can evaluate. :class:`NumericReset` holds
such a map, ``evaluate(x, params) -> (R(x), DR(x))`` at a point x of the guard, and the constant
phase pi_1 R it lands on (Def. 1(v)(a)); :class:`NumericallyFoldedModel` pairs it with the
single-mode model that carries the flow, the guard and the averaging data. :func:`hybavg.analyze`
and :func:`hybavg.compare` accept it; how DR_bar, S0 and S1 then follow is in
:mod:`hybavg.averaging.numeric_reset`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import sympy as sp

from ..errors import ParameterError
from ..model import HybridSystem
from .truemap import TrueMap

#: ``evaluate(x, params) -> (R(x), DR(x))``: x a point of the guard (all states, in the model's order),
#: params the parameter values by name; DR the (n+1) x (n+1) Jacobian of R there.
ResetFunction = Callable[[np.ndarray, Mapping[str, float]], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True, eq=False)
class NumericReset:
    """A reset given by a callable, with the constant phase it lands on.

    Attributes
    ----------
    evaluate : callable
        ``evaluate(x, params) -> (R(x), DR(x))``. It is called at eps = 0, at the model's eps and at
        eps = +-h, +-h/2 (central differences for S1, so it must accept small negative eps too).
    phase : SymPy expression or float
        pi_1 R on the guard (Def. 1(v)(a)): the phase c after the reset, a constant (checked).
    description : str
        How R is evaluated, for the report.
    eps_step : float
        h of the differences in eps (absolute, in units of eps).
    accuracy : float
        Relative accuracy of DR (the integration tolerance of the map): the round-off part of the
        error estimate of S1.
    """

    evaluate: ResetFunction
    phase: Any
    description: str = "a numeric reset"
    eps_step: float = 1e-3
    accuracy: float = 1e-11

    def __post_init__(self) -> None:
        object.__setattr__(self, "phase", sp.sympify(self.phase))
        if not (self.eps_step > 0 and np.isfinite(self.eps_step)):
            raise ParameterError(f"eps_step = {self.eps_step!r}: give a small positive step")
        if self.phase.free_symbols:
            raise ParameterError(f"phase = {self.phase}: pi_1 R of a numeric reset must be a number")


@dataclass(frozen=True, eq=False)
class NumericallyFoldedModel:
    """A single-mode averageable model whose reset is :class:`NumericReset`.

    Attributes
    ----------
    system : HybridSystem
        One mode: the flow, the guard through x* and the averaging data. The guard's own (symbolic)
        reset is a placeholder, (x1, x2) -> (c, x2), and is never used: use this object, not
        ``system``, wherever the reset matters.
    reset : NumericReset
    true_map : callable, optional
        ``true_map(system, x2_guess) -> (x2_fixed_point, jacobian)`` of the folded model's true return
        map (e.g. the compiled engine on the unfolded model); default: hybavg's SciPy reference with
        the numeric reset.
    true_map_method : str
        What ``true_map`` computes, for the report.
    """

    system: HybridSystem
    reset: NumericReset
    true_map: TrueMap | None = None
    true_map_method: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.system, HybridSystem) or len(self.system.modes) != 1 or self.system.averaging is None:
            raise ParameterError("a numerically folded model needs a single-mode HybridSystem with averaging data")

    @property
    def name(self) -> str:
        return self.system.name

    @property
    def params(self) -> Mapping[str, float]:
        return self.system.params

    def with_params(self, **values: float) -> NumericallyFoldedModel:
        """The same model at other parameter values (the reset is evaluated at the new values)."""
        return replace(self, system=self.system.with_params(**values))
