"""Helpers shared by the subcommands of the ``hybavg`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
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


def print_json(data: Any) -> None:
    """Print JSON on stdout (the only thing a --json command prints there)."""
    json.dump(data, sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")
