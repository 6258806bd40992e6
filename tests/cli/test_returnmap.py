"""``hybavg returnmap``: JSON keys and values, the readable table, guard sections from a model file,
and errors as one line on stderr with exit code 2."""

from __future__ import annotations

import json
import math

import pytest

from hybavg.cli import main

# the same structure as the Hopf fixture of test_return_map.py (same generated code, same cache)
HOPF_TOML = """
name = "hopf-normal-form"
description = "Hopf normal form r' = r(1 - r^2), theta' = w, on the section y = 0 (rising: x > 0)"
[state]
names = ["x", "y"]
[parameters]
w = 10.0
[flow]
x = "x - w*y - x*(x**2 + y**2)"
y = "w*x + y - y*(x**2 + y**2)"
[[guards]]
name = "cross"
expr = "y"
direction = "rising"
[guards.reset]
x = "x"
y = "y"
"""


def run_json(capsys, *argv):
    assert main(["returnmap", *argv, "--json"]) == 0
    out, err = capsys.readouterr()
    return json.loads(out)


def test_hopper_json(capsys):
    d = run_json(capsys, "hopper")
    for key in ("model", "params", "fixed_point", "jacobian", "eigenvalues", "spectral_radius", "stable",
                "flow_time", "iterations", "residual"):
        assert key in d
    assert d["model"] == "vertical-hopper" and d["params"]["eps"] == 2.0
    assert abs(d["fixed_point"]["a"] - 0.04) <= 1e-12
    lam = math.exp(-2.0 * 10 * math.pi / 100) * (1 - 2.0 * 9.81 * 100 / (0.4 * 50**3))
    assert abs(d["jacobian"][0][0] - lam) <= 1e-9
    assert abs(d["eigenvalues"][0][0] - lam) <= 1e-9 and d["eigenvalues"][0][1] == 0.0
    assert d["spectral_radius"] == pytest.approx(lam, abs=1e-9) and d["stable"] is True
    assert d["flow_time"] == pytest.approx(math.pi / 50, rel=1e-10)
    assert d["residual"] <= 1e-12


def test_hopper_params_and_guess(capsys):
    d = run_json(capsys, "hopper", "--param", "eps=0.5", "--guess", "a=0.05")
    assert abs(d["fixed_point"]["a"] - 0.04) <= 1e-12 and d["iterations"] >= 1
    lam = math.exp(-0.5 * 10 * math.pi / 100) * (1 - 0.5 * 9.81 * 100 / (0.4 * 50**3))
    assert abs(d["jacobian"][0][0] - lam) <= 1e-9


def test_hopper_table(capsys):
    assert main(["returnmap", "hopper", "-p", "eps=0.5"]) == 0
    out = capsys.readouterr().out
    assert "fixed point" in out and "multipliers" in out and "stable" in out
    assert "0.04" in out and "0.846252020" in out


def test_guard_section_from_a_file(tmp_path, capsys):
    path = tmp_path / "hopf.toml"
    path.write_text(HOPF_TOML)
    d = run_json(capsys, str(path), "--section", "cross", "--coords", "x", "--guess", "x=0.5")
    assert d["on"] == "guard" and d["coords"] == ["x"]
    assert abs(d["fixed_point"]["x"] - 1.0) <= 1e-12
    assert abs(d["eigenvalues"][0][0] - math.exp(-4 * math.pi / 10)) <= 1e-8


@pytest.mark.parametrize("argv, text", [
    (["hopper", "--guess", "a=0"], "FixedPointError"),
    (["hopper", "--guess", "b=1"], "not a section coordinate"),
    (["hopper", "--guess", "a=x"], "not a number"),
    (["hopper", "--section", "nope"], "no guard"),
    (["hopper", "--param", "nope=1"], "nope"),
])
def test_errors_are_one_line_on_stderr(capsys, argv, text):
    assert main(["returnmap", *argv]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert text in err and err.count("\n") == 1 and err.startswith("hybavg: error:")
