"""``_repr_html_`` of the analysis, a comparison, return-map results and a branch: parsed with html.parser,
every tag closed, and the numbers in the cells those of the closed forms.

Closed forms (hopper, paper parameters omega = 50, k = 0.4, beta = 10, g = 9.81, the model's eps = 2;
docs/paper-notes.md#1): c = g beta^2/(k omega^3) = 0.019620, d = pi beta/(2 omega) = 0.1 pi;
DR_bar = 1 - eps c = 0.96076, Df_bar = -beta/(2 omega) = -0.1, x1* = pi, W = S0^T S1 + x1* Df_bar =
-c - 0.1 pi = -0.3337793; Thm. 1's eigenvalue (1 - eps c)(1 - eps d); the true multiplier
(1 - eps c) exp(-eps d) at the fixed point a* = k/beta = 0.04. Sec. V's counterexample: the true
multiplier (1 + eps) e^-eps, the predicted 1 - eps^2.
"""

from __future__ import annotations

import math
from html.parser import HTMLParser

import numpy as np
import pytest

import hybavg

EPS, OMEGA, K, BETA, G = 2.0, 50.0, 0.4, 10.0, 9.81
C = G * BETA**2 / (K * OMEGA**3)
D = math.pi * BETA / (2 * OMEGA)
VOID = {"br", "hr", "img", "meta", "link", "input"}


class _Tables(HTMLParser):
    """Collects tables (rows of cell texts) and paragraphs; checks that every tag is closed in order."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.tables: list[list[list[str]]] = []
        self.paragraphs: list[str] = []
        self._cell: list[str] | None = None
        self._para: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list) -> None:
        if tag in VOID:
            return
        self.stack.append(tag)
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "p":
            self._para = []

    def handle_endtag(self, tag: str) -> None:
        assert self.stack and self.stack[-1] == tag, f"</{tag}> closes {self.stack[-1:]}"
        self.stack.pop()
        if tag in ("td", "th"):
            self.tables[-1][-1].append("".join(self._cell or []).strip())
            self._cell = None
        elif tag == "p":
            self.paragraphs.append("".join(self._para or []).strip())
            self._para = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)
        if self._para is not None:
            self._para.append(data)


def parse(text: str) -> _Tables:
    p = _Tables()
    p.feed(text)
    p.close()
    assert p.stack == [], p.stack
    return p


def _first_float(cell: str) -> float:
    return float(cell.strip("$").split()[0])


@pytest.fixture(scope="module")
def hopper_report() -> hybavg.AveragingReport:
    return hybavg.analyze("hopper")


def test_report_html_tables_and_numbers(hopper_report) -> None:
    p = parse(hopper_report._repr_html_())
    def1, closed = p.tables
    assert def1[0] == ["Def. 1", "status", "detail"]
    assert [r[0] for r in def1[1:]] == ["(i)", "(ii)", "(iii)", "(iv)", "(v)(a)", "(v)(b)", "(vi)(a)", "(vi)(b)",
                                        "(vi)(c)"]
    assert all(r[1] == "pass" for r in def1[1:])
    values = {r[0]: r[2] for r in closed[1:]}
    assert _first_float(values[r"$D\bar f(x_2^*)$"]) == pytest.approx(-BETA / (2 * OMEGA), rel=1e-8)
    assert _first_float(values[r"$D\bar R(x_2^*)$"]) == pytest.approx(1 - EPS * C, rel=1e-8)
    assert _first_float(values[r"$W = S_0^{\mathsf T} S_1 + x_1^* D\bar f$"]) == pytest.approx(-C - math.pi * 0.1,
                                                                                               rel=1e-7)
    text = " ".join(p.paragraphs)
    assert "verdict STABLE" in text
    eig = float(text.split("Thm. 1's eigenvalues: ")[1].split()[0])
    assert eig == pytest.approx((1 - EPS * C) * (1 - EPS * D), rel=1e-7)
    a1 = float(def1[9][2].split("S1 + x1* S0 Df_bar = ")[1].split(",")[0])   # (vi)(c): A1 = -c - 0.1 pi
    assert a1 == pytest.approx(-C - math.pi * 0.1, rel=2e-6)                 # printed with 6 digits
    assert "W + W^T negative definite (Cor. 1): yes" in text


def test_html_escapes_text() -> None:
    from hybavg._html import _table

    p = parse(_table(["a"], [["&lt;b&gt;x&lt;/b&gt; &amp; y"]]))
    assert p.tables[0][1] == ["<b>x</b> & y"]


def test_comparison_html_numbers() -> None:
    eps = [0.01, 0.02, 0.05]
    cmp = hybavg.compare("counterexample", eps)
    p = parse(cmp._repr_html_())
    (table,) = p.tables
    assert table[0] == ["eps", "true", "predicted (Thm. 1)", "error"]
    for e, row in zip(eps, table[1:], strict=True):
        assert float(row[0]) == e
        assert float(row[1]) == pytest.approx((1 + e) * math.exp(-e), rel=1e-7)
        assert float(row[2]) == pytest.approx(1 - e**2, rel=1e-7)
        assert float(row[3]) == pytest.approx(abs((1 + e) * math.exp(-e) - (1 - e**2)), rel=1e-3)
    assert any("Def. 1 fails for this model" in t for t in p.paragraphs)     # Sec. V: (vi)(c) fails


def test_fixed_point_and_return_map_result_html() -> None:
    P = hybavg.return_map("hopper")
    fp = P.fixed_point()
    p = parse(fp._repr_html_())
    (table,) = p.tables
    assert table[1][0] == "a" and float(table[1][1]) == pytest.approx(K / BETA, abs=1e-12)
    text = " ".join(p.paragraphs)
    mult = float(text.split("multipliers: ")[1].split(";")[0])
    assert mult == pytest.approx((1 - EPS * C) * math.exp(-EPS * D), abs=1e-8)
    assert "(stable)" in text
    res = P.evaluate(np.array([K / BETA]), jacobian=True)
    rows = {r[0]: r[1] for r in parse(res._repr_html_()).tables[0][1:]}
    assert float(rows["P(point)"]) == pytest.approx(K / BETA, abs=1e-12)
    assert float(rows["DP(point)"]) == pytest.approx((1 - EPS * C) * math.exp(-EPS * D), abs=1e-8)
    assert rows["status"].startswith("OK")


def test_branch_html_lists_the_special_points() -> None:
    br = hybavg.continuation("counterexample", "eps", 0.05, 1.6)
    p = parse(br._repr_html_())
    special, points = p.tables
    assert [r[0] for r in special[1:]] == [s.kind for s in br.special_points]
    vm = next(r for r in special[1:] if r[0] == "verdict_mismatch")
    assert float(vm[1]) == pytest.approx(math.sqrt(2), abs=1e-8)      # 1 - eps^2 leaves the unit circle
    assert len(points) == len(br) + 1
    for row, q in zip(points[1:], br.points, strict=True):
        e = float(row[0])
        assert e == pytest.approx(q.value, rel=1e-7)
        assert float(row[2]) == pytest.approx((1 + e) * math.exp(-e), rel=1e-6)
