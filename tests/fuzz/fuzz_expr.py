"""Coverage-guided fuzzing of the expression parser with atheris (not part of the test suite).

The property is the parser's contract: any text gives a SymPy expression over the declared symbols
or a ModelSyntaxError (with a message), never another exception, within the parser's time budget.
Run (atheris is not a dependency: ``pip install atheris`` into a development environment):

    python tests/fuzz/fuzz_expr.py -max_total_time=600 -timeout=20 tests/fuzz/corpus

Crashes are written as ``crash-*`` files; each one found is kept as a regression case in
tests/model/test_parser_fuzz_regressions.py. See docs/testing.md.
"""

from __future__ import annotations

import sys

import atheris

with atheris.instrument_imports(include=["hybavg"]):
    import sympy as sp

    from hybavg.errors import ModelSyntaxError
    from hybavg.model.expressions import parse_expression

X, Y = sp.symbols("x y", real=True)
SYMS = {"x": X, "y": Y}


def decode(data: bytes) -> tuple[str, bool]:
    """The parser input of a fuzz input: bit 0 of the first byte allows comparisons, the rest is
    UTF-8 (invalid bytes replaced), at most 200 characters. Plain Python, so that the corpus and
    any crash replay without atheris (tests/model/test_parser_fuzz_regressions.py)."""
    allow = bool(data[:1]) and bool(data[0] & 1)
    return data[1:].decode("utf-8", "replace")[:200], allow


def one_input(data: bytes) -> None:
    text, allow = decode(data)
    try:
        out = parse_expression(text, SYMS, allow_comparison=allow)
    except ModelSyntaxError as exc:
        if not str(exc):
            raise AssertionError(f"empty ModelSyntaxError for {text!r}") from None
        return
    if not isinstance(out, sp.Basic) or not out.free_symbols <= {X, Y}:
        raise AssertionError(f"{text!r} -> {out!r}")


def main() -> None:
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
