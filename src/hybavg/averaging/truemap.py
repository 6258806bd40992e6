"""The true return map, as the reference Thm. 1's prediction is compared with.

:func:`_true_fixed_point` uses the compiled :func:`hybavg.return_map` where its reset-image section
applies, and hybavg's own SciPy reference (:func:`_scipy_true_fixed_point`, variational equation and
saltation) elsewhere. :func:`_eig_distance` matches eigenvalues optimally.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from ..errors import GuardNotReachedError
from ..model import HybridSystem
from .core import _Core, _core, _guard_sym, _mode_cycle
from .numerics import ODE_ATOL, ODE_RTOL, _nominal_time, _Num, _setup

if TYPE_CHECKING:
    from .folded import NumericReset

#: ``true_map(system, x2_guess) -> (x2_fixed_point, jacobian)`` of the true return map.
TrueMap = Callable[[HybridSystem, np.ndarray], tuple[np.ndarray, np.ndarray]]


def _section_map(num: _Num, core: _Core, shift: float, x2: np.ndarray, t_max: float,
                 variational: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """P(x2): from (c, x2) flow to the guard (direction and region respected), reset; and DP(x2).

    DP = pi_2 DR(x-) (I - F(x-) D gamma(x-) / (D gamma(x-) . F(x-))) Phi_x iota_2, Phi_x from the
    variational equation d/dt Phi_x = DF Phi_x (the derivative of the event time is eq. (3) (gradTTI)).
    """
    from scipy.integrate import solve_ivp

    n1 = num.n1
    x0 = num.point(shift, x2)
    sgn = num.direction

    def guard_ev(t: float, y: np.ndarray) -> float:
        x = y[:n1]
        if not num.in_region(x):
            return -1.0 if sgn >= 0 else 1.0
        return num.gamma(x)
    guard_ev.terminal = True  # type: ignore[attr-defined]
    guard_ev.direction = sgn  # type: ignore[attr-defined]

    if variational:
        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            x = y[:n1]
            Phi = y[n1:].reshape(n1, n1)
            return np.concatenate([num.F(x), (num.DF(x) @ Phi).reshape(-1)])
        y0 = np.concatenate([x0, np.eye(n1).reshape(-1)])
    else:
        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            return num.F(y)
        y0 = x0
    t0 = 0.0
    for _ in range(20):
        sol = solve_ivp(rhs, (t0, t_max), y0, method="DOP853", events=guard_ev, rtol=ODE_RTOL, atol=ODE_ATOL)
        if not sol.t_events[0].size:
            raise GuardNotReachedError(f"the guard is not reached from x2 = {[float(v) for v in x2]} "
                                       f"within t = {t_max:.3g}")
        y = np.asarray(sol.y_events[0][0], dtype=float)
        x = y[:n1]
        if abs(num.gamma(x)) <= 1e-6 * max(1.0, float(np.linalg.norm(num.Dgamma(x)))):
            break
        # a jump of gamma (a pole), not a root: continue from just after it
        t0 = float(sol.t_events[0][0]) * (1 + 1e-12) + 1e-14
        y0 = y
    else:
        raise GuardNotReachedError("the guard function only jumps, it is never crossed")
    x_minus = y[:n1]
    x_plus = num.R(x_minus)
    P = x_plus[list(core.islow)]
    if not variational:
        return P, None
    Phi = y[n1:].reshape(n1, n1)
    Fm = num.F(x_minus)
    Dg = num.Dgamma(x_minus)
    sal = np.eye(n1) - np.outer(Fm, Dg) / float(Dg @ Fm)
    J = (num.DR(x_minus) @ sal @ Phi)[np.ix_(list(core.islow), list(core.islow))]
    return P, J


def _scipy_true_fixed_point(system: HybridSystem, guess: np.ndarray, reset: NumericReset | None = None
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Fixed point of the true return map on the section x1 = c by Newton's method, and its Jacobian.

    This is hybavg's own SciPy reference of the true map (used by :func:`compare` where
    :mod:`hybavg.return_map`'s sections do not apply): DOP853 with rtol 1e-12, atol 1e-14, the Jacobian from
    the variational equation and the event-time correction. With ``reset`` the guard's reset is that
    numeric one (R and DR from its callable).
    """
    core = _core(system)
    _, _, g, num, _ = _setup(system, None, None, reset)
    gs = _guard_sym(core, g, numeric_shift=None if reset is None else reset.phase)
    shift = num.value(gs.shift)  # 0 when pi_1 R depends on the state
    t_max = 10.0 * _nominal_time(core, num, shift)
    x2 = np.array(guess, dtype=float)
    n = len(x2)
    for _ in range(50):
        P, J = _section_map(num, core, shift, x2, t_max, True)
        assert J is not None
        r = P - x2
        step = np.linalg.solve(J - np.eye(n), -r)
        x2 = x2 + step
        if np.linalg.norm(step) <= 1e-14 * max(1.0, float(np.linalg.norm(x2))):
            break
    P, J = _section_map(num, core, shift, x2, t_max, True)
    return x2, J  # type: ignore[return-value]


def _true_fixed_point(system: HybridSystem, guess: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """(x2 fixed point, Jacobian, which implementation) of the true return map.

    ``hybavg.return_map`` (compiled) on its reset-image section {x1 = 0}; hybavg's own SciPy
    reference (:func:`_scipy_true_fixed_point`) where that does not apply: a model without a guard
    (the phase circle) or with a phase shift pi_1 R = c != 0 (section {x1 = c}).
    """
    section = None
    if len(system.modes) > 1:
        section = _mode_cycle(system)[-1][1].name
        own = False
    else:
        core = _core(system)
        g0 = core.guards[0]
        own = g0.synthetic or _guard_sym(core, g0).shift != 0
    if not own:
        from ..return_map import return_map as _rm

        rm = _rm(system) if section is None else _rm(system, section, on="reset")
        fp = rm.fixed_point(guess=np.asarray(guess, dtype=float))
        return (np.asarray(fp.point, dtype=float), np.atleast_2d(np.asarray(fp.jacobian, dtype=float)),
                "hybavg.return_map")
    x2, J = _scipy_true_fixed_point(system, guess)
    return x2, J, "hybavg.averaging (SciPy reference)"


def _eig_distance(a: np.ndarray, b: np.ndarray | None) -> float:
    """max |a_i - b_pi(i)| over the best matching pi (linear_sum_assignment)."""
    from scipy.optimize import linear_sum_assignment

    if b is None:
        return math.nan
    a = np.asarray(a, dtype=complex)
    b = np.asarray(b, dtype=complex)
    cost = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(cost)
    return float(np.max(cost[r, c]))


