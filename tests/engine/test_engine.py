"""Tests of the compiled engine (hybavg._engine) on hand-written model functions.

Every model here is built by tests/engine/_kernel_harness.py (C functions of the kernel contract, as the
code generator writes them), compiled once and disk-cached.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.stats import linregress

from hybavg._engine import kernels as K
from hybavg._engine import tableaus as T
from hybavg.simulate import SimulationStatus, simulate

from ._kernel_harness import GuardSpec, ModeSpec, harness_model

IDENT2 = ["x[0]", "x[1]"]


# ----------------------------------------------------------------------------------- models
# One harness model with many modes (each mode is one test system), so the suite compiles the
# engine once. States (x, y); parameters c, s, a, b.
OSC = (["x[1]", "-x[0]"], [["0.0", "1.0"], ["-1.0", "0.0"]])


def _level(direction, name):
    return GuardSpec(expr="x[0] - p[0]", grad=["1.0", "0.0"], reset=IDENT2, direction=direction, name=name)


@pytest.fixture(scope="session")
def eng():
    modes = [
        # x'' = -x with guard x - c: either / none / rising / falling
        ModeSpec(*OSC, guards=[_level(0, "level")], name="osc"),
        ModeSpec(*OSC, name="free"),
        ModeSpec(*OSC, guards=[_level(1, "rise")], name="r"),
        ModeSpec(*OSC, guards=[_level(-1, "fall")], name="f"),
        # x' = 1, y' = 3x^2 + 12x - 4, i.e. y = (x+6)(x+2)(x-2) from (-8, -120); guard s*y, either
        ModeSpec(flow=["1.0", "3.0*x[0]**2 + 12.0*x[0] - 4.0"],
                 jac=[["0.0", "0.0"], ["6.0*x[0] + 12.0", "0.0"]],
                 guards=[GuardSpec(expr="p[1]*x[1]", grad=["0.0", "p[1]"], reset=IDENT2, direction=0,
                                   name="y0")], name="cubic"),
        # x' = 1 with two rising guards x - a (listed first) and x - b
        ModeSpec(flow=["1.0", "0.0"], jac=[["0.0", "0.0"], ["0.0", "0.0"]],
                 guards=[GuardSpec(expr="x[0] - p[2]", grad=["1.0", "0.0"], reset=IDENT2, direction=1,
                                   name="A"),
                         GuardSpec(expr="x[0] - p[3]", grad=["1.0", "0.0"], reset=IDENT2, direction=1,
                                   name="B")], name="line2"),
        # x' = 1, y' = 0; guard s*tan(x) (either): a pole at pi/2, a root at pi; guard y (stays 0)
        ModeSpec(flow=["1.0", "0.0"], jac=[["0.0", "0.0"], ["0.0", "0.0"]],
                 guards=[GuardSpec(expr="p[1]*math.tan(x[0])", grad=["p[1]/math.cos(x[0])**2", "0.0"],
                                   reset=IDENT2, direction=0, name="tan"),
                         GuardSpec(expr="x[1]", grad=["0.0", "1.0"], reset=IDENT2, direction=0,
                                   name="flat")], name="tan"),
        # x' = (1, 1); guard x - c rising; reset (0, y)
        ModeSpec(flow=["1.0", "1.0"], jac=[["0.0", "0.0"], ["0.0", "0.0"]],
                 guards=[GuardSpec(expr="x[0] - p[0]", grad=["1.0", "0.0"], reset=["0.0", "x[1]"],
                                   reset_jac=[["0.0", "0.0"], ["0.0", "1.0"]], direction=1, name="plane")],
                 name="plane"),
        # x' = 1, y' = 0; guard s*(sin(x) - c), either: narrow windows at every peak when c ~ 1
        ModeSpec(flow=["1.0", "0.0"], jac=[["0.0", "0.0"], ["0.0", "0.0"]],
                 guards=[GuardSpec(expr="p[1]*(math.sin(x[0]) - p[0])", grad=["p[1]*math.cos(x[0])", "0.0"],
                                   reset=IDENT2, direction=0, name="sine")], name="sine"),
    ]
    for i, md in enumerate(modes):
        for g in md.guards:
            g.to = i
    return harness_model(2, {"c": 1.0, "s": 1.0, "a": 0.5, "b": 0.5000001}, modes, ("x", "y"))


def _mode(model, name):
    return model.mode_names.index(name)


# ----------------------------------------------------------------------------------- tableaux
def test_dop853_tableau_matches_published_coefficients():
    from scipy.integrate._ivp import dop853_coefficients as ref

    np.testing.assert_array_equal(T._D8_C, ref.C)
    np.testing.assert_array_equal(T._D8_A, ref.A)
    np.testing.assert_array_equal(T._D8_E3, ref.E3)
    np.testing.assert_array_equal(T._D8_E5, ref.E5)
    np.testing.assert_array_equal(T._D8_D, ref.D)


@pytest.mark.parametrize("A, C, ns", [(T._D8_A, T._D8_C, 16), (T._D5_A, T._D5_C, 7)])
def test_row_sums_equal_nodes(A, C, ns):
    np.testing.assert_allclose(A[:ns, :ns].sum(axis=1), C[:ns], atol=1e-14)


def test_weights_and_error_estimators_are_consistent():
    assert abs(T._D8_B.sum() - 1.0) < 1e-14
    assert abs(T._D5_B.sum() - 1.0) < 1e-15
    # error estimators are differences of two consistent weight sets: they sum to 0
    assert abs(T._D5_E.sum()) < 1e-16
    assert abs(T._D8_E5.sum()) < 1e-14
    assert abs(T._D8_E3.sum()) < 1e-14
    # order conditions sum b_i c_i^(q-1) = 1/q for the 8th-order weights (q <= 8)
    for q in range(1, 9):
        assert abs(np.dot(T._D8_B, T._D8_C[:12] ** (q - 1)) - 1.0 / q) < 1e-13
    for q in range(1, 6):
        assert abs(np.dot(T._D5_B, T._D5_C[:6] ** (q - 1)) - 1.0 / q) < 1e-15


def test_rk45_dense_output_equals_scipy_interpolant():
    """Hairer's contd5 form equals scipy's RK45 P-matrix interpolant on random stage data."""
    from scipy.integrate._ivp.rk import RK45

    rng = np.random.default_rng(1)
    Kst = rng.normal(size=(7, 3))
    h = 0.3
    y0 = rng.normal(size=3)
    y1 = y0 + h * (T._D5_B @ Kst[:6])
    dy = y1 - y0
    bspl = h * Kst[0] - dy
    F = np.array([dy, bspl, dy - h * Kst[6] - bspl, h * (T._D5_DENSE @ Kst)])
    for th in (0.0, 0.17, 0.5, 0.83, 1.0):
        acc = np.zeros(3)
        for r in range(3, -1, -1):
            acc = (acc + F[r]) * (th if r % 2 == 0 else 1 - th)
        ours = y0 + acc
        ref = y0 + h * Kst.T @ (RK45.P @ th ** np.arange(1, 5))
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-14)


# ----------------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("method, order", [("DOP853", 8), ("RK45", 5)])
def test_convergence_order(eng, method, order):
    """Fixed steps (huge tolerances, max_step = h): the global error slope is the method's order."""
    T = 8.0
    hs, errs = [], []
    ns = (8, 16, 32) if order == 8 else (32, 64, 128, 256)   # h = T/n exact in binary
    for n in ns:
        h = T / n
        tr = simulate(eng, [1.0, 0.0], mode="free", t_max=T, rtol=1e6, atol=1e6, max_step=h,
                      first_step=h, method=method)
        assert tr.n_steps == n
        err = abs(tr.x_final[0] - math.cos(T)) + abs(tr.x_final[1] + math.sin(T))
        print(method, n, err)
        hs.append(h)
        errs.append(err)
    slope = linregress(np.log(hs), np.log(errs)).slope
    assert abs(slope - order) < 0.5, (slope, errs)


@pytest.mark.parametrize("rtol", [1e-6, 1e-9, 1e-12])
def test_same_steps_as_scipy_dop853(eng, rtol):
    atol = rtol * 1e-3
    T = 20.0
    tr = simulate(eng, [1.0, 0.0], mode="free", t_max=T, rtol=rtol, atol=atol)
    ref = solve_ivp(lambda t, y: [y[1], -y[0]], (0, T), [1.0, 0.0], method="DOP853", rtol=rtol, atol=atol)
    assert tr.n_steps == len(ref.t) - 1
    assert tr.n_rejected == 0 or tr.n_steps > 0
    np.testing.assert_allclose(tr.x_final, ref.y[:, -1], rtol=0, atol=1e-12)
    assert abs(tr.x_final[0] - math.cos(T)) < 50 * rtol


def test_dense_samples_are_accurate(eng):
    tr = simulate(eng, [1.0, 0.0], mode="free", t_max=20.0, rtol=1e-10, atol=1e-13, samples_per_step=8)
    err = np.max(np.abs(tr.x[:, 0] - np.cos(tr.t)))
    assert err < 1e-8
    assert len(tr.t) == 8 * tr.n_steps + 1


def test_variational_equation_is_the_rotation(eng):
    W, GW, gg, info = K.make_workspace(eng.md, 2)
    W[K._Y, :2] = [1.0, 0.0]
    W[K._Y, 2:] = [1.0, 0.0, 0.0, 1.0]
    p = eng.params_array()
    code = K.segment(eng.md, _mode(eng, "free"), 0.0, 3.0, p, 1e-11, 1e-13, np.inf, 0.0, 0, 2, 4, 10000, 2,
                     W, GW, gg, info, np.empty(0), np.empty((0, 2)))
    assert code == K.SEG_T_END
    X = W[K._Y, 2:].reshape(2, 2).T  # stored column by column
    c, s = math.cos(3.0), math.sin(3.0)
    np.testing.assert_allclose(X, [[c, s], [-s, c]], atol=1e-10)
    # one column only (what a return map with one section coordinate carries): the first column
    W, GW, gg, info = K.make_workspace(eng.md, 1)
    W[K._Y, :] = [1.0, 0.0, 1.0, 0.0]
    code = K.segment(eng.md, _mode(eng, "free"), 0.0, 3.0, p, 1e-11, 1e-13, np.inf, 0.0, 0, 1, 4, 10000, 2,
                     W, GW, gg, info, np.empty(0), np.empty((0, 2)))
    assert code == K.SEG_T_END
    np.testing.assert_allclose(W[K._Y, 2:], [c, -s], atol=1e-10)


def test_saltation_jacobian_of_a_linear_flow_through_a_plane(eng):
    """x' = (1, 1), guard x - 1, reset R(x) = (0, y): the map (x0, y0) -> y at x = 1 is y0 + 1 - x0."""
    out = np.zeros((2, 2))
    g = eng.guard_names.index("plane")
    denom = K.saltation_jacobian(eng.md, _mode(eng, "plane"), g, np.array([1.0, 0.5]), np.eye(2),
                                 eng.params_array(), out)
    assert denom == 1.0
    np.testing.assert_allclose(out, [[0.0, 0.0], [-1.0, 1.0]], atol=1e-15)


# ----------------------------------------------------------------------------------- events
def test_cubic_three_roots_default_settings(eng):
    tr = simulate(eng, {"x": -8.0, "y": -120.0}, mode="cubic", t_max=20.0)
    xs = [e.x_minus[0] for e in tr.events]
    np.testing.assert_allclose(xs, [-6.0, -2.0, 2.0], atol=1e-10)
    np.testing.assert_allclose(tr.event_times, [2.0, 6.0, 10.0], atol=1e-10)
    assert tr.status is SimulationStatus.T_MAX


@pytest.mark.parametrize("scale", [1e-8, 1e8])
def test_guard_rescaling_leaves_event_times(eng, scale):
    ref = simulate(eng, {"x": -8.0, "y": -120.0}, mode="cubic", t_max=20.0)
    tr = simulate(eng, {"x": -8.0, "y": -120.0}, mode="cubic", t_max=20.0, params={"s": scale})
    assert tr.n_events == ref.n_events == 3
    np.testing.assert_allclose(tr.event_times, ref.event_times, rtol=0, atol=1e-10)


def test_near_grazing_pair_both_found(eng):
    c = 1.0 - 1e-6
    tr = simulate(eng, {"x": -1.0, "y": 0.0}, mode="osc", t_max=5.0, params={"c": c})
    d = math.acos(c)
    np.testing.assert_allclose(tr.event_times, [math.pi - d, math.pi + d], atol=1e-9)
    assert tr.status is SimulationStatus.T_MAX


def test_exact_touch_is_grazing(eng):
    tr = simulate(eng, {"x": -1.0, "y": 0.0}, mode="osc", t_max=5.0, params={"c": 1.0})
    assert tr.status is SimulationStatus.GRAZING
    assert tr.n_events == 0
    assert abs(tr.t_final - math.pi) < 1e-4
    assert tr.grazing_guard == "level"
    assert "grazing" in tr.message


def test_start_on_guard_moving_away(eng):
    # x = 0, v = 1 sits on the guard x - 0 (either); the next crossing is at t = pi
    tr = simulate(eng, {"x": 0.0, "y": 1.0}, mode="osc", t_max=4.0, params={"c": 0.0})
    np.testing.assert_allclose(tr.event_times, [math.pi], atol=1e-10)


def test_direction_is_respected(eng):
    # x = -cos t crosses 0.5 rising at acos(-0.5) = 2pi/3 and falling at 4pi/3
    tr = simulate(eng, {"x": -1.0, "y": 0.0}, mode="r", t_max=3.0, params={"c": 0.5})
    np.testing.assert_allclose(tr.event_times, [2 * math.pi / 3], atol=1e-10)
    tr = simulate(eng, {"x": -1.0, "y": 0.0}, mode="f", t_max=5.0, params={"c": 0.5})
    np.testing.assert_allclose(tr.event_times, [4 * math.pi / 3], atol=1e-10)
    # identity resets on the guard just crossed never fire again: every crossing exactly once
    tr = simulate(eng, {"x": -1.0, "y": 0.0}, mode="osc", t_max=4 * math.pi, params={"c": 0.5})
    k = np.arange(4)
    want = np.sort(np.concatenate([2 * math.pi / 3 + 2 * math.pi * k, 4 * math.pi / 3 + 2 * math.pi * k]))
    np.testing.assert_allclose(tr.event_times, want[want < 4 * math.pi], atol=1e-10)


@pytest.mark.parametrize("a, b", [(0.5, 0.5000001), (0.5000001, 0.5)])
def test_earliest_of_two_guards_in_one_forced_step_wins(eng, a, b):
    tr = simulate(eng, [0.0, 0.0], mode="line2", t_max=2.0, params={"a": a, "b": b}, first_step=1.0, max_events=1)
    assert tr.n_steps == 1
    assert tr.events[0].guard == ("A" if a < b else "B")
    assert abs(tr.events[0].t - 0.5) < 1e-15


def test_equal_times_lowest_index_wins(eng):
    tr = simulate(eng, [0.0, 0.0], mode="line2", t_max=2.0, params={"a": 0.5, "b": 0.5}, first_step=1.0, max_events=1)
    assert tr.events[0].guard == "A"


def test_pole_is_not_an_event(eng):
    for s in (1.0, 1e-8, 1e8):
        tr = simulate(eng, {"x": 0.1, "y": 0.0}, mode="tan", t_max=3.5, params={"s": s}, max_events=1)
        assert tr.n_events == 1
        assert tr.events[0].guard == "tan"
        assert abs(tr.events[0].t - (math.pi - 0.1)) < 1e-10


def test_guard_that_stays_zero_never_fires(eng):
    tr = simulate(eng, {"x": 3.2, "y": 0.0}, mode="tan", t_max=1.0)   # tan has no zero in (3.2, 4.2)
    assert tr.n_events == 0
    assert tr.status is SimulationStatus.T_MAX


def test_linear_flow_step_growth_does_not_skip_guards(eng):
    # tenfold step growth on an exactly integrated flow: the guard cap keeps the crossing
    tr = simulate(eng, [0.0, 0.0], mode="line2", t_max=1e6, params={"a": 5e5, "b": 7e5}, max_events=5)
    np.testing.assert_allclose(tr.event_times, [5e5, 7e5], rtol=4e-15)


# ----------------------------------------------------------------------------------- properties
@given(c=st.floats(-0.95, 0.95), rtol_exp=st.integers(6, 12))
def test_every_level_crossing_found_once(eng, c, rtol_exp):
    """x = -cos t crosses c at t1 = acos(-c) and 2 pi - t1 in each period: all of them, once each."""
    rtol = 10.0 ** -rtol_exp
    tr = simulate(eng, {"x": -1.0, "y": 0.0}, mode="osc", t_max=3 * math.pi, params={"c": c},
                  rtol=rtol, atol=rtol * 1e-3)
    t1 = math.acos(-c)
    want = np.array([t1, 2 * math.pi - t1, 2 * math.pi + t1])
    assert tr.n_events == 3
    np.testing.assert_allclose(tr.event_times, want, atol=max(1e3 * rtol, 1e-10))
    for e in tr.events:   # x_minus is on the guard to rounding and integration error
        assert abs(e.x_minus[0] - c) <= max(1e3 * rtol, 1e-10)


@given(k=st.integers(-12, 12))
def test_guard_scale_never_matters(eng, k):
    ref = simulate(eng, {"x": -8.0, "y": -120.0}, mode="cubic", t_max=20.0)
    tr = simulate(eng, {"x": -8.0, "y": -120.0}, mode="cubic", t_max=20.0, params={"s": 10.0 ** k})
    assert tr.n_events == 3
    np.testing.assert_allclose(tr.event_times, ref.event_times, rtol=0, atol=1e-10)


@given(d=st.floats(1e-6, 1e-2), rtol_exp=st.integers(9, 12), sign=st.sampled_from([1.0, -1.0]))
def test_near_grazing_pairs_always_found(eng, d, rtol_exp, sign):
    """Levels within d of the extremes +-1 (excursion d >> integration tolerance): both crossings."""
    rtol = 10.0 ** -rtol_exp
    c = sign * (1.0 - d)
    tr = simulate(eng, {"x": -1.0, "y": 0.0}, mode="osc", t_max=2 * math.pi + 1.0, params={"c": c},
                  rtol=rtol, atol=rtol * 1e-3)
    t1 = math.acos(-c)
    if sign > 0:    # the pair around pi
        want = [t1, 2 * math.pi - t1]
    else:           # up at t1 (just after the start at x = -1), the pair around 2 pi
        want = [t1, 2 * math.pi - t1, 2 * math.pi + t1]
    assert tr.status is SimulationStatus.T_MAX, tr.message
    np.testing.assert_allclose(tr.event_times, want, atol=1e-7)


@given(c=st.floats(-0.99999, 0.99999), k=st.integers(-8, 8), x0=st.floats(-3.2, 3.2),
       rtol_exp=st.integers(6, 12))
def test_periodic_guard_on_an_exact_flow(eng, c, k, x0, rtol_exp):
    """x' = 1 is integrated exactly (the step would grow tenfold per step); guard sin(x) - c has
    crossings in windows as narrow as 0.009 at every period: all found, in order, none twice,
    from any start (also at an inflection point, where curvature estimates vanish)."""
    rtol = 10.0 ** -rtol_exp
    tr = simulate(eng, {"x": x0, "y": 0.0}, mode="sine", t_max=40.0, params={"c": c, "s": 10.0 ** k},
                  rtol=rtol, atol=rtol * 1e-3)
    a = math.asin(c)
    n = np.arange(-2, 9)
    roots = np.sort(np.concatenate([a + 2 * math.pi * n, math.pi - a + 2 * math.pi * n])) - x0
    want = roots[(roots > 0) & (roots < 40.0)]
    assert tr.status is SimulationStatus.T_MAX, tr.message
    np.testing.assert_allclose(tr.event_times, want, atol=1e-8)
