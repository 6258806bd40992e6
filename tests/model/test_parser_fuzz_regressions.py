"""Replays of the coverage-guided fuzz run of the expression parser (tests/fuzz/fuzz_expr.py).

Every input of the kept corpus (tests/fuzz/corpus: the seeds plus the inputs the fuzzer found to
reach new code) and every crash the fuzzer has found (CRASHES; a crash file's bytes, added here
when one is found and fixed) must give a SymPy expression over the declared symbols or a
ModelSyntaxError with a message. Decoding as in the harness, without atheris.
"""

from __future__ import annotations

import pytest
import sympy as sp

from hybavg.errors import ModelSyntaxError
from hybavg.model.expressions import parse_expression

from .._paths import ROOT

CORPUS = ROOT / "tests" / "fuzz" / "corpus"
X, Y = sp.symbols("x y", real=True)
SYMS = {"x": X, "y": Y}

# bytes of the crash files the fuzzer found (docs/testing.md), each fixed: a comparison inside an
# arithmetic expression reached SymPy (TypeError "Relational cannot be used in Add")
CRASHES: list[bytes] = [
    bytes.fromhex("252878202920" "2d322a2a382d322a2a372d322a2a332b282b28782029202d312a2a332b2878202920"
                  "2d31332b282b28782029202d312a7820292a782029202d312a2a332b28783e2d792f3129"),
]


@pytest.mark.parametrize("text", ["(x) + (x > y)", "sin(x < 1)", "-(x > 0)", "(x > y) < 1", "2*(x <= y)",
                                  "(x > y)**2"])
def test_a_comparison_inside_an_expression_is_a_syntax_error(text: str) -> None:
    with pytest.raises(ModelSyntaxError, match="whole 'where' entry"):
        parse_expression(text, SYMS, allow_comparison=True)


def test_a_whole_comparison_still_parses() -> None:
    assert parse_expression("(x > y)", SYMS, allow_comparison=True) == sp.StrictGreaterThan(X, Y)


def decode(data: bytes) -> tuple[str, bool]:
    allow = bool(data[:1]) and bool(data[0] & 1)
    return data[1:].decode("utf-8", "replace")[:200], allow


def check(data: bytes) -> None:
    text, allow = decode(data)
    try:
        out = parse_expression(text, SYMS, allow_comparison=allow)
    except ModelSyntaxError as exc:
        assert str(exc)
        return
    assert isinstance(out, sp.Basic) and out.free_symbols <= {X, Y}, (text, out)


def test_corpus_is_there() -> None:
    assert len(list(CORPUS.iterdir())) >= 3


@pytest.mark.parametrize("name", sorted(p.name for p in CORPUS.iterdir()))
def test_corpus_input(name: str) -> None:
    check((CORPUS / name).read_bytes())


@pytest.mark.parametrize("data", CRASHES)
def test_crash_input(data: bytes) -> None:
    check(data)


def test_decoding_matches_the_harness() -> None:
    # the harness's decode is this one (kept in sync by hand: atheris is not importable in CI)
    src = (ROOT / "tests" / "fuzz" / "fuzz_expr.py").read_text(encoding="utf-8")
    assert 'data[1:].decode("utf-8", "replace")[:200]' in src and "data[0] & 1" in src
    assert decode(b"\x01x > y") == ("x > y", True) and decode(b"\x02x") == ("x", False) and decode(b"") == ("", False)
