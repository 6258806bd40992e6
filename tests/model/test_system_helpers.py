"""The model layer's helpers that every later layer shares: the ``where`` margin, the parameter
substitution, and the averaging data's x* evaluated at the parameters."""

import math

import pytest
import sympy as sp

from hybavg import load_model
from hybavg.errors import ModelError
from hybavg.model import hybrid_system
from hybavg.model.system import where_margin

x, y = sp.symbols("x y")


@pytest.mark.parametrize(("rel", "margin"), [
    (x > y, x - y), (x < y, y - x), (sp.StrictGreaterThan(0, x), -x), (sp.StrictLessThan(0, x), x),
    (sp.cos(x) > sp.Rational(1, 2), sp.cos(x) - sp.Rational(1, 2)),
])
def test_where_margin_is_positive_exactly_inside(rel, margin):
    assert sp.simplify(where_margin(rel) - margin) == 0
    for xv, yv in [(0.3, 0.1), (-2.0, 1.0), (1.0, 1.0 + 1e-9)]:
        inside = bool(rel.subs({x: xv, y: yv}))
        assert (float(where_margin(rel).subs({x: xv, y: yv})) > 0) is inside


def _two_state(**params):
    return hybrid_system(
        name="t", states=["psi", "a"], params={"eps": 0.1, "k": 2.0, "beta": 8.0, **params},
        flow={"psi": "1", "a": "eps*(k - beta*a)"},
        guards=[{"name": "g", "expr": "psi - 2*pi", "direction": "rising", "reset": {"psi": "0", "a": "a"}}],
        averaging={"phase": "psi", "slow": ["a"], "eps": "eps",
                   "fixed_point": {"psi": "2*pi*(1 + eps)", "a": "k/beta"}})


def test_param_subs_values_exclusion_and_eps_zero():
    s = _two_state()
    subs = s.param_subs()
    assert {str(k): float(v) for k, v in subs.items()} == {"eps": 0.1, "k": 2.0, "beta": 8.0}
    assert all(isinstance(v, sp.Float) and v._prec >= 53 for v in subs.values())  # 17 digits, not 15
    assert float(subs[s.symbol("eps")]) == 0.1  # the same double back
    assert s.symbol("k") not in s.param_subs(exclude=("k",))
    assert s.param_subs(eps_zero=True)[s.symbol("eps")] == 0


def test_fixed_point_value_at_the_parameters_and_at_eps_zero():
    s = _two_state()
    assert s.fixed_point_expr("a") == s.symbol("k") / s.symbol("beta")
    assert s.fixed_point_value("a") == 0.25
    assert s.fixed_point_value("psi") == pytest.approx(2 * math.pi * 1.1, rel=1e-15)
    assert s.fixed_point_value("psi", eps_zero=True) == 2 * math.pi
    hop = load_model("hopper")
    assert hop.fixed_point_value("a") == pytest.approx(hop.params["k"] / hop.params["beta"], rel=1e-15)


def test_helpers_refuse_a_model_without_averaging_data():
    s = hybrid_system(name="plain", states=["x"], params={"c": 1.0}, flow={"x": "-c*x"})
    with pytest.raises(ModelError, match="no averaging data"):
        s.fixed_point_value("x")
    with pytest.raises(ModelError, match="no averaging data"):
        s.param_subs(eps_zero=True)
