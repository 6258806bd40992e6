"""Results where people read them: str() equals the CLI's text, Markdown for notebooks, LaTeX for papers,
and the compare table with complex eigenvalues aligned."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

import hybavg
from hybavg.averaging import Comparison
from hybavg.cli import main


@pytest.fixture(scope="module")
def hopper_report():
    return hybavg.analyze("hopper")


def test_str_is_the_cli_text(hopper_report, capsys) -> None:
    assert main(["analyze", "hopper"]) == 0
    assert capsys.readouterr().out == str(hopper_report) + "\n"


def test_str_comparison_is_the_cli_text(capsys) -> None:
    cmp = hybavg.compare("hopper", [0.02, 0.05])
    assert main(["compare", "hopper", "--eps", "0.02,0.05"]) == 0
    assert capsys.readouterr().out == str(cmp) + "\n"


def test_markdown_repr(hopper_report) -> None:
    md = hopper_report._repr_markdown_()
    assert "verdict **STABLE**" in md
    rows = [ln for ln in md.splitlines() if ln.startswith("| (")]
    assert [r.split(" | ")[0] for r in rows] == ["| (i)", "| (ii)", "| (iii)", "| (iv)", "| (v)(a)", "| (v)(b)",
                                                 "| (vi)(a)", "| (vi)(b)", "| (vi)(c)"]
    assert all(r.count(" | ") == 2 for r in rows)       # a '|' inside a detail would break the table
    fp = hybavg.return_map("hopper").fixed_point()
    assert "| a | 0.04 |" in fp._repr_markdown_()


def test_to_latex_closed_forms(hopper_report) -> None:
    tex = hopper_report.to_latex()
    assert tex.startswith(r"\begin{align*}") and tex.endswith(r"\end{align*}")
    assert tex.count("{") == tex.count("}")
    # each closed form there is SymPy's LaTeX of the report's own expression
    assert sp.latex(hopper_report.averaged_field.expr[0]) in tex
    assert r"\varepsilon" in tex and "eps" not in tex.replace(r"\varepsilon", "")
    w = hopper_report.orthogonal_reset.W_expr[0, 0]
    assert sp.latex(w) in tex and "-0.33377927" in tex
    lines = tex.splitlines()[1:-1]
    assert len(lines) == 6 and all(" &= " in ln for ln in lines)
    assert all(ln.endswith(r"\\") for ln in lines[:-1]) and not lines[-1].endswith(r"\\")


def test_compare_table_aligns_complex_eigenvalues() -> None:
    z = np.array([0.9 + 0.123456j, 0.9 - 0.123456j])
    cmp = Comparison(model="m", eps=np.array([0.01, 0.1]), true_eigenvalues=(z, np.array([0.5, 0.25])),
                     predicted_eigenvalues=(z * 1.0001, np.array([0.5, 0.25])), error=np.array([1e-4, 0.0]),
                     slope=None, true_fixed_points=(np.zeros(2), np.zeros(2)), method="test")
    rows = str(cmp).splitlines()[1:4]
    starts = {r.index("predicted") if "predicted" in r else None for r in rows[:1]}
    ends = {len(r) for r in rows}
    assert len(ends) == 1                                # every row as long as the header
    # the predicted column starts at the same place in every row
    head = rows[0]
    col = head.index("predicted")
    for r in rows[1:]:
        assert r[col - 2:col] == "  " and r[col] != " "
    assert starts == {col}
    assert "0.9+0.123456j, 0.9-0.123456j" in rows[1]
    assert cmp.to_latex().count(r"\\") == 3 and cmp._repr_markdown_().count("\n| ") == 3


def test_compare_cli_fit_max_eps(capsys) -> None:
    assert main(["compare", "hopper", "--eps", "0.01,0.02,0.1", "--fit-max-eps", "0.03", "--json"]) == 0
    import json

    d = json.loads(capsys.readouterr().out)
    err = np.array(d["error"])
    want = math.log(err[1] / err[0]) / math.log(2.0)     # the slope of the two points with eps <= 0.03
    assert d["slope"] == pytest.approx(want, rel=1e-12)
    assert main(["compare", "hopper", "--fit-max-eps", "-1"]) == 2
    assert "--fit-max-eps" in capsys.readouterr().err
