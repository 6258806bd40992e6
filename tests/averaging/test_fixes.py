"""Regression tests for what a new user ran into: Cor. 1's certificate printed where it does not apply,
a phase reset that is 0 only on the guard, negative eps, message wording, CLI value forms, '^'."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hybavg
from hybavg import analyze
from hybavg.cli import main
from hybavg.cli.common import join_assignment_lists, parse_assignments
from hybavg.errors import ModelSyntaxError, ParameterError


def scaled(eps: float = 0.05) -> hybavg.HybridSystem:
    """x' = -eps x, phase th' = 1 on [0, 1], reset x -> (2 + eps) x: S0 = 2 (not orthogonal), S1 = 1."""
    return hybavg.hybrid_system(
        name="scaled", states=["th", "x"], params={"eps": eps},
        flow={"th": "1", "x": "-eps*x"},
        guards=[hybavg.Guard(name="end", expr="th - 1", direction="rising", reset={"th": "0", "x": "(2 + eps)*x"})],
        averaging={"phase": "th", "slow": ["x"], "eps": "eps", "fixed_point": {"th": "1", "x": "0"}})


def test_cor1_certificate_is_na_when_S0_is_not_orthogonal() -> None:
    rep = analyze(scaled())
    assert rep.S0[0, 0] == pytest.approx(2.0) and not rep.orthogonal_reset.applies
    text = str(rep)
    assert "W + W^T negative definite (Cor. 1): n/a (S0 not orthogonal)" in text
    assert "negative definite (Cor. 1): yes" not in text and "negative definite (Cor. 1): no" not in text
    assert rep.to_dict()["orthogonal_reset"]["applies"] is False
    # an orthogonal S0 still gets the yes/no answer
    assert "W + W^T negative definite (Cor. 1): yes" in str(analyze("hopper"))


def wrapped(eps: float = 0.1) -> hybavg.HybridSystem:
    """Classical averaging on the circle written with a wrap-around reset psi -> psi - 2 pi on psi = 2 pi:
    psi' = 1, x' = eps (1 - x) cos^2(psi); f_bar = (1 - x)/2, x* = 1. pi_1 R = psi - 2 pi is 0 on the guard."""
    return hybavg.hybrid_system(
        name="wrapped", states=["psi", "x"], params={"eps": eps},
        flow={"psi": "1", "x": "eps*(1 - x)*cos(psi)**2"},
        guards=[hybavg.Guard(name="wrap", expr="psi - 2*pi", direction="rising",
                             reset={"psi": "psi - 2*pi", "x": "x"})],
        averaging={"phase": "psi", "slow": ["x"], "eps": "eps", "fixed_point": {"psi": "2*pi", "x": "1"}})


def test_phase_reset_decided_on_the_guard() -> None:
    rep = analyze(wrapped())
    va = rep.condition("v_a")
    assert va.status == "pass" and "0 on the guard" in va.detail
    assert rep.averageable and rep.verdict == "stable"
    assert rep.averaged_field.phase_shift == 0.0
    assert rep.averaged_field.phase_period == pytest.approx(2 * math.pi, rel=1e-15)
    # f_bar = (1 - x)/2: Df_bar = -1/2, DP_bar = 1 - eps pi (identity reset: DR_bar = 1)
    assert rep.averaged_field.jacobian_at_fixed_point[0, 0] == pytest.approx(-0.5, rel=1e-12)
    assert rep.predicted_eigenvalues[0] == pytest.approx(1 - 0.1 * math.pi, rel=1e-12)
    # a reset that is not constant on the guard still fails
    bad = hybavg.hybrid_system(
        name="bad", states=["psi", "x"], params={"eps": 0.1},
        flow={"psi": "1", "x": "eps*(1 - x)*cos(psi)**2"},
        guards=[hybavg.Guard(name="wrap", expr="psi - 2*pi", direction="rising",
                             reset={"psi": "x*(psi - 2*pi) + x - 1", "x": "x"})],
        averaging={"phase": "psi", "slow": ["x"], "eps": "eps", "fixed_point": {"psi": "2*pi", "x": "1"}})
    assert analyze(bad).condition("v_a").status == "fail"


def test_negative_eps_is_refused() -> None:
    with pytest.raises(ParameterError, match=r"eps = -0.5 .*eps >= 0"):
        analyze("hopper", eps=-0.5)
    with pytest.raises(ParameterError, match="eps >= 0"):
        analyze(hybavg.load_model("hopper", eps=-1.0))
    assert analyze("hopper", eps=0.0).eps == 0.0      # eps = 0 is allowed


def test_cli_negative_eps_one_line(capsys) -> None:
    assert main(["analyze", "hopper", "--param", "eps=-0.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "ParameterError" in err and "eps >= 0" in err and "\n" not in err


def test_messages_do_not_say_exactly_next_to_a_residual_nor_leak_c() -> None:
    rep = analyze("hopper")
    text = str(rep)
    assert "exactly" not in text
    assert "gamma(x*) = 0 symbolically (numerical residual" in rep.condition("iv").detail
    # a user's parameter called c: no internal 'c' in the messages about the phase period
    shifted = hybavg.hybrid_system(
        name="shifted", states=["th", "x"], params={"eps": 0.1, "c": 0.25},
        flow={"th": "1", "x": "-eps*c*x"},
        guards=[hybavg.Guard(name="end", expr="th - 1", direction="rising", reset={"th": "0.5", "x": "x"})],
        averaging={"phase": "th", "slow": ["x"], "eps": "eps", "fixed_point": {"th": "1", "x": "0"}})
    r2 = analyze(shifted)
    assert "x1* - pi_1 R = 0.5" in r2.condition("v_a").detail
    assert "x1* - c" not in str(r2)


def test_param_values_accept_constant_expressions() -> None:
    assert parse_assignments(["a=pi/2", "b=2*E,c=sqrt(2)"]) == pytest.approx(
        {"a": math.pi / 2, "b": 2 * math.e, "c": math.sqrt(2)})
    for bad in ("a=abc", "a=1/0", "a=sqrt(-1)", "a=__import__('os')"):
        with pytest.raises(ParameterError, match="not a number or a constant expression"):
            parse_assignments([bad])


def test_cli_param_pi_over_2(capsys) -> None:
    assert main(["show", "hopper", "--param", "eps=pi/8", "--json"]) == 0
    import json

    assert json.loads(capsys.readouterr().out)["parameters"]["eps"] == pytest.approx(math.pi / 8)


def test_assignment_lists_after_one_flag() -> None:
    assert join_assignment_lists(["simulate", "ball", "--x0", "h=1", "v=0", "--t-max", "3"]) == \
        ["simulate", "ball", "--x0", "h=1,v=0", "--t-max", "3"]
    assert join_assignment_lists(["analyze", "-p", "eps=1", "k=2", "hopper"]) == \
        ["analyze", "-p", "eps=1,k=2", "hopper"]
    assert join_assignment_lists(["x", "--guess=a=1", "b=2"]) == ["x", "--guess=a=1,b=2"]
    assert join_assignment_lists(["x", "--x0", "h=1", "--x0", "v=0"]) == ["x", "--x0", "h=1", "--x0", "v=0"]


@pytest.mark.parametrize("x0", [["--x0", "h=1", "v=0"], ["--x0", "h=1", "--x0", "v=0"], ["--x0", "h=1,v=0"]])
def test_simulate_x0_forms(x0, capsys) -> None:
    code = main(["simulate", "bouncing-ball", *x0, "--param", "e=0.5", "--t-max", "0.2", "--json"])
    assert code == 0
    import json

    d = json.loads(capsys.readouterr().out)
    # free fall from h = 1 for 0.2 s: h = 1 - g t^2/2
    assert d["x_final"]["h"] == pytest.approx(1 - 9.81 * 0.04 / 2, rel=1e-9)


def test_returnmap_guess_list_form(capsys) -> None:
    assert main(["returnmap", "hopper", "--guess", "a=0.05", "--param", "eps=0.5", "k=0.4", "--json"]) == 0
    import json

    d = json.loads(capsys.readouterr().out)
    assert d["fixed_point"]["a"] == pytest.approx(0.04, rel=1e-10)


def test_caret_is_reported_at_its_column_with_a_hint() -> None:
    import sympy as sp

    from hybavg.model.expressions import parse_expression

    with pytest.raises(ModelSyntaxError, match=r"column 6: '\^' is not a power operator here: write \*\*") as ei:
        parse_expression("1 + r^2", {"r": sp.Symbol("r")}, field="flow.x")
    assert "r**2" in str(ei.value)
    text = 'name = "m"\n[state]\nnames = ["r"]\n[flow]\nr = "-r^3"\n'
    with pytest.raises(ModelSyntaxError, match=r"column 3.*write \*\*"):
        hybavg.model.files.loads(text)


def test_compare_plot_says_when_def1_fails() -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from hybavg.averaging import _scipy_true_fixed_point, compare, plot_comparison

    cmp = compare("counterexample", [0.01, 0.02], true_map=_scipy_true_fixed_point)
    ax = Figure().subplots()
    plot_comparison(cmp, ax=ax)
    assert "Def. 1 fails" in ax.get_title() and "Thm. 1 does not apply" in ax.get_title()
    ok = compare("hopper", [0.01, 0.02])
    ax2 = Figure().subplots()
    plot_comparison(ok, ax=ax2)
    assert "Def. 1" not in ax2.get_title()
    assert np.all(np.isfinite(ok.error))


def test_report_figures_say_when_def1_fails() -> None:
    import matplotlib

    matplotlib.use("Agg")
    from hybavg.averaging import _scipy_true_fixed_point, compare
    from hybavg.report import figure_convergence, figure_multipliers

    rep = analyze("counterexample")
    assert rep.condition("vi_c").status == "fail"
    cmp = compare("counterexample", [0.01, 0.02], true_map=_scipy_true_fixed_point)
    for fig in (figure_convergence(cmp, rep), figure_multipliers(cmp, rep)):
        texts = [t.get_text() for t in fig.texts]
        assert any("Def. 1 fails: (vi)(c)" in t and "Thm. 1 does not apply" in t for t in texts), texts
