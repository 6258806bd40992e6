"""`hybavg derive` and `hybavg analyze MODEL --oscillator MODE:EXPR` on the command line."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import hybavg
from hybavg.cli import main
from hybavg.derive import derive
from hybavg.model.writer import same_system


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_derive_prints_equations_check_and_writes_the_file(capsys, tmp_path):
    path = tmp_path / "hopper-derived.toml"
    code, out, err = run(capsys, "derive", "hopper-physical", "--oscillator", "stance:z0-z", "--out", str(path))
    assert code == 0, err
    assert "a' = eps*(-a*beta + k)*cos(psi)**2" in out
    assert "a+ = sqrt(a**2*cos(psi)**2 - 2*a*g*sin(psi)/omega**2)" in out
    assert "g = omega*(-a*beta + k)*cos(psi)" in out
    assert "the models agree" in out
    mult = [line for line in out.splitlines() if "multipliers" in line]
    want = (1 - 2 * 9.81 * 100 / (0.4 * 50**3)) * math.exp(-math.pi * 2 * 10 / 100)
    assert f"multipliers {want:.12g}" in mult[0]
    text = path.read_text()
    assert text.startswith("# Derived by `hybavg derive` from the model 'hopper-physical'")
    assert same_system(hybavg.load_model(str(path)), derive("hopper-physical", "stance", "z0 - z").system)


def test_derive_json_at_another_eps(capsys):
    code, out, _ = run(capsys, "derive", "hopper-physical", "--oscillator", "stance:z0-z", "--param", "eps=0.5",
                       "--json")
    assert code == 0
    d = json.loads(out)
    assert d["method"] == "symbolic" and d["check"]["agree"] and d["check"]["eps"] == 0.5
    want = (1 - 0.5 * 9.81 * 100 / (0.4 * 50**3)) * math.exp(-math.pi * 0.5 * 10 / 100)
    assert abs(d["check"]["derived_multipliers"][0][0] - want) <= 1e-9
    assert d["check"]["multiplier_gap"] <= 1e-9


def test_analyze_oscillator_equals_analyze_of_the_builtin_hopper(capsys):
    code, out, _ = run(capsys, "analyze", "hopper-physical", "--oscillator", "stance:z0-z", "--json")
    assert code == 0
    got = json.loads(out)
    code, out, _ = run(capsys, "analyze", "hopper", "--json")
    want = json.loads(out)
    assert got["verdict"] == want["verdict"] == "stable"
    for key in ("DRbar", "S0", "S1", "DPbar"):
        np.testing.assert_allclose(got[key], want[key], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got["orthogonal_reset"]["W"], want["orthogonal_reset"]["W"], rtol=1e-12)
    code, out, _ = run(capsys, "analyze", "hopper-physical", "--oscillator", "stance:z0-z")
    assert code == 0 and "verdict: STABLE" in out and "f_bar(x2) = (-a*beta + k)/(2*omega)" in out


@pytest.mark.parametrize(("argv", "message"), [
    (["derive", "hopper-physical", "--oscillator", "flight:z0-z"], "DerivationError"),
    (["derive", "hopper-physical", "--oscillator", "stance:"], "MODE:EXPR"),
    (["analyze", "hopper-physical", "--oscillator", "stance:z0-z[0]"], "ModelSyntaxError"),
])
def test_errors_are_one_line_exit_2(capsys, argv, message):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and message in err


def test_declared_oscillator_table(capsys, tmp_path):
    """hopper-physical declares [oscillator] mode = "stance", coordinate = "z0 - z": derive and analyze use it."""
    from hybavg.derive import declared_oscillator

    assert declared_oscillator("hopper-physical") == {"mode": "stance", "coordinate": "z0 - z", "convention": "sin"}
    assert declared_oscillator("hopper") is None
    assert same_system(derive("hopper-physical").system, derive("hopper-physical", "stance", "z0 - z").system)
    code, out, _ = run(capsys, "analyze", "hopper-physical")
    assert code == 0 and "model: hopper-physical-oscillator" in out and "verdict: STABLE" in out
    code, out, err = run(capsys, "derive", "bouncing-ball")
    assert code == 2 and "[oscillator]" in err
    bad = tmp_path / "bad.toml"
    bad.write_text(hybavg.model.files.builtin_text("hopper-physical").replace('coordinate = "z0 - z"', 'coord = "z"'))
    with pytest.raises(hybavg.errors.ModelFileError, match=r"\[oscillator\] needs 'coordinate'"):
        hybavg.load_model(str(bad))


def test_derive_numeric_fold_of_the_ballistic_hopper(capsys, tmp_path):
    """--numeric: the flight kept in the (psi, a) chart and integrated by the engine; the check compares it with
    hopper-physical on the touchdown guard, and its multiplier is the closed form."""
    path = tmp_path / "chart.toml"
    code, out, _ = run(capsys, "derive", "hopper-physical", "--numeric", "--json", "--out", str(path))
    assert code == 0
    d = json.loads(out)
    assert d["method"] == "numeric" and d["check"]["agree"]
    want = (1 - 2 * 9.81 * 100 / (0.4 * 50**3)) * math.exp(-math.pi * 2 * 10 / 100)
    assert abs(d["check"]["derived_multipliers"][0][0] - want) <= 1e-9
    assert "mode flight: a' = (a*omega**2*sin(psi) + g)*cos(psi)/omega" in d["equations"]
    assert hybavg.load_model(str(path)).mode_names == ("stance", "flight")
