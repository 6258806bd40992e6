"""Start-up cost: what ``import hybavg`` and a command import, and that the lazy command line still
offers every subcommand (the package's names are imported on first use, PEP 562; the CLI imports
only the module of the command being run; its timings are in benchmarks/RESULTS.md)."""

from __future__ import annotations

import importlib
import json
import os
import re
import subprocess
import sys

import pytest

import hybavg
from hybavg.cli import main as cli_main
from hybavg.cli.main import _COMMANDS, build_parser, chosen_command

from .._paths import SRC

# Imported by a symbolic step (SymPy), a plot (matplotlib), a compile or a cache load (Numba), or
# an analysis (SciPy's solvers); none of them by `import hybavg`.
HEAVY = ("sympy", "matplotlib", "numba", "llvmlite", "scipy", "numpy")
# library modules that `hybavg returnmap` does not need
NOT_FOR_RETURNMAP = ("hybavg.averaging", "hybavg.averaged", "hybavg.continuation", "hybavg.derive",
                     "hybavg.sweep", "hybavg.report", "hybavg.plotting", "hybavg.simulate", "matplotlib",
                     "scipy.optimize", "scipy.integrate", "hybavg.cli.analyze", "hybavg.cli.sweep")


def fresh_modules(code: str) -> list[str]:
    """The modules loaded after running ``code`` in a new interpreter (printed as JSON on stderr,
    the last line, so that a command's own output on stdout does not interfere)."""
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", code + "\nimport sys, json\n"
                        "print(json.dumps(sorted(sys.modules)), file=sys.stderr)"],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return list(json.loads(r.stderr.strip().splitlines()[-1]))


def loaded(mods: list[str], names: tuple[str, ...]) -> list[str]:
    return [n for n in names if any(m == n or m.startswith(n + ".") for m in mods)]


def test_import_hybavg_imports_no_heavy_dependency() -> None:
    mods = fresh_modules("import hybavg")
    assert loaded(mods, HEAVY) == []
    assert sorted(m for m in mods if m.startswith("hybavg")) == ["hybavg", "hybavg.errors"]


def test_help_imports_no_heavy_dependency_and_lists_every_command() -> None:
    mods = fresh_modules("from hybavg.cli.main import build_parser\n"
                         "build_parser(None).format_help()")
    assert loaded(mods, HEAVY) == []
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "hybavg", "--help"], env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0
    listed = [line.split()[0] for line in r.stdout.splitlines() if re.match(r"    \S", line)]
    assert listed == list(_COMMANDS)


def test_returnmap_loads_only_what_it_needs() -> None:
    mods = fresh_modules("from hybavg.cli import main\n"
                         "assert main(['-q', 'returnmap', 'hopper', '--json']) == 0")
    assert loaded(mods, NOT_FOR_RETURNMAP) == []
    assert "hybavg.return_map" in mods and "hybavg.cli.returnmap" in mods


def test_the_help_table_is_the_modules_help() -> None:
    """The static table that lists the subcommands says what their modules say, in their order."""
    full = build_parser("")
    sub = next(a for a in full._actions if a.dest == "command")
    assert [(c.dest, c.help) for c in sub._choices_actions] == [(k, h) for k, (_, h) in _COMMANDS.items()]
    assert build_parser(None).format_help() == full.format_help()
    for name in _COMMANDS:
        assert build_parser(name).format_help() == full.format_help()


@pytest.mark.parametrize("name", list(_COMMANDS))
def test_every_subcommand_help(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli_main([name, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: hybavg {name} ")
    sub = next(a for a in build_parser("")._actions if a.dest == "command")
    assert out == sub.choices[name].format_help()


@pytest.mark.parametrize("argv", [
    ["returnmap", "hopper", "--guess", "a=0.05", "--tol", "1e-10", "-q"],
    ["-q", "simulate", "hopper", "--x0", "psi=0,a=0.05", "--t-max", "3"],
    ["--debug", "compare", "hopper", "--eps", "0.01,0.02"],
    ["sweep", "hopper", "--grid", "k=0.2:0.8:3", "--param", "eps=0.1"],
    ["hopper"],
])
def test_lazy_parser_parses_as_the_full_one(argv: list[str]) -> None:
    command = chosen_command(argv)
    assert command == next(a for a in argv if not a.startswith("-"))
    lazy = vars(build_parser(command).parse_args(argv))
    full = vars(build_parser("").parse_args(argv))
    assert lazy.pop("func") is full.pop("func")
    assert lazy == full


def test_chosen_command() -> None:
    assert chosen_command(["-q", "--debug", "returnmap", "hopper"]) == "returnmap"
    assert chosen_command(["--", "models"]) == "models"
    assert chosen_command(["--version"]) is None
    assert chosen_command([]) is None


def test_unknown_command_is_one_line_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli_main(["returnmaps", "hopper"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "invalid choice: 'returnmaps'" in err


def test_lazy_names_are_the_eager_ones() -> None:
    """Every public name resolves; dir() lists them; a function named as its module stays the function
    after the module is imported; an unknown name is an AttributeError naming it."""
    assert set(hybavg.__all__) <= set(dir(hybavg))
    for name in hybavg.__all__:
        assert getattr(hybavg, name) is not None
    importlib.import_module("hybavg.simulate")  # binds the submodule on the package: must stay the function

    assert callable(hybavg.simulate) and hybavg.simulate is sys.modules["hybavg.simulate"].simulate
    for name in ("continuation", "derive", "return_map", "simulate", "sweep"):
        assert getattr(hybavg, name) is getattr(sys.modules[f"hybavg.{name}"], name)
    from hybavg import ReturnMap, plotting

    assert ReturnMap is sys.modules["hybavg.return_map"].ReturnMap and plotting is sys.modules["hybavg.plotting"]
    assert hybavg.model.files is sys.modules["hybavg.model.files"]
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        hybavg.no_such_name  # noqa: B018


def test_lazy_import_in_a_fresh_process() -> None:
    """The same in a new interpreter, where nothing was imported before (the test process has)."""
    mods = fresh_modules("import hybavg\nfrom hybavg import simulate, return_map, Branch\n"
                         "import hybavg.sweep\n"
                         "assert callable(hybavg.sweep) and callable(simulate) and callable(return_map)\n"
                         "assert hybavg.averaging.analyze is hybavg.analyze")
    assert "hybavg.continuation" in mods and "hybavg.sweep" in mods
