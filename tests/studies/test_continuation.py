"""Continuation of the true return map's fixed points (hybavg.continuation): closed forms along the branch.

Closed forms used here:

* Hopper (Sec. IV, corrected stance equations, docs/paper-notes.md#1), derived in tests/simulation/test_return_map.py's
  ``hopper_multiplier``: a* = k/beta is a fixed point for every eps (on it a beta - k = 0, so a' = 0 and
  the reset gives back a*), with the multiplier m(eps) = (1 - eps c) exp(-eps d), c = g beta^2/(k omega^3),
  d = pi beta/(2 omega). It vanishes at eps0 = 1/c = k omega^3/(g beta^2) = 50000/981 and is negative
  beyond (the approach to a* alternates). Thm. 1 predicts DP_bar = DR_bar (I + eps x1* Df_bar) =
  (1 - eps c)(1 - eps d) (DR_bar = 1 - eps c exactly, Df_bar = -beta/(2 omega), x1* = pi). On the orbit
  psi' = omega + eps (beta - k/a) sin(2 psi)/2 = omega: the phase rate never reaches zero.
* Sec. V counterexample (x1* = 1): the true multiplier is (1 + eps) exp(-eps), the prediction
  (1 + eps)(1 - eps) = 1 - eps^2; the phase rate is 1.

* ``stall`` (below): x1' = 1 - eps x1, x2' = -eps x2 (1 - x1), guard x1 = 1, reset (0, x2). From x1 = 0,
  x1(t) = (1 - e^(-eps t))/eps reaches 1 at T = -ln(1 - eps)/eps for eps < 1; never for eps >= 1, where
  the phase rate 1 - eps x1 vanishes on the orbit (at x1 = 1/eps <= 1): the branch ends at eps = 1, the
  zero of the nominal-orbit phase rate min_(x1 in [0, 1]) (1 - eps x1) = 1 - eps. The multiplier is
  exp(-eps int_0^T (1 - x1) dt) with int_0^T (1 - x1) dt = T (1 - 1/eps) + (1 - e^(-eps T))/eps^2
  = T (1 - 1/eps) + 1/eps, i.e. m = e^-1 (1 - eps)^(-(1 - eps)/eps) (-> 1 as eps -> 0, -> 1/e as eps -> 1).
  Averaging: f_bar = -x2 int_0^1 (1 - s) ds = -x2/2, R_bar = id (the guard does not involve x2), so
  DP_bar = 1 - eps/2.

* ``rank-q`` (below): Sec. V's counterexample with a reset gain q, R = (0, (1 + eps q x1*) x2): the true
  multiplier is (1 + eps q x1*) e^(-eps x1*), S0 = 1, S1 = q x1*, Df_bar = -1, so DP_bar =
  (1 + eps q x1*)(1 - eps x1*) and A1 = S1 + x1* S0 Df_bar = x1* (q - 1): Def. 1(vi)(c) holds for q != 1
  and fails at q = 1 (q = 1 is the paper's example). With x1* = 1, eps = 0.1: the predicted spectral
  radius 0.9 (1 + q/10) is 1 at q = 10/9, the true one e^-0.1 (1 + q/10) at q = 10 (e^0.1 - 1).

The validity limits below are the roots of these closed forms (scipy's brentq to 1e-15), compared with
the ones the continuation locates on the true branch.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import brentq

import hybavg
from hybavg.continuation import EIG_ATOL, EIG_RTOL, Branch, _Family, continuation, validity_range
from hybavg.errors import ParameterError
from hybavg.model.files import loads

OMEGA, K, BETA, G = 50.0, 0.4, 10.0, 9.81
C = G * BETA**2 / (K * OMEGA**3)
D = math.pi * BETA / (2 * OMEGA)


def hopper_true(eps: float) -> float:
    return (1 - eps * C) * math.exp(-eps * D)


def hopper_pred(eps: float) -> float:
    return (1 - eps * C) * (1 - eps * D)


@pytest.fixture(scope="module")
def hopper_branch() -> Branch:
    return continuation("hopper", "eps", 0.01, 60)


def test_hopper_branch_stays_at_a_star_with_the_closed_form_multiplier(hopper_branch: Branch) -> None:
    br = hopper_branch
    assert br.parameter == "eps" and br.coords == ("a",)
    assert br.stop_reason == "reached stop = 60 (eps = 60)"
    v = br.values
    assert v[0] == 0.01 and v[-1] == 60.0 and np.all(np.diff(v) > 0) and len(br) >= 20
    pts = list(br.points) + [s.point for s in br.special_points]
    for q in pts:
        assert abs(q.fixed_point[0] - K / BETA) <= 1e-12
        assert q.eigenvalues.shape == (1,) and q.eigenvalues[0].imag == 0
        assert abs(q.eigenvalues[0].real - hopper_true(q.value)) <= 1e-9
        assert abs(q.predicted_eigenvalues[0] - hopper_pred(q.value)) <= 1e-12
        assert q.verdict == "stable"
        assert q.min_phase_rate == pytest.approx(OMEGA, rel=1e-12)
        assert q.flow_time == pytest.approx(math.pi / OMEGA, rel=1e-9)


def test_hopper_multiplier_sign_change_located(hopper_branch: Branch) -> None:
    br = hopper_branch
    zero = br.special("multiplier_zero")
    assert len(zero) == 1
    eps0 = K * OMEGA**3 / (G * BETA**2)        # 50.968...
    assert abs(zero[0].value - eps0) <= 1e-8
    assert abs(zero[0].point.eigenvalues[0]) <= 1e-9
    assert "oscillatory" in zero[0].message
    # the branch's multiplier is positive before and negative after
    lam = np.array([q.eigenvalues[0].real for q in br.points])
    assert np.all(lam[br.values < eps0] > 0) and np.all(lam[br.values > eps0] < 0)
    # nothing else: no multiplier reaches +1 or -1, and the branch has only these special points
    assert [s.kind for s in br.special_points] == ["validity_limit", "verdict_mismatch", "multiplier_zero", "end"]
    assert br.special_points[-1].value == 60.0


def test_hopper_validity_range_against_closed_forms(hopper_branch: Branch) -> None:
    val = hopper_branch.validity
    assert val is not None and (val.eig_atol, val.eig_rtol) == (EIG_ATOL, EIG_RTOL) == (1e-2, 1e-2)

    def excess(e: float) -> float:
        return abs(hopper_true(e) - hopper_pred(e)) - (EIG_ATOL + EIG_RTOL * abs(hopper_true(e)))

    limit = brentq(excess, 0.01, 5.0, xtol=1e-15)
    # the prediction's |DP_bar| reaches 1 where (1 - eps c)(1 - eps d) = -1 (smaller root), while the
    # true multiplier stays inside the unit circle: c d e^2 - (c + d) e + 2 = 0
    mismatch = ((C + D) - math.sqrt((C + D) ** 2 - 8 * C * D)) / (2 * C * D)
    assert abs(val.validity_limit - limit) <= 1e-8
    assert abs(val.verdict_mismatch - mismatch) <= 1e-8
    assert val.phase_rate_zero is None
    assert val.reached == 60.0
    vm = hopper_branch.special("verdict_mismatch")[0]
    assert abs(vm.point.predicted_spectral_radius - 1.0) <= 1e-9 and vm.point.spectral_radius < 1
    # before the limit the error is within the tolerance, after it (up to the mismatch) not
    for q in hopper_branch.points:
        err = q.eigenvalue_error
        tol = EIG_ATOL + EIG_RTOL * q.spectral_radius
        assert (err <= tol) == (q.value <= limit) or q.value > mismatch
    assert val.text().endswith("phase rate positive on the whole range eps = 0.01 .. 60")
    assert "eigenvalues within 0.01 + 0.01 max|lambda| up to eps = 0.6295" in val.text()


def test_hopper_prediction_already_outside_the_tolerance_at_the_start() -> None:
    # from eps = 1 (beyond the validity limit 0.63) the limit is the start itself, not "never"
    br = continuation("hopper", "eps", 1.0, 10.0)
    assert [s.kind for s in br.special_points] == ["validity_limit", "verdict_mismatch", "end"]
    assert br.validity.validity_limit == 1.0 and "already at the start" in br.special_points[0].message
    mismatch = ((C + D) - math.sqrt((C + D) ** 2 - 8 * C * D)) / (2 * C * D)
    assert abs(br.validity.verdict_mismatch - mismatch) <= 1e-8


def test_hopper_to_dict_is_json_with_the_documented_keys(hopper_branch: Branch) -> None:
    d = hopper_branch.to_dict()
    text = json.dumps(d, allow_nan=False)
    assert "NaN" not in text and "Infinity" not in text
    assert d["parameter"] == "eps" and d["stop_reason"] == hopper_branch.stop_reason
    p = d["branch"][5]
    assert set(p) >= {"params", "fixed_point", "eigenvalues", "spectral_radius", "predicted_eigenvalues",
                      "predicted_spectral_radius", "verdict"}
    assert set(p["params"]) == {"omega", "k", "beta", "g", "eps"} and list(p["fixed_point"]) == ["a"]
    assert p["eigenvalues"][0][1] == 0.0
    kinds = [s["kind"] for s in d["special_points"]]
    assert kinds[-1] == "end"
    for s in d["special_points"]:
        assert set(s) >= {"kind", "params", "fixed_point", "eigenvalues", "message"}
    assert d["validity"]["phase_rate_zero"] is None


def test_counterexample_validity_range_against_closed_forms() -> None:
    br = continuation("counterexample", "eps", 0.01, 3.0)
    assert br.stop_reason == "reached stop = 3 (eps = 3)"
    for q in br.points:
        assert abs(q.fixed_point[0]) <= 1e-12
        assert abs(q.eigenvalues[0].real - (1 + q.value) * math.exp(-q.value)) <= 1e-9
        assert abs(q.predicted_eigenvalues[0].real - (1 - q.value**2)) <= 1e-12
        assert q.verdict == "inconclusive"          # Def. 1(vi)(c) fails (Sec. V)
    assert any("Def. 1 fails" in n for n in br.notes)

    def excess(e: float) -> float:
        t = (1 + e) * math.exp(-e)
        return abs(t - (1 - e * e)) - (EIG_ATOL + EIG_RTOL * t)

    val = br.validity
    assert val is not None
    assert abs(val.validity_limit - brentq(excess, 0.01, 1.0, xtol=1e-15)) <= 1e-8
    # 1 - eps^2 = -1 at eps = sqrt(2); the true multiplier (1 + eps) e^-eps < 1 for every eps > 0
    assert abs(val.verdict_mismatch - math.sqrt(2)) <= 1e-8
    assert val.phase_rate_zero is None
    assert [s.kind for s in br.special_points] == ["validity_limit", "verdict_mismatch", "end"]


STALL = """
name = "stall"
description = "Phase rate 1 - eps x1 reaches zero on the orbit at eps = 1/x1* = 1 (the cycle time grows without bound)"
[state]
phase = "x1"
slow = ["x2"]
[parameters]
eps = 0.5
[averaging]
eps = "eps"
fixed_point = { x1 = "1", x2 = "0" }
[flow]
x1 = "1 - eps*x1"
x2 = "-eps*x2*(1 - x1)"
[[guards]]
name = "section"
expr = "x1 - 1"
direction = "rising"
[guards.reset]
x1 = "0"
x2 = "x2"
"""


def test_branch_stops_where_the_guard_stops_being_transversal() -> None:
    # Def. 1(iv) needs D gamma . F != 0 at x*: here D gamma . F = 1 - eps x1* = 1 - eps, which the analysis
    # calls zero once it is <= RTOL max(1, |D gamma| max(1, |x*|)) = 1e-9, i.e. from eps = 1 - 1e-9 on;
    # located by bisection in eps to 1e-10 (relative), before the phase rate reaches zero at eps = 1
    br = continuation(loads(STALL, source="<stall test model>"), "eps", 0.01, 2.0)
    assert br.stop_reason.startswith("Def. 1(iv) fails at eps = 0.99999999")
    ch = br.special("condition_change")
    assert [c.condition["id"] for c in ch] == ["iv"] and ch[0].condition["to"] == "fail"
    a, b = ch[0].condition["bracket"]
    assert a <= 1 - 1e-9 + 1e-15 and 1 - 1e-9 - 1e-15 <= b and b - a <= 1e-10
    assert br.points[-1].value == b and br.special_points[-1].kind == "end"


def test_branch_ends_where_the_phase_rate_reaches_zero() -> None:
    br = continuation(loads(STALL, source="<stall test model>"), "eps", 0.01, 2.0, stop_on_def1=False)
    assert "the phase rate became <= 0" in br.stop_reason
    for q in br.points:
        e = q.value
        assert abs(q.fixed_point[0]) <= 1e-12
        assert abs(q.eigenvalues[0].real - math.exp(-1) * (1 - e) ** (-(1 - e) / e)) <= 1e-9
        assert abs(q.predicted_eigenvalues[0].real - (1 - e / 2)) <= 1e-12
        assert abs(q.min_phase_rate - (1 - e)) <= 1e-12
        # the event time's error is the position error (~1e-12) over the crossing speed x1' = 1 - eps
        assert abs(q.flow_time + math.log1p(-e) / e) <= 1e-9 * q.flow_time + 1e-12 / (1 - e)
    assert 1 - br.values[-1] <= 1e-6             # the branch gets to the end
    # (the change of Def. 1(iv) at eps = 1 - 1e-9, above, is reported only if the branch's last point is past it)
    assert [s.kind for s in br.special_points if s.kind != "condition_change"] == ["validity_limit",
                                                                                  "phase_rate_zero", "end"]
    val = br.validity
    assert val is not None and abs(val.phase_rate_zero - 1.0) <= 1e-8

    def excess(e: float) -> float:
        t = math.exp(-1) * (1 - e) ** (-(1 - e) / e)
        return abs(t - (1 - e / 2)) - (EIG_ATOL + EIG_RTOL * t)

    assert abs(val.validity_limit - brentq(excess, 0.01, 0.99, xtol=1e-15)) <= 1e-8
    assert val.verdict_mismatch is None          # both stay inside the unit circle


def test_physical_hopper_two_modes_on_the_touchdown_guard() -> None:
    # the same orbit in (z, zdot) with stance and flight modes; on the touchdown guard z = z0 the fixed
    # point is zdot = -a* omega cos(0) = -k omega/beta = -2 and the multiplier is the hopper's. Near
    # eps = 0 the multiplier is close to 1, so the integration noise is amplified by 1/|1 - lambda| in the
    # fixed point: the corrector accepts after one more Newton step there (like ReturnMap.fixed_point)
    br = continuation("hopper-physical", "eps", 0.05, 3.0, section="touchdown", guess=[-2.0])
    assert br.coords == ("zdot",) and br.stop_reason == "reached stop = 3 (eps = 3)"
    assert br.validity is None and [s.kind for s in br.special_points] == ["end"]
    for q in br.points:
        assert abs(q.fixed_point[0] + K * OMEGA / BETA) <= 1e-9
        assert abs(q.eigenvalues[0].real - hopper_true(q.value)) <= 1e-9


RANK_Q = """
name = "rank-q"
description = "Sec. V counterexample with a reset gain q: Def. 1(vi)(c) fails at q = 1"
[state]
phase = "x1"
slow = ["x2"]
[parameters]
x1s = 1.0
q = 2.0
eps = 0.1
[averaging]
eps = "eps"
fixed_point = { x1 = "x1s", x2 = "0" }
[flow]
x1 = "1"
x2 = "-eps*x2"
[[guards]]
name = "section"
expr = "x1 - x1s"
direction = "rising"
[guards.reset]
x1 = "0"
x2 = "x2 + eps*q*x1s*x2"
"""


def test_branch_stops_where_the_rank_condition_fails() -> None:
    model = loads(RANK_Q, source="<rank-q test model>")
    br = continuation(model, "q", 2.0, 0.0)
    assert br.stop_reason.startswith("Def. 1(vi)(c) fails at q = 1:")
    assert abs(br.points[-1].value - 1.0) <= 1e-8 and br.special_points[-1].kind == "end"
    assert np.all(br.values[:-1] > 1.0)
    for q in br.points:
        e, g = 0.1, q.value
        assert abs(q.eigenvalues[0].real - (1 + e * g) * math.exp(-e)) <= 1e-9
        assert abs(q.predicted_eigenvalues[0].real - (1 + e * g) * (1 - e)) <= 1e-12
        assert abs(q.def1_checks["vi_c"] - (g - 1)) <= 1e-12
    assert all(q.verdict == "unstable" for q in br.points[:-1])   # W = q - 1 > 0 (Cor. 1, S0 = 1)
    # on the way down the prediction turns stable first (q = 10/9), the truth only at 10 (e^0.1 - 1)
    assert [s.kind for s in br.special_points] == ["verdict_mismatch", "condition_change", "end"]
    assert abs(br.special_points[0].value - 10 / 9) <= 1e-8
    ch = br.special_points[1]
    assert ch.point is br.points[-1] and ch.condition["id"] == "vi_c" and ch.condition["to"] == "fail"
    # the analysis' evidence at the root: sigma_min(A1) = |q - 1| below its tolerance 1e-9 max(1, |S1|, ...)
    assert ch.condition["after"]["values"]["sigma_min"] <= ch.condition["after"]["tolerance"]
    # without the stop the branch goes on through q = 1 (the true map does not notice) to the end; the
    # condition fails at q = 1 only (det A1 = q - 1 changes sign there), reported at the root
    full = continuation(model, "q", 2.0, 0.0, stop_on_def1=False)
    assert full.stop_reason == "reached stop = 0 (q = 0)"
    assert [s.kind for s in full.special_points] == ["verdict_mismatch", "condition_change", "end"]
    assert abs(full.special_points[1].value - 1.0) <= 1e-12
    assert "the determinant changes sign here" in full.special_points[1].message
    assert all(q.verdict == "stable" for q in full.points if q.value < 1)


def test_validity_range_function_uses_the_model_eps_by_default() -> None:
    # counterexample's own eps is 0.1: the range 1e-4 .. 0.1 stays inside the validity limit (0.188...)
    val = validity_range("counterexample")
    assert val.start == pytest.approx(1e-4) and val.reached == pytest.approx(0.1)
    assert val.validity_limit is None and val.verdict_mismatch is None


@pytest.mark.parametrize(("name", "start", "stop"), [("k", 0.4, 0.8), ("omega", 50.0, 20.0), ("beta", 10.0, 5.0)])
def test_other_parameters_of_the_hopper(name: str, start: float, stop: float) -> None:
    # the same closed forms with the parameter varied: a* = k/beta moves with k and beta; at eps = 2
    br = continuation("hopper", name, start, stop, params={"eps": 2.0})
    assert br.parameter == name and br.stop_reason == f"reached stop = {stop:g} ({name} = {stop:g})"
    # at eps = 2 the prediction is beyond the default tolerance (the eps-limit is 0.63 at the paper's
    # values) from the start of each of these branches on
    assert [s.kind for s in br.special_points] == ["validity_limit", "end"]
    assert br.validity.validity_limit == start
    assert all(q.eigenvalue_error > EIG_ATOL + EIG_RTOL * q.spectral_radius for q in br.points)
    for q in br.points:
        k, om, beta = (q.params[v] for v in ("k", "omega", "beta"))
        # a point is accepted when Newton's remaining correction is <= 10 tol (tol = 1e-12); off the eps
        # direction the predictor leaves the branch, so the fixed point is not reproduced to the last bit
        assert abs(q.fixed_point[0] - k / beta) <= 1e-11
        c, d = G * beta**2 / (k * om**3), math.pi * beta / (2 * om)
        assert abs(q.eigenvalues[0].real - (1 - 2.0 * c) * math.exp(-2.0 * d)) <= 1e-9
        assert abs(q.predicted_eigenvalues[0].real - (1 - 2.0 * c) * (1 - 2.0 * d)) <= 1e-12
        assert q.predicted_fixed_point[0] == pytest.approx(k / beta, rel=1e-15)


def test_map_at_other_parameters_equals_with_params_bit_for_bit() -> None:
    P = hybavg.return_map("hopper", params={"eps": 0.5})
    fam = _Family(P, "eps")
    x = np.array([0.043])
    for e in (0.3, 2.0, 17.0):
        a = fam.at(e).evaluate(x, jacobian=True)
        b = P.with_params(eps=e).evaluate(x, jacobian=True)
        assert np.array_equal(a.value, b.value) and np.array_equal(a.jacobian, b.jacobian)
        assert a.flow_time == b.flow_time


@pytest.mark.parametrize(("kw", "match"), [
    ({"param": "nope"}, "unknown parameter 'nope'"),
    ({"param": "eps", "start": 1.0, "stop": 1.0}, "two different finite ends"),
    ({"param": "eps", "start": 0.1, "stop": 1.0, "tol": 0.0}, "tol must be positive"),
    ({"param": "eps", "start": 0.1, "stop": 1.0, "max_points": 1}, "max_points must be at least 2"),
    ({"param": "eps", "start": 0.1, "stop": 1.0, "step": 0.5, "max_step": 0.1}, "steps must satisfy"),
    ({"param": "eps", "start": 0.1, "stop": 1.0, "step": -0.5}, "steps must satisfy"),
])
def test_bad_arguments_raise_parameter_errors(kw: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        continuation("counterexample", **kw)


def test_start_at_eps_zero_is_moved_and_said() -> None:
    br = continuation("counterexample", "eps", 0.0, 0.5)
    assert br.start == pytest.approx(5e-4) and any("start moved from eps = 0" in n for n in br.notes)


def test_plot_marks_the_special_points(hopper_branch: Branch) -> None:
    import matplotlib.pyplot as plt

    out = hopper_branch.plot()
    try:
        assert len(out.axes) == 3
        marked = [k for k in out.lines if k.startswith("special:")]
        assert [k.split(":")[2] for k in marked] == ["validity_limit", "verdict_mismatch", "multiplier_zero"]
        x, y = out.lines["predicted_spectral_radius"].get_data()
        assert np.allclose(y, np.abs([hopper_pred(e) for e in x]), rtol=1e-12)
    finally:
        plt.close(out.figure)


def test_prediction_without_closed_forms_runs_the_analysis_at_every_point(monkeypatch) -> None:
    # the fallback (no closed forms): hybavg.analyze at each point gives the same prediction
    from hybavg.continuation import _Prediction

    fast = continuation("counterexample", "eps", 0.15, 0.25, step=0.05, max_step=0.05)
    monkeypatch.setattr(_Prediction, "_build_fast", lambda self: None)
    slow = continuation("counterexample", "eps", 0.15, 0.25, step=0.05, max_step=0.05)
    assert "prediction: analyze at every point" in slow.notes
    assert len(slow) == len(fast)
    for a, b in zip(fast.points, slow.points, strict=True):
        assert abs(a.predicted_eigenvalues[0] - b.predicted_eigenvalues[0]) <= 1e-12
        assert a.verdict == b.verdict == "inconclusive"
    assert abs(slow.validity.validity_limit - fast.validity.validity_limit) <= 1e-10
