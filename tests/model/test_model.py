"""HybridSystem construction, validation errors and model files."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import sympy as sp

import hybavg
from hybavg import Guard, Mode, hybrid_system, load_model
from hybavg.errors import (
    DefinitionError,
    DirectionError,
    FixedPointSpecError,
    ModeError,
    ModelError,
    ModelFileError,
    ModelSyntaxError,
    ParameterError,
    UnknownModelError,
    UnknownSymbolError,
)
from hybavg.model.files import loads
from hybavg.model.system import FlowComponentError, ResetComponentError

HOPPER_TOML = '''\
name = "vertical-hopper"
[state]
phase = "psi"
slow = ["a"]
[parameters]
omega = 50.0
k = 0.4
beta = 10.0
g = 9.81
eps = 2.0
[averaging]
eps = "eps"
fixed_point = { psi = "pi", a = "k/beta" }
[definitions]
v = "omega*(a*beta - k)*cos(psi)"
[flow]
psi = "omega + eps*v*sin(psi)/(omega*a)"
a = "-eps*v*cos(psi)/omega"
[[guards]]
name = "liftoff"
expr = "omega*tan(psi) - eps*(k/a - beta)"
direction = "rising"
where = ["psi > pi/2", "psi < 3*pi/2"]
[guards.reset]
psi = "0"
a = "sqrt(a**2*cos(psi)**2 - 2*g*a*sin(psi)/omega**2)"
'''

BALL_TOML = '''\
name = "ball"
[state]
names = ["h", "v"]
[parameters]
g = 9.81
e = 0.8
[flow]
h = "v"
v = "-g"
[[guards]]
name = "impact"
expr = "h"
direction = "falling"
[guards.reset]
h = "0"
v = "-e*v"
'''


def ball(**kw: object) -> hybavg.HybridSystem:
    spec: dict[str, object] = dict(
        name="ball", states=["h", "v"], params={"g": 9.81, "e": 0.8},
        flow={"h": "v", "v": "-g"},
        guards=[Guard(name="impact", expr="h", direction="falling", reset={"h": "0", "v": "-e*v"})],
    )
    spec.update(kw)
    return hybrid_system(**spec)  # type: ignore[arg-type]


def test_contract_file_loads_exactly(tmp_path: Path) -> None:
    path = tmp_path / "hopper.toml"
    path.write_text(HOPPER_TOML)
    h = load_model(path)
    psi, a = h.state_symbols
    omega, k, beta, g, eps = h.param_symbols
    assert h.name == "vertical-hopper"
    assert h.states == ("psi", "a")
    assert dict(h.params) == {"omega": 50.0, "k": 0.4, "beta": 10.0, "g": 9.81, "eps": 2.0}
    assert h.averaging is not None
    assert h.averaging.phase == "psi" and h.averaging.slow == ("a",) and h.averaging.eps == "eps"
    assert h.averaging.fixed_point["psi"] == sp.pi
    assert sp.simplify(h.averaging.fixed_point["a"] - k / beta) == 0
    v = omega * (a * beta - k) * sp.cos(psi)
    F = h.flow_matrix()
    assert sp.simplify(F[0] - (omega + eps * v * sp.sin(psi) / (omega * a))) == 0
    assert sp.simplify(F[1] - (-eps * v * sp.cos(psi) / omega)) == 0
    (guard,) = h.guards
    assert guard.name == "liftoff" and guard.direction == "rising" and guard.target == "main"
    assert sp.simplify(guard.expr - (omega * sp.tan(psi) - eps * (k / a - beta))) == 0
    assert guard.where == (psi > sp.pi / 2, psi < 3 * sp.pi / 2)
    assert guard.reset[0] == 0
    want = sp.sqrt(a**2 * sp.cos(psi) ** 2 - 2 * g * a * sp.sin(psi) / omega**2)
    assert sp.simplify(guard.reset[1] - want) == 0
    # the shipped built-in is the same system
    builtin = load_model("hopper")
    assert builtin.structure_key() == h.structure_key()
    assert dict(builtin.params) == dict(h.params)


def test_general_form_and_python_form_agree() -> None:
    from_file = loads(BALL_TOML)
    from_python = ball()
    assert from_file.structure_key() == from_python.structure_key()
    assert from_file.averaging is None
    assert from_file.guards[0].reset == (0, -from_file.symbol("e") * from_file.symbol("v"))


def test_multi_mode_file() -> None:
    text = '''
name = "two"
[state]
names = ["x"]
[parameters]
c = 1.0
[[modes]]
name = "up"
[modes.flow]
x = "1"
[[modes.guards]]
name = "top"
expr = "x - c"
direction = "rising"
to = "down"
[modes.guards.reset]
x = "x"
[[modes]]
name = "down"
[modes.flow]
x = "-1"
[[modes.guards]]
name = "bottom"
expr = "x"
direction = "falling"
to = "up"
[modes.guards.reset]
x = "x"
'''
    s = loads(text)
    assert s.mode_names == ("up", "down")
    assert [g.target for g in s.guards] == ["down", "up"]
    assert s.guard_mode("bottom").name == "down"
    with pytest.raises(ModelFileError, match="needs 'to'"):
        loads(text.replace('to = "up"\n', ""))


def test_with_params_changes_values_and_nothing_else() -> None:
    h = load_model("hopper")
    h2 = h.with_params(eps=0.5, k=0.3)
    assert h2.params["eps"] == 0.5 and h2.params["k"] == 0.3
    assert h.params["eps"] == 2.0 and h.params["k"] == 0.4  # original untouched
    assert {k: v for k, v in h2.params.items() if k not in ("eps", "k")} == \
        {k: v for k, v in h.params.items() if k not in ("eps", "k")}
    assert h2.structure_key() == h.structure_key()
    assert h2.modes == h.modes and h2.averaging == h.averaging and h2.states == h.states
    assert load_model("hopper", eps=0.25).params["eps"] == 0.25
    with pytest.raises(ParameterError, match="'nope'"):
        h.with_params(nope=1.0)
    with pytest.raises(ParameterError, match="finite"):
        h.with_params(eps=math.inf)


def test_system_is_immutable() -> None:
    h = load_model("hopper")
    with pytest.raises(AttributeError):
        h.name = "other"  # type: ignore[misc]
    with pytest.raises(TypeError):
        h.params["eps"] = 1.0  # type: ignore[index]


# ----------------------------------------------------------------------------- validation errors
def test_unknown_symbol() -> None:
    with pytest.raises(UnknownSymbolError, match="'q'") as info:
        ball(flow={"h": "v", "v": "-g*q"})
    assert "flow.v" in str(info.value)
    x = sp.Symbol("zz")
    with pytest.raises(UnknownSymbolError, match="'zz'"):
        ball(flow={"h": "v", "v": -x})


def test_missing_and_extra_flow_component() -> None:
    with pytest.raises(FlowComponentError, match=r"omits state\(s\) \['v'\]"):
        ball(flow={"h": "v"})
    with pytest.raises(FlowComponentError, match=r"\['w'\]"):
        ball(flow={"h": "v", "v": "-g", "w": "1"})


def test_reset_omits_a_state() -> None:
    with pytest.raises(ResetComponentError, match=r"guards.impact.reset.*omits state\(s\) \['v'\]"):
        ball(guards=[Guard(name="impact", expr="h", direction="falling", reset={"h": "0"})])
    with pytest.raises(ResetComponentError, match="missing 'reset'"):
        ball(guards=[Guard(name="impact", expr="h", direction="falling")])


def test_bad_direction() -> None:
    with pytest.raises(DirectionError, match="'down'") as info:
        ball(guards=[Guard(name="impact", expr="h", direction="down", reset={"h": "0", "v": "v"})])
    assert "guards.impact.direction" in str(info.value)


@pytest.mark.parametrize("value", ["fast", math.nan, math.inf, None, True, [1.0]])
def test_bad_parameter_value(value: object) -> None:
    with pytest.raises(ParameterError, match="'g'"):
        ball(params={"g": value, "e": 0.8})


def test_fixed_point_misses_coordinate() -> None:
    with pytest.raises(FixedPointSpecError, match=r"misses coordinate\(s\) \['a'\]"):
        loads(HOPPER_TOML.replace('fixed_point = { psi = "pi", a = "k/beta" }', 'fixed_point = { psi = "pi" }'))
    with pytest.raises(FixedPointSpecError, match="'zeta' is not a parameter"):
        loads(HOPPER_TOML.replace('eps = "eps"', 'eps = "zeta"'))
    with pytest.raises(UnknownSymbolError, match="'a'"):  # the fixed point may not use states
        loads(HOPPER_TOML.replace('a = "k/beta"', 'a = "a"'))


def test_target_mode_missing() -> None:
    with pytest.raises(ModeError, match="'flight'"):
        ball(guards=[Guard(name="impact", expr="h", direction="falling", reset={"h": "0", "v": "v"},
                           target="flight")])
    with pytest.raises(ModeError, match="duplicate"):
        hybrid_system(name="m", states=["x"], modes=[Mode(name="a", flow={"x": "1"}),
                                                     Mode(name="a", flow={"x": "1"})])


def test_self_referencing_definitions() -> None:
    with pytest.raises(DefinitionError, match="refers to itself"):
        ball(definitions={"w": "w + 1"})
    with pytest.raises(DefinitionError, match="u -> w -> u|w -> u -> w"):
        ball(definitions={"u": "w*2", "w": "u + h"})
    s = ball(definitions={"u": "w*2", "w": "h + 1"}, flow={"h": "v", "v": "-g*u"})
    assert sp.simplify(s.flow_matrix()[1] + s.symbol("g") * 2 * (s.symbol("h") + 1)) == 0


def test_where_must_be_strict() -> None:
    with pytest.raises(ModelError, match="strict"):
        ball(guards=[Guard(name="impact", expr="h", direction="falling", reset={"h": "0", "v": "v"},
                           where=["v <= 0"])])


def test_name_checks() -> None:
    with pytest.raises(ModelError, match="reserved"):
        ball(states=["sin", "v"], flow={"sin": "v", "v": "-g"})
    with pytest.raises(ModelError, match="identifier"):
        ball(params={"1g": 1.0})
    with pytest.raises(ModelError, match="name of a state"):
        ball(params={"h": 1.0, "g": 1.0, "e": 1.0})


# ----------------------------------------------------------------------------- files
@pytest.mark.parametrize(
    ("text", "cls", "match"),
    [
        ("name = ", ModelFileError, "not valid TOML"),
        ("[state\n", ModelFileError, "not valid TOML"),
        ('name = "x"\n', ModelFileError, r"missing table \[state\]"),
        ('name = "x"\nbogus = 1\n[state]\nnames=["x"]\n', ModelFileError, "unknown top-level"),
        ('name = "x"\n[state]\nnames=["x"]\n[flow]\nx = "__import__(1)"\n', ModelSyntaxError, "__import__"),
        ('name = "x"\n[state]\nnames=["x"]\n[flow]\nx = 3\n[[guards]]\nexpr="x"\n', ModelFileError, "'name'"),
    ],
)
def test_bad_files(text: str, cls: type[Exception], match: str) -> None:
    with pytest.raises(cls, match=match):
        loads(text, source="bad.toml")


def test_hostile_file_runs_nothing(tmp_path: Path) -> None:
    marker = tmp_path / "X"
    text = BALL_TOML.replace('v = "-g"', f'v = "__import__(\'os\').system(\'touch {marker}\')"')
    path = tmp_path / "evil.toml"
    path.write_text(text)
    with pytest.raises(ModelSyntaxError) as info:
        load_model(path)
    assert "evil.toml" in str(info.value) and "flow.v" in str(info.value)
    assert not marker.exists()


def test_unknown_model_and_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(UnknownModelError, match="nosuch"):
        load_model("nosuch")
    with pytest.raises(UnknownModelError, match="does not exist"):
        load_model(tmp_path / "missing.toml")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00name")
    with pytest.raises(ModelFileError, match="UTF-8"):
        load_model(binary)


def test_builtins_list_and_load() -> None:
    models = hybavg.builtin_models()
    assert "hopper" in models and models["hopper"]
    for name in models:
        system = load_model(name)
        assert system.states and system.modes
