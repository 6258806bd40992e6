"""Property tests of the expression parser: any text gives a SymPy expression or a ModelSyntaxError
(never another exception), and generated whitelisted expressions parse to what they say."""

from __future__ import annotations

import numpy as np
import sympy as sp
from hypothesis import given
from hypothesis import strategies as st

from hybavg.errors import ModelError, ModelSyntaxError
from hybavg.model.expressions import FUNCTIONS, parse_expression, to_text
from hybavg.model.files import loads

X, Y = sp.symbols("x y", real=True)
SYMS = {"x": X, "y": Y}

ALPHABET = st.sampled_from(list("xy0123456789.+-*/()eE_ ,<>=[]{}'\"\\:;!@#$%^&|~`?abcdefghijklmnopqrstuvwz"))


@given(st.text(ALPHABET, max_size=60))
def test_any_text_parses_or_raises_syntax_error(text: str) -> None:
    try:
        out = parse_expression(text, SYMS, allow_comparison=True)
    except ModelSyntaxError:
        return
    assert isinstance(out, sp.Basic)
    assert out.free_symbols <= {X, Y}


@given(st.text(max_size=80))
def test_any_unicode_parses_or_raises_syntax_error(text: str) -> None:
    try:
        out = parse_expression(text, SYMS)
    except ModelSyntaxError as exc:
        assert str(exc)  # a message, never an empty error
        return
    assert isinstance(out, sp.Basic) and out.free_symbols <= {X, Y}


def _not_finite_real(e: sp.Basic) -> bool:
    if not e.is_number:
        return False
    try:
        z = complex(sp.N(e, 17))
    except (TypeError, ValueError, OverflowError):
        return True
    return z.imag != 0 or not np.isfinite(z.real)


UNARY = [name for name, (_, counts) in FUNCTIONS.items() if 1 in counts]


def exprs() -> st.SearchStrategy[tuple[str, sp.Basic]]:
    leaves = st.one_of(
        st.sampled_from([("x", X), ("y", Y), ("pi", sp.pi)]),
        st.integers(0, 9).map(lambda n: (str(n), sp.Integer(n))),
    )

    def extend(children: st.SearchStrategy[tuple[str, sp.Basic]]) -> st.SearchStrategy[tuple[str, sp.Basic]]:
        binop = st.tuples(children, st.sampled_from(["+", "-", "*"]), children).map(
            lambda t: (f"({t[0][0]} {t[1]} {t[2][0]})",
                       {"+": t[0][1] + t[2][1], "-": t[0][1] - t[2][1], "*": t[0][1] * t[2][1]}[t[1]]))
        call = st.tuples(st.sampled_from(UNARY), children).map(
            lambda t: (f"{t[0]}({t[1][0]})", FUNCTIONS[t[0]][0](t[1][1])))
        neg = children.map(lambda c: (f"-({c[0]})", -c[1]))
        return st.one_of(binop, call, neg)

    return st.recursive(leaves, extend, max_leaves=12)


@given(exprs())
def test_generated_expressions_parse_exactly(pair: tuple[str, sp.Basic]) -> None:
    text, want = pair
    try:
        got = parse_expression(text, SYMS)
    except ModelSyntaxError:
        # refused only when some constant in it is not a finite real number (asin(pi), log(0), sqrt(-1))
        assert any(_not_finite_real(sub) for sub in sp.preorder_traversal(want)), text
        return
    assert got == want
    # what we print reads back to the same expression
    # what we print reads back to the same expression (SymPy may group a sign differently:
    # -(x + y)*sin(x) reads back as (-x - y)*sin(x))
    assert sp.expand(parse_expression(to_text(got), SYMS) - got) == 0


@given(st.text(ALPHABET, max_size=40), st.sampled_from(["flow.v", "reset", "expr", "where", "param"]))
def test_model_files_with_junk_raise_model_errors_only(junk: str, where: str) -> None:
    base = {
        "flow.v": 'name = "b"\n[state]\nnames = ["h", "v"]\n[flow]\nh = "v"\nv = "JUNK"\n',
        "reset": 'name = "b"\n[state]\nnames = ["h"]\n[flow]\nh = "1"\n[[guards]]\nname = "g"\nexpr = "h"\n'
                 '[guards.reset]\nh = "JUNK"\n',
        "expr": 'name = "b"\n[state]\nnames = ["h"]\n[flow]\nh = "1"\n[[guards]]\nname = "g"\nexpr = "JUNK"\n'
                '[guards.reset]\nh = "h"\n',
        "where": 'name = "b"\n[state]\nnames = ["h"]\n[flow]\nh = "1"\n[[guards]]\nname = "g"\nexpr = "h"\n'
                 'where = ["JUNK"]\n[guards.reset]\nh = "h"\n',
        "param": 'name = "b"\n[state]\nnames = ["h"]\n[parameters]\nc = JUNK\n[flow]\nh = "1"\n',
    }[where]
    text = base.replace("JUNK", junk.replace("\\", "\\\\").replace('"', '\\"'))
    try:
        system = loads(text)
    except ModelError as exc:
        assert str(exc)
        return
    assert system.states and system.modes  # junk that happens to be valid gives a valid system
