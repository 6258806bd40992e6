"""Safe parsing of model expressions into SymPy.

Expressions in model files are data. They are parsed with Python's :mod:`ast` (parsing only builds a
tree; nothing is evaluated) and every node is checked against a whitelist before it is turned into a
SymPy expression by our own code. ``eval``, ``exec`` and ``sympify`` are never applied to the text.

Accepted: numbers, names (states, parameters, definitions, ``pi``, ``E``), ``+ - * / **``, unary
``+``/``-``, parentheses, calls of whitelisted functions, and (for ``where`` regions only) single
comparisons ``<``, ``>``, ``<=``, ``>=``.
"""

from __future__ import annotations

import ast
import math
import sys
import threading
import time
import warnings
from collections.abc import Callable, Mapping

import sympy as sp

from ..errors import ModelSyntaxError, UnknownSymbolError

MAX_LENGTH = 10_000
MAX_DEPTH = 100
#: Largest integer exponent accepted (``x**1024`` is allowed, ``x**1025`` and ``10**10**10`` are not), so
#: that SymPy never evaluates a power of astronomical size.
MAX_INT_EXPONENT = 1024
#: Largest size (bits of numerator or denominator) of an exact constant built while parsing; beyond
#: float range anyway (2**1024 ~ 1.8e308), so nothing representable is lost.
MAX_CONSTANT_BITS = 1100
#: Wall-clock budget (seconds) for turning one expression into SymPy.
TIME_BUDGET = 5.0

# whitelisted functions: name -> (SymPy constructor, allowed argument counts)
FUNCTIONS: dict[str, tuple[Callable[..., sp.Expr], tuple[int, ...]]] = {
    "sin": (sp.sin, (1,)),
    "cos": (sp.cos, (1,)),
    "tan": (sp.tan, (1,)),
    "asin": (sp.asin, (1,)),
    "acos": (sp.acos, (1,)),
    "atan": (sp.atan, (1,)),
    "atan2": (sp.atan2, (2,)),
    "sinh": (sp.sinh, (1,)),
    "cosh": (sp.cosh, (1,)),
    "tanh": (sp.tanh, (1,)),
    "exp": (sp.exp, (1,)),
    "log": (sp.log, (1,)),
    "sqrt": (sp.sqrt, (1,)),
    "abs": (sp.Abs, (1,)),
    "min": (sp.Min, (2, 3, 4, 5, 6, 7, 8)),
    "max": (sp.Max, (2, 3, 4, 5, 6, 7, 8)),
    "sign": (sp.sign, (1,)),
}
CONSTANTS: dict[str, sp.Expr] = {"pi": sp.pi, "E": sp.E}
RESERVED = frozenset(FUNCTIONS) | frozenset(CONSTANTS)

_BINOPS: dict[type, Callable[[sp.Expr, sp.Expr], sp.Expr]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}
# Left-associative operators whose chains (a + b - c + ...) are converted iteratively, as one
# n-ary SymPy Add / Mul: a flat sum of many terms is not "deep".
_ADDITIVE = (ast.Add, ast.Sub)
_MULTIPLICATIVE = (ast.Mult, ast.Div)
# ast.parse recurses once per link of a left-nested chain; MAX_LENGTH characters hold at most
# MAX_LENGTH // 2 links. Deep right-nesting (unary chains, x**x**...) is refused by the parser itself.
_PARSE_RECURSION = MAX_LENGTH + 2_000
_PARSE_LOCK = threading.Lock()

_CMPOPS: dict[type, Callable[[sp.Expr, sp.Expr], sp.Basic]] = {
    ast.Lt: lambda a, b: sp.StrictLessThan(a, b),
    ast.Gt: lambda a, b: sp.StrictGreaterThan(a, b),
    ast.LtE: lambda a, b: sp.LessThan(a, b),
    ast.GtE: lambda a, b: sp.GreaterThan(a, b),
}


class _Converter:
    """AST -> SymPy for the whitelisted grammar; one method per kind of node (:attr:`_HANDLERS`).

    ``shift`` = (lines, columns) that the parsed text lost at its start (leading blanks), added to
    every reported position so that it points into the text as the user wrote it.
    """

    def __init__(self, symbols: Mapping[str, sp.Symbol], *, source: str | None, field: str | None,
                 allow_comparison: bool, shift: tuple[int, int] = (0, 0)) -> None:
        self.symbols = symbols
        self.source = source
        self.field = field
        self.allow_comparison = allow_comparison
        self.shift = shift
        self.deadline = time.monotonic() + TIME_BUDGET

    def fail(self, node: ast.AST | None, message: str,
             cls: type[ModelSyntaxError] = ModelSyntaxError) -> ModelSyntaxError:
        pos = None
        if node is not None and hasattr(node, "lineno"):
            pos = _shifted(int(node.lineno), int(getattr(node, "col_offset", 0)) + 1, self.shift)
        return cls(message, source=self.source, field=self.field, position=pos)

    def convert(self, node: ast.AST, depth: int = 0) -> sp.Basic:
        if depth > MAX_DEPTH:
            raise self.fail(node, f"expression nested deeper than {MAX_DEPTH} levels")
        if isinstance(node, ast.Expression):
            return self.convert(node.body, depth + 1)
        if isinstance(node, ast.Constant):
            return self.constant(node)
        if isinstance(node, ast.Name):
            return self.name(node)
        if time.monotonic() > self.deadline:
            raise self.fail(node, f"expression takes longer than {TIME_BUDGET:g} s to read; simplify it")
        handler = self._HANDLERS.get(type(node))
        if handler is None:
            raise self.fail(node, f"{type(node).__name__} is not allowed in an expression")
        return handler(self, node, depth)  # type: ignore[operator]

    def constant(self, node: ast.Constant) -> sp.Basic:
        value = node.value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(node, f"only numbers are allowed as literals, not {type(value).__name__}"
                                  f" {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise self.fail(node, f"the number {value!r} is out of the floating-point range "
                                  "(about 1e-308 to 1e308)")
        if isinstance(value, int) and value.bit_length() > MAX_CONSTANT_BITS:
            raise self.fail(node, f"the integer {_short(sp.Integer(value))} is out of the "
                                  "floating-point range (at most about 1.8e308)")
        return sp.Integer(value) if isinstance(value, int) else sp.Float(repr(value))

    def name(self, node: ast.Name) -> sp.Basic:
        name = node.id
        if name.startswith("__"):
            raise self.fail(node, f"dunder name {name!r} is not allowed")
        if name in CONSTANTS:
            return CONSTANTS[name]
        if name in FUNCTIONS:
            raise self.fail(node, f"function {name!r} must be called")
        if name not in self.symbols:
            known = ", ".join(sorted(self.symbols)) or "none"
            raise self.fail(node, cls=UnknownSymbolError, message=f"unknown name {name!r} (expected a state,"
                            f" parameter or definition; known: {known})")
        return self.symbols[name]

    def binop(self, node: ast.BinOp, depth: int) -> sp.Basic:
        op = _BINOPS.get(type(node.op))
        if op is None:
            raise self.fail(node, f"operator {type(node.op).__name__} is not allowed"
                                  " (allowed: + - * / **)")
        if isinstance(node.op, (*_ADDITIVE, *_MULTIPLICATIVE)):
            return self.chain(node, depth)
        left = self.convert(node.left, depth + 1)
        right = self.convert(node.right, depth + 1)
        self.check_power(node, left, right)
        return self.checked(node, op(left, right))  # type: ignore[arg-type]

    def unaryop(self, node: ast.UnaryOp, depth: int) -> sp.Basic:
        operand = self.convert(node.operand, depth + 1)
        if isinstance(node.op, ast.USub):
            return -operand  # type: ignore[operator]
        if isinstance(node.op, ast.UAdd):
            return operand
        raise self.fail(node, f"unary operator {type(node.op).__name__} is not allowed")

    def call(self, node: ast.Call, depth: int) -> sp.Basic:
        func = node.func
        if not isinstance(func, ast.Name):
            raise self.fail(node, "only calls of whitelisted functions by name are allowed")
        if func.id not in FUNCTIONS:
            raise self.fail(node, f"function {func.id!r} is not allowed (allowed: "
                                  f"{', '.join(sorted(FUNCTIONS))})")
        if node.keywords:
            raise self.fail(node, "keyword arguments are not allowed")
        ctor, counts = FUNCTIONS[func.id]
        if len(node.args) not in counts:
            raise self.fail(node, f"{func.id} takes {' or '.join(map(str, counts[:2]))}"
                                  f"{'...' if len(counts) > 2 else ''} arguments, got {len(node.args)}")
        args = [self.convert(a, depth + 1) for a in node.args]
        return self.checked(node, ctor(*args))

    def compare(self, node: ast.Compare, depth: int) -> sp.Basic:
        if not self.allow_comparison:
            raise self.fail(node, "comparisons are allowed only in 'where' regions")
        if depth > 1:
            # (x) + (x > y), sin(x < 1), -(x > 0): SymPy has no arithmetic on relations
            raise self.fail(node, "a comparison must be the whole 'where' entry (such as \"x > 0\"), "
                                  "not part of a larger expression")
        if len(node.ops) != 1:
            raise self.fail(node, "chained comparisons are not allowed; write one inequality each")
        op = _CMPOPS.get(type(node.ops[0]))
        if op is None:
            raise self.fail(node, f"comparison {type(node.ops[0]).__name__} is not allowed"
                                  " (allowed: < > <= >=)")
        left = self.convert(node.left, depth + 1)
        right = self.convert(node.comparators[0], depth + 1)
        try:
            return op(left, right)  # type: ignore[arg-type]
        except TypeError as exc:  # SymPy refuses to order non-real values
            raise self.fail(node, f"cannot compare {to_text(left)} with {to_text(right)}: {exc}") from None

    _HANDLERS = {ast.BinOp: binop, ast.UnaryOp: unaryop, ast.Call: call, ast.Compare: compare}

    def chain(self, node: ast.BinOp, depth: int) -> sp.Basic:
        """A left-nested chain of + and - (or of * and /) as one n-ary Add (Mul), without recursion
        along the chain, so that its length does not count as nesting depth."""
        kinds = _ADDITIVE if isinstance(node.op, _ADDITIVE) else _MULTIPLICATIVE
        links: list[tuple[ast.operator, ast.expr]] = []
        cur: ast.expr = node
        while isinstance(cur, ast.BinOp) and isinstance(cur.op, kinds):
            links.append((cur.op, cur.right))
            cur = cur.left
        parts = [self.convert(cur, depth + 1)]
        for op, right in reversed(links):
            value = self.convert(right, depth + 1)
            if isinstance(op, ast.Sub):
                value = -value  # type: ignore[operator]
            elif isinstance(op, ast.Div):
                if value == 0:
                    raise self.fail(right, f"division by zero ({to_text(value)})")
                value = 1 / value  # type: ignore[operator]
            parts.append(value)
        out = sp.Add(*parts) if kinds is _ADDITIVE else sp.Mul(*parts)
        return self.checked(node, out)

    def check_power(self, node: ast.AST, base: sp.Basic, exponent: sp.Basic) -> None:
        """Refuse, before SymPy evaluates it, a power whose integer exponent exceeds the limit."""
        if isinstance(exponent, sp.Integer) and abs(int(exponent)) > MAX_INT_EXPONENT \
                and base not in (sp.S.Zero, sp.S.One, sp.S.NegativeOne):
            raise self.fail(node, f"integer exponent {_short(exponent)} is too large (at most "
                                  f"{MAX_INT_EXPONENT} in absolute value)")
        if isinstance(exponent, sp.Number) and isinstance(base, sp.Number) and base != 0:
            # a numeric power: its size in decimal digits is |exponent| * log10|base|
            try:
                digits = abs(float(exponent)) * abs(math.log10(abs(float(base))))
            except (OverflowError, ValueError):
                digits = math.inf
            if digits > 400:
                raise self.fail(node, f"the constant {_short(base)}**{_short(exponent)} is out of the "
                                      "floating-point range (about 1e-308 to 1e308)")

    def checked(self, node: ast.AST, value: sp.Basic) -> sp.Basic:
        """``value`` if it is not a constant that is complex, undefined, infinite or out of range."""
        if value.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            raise self.fail(node, f"the expression is undefined or infinite ({to_text(value)})")
        if value.has(sp.I):
            raise self.fail(node, f"the expression is not real ({to_text(value)}); expected a real value")
        for atom in value.atoms(sp.Number):
            if isinstance(atom, sp.Rational) and max(atom.p.bit_length(), atom.q.bit_length()) > MAX_CONSTANT_BITS:
                raise self.fail(node, f"the constant {_short(atom)} is out of the floating-point range")
            if isinstance(atom, sp.Float) and not math.isfinite(float(atom)):
                raise self.fail(node, f"the constant {_short(atom)} overflows a float (at most about 1.8e308)")
        if value.is_number and not value.is_Number:
            try:
                c = complex(sp.N(value, 17))
            except (TypeError, ValueError, OverflowError):
                raise self.fail(node, f"the constant {to_text(value)} is not a real number") from None
            if c.imag != 0 and abs(c.imag) > 1e-15 * max(1.0, abs(c.real)):
                raise self.fail(node, f"the constant {to_text(value)} is not real (= {c}); expected a real value")
            if not math.isfinite(c.real):
                raise self.fail(node, f"the constant {to_text(value)} is not finite")
        return value


def _short(v: sp.Basic) -> str:
    """A number's text, shortened when it has very many digits."""
    text = str(v)
    return text if len(text) <= 40 else f"{text[:20]}...{text[-10:]} ({len(text)} characters)"


def _shifted(line: int, col: int, shift: tuple[int, int]) -> tuple[int, int]:
    """A (line, column) in the stripped text -> the same place in the text as written."""
    return (line + shift[0], col + (shift[1] if line == 1 else 0))


def _literal(text: bool | int | float, source: str | None, field: str | None) -> sp.Basic:
    """A number given directly (not as text)."""
    if isinstance(text, bool):
        raise ModelSyntaxError(f"expected an expression, got boolean {text!r}", source=source, field=field)
    if isinstance(text, float) and not math.isfinite(text):
        raise ModelSyntaxError(f"expected a finite number, got {text!r}", source=source, field=field)
    if isinstance(text, int) and text.bit_length() > MAX_CONSTANT_BITS:
        raise ModelSyntaxError(f"the integer {_short(sp.Integer(text))} is out of the floating-point "
                               "range (at most about 1.8e308)", source=source, field=field)
    return sp.Integer(text) if isinstance(text, int) else sp.Float(repr(float(text)))


def _check_text(text: str, source: str | None, field: str | None) -> None:
    """Cheap checks before the parser sees the text: length, blank, bracket depth (so that the parser
    itself never recurses deeply), and ``^`` (which Python reads as xor, with its own precedence:
    "1 + r^2" is "(1 + r) ^ 2", so the parser's error would point at the start; point at the caret)."""
    if len(text) > MAX_LENGTH:
        raise ModelSyntaxError(f"expression has {len(text)} characters; at most {MAX_LENGTH} are allowed",
                               source=source, field=field)
    if not text.strip():
        raise ModelSyntaxError("empty expression", source=source, field=field)
    depth = 0
    for i, ch in enumerate(text):
        if ch in "([{":
            depth += 1
            if depth > MAX_DEPTH:
                raise ModelSyntaxError(f"expression nested deeper than {MAX_DEPTH} levels",
                                       source=source, field=field, position=_position(text, i))
        elif ch in ")]}":
            depth -= 1
    if "^" in text:
        raise ModelSyntaxError("'^' is not a power operator here: write ** (e.g. r**2 for r squared)",
                               source=source, field=field, position=_position(text, text.index("^")))


def _position(text: str, i: int) -> tuple[int, int]:
    """(line, column), both from 1, of character ``i`` of ``text``."""
    return (text.count("\n", 0, i) + 1, i - (text.rfind("\n", 0, i) + 1) + 1)


def _parse_tree(text: str, source: str | None, field: str | None) -> tuple[ast.Expression, tuple[int, int]]:
    """Python's parser on the text without its leading blanks (which it would take for an indent),
    and the (lines, columns) those blanks took."""
    body = text.strip()
    lead = text[: len(text) - len(text.lstrip())]
    shift = (lead.count("\n"), len(lead) - (lead.rfind("\n") + 1))
    try:
        with _PARSE_LOCK:
            old_limit = sys.getrecursionlimit()
            sys.setrecursionlimit(max(old_limit, _PARSE_RECURSION))
            try:
                with warnings.catch_warnings():  # e.g. "invalid decimal literal": we raise our own error
                    warnings.simplefilter("ignore", SyntaxWarning)
                    return ast.parse(body, mode="eval"), shift
            finally:
                sys.setrecursionlimit(old_limit)
    except (RecursionError, MemoryError):
        raise ModelSyntaxError(f"expression nested deeper than {MAX_DEPTH} levels", source=source,
                               field=field) from None
    except (SyntaxError, ValueError) as exc:
        pos = None
        if isinstance(exc, SyntaxError) and exc.lineno is not None:
            pos = _shifted(int(exc.lineno), int(exc.offset or 0), shift)
        msg = exc.msg if isinstance(exc, SyntaxError) else str(exc)
        raise ModelSyntaxError(f"not a valid expression: {msg}", source=source, field=field,
                               position=pos) from None


def parse_expression(text: object, symbols: Mapping[str, sp.Symbol], *, source: str | None = None,
                     field: str | None = None, allow_comparison: bool = False) -> sp.Basic:
    """Parse ``text`` into a SymPy expression using only whitelisted syntax.

    Parameters
    ----------
    text : str or number
        The expression. Numbers (int, float) are accepted directly.
    symbols : mapping
        Names that may appear, mapped to their SymPy symbols.
    source, field : str, optional
        Where the text comes from (file name, field), used in error messages.
    allow_comparison : bool
        Whether a single comparison (a ``where`` inequality) is accepted.

    Raises
    ------
    ModelSyntaxError
        For anything outside the whitelist, with the source, field and position (line and column
        in the text as given, leading blanks included).
    """
    if isinstance(text, bool | int | float):
        return _literal(text, source, field)
    if not isinstance(text, str):
        raise ModelSyntaxError(f"expected an expression string, got {type(text).__name__}",
                               source=source, field=field)
    _check_text(text, source, field)
    tree, shift = _parse_tree(text, source, field)
    conv = _Converter(symbols, source=source, field=field, allow_comparison=allow_comparison, shift=shift)
    try:
        return conv.convert(tree)
    except RecursionError:
        raise ModelSyntaxError(f"expression nested deeper than {MAX_DEPTH} levels", source=source,
                               field=field) from None


def to_text(expr: sp.Basic) -> str:
    """Render an expression in the model-file syntax (which ``parse_expression`` reads back)."""
    return sp.sstr(expr).replace("Abs(", "abs(").replace("Min(", "min(").replace("Max(", "max(")
