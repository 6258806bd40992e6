"""``hybavg continue`` and ``hybavg analyze --validity`` on the command line (in-process, via cli.main)."""

from __future__ import annotations

import json
import math

import pytest

from hybavg.cli import main

OMEGA, K, BETA, G = 50.0, 0.4, 10.0, 9.81


def test_continue_json_keys_and_special_points(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    plot = tmp_path / "eps.png"
    assert main(["continue", "hopper", "--param", "eps=0:60", "--json", "--plot", str(plot)]) == 0
    text = capsys.readouterr().out
    assert "NaN" not in text and "Infinity" not in text
    d = json.loads(text)
    assert d["parameter"] == "eps" and d["stop_reason"] == "reached stop = 60 (eps = 60)"
    assert d["branch"][0]["params"]["eps"] == pytest.approx(0.06)      # eps = 0 moved to 1e-3 * 60
    for p in d["branch"]:
        assert set(p) >= {"params", "fixed_point", "eigenvalues", "spectral_radius", "predicted_eigenvalues",
                          "predicted_spectral_radius", "verdict"}
        assert p["fixed_point"]["a"] == pytest.approx(K / BETA, abs=1e-12)
    kinds = {s["kind"]: s for s in d["special_points"]}
    assert list(kinds) == ["validity_limit", "verdict_mismatch", "multiplier_zero", "end"]
    assert kinds["multiplier_zero"]["params"]["eps"] == pytest.approx(K * OMEGA**3 / (G * BETA**2), abs=1e-8)
    assert kinds["end"]["message"] == d["stop_reason"]
    assert plot.stat().st_size > 10_000


def test_continue_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["continue", "counterexample", "--param", "eps=0.01:2", "--tol", "0.02,0"]) == 0
    out = capsys.readouterr().out
    assert "special points:" in out and "stop: reached stop = 2 (eps = 2)" in out
    line = next(x for x in out.splitlines() if x.strip().startswith("verdict_mismatch"))
    assert f"{math.sqrt(2):.10f}"[:11] in line
    assert "eigenvalues within 0.02 + 0 max|lambda|" in out


@pytest.mark.parametrize(("argv", "match"), [
    (["continue", "hopper", "--param", "eps=0:1", "--param", "k=0.1:1"], "one continuation interval"),
    (["continue", "hopper", "--param", "eps=a:1"], "expected NAME=START:STOP with numbers"),
    (["continue", "hopper", "--param", "nope=0:1"], "unknown parameter 'nope'"),
    (["continue", "hopper", "--tol", "-1"], "--tol '-1'"),
    (["continue", "hopper", "--param", "eps=1:1"], "two different finite ends"),
])
def test_continue_bad_input_is_one_line_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str],
                                               match: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err and err.startswith("hybavg: error: ParameterError")


def test_analyze_validity_line_and_json(capsys: pytest.CaptureFixture[str]) -> None:
    # counterexample at eps = 1.5: the validity limit (0.188...) and sqrt(2) lie in 0.0015 .. 1.5
    assert main(["analyze", "counterexample", "--param", "eps=1.5", "--validity"]) == 0
    out = capsys.readouterr().out
    last = out.strip().splitlines()[-1]
    assert last.startswith("validity range in eps: eigenvalues within 0.01 + 0.01 max|lambda| up to eps = 0.188")
    assert "first disagree at eps = 1.414213562" in last and "range eps = 0.0015 .. 1.5" in last
    assert main(["analyze", "counterexample", "--param", "eps=1.5", "--validity", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["validity"]["verdict_mismatch"] == pytest.approx(math.sqrt(2), abs=1e-8)
    assert d["validity"]["phase_rate_zero"] is None and d["verdict"] == "inconclusive"
