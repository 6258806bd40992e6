"""The averaging analysis of a numerically folded model (a flight SymPy cannot solve): the reset is the
flow-to-event map with its variational Jacobian, S0 and S1 follow by central differences in eps.

Closed forms for the hopper (Sec. IV, docs/paper-notes.md#1): with a' = eps (k - a beta) cos^2(psi) over
psi in [0, pi], f_bar = (k - a beta)/(2 omega) per unit phase, Df_bar = -beta/(2 omega); the ballistic
flight gives S0 = 1 and S1 = -g beta^2/(k omega^3), so W = S1 + pi Df_bar; the true multiplier is
(1 - eps g beta^2/(k omega^3)) exp(-pi eps beta/(2 omega)).

A drag that is O(eps^2) cannot change S0 or S1 (the first order of DR_bar), so its S1 must be the ballistic
one, while the reset no longer returns exactly to x2* (Def. 1(v)(b) fails by O(eps^2)); the prediction error
then is O(eps^2) (the fixed point moves by O(eps), the multiplier by O(eps^2)). A drag that is O(eps) enters
S1 and moves R(x*) by O(eps): not averageable, which the analysis must say.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import hybavg
from hybavg.averaging import NumericallyFoldedModel, NumericReset, analyze, compare
from hybavg.cli import main
from hybavg.derive import derive, folded_reset
from hybavg.model.files import builtin_text, loads

OMEGA, K, BETA, G = 50.0, 0.4, 10.0, 9.81
S1_BALLISTIC = -G * BETA**2 / (K * OMEGA**3)          # -0.01962
DF = -BETA / (2 * OMEGA)                               # -0.1


def true_multiplier(eps: float) -> float:
    return (1 - eps * G * BETA**2 / (K * OMEGA**3)) * math.exp(-math.pi * eps * BETA / (2 * OMEGA))


def _drag_model(law: str) -> hybavg.HybridSystem:
    text = builtin_text("hopper-physical").replace("z0 = 1.0", "z0 = 1.0\ncd = 0.5")
    text = text.replace('zdot = "-g"', f'zdot = "-g - {law}*zdot"').replace('name = "hopper-physical"',
                                                                           'name = "hopper-drag"')
    return loads(text, source=f"<hopper with drag {law}*zdot>")


@pytest.fixture(scope="module")
def symbolic():
    return derive("hopper-physical", "stance", "z0 - z")


@pytest.fixture(scope="module")
def numeric():
    return derive("hopper-physical", "stance", "z0 - z", numeric=True)


@pytest.fixture(scope="module")
def drag2():
    """Linear drag with coefficient cd eps^2."""
    return derive(_drag_model("eps**2*cd"), "stance", "z0 - z")


def test_numeric_fold_path_equals_the_symbolic_fold(symbolic, numeric):
    assert symbolic.method == "symbolic" and numeric.method == "numeric"
    folded = numeric.averageable
    assert isinstance(folded, NumericallyFoldedModel) and numeric.averageable is numeric.folded
    rs, rn = analyze(symbolic.system), analyze(folded, true_map=True)
    assert rs.verdict == rn.verdict == "stable" and rn.averageable
    # tolerance: S1 to its own error estimate (round-off of differences of a DR integrated to rtol 1e-12)
    assert rn.S1_error is not None and rn.S1_error < 1e-7
    assert abs(rn.S1[0, 0] - rs.S1[0, 0]) <= min(rn.S1_error, 1e-9)
    assert abs(rn.S1[0, 0] - S1_BALLISTIC) <= 1e-9
    for a, b in ((rn.S0, rs.S0), (rn.DRbar, rs.DRbar), (rn.DPbar, rs.DPbar), (rn.orthogonal_reset.W,
                                                                              rs.orthogonal_reset.W)):
        assert np.max(np.abs(a - b)) <= 1e-10
    assert rn.orthogonal_reset.W[0, 0] == pytest.approx(S1_BALLISTIC + math.pi * DF, abs=1e-9)
    # no closed forms for the numeric reset, and the method says how S1 was obtained
    assert rn.S1_expr is None and "central differences" in rn.taylor_method and rs.S1_expr is not None
    # the true map (the engine on the chart model) against the closed form
    assert abs(rn.true_eigenvalues[0] - true_multiplier(2.0)) <= 1e-9
    assert rn.to_dict()["S1_error"] == rn.S1_error and "S1_error" not in rs.to_dict()


def test_scipy_reference_with_the_numeric_reset_gives_the_same_true_map(numeric):
    # the folded model without its engine true map: hybavg's SciPy Newton with the numeric reset
    f = numeric.folded
    bare = NumericallyFoldedModel(system=f.system, reset=f.reset)
    r = analyze(bare, eps=0.5, true_map=True)
    assert abs(r.true_eigenvalues[0] - true_multiplier(0.5)) <= 1e-9
    assert r.gap == pytest.approx(abs(true_multiplier(0.5) - r.predicted_eigenvalues[0]), abs=1e-12)


def test_reduced_reset_and_time_to_event_with_the_numeric_reset(symbolic, numeric):
    # R_bar(x2) and tau(x1*, x2) off the fixed point (eqs. (2) (vftRst), TTI): the numeric reset against the
    # closed-form one, at a = 0.05 (x2* = 0.04)
    for eps in (0.5, 2.0):
        got = hybavg.reduced_reset(numeric.averageable, [0.05], eps=eps)
        want = hybavg.reduced_reset(symbolic.system, [0.05], eps=eps)
        assert abs(got[0] - want[0]) <= 1e-10 and abs(got[0] - 0.05) > 1e-5   # R_bar is not the identity
        tau = hybavg.time_to_event(numeric.averageable, [0.05], eps=eps)
        assert tau == pytest.approx(hybavg.time_to_event(symbolic.system, [0.05], eps=eps), abs=1e-12)


def test_averaged_system_of_the_numeric_fold(symbolic, numeric):
    # P_bar = R_bar o Q_bar with R_bar from the numeric reset, against the closed-form fold's
    eps = 0.5
    num, sym = hybavg.averaged_system(numeric.averageable, eps=eps), hybavg.averaged_system(symbolic.system, eps=eps)
    assert num.folded is not None and sym.folded is None
    assert num.multipliers()[0] == pytest.approx(true_multiplier(eps), abs=1e-10)
    assert abs(num.P([0.05])[0] - sym.P([0.05])[0]) <= 1e-10
    assert abs(num.DP([0.05])[0, 0] - sym.DP([0.05])[0, 0]) <= 1e-6      # central differences of R_bar


def test_quadratic_drag_in_eps_keeps_s1_and_the_prediction_is_second_order(drag2):
    assert drag2.method == "numeric" and any("does not terminate" in n for n in drag2.notes)
    rep = analyze(drag2.averageable, eps=0.1)
    # the drag is O(eps^2): the first order of DR_bar is the ballistic one
    assert rep.S0[0, 0] == pytest.approx(1.0, abs=1e-10)
    assert abs(rep.S1[0, 0] - S1_BALLISTIC) <= max(rep.S1_error, 1e-9)
    # ... but Def. 1(v)(b) fails by O(eps^2): the defect at x* quarters when eps halves
    vb = rep.condition("v_b")
    assert vb.status == "fail" and rep.verdict == "inconclusive"
    defects = []
    for eps in (0.05, 0.1):
        v = folded_reset(drag2, {"psi": math.pi, "a": K / BETA}, params={"eps": eps})
        defects.append(v.value["a"] - K / BETA)
    assert defects[1] == pytest.approx(vb.values["pi2_R_at_x_star"][0] - K / BETA, rel=1e-6)
    assert defects[0] < 0 and math.log(defects[1] / defects[0]) / math.log(2) == pytest.approx(2.0, abs=0.02)
    # Thm. 1's prediction against the true map (engine on the unfolded chart model): O(eps^2)
    cmp = compare(drag2.averageable, [0.025, 0.05, 0.1, 0.2])
    assert cmp.method.startswith("hybavg.return_map on the chart model")
    assert cmp.slope == pytest.approx(2.0, abs=0.1)
    assert np.all(np.diff(np.log(cmp.error)) / np.log(2) > 1.8)
    assert cmp.error[0] < 5e-5
    # the true multipliers are the physical model's (the derivation's own check, at one eps)
    c = drag2.check(eps=0.1)
    assert c.agree and abs(c.derived_multipliers[0] - cmp.true_eigenvalues[2][0]) <= 1e-9


def test_linear_drag_in_eps_is_reported_not_averageable():
    d = derive(_drag_model("eps*cd"), "stance", "z0 - z")
    rep = analyze(d.averageable, eps=0.1)
    vb = rep.condition("v_b")
    assert vb.status == "fail" and rep.verdict == "inconclusive" and not rep.averageable
    # an O(eps) drag: the defect halves with eps (slope 1), and the drag enters S1 at first order
    defects = [folded_reset(d, {"psi": math.pi, "a": K / BETA}, params={"eps": e}).value["a"] - K / BETA
               for e in (0.05, 0.1)]
    assert math.log(defects[1] / defects[0]) / math.log(2) == pytest.approx(1.0, abs=0.02)
    assert abs(rep.S1[0, 0] - S1_BALLISTIC) > 0.1


def test_numeric_reset_checks_its_input():
    with pytest.raises(hybavg.errors.ParameterError, match="eps_step"):
        NumericReset(evaluate=lambda x, p: (x, np.eye(len(x))), phase=0, eps_step=0.0)
    with pytest.raises(hybavg.errors.ParameterError, match="must be a number"):
        NumericReset(evaluate=lambda x, p: (x, np.eye(len(x))), phase="a")
    with pytest.raises(hybavg.errors.ParameterError, match="single-mode"):
        NumericallyFoldedModel(system=hybavg.load_model("hopper-physical"),
                               reset=NumericReset(evaluate=lambda x, p: (x, np.eye(len(x))), phase=0))


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_analyze_and_compare_with_a_numeric_fold(capsys, tmp_path):
    path = tmp_path / "hopper-drag.toml"
    path.write_text(builtin_text("hopper-physical").replace("z0 = 1.0", "z0 = 1.0\ncd = 0.5")
                    .replace('zdot = "-g"', 'zdot = "-g - eps**2*cd*zdot"'))
    # the file's [oscillator] table is honoured by analyze and compare alike
    code, out, err = run(capsys, "analyze", str(path), "-p", "eps=0.1", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["S1"][0][0] == pytest.approx(S1_BALLISTIC, abs=1e-8) and d["S1_error"] < 1e-7
    assert {c["id"]: c["status"] for c in d["conditions"]}["v_b"] == "fail"
    code, out, err = run(capsys, "compare", str(path), "--eps", "0.05,0.1", "--json")
    assert code == 0, err
    c = json.loads(out)
    assert c["model"] == "hopper-physical-oscillator" and c["slope"] == pytest.approx(2.0, abs=0.1)
    code, _, err = run(capsys, "analyze", str(path), "--validity")
    assert code == 2 and "folded numerically" in err


def test_cli_compare_honours_the_oscillator_table(capsys):
    code, out, err = run(capsys, "compare", "hopper-physical", "--eps", "0.01,0.02", "--json")
    assert code == 0, err
    c = json.loads(out)
    assert c["model"] == "hopper-physical-oscillator"
    want = [true_multiplier(e) for e in (0.01, 0.02)]
    assert [t[0][0] for t in c["true_eigenvalues"]] == pytest.approx(want, abs=1e-9)
    assert c["slope"] == pytest.approx(2.0, abs=0.05)


def test_library_refuses_the_physical_model_with_a_pointer_to_derive():
    with pytest.raises(hybavg.errors.NoAveragingDataError, match=r"hybavg.derive\(model\).averageable"):
        analyze("hopper-physical")
