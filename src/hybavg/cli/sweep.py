"""``hybavg sweep``: true fixed points against the averaged prediction over a parameter grid.

A thin layer over :func:`hybavg.sweep`. ``--json`` prints only :meth:`SweepResult.to_dict` on stdout;
``--out`` writes the table as CSV, ``--plot`` the heat map of :func:`hybavg.sweep.plot_sweep`. The
progress bar goes to stderr, and only when stderr is a terminal and ``--quiet`` is not given.

::

    hybavg sweep MODEL --grid NAME=START:STOP:N [--grid ...] [--param NAME=VALUE ...] [--guess NAME=VALUE]
                 [--section GUARD] [--on reset|guard] [--coords NAMES] [--continuation] [--workers N]
                 [--scheduler ADDRESS] [--chunk-size N]
                 [--out FILE.csv] [--plot FILE.png] [--json] [--quiet]
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from typing import Any

import numpy as np

from ..errors import HybavgError, ParameterError
from ..sweep import SweepResult, plot_sweep, sweep
from .common import add_model_arguments, parse_assignments, print_json

__all__ = ["add_parser", "parse_grid", "run"]

MAX_GRID_POINTS = 10_000_000


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``sweep`` subcommand (sets ``func=run``)."""
    p = subparsers.add_parser(
        "sweep", help="true fixed points and multipliers against Thm. 1's prediction over a parameter grid",
        description="At every point of a parameter grid: Newton's method on the true return map from the "
                    "averaged fixed point x2* (or --guess), its multipliers and spectral radius, and Thm. 1's "
                    "prediction DP_bar = DR_bar (I + eps x1* Df_bar) with the leading-order verdict.")
    add_model_arguments(p)
    p.add_argument("--grid", action="append", metavar="NAME=START:STOP:N", required=True,
                   help="a grid axis: N evenly spaced values from START to STOP (both included), or "
                        "NAME=V1,V2,... (repeatable; the grid is the full product, first axis slowest)")
    p.add_argument("--guess", "-g", action="append", metavar="NAME=VALUE",
                   help="Newton's start for a section coordinate at every point (default: x2* at each point)")
    p.add_argument("--section", "-s", metavar="GUARD",
                   help="section guard (default: the last guard, on its reset image x1 = 0)")
    p.add_argument("--on", choices=("reset", "guard"),
                   help="section on the guard's reset image or on the guard surface (default: reset "
                        "without --section, guard with it)")
    p.add_argument("--coords", metavar="NAMES", help="comma-separated section coordinates")
    p.add_argument("--continuation", action="store_true",
                   help="start each point from the previous point's fixed point along the last grid axis")
    p.add_argument("--workers", type=int, metavar="N", help="threads of the compiled batch (default: all cores)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the chunks on a Dask cluster (tcp://host:port of a running `dask scheduler`)")
    p.add_argument("--chunk-size", type=int, metavar="N", help="points per chunk")
    p.add_argument("--tol", type=float, default=1e-12, help="Newton tolerance on |P(x2) - x2| (default 1e-12)")
    p.add_argument("--out", metavar="FILE.csv", help="write the table (one row per point) as CSV")
    p.add_argument("--plot", metavar="FILE.png",
                   help="heat map of the true spectral radius over the first two grid axes, with the true and "
                        "predicted stability boundaries, and the prediction error")
    p.add_argument("--json", action="store_true", help="print the result as JSON (only that, on stdout)")
    p.add_argument("--quiet", "-q", action="store_true", default=argparse.SUPPRESS, help="no progress bar")
    p.set_defaults(func=run)
    return p


def _grid_values(item: str, spec: str) -> np.ndarray:
    """The values of one ``--grid`` item: ``START:STOP:N`` (linspace) or ``V1,V2,...``."""
    bad = (f"--grid {item!r}: expected NAME=START:STOP:N (N an integer) or NAME=V1,V2,... with numbers")
    if ":" not in spec:
        try:
            return np.array([float(v) for v in spec.split(",") if v.strip()])
        except ValueError:
            raise ParameterError(bad) from None
    parts = spec.split(":")
    try:
        if len(parts) != 3:
            raise ValueError(spec)
        start, stop, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise ParameterError(bad) from None
    if not (np.isfinite(start) and np.isfinite(stop)):
        raise ParameterError(f"--grid {item!r}: the values must be finite numbers")
    if n < 1:
        raise ParameterError(f"--grid {item!r}: N must be at least 1, got {n}")
    return np.linspace(start, stop, n)


def parse_grid(items: list[str]) -> dict[str, np.ndarray]:
    """``NAME=START:STOP:N`` or ``NAME=V1,V2,...`` strings -> axes; ParameterError names the bad item."""
    axes: dict[str, np.ndarray] = {}
    for item in items:
        name, sep, spec = item.partition("=")
        name = name.strip()
        if not sep or not name or not spec.strip():
            raise ParameterError(f"--grid {item!r}: expected NAME=START:STOP:N or NAME=V1,V2,...")
        if name in axes:
            raise ParameterError(f"--grid {item!r}: {name} is given twice")
        vals = _grid_values(item, spec)
        if vals.size == 0 or not np.all(np.isfinite(vals)):
            raise ParameterError(f"--grid {item!r}: the values must be finite numbers")
        axes[name] = vals
    total = int(np.prod([len(v) for v in axes.values()], dtype=float))
    if total > MAX_GRID_POINTS:
        raise ParameterError(f"--grid: {total} points is more than {MAX_GRID_POINTS}")
    return axes


def summary(res: SweepResult) -> str:
    """A few lines: the grid, the statuses, the verdicts, where the truth is stable, the error range."""
    axes = " x ".join(f"{k}[{len(v)}: {v[0]:g}..{v[-1]:g}]" for k, v in res.axes.items())
    lines = [f"model: {res.model}   grid: {axes}   {len(res)} points   prediction: {res.prediction_method}"]
    st = Counter(res.status_names)
    lines.append("true fixed point: " + ", ".join(f"{k} {v}" for k, v in sorted(st.items(), key=lambda kv: -kv[1])))
    vc = Counter(v or "-" for v in res.verdict)
    lines.append("verdict (Thm. 1, leading order): " + ", ".join(f"{k} {v}" for k, v in sorted(vc.items())))
    rho = res.spectral_radius
    ok = np.isfinite(rho)
    if ok.any():
        lines.append(f"true spectral radius: {np.min(rho[ok]):.6g} .. {np.max(rho[ok]):.6g}; stable (< 1) at "
                     f"{int(np.sum(rho[ok] < 1))} of {int(ok.sum())} converged points")
    prho = res.predicted_spectral_radius
    both = ok & np.isfinite(prho)
    if both.any():
        agree = int(np.sum((rho[both] < 1) == (prho[both] < 1)))
        err = res.prediction_error[both]
        lines.append(f"predicted spectral radius on the same side of 1 as the true one at {agree} of "
                     f"{int(both.sum())} points; prediction error {np.min(err):.3g} .. {np.max(err):.3g}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``hybavg sweep``; returns the exit code (0, or 1 when no point converged)."""
    axes = parse_grid(args.grid)
    params = parse_assignments(args.param, "--param")
    overlap = [k for k in params if k in axes]
    if overlap:
        raise ParameterError(f"--param {overlap[0]} is also a --grid axis")
    guess = parse_assignments(args.guess, "--guess") or None
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers must be at least 1, got {args.workers}")
    if args.chunk_size is not None and args.chunk_size < 1:
        raise ParameterError(f"--chunk-size must be at least 1, got {args.chunk_size}")
    if args.plot and len(axes) < 2:
        raise ParameterError("--plot needs at least two --grid axes")
    progress = not args.quiet and sys.stderr.isatty()
    res = sweep(args.model, axes, params=params or None, guess=guess, continuation=args.continuation,
                section=args.section, on=args.on, coords=args.coords,
                tol=args.tol, workers=args.workers, scheduler=args.scheduler, chunk_size=args.chunk_size,
                progress=progress)
    if args.out:
        try:
            res.to_csv(args.out)
        except OSError as exc:
            raise HybavgError(f"--out {args.out!r}: {exc.strerror}") from None
    if args.plot:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        out = plot_sweep(res)
        try:
            out.figure.savefig(args.plot, dpi=120)
        except OSError as exc:
            raise HybavgError(f"--plot {args.plot!r}: {exc.strerror}") from None
        finally:
            plt.close(out.figure)
    if args.json:
        print_json(res.to_dict())
    else:
        print(summary(res))
        if args.out:
            print(f"table: {args.out}")
        if args.plot:
            print(f"map: {args.plot}")
    return 0 if bool(np.any(res.ok)) else 1
