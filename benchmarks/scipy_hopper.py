"""The hopper's return map with scipy's solve_ivp (DOP853): P(a), and Newton's method on P(a) = a
with DP from the variational equation and the saltation correction. Not part of hybavg; the
scipy side of ``python -m benchmarks``.

The map is the one of ``return_map("hopper")`` (see benchmarks/plain_hopper.py for the formulas):
from (psi, a) = (0, a0) to liftoff, the falling zero of the pole-free guard
G = omega sin psi - eps (k/a - beta) cos psi (cos psi times the model's tan guard, eq. (vertHopGuard);
its rising zero with cos psi < 0), then the reset eq. (vertHopReset)
a+ = sqrt(a^2 cos^2 psi - 2 g a sin psi / omega^2).

DP (as in hybavg's engine, eq. (gradTTI)): with X = d(psi, a)/da0 integrated along,
DP = dR/d(psi, a) (I - F Dgamma / (Dgamma . F)) X at the event; Dgamma of either form of the guard
gives the same projection (they differ by a factor on the zero set).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp


class ScipyHopper:
    """P and DP of the hopper with solve_ivp(method="DOP853") at given parameters and tolerances."""

    def __init__(self, *, omega: float = 50.0, k: float = 0.4, beta: float = 10.0, g: float = 9.81,
                 eps: float = 2.0, rtol: float = 3e-10, atol: float = 3e-10, max_step: float = 0.02) -> None:
        self.omega, self.k, self.beta, self.g, self.eps = omega, k, beta, g, eps
        self.rtol, self.atol, self.max_step = rtol, atol, max_step

    def flow(self, psi: float, a: float) -> tuple[float, float]:
        # u = a beta - k: psi' = omega + eps u cos sin / a, a' = -eps u cos^2 (eq. (vertHopVF), with 1/omega)
        c, s = math.cos(psi), math.sin(psi)
        u = a * self.beta - self.k
        return self.omega + self.eps * u * c * s / a, -self.eps * u * c * c

    def _rhs(self, t: float, y: np.ndarray) -> list[float]:
        f1, f2 = self.flow(y[0], y[1])
        return [f1, f2]

    def _rhs_var(self, t: float, y: np.ndarray) -> list[float]:
        psi, a, X1, X2 = y
        c, s = math.cos(psi), math.sin(psi)
        eps, beta, k = self.eps, self.beta, self.k
        u = a * beta - k
        f1, f2 = self.flow(psi, a)
        # DF by hand: F1 = omega + eps u s c / a, F2 = -eps u c^2
        d11 = eps * u * (c * c - s * s) / a
        d12 = eps * s * c * (beta * a - u) / (a * a)
        d21 = 2 * eps * u * c * s
        d22 = -eps * beta * c * c
        return [f1, f2, d11 * X1 + d12 * X2, d21 * X1 + d22 * X2]

    def _event(self):  # type: ignore[no-untyped-def]
        omega, eps, k, beta = self.omega, self.eps, self.k, self.beta

        def liftoff(t: float, y: np.ndarray) -> float:
            return omega * math.sin(y[0]) - eps * (k / y[1] - beta) * math.cos(y[0])

        liftoff.terminal = True  # type: ignore[attr-defined]
        liftoff.direction = -1  # type: ignore[attr-defined]
        return liftoff

    def _reset(self, psi: float, a: float) -> float:
        return math.sqrt(a * a * math.cos(psi) ** 2 - 2 * self.g * a * math.sin(psi) / self.omega ** 2)

    def P(self, a0: float) -> float:
        sol = solve_ivp(self._rhs, (0.0, 10.0), [0.0, a0], method="DOP853", rtol=self.rtol, atol=self.atol,
                        max_step=self.max_step, events=self._event())
        psi, a = sol.y_events[0][0]
        if not 0.5 * math.pi < psi < 1.5 * math.pi:
            raise RuntimeError(f"liftoff outside its branch: psi = {psi}")
        return self._reset(psi, a)

    def P_DP(self, a0: float) -> tuple[float, float]:
        sol = solve_ivp(self._rhs_var, (0.0, 10.0), [0.0, a0, 0.0, 1.0], method="DOP853", rtol=self.rtol,
                        atol=self.atol, max_step=self.max_step, events=self._event())
        psi, a, X1, X2 = sol.y_events[0][0]
        F = np.array(self.flow(psi, a))
        c, s = math.cos(psi), math.sin(psi)
        # Dgamma of the tan form: (omega sec^2 psi, eps k / a^2)
        dg = np.array([self.omega / c ** 2, self.eps * self.k / a ** 2])
        S = np.eye(2) - np.outer(F, dg) / (dg @ F)
        Rv = self._reset(psi, a)
        om2 = self.omega ** 2
        dR = np.array([-2 * a * a * c * s - 2 * self.g * a * c / om2, 2 * a * c * c - 2 * self.g * s / om2]) / (2 * Rv)
        return Rv, float(dR @ S @ np.array([X1, X2]))

    def fixed_point(self, a0: float, tol: float = 1e-12, maxiter: int = 50) -> tuple[float, float, int]:
        """Newton on P(a) = a with the variational DP; (a*, DP(a*), iterations)."""
        a = a0
        for it in range(maxiter + 1):
            Pa, J = self.P_DP(a)
            r = Pa - a
            if abs(r) <= tol * max(1.0, abs(a)):
                return a, J, it
            a = a - r / (J - 1.0)
        raise RuntimeError("scipy Newton did not converge")
