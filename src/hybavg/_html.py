"""HTML of result objects for notebooks (``_repr_html_``): the analysis, a comparison, return-map results and
a continued branch.

Each function returns one ``<div class="hybavg">`` fragment: tables of numbers (every number printed with
the digits of the text form), closed forms as ``$...$`` LaTeX (rendered by a notebook's MathJax, readable
as text without it), and every string escaped. The result classes call these from two-line methods, so the
rendering lives here, apart from the computations.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from html import escape
from typing import TYPE_CHECKING, Any

import numpy as np

from .formatting import _closed_form_rows, _comparison_rows, eig_text

if TYPE_CHECKING:  # pragma: no cover
    from .averaging import AveragingReport, Comparison
    from .continuation import Branch
    from .return_map import FixedPoint, ReturnMapResult

__all__ = ["branch_html", "comparison_html", "fixed_point_html", "report_html", "return_map_result_html"]


def _table(head: Sequence[str], rows: Iterable[Sequence[str]], cls: str = "") -> str:
    """A table; ``head`` and every cell are HTML already (callers escape text)."""
    attr = f' class="{cls}"' if cls else ""
    out = [f"<table{attr}>", "<thead><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr></thead>", "<tbody>"]
    out += ["<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows]
    out.append("</tbody></table>")
    return "\n".join(out)


def _num(v: Any, fmt: str = ".8g") -> str:
    if v is None:
        return "-"
    m = np.atleast_2d(np.asarray(v, dtype=float))
    if m.size == 1:
        return format(float(m[0, 0]), fmt)
    return "[" + "; ".join(" ".join(format(float(x), fmt) for x in row) for row in m) + "]"


def _math(tex: str | None) -> str:
    return "-" if tex in (None, "-") else escape(f"${tex}$")


def _div(parts: Iterable[str]) -> str:
    return '<div class="hybavg">\n' + "\n".join(parts) + "\n</div>"


def report_html(rep: AveragingReport) -> str:
    """The analysis: Def. 1's table, the closed forms with their values, Thm. 1's eigenvalues, the verdict."""
    parts = [f"<p><b>{escape(rep.model)}</b> (eps = {rep.eps:g}, guard {escape(rep.guard)}): verdict "
             f"<b>{escape(rep.verdict.upper())}</b> (for eps small enough)</p>"]
    parts.append(_table(["Def. 1", "status", "detail"],
                        ([escape("(" + c.id.replace("_", ")(") + ")"), escape(c.status), escape(c.detail)]
                         for c in rep.conditions), "def1"))
    parts.append(_table(["quantity", "closed form", "value"],
                        ([_math(name), _math(closed), _math(num)] for name, closed, num in _closed_form_rows(rep)),
                        "closed-forms"))
    af = rep.averaged_field
    parts.append(f"<p>x1* = {af.phase_period:.8g}; DP_bar = DR_bar (I + eps x1* Df_bar) = {_num(rep.DPbar)} at "
                 f"eps = {rep.eps:g}; Thm. 1's eigenvalues: {escape(eig_text(rep.predicted_eigenvalues))}</p>")
    o = rep.orthogonal_reset
    if o.negative_definite is not None:
        cert = ("yes" if o.negative_definite else "no") if o.applies else "n/a (S0 not orthogonal)"
        parts.append(f"<p>W + W^T negative definite (Cor. 1): {cert}</p>")
    if rep.true_eigenvalues is not None:
        parts.append(f"<p>true return map at eps = {rep.eps:g}: eigenvalues "
                     f"{escape(eig_text(rep.true_eigenvalues))}; gap to the prediction {rep.gap:.3g}</p>")
    parts += [f"<p>note: {escape(n)}</p>" for n in rep.notes]
    parts.append(f"<p>{escape(rep.reason)}.</p>")
    return _div(parts)


def comparison_html(cmp: Comparison) -> str:
    """A comparison: one row per eps (true and predicted eigenvalues, error) and the fitted slope."""
    rows = ([f"{e:g}", escape(t), escape(p), f"{err:.3e}"] for e, t, p, err in _comparison_rows(cmp))
    slope = "n/a" if cmp.slope is None else f"{cmp.slope:.3f}"
    parts = [f"<p><b>{escape(cmp.model)}</b>: true ({escape(cmp.method)}) against predicted (Thm. 1) "
             "eigenvalues</p>",
             _table(["eps", "true", "predicted (Thm. 1)", "error"], rows, "comparison"),
             f"<p>fitted log-log slope of the error: {slope} (Thm. 1: 2, i.e. O(eps^2))</p>"]
    if not cmp.averageable:
        parts.append("<p><b>Def. 1 fails for this model: Thm. 1 does not apply</b> (the prediction carries no "
                     "guarantee)</p>")
    return _div(parts)


def fixed_point_html(fp: FixedPoint) -> str:
    """A fixed point of a return map: its coordinates, multipliers, spectral radius and period."""
    parts = [f"<p><b>{escape(fp.model)}</b>: fixed point on section {escape(fp.section)} ({escape(fp.on)})</p>",
             _table(["coordinate", "value"], ([escape(c), f"{v:.12g}"] for c, v in fp.as_dict().items()),
                    "fixed-point"),
             f"<p>multipliers: {escape(eig_text(fp.eigenvalues))}; spectral radius {fp.spectral_radius:.8g} "
             f"({'stable' if fp.stable else 'not stable'}); period {fp.flow_time:.10g}; residual "
             f"{fp.residual:.3g} after {fp.iterations} Newton iteration(s)</p>"]
    return _div(parts)


def return_map_result_html(res: ReturnMapResult) -> str:
    """One evaluation of a return map: the point, P(point), DP (if computed), the cycle's time and its status."""
    rows = [["point", _num(res.point, ".12g")], ["P(point)", _num(res.value, ".12g")]]
    if res.jacobian is not None:
        rows.append(["DP(point)", _num(res.jacobian, ".10g")])
    rows += [["flow time", f"{res.flow_time:.10g}"], ["status", escape(f"{res.status.name}: {res.message}")],
             ["steps, events", f"{res.steps}, {res.events}"]]
    return _div([_table(["", "value"], rows, "return-map")])


def branch_html(br: Branch) -> str:
    """A continued branch: its special points, validity range and stop reason (the points in a table)."""
    has_pred = bool(br.points) and br.points[0].predicted_eigenvalues is not None
    head = [escape(br.parameter), *map(escape, br.coords), "multipliers", "|.|max"]
    if has_pred:
        head += ["predicted (Thm. 1)", "|.|max", "verdict"]
    rows = []
    for q in br.points:
        row = [f"{q.value:.8g}", *(f"{v:.10g}" for v in q.fixed_point), escape(eig_text(q.eigenvalues)),
               f"{q.spectral_radius:.8g}"]
        if has_pred:
            row += [escape(eig_text(q.predicted_eigenvalues)), f"{q.predicted_spectral_radius or 0.0:.8g}",
                    escape(str(q.verdict))]
        rows.append(row)
    parts = [f"<p><b>{escape(br.model)}</b>: continuation in {escape(br.parameter)} from {br.start:g} towards "
             f"{br.stop:g}, {len(br.points)} points</p>",
             _table(["kind", escape(br.parameter), "message"],
                    ([escape(s.kind), f"{s.value:.12g}", escape(s.message)] for s in br.special_points),
                    "special-points")]
    if br.validity is not None:
        parts.append(f"<p>{escape(br.validity.text())}</p>")
    parts.append(_table(head, rows, "branch"))
    return _div(parts)
