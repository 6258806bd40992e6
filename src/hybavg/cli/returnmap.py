"""``hybavg returnmap``: the true return map's fixed point and multipliers on the command line.

A thin layer over :func:`hybavg.return_map.return_map` and :meth:`ReturnMap.fixed_point`. With
``--json`` only :meth:`FixedPoint.to_dict` (plus the model's name) is printed on stdout. Errors are
hybavg exceptions; the main CLI prints them as one line on stderr with exit code 2.

::

    hybavg returnmap MODEL [--param NAME=VALUE ...] [--guess NAME=VALUE ...] [--section GUARD]
                           [--on reset|guard] [--coords NAMES] [--tol TOL] [--json]
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..return_map import FixedPoint, return_map
from .common import parse_assignments, print_json

__all__ = ["add_parser", "format_fixed_point", "run"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``returnmap`` subcommand to an argparse subparsers object (sets ``func=run``)."""
    p = subparsers.add_parser(
        "returnmap", help="fixed point and multipliers of the true (flow-and-reset) return map",
        description="Newton's method on the true return map P (eq. (10) (equiv)) with its exact Jacobian "
                    "(variational equations and the saltation correction of eq. (3) (gradTTI)); prints the "
                    "fixed point, DP, its eigenvalues and the period.")
    p.add_argument("model", metavar="MODEL", help="built-in model name (see `hybavg models`) or a .toml path")
    p.add_argument("--param", "-p", action="append", metavar="NAME=VALUE",
                   help="override a parameter (repeatable; also NAME=VALUE,NAME=VALUE)")
    p.add_argument("--guess", "-g", action="append", metavar="NAME=VALUE",
                   help="Newton's start, per section coordinate (default: the averaging fixed point x2*, "
                        "or the reference point)")
    p.add_argument("--section", "-s", metavar="GUARD",
                   help="section guard (default: the last guard, on its reset image x1 = 0)")
    p.add_argument("--on", choices=("reset", "guard"),
                   help="section on the guard's reset image or on the guard surface (default: reset "
                        "without --section, guard with it)")
    p.add_argument("--coords", metavar="NAMES",
                   help="comma-separated section coordinates (on a guard: all states but the one solved "
                        "from gamma = 0)")
    p.add_argument("--tol", type=float, default=1e-12, help="Newton tolerance on |P(x2) - x2| (default 1e-12)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (only that, on stdout)")
    p.set_defaults(func=run)
    return p


def _cplx(z: complex) -> str:
    z = complex(z)
    return f"{z.real:.12g}" if z.imag == 0 else f"{z.real:.12g}{z.imag:+.12g}j"


def format_fixed_point(fp: FixedPoint) -> str:
    """A readable table of a fixed point: coordinates, DP, multipliers, period, Newton's record."""
    width = max([len(c) for c in fp.coords] + [10])
    lines = [f"model: {fp.model}   section: {fp.section} ({'reset image' if fp.on == 'reset' else 'guard'})",
             "params: " + ", ".join(f"{k}={v:g}" for k, v in fp.params.items()),
             "",
             f"{'coordinate':<{width}}  {'fixed point':>22}"]
    for c, v in fp.as_dict().items():
        lines.append(f"{c:<{width}}  {v:>22.15g}")
    lines.append("")
    lines.append("DP (Jacobian of the return map at the fixed point):")
    for row in np.atleast_2d(fp.jacobian):
        lines.append("  " + "  ".join(f"{v:>20.12g}" for v in row))
    lines.append("multipliers: " + ", ".join(_cplx(z) for z in fp.eigenvalues)
                 + f"   (|.|max = {fp.spectral_radius:.12g}: {'stable' if fp.stable else 'not stable'})")
    lines.append(f"period (flow time of one cycle): {fp.flow_time:.15g}")
    lines.append(f"Newton: {fp.iterations} iteration(s), residual {fp.residual:.3g}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``hybavg returnmap``; returns the exit code."""
    params = parse_assignments(getattr(args, "param", None), "--param")
    guess = parse_assignments(getattr(args, "guess", None), "--guess")
    P = return_map(args.model, getattr(args, "section", None), getattr(args, "coords", None),
                   on=getattr(args, "on", None), params=params or None)
    if guess:
        # coordinates not given keep the default guess
        start = dict(zip(P.coords, P.default_guess(), strict=True))
        unknown = [k for k in guess if k not in start]
        if unknown:
            raise ParameterError(f"--guess {unknown[0]!r}: not a section coordinate "
                                 f"(coordinates: {', '.join(P.coords)})")
        start.update(guess)
        fp = P.fixed_point(start, tol=float(getattr(args, "tol", 1e-12)))
    else:
        fp = P.fixed_point(tol=float(getattr(args, "tol", 1e-12)))
    if getattr(args, "json", False):
        print_json(fp.to_dict())
    else:
        print(format_fixed_point(fp))
    return 0
