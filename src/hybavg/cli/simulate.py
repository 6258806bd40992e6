"""``hybavg simulate``: run a hybrid simulation from the command line.

Wired into :mod:`hybavg.cli` through :func:`add_parser`; :func:`run` does the work.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from typing import Any

from ..errors import SimulationError


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``simulate`` subcommand to an argparse subparsers object."""
    from .common import add_model_arguments

    p = subparsers.add_parser(
        "simulate", help="simulate a hybrid system (events, resets, Zeno detection)",
        description="Simulate MODEL from --x0 until --t-max or --max-events; prints a summary, "
                    "or JSON with --json.")
    add_model_arguments(p)
    p.add_argument("--x0", action="append", metavar="NAME=VALUE", required=True,
                   help="initial value of a state (repeatable; also NAME=VALUE,NAME=VALUE)")
    p.add_argument("--mode", metavar="NAME", help="initial mode (default: the first)")
    p.add_argument("--t-max", type=float, default=10.0, metavar="T", help="final time (default 10)")
    p.add_argument("--max-events", type=int, default=1000, metavar="N", help="stop after N resets (1000)")
    p.add_argument("--rtol", type=float, default=1e-9, help="relative tolerance (1e-9)")
    p.add_argument("--atol", type=float, default=1e-12, help="absolute tolerance (1e-12)")
    p.add_argument("--max-step", type=float, default=math.inf, help="largest step (inf)")
    p.add_argument("--method", choices=["DOP853", "RK45"], default="DOP853")
    p.add_argument("--until", metavar="GUARD", help="stop when this guard fires")
    p.add_argument("--csv", metavar="FILE", help="write the samples (t, segment, mode, states) as CSV")
    p.add_argument("--plot", metavar="FILE.png", help="save a plot of the states against time (a panel each)")
    p.add_argument("--samples-per-step", type=int, default=None, metavar="N",
                   help="dense-output samples kept per step (default 4; 16 with --plot, for smooth curves)")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Execute ``hybavg simulate``; returns the exit code (0, or 1 when the status is not a success)."""
    from ..simulate import simulate
    from .common import check_output_path, load_from_args, parse_assignments, print_json

    if args.plot:
        check_output_path(args.plot, "--plot", plot=True)
    if args.csv:
        check_output_path(args.csv, "--csv")
    system = load_from_args(args)
    x0 = parse_assignments(args.x0, what="--x0")
    traj = simulate(system, x0, mode=args.mode, t_max=args.t_max, max_events=args.max_events, rtol=args.rtol,
                    atol=args.atol, max_step=args.max_step, method=args.method, until=args.until,
                    samples_per_step=args.samples_per_step or (16 if args.plot else 4))
    if args.csv:
        header, rows = traj.to_csv_rows()
        try:
            with open(args.csv, "w", newline="", encoding="utf-8") as fh:
                w = csv.writer(fh)
                w.writerow(header)
                w.writerows(rows)
        except OSError as exc:
            raise SimulationError(f"--csv {args.csv!r}: {exc.strerror}") from None
    if args.plot:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        from ..plotting import plot_states

        fig = plt.figure(figsize=(8.0, 1.2 + 1.9 * len(traj.state_names)))
        try:
            plot_states(traj, fig=fig)
            fig.tight_layout()
            fig.savefig(args.plot, dpi=120)
        except OSError as exc:
            raise SimulationError(f"--plot {args.plot!r}: {exc.strerror}") from None
        except ValueError as exc:  # matplotlib: a format it cannot write
            raise SimulationError(f"--plot {args.plot!r}: {exc}") from None
        finally:
            plt.close(fig)
    if args.json:
        print_json(traj.to_dict())
    else:
        print(f"{traj.model}: {traj.status.value}: {traj.message}")
        print(f"t_final = {traj.t_final:.12g}, mode {traj.mode_final}, x_final = "
              + ", ".join(f"{n} = {v:.12g}" for n, v in zip(traj.state_names, traj.x_final, strict=True)))
        for i, e in enumerate(traj.events[:20]):
            print(f"  event {i + 1}: t = {e.t:.12g}  {e.guard} ({e.mode_from} -> {e.mode_to})")
        if traj.n_events > 20:
            print(f"  ... {traj.n_events - 20} more events", file=sys.stdout)
        if traj.zeno_time is not None:
            print(f"Zeno accumulation time ~ {traj.zeno_time:.12g}")
    return 0 if traj.success else 1
