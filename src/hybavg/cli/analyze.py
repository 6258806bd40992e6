"""``hybavg analyze`` and ``hybavg compare``: the averaging analysis on the command line.

A thin layer over :func:`hybavg.averaging.analyze` and :func:`hybavg.averaging.compare`. Both
honour ``--oscillator MODE:EXPR`` and the model file's ``[oscillator]`` table (the model is derived
first, :func:`hybavg.derive`; a numeric fold is analysed with its numeric reset). With
``--json`` only the result's ``to_dict()`` is printed on stdout. Errors are hybavg exceptions; the
main CLI prints them as one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from ..averaging import NumericallyFoldedModel, analyze, compare
from ..errors import ParameterError
from ..formatting import format_comparison, format_report
from .common import check_output_path, print_json

__all__ = ["add_parsers", "format_comparison", "format_report", "run_analyze", "run_compare"]


def _model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", metavar="MODEL", help="built-in model name (see `hybavg models`) or a .toml path")
    p.add_argument("--param", "-p", action="append", metavar="NAME=VALUE",
                   help="override a parameter (repeatable; also NAME=VALUE,NAME=VALUE)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (only that, on stdout)")


def add_parsers(subparsers: Any) -> None:
    """Add the ``analyze`` and ``compare`` subcommands to an argparse subparsers object."""
    p = subparsers.add_parser(
        "analyze", help="check Def. 1 and give Thm. 1's prediction and Cor. 1's stability certificate",
        description="Averaging analysis (De, Burden & Koditschek): Def. 1's conditions, R_bar, DR_bar, S0, S1, "
                    "Thm. 1's DP_bar and Cor. 1's W = S0^T S1 + x1* Df_bar.")
    _model_args(p)
    p.add_argument("--true-map", action="store_true",
                   help="also compute the true return map at the model's eps and report the gap")
    p.add_argument("--validity", action="store_true",
                   help="also continue the true fixed point in eps up to the model's value and report the validity "
                        "range of the prediction (see `hybavg continue`)")
    from .derive import add_oscillator_argument

    add_oscillator_argument(p, required=False)
    p.set_defaults(func=run_analyze)
    p = subparsers.add_parser(
        "compare", help="Thm. 1's predicted eigenvalues against the true return map's, over eps",
        description="Eigenvalues of DP_bar against those of the true return map at each eps, their distance "
                    "and the fitted log-log slope (Thm. 1: 2).")
    _model_args(p)
    p.add_argument("--eps", default="0.01,0.02,0.05,0.1", metavar="E1,E2,...",
                   help="comma-separated eps values (default: 0.01,0.02,0.05,0.1)")
    p.add_argument("--plot", metavar="FILE.png", help="save the log-log error plot (with a slope-2 guide)")
    p.add_argument("--fit-max-eps", type=float, default=None, metavar="E",
                   help="fit the slope only over the eps values <= E (default: all)")
    add_oscillator_argument(p, required=False)
    p.set_defaults(func=run_compare)


def run_analyze(args: argparse.Namespace) -> int:
    """Run ``hybavg analyze``."""
    from .derive import derived_from_args

    system = derived_from_args(args)
    if getattr(args, "validity", False) and isinstance(system, NumericallyFoldedModel):
        raise ParameterError("--validity continues a single-mode model with a symbolic reset; this model's "
                             "other modes were folded numerically (run `hybavg continue` on the derived "
                             "model file from `hybavg derive --out` instead)")
    rep = analyze(system, true_map=bool(getattr(args, "true_map", False)))
    validity = None
    if getattr(args, "validity", False):
        from ..continuation import validity_range

        validity = validity_range(system)  # type: ignore[arg-type]
    if args.json:
        print_json(rep.to_dict() if validity is None else {**rep.to_dict(), "validity": validity.to_dict()})
    else:
        print(format_report(rep))
        if validity is not None:
            print(validity.text())
    return 0


def _eps_list(text: str) -> list[float]:
    out = []
    for part in str(text).split(","):
        if not part.strip():
            continue
        try:
            v = float(part)
        except ValueError:
            raise ParameterError(f"--eps {part!r}: not a number") from None
        if not (v > 0 and np.isfinite(v)):
            raise ParameterError(f"--eps {part!r}: eps must be positive and finite")
        if v in out:
            raise ParameterError(f"--eps {part!r}: given twice; give distinct values")
        out.append(v)
    if not out:
        raise ParameterError("--eps: give at least one value")
    return out


def run_compare(args: argparse.Namespace) -> int:
    """Run ``hybavg compare``."""
    eps = _eps_list(args.eps)
    fit_max = getattr(args, "fit_max_eps", None)
    if fit_max is not None and not (np.isfinite(fit_max) and fit_max > 0):
        raise ParameterError(f"--fit-max-eps {fit_max}: must be positive and finite")
    if getattr(args, "plot", None):
        check_output_path(args.plot, "--plot", plot=True)
    from .derive import derived_from_args

    cmp = compare(derived_from_args(args), eps, fit_max_eps=fit_max)
    if getattr(args, "plot", None):
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 4))
        try:
            cmp.plot(ax=ax)
            fig.tight_layout()
            fig.savefig(args.plot, dpi=120)
        except (OSError, ValueError) as exc:
            raise ParameterError(f"--plot {args.plot!r}: {getattr(exc, 'strerror', None) or exc}") from None
        finally:
            plt.close(fig)
    if args.json:
        print_json(cmp.to_dict())
    else:
        print(format_comparison(cmp))
        if getattr(args, "plot", None):
            print(f"plot written to {args.plot}")
    return 0
