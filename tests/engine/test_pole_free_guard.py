"""The pole-free multiple of a guard with trigonometric poles (hybavg._pole_free): when it is used,
what it is, that it has the guard's sign on the guard's region, and that the engine's events with it
are the guard's events (against closed forms and against the engine's own pole handling)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

import hybavg
from hybavg._codegen import generate_source
from hybavg._pole_free import pole_free_guard
from hybavg.model.files import builtin_text, loads
from hybavg.simulate import SimulationStatus

from ._event_models import POLE_INSIDE, line_guard

x, y = sp.symbols("x_0 x_1", real=True)
XS = (x, y)
c = sp.Symbol("p_0", real=True)


def _margins(*rels: sp.Basic) -> list[sp.Basic]:
    """Margins rhs - lhs (or lhs - rhs) of strict inequalities, as hybavg.model.system.where_margin."""
    return [r.lhs - r.rhs if isinstance(r, sp.StrictGreaterThan) else r.rhs - r.lhs for r in rels]


def test_the_hoppers_guard_becomes_minus_cos_psi_times_gamma() -> None:
    """eq. (29) (vertHopGuard): omega tan psi - eps (k/a - beta) on pi/2 < psi < 3 pi/2, where cos psi < 0:
    gamma_e = -cos(psi) gamma = -(omega sin psi - eps (k/a - beta) cos psi)."""
    om, eps, k, beta = sp.symbols("p_0 p_1 p_2 p_3", real=True)
    gamma = om * sp.tan(x) - eps * (k / y - beta)
    got = pole_free_guard(gamma, _margins(x > sp.pi / 2, x < 3 * sp.pi / 2), XS)
    assert got is not None
    gamma_e, P = got
    assert P == sp.cos(x)
    assert sp.simplify(gamma_e - (-sp.cos(x) * gamma)) == 0
    assert not gamma_e.atoms(sp.tan) and not any(p.base == sp.cos(x) and p.exp < 0 for p in gamma_e.atoms(sp.Pow))


@pytest.mark.parametrize(("gamma", "rels", "P", "s"), [
    (sp.cot(x) - sp.Rational(1, 2), (x > 0, x < sp.pi), sp.sin(x), 1),
    (sp.sec(x) ** 2 - 2, (x > -1, x < 1), sp.cos(x) ** 2, 1),
    (sp.tan(2 * x + 1) - 3, (x > sp.pi / 4 - sp.Rational(1, 2), x < 3 * sp.pi / 4 - sp.Rational(1, 2)),
     sp.cos(2 * x + 1), -1),
    (sp.csc(x) + 4, (x > sp.pi, x < 2 * sp.pi), sp.sin(x), -1),
    (sp.tan(x) + sp.tan(y) - 1, (x > sp.pi / 2, x < sp.pi, y > -1, y < 1), sp.cos(x) * sp.cos(y), -1),
    # a margin of another form (x y > 0) narrows the region and is not needed for the interval
    (sp.tan(x) - y, (x > -1, x < 1, x * y > 0), sp.cos(x), 1),
])
def test_other_poles_and_their_signs(gamma: sp.Basic, rels: tuple, P: sp.Basic, s: int) -> None:
    got = pole_free_guard(gamma, _margins(*rels), XS)
    assert got is not None
    gamma_e, P_got = got
    assert sp.simplify(P_got - P) == 0
    assert sp.simplify(gamma_e - s * P * gamma) == 0


@pytest.mark.parametrize(("gamma", "rels"), [
    (x - 1, (x > 0, x < 2)),                                    # no pole at all
    (sp.tan(x) - 1, ()),                                        # no region: its poles are in the domain
    (sp.tan(x) - 1, (x > 0,)),                                  # a region bounded on one side only
    (sp.tan(x) - 1, (x > 0, x < 2)),                            # a pole (pi/2) inside the region
    (sp.cot(x) - 1, (x > -1, x < 1)),                           # a pole (0) inside the region
    (sp.tan(x) - 1, (x > 0, x < c)),                            # a bound with a parameter
    (sp.tan(c * x) - 1, (x > 0, x < 1)),                        # an argument with a parameter
    (sp.tan(x ** 2) - 1, (x > 0, x < 1)),                       # an argument not affine in the state
    (sp.tan(x * y) - 1, (x > 0, x < 1, y > 0, y < 1)),          # an argument of two states
    (sp.sqrt(sp.tan(x)) - 1, (x > 0, x < 1)),                   # a pole inside another function
    (sp.tan(x) - 1, (y > 0, y < 1)),                            # the region bounds another state
])
def test_left_as_it_is(gamma: sp.Basic, rels: tuple) -> None:
    assert pole_free_guard(gamma, _margins(*rels), XS) is None


def test_the_sign_is_the_guards_on_the_region() -> None:
    """At 2000 random points of the hopper's region (and a = 0.001 .. 1): sign(gamma_e) = sign(gamma)."""
    om, eps, k, beta = 50.0, 2.0, 0.4, 10.0
    gamma_s = om * sp.tan(x) - eps * (k / y - beta)
    gamma_e, _ = pole_free_guard(gamma_s, _margins(x > sp.pi / 2, x < 3 * sp.pi / 2), XS)
    f, fe = sp.lambdify(XS, gamma_s, "numpy"), sp.lambdify(XS, gamma_e, "numpy")
    rng = np.random.default_rng(20261225)
    psi = rng.uniform(math.pi / 2, 3 * math.pi / 2, 2000)[1:]
    a = 10.0 ** rng.uniform(-3, 0, psi.size)
    assert np.array_equal(np.sign(f(psi, a)), np.sign(fe(psi, a)))


def _guard_text(system: hybavg.HybridSystem) -> str:
    src = generate_source(system)
    return src[src.index("def guard("):src.index("def guard_grad(")]


def test_the_builtin_hopper_searches_the_pole_free_multiple() -> None:
    """The built-in's guard is searched without tan; with a region that holds a pole (psi > 0.5) the
    engine gets the tan guard as written (and its own pole handling)."""
    text = builtin_text("hopper")
    assert "math.tan" not in _guard_text(loads(text))
    wide = text.replace(*POLE_INSIDE)
    assert wide != text
    assert "math.tan" in _guard_text(loads(wide))


TAN_ROOT = math.pi + math.atan(0.5)   # the root of tan x - 1/2 on (pi/2, 3 pi/2)


@pytest.mark.parametrize(("direction", "where", "x0", "roots"), [
    ("rising", ("x > pi/2", "x < 3*pi/2"), 0.0, [TAN_ROOT]),            # cos < 0 on the region: s = -1
    ("falling", ("x > pi/2", "x < 3*pi/2"), 0.0, []),                   # tan only rises on its branch
    ("either", ("x > pi/2", "x < 3*pi/2"), 0.0, [TAN_ROOT]),
    ("rising", ("x > -pi/2", "x < pi/2"), -1.0, [math.atan(0.5)]),      # cos > 0 on the region: s = +1
    ("rising", ("x > 0.5", "x < 3*pi/2"), 0.0, [TAN_ROOT]),             # a pole inside: tan as written
])
def test_events_on_a_line(direction: str, where: tuple[str, ...], x0: float, roots: list[float]) -> None:
    """x' = 1 through the guard tan(x) - 1/2 restricted to a branch: the events are tan's roots on
    the branch in the guard's direction, whether the engine searches the pole-free multiple or tan."""
    model = line_guard("tan(x) - 0.5", direction, where)
    assert ("math.tan" in _guard_text(model)) == (where[0] == "x > 0.5")
    tr = hybavg.simulate(model, {"x": x0, "y": 0.0}, t_max=4.5 - x0, rtol=1e-11, atol=1e-14)
    assert tr.status is SimulationStatus.T_MAX, tr.message
    np.testing.assert_allclose(tr.event_times, np.array(roots) - x0, rtol=0, atol=1e-10)


def test_hopper_liftoffs_agree_with_the_engines_pole_handling() -> None:
    """Over a 6 x 6 grid of (k, beta) the built-in hopper (pole-free multiple) and the same guard with a
    pole inside its region (tan as written, the engine's pole handling) lift off at the same state, and
    their return maps agree to the tolerance."""
    text = builtin_text("hopper")
    free, tan = loads(text), loads(text.replace(*POLE_INSIDE))
    opts = {"rtol": 1e-11, "atol": 1e-13, "max_step": 0.02}
    for k in np.linspace(0.2, 0.8, 6):
        for beta in np.linspace(5.0, 20.0, 6):
            runs = [hybavg.simulate(m, {"psi": 0.0, "a": 1.25 * k / beta}, params={"k": k, "beta": beta},
                                    max_events=1, t_max=1.0, **opts) for m in (free, tan)]
            assert all(r.status is SimulationStatus.MAX_EVENTS for r in runs)
            np.testing.assert_allclose(runs[0].events[0].x_minus, runs[1].events[0].x_minus, rtol=0, atol=1e-10)
            assert runs[0].events[0].t == pytest.approx(runs[1].events[0].t, rel=1e-10)
    Pf, Pt = (hybavg.return_map(m, **opts) for m in (free, tan))
    a = np.linspace(0.03, 0.06, 7)
    bf, bt = Pf.batch(a[:, None], jacobian=True), Pt.batch(a[:, None], jacobian=True)
    np.testing.assert_allclose(bf.values, bt.values, rtol=1e-10, atol=0)
    np.testing.assert_allclose(bf.jacobians, bt.jacobians, rtol=1e-8, atol=0)
