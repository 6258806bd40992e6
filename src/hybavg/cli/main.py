"""The ``hybavg`` command line. A thin layer: every command calls the library and prints its result.

Errors raised on purpose (:class:`hybavg.HybavgError`) and bad command-line arguments are printed as
one line on stderr with exit code 2; any other exception (a bug) as one line with exit code 3;
``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from ..errors import HybavgError
from .common import join_assignment_lists

# Subcommand modules. Each provides add_parser(subparsers) (or add_parsers) and sets a `func` default.
# A module listed here that cannot be imported is an error, not a missing command.
_COMMAND_MODULES = ("models", "simulate", "returnmap", "analyze", "report", "continuation", "derive", "sweep")


class _StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """Progress messages of the 'hybavg' logger on stderr, one line each."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)
        self.setFormatter(logging.Formatter("hybavg: %(message)s"))


def _configure_logging(quiet: bool) -> None:
    log = logging.getLogger("hybavg")
    for h in list(log.handlers):
        if isinstance(h, _StderrHandler):
            log.removeHandler(h)
    if not quiet:
        h = _StderrHandler()
        h.setLevel(logging.INFO)
        log.addHandler(h)
        log.setLevel(logging.INFO)
    else:
        h = _StderrHandler()
        h.setLevel(logging.WARNING)
        log.addHandler(h)
    log.propagate = False


# ---------------------------------------------------------------------------- main
class _Parser(argparse.ArgumentParser):
    """argparse with the CLI's error convention: one line on stderr, exit code 2 (no usage block;
    ``hybavg COMMAND --help`` shows it). Subcommand parsers inherit the class."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"hybavg: error: {self.prog}: {message} (see `{self.prog} --help`)\n")


def _join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--atol -1e-12`` as ``--atol=-1e-12``: argparse takes a token that starts with '-' and is not
    a plain decimal (``-1e-12``, ``-inf``) for an option, and then reports a confusing "expected one
    argument"; joined, the value reaches the option and is judged on its merits."""
    out: list[str] = []
    for tok in argv:
        prev = out[-1] if out else ""
        if tok.startswith("-") and prev.startswith("--") and "=" not in prev and prev != "--":
            try:
                float(tok)
            except ValueError:
                pass
            else:
                out[-1] = f"{prev}={tok}"
                continue
        out.append(tok)
    return out


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand."""
    parser = _Parser(
        prog="hybavg",
        description="Hybrid dynamical averaging (De, Burden, Koditschek): analysis, simulation, return maps.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress messages on stderr (compiles, stages); errors are still printed")
    parser.add_argument("--version", action="version", version=f"hybavg {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for modname in _COMMAND_MODULES:
        mod = importlib.import_module(f"hybavg.cli.{modname}")
        adder: Callable[[Any], Any] | None = getattr(mod, "add_parsers", None) or getattr(mod, "add_parser", None)
        if adder is None:
            raise RuntimeError(f"hybavg.cli.{modname} defines no add_parser(s)")
        adder(sub)
    for sp_ in sub.choices.values():  # --quiet / --debug also after the subcommand
        have = {o for a in sp_._actions for o in a.option_strings}
        if "--quiet" not in have:
            sp_.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                             help="no progress messages on stderr")
        if "--debug" not in have:
            sp_.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                             help="show tracebacks on errors")
    return parser


def _version() -> str:
    from .. import __version__

    return __version__


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hybavg`` console script."""
    parser = build_parser()
    args = parser.parse_args(join_assignment_lists(_join_negative_values(sys.argv[1:] if argv is None else argv)))
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    _configure_logging(bool(args.quiet))
    try:
        return int(args.func(args) or 0)
    except HybavgError as exc:
        if args.debug:
            raise
        print(f"hybavg: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hybavg: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except (Exception, RecursionError, MemoryError) as exc:  # a bug, not bad input: still one line
        if args.debug:
            raise
        text = " ".join(str(exc).split())[:300]
        print(f"hybavg: internal error: {type(exc).__name__}: {text} (please report it; rerun with --debug "
              "for the traceback)", file=sys.stderr)
        return 3


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
