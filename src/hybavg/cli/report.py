"""``hybavg report MODEL`` and ``hybavg hopper``: the averaging analysis end to end, as files.

A thin layer over :func:`hybavg.report.build_report` and :func:`hybavg.report.write_report`. One progress
line per stage goes to stderr; stdout gets the list of files written (or, with ``--json``, only
report.json's content).

::

    hybavg report MODEL [--out DIR] [--param NAME=VALUE ...] [--eps E1,E2,...] [--json]
    hybavg hopper [--out DIR] [--param ...] [--eps ...] [--json]
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["add_parsers", "run_hopper", "run_report"]


def _common(p: argparse.ArgumentParser, default_out: str) -> None:
    p.add_argument("--out", "-o", metavar="DIR", default=None, help=f"output directory (default: {default_out})")
    p.add_argument("--param", "-p", action="append", metavar="NAME=VALUE",
                   help="override a parameter (repeatable; also NAME=VALUE,NAME=VALUE or several after one flag; "
                        "VALUE may be a constant expression such as pi/2)")
    p.add_argument("--eps", default="0.01,0.02,0.05,0.1", metavar="E1,E2,...",
                   help="eps values of the prediction-against-truth study (default: 0.01,0.02,0.05,0.1)")
    p.add_argument("--json", action="store_true", help="print report.json's content on stdout (files are still "
                   "written)")


def add_parsers(subparsers: Any) -> None:
    """Add the ``report`` and ``hopper`` subcommands."""
    p = subparsers.add_parser(
        "report", help="write the whole analysis of a model as report.md/.html/.json and figures",
        description="Def. 1, f_bar, DR_bar, S0, S1, W, the verdict, the true fixed point and multipliers, the "
                    "prediction against truth over eps with its slope, and figures (PNG and PDF). For the "
                    "built-in hopper also the paper's Fig. 3 and a table of the claims of Sec. IV.")
    p.add_argument("model", metavar="MODEL", help="built-in model name (see `hybavg models`) or a .toml path")
    _common(p, "report-<model>")
    p.set_defaults(func=run_report)
    p = subparsers.add_parser(
        "hopper", help="the report of Sec. IV: the built-in hopper with the paper's parameters",
        description="`hybavg report hopper`: Sec. IV of the paper end to end, with Fig. 3 and the claims of "
                    "Sec. IV-C set against what hybavg computes.")
    _common(p, "report-hopper")
    p.set_defaults(func=run_hopper, model="hopper")


def run_report(args: argparse.Namespace) -> int:
    """Run ``hybavg report``."""
    import os

    import matplotlib

    matplotlib.use("Agg", force=False)
    from .._engine.warmup import compile_in_background
    from ..model.files import load_model
    from ..report import build_report, warm_figures, write_report
    from .analyze import _eps_list
    from .common import parse_assignments, print_json

    def say(msg: str) -> None:
        if not getattr(args, "quiet", False):
            print(msg, file=sys.stderr, flush=True)

    # On first use the engine compiles in a second process while this one reads the model, builds
    # its functions, does the symbolic analysis and readies matplotlib (hybavg._engine.warmup).
    compiling = compile_in_background()
    if compiling:
        say("hybavg report: compiling the engine in the background, in two processes (once per installation) ...")
    try:
        eps = _eps_list(args.eps)
        system = load_model(args.model, **parse_assignments(args.param))
        name = os.path.splitext(os.path.basename(str(args.model)))[0]
        out = args.out or f"report-{name}"
        if compiling:
            warm_figures()
        rep = build_report(system, eps_values=eps, progress=say)
        written = write_report(rep, out, progress=say)
    finally:
        for proc in compiling:
            if proc.poll() is None:  # the engine was never needed
                proc.terminate()
                proc.wait()
    say(f"hybavg report: done, {len(written)} files in {out}")
    if args.json:
        print_json(rep.to_dict())
    else:
        for key in sorted(written):
            print(written[key])
    return 0


def run_hopper(args: argparse.Namespace) -> int:
    """Run ``hybavg hopper`` (the report of the built-in hopper)."""
    args.model = "hopper"
    return run_report(args)
