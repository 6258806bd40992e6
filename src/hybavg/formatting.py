"""Readable text of analysis results: what ``hybavg analyze`` / ``compare`` print, ``str(report)`` gives,
and the reports embed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

if TYPE_CHECKING:  # pragma: no cover
    from .averaging import AveragingReport, Comparison

__all__ = ["comparison_latex", "comparison_markdown", "eig_text", "fixed_point_markdown", "format_comparison",
           "format_report", "paired_eigenvalues", "report_latex", "report_markdown"]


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


def eig_text(v: Any) -> str:
    """Eigenvalues as text: a real number, or re+imj for a complex one."""
    if v is None:
        return "-"
    parts = []
    for z in v:
        z = complex(z)
        parts.append(f"{z.real:.8g}" if abs(z.imag) < 1e-14 else f"{z.real:.8g}{z.imag:+.8g}j")
    return ", ".join(parts)


def paired_eigenvalues(true: Any, pred: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """The true eigenvalues in a fixed order (modulus, then imaginary part, descending) and the predicted
    ones in the order of the best matching (the one the error uses), so that row by row the i-th true and
    the i-th predicted eigenvalue are the pair compared."""
    from scipy.optimize import linear_sum_assignment

    t = np.asarray(true, dtype=complex).reshape(-1)
    t = t[np.lexsort((-t.imag, -np.round(np.abs(t), 12)))]
    if pred is None:
        return t, None
    p = np.asarray(pred, dtype=complex).reshape(-1)
    if p.shape != t.shape:
        return t, p
    _, cols = linear_sum_assignment(np.abs(t[:, None] - p[None, :]))
    return t, p[cols]


def _comparison_rows(cmp: Comparison) -> list[tuple[float, str, str, float]]:
    rows = []
    for e, t, p, err in zip(cmp.eps, cmp.true_eigenvalues, cmp.predicted_eigenvalues, cmp.error, strict=True):
        ts, ps = paired_eigenvalues(t, p)
        rows.append((float(e), eig_text(ts), eig_text(ps), float(err)))
    return rows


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
    lines.append(f"DR_bar(x2*) = {_closed_and_value(rep.DRbar_expr, rep.DRbar)}   (eq. (4) (npDRgeneral))")
    lines.append(f"S0 = {_closed_and_value(rep.S0_expr, rep.S0)}")
    lines.append(f"S1 = {_closed_and_value(rep.S1_expr, rep.S1)}   [{rep.taylor_method}]")
    multi = bool(af.modes)
    dp = "prod_i DR_bar_i (I + eps L_i Df_bar_i)" if multi else "DR_bar (I + eps x1* Df_bar)"
    lines.append(f"DP_bar = {dp} = {_num_text(rep.DPbar)} at eps = {rep.eps:g}; "
                 f"eigenvalues {eig_text(rep.predicted_eigenvalues)}")
    o = rep.orthogonal_reset
    lines.append(f"S0 orthogonal: {'yes' if o.applies else 'no'}")
    wdef = "S0^T A1 (A1: first-order term of DP_bar)" if multi else "S0^T S1 + x1* Df_bar"
    lines.append(f"W = {wdef} = {_closed_and_value(o.W_expr, o.W)}")
    if o.W is not None and o.W_printed is not None and not np.allclose(o.W, o.W_printed):
        lines.append(f"  (the paper's printed W = S0 S1 + x1* Df_bar would give {_num_text(o.W_printed)}; "
                     "the proof of Cor. 1 needs S0^T)")
    if o.negative_definite is not None:
        # Cor. 1's certificate is a statement about orthogonal S0 only (DP_bar = S0 (I + eps W) + O(eps^2))
        certificate = ("yes" if o.negative_definite else "no") if o.applies else "n/a (S0 not orthogonal)"
        lines.append(f"W + W^T negative definite (Cor. 1): {certificate}")
    if rep.true_eigenvalues is not None:
        lines.append(f"true return map at eps = {rep.eps:g}: eigenvalues {eig_text(rep.true_eigenvalues)}; "
                     f"gap to the prediction {rep.gap:.3g}")
    for note in rep.notes:
        lines.append(f"note: {note}")
    lines.append("")
    lines.append(f"verdict: {rep.verdict.upper()} (for eps small enough). {rep.reason}.")
    return "\n".join(lines)


def format_comparison(cmp: Comparison) -> str:
    """The readable form of a comparison: one row per eps (columns sized to the longest entry, so
    complex eigenvalues stay aligned; the predicted eigenvalues in the order of the true ones they are
    matched with, :func:`paired_eigenvalues`) and the fitted slope."""
    rows = _comparison_rows(cmp)
    wt = max([len("true eigenvalues"), *(len(r[1]) for r in rows)])
    wp = max([len("predicted (Thm. 1)"), *(len(r[2]) for r in rows)])
    lines = [f"model: {cmp.model}   true map: {cmp.method}",
             f"{'eps':>10}  {'true eigenvalues':<{wt}}  {'predicted (Thm. 1)':<{wp}}  {'error':>10}"]
    for e, t, p, err in rows:
        lines.append(f"{e:>10.4g}  {t:<{wt}}  {p:<{wp}}  {err:>10.3e}")
    slope = "n/a" if cmp.slope is None else f"{cmp.slope:.3f}"
    lines.append(f"fitted log-log slope of the error: {slope} (Thm. 1: 2, i.e. O(eps^2))")
    if not cmp.averageable:
        lines.append("note: Def. 1 fails for this model (see `hybavg analyze`), so Thm. 1 does not apply: "
                     "the prediction carries no guarantee and does not decide stability")
    return "\n".join(lines)


# ====================================================================== notebooks and papers
def _latex_of(m: Any) -> str | None:
    if m is None:
        return None
    if isinstance(m, tuple):
        m = sp.Matrix(list(m)) if len(m) > 1 else m[0]
    if isinstance(m, sp.MatrixBase) and m.shape == (1, 1):
        m = m[0, 0]
    names = {x: r"\varepsilon" for x in getattr(m, "free_symbols", ()) if getattr(x, "name", "") == "eps"}
    return sp.latex(m, symbol_names=names)


def _latex_num(v: np.ndarray | None) -> str:
    if v is None:
        return "-"
    m = np.atleast_2d(np.asarray(v, dtype=float))
    if m.size == 1:
        return f"{float(m[0, 0]):.8g}"
    rows = r" \\ ".join(" & ".join(f"{float(x):.8g}" for x in row) for row in m)
    return r"\begin{pmatrix} " + rows + r" \end{pmatrix}"


def _closed_form_rows(rep: AveragingReport) -> list[tuple[str, str | None, str]]:
    af = rep.averaged_field
    o = rep.orthogonal_reset
    fbar_num = "-"
    return [
        (r"\bar f(x_2)", _latex_of(af.expr), fbar_num),
        (r"D\bar f(x_2^*)", _latex_of(af.jacobian_expr), _latex_num(af.jacobian_at_fixed_point)),
        (r"D\bar R(x_2^*)", _latex_of(rep.DRbar_expr), _latex_num(rep.DRbar)),
        (r"S_0", _latex_of(rep.S0_expr), _latex_num(rep.S0)),
        (r"S_1", _latex_of(rep.S1_expr), _latex_num(rep.S1)),
        (r"W = S_0^{\mathsf T} S_1 + x_1^* D\bar f", _latex_of(o.W_expr), _latex_num(o.W)),
    ]


def report_latex(rep: AveragingReport) -> str:
    r"""The closed forms of a report (f_bar, Df_bar, DR_bar, S0, S1, W) as a LaTeX ``align*`` block,
    each with its value at the model's parameters (``\text{(no closed form)}`` where SymPy gave none)."""
    lines = [r"\begin{align*}"]
    for name, closed, num in _closed_form_rows(rep):
        rhs = (closed if closed is not None else r"\text{(no closed form)}")
        if num != "-" and closed is not None and closed != num:
            rhs += " &&= " + num
        elif num != "-" and closed is None:
            rhs = num
        lines.append(f"  {name} &= {rhs} \\\\")
    lines[-1] = lines[-1].rstrip(" \\")
    lines.append(r"\end{align*}")
    return "\n".join(lines)


def report_markdown(rep: AveragingReport) -> str:
    """A report as Markdown for notebooks: the Def. 1 table, the closed forms (LaTeX) and the verdict."""
    md = [f"**{rep.model}** (eps = {rep.eps:g}, guard {rep.guard}): verdict **{rep.verdict.upper()}**", "",
          "| Def. 1 | status | detail |", "|---|---|---|"]
    for c in rep.conditions:
        md.append(f"| ({c.id.replace('_', ')(')}) | {c.status} | {c.detail.replace('|', '/')} |")
    md += ["", "| quantity | closed form | value |", "|---|---|---|"]
    for name, closed, num in _closed_form_rows(rep):
        md.append(f"| ${name}$ | {'$' + closed + '$' if closed else '(none)'} | "
                  f"{'$' + num + '$' if num != '-' else '-'} |")
    md += ["", f"Thm. 1: eigenvalues of DP_bar at eps = {rep.eps:g}: {eig_text(rep.predicted_eigenvalues)}", "",
           f"{rep.reason}."]
    return "\n".join(md)


def comparison_markdown(cmp: Comparison) -> str:
    """A comparison as a Markdown table with its fitted slope."""
    md = [f"**{cmp.model}**: true against predicted (Thm. 1) eigenvalues", "",
          "| eps | true | predicted | error |", "|---|---|---|---|"]
    for e, t, p, err in _comparison_rows(cmp):
        md.append(f"| {e:g} | {t} | {p} | {err:.3e} |")
    slope = "n/a" if cmp.slope is None else f"{cmp.slope:.3f}"
    md += ["", f"fitted log-log slope: {slope} (Thm. 1: 2)"]
    if not cmp.averageable:
        md.append("\n**Def. 1 fails: Thm. 1 does not apply.**")
    return "\n".join(md)


def comparison_latex(cmp: Comparison) -> str:
    """A comparison as a LaTeX ``tabular``."""
    rows = [r"\begin{tabular}{rllr}", r"$\varepsilon$ & true & predicted (Thm.~1) & error \\ \hline"]
    for e, t, p, err in _comparison_rows(cmp):
        rows.append(f"{e:g} & {t} & {p} & {err:.3e} \\\\")
    rows.append(r"\end{tabular}")
    return "\n".join(rows)


def fixed_point_markdown(fp: Any) -> str:
    """A fixed point of a return map (:class:`hybavg.FixedPoint`) as Markdown."""
    md = [f"**{fp.model}**: fixed point on section {fp.section} ({fp.on})", "", "| coordinate | value |",
          "|---|---|"]
    md += [f"| {c} | {v:.12g} |" for c, v in fp.as_dict().items()]
    md += ["", f"multipliers: {eig_text(fp.eigenvalues)} (spectral radius {fp.spectral_radius:.6g}: "
           f"{'stable' if fp.stable else 'not stable'}); period {fp.flow_time:.10g}"]
    return "\n".join(md)
