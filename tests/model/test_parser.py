"""The whitelist expression parser: what it accepts, what it refuses, and that it runs nothing."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import sympy as sp

from hybavg.errors import ModelSyntaxError, UnknownSymbolError
from hybavg.model.expressions import parse_expression, to_text

X, Y = sp.symbols("x y", real=True)
SYMS = {"x": X, "y": Y}


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("x + 2*y", X + 2 * Y),
        ("-x**2 / (1 + y)", -(X**2) / (1 + Y)),
        ("sin(x) * cos(y) - tan(x)", sp.sin(X) * sp.cos(Y) - sp.tan(X)),
        ("atan2(y, x) + sqrt(abs(x))", sp.atan2(Y, X) + sp.sqrt(sp.Abs(X))),
        ("exp(log(x)) + sinh(x) + cosh(y) + tanh(x)", sp.exp(sp.log(X)) + sp.sinh(X) + sp.cosh(Y) + sp.tanh(X)),
        ("min(x, y) + max(x, y, 1) + sign(x)", sp.Min(X, Y) + sp.Max(X, Y, 1) + sp.sign(X)),
        ("asin(x) + acos(x) + atan(x)", sp.asin(X) + sp.acos(X) + sp.atan(X)),
        ("pi*x + E", sp.pi * X + sp.E),
        ("+x", X),
        ("2.5e-3", sp.Float("2.5e-3")),
    ],
)
def test_accepts_whitelisted_syntax(text: str, expected: sp.Basic) -> None:
    got = parse_expression(text, SYMS)
    assert sp.simplify(got - expected) == 0


def test_comparisons_only_where_allowed() -> None:
    rel = parse_expression("x > pi/2", SYMS, allow_comparison=True)
    assert isinstance(rel, sp.StrictGreaterThan) and rel.rhs == sp.pi / 2
    with pytest.raises(ModelSyntaxError, match="comparisons"):
        parse_expression("x > 1", SYMS)
    with pytest.raises(ModelSyntaxError, match="chained"):
        parse_expression("0 < x < 1", SYMS, allow_comparison=True)


def test_round_trip_text() -> None:
    e = parse_expression("abs(x) + min(x, y)*sqrt(y)", SYMS)
    assert sp.simplify(parse_expression(to_text(e), SYMS) - e) == 0


HOSTILE = [
    "__import__('os').system('touch {marker}')",
    "().__class__.__bases__",
    "lambda: 0",
    "open('{marker}','w')",
    "a.b",
    "x[0]",
    "'text'",
    "exec('1')",
    "eval('1')",
    "[x for x in y]",
    "x if y else 1",
    "{{'a': 1}}",
    "x := 1",
    "x and y",
    "not x",
    "x @ y",
    "x // y",
    "x % y",
    "f(x)",
    "sin(x=1)",
    "sin",
    "True",
    "None",
    "__builtins__",
]


@pytest.mark.parametrize("template", HOSTILE)
def test_refuses_hostile_expressions_without_running_them(template: str, tmp_path: Path) -> None:
    marker = tmp_path / "X"
    text = template.format(marker=marker)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        with pytest.raises(ModelSyntaxError) as info:
            parse_expression(text, {**SYMS, "a": sp.Symbol("a")}, source="m.toml", field="flow.x")
    finally:
        os.chdir(cwd)
    assert not marker.exists()
    assert not (tmp_path / "X").exists()
    msg = str(info.value)
    assert "m.toml" in msg and "flow.x" in msg


def test_error_has_position() -> None:
    with pytest.raises(ModelSyntaxError) as info:
        parse_expression("x + y.real", SYMS, field="flow.x")
    assert info.value.position is not None and info.value.position[0] == 1
    assert "column" in str(info.value)


def test_unknown_name_is_unknown_symbol_error() -> None:
    with pytest.raises(UnknownSymbolError, match="'z'"):
        parse_expression("x + z", SYMS, field="flow.x")


def test_size_and_depth_limits() -> None:
    with pytest.raises(ModelSyntaxError, match="10000"):
        parse_expression("x+" * 50_000 + "x", SYMS)
    with pytest.raises(ModelSyntaxError, match="nested"):
        parse_expression("(" * 500 + "x" + ")" * 500, SYMS)
    with pytest.raises(ModelSyntaxError, match="nested"):
        parse_expression("-" * 3000 + "x", SYMS)
    # 90 levels are fine
    assert parse_expression("(" * 90 + "x" + ")" * 90, SYMS) == X


@pytest.mark.parametrize("bad", ["", "   ", "x +", "1 2", "x)"])
def test_malformed(bad: str) -> None:
    with pytest.raises(ModelSyntaxError):
        parse_expression(bad, SYMS)


def test_non_string_values() -> None:
    assert parse_expression(3, SYMS) == 3
    assert parse_expression(0.5, SYMS) == sp.Float(0.5)
    with pytest.raises(ModelSyntaxError, match="boolean"):
        parse_expression(True, SYMS)
    with pytest.raises(ModelSyntaxError, match="list"):
        parse_expression([1], SYMS)


@pytest.mark.parametrize(("text", "where"), [
    ("x + foo(y)", (1, 5)),
    ("   x + foo(y)", (1, 8)),
    ("\n  (x +\n foo(y))", (3, 2)),
    ("\n\n    foo(y) + x", (3, 5)),
    ("  x + 'a'", (1, 7)),
    ("  x ^ 2", (1, 5)),
])
def test_error_positions_count_leading_blanks(text: str, where: tuple[int, int]) -> None:
    """Line and column (from 1) point into the text as written, leading blanks and newlines included."""
    with pytest.raises(ModelSyntaxError) as info:
        parse_expression(text, SYMS)
    assert info.value.position == where
