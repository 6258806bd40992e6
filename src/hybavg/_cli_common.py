"""Helpers shared by the subcommands of the ``hybavg`` command line."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .errors import ParameterError
from .model import HybridSystem
from .modelfile import load_model


def parse_assignments(items: Sequence[str] | None, what: str = "--param") -> dict[str, float]:
    """Parse ``NAME=VALUE`` strings into floats; raises ParameterError with the offending item."""
    out: dict[str, float] = {}
    for item in items or ():
        for part in item.split(","):
            if not part.strip():
                continue
            name, sep, value = part.partition("=")
            name = name.strip()
            if not sep or not name:
                raise ParameterError(f"{what} {part!r}: expected NAME=VALUE")
            try:
                out[name] = float(value)
            except ValueError:
                raise ParameterError(f"{what} {part!r}: {value.strip()!r} is not a number") from None
    return out


def load_from_args(args: argparse.Namespace) -> HybridSystem:
    """The model named by ``args.model`` with ``args.param`` overrides applied."""
    return load_model(args.model, **parse_assignments(getattr(args, "param", None)))


def add_model_arguments(p: argparse.ArgumentParser) -> None:
    """MODEL and --param, shared by every command that takes a model."""
    p.add_argument("model", metavar="MODEL", help="built-in model name (see `hybavg models`) or a .toml path")
    p.add_argument("--param", "-p", action="append", metavar="NAME=VALUE",
                   help="override a parameter (repeatable; also NAME=VALUE,NAME=VALUE)")


def json_safe(data: Any) -> Any:
    """``data`` with every non-finite float (NaN, +-Infinity, which JSON cannot hold) replaced by
    null; when any was replaced and ``data`` is a mapping, a ``"non_finite"`` entry maps the JSON path
    of each null to why it is null (``"nan"``, ``"inf"`` or ``"-inf"``: the quantity could not be
    computed as a finite number)."""
    found: dict[str, str] = {}

    def walk(v: Any, path: str) -> Any:
        if isinstance(v, bool) or v is None or isinstance(v, str | int):
            return v
        if isinstance(v, float):
            if math.isfinite(v):
                return v
            found[path or "$"] = "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
            return None
        if isinstance(v, Mapping):
            return {k: walk(x, f"{path}.{k}" if path else str(k)) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [walk(x, f"{path}[{i}]") for i, x in enumerate(v)]
        if hasattr(v, "tolist"):  # NumPy scalars and arrays
            return walk(v.tolist(), path)
        return v

    out = walk(data, "")
    if found and isinstance(out, dict):
        out["non_finite"] = found
    return out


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
