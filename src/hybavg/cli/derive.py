"""``hybavg derive``: the averageable model derived from a physical one, with the equivalence check.

A thin layer over :func:`hybavg.derive.derive` and :meth:`hybavg.derive.Derivation.check`; the
model file is written by :func:`hybavg.model.writer.dump`. :func:`derived_from_args` is what
``hybavg analyze MODEL --oscillator MODE:EXPR`` uses.
"""

from __future__ import annotations

import argparse
from typing import Any

from ..averaging.folded import NumericallyFoldedModel
from ..derive import Derivation, EquivalenceCheck, declared_oscillator, derive, parse_oscillator_spec
from ..model import HybridSystem
from ..model.expressions import to_text
from ..model.writer import dump
from .common import add_model_arguments, load_from_args, print_json

__all__ = ["add_oscillator_argument", "add_parser", "derived_from_args", "format_check", "format_derivation",
           "run_derive"]


def add_oscillator_argument(p: argparse.ArgumentParser, *, required: bool) -> None:
    """``--oscillator MODE:EXPR`` and the options of the phase-amplitude chart."""
    p.add_argument("--oscillator", required=required, metavar="MODE:EXPR",
                   help="the mode whose flow is y'' + omega^2 y = eps g, and y as an expression in the states "
                        "(e.g. stance:z0-z); the other modes are folded into the reset (default: the model "
                        "file's [oscillator] table, if it has one)")
    p.add_argument("--omega", metavar="EXPR", help="the frequency (default: read off the flow at eps = 0)")
    p.add_argument("--eps-name", metavar="NAME", help="the parameter that is eps (default: eps)")
    p.add_argument("--convention", choices=("sin", "cos"), default=None,
                   help="sin: y = a sin(psi), y' = a omega cos(psi), as the paper's hopper (default); "
                        "cos: y = a cos(psi), y' = -a omega sin(psi)")
    p.add_argument("--numeric", action="store_true",
                   help="fold the other modes numerically even when SymPy can solve them")


def add_parser(subparsers: Any) -> None:
    """Add the ``derive`` subcommand."""
    p = subparsers.add_parser(
        "derive", help="derive the averageable phase-amplitude model from a physical one and check it",
        description="Phase-amplitude form of an oscillator mode (derived by SymPy), the other modes folded into "
                    "the reset, and the true return maps of both models compared (fixed point, multipliers).")
    add_model_arguments(p)
    add_oscillator_argument(p, required=False)
    p.add_argument("--out", metavar="FILE.toml", help="write the derived model file")
    p.add_argument("--no-check", action="store_true", help="skip the return-map comparison")
    p.add_argument("--json", action="store_true", help="print JSON (only that, on stdout)")
    p.set_defaults(func=run_derive)


def _derive(system: HybridSystem, args: argparse.Namespace) -> Derivation:
    spec = getattr(args, "oscillator", None)
    mode, expr = parse_oscillator_spec(spec) if spec else (None, None)
    return derive(system, mode, expr, omega=getattr(args, "omega", None), eps=getattr(args, "eps_name", None),
                  convention=getattr(args, "convention", None), numeric=True if getattr(args, "numeric", False)
                  else None)


def derived_from_args(args: argparse.Namespace) -> HybridSystem | NumericallyFoldedModel:
    """The model of ``args`` with ``--oscillator`` (or the file's ``[oscillator]`` table) applied; the
    model itself when neither is given. A numeric fold gives the :class:`NumericallyFoldedModel`
    (what ``analyze`` and ``compare`` take)."""
    system = load_from_args(args)
    if not getattr(args, "oscillator", None) and declared_oscillator(system) is None:
        return system
    return _derive(system, args).averageable


def format_derivation(der: Derivation) -> str:
    """Chart, g, the derived equations and the notes, as text."""
    f = der.form
    lines = [f"derived model: {der.system.name}   (from {f.source.name}, mode {f.mode}; other modes: {der.method})"]
    y = to_text(f.coordinate)
    if f.convention == "sin":
        lines.append(f"chart: y = {y} = {f.amplitude}*sin({f.phase}), y' = {f.amplitude}*omega*cos({f.phase}), "
                     f"omega = {to_text(f.omega)}   ({f.amplitude} > 0)")
    else:
        lines.append(f"chart: y = {y} = {f.amplitude}*cos({f.phase}), y' = -{f.amplitude}*omega*sin({f.phase}), "
                     f"omega = {to_text(f.omega)}   ({f.amplitude} > 0)")
    lines.append("  " + ", ".join(f"{s} = {to_text(e)}" for s, e in f.chart.items()))
    lines.append(f"y'' + omega^2 y = {f.eps}*g with g = {to_text(f.g)}")
    lines += der.equations()
    for step in der.steps:
        lines.append(f"folded mode {step.mode} (guard {step.guard}): {step.method}; {step.detail}")
    lines += [f"note: {n}" for n in der.notes]
    return "\n".join(lines)


def format_check(c: EquivalenceCheck) -> str:
    """The equivalence check's numbers, as text."""
    def eig(v: Any) -> str:
        return ", ".join(f"{complex(z).real:.12g}" if abs(complex(z).imag) < 1e-14 else f"{complex(z):.12g}"
                         for z in v)
    fd = ", ".join(f"{k} = {v:.12g}" for k, v in c.derived_fixed_point.items())
    fo = ", ".join(f"{k} = {v:.12g}" for k, v in c.original_fixed_point.items())
    fn = ", ".join(f"{k} = {v:.12g}" for k, v in c.original_in_new_coordinates.items())
    return "\n".join([
        f"equivalence check at eps = {c.eps:g} (true return maps, exact Jacobians):",
        f"  derived  on {c.derived_section}: fixed point ({fd}); multipliers {eig(c.derived_multipliers)}",
        f"  original on {c.original_section}: fixed point ({fo}) -> after its reset, in the chart ({fn}); "
        f"multipliers {eig(c.original_multipliers)}",
        f"  |fixed point gap| = {c.fixed_point_gap:.3g}, |multiplier gap| = {c.multiplier_gap:.3g} "
        f"(tolerance {c.tolerance:g}): {'the models agree' if c.agree else 'THE MODELS DISAGREE'}",
    ])


def run_derive(args: argparse.Namespace) -> int:
    """Run ``hybavg derive``."""
    der = _derive(load_from_args(args), args)
    check = None if args.no_check or der.entry_guard is None else der.check()
    if args.out:
        f = der.form
        dump(der.system, args.out, comment=(
            f"Derived by `hybavg derive` from the model {f.source.name!r}: mode {f.mode!r} in phase-amplitude\n"
            f"coordinates, {to_text(f.coordinate)} = {f.amplitude} {f.convention}({f.phase}) ({f.convention} "
            f"convention), valid for {f.amplitude} > 0; other modes folded into the reset ({der.method})."))
    if args.json:
        print_json({"model": der.system.name, "method": der.method,
                    "equations": der.equations(), "notes": list(der.notes),
                    "g": to_text(der.form.g), "chart": {s: to_text(e) for s, e in der.form.chart.items()},
                    "check": None if check is None else check.to_dict(), "out": args.out})
        return 0 if check is None or check.agree else 1
    print(format_derivation(der))
    if check is not None:
        print(format_check(check))
    elif der.entry_guard is None:
        print("equivalence check: none (the original model has no cycle through other modes)")
    if args.out:
        print(f"model file written to {args.out}")
    return 0 if check is None or check.agree else 1
