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
from collections.abc import Callable, Mapping

import sympy as sp

from .errors import ModelSyntaxError, UnknownSymbolError

MAX_LENGTH = 10_000
MAX_DEPTH = 100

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
_CMPOPS: dict[type, Callable[[sp.Expr, sp.Expr], sp.Basic]] = {
    ast.Lt: lambda a, b: sp.StrictLessThan(a, b),
    ast.Gt: lambda a, b: sp.StrictGreaterThan(a, b),
    ast.LtE: lambda a, b: sp.LessThan(a, b),
    ast.GtE: lambda a, b: sp.GreaterThan(a, b),
}


class _Converter:
    def __init__(self, symbols: Mapping[str, sp.Symbol], *, source: str | None, field: str | None,
                 allow_comparison: bool) -> None:
        self.symbols = symbols
        self.source = source
        self.field = field
        self.allow_comparison = allow_comparison

    def fail(self, node: ast.AST | None, message: str,
             cls: type[ModelSyntaxError] = ModelSyntaxError) -> ModelSyntaxError:
        pos = None
        if node is not None and hasattr(node, "lineno"):
            pos = (int(node.lineno), int(getattr(node, "col_offset", 0)) + 1)
        return cls(message, source=self.source, field=self.field, position=pos)

    def convert(self, node: ast.AST, depth: int = 0) -> sp.Basic:
        if depth > MAX_DEPTH:
            raise self.fail(node, f"expression nested deeper than {MAX_DEPTH} levels")
        if isinstance(node, ast.Expression):
            return self.convert(node.body, depth + 1)
        if isinstance(node, ast.Constant):
            value = node.value
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise self.fail(node, f"only numbers are allowed as literals, not {type(value).__name__}"
                                      f" {value!r}")
            return sp.Integer(value) if isinstance(value, int) else sp.Float(repr(value))
        if isinstance(node, ast.Name):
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
        if isinstance(node, ast.BinOp):
            op = _BINOPS.get(type(node.op))
            if op is None:
                raise self.fail(node, f"operator {type(node.op).__name__} is not allowed"
                                      " (allowed: + - * / **)")
            left = self.convert(node.left, depth + 1)
            right = self.convert(node.right, depth + 1)
            return op(left, right)  # type: ignore[arg-type]
        if isinstance(node, ast.UnaryOp):
            operand = self.convert(node.operand, depth + 1)
            if isinstance(node.op, ast.USub):
                return -operand  # type: ignore[operator]
            if isinstance(node.op, ast.UAdd):
                return operand
            raise self.fail(node, f"unary operator {type(node.op).__name__} is not allowed")
        if isinstance(node, ast.Call):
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
            return ctor(*args)
        if isinstance(node, ast.Compare):
            if not self.allow_comparison:
                raise self.fail(node, "comparisons are allowed only in 'where' regions")
            if len(node.ops) != 1:
                raise self.fail(node, "chained comparisons are not allowed; write one inequality each")
            op = _CMPOPS.get(type(node.ops[0]))
            if op is None:
                raise self.fail(node, f"comparison {type(node.ops[0]).__name__} is not allowed"
                                      " (allowed: < > <= >=)")
            left = self.convert(node.left, depth + 1)
            right = self.convert(node.comparators[0], depth + 1)
            return op(left, right)  # type: ignore[arg-type]
        raise self.fail(node, f"{type(node).__name__} is not allowed in an expression")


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
        For anything outside the whitelist, with the source, field and position.
    """
    if isinstance(text, bool):
        raise ModelSyntaxError(f"expected an expression, got boolean {text!r}", source=source, field=field)
    if isinstance(text, int | float):
        return sp.Integer(text) if isinstance(text, int) else sp.Float(repr(float(text)))
    if not isinstance(text, str):
        raise ModelSyntaxError(f"expected an expression string, got {type(text).__name__}",
                               source=source, field=field)
    if len(text) > MAX_LENGTH:
        raise ModelSyntaxError(f"expression has {len(text)} characters; at most {MAX_LENGTH} are allowed",
                               source=source, field=field)
    if not text.strip():
        raise ModelSyntaxError("empty expression", source=source, field=field)
    # A cheap bracket-depth check first, so the parser itself never recurses deeply.
    depth = 0
    for i, ch in enumerate(text):
        if ch in "([{":
            depth += 1
            if depth > MAX_DEPTH:
                raise ModelSyntaxError(f"expression nested deeper than {MAX_DEPTH} levels",
                                       source=source, field=field, position=(1, i + 1))
        elif ch in ")]}":
            depth -= 1
    if "^" in text:
        # '^' would parse as bitwise xor with its own precedence ("1 + r^2" is "(1 + r) ^ 2"), so
        # the error would point at the start of the expression: point at the caret instead.
        i = text.index("^")
        line = text.count("\n", 0, i) + 1
        col = i - (text.rfind("\n", 0, i) + 1) + 1
        raise ModelSyntaxError("'^' is not a power operator here: write ** (e.g. r**2 for r squared)",
                               source=source, field=field, position=(line, col))
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (RecursionError, MemoryError):
        raise ModelSyntaxError(f"expression nested deeper than {MAX_DEPTH} levels", source=source,
                               field=field) from None
    except (SyntaxError, ValueError) as exc:
        pos = None
        if isinstance(exc, SyntaxError) and exc.lineno is not None:
            pos = (int(exc.lineno), int(exc.offset or 0))
        msg = exc.msg if isinstance(exc, SyntaxError) else str(exc)
        raise ModelSyntaxError(f"not a valid expression: {msg}", source=source, field=field,
                               position=pos) from None
    conv = _Converter(symbols, source=source, field=field, allow_comparison=allow_comparison)
    try:
        return conv.convert(tree)
    except RecursionError:
        raise ModelSyntaxError(f"expression nested deeper than {MAX_DEPTH} levels", source=source,
                               field=field) from None


def to_text(expr: sp.Basic) -> str:
    """Render an expression in the model-file syntax (which ``parse_expression`` reads back)."""
    return sp.sstr(expr).replace("Abs(", "abs(").replace("Min(", "min(").replace("Max(", "max(")
