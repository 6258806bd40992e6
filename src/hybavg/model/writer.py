"""Writing model files: TOML text from a :class:`~hybavg.model.HybridSystem`.

The inverse of :func:`hybavg.model.files.loads` for the layout of ``docs/model-files.md``: every
expression is printed in the model-file syntax (as :func:`hybavg.model.expressions.to_text`, but with each
float written as ``repr`` of its float64 value, so that the whitelist parser reads back the same
number), strings are TOML basic strings, parameter values are written with ``repr`` (the shortest
text that reads back to the same float). :func:`same_system` compares two systems
field by field (``HybridSystem`` itself compares by identity), so ``same_system(loads(dumps(s)), s)``
is the round-trip property.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import sympy as sp
from sympy.printing.str import StrPrinter

from ..errors import ModelFileError
from .system import DEFAULT_MODE, HybridSystem

__all__ = ["dump", "dumps", "same_system"]


class _FilePrinter(StrPrinter):
    """The model-file syntax, with every float printed as the shortest text of its float64 value.

    Compiled code evaluates numbers in float64 and the parser reads a literal as a Python float,
    so ``repr(float(f))`` is exact for the model; ``sstr`` prints a Float with its own decimal
    precision, which can be too few digits to give back the same float64.
    """

    def _print_Float(self, expr: sp.Float) -> str:
        return repr(float(expr))


def to_text(expr: sp.Basic) -> str:
    """An expression in the model-file syntax (read back by :func:`hybavg.model.expressions.parse_expression`)."""
    text = _FilePrinter().doprint(expr)
    return text.replace("Abs(", "abs(").replace("Min(", "min(").replace("Max(", "max(")


def _f64(e: sp.Basic) -> sp.Basic:
    """Every Float rounded to float64, the precision a model's numbers have in compiled code."""
    floats = e.atoms(sp.Float)
    return e.xreplace({f: sp.Float(float(f)) for f in floats}) if floats else e


def _same(a: sp.Basic, b: sp.Basic) -> bool:
    return bool(_f64(a) == _f64(b))


def _same_all(a: tuple[sp.Basic, ...], b: tuple[sp.Basic, ...]) -> bool:
    return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))


def _s(text: str) -> str:
    """A TOML basic string (JSON string escapes are valid TOML escapes)."""
    return json.dumps(str(text), ensure_ascii=True)


def _key(name: str) -> str:
    # model names are identifiers (checked when the system was built), so bare keys are safe
    return name


def _num(v: float) -> str:
    text = repr(float(v))
    if text in ("inf", "-inf", "nan"):  # pragma: no cover - parameters are finite by construction
        raise ModelFileError(f"parameter value {v} cannot be written")
    return text


def _expr_table(lines: list[str], states: Sequence[str], exprs: Sequence[sp.Basic]) -> None:
    for s, e in zip(states, exprs, strict=True):
        lines.append(f"{_key(s)} = {_s(to_text(e))}")


def dumps(system: HybridSystem, *, comment: str = "") -> str:
    """The model-file (TOML) text of ``system``.

    Parameters
    ----------
    system : HybridSystem
    comment : str
        Written first, each line prefixed with ``# `` (say where the model comes from).

    Returns
    -------
    str
        Text that :func:`hybavg.model.files.loads` reads back to an equal system (:func:`same_system`).
    """
    lines: list[str] = [f"# {c}".rstrip() for c in comment.splitlines()] if comment else []
    lines.append(f"name = {_s(system.name)}")
    if system.description:
        lines.append(f"description = {_s(system.description)}")
    avg = system.averaging
    lines.append("[state]")
    if avg is not None:
        lines.append(f"phase = {_s(avg.phase)}")
        lines.append("slow = [" + ", ".join(_s(s) for s in avg.slow) + "]")
    else:
        lines.append("names = [" + ", ".join(_s(s) for s in system.states) + "]")
    if system.params:
        lines.append("[parameters]")
        lines += [f"{_key(k)} = {_num(v)}" for k, v in system.params.items()]
    if avg is not None:
        lines.append("[averaging]")
        lines.append(f"eps = {_s(avg.eps)}")
        fp = ", ".join(f"{_key(k)} = {_s(to_text(avg.fixed_point[k]))}" for k in (avg.phase, *avg.slow))
        lines.append(f"fixed_point = {{ {fp} }}")
    if system.definitions:
        lines.append("[definitions]")
        lines += [f"{_key(k)} = {_s(to_text(v))}" for k, v in system.definitions.items()]
    single = len(system.modes) == 1 and system.modes[0].name == DEFAULT_MODE
    for m in system.modes:
        prefix = "" if single else "modes."
        if not single:
            lines += ["", "[[modes]]", f"name = {_s(m.name)}"]
        lines.append(f"[{prefix}flow]")
        _expr_table(lines, system.states, m.flow)
        for g in m.guards:
            lines.append(f"[[{prefix}guards]]")
            lines.append(f"name = {_s(g.name)}")
            lines.append(f"expr = {_s(to_text(g.expr))}")
            lines.append(f"direction = {_s(g.direction)}")
            if g.where:
                lines.append("where = [" + ", ".join(_s(to_text(w)) for w in g.where) + "]")
            if not single:
                lines.append(f"to = {_s(str(g.target))}")
            lines.append(f"[{prefix}guards.reset]")
            _expr_table(lines, system.states, g.reset)
    return "\n".join(lines) + "\n"


def dump(system: HybridSystem, path: str | Path, *, comment: str = "") -> None:
    """Write ``system`` as a model file (see :func:`dumps`)."""
    try:
        Path(path).write_text(dumps(system, comment=comment), encoding="utf-8")
    except OSError as exc:
        raise ModelFileError(f"cannot write model file {str(path)!r}: {exc.strerror or exc}") from None


def same_system(a: HybridSystem, b: HybridSystem) -> bool:
    """Field-by-field equality of two systems; ``source`` is ignored.

    Expressions are compared structurally, with every float rounded to float64 first (a Float made
    by arithmetic on literals can carry a few more bits than the float64 it stands for).
    """
    if (a.name, a.description, a.states, dict(a.params)) != (b.name, b.description, b.states, dict(b.params)):
        return False
    if list(a.definitions) != list(b.definitions) or not all(
            _same(a.definitions[k], b.definitions[k]) for k in a.definitions):
        return False
    if a.mode_names != b.mode_names:
        return False
    for ma, mb in zip(a.modes, b.modes, strict=True):
        if not _same_all(tuple(ma.flow), tuple(mb.flow)) or len(ma.guards) != len(mb.guards):
            return False
        for ga, gb in zip(ma.guards, mb.guards, strict=True):
            if (ga.name, ga.direction, ga.target) != (gb.name, gb.direction, gb.target):
                return False
            if not (_same(ga.expr, gb.expr) and _same_all(tuple(ga.reset), tuple(gb.reset))
                    and _same_all(tuple(ga.where), tuple(gb.where))):
                return False
    if (a.averaging is None) != (b.averaging is None):
        return False
    if a.averaging is not None and b.averaging is not None:
        x, y = a.averaging, b.averaging
        if (x.phase, tuple(x.slow), x.eps) != (y.phase, tuple(y.slow), y.eps):
            return False
        if not _same_all(x.fixed_point_exprs(), y.fixed_point_exprs()):
            return False
    return True


def describe(system: HybridSystem) -> dict[str, Any]:
    """A JSON-safe description of a system: states, parameters, definitions, modes, averaging data."""
    modes = []
    for m in system.modes:
        modes.append({
            "name": m.name,
            "flow": {s: to_text(e) for s, e in zip(system.states, m.flow, strict=True)},
            "guards": [{
                "name": g.name,
                "expr": to_text(g.expr),
                "direction": g.direction,
                "where": [to_text(w) for w in g.where],
                "reset": {s: to_text(e) for s, e in zip(system.states, g.reset, strict=True)},
                "to": g.target,
            } for g in m.guards],
        })
    out: dict[str, Any] = {
        "name": system.name,
        "description": system.description,
        "source": system.source,
        "states": list(system.states),
        "parameters": dict(system.params),
        "definitions": {k: to_text(v) for k, v in system.definitions.items()},
        "modes": modes,
        "averaging": None,
    }
    if system.averaging is not None:
        a = system.averaging
        out["averaging"] = {"phase": a.phase, "slow": list(a.slow), "eps": a.eps,
                            "fixed_point": {k: to_text(v) for k, v in a.fixed_point.items()}}
    return out
