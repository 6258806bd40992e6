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

# Subcommands: name -> (module of hybavg.cli that registers it, its one-line help), in the order of
# `hybavg --help`. Each module provides add_parser(subparsers) (or add_parsers, registering its
# commands in this order) and sets a `func` default. Only the module of the command being run is
# imported (each imports its part of the library: SymPy, SciPy, the engine); the others appear in
# `hybavg --help` from this table (tests/cli/test_startup.py checks it against the modules).
# A module listed here that cannot be imported is an error, not a missing command.
_COMMANDS: dict[str, tuple[str, str]] = {
    "models": ("models", "list the built-in models"),
    "show": ("models", "print a model's states, equations, parameters and averaging data"),
    "warmup": ("models", "compile the engine now (it is compiled once per installation, on first use otherwise)"),
    "simulate": ("simulate", "simulate a hybrid system (events, resets, Zeno detection)"),
    "returnmap": ("returnmap", "fixed point and multipliers of the true (flow-and-reset) return map"),
    "analyze": ("analyze", "check Def. 1 and give Thm. 1's prediction and Cor. 1's stability certificate"),
    "compare": ("analyze", "Thm. 1's predicted eigenvalues against the true return map's, over eps"),
    "report": ("report", "write the whole analysis of a model as report.md/.html/.json and figures"),
    "hopper": ("report", "the report of Sec. IV: the built-in hopper with the paper's parameters"),
    "continue": ("continuation", "continue a fixed point of the true return map in a parameter (eps by default)"),
    "derive": ("derive", "derive the averageable phase-amplitude model from a physical one and check it"),
    "sweep": ("sweep", "true fixed points and multipliers against Thm. 1's prediction over a parameter grid"),
}
_COMMAND_MODULES = tuple(dict.fromkeys(mod for mod, _ in _COMMANDS.values()))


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


def chosen_command(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv``: the first token that is not an option (the main parser's
    options take no values), or None."""
    for tok in argv:
        if tok == "--":
            continue
        if not tok.startswith("-"):
            return tok
    return None


def _add_modules(sub: Any, load: Callable[[str], bool]) -> None:
    """Each subcommand in the order of :data:`_COMMANDS`: the real parser from its module where
    ``load(module)``, else a placeholder with the same name and help (listed by ``hybavg --help``;
    never run, since the command being run is always loaded)."""
    done: set[str] = set()
    for name, (modname, help_) in _COMMANDS.items():
        if not load(modname):
            sub.add_parser(name, help=help_, add_help=False)
            continue
        if modname in done:
            continue
        done.add(modname)
        mod = importlib.import_module(f"hybavg.cli.{modname}")
        adder: Callable[[Any], Any] | None = getattr(mod, "add_parsers", None) or getattr(mod, "add_parser", None)
        if adder is None:
            raise RuntimeError(f"hybavg.cli.{modname} defines no add_parser(s)")
        adder(sub)


def build_parser(command: str | None = "") -> argparse.ArgumentParser:
    """The argument parser. By default (``command=""``) with every subcommand's full parser (each
    subcommand module imported); with ``command`` a name or None (as :func:`chosen_command` gives),
    only the module of that command is imported and the other subcommands are listed by name and help."""
    parser = _Parser(
        prog="hybavg",
        description="Hybrid dynamical averaging (De, Burden, Koditschek): analysis, simulation, return maps.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress messages on stderr (compiles, stages); errors are still printed")
    parser.add_argument("--version", action="version", version=f"hybavg {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = _COMMANDS.get(command or "", ("", ""))[0]
    _add_modules(sub, lambda modname: command == "" or modname == wanted)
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
    argv = join_assignment_lists(_join_negative_values(sys.argv[1:] if argv is None else argv))
    parser = build_parser(chosen_command(argv))
    args = parser.parse_args(argv)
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
