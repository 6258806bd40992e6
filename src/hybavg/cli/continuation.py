"""``hybavg continue``: a branch of fixed points of the true return map in one parameter.

A thin layer over :func:`hybavg.continuation.continuation`. With ``--json`` only the branch's
``to_dict()`` is printed on stdout. Errors are hybavg exceptions; the main CLI prints them as one line
on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..continuation import DEF1_STRIDE, EIG_ATOL, EIG_RTOL, Branch, continuation
from ..errors import ParameterError
from ..model.files import load_model
from .common import parse_assignments, print_json

__all__ = ["add_parser", "format_branch", "parse_params", "run_continue"]


def add_parser(subparsers: Any) -> None:
    """Add the ``continue`` subcommand to an argparse subparsers object."""
    p = subparsers.add_parser(
        "continue", help="continue a fixed point of the true return map in a parameter (eps by default)",
        description="Pseudo-arclength continuation of a fixed point of the true return map, with the multipliers, "
                    "Thm. 1's prediction along the branch, the located bifurcations (fold, period doubling, "
                    "Neimark-Sacker, multiplier zero) and the validity range of the prediction.")
    p.add_argument("model", metavar="MODEL", help="built-in model name (see `hybavg models`) or a .toml path")
    p.add_argument("--param", "-p", action="append", metavar="NAME=VALUE|NAME=START:STOP",
                   help="a parameter value, or the continuation parameter with its interval (one NAME=START:STOP; "
                        "default: eps from 1e-3 times the model's value to the model's value); repeatable")
    p.add_argument("--guess", action="append", metavar="NAME=VALUE",
                   help="start of the first Newton solve (section coordinates; default x2* of the averaging data)")
    p.add_argument("--tol", metavar="ABS[,REL]",
                   help=f"tolerance of the validity range: |lambda_true - lambda_pred| <= ABS + REL max|lambda_true| "
                        f"(default {EIG_ATOL:g},{EIG_RTOL:g})")
    p.add_argument("--section", metavar="GUARD", help="section guard (on the guard itself; see `hybavg returnmap`)")
    p.add_argument("--coords", metavar="NAMES", help="comma-separated section coordinates")
    p.add_argument("--max-points", type=int, default=400, metavar="N", help="most points on the branch (default 400)")
    p.add_argument("--step", type=float, metavar="DS", help="first arclength step (default |STOP - START|/100)")
    p.add_argument("--def1-stride", type=int, default=DEF1_STRIDE, metavar="N",
                   help=f"re-check every Def. 1 condition with the analysis at every N-th point and the last; a change "
                        f"is located by bisection (default {DEF1_STRIDE}; 1: every point)")
    p.add_argument("--plot", metavar="FILE.png", help="save the fixed point, spectral radius and multipliers along "
                                                      "the branch, true and predicted, special points marked")
    p.add_argument("--json", action="store_true", help="print the branch as JSON (only that, on stdout)")
    p.set_defaults(func=run_continue)


def parse_params(items: Sequence[str] | None) -> tuple[dict[str, float], tuple[str, float, float] | None]:
    """(fixed values, (name, start, stop) or None) from ``NAME=VALUE`` and ``NAME=START:STOP`` items."""
    fixed: dict[str, float] = {}
    ranges: list[tuple[str, float, float]] = []
    for item in items or ():
        for part in item.split(","):
            if not part.strip():
                continue
            name, sep, value = part.partition("=")
            name = name.strip()
            if ":" in value and sep and name:
                a, _, b = value.partition(":")
                try:
                    lo, hi = float(a), float(b)
                except ValueError:
                    raise ParameterError(f"--param {part!r}: expected NAME=START:STOP with numbers") from None
                if not (math.isfinite(lo) and math.isfinite(hi)):
                    raise ParameterError(f"--param {part!r}: START and STOP must be finite")
                ranges.append((name, lo, hi))
            else:
                fixed.update(parse_assignments([part]))
    if len(ranges) > 1:
        raise ParameterError(f"--param: one continuation interval NAME=START:STOP, got {len(ranges)} "
                             f"({', '.join(r[0] for r in ranges)})")
    return fixed, (ranges[0] if ranges else None)


def _tol(text: str | None) -> tuple[float, float]:
    if text is None:
        return EIG_ATOL, EIG_RTOL
    parts = [t.strip() for t in str(text).split(",") if t.strip()]
    try:
        vals = [float(t) for t in parts]
    except ValueError:
        raise ParameterError(f"--tol {text!r}: expected ABS or ABS,REL (numbers)") from None
    if len(vals) not in (1, 2) or not all(math.isfinite(v) for v in vals) or vals[0] <= 0 or min(vals) < 0:
        raise ParameterError(f"--tol {text!r}: expected ABS > 0 and optionally REL >= 0")
    return vals[0], (vals[1] if len(vals) == 2 else EIG_RTOL)


def _eig_text(v: Any) -> str:
    if v is None:
        return "-"
    out = []
    for z in np.asarray(v, dtype=complex):
        out.append(f"{z.real:.8g}" if abs(z.imag) <= 1e-12 * max(1.0, abs(z)) else f"{z.real:.6g}{z.imag:+.6g}j")
    return ", ".join(out)


def format_branch(br: Branch) -> str:
    """The readable form: the branch as a table, then its special points, validity range and stop reason."""
    has_pred = br.points[0].predicted_eigenvalues is not None
    cw = max(12, *(len(c) for c in br.coords))
    head = (f"{br.parameter:>12}  " + "  ".join(f"{c:>{cw}}" for c in br.coords)
            + f"  {'multipliers':<26}  {'|.|max':>10}")
    if has_pred:
        head += f"  {'predicted (Thm. 1)':<26}  {'|.|max':>10}  {'error':>9}  verdict"
    lines = [f"model: {br.model}   continuation in {br.parameter} from {br.start:g} towards {br.stop:g}", head]
    for q in br.points:
        row = (f"{q.value:>12.6g}  " + "  ".join(f"{v:>{cw}.10g}" for v in q.fixed_point)
               + f"  {_eig_text(q.eigenvalues):<26}  {q.spectral_radius:>10.6g}")
        if has_pred:
            row += (f"  {_eig_text(q.predicted_eigenvalues):<26}  {q.predicted_spectral_radius or 0.0:>10.6g}"
                    f"  {q.eigenvalue_error or 0.0:>9.3g}  {q.verdict}")
        lines.append(row)
    lines.append("")
    lines.append("special points:")
    for s in br.special_points:
        lines.append(f"  {s.kind:<16} {br.parameter} = {s.value:.12g}   {s.message}")
    if br.validity is not None:
        lines.append(br.validity.text())
    for n in br.notes:
        lines.append(f"note: {n}")
    lines.append(f"stop: {br.stop_reason}")
    return "\n".join(lines)


def run_continue(args: argparse.Namespace) -> int:
    """Run ``hybavg continue``."""
    fixed, rng = parse_params(args.param)
    system = load_model(args.model, **fixed)
    if rng is None:
        if system.averaging is None:
            raise ParameterError(f"model {system.name!r} has no averaging data (no eps): give the continuation "
                                 "parameter as --param NAME=START:STOP")
        name, start, stop = system.averaging.eps, None, None
    else:
        name, start, stop = rng
    atol, rtol = _tol(args.tol)
    guess = parse_assignments(args.guess, "--guess") or None
    if args.max_points < 2:
        raise ParameterError(f"--max-points must be at least 2, got {args.max_points}")
    if args.def1_stride < 1:
        raise ParameterError(f"--def1-stride must be at least 1, got {args.def1_stride}")
    br = continuation(system, name, start, stop, guess=guess, step=args.step, max_points=args.max_points,
                      eig_atol=atol, eig_rtol=rtol, section=args.section, coords=args.coords,
                      def1_stride=args.def1_stride,
                      progress=bool(sys.stderr.isatty()) and not args.json and not getattr(args, "quiet", False))
    if args.plot:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        out = br.plot()
        out.figure.savefig(args.plot, dpi=120)
        plt.close(out.figure)
    if args.json:
        print_json(br.to_dict())
    else:
        print(format_branch(br))
        if args.plot:
            print(f"plot written to {args.plot}")
    return 0
