"""Helpers shared by the subcommands of the ``hybavg`` command line."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._json import json_safe
from ..errors import ModelError, ParameterError

if TYPE_CHECKING:
    from ..model import HybridSystem


def _value(text: str) -> float:
    """A number, or a constant expression in the model-file syntax (``pi/2``, ``2*E``, ``sqrt(2)``)."""
    try:
        return float(text)
    except ValueError:
        pass
    from ..model.expressions import parse_expression

    expr = parse_expression(text, {})      # the model files' whitelist parser: data, never eval
    value = complex(expr.evalf(17))
    if value.imag != 0 or not math.isfinite(value.real):
        raise ValueError(f"{text!r} is not a finite real number")
    return value.real


def parse_assignments(items: Sequence[Any] | None, what: str = "--param") -> dict[str, float]:
    """Parse ``NAME=VALUE`` strings into floats; raises ParameterError with the offending item.

    VALUE is a number or a constant expression as in model files (``pi/2``); items may be nested
    lists (``--x0 h=1 v=0`` after :func:`join_assignment_lists`) and comma-separated.
    """
    out: dict[str, float] = {}
    flat: list[str] = []

    def walk(x: Any) -> None:
        if isinstance(x, list | tuple):
            for y in x:
                walk(y)
        else:
            flat.append(str(x))
    walk(list(items or ()))
    for item in flat:
        for part in item.split(","):
            if not part.strip():
                continue
            name, sep, value = part.partition("=")
            name = name.strip()
            if not sep or not name:
                raise ParameterError(f"{what} {part!r}: expected NAME=VALUE")
            try:
                out[name] = _value(value.strip())
            except (ValueError, TypeError, ModelError):
                raise ParameterError(f"{what} {part!r}: {value.strip()!r} is not a number or a constant "
                                     "expression (such as pi/2)") from None
    return out


#: Options whose values are NAME=VALUE assignments.
ASSIGNMENT_OPTIONS = ("--param", "-p", "--x0", "--guess", "-g")


def join_assignment_lists(argv: Sequence[str]) -> list[str]:
    """``--x0 h=1 v=0`` -> ``--x0 h=1,v=0`` (the form of the usage line), for every assignment option.

    A token after such an option is taken as one more assignment while it contains ``=`` and does
    not start with ``-``; the repeated (``--x0 h=1 --x0 v=0``) and comma forms are unchanged.
    """
    out: list[str] = []
    i = 0
    argv = list(argv)
    while i < len(argv):
        tok = argv[i]
        out.append(tok)
        i += 1
        flag, eq, _ = tok.partition("=")
        if tok in ASSIGNMENT_OPTIONS or (eq and flag in ASSIGNMENT_OPTIONS and flag.startswith("--")):
            if tok in ASSIGNMENT_OPTIONS:
                if i >= len(argv):
                    break
                out.append(argv[i])
                i += 1
            while i < len(argv) and "=" in argv[i] and not argv[i].startswith("-"):
                out[-1] = out[-1] + "," + argv[i]
                i += 1
    return out


def load_from_args(args: argparse.Namespace) -> HybridSystem:
    """The model named by ``args.model`` with ``args.param`` overrides applied."""
    from ..model.files import load_model

    return load_model(args.model, **parse_assignments(getattr(args, "param", None)))


def add_model_arguments(p: argparse.ArgumentParser) -> None:
    """MODEL and --param, shared by every command that takes a model."""
    p.add_argument("model", metavar="MODEL", help="built-in model name (see `hybavg models`) or a .toml path")
    p.add_argument("--param", "-p", action="append", metavar="NAME=VALUE",
                   help="override a parameter (repeatable; also NAME=VALUE,NAME=VALUE)")


def print_json(data: Any) -> None:
    """Print JSON on stdout (the only thing a --json command prints there). Never NaN or Infinity:
    see :func:`json_safe`."""
    json.dump(json_safe(data), sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


def check_output_path(path: str, option: str, *, plot: bool = False) -> str:
    """``path`` if a file can be written there (checked before any long computation), else a
    ParameterError naming the option, the path and what was expected. With ``plot=True`` the suffix
    must be an image format matplotlib writes (none: PNG)."""
    if not path or path.endswith(("/", os.sep)) or Path(path).is_dir():
        raise ParameterError(f"{option} {path!r}: is a directory (or empty); expected a file name such as "
                             f"{'plot.png' if plot else 'out.csv'}")
    parent = Path(path).parent
    if not parent.is_dir():
        raise ParameterError(f"{option} {path!r}: directory {str(parent)!r} does not exist")
    if plot:
        from matplotlib.backend_bases import FigureCanvasBase

        suffix = Path(path).suffix.lower().lstrip(".")
        formats = FigureCanvasBase.get_supported_filetypes()
        if suffix and suffix not in formats:
            raise ParameterError(f"{option} {path!r}: unknown image format {suffix!r} (supported: "
                                 f"{', '.join(sorted(formats))})")
    return path
