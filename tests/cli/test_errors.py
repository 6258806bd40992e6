"""Every subcommand given bad arguments exits non-zero with one clear line; JSON output never holds
NaN or Infinity; --plot / --csv paths are checked before any work."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hybavg.cli import main
from hybavg.cli.common import check_output_path, json_safe, print_json
from hybavg.cli.main import _join_negative_values
from hybavg.errors import ParameterError

from .._paths import SRC


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse exits
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def _one_line(err: str) -> str:
    """The one error line of ``err``. A run that meets a model for the first time in a cold cache
    also announces its compile on stderr (progress, not an error; ``--quiet`` hides it): those two
    announcement lines are not counted."""
    lines = [ln for ln in err.strip().splitlines()
             if not ln.startswith(("hybavg: compiling kernels for ", "hybavg: compiled kernels for "))]
    assert len(lines) == 1, err
    assert lines[0].startswith("hybavg: error: ") and "Traceback" not in err
    return lines[0]


BALL = ("bouncing-ball", "--x0", "h=1,v=0")
BAD = [
    # argparse-level mistakes, one per subcommand
    (("models", "--bogus"), "unrecognized arguments: --bogus"),
    (("show",), "required: MODEL"),
    (("show", "bouncing-ball", "--param"), "expected one argument"),
    (("simulate", "bouncing-ball"), "required: --x0"),
    (("simulate", *BALL, "--t-max", "abc"), "invalid float value: 'abc'"),
    (("simulate", *BALL, "--method", "Euler"), "invalid choice: 'Euler'"),
    (("returnmap",), "required: MODEL"),
    (("returnmap", "hopper", "--on", "sideways"), "invalid choice: 'sideways'"),
    (("analyze",), "required: MODEL"),
    (("compare", "hopper", "--eps"), "expected one argument"),
    (("frobnicate",), "invalid choice: 'frobnicate'"),
    # library-level refusals (hybavg exceptions)
    (("show", "no-such-model"), "UnknownModelError"),
    (("show", "bouncing-ball", "--param", "g=abc"), "'abc' is not a number"),
    (("show", "bouncing-ball", "--param", "zz=1"), "unknown parameter 'zz'"),
    (("simulate", "bouncing-ball", "--x0", "h=1"), "no value for state 'v'"),
    (("simulate", *BALL, "--atol", "-1e-12"), "atol = -1e-12 must both be > 0"),
    (("simulate", *BALL, "--rtol", "-1E-9"), "rtol = -1e-09"),
    (("simulate", *BALL, "--t-max", "-inf"), "t_max = -inf is not finite"),
    (("simulate", *BALL, "--max-events", "-5"), "max_events = -5 must be >= 0"),
    (("simulate", *BALL, "--until", "nowhere"), "until: no guard 'nowhere'"),
    (("simulate", *BALL, "--plot", "out.xyz"), "unknown image format 'xyz'"),
    (("simulate", *BALL, "--plot", "no/such/dir/p.png"), "does not exist"),
    (("simulate", *BALL, "--csv", "no/such/dir/s.csv"), "does not exist"),
    (("returnmap", "hopper", "--tol", "-1"), "tol must be positive"),
    (("returnmap", "hopper", "--guess", "nope=1"), "not a section coordinate"),
    (("analyze", "bouncing-ball"), "Error"),
    (("compare", "hopper", "--eps", "0.05,0.05"), "given twice"),
    (("compare", "hopper", "--eps", "-0.1"), "must be positive"),
    (("compare", "hopper", "--plot", "x.notaformat"), "unknown image format"),
]


@pytest.mark.parametrize(("argv", "fragment"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_arguments_give_one_line_and_exit_2(capsys: pytest.CaptureFixture[str], argv: tuple[str, ...],
                                                fragment: str) -> None:
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert fragment in _one_line(err)


@pytest.mark.parametrize("target", ["dir", "slash"])
def test_plot_into_a_directory_is_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                          target: str) -> None:
    path = str(tmp_path) if target == "dir" else str(tmp_path) + os.sep
    code, _, err = run(capsys, "simulate", *BALL, "--plot", path)
    assert code == 2 and "is a directory" in _one_line(err)
    assert not (tmp_path / ".png").exists() and list(tmp_path.iterdir()) == []


def test_plot_path_rules() -> None:
    assert check_output_path("p.png", "--plot", plot=True) == "p.png"
    assert check_output_path("p.PDF", "--plot", plot=True) == "p.PDF"
    assert check_output_path("p", "--plot", plot=True) == "p"  # matplotlib writes PNG
    for bad in ("", "p.xyz", "/"):
        with pytest.raises(ParameterError, match="--plot"):
            check_output_path(bad, "--plot", plot=True)


def test_negative_values_reach_the_option() -> None:
    assert _join_negative_values(["simulate", "m", "--atol", "-1e-12", "--rtol", "1e-3"]) == \
        ["simulate", "m", "--atol=-1e-12", "--rtol", "1e-3"]
    assert _join_negative_values(["--t-max", "-inf", "-p", "-1"]) == ["--t-max=-inf", "-p", "-1"]
    assert _join_negative_values(["--json", "--debug"]) == ["--json", "--debug"]
    assert _join_negative_values(["--", "-1e3"]) == ["--", "-1e3"]


def test_internal_errors_are_one_line_too(capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    import hybavg.cli.models as cli

    def boom(system):  # type: ignore[no-untyped-def]
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(cli, "describe", boom)
    code, _, err = run(capsys, "show", "bouncing-ball")
    lines = err.strip().splitlines()
    assert code == 3 and len(lines) == 1 and "internal error: ZeroDivisionError" in lines[0]
    with pytest.raises(ZeroDivisionError):
        main(["--debug", "show", "bouncing-ball"])


def test_cli_runs_as_a_process_with_one_line() -> None:
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    res = subprocess.run([sys.executable, "-m", "hybavg", "simulate", *BALL, "--atol", "-1e-12"],
                         capture_output=True, text=True, env=env, timeout=300, check=False)
    assert res.returncode == 2
    assert "atol = -1e-12" in _one_line(res.stderr)


# ------------------------------------------------------------------ JSON: never NaN or Infinity
def test_json_safe_replaces_non_finite_numbers_by_null_with_a_reason() -> None:
    data = {"a": 1.0, "b": [float("nan"), 2.0], "c": {"d": float("inf"), "e": -math.inf},
            "f": np.array([1.0, np.nan]), "g": np.float64("inf"), "ok": "x", "n": None, "t": True}
    out = json_safe(data)
    assert out["a"] == 1.0 and out["b"] == [None, 2.0] and out["c"] == {"d": None, "e": None}
    assert out["f"] == [1.0, None] and out["g"] is None and out["t"] is True and out["ok"] == "x"
    assert out["non_finite"] == {"b[0]": "nan", "c.d": "inf", "c.e": "-inf", "f[1]": "nan", "g": "inf"}
    json.dumps(out, allow_nan=False)  # strict JSON
    assert "non_finite" not in json_safe({"a": 1.0})


def test_print_json_never_writes_nan(capsys: pytest.CaptureFixture[str]) -> None:
    print_json({"residual": float("nan"), "eigenvalues": [[1.0, float("inf")]]})
    text = capsys.readouterr().out
    assert "NaN" not in text and "Infinity" not in text
    d = json.loads(text)
    assert d["residual"] is None and d["eigenvalues"] == [[1.0, None]]
    assert d["non_finite"] == {"residual": "nan", "eigenvalues[0][1]": "inf"}


def test_returnmap_json_goes_through_the_safe_printer(capsys: pytest.CaptureFixture[str],
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    rm = importlib.import_module("hybavg.return_map")
    real = rm.FixedPoint.to_dict

    def with_nan(self):  # type: ignore[no-untyped-def]
        d = real(self)
        d["residual"] = float("nan")
        return d

    monkeypatch.setattr(rm.FixedPoint, "to_dict", with_nan)
    code, out, err = run(capsys, "returnmap", "hopper", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["residual"] is None and d["non_finite"] == {"residual": "nan"}
