"""Every script in examples/ runs, and prints / writes what it says it does."""

from __future__ import annotations

import math
import runpy
import sys

import pytest

from .._paths import EXAMPLES as EXAMPLES_DIR

EXAMPLES = EXAMPLES_DIR


def run(name: str, monkeypatch, tmp_path, capsys, *args: str) -> str:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / name), *args])
    runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    return capsys.readouterr().out


def test_every_example_has_a_test() -> None:
    tested = {"python_model.py", "model_file.py", "prediction_vs_truth.py", "figure.py", "averaged_over_hybrid.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_python_model(monkeypatch, tmp_path, capsys) -> None:
    out = run("python_model.py", monkeypatch, tmp_path, capsys)
    assert "v_a   pass" in out and "0 on the guard" in out
    assert "f_bar = 1/2 - x/2" in out and "verdict: stable" in out
    assert r"\begin{align*}" in out


def test_model_file(monkeypatch, tmp_path, capsys) -> None:
    out = run("model_file.py", monkeypatch, tmp_path, capsys)
    assert "verdict: STABLE" in out
    # the lines docs/tutorial.md quotes: f_bar = u - x (the pulse averages to 1), DR_bar = 1 - eps k,
    # S1 = -k, W = S1 + x1* Df_bar = -k - 2 pi
    for line in ("f_bar(x2) = u - x   [symbolic", "Df_bar(x2*) = -1", "x1* = 6.2831853",
                 "DR_bar(x2*) = -eps*k + 1 = 0.95   (eq. (4) (npDRgeneral))", "S1 = -k = -0.5   [symbolic",
                 "DP_bar = DR_bar (I + eps x1* Df_bar) = 0.3530974 at eps = 0.1",
                 "W = S0^T S1 + x1* Df_bar = -k - 2*pi = -6.7831853",
                 "W + W^T negative definite (Cor. 1): yes"):
        assert line in out, line
    line = [ln for ln in out.splitlines() if ln.startswith("predicted multiplier:")][0]
    got, closed = float(line.split()[2]), float(line.split()[-1])
    assert got == pytest.approx((1 - 0.1 * 0.5) * (1 - 2 * math.pi * 0.1), rel=1e-12)
    assert got == pytest.approx(closed, rel=1e-12)


def test_prediction_vs_truth(monkeypatch, tmp_path, capsys) -> None:
    out = run("prediction_vs_truth.py", monkeypatch, tmp_path, capsys)
    slope = float([ln for ln in out.splitlines() if ln.startswith("fitted slope:")][0].split()[2])
    assert 1.8 <= slope <= 2.2
    rows = [ln for ln in out.splitlines() if ln.startswith("eps = ")]
    assert len(rows) == 4
    for r in rows:
        true, closed = float(r.split("true ")[1].split(",")[0]), float(r.split("closed form ")[1])
        assert true == pytest.approx(closed, abs=1e-10)


def test_figure(monkeypatch, tmp_path, capsys) -> None:
    out = run("figure.py", monkeypatch, tmp_path, capsys, "c.png")
    assert "wrote c.png" in out
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_averaged_over_hybrid(monkeypatch, tmp_path, capsys) -> None:
    out = run("averaged_over_hybrid.py", monkeypatch, tmp_path, capsys)
    gap = float([ln for ln in out.splitlines() if ln.startswith("max |hybrid - P_bar|")][0].split(":")[1].split()[0])
    assert 0 < gap < 1e-5                       # measured 6.7e-7 m at eps = 0.5 from a0 = 60 mm
    assert (tmp_path / "averaged.png").stat().st_size > 0
