"""Def. 1 re-checked along a continued branch: a change of any condition located and reported.

Three models, each built so that one condition of Def. 1 holds up to u = 1 and fails beyond, with
everything else holding for every u (flows and resets derived by hand below; the true return map of
each is linear or affine, so its fixed point and multiplier are closed forms too):

* ``fbar-kink`` (states th, x; eps = 0.1): th' = 1, x' = eps (u - x)(1 + cos th), guard th = 2 pi, reset
  (0, x). f_bar(x) = u - x (the pulse averages to 1), and the averaging data says x* = min(u, 1): Def. 1(iii),
  f_bar(x2*) = u - min(u, 1) = max(u - 1, 0) = 0, holds exactly for u <= 1 and fails as soon as
  u - 1 exceeds the analysis' tolerance RTOL max(1, |Df_bar| max(1, |x2*|)) = 1e-9 (Df_bar = -1, x2* = 1).
  The true map contracts x - u by exp(-2 pi eps) per cycle: fixed point u, multiplier exp(-2 pi eps).
* ``reset-kink``: x' = eps (x - u)(x - 1)(1 + cos th), so f_bar(x) = (x - u)(x - 1) vanishes at u and at 1,
  and the averaging data's x* = min(u, 1) is a zero of f_bar for every u (Def. 1(iii) holds); the reset
  x+ = x - eps (x - u) fixes x = u only, so Def. 1(v)(b), pi_2 R(x*) = x2*, holds for u <= 1 and fails
  once |pi_2 R(x*) - x2*| = eps (u - 1) exceeds RTOL max(1, |x2*|) = 1e-9, i.e. at u = 1 + 1e-8. The
  dynamics has no kink: x = u is a true fixed point for every u (flow and reset fix it), with the multiplier
  (1 - eps) exp(2 pi eps (u - 1)) (the reset's factor times the flow's linearisation eps (u - 1)(1 + cos th)
  integrated over a cycle); it stays below 1 up to u = 1 + ln(1/0.9)/(0.2 pi) = 1.168, so the branch is
  followed to u = 1.1. (vi)(c): A1 = S1 + x1* S0 Df_bar = -1 + 2 pi (x* - 1 + x* - u) < 0 throughout.
* ``jordan-kink`` (states th, x, y): x' = -eps x (1 + cos th), y' = -eps y (1 + cos th), x* = (0, 0), reset
  x+ = x + m y, y+ = y with m = max(u - 1, 0). DR_bar = S0 = [[1, m], [0, 1]], S1 = 0: for m > 0 the
  eigenvalue 1 of S0 has algebraic multiplicity 2 and geometric 1 (a non-diagonal Jordan block), so Def.
  1(vi)(b) fails once m exceeds the rank tolerance RTOL ||S0||_2 (about 1e-9), i.e. at u = 1 + 1e-9.
  The true map is e [[1, m], [0, 1]]: fixed point 0, a double multiplier e for every u.

Each change is located by bisection in u to def1_xtol = 1e-12 (relative): the bracket [a, b] (b the
first u at which the analysis says 'fail') holds the closed-form root u = 1 + 1e-9 (or 1 + 1e-8) up to
the tolerance's own dependence on u (which moves the root by about 1e-18).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hybavg.continuation import continuation
from hybavg.model.files import loads

E = math.exp(-2 * math.pi * 0.1)   # contraction of x - u over one cycle at eps = 0.1

_HEAD = """
[parameters]
eps = 0.1
u = 0.5
[flow]
th = "1"
"""

FBAR_KINK = """
name = "fbar-kink"
description = "Def. 1(iii) fails beyond u = 1: the averaging data's x* = min(u, 1) is f_bar's zero only up to u = 1"
[state]
phase = "th"
slow = ["x"]
[averaging]
eps = "eps"
fixed_point = { th = "2*pi", x = "min(u, 1)" }
""" + _HEAD + """x = "eps*(u - x)*(1 + cos(th))"
[[guards]]
name = "valve"
expr = "th - 2*pi"
direction = "rising"
[guards.reset]
th = "0"
x = "x"
"""

RESET_KINK = """
name = "reset-kink"
description = "Def. 1(v)(b) fails beyond u = 1: x* = min(u, 1) is a zero of f_bar, fixed by the reset only up to 1"
[state]
phase = "th"
slow = ["x"]
[averaging]
eps = "eps"
fixed_point = { th = "2*pi", x = "min(u, 1)" }
""" + _HEAD + """x = "eps*(x - u)*(x - 1)*(1 + cos(th))"
[[guards]]
name = "valve"
expr = "th - 2*pi"
direction = "rising"
[guards.reset]
th = "0"
x = "x - eps*(x - u)"
"""

JORDAN_KINK = """
name = "jordan-kink"
description = "Def. 1(vi)(b) fails beyond u = 1: S0 = [[1, max(u - 1, 0)], [0, 1]]"
[state]
phase = "th"
slow = ["x", "y"]
[averaging]
eps = "eps"
fixed_point = { th = "2*pi", x = "0", y = "0" }
""" + _HEAD + """x = "-eps*x*(1 + cos(th))"
y = "-eps*y*(1 + cos(th))"
[[guards]]
name = "valve"
expr = "th - 2*pi"
direction = "rising"
[guards.reset]
th = "0"
x = "x + max(u - 1, 0)*y"
y = "y"
"""

XTOL = 1e-12


def _run(text: str, stop: float = 1.5, **kw):
    model = loads(text, source="<def1 test model>")
    return continuation(model, "u", 0.5, stop, **{"def1_xtol": XTOL, **kw})


@pytest.mark.parametrize(("text", "stop", "cid", "label", "root"), [
    (FBAR_KINK, 1.5, "iii", "(iii)", 1 + 1e-9),
    (RESET_KINK, 1.1, "v_b", "(v)(b)", 1 + 1e-8),
    (JORDAN_KINK, 1.5, "vi_b", "(vi)(b)", 1 + 1e-9)])
def test_condition_failing_beyond_u_1_is_located_and_stops_the_branch(text: str, stop: float, cid: str, label: str,
                                                                      root: float) -> None:
    br = _run(text, stop)
    changes = br.special("condition_change")
    assert len(changes) == 1
    ch = changes[0]
    cond = ch.condition
    assert cond["id"] == cid and cond["label"] == label and cond["from"] == "pass" and cond["to"] == "fail"
    a, b = cond["bracket"]
    # the analysis' own tolerance puts the change at `root` (module notes); bisection to 1e-12
    assert a < b and b - a <= XTOL * max(1.0, abs(b)) * 1.0000001
    assert a <= root + 1e-15 and root - 1e-15 <= b
    assert ch.value == b and cond["before"]["status"] == "pass" and cond["after"]["status"] == "fail"
    assert f"Def. 1{label} pass -> fail" in ch.message
    # stop_on_def1: the branch ends at the located point, nothing beyond it
    assert br.stop_reason.startswith(f"Def. 1{label} fails at u = ")
    assert br.points[-1] is ch.point and br.special_points[-1].kind == "end"
    assert np.all(br.values <= b)
    # every other condition holds all along
    assert all(c.status == "pass" for c in _run_analysis(text, 0.75))


def _run_analysis(text: str, u: float):
    import hybavg

    return hybavg.analyze(loads(text, source="<def1 test model>").with_params(u=u)).conditions


def test_fbar_kink_branch_values_and_evidence() -> None:
    br = _run(FBAR_KINK)
    for q in br.points:       # true fixed point u, multiplier exp(-2 pi eps) (module notes)
        assert abs(q.fixed_point[0] - q.value) <= 1e-11
        assert abs(q.eigenvalues[0].real - E) <= 1e-10
    ev = br.special("condition_change")[0].condition
    # the evidence is the analysis' numbers either side: f_bar(x2*) = max(u - 1, 0) at the two ends
    fa = ev["before"]["values"]["f_bar_at_fixed_point"][0]
    fb = ev["after"]["values"]["f_bar_at_fixed_point"][0]
    a, b = ev["bracket"]
    assert abs(fa - max(a - 1, 0)) <= 1e-15 and abs(fb - (b - 1)) <= 1e-15
    assert abs(fa) <= ev["before"]["tolerance"] < abs(fb)


@pytest.fixture(scope="module")
def reset_kink_on() -> object:
    return _run(RESET_KINK, 1.1, stop_on_def1=False)


def test_without_the_stop_the_branch_goes_on_and_the_change_is_reported(reset_kink_on) -> None:
    br = reset_kink_on
    assert br.stop_reason == "reached stop = 1.1 (u = 1.1)"
    assert "condition_change" in [s.kind for s in br.special_points]
    assert [s.condition["id"] for s in br.special("condition_change")] == ["v_b"]
    for q in br.points:       # fixed point u, multiplier (1 - eps) exp(2 pi eps (u - 1)) (module notes)
        u = q.value
        assert abs(q.fixed_point[0] - u) <= 1e-11
        assert abs(q.eigenvalues[0].real - 0.9 * math.exp(2 * math.pi * 0.1 * (u - 1))) <= 1e-10
    d = br.to_dict()
    json.dumps(d, allow_nan=False)
    sp = next(s for s in d["special_points"] if s["kind"] == "condition_change")
    assert sp["condition"]["id"] == "v_b"
    assert set(sp["condition"]) >= {"id", "label", "from", "to", "bracket", "before", "after"}
    assert sp["condition"]["after"]["detail"].startswith("pi_2 R(x*) - x2* = ")


def test_change_back_to_pass_is_reported_going_down() -> None:
    # from u = 1.5 (where (iii) fails) down to 0.5: the change fail -> pass at u = 1 + 1e-9, no stop
    model = loads(FBAR_KINK, source="<def1 test model>")
    br = continuation(model, "u", 1.5, 0.5, def1_xtol=XTOL)
    assert br.stop_reason == "reached stop = 0.5 (u = 0.5)"
    ch = br.special("condition_change")
    assert len(ch) == 1 and ch[0].condition["from"] == "fail" and ch[0].condition["to"] == "pass"
    b = ch[0].value
    assert 1.0 <= b <= 1.0 + 1e-9 + 4 * XTOL
    assert "Thm. 1 does not apply beyond" not in ch[0].message


@pytest.mark.parametrize("stride", [2, 50])
def test_stride_does_not_move_the_located_change(stride: int) -> None:
    br = _run(JORDAN_KINK, def1_stride=stride, stop_on_def1=False)
    ch = br.special("condition_change")
    assert len(ch) == 1 and ch[0].condition["id"] == "vi_b"
    assert 1.0 + 1e-9 - 4 * XTOL <= ch[0].value <= 1.0 + 1e-9 + 4 * XTOL
    for q in br.points:       # fixed point 0, double multiplier e
        assert np.max(np.abs(q.fixed_point)) <= 1e-12
        assert np.max(np.abs(q.eigenvalues - E)) <= 1e-7   # a defective pair: eigvals split by ~sqrt(eps_mach)


@pytest.mark.parametrize(("kw", "match"), [({"def1_stride": 0}, "def1_stride must be an integer >= 1"),
                                           ({"def1_stride": 1.5}, "def1_stride must be an integer >= 1"),
                                           ({"def1_xtol": 0.0}, "def1_xtol must be positive")])
def test_bad_recheck_arguments(kw: dict, match: str) -> None:
    from hybavg.errors import ParameterError

    with pytest.raises(ParameterError, match=match):
        _run(FBAR_KINK, **kw)


def test_cli_json_carries_the_condition_change(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    from hybavg.cli import main

    path = tmp_path / "reset-kink.toml"
    path.write_text(RESET_KINK)
    assert main(["continue", str(path), "--param", "u=0.5:1.1", "--def1-stride", "2", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    ch = [s for s in d["special_points"] if s["kind"] == "condition_change"]
    assert len(ch) == 1 and ch[0]["condition"]["id"] == "v_b" and ch[0]["condition"]["to"] == "fail"
    a, b = ch[0]["condition"]["bracket"]
    assert a <= 1 + 1e-8 + 1e-15 and 1 + 1e-8 - 1e-15 <= b and b - a <= 1e-10 * b * 1.0000001
    assert d["stop_reason"].startswith("Def. 1(v)(b) fails at u = 1.00000001")
    assert main(["continue", str(path), "--param", "u=0.5:1.1", "--def1-stride", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--def1-stride must be at least 1, got 0" in err


def test_table_prints_the_condition_change(reset_kink_on) -> None:
    from hybavg.cli.continuation import format_branch

    line = next(x for x in format_branch(reset_kink_on).splitlines() if x.strip().startswith("condition_change"))
    # def1_xtol = 1e-12 here: the bracket is about 1e-12 wide around 1 + 1e-8
    assert "Def. 1(v)(b) pass -> fail between u = 1.00000001" in line and "Thm. 1 does not apply beyond" in line


def test_plot_marks_the_condition_change(reset_kink_on) -> None:
    import matplotlib.pyplot as plt

    out = reset_kink_on.plot()
    try:
        marked = {k: v for k, v in out.lines.items() if k.startswith("special:") and k.endswith(":condition_change")}
        assert len(marked) == 1
        (line,) = marked.values()
        assert line.get_label() == "condition_change (v)(b) -> fail (1)"     # the value with 6 digits
        assert abs(line.get_xdata()[0] - (1 + 1e-8)) <= 1e-11
    finally:
        plt.close(out.figure)
