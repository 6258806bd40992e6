"""True return maps: known answers, Jacobians against finite differences, Newton, batches.

Closed forms used here (derived in the comments next to each test):
- hopper: a* = k/beta for every eps, multiplier exp(-eps beta pi/(2 omega)) (1 - eps g beta^2/(k omega^3));
- Hopf normal form r' = r(1 - r^2), theta' = w on y = 0, x > 0: P(x) = (1 + (x^-2 - 1) e^(-4 pi/w))^(-1/2);
- the paper's Sec. V counterexample (in test_return_map_random.py): P(x2) = (1 + eps x1*) exp(-eps x1*) x2.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import hybavg
from hybavg.errors import (
    DomainError,
    FixedPointError,
    ReturnMapError,
    SectionNotReachedError,
)
from hybavg.model import Guard, hybrid_system
from hybavg.return_map import FixedPoint, ReturnMap, ReturnMapStatus, return_map

OMEGA, K, BETA, G = 50.0, 0.4, 10.0, 9.81


def hopper_multiplier(eps: float) -> float:
    """DP(a*) of the hopper, derived from the corrected stance equations (docs/paper-notes.md#1).

    Stance: a' = -eps (a beta - k) cos^2 psi, psi' = omega + eps (a beta - k) sin psi cos psi / a.
    On the orbit a = a* = k/beta, psi = omega t, so the linearisation is
    da' = -eps beta cos^2(omega t) da (the d psi terms carry the factor a beta - k = 0), whence
    da(pi/omega) = exp(-eps beta pi/(2 omega)) da(0). The guard gamma = omega tan psi - eps (k/a - beta)
    has Dgamma = (omega, eps beta^2/k) at (pi, a*), and the event shift dt (with psi' = omega, a' = 0
    there) gives d psi^- = -eps beta^2/(k omega) da^-, da^- = da(pi/omega), whatever d psi was before.
    The reset a+ = sqrt(a^2 cos^2 psi - 2 g a sin psi / omega^2) has dR/da = 1, dR/dpsi = g/omega^2
    at (pi, a*), so da+ = (1 - eps g beta^2/(k omega^3)) da^-.
    """
    return math.exp(-eps * BETA * math.pi / (2 * OMEGA)) * (1 - eps * G * BETA**2 / (K * OMEGA**3))


@pytest.fixture(scope="module")
def hopper() -> ReturnMap:
    return return_map("hopper")


# ------------------------------------------------------------------------------------------ hopper
@pytest.mark.parametrize("eps", [0.01, 0.1, 0.5, 1.0, 2.0, 5.0])
def test_hopper_fixed_point_is_k_over_beta(hopper, eps):
    fp = hopper.with_params(eps=eps).fixed_point()
    assert isinstance(fp, FixedPoint) and fp.coords == ("a",)
    assert abs(fp.point[0] - K / BETA) <= 1e-12
    assert fp.residual <= 1e-12
    # one stance of the unperturbed orbit: psi = omega t from 0 to pi
    assert fp.flow_time == pytest.approx(math.pi / OMEGA, rel=1e-10)


@pytest.mark.parametrize("eps", [0.01, 0.5, 2.0])
def test_hopper_multiplier_closed_form(hopper, eps):
    fp = hopper.with_params(eps=eps).fixed_point()
    lam = hopper_multiplier(eps)
    assert abs(fp.jacobian[0, 0] - lam) <= 1e-9
    assert abs(fp.eigenvalues[0] - lam) <= 1e-9
    assert fp.spectral_radius == pytest.approx(abs(lam), abs=1e-9)
    assert fp.stable


@pytest.mark.parametrize("eps", [0.01, 0.5, 2.0])
def test_hopper_jacobian_matches_central_differences(hopper, eps):
    P = hopper.with_params(eps=eps)
    for a in (K / BETA, 0.03, 0.05):
        h = 1e-4 * a
        fd = (P(a + h)[0] - P(a - h)[0]) / (2 * h)
        assert abs(P.jacobian(a)[0, 0] - fd) <= 1e-7


def test_hopper_map_matches_scipy_reference(hopper):
    """P(a) against an independent scipy solve_ivp (DOP853) with a terminal liftoff event."""
    for eps in (0.5, 2.0):
        P = hopper.with_params(eps=eps)

        def f(t, x, eps=eps):
            psi, a = x
            v = OMEGA * (a * BETA - K) * math.cos(psi)
            return [OMEGA + eps * v * math.sin(psi) / (OMEGA * a), -eps * v * math.cos(psi) / OMEGA]

        def liftoff(t, x, eps=eps):
            psi, a = x
            # the liftoff branch psi in (pi/2, 3pi/2): the downward crossing of cos(psi) * gamma
            # (proportional to the stance acceleration, docs/paper-notes.md#5), which has no poles
            return math.sin(psi) * OMEGA - eps * (K / a - BETA) * math.cos(psi)

        liftoff.terminal = True
        liftoff.direction = -1
        for a0 in (0.03, 0.05):
            sol = solve_ivp(f, (0.0, 1.0), [0.0, a0], method="DOP853", rtol=1e-13, atol=1e-15,
                            events=liftoff)
            psi, a = sol.y_events[0][0]
            want = math.sqrt(a * a * math.cos(psi) ** 2 - 2 * G * a * math.sin(psi) / OMEGA**2)
            assert P(a0)[0] == pytest.approx(want, rel=1e-10)
            assert P.evaluate(a0).flow_time == pytest.approx(sol.t_events[0][0], rel=1e-10)


@pytest.mark.parametrize("eps", [0.01, 0.5, 2.0])
def test_hopper_newton_from_25_percent_off(hopper, eps):
    P = hopper.with_params(eps=eps)
    for guess in (1.25 * K / BETA, 0.75 * K / BETA):
        fp = P.fixed_point(guess)
        assert abs(fp.point[0] - K / BETA) <= 1e-12
        assert 1 <= fp.iterations <= 10
        assert fp.as_dict() == {"a": fp.point[0]}


def test_results_carry_every_field(hopper):
    """Results are built without their dataclass __init__ (speed): every field must be there, which
    dataclasses.replace (it calls __init__ with all current values) checks; the values agree."""
    import dataclasses

    fp = hopper.fixed_point(np.array([0.045]))
    again = dataclasses.replace(fp)
    assert {f.name for f in dataclasses.fields(FixedPoint)} == set(vars(fp))
    assert again.params == fp.params and again.params is not hopper.params and again.status == ReturnMapStatus.OK
    assert (again.coords, again.section, again.on, again.model) == (("a",), "liftoff", "reset", "vertical-hopper")
    res = hopper.evaluate(np.array([0.045]), jacobian=True)
    assert {f.name for f in dataclasses.fields(res)} == set(vars(res))
    assert dataclasses.replace(res).steps == res.steps > 0


def test_hopper_guess_mapping_and_to_dict(hopper):
    fp = hopper.fixed_point({"a": 0.045})
    d = fp.to_dict()
    assert d["fixed_point"]["a"] == pytest.approx(K / BETA, abs=1e-12)
    assert d["eigenvalues"][0][1] == 0.0 and d["stable"] is True
    assert d["jacobian"][0][0] == pytest.approx(hopper_multiplier(2.0), abs=1e-9)
    assert set(d) >= {"model", "params", "fixed_point", "jacobian", "eigenvalues", "spectral_radius",
                      "stable", "flow_time", "iterations", "residual"}


def test_hopper_guard_section_agrees_with_reset_section(hopper):
    """On the liftoff guard (coordinate a, psi solved from gamma = 0) the multiplier is the same."""
    Q = return_map("hopper", section="liftoff")
    assert Q.on == "guard" and Q.coords == ("a",) and Q.eliminated == "psi"
    fp = Q.fixed_point()
    assert abs(fp.point[0] - K / BETA) <= 1e-12
    assert abs(fp.state[0] - math.pi) <= 1e-10
    # conjugate maps have the same multiplier
    assert abs(fp.jacobian[0, 0] - hopper_multiplier(2.0)) <= 1e-9
    a = 0.045
    h = 1e-4 * a
    assert Q.jacobian(a)[0, 0] == pytest.approx((Q(a + h)[0] - Q(a - h)[0]) / (2 * h), abs=1e-7)


def test_hopper_bad_guess_left_the_domain(hopper):
    # a = 0 makes the stance field singular (k/a): the map is undefined there
    with pytest.raises(FixedPointError) as info:
        hopper.fixed_point(0.0)
    assert info.value.reason == "left the domain"
    with pytest.raises(DomainError):
        hopper(0.0)


def test_hopper_time_limit_gives_guard_not_reached():
    P = return_map("hopper", max_time=0.01)  # shorter than one stance (pi/omega = 0.063)
    res = P.evaluate(0.04)
    assert res.status is ReturnMapStatus.GUARD_NOT_REACHED and not res.success
    assert res.flow_time == pytest.approx(0.01)
    assert np.isnan(res.value).all()
    with pytest.raises(SectionNotReachedError):
        P(0.04)
    with pytest.raises(FixedPointError, match="guard not reached") as info:
        P.fixed_point()
    assert info.value.status is ReturnMapStatus.GUARD_NOT_REACHED


def test_hopper_batch_bitwise_equals_point_by_point(hopper):
    rng = np.random.default_rng(4)
    pts = rng.uniform(0.02, 0.06, size=(1000, 1))
    for jac in (False, True):
        b = hopper.batch(pts, jacobian=jac)
        assert b.success and len(b) == 1000
        for q in range(1000):
            r = hopper.evaluate(pts[q], jacobian=jac)
            assert np.array_equal(r.value, b.values[q])
            assert r.flow_time == b.flow_time[q]
            if jac:
                assert np.array_equal(r.jacobian, b.jacobians[q])


def test_hopper_batch_over_parameters(hopper):
    eps = np.array([0.01, 0.5, 2.0])
    b = hopper.batch([K / BETA], params={"eps": eps}, jacobian=True)
    assert b.params.shape == (3, len(b.param_names))
    assert np.allclose(b.values[:, 0], K / BETA, atol=1e-12, rtol=0)
    assert np.allclose(b.jacobians[:, 0, 0], [hopper_multiplier(e) for e in eps], atol=1e-9, rtol=0)
    for q, e in enumerate(eps):
        assert np.array_equal(hopper.with_params(eps=float(e)).evaluate(K / BETA, jacobian=True).jacobian,
                              b.jacobians[q])
    # a failure is reported per point, not raised
    b = hopper.batch([[0.04], [0.0]])
    assert b.status[0] == ReturnMapStatus.OK and ReturnMapStatus(b.status[1]).reason == "left the domain"
    assert list(b.ok) == [True, False]
    assert np.isnan(b.values[1]).all()


def test_hopper_fixed_point_batch(hopper):
    eps = np.array([0.01, 0.5, 2.0, 5.0])
    fb = hopper.fixed_point_batch([1.25 * K / BETA], params={"eps": eps})
    assert fb.ok.all() and len(fb) == 4
    assert np.abs(fb.points[:, 0] - K / BETA).max() <= 1e-12
    assert np.abs(fb.jacobians[:, 0, 0] - [hopper_multiplier(e) for e in eps]).max() <= 1e-9
    for q, e in enumerate(eps):
        fp = hopper.with_params(eps=float(e)).fixed_point(1.25 * K / BETA)
        assert np.array_equal(fp.point, fb.points[q]) and np.array_equal(fp.jacobian, fb.jacobians[q])
        assert fp.iterations == fb.iterations[q] and fp.residual == fb.residual[q]
    fb = hopper.fixed_point_batch([[0.04], [0.0]])
    assert fb.status[0] == ReturnMapStatus.OK and ReturnMapStatus(fb.status[1]).reason == "left the domain"
    assert np.isnan(fb.points[1]).all()


def test_bad_arguments(hopper):
    with pytest.raises(ReturnMapError, match="shape"):
        hopper([0.1, 0.2])
    with pytest.raises(ReturnMapError, match="no guard"):
        return_map("hopper", section="touchdown")
    with pytest.raises(ReturnMapError, match="slow states"):
        return_map("hopper", coords=["psi"])
    with pytest.raises(ReturnMapError, match="all states but one"):
        return_map("hopper", section="liftoff", coords=[])
    with pytest.raises(ReturnMapError, match="on must be"):
        return_map("hopper", on="flow")
    with pytest.raises(hybavg.errors.ParameterError):
        hopper.batch([0.04], params={"nope": 1.0})


@pytest.mark.parametrize("eps", [0.5, 2.0])
def test_physical_hopper_two_modes_same_multiplier(eps):
    """The stance/flight model in (z, zdot) on the touchdown guard: a cycle of two modes, two guards
    (identity resets, different flows, so the saltation matters at both). At touchdown psi = 0 and
    zdot = -omega a (eq. (23) (vhEPcoords)), a linear conjugacy to the phase-energy map: the same
    multiplier, the fixed point zdot* = -omega k/beta, the period pi/omega + 2 omega a*/g."""
    P = return_map("hopper-physical", section="touchdown", params={"eps": eps})
    assert P.coords == ("zdot",) and P.eliminated == "z"
    zs = -OMEGA * K / BETA
    fp = P.fixed_point(1.25 * zs)
    assert abs(fp.point[0] - zs) <= 1e-11
    assert abs(fp.jacobian[0, 0] - hopper_multiplier(eps)) <= 1e-9
    assert fp.flow_time == pytest.approx(math.pi / OMEGA + 2 * OMEGA * K / BETA / G, rel=1e-10)
    assert fp.events == 2
    u = 1.1 * zs
    h = 1e-5
    assert P.jacobian(u)[0, 0] == pytest.approx((P(u + h)[0] - P(u - h)[0]) / (2 * h), abs=1e-7)


# ------------------------------------------------------------------------------------------ Hopf
@pytest.fixture(scope="module")
def hopf() -> ReturnMap:
    """x' = x - w y - x r^2, y' = w x + y - y r^2 (r' = r(1 - r^2), theta' = w) on y = 0, x > 0."""
    system = hybrid_system(
        name="hopf-normal-form", states=["x", "y"], params={"w": 10.0},
        flow={"x": "x - w*y - x*(x**2 + y**2)", "y": "w*x + y - y*(x**2 + y**2)"},
        # rising crossings of y = 0 happen only where y' = w x > 0: the section y = 0, x > 0
        guards=[Guard(name="cross", expr="y", direction="rising", reset={"x": "x", "y": "y"})])
    return return_map(system, section="cross")


def hopf_map(x: float, w: float = 10.0) -> float:
    # r^2(t) = 1 / (1 + (r0^-2 - 1) e^(-2t)) at the return time t = 2 pi / w
    return 1.0 / math.sqrt(1.0 + (x**-2 - 1.0) * math.exp(-4 * math.pi / w))


def test_hopf_map_and_multiplier(hopf):
    assert hopf.coords == ("x",) and hopf.eliminated == "y" and hopf.on == "guard"
    assert abs(hopf(0.5)[0] - hopf_map(0.5)) <= 1e-8
    assert abs(hopf(1.7)[0] - hopf_map(1.7)) <= 1e-8
    assert hopf.evaluate(0.5).flow_time == pytest.approx(2 * math.pi / 10.0, rel=1e-10)
    lam = math.exp(-4 * math.pi / 10.0)
    assert abs(hopf.jacobian(1.0)[0, 0] - lam) <= 1e-8
    # dP/dx elsewhere: (1 + c)^(-3/2) x^-3 E with c = (x^-2 - 1) E
    E = lam
    x = 0.5
    want = (1 + (x**-2 - 1) * E) ** -1.5 * x**-3 * E
    assert abs(hopf.jacobian(x)[0, 0] - want) <= 1e-8
    fp = hopf.fixed_point(0.5)
    assert abs(fp.point[0] - 1.0) <= 1e-12 and abs(fp.eigenvalues[0] - lam) <= 1e-8
    assert fp.flow_time == pytest.approx(2 * math.pi / 10.0, rel=1e-10)


def test_hopf_equilibrium_never_reaches_the_section(hopf):
    # from the origin (an equilibrium on the section) the guard is never crossed: the cycle stops
    # at max_time (or, with the variational equation, when the linearisation at the unstable
    # origin overflows), never hangs
    res = hopf.evaluate(0.0)
    assert res.status is ReturnMapStatus.GUARD_NOT_REACHED and res.flow_time == hopf.max_time
    assert hopf.evaluate(0.0, jacobian=True).status.reason == "guard not reached"
    with pytest.raises(FixedPointError) as info:
        hopf.fixed_point(0.0)
    assert info.value.reason == "guard not reached"
    assert "guess" in str(info.value)


# The paper's Sec. V counterexample is tested in test_return_map_random.py as a member of the n = 1
# family (the same F, guard and R; one compiled model fewer than the built-in 'counterexample').
