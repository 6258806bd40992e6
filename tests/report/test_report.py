"""`hybavg report` / `hybavg hopper`: the files, the numbers in report.json against the hopper's closed
forms, the figures' artists (on the matplotlib objects, not pixels) and the self-contained HTML.

Closed forms (derived in tests/averaging/test_averaged_system.py's docstring from the corrected stance equations):
a* = k/beta; true multiplier (1 - eps g beta^2/(k omega^3)) exp(-pi eps beta/(2 omega)); Thm. 1's
prediction DR_bar (1 + eps pi Df_bar) = (1 - eps g beta^2/(k omega^3)) (1 - pi eps beta/(2 omega));
W = S1 + pi Df_bar = -g beta^2/(k omega^3) - pi beta/(2 omega).
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import math
import struct
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from hybavg import cli
from hybavg.report import build_report, figure_convergence, figure_fig3, figure_multipliers, write_report

OMEGA, K, BETA, G, EPS = 50.0, 0.4, 10.0, 9.81, 2.0
A_STAR = K / BETA
DR = 1 - EPS * G * BETA**2 / (K * OMEGA**3)
TRUE_MULT = DR * math.exp(-math.pi * EPS * BETA / (2 * OMEGA))
PRED_MULT = DR * (1 - math.pi * EPS * BETA / (2 * OMEGA))
W = -G * BETA**2 / (K * OMEGA**3) - math.pi * BETA / (2 * OMEGA)
FILES = ["report.md", "report.html", "report.json"] + [f"{f}.{e}" for f in ("fig3", "convergence", "multipliers")
                                                       for e in ("png", "pdf")]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("report-hopper")
    lines: list[str] = []
    rep = build_report("hopper", progress=lines.append)
    write_report(rep, out, progress=lines.append)
    return rep, out, lines


def _no_nan(text: str) -> dict:
    def bad(c: str) -> None:
        raise AssertionError(f"report.json holds {c}")
    return json.loads(text, parse_constant=bad)


def test_report_json_values_match_the_closed_forms(built) -> None:
    _, out, _ = built
    d = _no_nan((out / "report.json").read_text())
    assert d["fixed_point_true"]["a"] == pytest.approx(A_STAR, rel=1e-10)
    assert d["fixed_point_averaged"]["a"] == pytest.approx(A_STAR, rel=1e-12)
    assert d["multiplier_true"][0] == pytest.approx(TRUE_MULT, rel=1e-9)
    assert d["multiplier_predicted"][0] == pytest.approx(PRED_MULT, rel=1e-12)
    assert d["multiplier_averaged_map"][0] == pytest.approx(TRUE_MULT, rel=1e-10)
    assert d["W"][0][0] == pytest.approx(W, rel=1e-12)
    assert 1.8 <= d["slope"] <= 2.2
    assert d["verdict"] == "stable"
    assert d["fixed_point_offset_mm"] == pytest.approx(0.0, abs=1e-6)
    assert 0 < d["max_residual_mm"] < 4.0          # measured about 0.84 mm at eps = 2 over 8 hops
    for key in ("fixed_point_true", "fixed_point_averaged", "fixed_point_offset_mm", "multiplier_true",
                "multiplier_predicted", "W", "slope", "max_residual_mm", "verdict", "claims"):
        assert key in d


def test_claims_table(built) -> None:
    rep, out, _ = built
    claims = _no_nan((out / "report.json").read_text())["claims"]
    assert claims and all(set(c) == {"claim", "paper", "hybavg", "verdict", "note"} for c in claims)
    assert {c["verdict"] for c in claims} <= {"agree", "disagree", "not reproducible"}
    by = {c["claim"]: c for c in claims}
    for name in ("Def. 1 (i)-(v) hold", "averaged field", "DR_bar", "S0 orthogonal", "W < 0",
                 "stable fixed point eps-close to x*"):
        assert by[name]["verdict"] == "agree", by[name]
    # every reading of the 0.15 mm claim has its own row; on the section the offset is exactly 0
    offsets = [c for c in claims if c["claim"].startswith("fixed point offset")]
    assert len(offsets) >= 5
    assert by["fixed point offset: section fixed points"]["verdict"] == "disagree"
    assert rep.hopper.offsets_mm["orbit average in phase time"] < 1e-9
    residuals = [c for c in claims if c["claim"].startswith("residual")]
    assert {c["claim"].split(": ", 1)[1] for c in residuals} >= {"phase time", "stance time", "wall clock"}
    md = (out / "report.md").read_text()
    assert "## Claims of Sec. IV" in md and "0.15 mm" in md


def test_the_fig3_experiment_is_consistent(built) -> None:
    rep, _, _ = built
    h = rep.hopper
    assert h.a_star == pytest.approx(A_STAR)
    assert [r.a0 for r in h.runs] == pytest.approx([0.75 * A_STAR, 1.25 * A_STAR])
    for r in h.runs:
        # the physical model and the phase-energy model give the same touchdown energies
        assert r.physical_vs_phase_energy < 1e-9
        # one initial energy below a*, one above; both approach a*
        assert abs(r.a_touchdown[-1] - A_STAR) < 0.01 * abs(r.a0 - A_STAR)
        # P_bar iterates track the hybrid once-per-cycle samples better than the ODE alone
        assert r.residual_mm["once per cycle (P_bar = R_bar o Q_bar)"] < r.residual_mm["once per cycle (averaged ODE)"]
        assert set(r.residual_mm) >= {"phase time", "stance time", "wall clock"}
        assert len(r.flight_times) == h.hops
        assert np.all(r.flight_times > 0)


def test_files_and_progress(built) -> None:
    _, out, lines = built
    for f in FILES:
        assert (out / f).stat().st_size > 0, f
    for f in ("fig3", "convergence", "multipliers"):
        assert (out / f"{f}.pdf").read_bytes()[:5] == b"%PDF-"
        assert _png_dpi((out / f"{f}.png").read_bytes()) >= 150
    stages = [ln for ln in lines if ln.startswith("hybavg report: ")]
    assert len(stages) >= 6 and any("Fig. 3" in ln for ln in stages)


def _png_dpi(data: bytes) -> float:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    i = 8
    while i < len(data):
        (length,) = struct.unpack(">I", data[i:i + 4])
        kind = data[i + 4:i + 8]
        if kind == b"pHYs":
            x, _, unit = struct.unpack(">IIB", data[i + 8:i + 17])
            assert unit == 1                      # pixels per metre
            return x * 0.0254
        i += 12 + length
    raise AssertionError("no pHYs chunk")


class _Checker(HTMLParser):
    VOID = {"meta", "img", "br", "hr", "link", "input"}

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.images: list[str] = []
        self.errors: list[str] = []
        self.seen: set[str] = set()

    def handle_starttag(self, tag, attrs):
        self.seen.add(tag)
        if tag == "img":
            self.images.append(dict(attrs).get("src") or "")
        for k, v in attrs:
            if k in ("src", "href") and v and not v.startswith("data:"):
                self.errors.append(f"external reference {v}")
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unbalanced </{tag}> (open: {self.stack[-3:]})")
        else:
            self.stack.pop()


def test_html_is_valid_and_self_contained(built) -> None:
    _, out, _ = built
    text = (out / "report.html").read_text()
    assert text.startswith("<!DOCTYPE html>")
    p = _Checker()
    p.feed(text)
    p.close()
    assert not p.errors and not p.stack
    assert {"html", "head", "body", "title", "table"} <= p.seen
    assert len(p.images) == 3
    for src in p.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"


def _labels(ax) -> list[str]:
    leg = ax.get_legend()
    assert leg is not None
    return [t.get_text() for t in leg.get_texts()]


def test_fig3_artists(built) -> None:
    rep, _, _ = built
    fig = figure_fig3(rep.hopper, rep.analysis)
    top, mid, bot = fig.axes
    assert top.get_ylabel() == "z (m)" and "wall-clock" in bot.get_xlabel() and "(s)" in bot.get_xlabel()
    assert "(mm)" in mid.get_ylabel() and "(mm)" in bot.get_ylabel()
    lt, lm, lb = _labels(top), _labels(mid), _labels(bot)
    for a0 in ("30", "50"):
        assert f"z, a0 = {a0} mm: stance" in lt and f"z, a0 = {a0} mm: flight" in lt
        assert f"a (hybrid), a0 = {a0} mm: flight" in lm
        assert any("averaged ODE" in s and f"a0 = {a0} mm" in s for s in lm)
        assert f"a - a_bar, a0 = {a0} mm" in lb
    assert "a* = k/beta" in lm
    # flight dashed, stance solid; every legend entry belongs to a drawn line
    styles = {ln.get_label(): ln.get_linestyle() for ln in top.get_lines()}
    assert styles["z, a0 = 30 mm: flight"] == "--" and styles["z, a0 = 30 mm: stance"] == "-"
    for ax in (top, mid, bot):
        drawn = {ln.get_label() for ln in ax.get_lines()}
        assert set(_labels(ax)) <= drawn
    # thin vertical lines at every liftoff and touchdown (2 per hop, 2 runs) plus z0
    vertical = [ln for ln in top.get_lines() if len(set(ln.get_xdata())) == 1]
    assert len(vertical) == 2 * 2 * rep.hopper.hops
    # the averaged curve drawn is the one in the report
    gold = [ln for ln in mid.get_lines() if "averaged ODE" in ln.get_label()][0]
    np.testing.assert_allclose(gold.get_ydata(), 1e3 * rep.hopper.runs[0].a_bar_wall)


def test_convergence_and_multiplier_figures(built) -> None:
    rep, _, _ = built
    fig = figure_convergence(rep.comparison, rep.analysis)
    (ax,) = fig.axes
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    assert "slope 2" in " ".join(_labels(ax)) and "fitted slope 1.99" in ax.get_title()
    err = [ln for ln in ax.get_lines() if "lambda" in ln.get_label()][0]
    np.testing.assert_allclose(err.get_ydata(), rep.comparison.error)
    assert not fig.texts                          # the hopper satisfies Def. 1: no warning stamp
    fig = figure_multipliers(rep.comparison, rep.analysis, rep.multiplier_true)
    ax1, ax2 = fig.axes
    assert {"true at the model's eps = 2", "predicted at the model's eps = 2"} <= set(_labels(ax2))
    at_model = [ln for ln in ax2.get_lines() if ln.get_label() == "true at the model's eps = 2"][0]
    assert at_model.get_xdata()[0] == pytest.approx(TRUE_MULT, rel=1e-9)
    assert {"true multiplier", "predicted (Thm. 1)"} <= set(_labels(ax1))
    assert {"unit circle", "true multipliers", "predicted (Thm. 1)"} <= set(_labels(ax2))
    circle = [ln for ln in ax2.get_lines() if ln.get_label() == "unit circle"][0]
    np.testing.assert_allclose(np.hypot(circle.get_xdata(), circle.get_ydata()), 1.0)
    true_line = [ln for ln in ax1.get_lines() if ln.get_label() == "true multiplier"][0]
    np.testing.assert_allclose(true_line.get_ydata(), [abs(v[0]) for v in rep.comparison.true_eigenvalues])


def test_cli_hopper_writes_the_files(tmp_path: Path) -> None:
    err = io.StringIO()
    outbuf = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(outbuf):
        code = cli.main(["hopper", "--out", str(tmp_path / "r"), "--eps", "0.02,0.05,0.1"])
    assert code == 0
    for f in FILES:
        assert (tmp_path / "r" / f).is_file(), f
    progress = err.getvalue().splitlines()
    assert len(progress) >= 8 and all(ln.startswith("hybavg report: ") for ln in progress)
    d = _no_nan((tmp_path / "r" / "report.json").read_text())
    assert d["comparison"]["eps"] == [0.02, 0.05, 0.1]
    assert 1.8 <= d["slope"] <= 2.2


def test_cli_report_bad_input(tmp_path: Path) -> None:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert cli.main(["report", "hopper", "--out", str(tmp_path), "--eps", "0.1,-1"]) == 2
        assert cli.main(["report", "no-such-model", "--out", str(tmp_path)]) == 2
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 2 and "eps must be positive" in lines[0]


def test_report_md_sections(built) -> None:
    _, out, _ = built
    md = (out / "report.md").read_text()
    for piece in ("## Model", "da/dt = -eps*(a*beta - k)*cos(psi)**2", "1/omega",          # equations, correction
                  "## Def. 1", "| (vi)(c) | pass |",                                    # the Def. 1 table
                  "f_bar(x2) = (-a*beta + k)/(2*omega)",                                 # closed forms and numbers
                  "DR_bar(x2*) = -beta**2*eps*g/(k*omega**3) + 1 = 0.96076",
                  "S1 = -beta**2*g/(k*omega**3) = -0.01962",
                  "W = S0^T S1 + x1* Df_bar = -beta**2*g/(k*omega**3) - pi*beta/(2*omega) = -0.33377927",
                  "| true fixed point | a = 0.04 |", "| true multipliers | 0.51255402 |",
                  "| predicted (Thm. 1: DR_bar (I + eps x1* Df_bar)) | 0.35709669 |",
                  "fitted log-log slope of the error: 1.99",
                  "Verdict: **STABLE**", "every rate is negative"):
        assert piece in md, piece
