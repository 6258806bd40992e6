"""`hybavg models` and `hybavg show`, and how the CLI reports errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hybavg.cli import main

from .._paths import SRC
from ..model.test_model import HOPPER_TOML


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_models_lists_the_hopper(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "models")
    assert code == 0
    line = next(l for l in out.splitlines() if l.startswith("hopper "))
    assert "Vertical hopper" in line
    code, out, _ = run(capsys, "models", "--json")
    assert {"name": "hopper", "description": line.split(None, 1)[1].strip()} in json.loads(out)


def test_show_builtin_with_param(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "show", "hopper", "--param", "eps=0.5")
    assert code == 0
    assert "eps = 0.5\n" in out
    assert "dpsi/dt = omega + eps*v*sin(psi)/(a*omega)" in out
    assert "da/dt = -eps*v*cos(psi)/omega" in out
    assert "guard liftoff:" in out and "rising" in out and "psi > pi/2" in out
    assert "fixed point x* = (psi = pi, a = k/beta)" in out


def test_show_file_json_round_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "hopper.toml"
    path.write_text(HOPPER_TOML)
    code, out, _ = run(capsys, "show", str(path), "--param", "eps=0.5", "--json")
    assert code == 0
    d = json.loads(out)
    assert d["parameters"] == {"omega": 50.0, "k": 0.4, "beta": 10.0, "g": 9.81, "eps": 0.5}
    assert d["states"] == ["psi", "a"]
    assert d["averaging"] == {"phase": "psi", "slow": ["a"], "eps": "eps",
                              "fixed_point": {"psi": "pi", "a": "k/beta"}}
    assert d["definitions"] == {"v": "omega*(a*beta - k)*cos(psi)"}
    (mode,) = d["modes"]
    assert mode["guards"][0]["where"] == ["psi > pi/2", "psi < 3*pi/2"]
    # the printed expressions parse back into the same model
    text = HOPPER_TOML.replace('a = "-eps*v*cos(psi)/omega"', f'a = "{mode["flow"]["a"]}"')
    path.write_text(text)
    code, out2, _ = run(capsys, "show", str(path), "--param", "eps=0.5", "--json")
    assert json.loads(out2)["modes"] == d["modes"]


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["show", "nosuch"], "UnknownModelError"),
        (["show", "hopper", "--param", "eps=fast"], "ParameterError"),
        (["show", "hopper", "--param", "zeta=1"], "'zeta'"),
        (["show", "hopper", "--param", "eps"], "NAME=VALUE"),
    ],
)
def test_errors_are_one_line(argv: list[str], fragment: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert fragment in err and err.count("\n") == 1 and "Traceback" not in err


def test_hostile_model_file_exits_nonzero_and_runs_nothing(tmp_path: Path) -> None:
    marker = tmp_path / "X"
    evil = HOPPER_TOML.replace('a = "-eps*v*cos(psi)/omega"',
                               f'a = "__import__(\'os\').system(\'touch {marker}\')"')
    path = tmp_path / "evil.toml"
    path.write_text(evil)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    res = subprocess.run([sys.executable, "-m", "hybavg", "show", str(path)], capture_output=True, text=True,
                         env=env, cwd=tmp_path)
    assert res.returncode == 2
    assert "ModelSyntaxError" in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not marker.exists()
