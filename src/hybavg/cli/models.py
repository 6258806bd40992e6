"""``hybavg models``, ``hybavg show`` and ``hybavg warmup``: the built-in models, one model's
equations, and compiling the engine ahead of time."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from ..model.files import builtin_models
from ..model.writer import describe
from .common import add_model_arguments, load_from_args, print_json


def add_parsers(sub: Any) -> None:
    """Register ``models``, ``show`` and ``warmup``."""
    p = sub.add_parser("models", help="list the built-in models")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_models)
    p = sub.add_parser("show", help="print a model's states, equations, parameters and averaging data")
    add_model_arguments(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_show)
    p = sub.add_parser("warmup", help="compile the engine now (it is compiled once per installation, on first use "
                                      "otherwise)")
    p.set_defaults(func=_cmd_warmup)


def _cmd_models(args: argparse.Namespace) -> int:
    models = builtin_models()
    if args.json:
        print_json([{"name": k, "description": v} for k, v in models.items()])
        return 0
    width = max(len(k) for k in models)
    for name, desc in models.items():
        print(f"{name:<{width}}  {desc}")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    system = load_from_args(args)
    d = describe(system)
    if args.json:
        print_json(d)
        return 0
    print(f"model: {system.name}" + (f"  ({system.source})" if system.source else ""))
    if system.description:
        print(f"  {system.description}")
    if system.averaging is not None:
        a = system.averaging
        print(f"states: {', '.join(system.states)}   (phase x1 = {a.phase}; slow x2 = {', '.join(a.slow)})")
    else:
        print(f"states: {', '.join(system.states)}")
    print("parameters:")
    for k, v in system.params.items():
        print(f"  {k} = {v:.12g}")
    if system.definitions:
        print("definitions:")
        for k, v in d["definitions"].items():
            print(f"  {k} := {v}")
    for m in d["modes"]:
        title = "flow" if len(system.modes) == 1 else f"mode {m['name']}: flow"
        print(f"{title}:")
        for s, e in m["flow"].items():
            print(f"  d{s}/dt = {e}")
        for g in m["guards"]:
            print(f"guard {g['name']}: {g['expr']} = 0, {g['direction']}"
                  + (f", where {' and '.join(g['where'])}" if g["where"] else "")
                  + (f", to mode {g['to']}" if len(system.modes) > 1 else ""))
            for s, e in g["reset"].items():
                print(f"  {s}+ = {e}")
    if d["averaging"] is not None:
        a = d["averaging"]
        fp = ", ".join(f"{k} = {v}" for k, v in a["fixed_point"].items())
        print(f"averaging: eps = {a['eps']}; fixed point x* = ({fp})")
    return 0


def _cmd_warmup(args: argparse.Namespace) -> int:
    from .._engine.warmup import compile_in_background, ensure_engine

    t0 = time.perf_counter()
    helpers = compile_in_background(processes=1)  # a second core takes the stages from the other end
    try:
        ensure_engine()
    finally:
        for proc in helpers:
            proc.wait()
    if not args.quiet:
        print(f"hybavg: the engine is compiled and cached ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    return 0
