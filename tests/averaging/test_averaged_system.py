"""The averaged system (hybavg.averaged_system) on the hopper of Sec. IV.

Closed forms, derived here from the corrected stance equations (docs/paper-notes.md#1): in phase time
(d/ds = (1/omega) d/dt) da/ds = eps (k - a beta) cos^2(psi)/omega, whose average over [0, pi] is
f_bar(a) = (k - a beta)/(2 omega). The averaged ODE a' = eps f_bar(a) is linear:
a(s) = a* + (a0 - a*) exp(-eps beta s/(2 omega)), a* = k/beta. Over one phase period pi:
Q_bar contracts deviations by exp(-pi eps beta/(2 omega)); DR_bar(a*) = 1 - eps g beta^2/(k omega^3)
(eq. (32) (vhResetFFT), exact in eps because x* lies on the guard for every eps), so
DP_bar(a*) = (1 - eps g beta^2/(k omega^3)) exp(-pi eps beta/(2 omega)).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import linregress

import hybavg
from hybavg.errors import NoAveragingDataError, ParameterError

OMEGA, K, BETA, G = 50.0, 0.4, 10.0, 9.81
A_STAR = K / BETA


def _true_multiplier(eps: float) -> float:
    return (1 - eps * G * BETA**2 / (K * OMEGA**3)) * math.exp(-math.pi * eps * BETA / (2 * OMEGA))


@pytest.fixture(scope="module")
def avg2() -> hybavg.AveragedSystem:
    return hybavg.averaged_system("hopper")          # eps = 2, the paper's Sec. IV-C value


def test_averaged_field_and_fixed_point(avg2) -> None:
    for a in (0.02, 0.04, 0.07):
        assert avg2.f_bar([a])[0] == pytest.approx((K - a * BETA) / (2 * OMEGA), rel=1e-13, abs=1e-16)
        assert avg2.field({"a": a})[0] == pytest.approx(2.0 * (K - a * BETA) / (2 * OMEGA), rel=1e-13, abs=1e-16)
    assert avg2.Df_bar([0.03])[0, 0] == pytest.approx(-BETA / (2 * OMEGA), rel=1e-13)
    assert avg2.phase_period == pytest.approx(math.pi, rel=1e-15)
    assert avg2.phase_rate == pytest.approx(OMEGA, rel=1e-15)
    assert avg2.fixed_point()[0] == pytest.approx(A_STAR, rel=1e-12)


@pytest.mark.parametrize("eps", [0.1, 0.5, 2.0])
def test_averaged_a_converges_at_the_rate_of_eps_f_bar(eps: float) -> None:
    avg = hybavg.averaged_system("hopper", eps=eps)
    a0 = 0.06
    traj = avg.simulate({"a": a0}, cycles=12, samples_per_cycle=16)
    rate = -eps * BETA / (2 * OMEGA)                  # eps Df_bar(a*): the exponent of the closed form
    want = A_STAR + (a0 - A_STAR) * np.exp(rate * traj.s)
    np.testing.assert_allclose(traj.state("a"), want, rtol=1e-9, atol=1e-13)
    fit = linregress(traj.s, np.log(np.abs(traj.state("a") - A_STAR)))
    assert fit.slope == pytest.approx(rate, rel=1e-6)
    # the stance-time axis is phase time divided by omega
    np.testing.assert_allclose(traj.stance_time, traj.s / OMEGA, rtol=1e-15)
    # dense output between samples agrees with the closed form too
    s_mid = np.array([0.37, 5.1, 20.0])
    np.testing.assert_allclose(traj.at(s_mid)[:, 0], A_STAR + (a0 - A_STAR) * np.exp(rate * s_mid), rtol=1e-9)


@pytest.mark.parametrize("eps", [0.05, 0.5, 2.0])
def test_averaged_return_map_jacobian(eps: float) -> None:
    avg = hybavg.averaged_system("hopper", eps=eps)
    L, Df = math.pi, -BETA / (2 * OMEGA)
    # DQ_bar from the variational equation = expm(eps L Df_bar) at the equilibrium
    assert avg.DQ([A_STAR])[0, 0] == pytest.approx(math.exp(eps * L * Df), rel=1e-10)
    # ... = I + eps x1* Df_bar + O(eps^2): the remainder over eps^2 is (L Df)^2 / 2 + O(eps)
    rem = (avg.DQ([A_STAR])[0, 0] - (1 + eps * L * Df)) / eps**2
    assert rem == pytest.approx((L * Df) ** 2 / 2, rel=0.6 * eps)
    # DP_bar(a*) = DR_bar DQ_bar equals the closed-form multiplier of the hopper's true map
    assert avg.DP([A_STAR])[0, 0] == pytest.approx(_true_multiplier(eps), rel=1e-10)
    assert avg.multipliers()[0] == pytest.approx(_true_multiplier(eps), rel=1e-12)
    # away from a*: DP_bar agrees with a central difference of P_bar itself
    a = 1.2 * A_STAR
    h = 1e-5
    fd = (avg.P([a + h])[0] - avg.P([a - h])[0]) / (2 * h)
    assert avg.DP([a])[0, 0] == pytest.approx(fd, rel=1e-6)


def test_P_bar_is_R_bar_after_Q_bar(avg2) -> None:
    a = 0.05
    q = A_STAR + (a - A_STAR) * math.exp(-math.pi * 2.0 * BETA / (2 * OMEGA))
    assert avg2.Q([a])[0] == pytest.approx(q, rel=1e-10)
    assert avg2.P([a])[0] == pytest.approx(hybavg.reduced_reset("hopper", [q])[0], rel=1e-12)
    traj = avg2.simulate([a], cycles=3, resets=True)
    np.testing.assert_allclose(traj.cycle_x2[1], avg2.P([a]), rtol=1e-10)
    np.testing.assert_allclose(traj.cycle_x2[2], avg2.P(avg2.P([a])), rtol=1e-10)


def _hybrid_once_per_cycle(system: hybavg.HybridSystem, a0: float, cycles: int) -> np.ndarray:
    """a just after each touchdown reset of the hybrid hopper (the hybrid trajectory sampled once per cycle)."""
    tr = hybavg.simulate(system, {"psi": 0.0, "a": a0}, t_max=1e4, max_events=cycles, rtol=1e-12, atol=1e-14)
    assert tr.n_events == cycles
    return np.array([a0] + [e.x_plus[1] for e in tr.events])


def test_gap_to_the_hybrid_trajectory_shrinks_with_eps() -> None:
    a0 = 0.05
    eps_values = [0.1, 0.2, 0.4]
    gap_resets, gap_ode, gap_ode_fixed = [], [], []
    for eps in eps_values:
        avg = hybavg.averaged_system("hopper", eps=eps)
        n = int(round(4 / eps))                       # the averaging time scale: eps * cycles fixed
        hyb = _hybrid_once_per_cycle(avg.system, a0, n)
        with_r = avg.simulate([a0], cycles=n, resets=True).cycle_x2[:, 0]
        ode = avg.simulate([a0], cycles=n).cycle_x2[:, 0]
        gap_resets.append(np.max(np.abs(hyb - with_r)) / (a0 - A_STAR))
        gap_ode.append(np.max(np.abs(hyb - ode)) / (a0 - A_STAR))
        gap_ode_fixed.append(np.max(np.abs(hyb[:4] - ode[:4])) / (a0 - A_STAR))
    # P_bar = R_bar o Q_bar tracks the hybrid trajectory over 1/eps cycles, with a gap that shrinks
    assert np.all(np.diff(gap_resets) > 0)
    slope = linregress(np.log(eps_values), np.log(gap_resets)).slope
    assert slope >= 1.0                               # at least O(eps) (measured: about 2)
    # the averaged ODE alone over a fixed number of cycles: gap O(eps)
    assert np.all(np.diff(gap_ode_fixed) > 0)
    assert 0.5 <= linregress(np.log(eps_values), np.log(gap_ode_fixed)).slope <= 1.2
    # ... but over 1/eps cycles it misses the reset's first-order term S1 = -g beta^2/(k omega^3): the
    # hybrid decays faster by the factor DR_bar per cycle, an O(1) effect on this time scale
    assert min(gap_ode) > 0.01


def test_wall_clock_inserts_flight(avg2) -> None:
    traj = avg2.simulate([0.05], cycles=2, samples_per_cycle=8)
    t, x = traj.wall_clock([0.3, 0.2], samples_per_cycle=8)
    stance = math.pi / OMEGA
    assert t[0] == 0.0
    assert t[-1] == pytest.approx(2 * stance + 0.5, rel=1e-14)
    # the state is held through the flight
    i = int(np.argmin(np.abs(t - (stance + 0.3))))
    assert x[i, 0] == x[i - 1, 0]
    with pytest.raises(ParameterError, match="flight times"):
        traj.wall_clock([0.3])


def test_bad_input() -> None:
    with pytest.raises(ParameterError, match="eps >= 0"):
        hybavg.averaged_system("hopper", eps=-0.5)
    with pytest.raises(NoAveragingDataError, match="no averaging data"):
        hybavg.averaged_system("hopper-physical")
    avg = hybavg.averaged_system("hopper", eps=0.5)
    with pytest.raises(ParameterError, match="slow states"):
        avg.simulate([0.05, 0.1])
    with pytest.raises(ParameterError, match="unknown slow state"):
        avg.simulate({"b": 0.05})
    with pytest.raises(ParameterError, match="cycles"):
        avg.simulate([0.05], cycles=0)
    with pytest.raises(ParameterError, match="not finite"):
        avg.f_bar([math.nan])
