"""The model-file writer: loads(dumps(system)) is the same system (expressions, floats, guards, modes)."""

from __future__ import annotations

import hypothesis.strategies as st
from hypothesis import given

import hybavg
from hybavg.model.files import loads
from hybavg.model.writer import dumps, same_system

NAMES = ["x", "y", "p", "q"]
FUNCS = ["sin", "cos", "exp", "sqrt", "abs", "atan", "tanh"]


def _expr(depth: int = 3) -> st.SearchStrategy[str]:
    leaf = st.one_of(st.sampled_from(NAMES + ["pi"]), st.integers(-9, 9).map(str),
                     st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, width=64).map(repr))
    if depth == 0:
        return leaf
    sub = _expr(depth - 1)
    return st.one_of(
        leaf,
        st.tuples(sub, st.sampled_from(["+", "-", "*", "/", "**"]), sub).map(lambda t: f"({t[0]}) {t[1]} ({t[2]})"),
        st.tuples(st.sampled_from(FUNCS), sub).map(lambda t: f"{t[0]}({t[1]})"),
        sub.map(lambda e: f"-({e})"),
    )


@given(flow=st.tuples(_expr(), _expr()), guard=_expr(), reset=st.tuples(_expr(2), _expr(2)),
       p=st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False), q=st.floats(1e-300, 1e300),
       direction=st.sampled_from(["rising", "falling", "either"]), where=st.booleans(), multi=st.booleans())
def test_round_trip_random_systems(flow, guard, reset, p, q, direction, where, multi):
    g = {"name": "hit", "expr": guard, "direction": direction, "reset": {"x": reset[0], "y": reset[1]},
         "where": ["x > p"] if where else []}
    common = {"name": "random", "states": ["x", "y"], "params": {"p": p, "q": q}, "description": 'a "quoted" \\ text'}
    if multi:
        system = hybavg.hybrid_system(**common, modes=[
            {"name": "one", "flow": {"x": flow[0], "y": flow[1]}, "guards": [{**g, "target": "two"}]},
            {"name": "two", "flow": {"x": flow[1], "y": flow[0]},
             "guards": [{"name": "back", "expr": "y", "direction": "rising", "reset": {"x": "x", "y": "y"},
                         "target": "one"}]}])
    else:
        system = hybavg.hybrid_system(**common, flow={"x": flow[0], "y": flow[1]}, guards=[g],
                                      definitions={"d": "x*q"})
    back = loads(dumps(system))
    assert same_system(back, system)
    assert back.params["p"] == p and back.params["q"] == q
    assert same_system(loads(dumps(back)), system)


def test_averaging_data_and_empty_guard_list_round_trip():
    system = hybavg.hybrid_system(
        name="osc", states=["psi", "r"], params={"eps": 0.1}, flow={"psi": "1", "r": "eps*r*(1 - r**2)"},
        averaging={"phase": "psi", "slow": ["r"], "eps": "eps", "fixed_point": {"psi": "2*pi", "r": "1"}})
    text = dumps(system)
    assert 'phase = "psi"' in text and "fixed_point = { psi = \"2*pi\", r = \"1\" }" in text
    assert same_system(loads(text), system)
