"""``hybavg analyze`` and ``hybavg compare``: the averaging analysis on the command line.

A thin layer over :func:`hybavg.averaging.analyze` and :func:`hybavg.averaging.compare`. With
``--json`` only the result's ``to_dict()`` is printed on stdout. Errors are hybavg exceptions; the
main CLI prints them as one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import sympy as sp

from ._cli_common import check_output_path, load_from_args, print_json
from .averaging import AveragingReport, Comparison, analyze, compare
from .errors import ParameterError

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
    p.set_defaults(func=run_analyze)
    p = subparsers.add_parser(
        "compare", help="Thm. 1's predicted eigenvalues against the true return map's, over eps",
        description="Eigenvalues of DP_bar against those of the true return map at each eps, their distance "
                    "and the fitted log-log slope (Thm. 1: 2).")
    _model_args(p)
    p.add_argument("--eps", default="0.01,0.02,0.05,0.1", metavar="E1,E2,...",
                   help="comma-separated eps values (default: 0.01,0.02,0.05,0.1)")
    p.add_argument("--plot", metavar="FILE.png", help="save the log-log error plot (with a slope-2 guide)")
    p.set_defaults(func=run_compare)


def _expr_text(m: Any) -> str:
    if m is None:
        return "(no closed form)"
    if isinstance(m, sp.MatrixBase):
        if m.shape == (1, 1):
            return sp.sstr(m[0, 0])
        return "[" + "; ".join(", ".join(sp.sstr(e) for e in m.row(i)) for i in range(m.rows)) + "]"
    if isinstance(m, tuple):
        return ", ".join(sp.sstr(e) for e in m)
    return sp.sstr(m)


def _num_text(m: np.ndarray | None) -> str:
    if m is None:
        return "-"
    m = np.atleast_2d(m)
    if m.size == 1:
        return f"{float(m[0, 0]):.8g}"
    return "[" + "; ".join(" ".join(f"{float(v):.8g}" for v in row) for row in m) + "]"


def _eig_text(v: Any) -> str:
    if v is None:
        return "-"
    parts = []
    for z in v:
        z = complex(z)
        parts.append(f"{z.real:.8g}" if abs(z.imag) < 1e-14 else f"{z.real:.8g}{z.imag:+.8g}j")
    return ", ".join(parts)


def _closed_and_value(m: Any, value: np.ndarray | None) -> str:
    """'closed form = value', or just one of them when the closed form is a plain number."""
    if m is None:
        return _num_text(value)
    elems = list(m) if isinstance(m, tuple | sp.MatrixBase) else [m]
    if value is not None and all(sp.sympify(e).is_Number for e in elems):
        return _num_text(value)
    return f"{_expr_text(m)} = {_num_text(value)}"


def format_report(rep: AveragingReport) -> str:
    """The readable form of a report: a table of Def. 1's conditions and a verdict paragraph."""
    lines = [f"model: {rep.model}   eps = {rep.eps:g}   guard: {rep.guard}"]
    lines.append("Def. 1 conditions:")
    for c in rep.conditions:
        lines.append(f"  {c.id:<5} {c.status:<8} {c.detail}")
    lines.append(f"averageable: {'yes' if rep.averageable else 'no'}")
    af = rep.averaged_field
    lines.append("")
    for m in af.modes:
        lines.append(f"mode {m['mode']} (guard {m['guard']}): x* = {m['fixed_point']}, phase rate {m['phase_rate']}, "
                     f"period {m['phase_period']:.8g}; f_bar = {', '.join(m['expr'] or ['(numeric)'])} "
                     f"[{m['method']}]; DR_bar = {m['DRbar']}")
    if af.phase_rate is not None and af.phase_rate != 1:
        rate = sp.sympify(af.phase_rate)
        value = rate.subs({sp.Symbol(k, real=True): v for k, v in rep.params.items()})
        value = value.subs({sp.Symbol(k): v for k, v in rep.params.items()})
        shown = f"{sp.sstr(rate)} = {float(value):.8g}" if value.is_number and rate.free_symbols else sp.sstr(rate)
        lines.append(f"phase time: F divided by its constant nominal phase rate {shown} (Def. 1(ii))")
    lines.append(f"f_bar(x2) = {_expr_text(af.expr)}   [{af.method}]")
    lines.append(f"Df_bar(x2*) = {_closed_and_value(af.jacobian_expr, af.jacobian_at_fixed_point)}")
    lines.append(f"x1* = {af.phase_period:.8g}" + (f" (after a phase shift by {af.phase_shift:g})"
                                                    if af.phase_shift else ""))
    lines.append(f"DR_bar(x2*) = {_closed_and_value(rep.DRbar_expr, rep.DRbar)}   (eq. npDRgeneral)")
    lines.append(f"S0 = {_closed_and_value(rep.S0_expr, rep.S0)}")
    lines.append(f"S1 = {_closed_and_value(rep.S1_expr, rep.S1)}   [{rep.taylor_method}]")
    multi = bool(af.modes)
    dp = "prod_i DR_bar_i (I + eps L_i Df_bar_i)" if multi else "DR_bar (I + eps x1* Df_bar)"
    lines.append(f"DP_bar = {dp} = {_num_text(rep.DPbar)} at eps = {rep.eps:g}; "
                 f"eigenvalues {_eig_text(rep.predicted_eigenvalues)}")
    o = rep.orthogonal_reset
    lines.append(f"S0 orthogonal: {'yes' if o.applies else 'no'}")
    wdef = "S0^T A1 (A1: first-order term of DP_bar)" if multi else "S0^T S1 + x1* Df_bar"
    lines.append(f"W = {wdef} = {_closed_and_value(o.W_expr, o.W)}")
    if o.W is not None and o.W_printed is not None and not np.allclose(o.W, o.W_printed):
        lines.append(f"  (the paper's printed W = S0 S1 + x1* Df_bar would give {_num_text(o.W_printed)}; "
                     "the proof of Cor. 1 needs S0^T)")
    if o.negative_definite is not None:
        lines.append(f"W + W^T negative definite (Cor. 1): {'yes' if o.negative_definite else 'no'}")
    if rep.true_eigenvalues is not None:
        lines.append(f"true return map at eps = {rep.eps:g}: eigenvalues {_eig_text(rep.true_eigenvalues)}; "
                     f"gap to the prediction {rep.gap:.3g}")
    for note in rep.notes:
        lines.append(f"note: {note}")
    lines.append("")
    lines.append(f"verdict: {rep.verdict.upper()} (for eps small enough). {rep.reason}.")
    return "\n".join(lines)


def format_comparison(cmp: Comparison) -> str:
    """The readable form of a comparison: one row per eps and the fitted slope."""
    lines = [f"model: {cmp.model}   true map: {cmp.method}",
             f"{'eps':>10}  {'true eigenvalues':<28}  {'predicted (Thm. 1)':<28}  {'error':>10}"]
    for e, t, p, err in zip(cmp.eps, cmp.true_eigenvalues, cmp.predicted_eigenvalues, cmp.error, strict=True):
        lines.append(f"{e:>10.4g}  {_eig_text(t):<28}  {_eig_text(p):<28}  {err:>10.3e}")
    slope = "n/a" if cmp.slope is None else f"{cmp.slope:.3f}"
    lines.append(f"fitted log-log slope of the error: {slope} (Thm. 1: 2, i.e. O(eps^2))")
    if not cmp.averageable:
        lines.append("note: Def. 1 fails for this model (see `hybavg analyze`), so Thm. 1 does not apply: "
                     "the prediction carries no guarantee and does not decide stability")
    return "\n".join(lines)


def run_analyze(args: argparse.Namespace) -> int:
    """Run ``hybavg analyze``."""
    rep = analyze(load_from_args(args), true_map=bool(getattr(args, "true_map", False)))
    if args.json:
        print_json(rep.to_dict())
    else:
        print(format_report(rep))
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
    if getattr(args, "plot", None):
        check_output_path(args.plot, "--plot", plot=True)
    cmp = compare(load_from_args(args), eps)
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
