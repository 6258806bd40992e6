"""docs/errors.md: every exception class is raised by a documented path, and the page lists every class
and every status value."""

from __future__ import annotations

import importlib
import inspect
import math
from collections.abc import Callable
from typing import Any

import pytest

import hybavg
from hybavg import errors, load_model
from hybavg.model import hybrid_system
from hybavg.model.files import loads
from hybavg.model.system import FlowComponentError, ResetComponentError

from .._paths import DOCS

DOC = DOCS / "errors.md"
simulate_module = importlib.import_module("hybavg.simulate")
return_map_module = importlib.import_module("hybavg.return_map")

ALL_CLASSES = {name: getattr(errors, name) for name in errors.__all__}
ALL_CLASSES["FlowComponentError"] = FlowComponentError
ALL_CLASSES["ResetComponentError"] = ResetComponentError
NEVER_RAISED_ALONE = {"HybavgError", "ComponentError"}

BALL = {"name": "b", "states": ["h", "v"], "params": {"g": 9.81}}


def _ball(**kw: Any) -> Any:
    spec: dict[str, Any] = {**BALL, "flow": {"h": "v", "v": "-g"},
                            "guards": [{"name": "impact", "expr": "h", "direction": "falling",
                                        "reset": {"h": "0", "v": "-v"}}]}
    spec.update(kw)
    return hybrid_system(**spec)


def _hopper_guard_map() -> Any:
    return return_map_module.return_map("hopper", "liftoff", on="guard")


TRIGGERS: dict[str, tuple[Callable[[], Any], str]] = {
    # model layer
    "ModelError": (lambda: hybrid_system(name="m", states=["class"], flow={"class": "1"}), "not a valid identifier"),
    "ModelFileError": (lambda: loads("name = \n"), "not valid TOML"),
    "ModelSyntaxError": (lambda: _ball(flow={"h": "v", "v": "10**10**10"}), "exponent"),
    "UnknownSymbolError": (lambda: _ball(flow={"h": "v", "v": "-q"}), "unknown name 'q'"),
    "FlowComponentError": (lambda: _ball(flow={"h": "v"}), "omits state"),
    "ResetComponentError": (lambda: _ball(guards=[{"name": "i", "expr": "h", "reset": {"h": "0"}}]), "omits"),
    "DirectionError": (lambda: _ball(guards=[{"name": "i", "expr": "h", "direction": "down",
                                              "reset": {"h": "0", "v": "v"}}]), "'down'"),
    "ParameterError": (lambda: load_model("bouncing-ball", zz=1.0), "unknown parameter 'zz'"),
    "FixedPointSpecError": (lambda: _ball(averaging={"phase": "q", "slow": [], "eps": "g", "fixed_point": {}}),
                            "averaging.phase"),
    "ModeError": (lambda: _ball(guards=[{"name": "i", "expr": "h", "reset": {"h": "0", "v": "v"}, "to": "air"}]),
                  "target mode 'air'"),
    "DefinitionError": (lambda: _ball(definitions={"a": "b", "b": "a"}), "refers to itself"),
    "UnknownModelError": (lambda: load_model("no-such-model"), "neither a built-in"),
    "DerivationError": (lambda: hybavg.oscillator_form("hopper-physical", mode="stance", coordinate="z0 - z",
                                                       convention="tan"), "convention must be"),
    # simulation
    "SimulationError": (lambda: hybavg.simulate("bouncing-ball", {"h": math.nan, "v": 0.0}), "not finite"),
    "FlowError": (lambda: hybavg.simulate("hopper", {"psi": 0.0, "a": 0.0}), "not finite"),
    "ResetError": (lambda: hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, params={"e": 1e308}),
                   "non-finite state"),
    "PhaseRateError": (lambda: hybavg.simulate("hopper", {"psi": 0.5, "a": 1e-3}, params={"eps": 1.0}),
                       "not positive"),
    # return maps
    "ReturnMapError": (lambda: return_map_module.return_map("hopper", on="sideways"), "on must be"),
    "FixedPointError": (lambda: return_map_module.return_map("hopper").fixed_point(tol=-1.0), "tol must be"),
    "SectionNotReachedError": (lambda: return_map_module.return_map("hopper", max_time=0.01)(0.04), "not reached"),
    "DomainError": (lambda: return_map_module.return_map("hopper")(0.0), "domain"),
    "SectionError": (lambda: _hopper_guard_map()(0.0), "cannot be placed on the section"),
    # averaging analysis
    "AnalysisError": (lambda: hybavg.analyze(42), "expected a HybridSystem"),  # type: ignore[arg-type]
    "NoAveragingDataError": (lambda: hybavg.analyze("bouncing-ball"), "no averaging data"),
    "UnsupportedModelError": (lambda: hybavg.analyze("hopper", guard="nowhere"), "no guard 'nowhere'"),
    "GuardNotReachedError": (lambda: _guard_never_reached(),
                             "no crossing of the guard within |t| <= 0.25 of the point [1.0, 0.0]"),
}


def _guard_never_reached() -> Any:
    """eq. (1) (TTI) for a guard gamma = -1 - psi**2 < 0 that no flow ever reaches."""
    system = hybrid_system(name="never", states=["psi", "a"], params={"eps": 0.1},
                           flow={"psi": "1", "a": "-eps*a"},
                           guards=[{"name": "g", "expr": "-1 - psi**2", "direction": "rising",
                                    "reset": {"psi": "0", "a": "a"}}],
                           averaging={"phase": "psi", "slow": ["a"], "eps": "eps",
                                      "fixed_point": {"psi": "1", "a": "0"}})
    return hybavg.time_to_event(system, [0.0])


def test_every_class_has_a_trigger() -> None:
    assert set(TRIGGERS) == set(ALL_CLASSES) - NEVER_RAISED_ALONE


@pytest.mark.parametrize("name", sorted(TRIGGERS))
def test_each_class_is_raised_by_its_documented_path(name: str) -> None:
    fn, fragment = TRIGGERS[name]
    with pytest.raises(errors.HybavgError) as info:
        fn()
    assert type(info.value) is ALL_CLASSES[name], f"{name}: got {type(info.value).__name__}: {info.value}"
    assert fragment in str(info.value)


def test_doc_lists_every_class_and_its_parent() -> None:
    text = DOC.read_text(encoding="utf-8")
    for name, cls in ALL_CLASSES.items():
        assert f"`{name}`" in text, name
        assert issubclass(cls, errors.HybavgError)
        parent = cls.__mro__[1].__name__
        if name != "HybavgError":
            # the tree shows each class under its parent
            tree = text.split("```")[1]
            lines = tree.splitlines()
            idx = next(i for i, line in enumerate(lines) if line.strip("│├└─ ") == name)
            indent = len(lines[idx]) - len(lines[idx].lstrip("│├└─ "))
            above = [ln for ln in lines[:idx] if len(ln) - len(ln.lstrip("│├└─ ")) < indent]
            assert above[-1].strip("│├└─ ") == parent, (name, parent)


def test_doc_lists_every_status() -> None:
    text = DOC.read_text(encoding="utf-8")
    for st in simulate_module.SimulationStatus:
        assert f"| `{st.value}` |" in text, st
    for st in return_map_module.ReturnMapStatus:
        assert f"| `{st.name}` | {st.reason} |" in text, st


def test_no_other_exception_classes_in_the_package() -> None:
    found = set()
    for modname in ("hybavg.errors", "hybavg.model", "hybavg.model.files", "hybavg.simulate", "hybavg.return_map",
                    "hybavg.averaging", "hybavg.stability", "hybavg.model.expressions", "hybavg.cli"):
        mod = importlib.import_module(modname)
        for n, obj in vars(mod).items():
            if inspect.isclass(obj) and issubclass(obj, Exception) and obj.__module__.startswith("hybavg"):
                found.add(n)
    assert found <= set(ALL_CLASSES), found - set(ALL_CLASSES)
