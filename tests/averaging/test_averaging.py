"""The averaging analysis on the paper's own examples: the hopper (Sec. IV), the rank-condition
counterexample (Sec. V), classical averaging (van der Pol), and bad input.

Closed forms are derived in the comments (not copied from the paper's printed formulas, which have
errors: docs/paper-notes.md#1-3) and compared with ``sp.simplify(got - want) == 0``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import sympy as sp

import hybavg
from hybavg import _symbolic
from hybavg.averaging import _CORE_CACHE, CONDITION_IDS, _scipy_true_fixed_point, analyze
from hybavg.errors import NoAveragingDataError, UnsupportedModelError

# ---------------------------------------------------------------------------- the hopper (Sec. IV)


@pytest.fixture(scope="module")
def hopper() -> hybavg.HybridSystem:
    return hybavg.load_model("hopper")


@pytest.fixture(scope="module")
def hopper_report(hopper: hybavg.HybridSystem):
    return analyze(hopper)


def _syms(system, *names):
    return [system.symbol(n) for n in names]


def test_hopper_averaged_field_closed_form(hopper, hopper_report) -> None:
    # Corrected eq. (25) (vertHopVF): a' = -eps v cos(psi)/omega, v = omega (a beta - k) cos(psi). In phase
    # time (divide by omega): da/dpsi = -eps (a beta - k) cos^2(psi)/omega; the average over [0, pi]
    # of cos^2 is 1/2, so f_bar(a) = (k - a beta)/(2 omega) and Df_bar = -beta/(2 omega).
    a, k, beta, omega = _syms(hopper, "a", "k", "beta", "omega")
    af = hopper_report.averaged_field
    assert af.method.startswith("symbolic")
    assert sp.simplify(af.expr[0] - (k - a * beta) / (2 * omega)) == 0
    assert sp.simplify(af.jacobian_expr[0, 0] + beta / (2 * omega)) == 0
    assert af.jacobian_at_fixed_point[0, 0] == pytest.approx(-10 / (2 * 50), rel=1e-12)
    assert af.phase_period == pytest.approx(math.pi, rel=1e-15)
    assert sp.simplify(af.phase_rate - omega) == 0
    assert "phase time" in hopper_report.condition("ii").detail


def test_hopper_DRbar_S0_S1_W(hopper, hopper_report) -> None:
    # eq. (4) (npDRgeneral) at x* = (pi, k/beta): D gamma = (omega, eps beta^2/k), F = (omega, 0),
    # D_2 R = 1, D_1 R = g/omega^2, so DR_bar = 1 - (g/omega)(eps beta^2/k)/omega^2 exactly in eps.
    k, beta, omega, g, eps = _syms(hopper, "k", "beta", "omega", "g", "eps")
    rep = hopper_report
    assert sp.simplify(rep.DRbar_expr[0, 0] - (1 - eps * g * beta**2 / (k * omega**3))) == 0
    assert sp.simplify(rep.S0_expr[0, 0] - 1) == 0
    S1 = -g * beta**2 / (k * omega**3)
    assert sp.simplify(rep.S1_expr[0, 0] - S1) == 0
    # W = S0^T S1 + x1* Df_bar with S0 = 1, x1* = pi
    W = S1 - sp.pi * beta / (2 * omega)
    assert sp.simplify(rep.orthogonal_reset.W_expr[0, 0] - W) == 0
    vals = {"k": 0.4, "beta": 10.0, "omega": 50.0, "g": 9.81, "eps": 2.0}
    num = {hopper.symbol(n): v for n, v in vals.items()}
    assert rep.DRbar[0, 0] == pytest.approx(float((1 - eps * g * beta**2 / (k * omega**3)).subs(num)), rel=1e-13)
    assert rep.S1[0, 0] == pytest.approx(-9.81 * 100 / (0.4 * 50**3), rel=1e-13)
    assert rep.orthogonal_reset.W[0, 0] == pytest.approx(float(W.subs(num)), rel=1e-13)
    # Thm. 1 at the model's eps = 2: DP_bar = DR_bar (1 + eps pi Df_bar)
    dp = (1 - 2 * 9.81 * 100 / (0.4 * 50**3)) * (1 + 2 * math.pi * (-0.1))
    assert rep.DPbar[0, 0] == pytest.approx(dp, rel=1e-13)
    assert rep.predicted_eigenvalues[0] == pytest.approx(dp, rel=1e-13)
    assert rep.orthogonal_reset.applies and rep.orthogonal_reset.negative_definite


def test_hopper_all_conditions_pass_and_stable(hopper_report) -> None:
    rep = hopper_report
    assert [c.id for c in rep.conditions] == list(CONDITION_IDS)
    assert all(c.status == "pass" for c in rep.conditions), [c for c in rep.conditions if c.status != "pass"]
    assert rep.averageable
    assert rep.verdict == "stable"
    assert "orthogonal" in rep.reason and "negative definite: yes" in rep.reason


def test_hopper_verdict_is_leading_order_not_at_eps(hopper) -> None:
    # At eps = 12 DP_bar = (1 - 0.2354)(1 - 3.77) < -1, yet for eps small enough the hopper is stable.
    rep = analyze(hopper, eps=12.0)
    assert abs(rep.predicted_eigenvalues[0]) > 1
    assert rep.verdict == "stable"


def test_hopper_to_dict_is_json(hopper_report) -> None:
    d = hopper_report.to_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert set(back) == {"model", "params", "eps", "conditions", "averageable", "averaged_field", "DRbar", "S0",
                         "S1", "DPbar", "predicted_eigenvalues", "orthogonal_reset", "verdict", "reason"}
    assert [c["id"] for c in back["conditions"]] == list(CONDITION_IDS)
    assert all(set(c) >= {"id", "status", "detail"} for c in back["conditions"])
    assert set(back["averaged_field"]) >= {"expr", "method", "jacobian_at_fixed_point"}
    assert set(back["orthogonal_reset"]) == {"applies", "W", "W_expr", "negative_definite"}
    # 'beta' is also a SymPy function, so the names are given to the parser explicitly
    names = {n: sp.Symbol(n) for n in ("k", "beta", "omega", "g")}
    k, beta, omega, g = names.values()
    W = sp.parse_expr(back["orthogonal_reset"]["W_expr"][0][0], local_dict=names)
    assert sp.simplify(W - (-g * beta**2 / (k * omega**3) - sp.pi * beta / (2 * omega))) == 0
    assert back["predicted_eigenvalues"] == [[pytest.approx(hopper_report.DPbar[0, 0]), 0.0]]
    assert back["S0"] == [[1.0]] and back["verdict"] == "stable"


# ---------------------------------------------------------------------------- the counterexample (Sec. V)
def test_counterexample_rank_condition_fails() -> None:
    rep = analyze("counterexample", eps=0.1)
    for cid in CONDITION_IDS:
        assert rep.condition(cid).status == ("fail" if cid == "vi_c" else "pass"), rep.condition(cid)
    assert not rep.averageable
    assert rep.verdict == "inconclusive"
    assert "(vi)(c)" in rep.reason
    # S0 = 1, S1 = x1*, Df_bar = -1: S1 + x1* S0 Df_bar = 0 exactly
    assert rep.S0[0, 0] == 1.0 and rep.S1[0, 0] == 1.0
    assert rep.averaged_field.jacobian_at_fixed_point[0, 0] == -1.0
    assert rep.condition("vi_c").values["sigma_min"] == 0.0


@pytest.mark.parametrize("eps", [0.01, 0.03, 0.1])
def test_counterexample_prediction_and_truth(eps: float) -> None:
    # Thm. 1's (formal) prediction (1 + eps)(1 - eps) = 1 - eps^2 against the true multiplier
    # (1 + eps) exp(-eps) = 1 - eps^2/2 + eps^3/3 + O(eps^4) (flow x2' = -eps x2 for unit time, reset).
    rep = analyze("counterexample", eps=eps, true_map=_scipy_true_fixed_point)
    assert rep.predicted_eigenvalues[0].real == pytest.approx(1 - eps**2, abs=1e-14)
    true = rep.true_eigenvalues[0].real
    assert true == pytest.approx((1 + eps) * math.exp(-eps), abs=1e-11)
    assert (true - (1 - eps**2 / 2)) / eps**3 == pytest.approx(1 / 3, abs=0.05)
    assert rep.gap == pytest.approx(abs(true - (1 - eps**2)), rel=1e-9)


# ---------------------------------------------------------------------------- classical averaging
def test_vanderpol_reduces_to_classical_averaging() -> None:
    # f_bar(r) = <r sin^2 (1 - r^2 cos^2)> = r/2 - r^3/8 per unit phase, Df_bar(2) = 1/2 - 3/2 = -1;
    # identity reset: DR_bar = 1, S0 = 1, S1 = 0, DP_bar = 1 + 2 pi eps Df_bar (classical averaging).
    system = hybavg.load_model("vanderpol")
    rep = analyze(system, eps=0.05)
    r = system.symbol("r")
    assert sp.simplify(rep.averaged_field.expr[0] - (r / 2 - r**3 / 8)) == 0
    assert rep.averaged_field.jacobian_at_fixed_point[0, 0] == pytest.approx(-1.0, rel=1e-13)
    assert sp.simplify(rep.DRbar_expr[0, 0] - 1) == 0 and sp.simplify(rep.S1_expr[0, 0]) == 0
    assert rep.predicted_eigenvalues[0].real == pytest.approx(1 - 2 * math.pi * 0.05, rel=1e-13)
    assert rep.averageable and rep.verdict == "stable"


def test_no_guard_means_phase_circle() -> None:
    # Without a guard the phase lives on [0, x1*]/(0 ~ x1*): R_bar = id (Remark "Relation to
    # classical averaging"), the same analysis as the explicit identity reset.
    system = hybavg.hybrid_system(
        name="vdp-circle", states=["psi", "r"], params={"eps": 0.05},
        flow={"psi": "1 + eps*sin(psi)*cos(psi)*(1 - r**2*cos(psi)**2)",
              "r": "eps*r*sin(psi)**2*(1 - r**2*cos(psi)**2)"},
        averaging={"phase": "psi", "slow": ["r"], "eps": "eps", "fixed_point": {"psi": "2*pi", "r": "2"}})
    rep = analyze(system)
    assert rep.guard == "phase_circle" and any("classical" in n for n in rep.notes)
    assert rep.S0[0, 0] == 1.0 and rep.S1[0, 0] == 0.0
    assert rep.predicted_eigenvalues[0].real == pytest.approx(1 - 2 * math.pi * 0.05, rel=1e-13)
    assert rep.verdict == "stable"
    # the true map on the section psi = 0 of the circle (hybavg's SciPy reference: no guard to compile)
    # is the one of the model with the explicit identity reset
    from hybavg.averaging import compare

    cmp = compare(system, [0.01, 0.02])
    assert cmp.method == "hybavg.averaging (SciPy reference)"
    ref = compare("vanderpol", [0.01, 0.02], true_map=_scipy_true_fixed_point)
    assert np.allclose(np.concatenate(cmp.true_eigenvalues), np.concatenate(ref.true_eigenvalues), rtol=0,
                       atol=1e-10)


# ---------------------------------------------------------------------------- bad input
def _simple(**over):
    spec = dict(name="bad", states=["x1", "x2"], params={"eps": 0.1},
                flow={"x1": "1", "x2": "eps*(1 - x2)"},
                guards=[hybavg.Guard(name="g", expr="x1 - 1", direction="rising", reset={"x1": "0", "x2": "x2"})],
                averaging={"phase": "x1", "slow": ["x2"], "eps": "eps", "fixed_point": {"x1": "1", "x2": "1"}})
    spec.update(over)
    return hybavg.hybrid_system(**spec)


def test_no_averaging_data_is_a_specific_error() -> None:
    with pytest.raises(NoAveragingDataError, match="no averaging data"):
        analyze(_simple(averaging=None))
    with pytest.raises(NoAveragingDataError):
        analyze("bouncing-ball")


def test_fixed_point_not_on_guard_fails_iv() -> None:
    rep = analyze(_simple(guards=[hybavg.Guard(name="g", expr="x1 - 1.5", direction="rising",
                                               reset={"x1": "0", "x2": "x2"})]))
    iv = rep.condition("iv")
    assert iv.status == "fail" and "not on the guard" in iv.detail
    assert iv.values["gamma_at_x_star"] == pytest.approx(-0.5)
    assert rep.verdict == "inconclusive" and "(iv)" in rep.reason


def test_slow_field_not_vanishing_fails_ii() -> None:
    rep = analyze(_simple(flow={"x1": "1", "x2": "-x2 + eps*(1 - x2)"}))
    ii = rep.condition("ii")
    assert ii.status == "fail" and "dx2/dt = -x2" in ii.detail
    assert rep.condition("iii").status == "unknown"
    assert rep.verdict == "inconclusive"
    assert rep.DPbar is None and rep.predicted_eigenvalues is None
    json.dumps(rep.to_dict(), allow_nan=False)


def test_state_dependent_phase_rate_fails_ii() -> None:
    rep = analyze(_simple(flow={"x1": "1 + x2**2", "x2": "eps*(1 - x2)"}))
    ii = rep.condition("ii")
    assert ii.status == "fail" and "depends on the state (x2)" in ii.detail
    assert rep.verdict == "inconclusive"


def test_state_dependent_phase_reset_fails_v_a() -> None:
    rep = analyze(_simple(guards=[hybavg.Guard(name="g", expr="x1 - 1", direction="rising",
                                               reset={"x1": "x2 - 1", "x2": "x2"})]))
    assert rep.condition("v_a").status == "fail" and "depends on the state" in rep.condition("v_a").detail
    assert rep.verdict == "inconclusive"


def test_constant_phase_reset_is_shifted() -> None:
    # pi_1 R = 0.25: the phase runs over [0.25, 1], period 0.75; x2' = eps (1 - x2) gives
    # f_bar = 1 - x2 whatever the period, so DP_bar = 1 - 0.75 eps.
    rep = analyze(_simple(guards=[hybavg.Guard(name="g", expr="x1 - 1", direction="rising",
                                               reset={"x1": "0.25", "x2": "x2"})]))
    assert rep.condition("v_a").status == "pass" and "shifted" in rep.condition("v_a").detail
    assert rep.averaged_field.phase_period == pytest.approx(0.75)
    assert rep.predicted_eigenvalues[0].real == pytest.approx(1 - 0.75 * 0.1, rel=1e-13)
    assert rep.verdict == "stable"


def test_wrong_crossing_direction_fails_iv() -> None:
    rep = analyze(_simple(guards=[hybavg.Guard(name="g", expr="x1 - 1", direction="falling",
                                               reset={"x1": "0", "x2": "x2"})]))
    assert rep.condition("iv").status == "fail" and "fires on falling" in rep.condition("iv").detail


def test_modes_that_do_not_form_a_cycle_are_unsupported() -> None:
    def guard(name, target, expr="x1 - 1"):
        return hybavg.Guard(name=name, expr=expr, direction="rising", reset={"x1": "0", "x2": "x2"}, target=target)

    flow = {"x1": "1", "x2": "-eps*x2"}
    avg = {"phase": "x1", "slow": ["x2"], "eps": "eps", "fixed_point": {"x1": "1", "x2": "0"}}
    two_guards = [hybavg.Mode(name="a", flow=flow, guards=(guard("ab", "b"), guard("aa", "a", "x1 - 2"))),
                  hybavg.Mode(name="b", flow=flow, guards=(guard("ba", "a"),))]
    system = hybavg.hybrid_system(name="two", states=["x1", "x2"], params={"eps": 0.1}, modes=two_guards,
                                  averaging=avg)
    with pytest.raises(UnsupportedModelError, match="one guard per mode"):
        analyze(system)
    no_return = [hybavg.Mode(name="a", flow=flow, guards=(guard("ab", "b"),)),
                 hybavg.Mode(name="b", flow=flow, guards=(guard("bb", "b"),))]
    system = hybavg.hybrid_system(name="two", states=["x1", "x2"], params={"eps": 0.1}, modes=no_return,
                                  averaging=avg)
    with pytest.raises(UnsupportedModelError, match="do not lead back"):
        analyze(system)


def test_phase_rate_not_positive_fails_i() -> None:
    # x1' = 1 + eps sin(2 pi x1) * 5 vanishes somewhere when eps = 0.5 (docs/paper-notes.md#6)
    rep = analyze(_simple(flow={"x1": "1 + 5*eps*sin(2*pi*x1)", "x2": "eps*(1 - x2)"}, params={"eps": 0.5}))
    assert rep.condition("i").status == "fail" and "phase rate is not positive" in rep.condition("i").detail


def test_quadrature_fallback_when_symbolic_integration_gives_up(monkeypatch) -> None:
    # exp(sin(x1)^3) has no elementary antiderivative; with a tiny budget SymPy gives up and f_bar
    # comes from adaptive Gauss-Kronrod quadrature. c0 = <exp(sin^3)> over [0, 2 pi],
    # f_bar = c0 - x2, x2* = c0, Df_bar = -1.
    # the trapezoidal rule is spectrally accurate for a smooth periodic integrand
    s = np.linspace(0, 2 * math.pi, 128, endpoint=False)
    c0 = float(np.mean(np.exp(np.sin(s) ** 3)))
    system = _simple(flow={"x1": "1", "x2": "eps*(exp(sin(x1)**3) - x2)"}, params={"eps": 0.1, "c0": c0},
                     guards=[hybavg.Guard(name="g", expr="x1 - 2*pi", direction="rising",
                                          reset={"x1": "0", "x2": "x2"})],
                     averaging={"phase": "x1", "slow": ["x2"], "eps": "eps",
                                "fixed_point": {"x1": "2*pi", "x2": "c0"}})
    monkeypatch.setattr(_symbolic, "DEFAULT_BUDGET", 0.05)
    _CORE_CACHE.clear()
    try:
        rep = analyze(system)
    finally:
        _CORE_CACHE.clear()
    af = rep.averaged_field
    assert af.expr is None and af.method.startswith("quadrature")
    assert af.jacobian_at_fixed_point[0, 0] == pytest.approx(-1.0, abs=1e-12)
    assert rep.condition("iii").status == "pass"
    assert abs(rep.condition("iii").values["f_bar_at_fixed_point"][0]) < 1e-12
    assert rep.orthogonal_reset.W_expr is None
    assert rep.predicted_eigenvalues[0].real == pytest.approx(1 - 2 * math.pi * 0.1, rel=1e-12)


def test_budget_runner_abandons_slow_work() -> None:
    import time

    t0 = time.perf_counter()
    ok, out = _symbolic.run_with_budget(lambda: time.sleep(2.0), 0.05)
    assert not ok and out is None and time.perf_counter() - t0 < 1.0
    assert _symbolic.run_with_budget(lambda: 1 + 1, 1.0) == (True, 2)
    assert _symbolic.run_with_budget(lambda: 1 / 0, 1.0) == (False, None)


def test_analyze_accepts_names_and_overrides_eps(hopper) -> None:
    rep = analyze("hopper", eps=0.5)
    assert rep.eps == 0.5 and rep.params["eps"] == 0.5
    assert rep.DRbar[0, 0] == pytest.approx(1 - 0.5 * 9.81 * 100 / (0.4 * 50**3), rel=1e-13)
    assert np.isclose(analyze(hopper.with_params(eps=0.5)).DPbar, rep.DPbar, rtol=1e-14, atol=0).all()


def test_S0_varying_with_x2_fails_vi_a() -> None:
    # R_2 = x2 + 0.1 x2^2 with constant flow time: DR_bar(x2) = 1 + 0.2 x2 at eps = 0, so S0 depends on
    # x2 (against the footnote to eq. (7) (DRtaylor)), although S0(x2* = 0) = 1.
    rep = analyze(_simple(flow={"x1": "1", "x2": "-eps*x2"},
                          guards=[hybavg.Guard(name="g", expr="x1 - 1", direction="rising",
                                               reset={"x1": "0", "x2": "x2 + 0.1*x2**2"})],
                          averaging={"phase": "x1", "slow": ["x2"], "eps": "eps",
                                     "fixed_point": {"x1": "1", "x2": "0"}}))
    vi_a = rep.condition("vi_a")
    assert rep.S0[0, 0] == 1.0
    assert vi_a.status == "fail" and "varies with x2" in vi_a.detail
    assert vi_a.values["S0_variation"] == pytest.approx(0.2, rel=1e-6)
    assert rep.verdict == "inconclusive"


def test_complex_step_matches_the_series(hopper_report) -> None:
    # the numeric fallback for S0, S1 (complex step in eps) against the symbolic eps-series
    from hybavg.averaging import _complex_step, _core, _guard_sym, _Num

    system = hybavg.load_model("hopper")
    core = _core(system)
    g = core.guards[0]
    S0, S1 = _complex_step(core, _guard_sym(core, g), _Num(core, dict(system.params), g))
    assert S0[0, 0] == pytest.approx(1.0, abs=1e-15)
    assert S1[0, 0] == pytest.approx(hopper_report.S1[0, 0], rel=1e-13)


@pytest.mark.parametrize("over, cid, words", [
    # the reset is not defined (log 0) or not real (sqrt of a negative number) at x*
    (dict(guards=[hybavg.Guard(name="g", expr="x1 - 1", direction="rising",
                               reset={"x1": "0", "x2": "log(x2 - 1)"})]), "v_b", "-inf"),
    (dict(guards=[hybavg.Guard(name="g", expr="x1 - 1", direction="rising",
                               reset={"x1": "0", "x2": "sqrt(x2 - 2)"})]), "v_b", "nan"),
    # sqrt(eps) is not eps times a smooth function
    (dict(flow={"x1": "1", "x2": "sqrt(eps)*(1 - x2)"}), "ii", "not eps times a smooth function"),
    # a pole on the nominal orbit
    (dict(flow={"x1": "1", "x2": "eps*(1 - x2)/(x1 - 0.5)"}), "i", "not finite"),
    # a guard that does not depend on the phase
    (dict(guards=[hybavg.Guard(name="g", expr="x2 - 1", direction="rising",
                               reset={"x1": "0", "x2": "x2"})]), "iv", "D1 gamma(x*) = 0 vanishes"),
    # x* outside the guard's region
    (dict(guards=[hybavg.Guard(name="g", expr="x1 - 1", direction="rising",
                               reset={"x1": "0", "x2": "x2"}, where=["x1 > 2"])]), "iv", "outside"),
])
def test_bad_models_fail_a_condition_not_crash(over, cid, words) -> None:
    rep = analyze(_simple(**over))
    c = rep.condition(cid)
    assert c.status == "fail" and words in c.detail
    assert rep.verdict == "inconclusive" and not rep.averageable
    json.dumps(rep.to_dict(), allow_nan=False)


def test_guard_through_x_star_is_chosen_among_several() -> None:
    rep = analyze(_simple(guards=[
        hybavg.Guard(name="far", expr="x1 - 3", direction="rising", reset={"x1": "0", "x2": "x2"}),
        hybavg.Guard(name="near", expr="x1 - 1", direction="rising", reset={"x1": "0", "x2": "x2"})]))
    assert rep.guard == "near" and any("near" in n for n in rep.notes)
    assert rep.verdict == "stable"


def test_cancelled_work_stops_even_when_the_cancellation_lands_in_a_finaliser() -> None:
    """The asynchronous stop can arrive while the garbage collector runs a __del__ in the worker;
    Python would report it as "Exception ignored" and let the work go on. It must neither be reported
    nor leave the work running. Here the first stop request lands inside a finaliser for certain (the
    finaliser waits for it), the work itself is ordinary Python."""
    import sys
    import threading
    import time

    inside, posted = threading.Event(), threading.Event()
    progress: list[float] = []

    class Finaliser:
        def __del__(self) -> None:
            if not inside.is_set():
                inside.set()
                while not posted.is_set():  # bytecodes: the stop request is delivered here
                    pass
                time.sleep(0.01)

    def work() -> None:
        try:
            Finaliser()  # dropped at once: its __del__ runs in this thread
            end = time.monotonic() + 20.0
            while time.monotonic() < end:
                total = 0
                for i in range(2000):
                    total += i
                progress.append(time.monotonic())
        except _symbolic._Cancelled:
            pass
        finally:
            _symbolic._leave(threading.get_ident())

    seen: list[object] = []
    previous = sys.unraisablehook
    sys.unraisablehook = seen.append
    try:
        worker = threading.Thread(target=work, daemon=True)
        worker.start()
        assert inside.wait(5.0)
        _symbolic._cancel(worker)
        posted.set()
        worker.join(2.0)
        assert not worker.is_alive(), "the cancelled work is still running"
    finally:
        sys.unraisablehook = previous
        _symbolic._CANCELLED.discard(worker.ident)
    assert not [u for u in seen if isinstance(getattr(u, "exc_value", None), _symbolic._Cancelled)]
    assert progress, "the work ran after the finaliser"
