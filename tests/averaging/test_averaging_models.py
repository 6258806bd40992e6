"""The averaging analysis on test-only models: variable flow time (the tau correction of eq.
(4) (npDRgeneral)), and two slow states with a non-identity orthogonal S0 (Cor. 1's W with S0^T).

Expected values are derived by hand in the comments.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import hybavg
from hybavg import stability
from hybavg.averaging import _scipy_true_fixed_point, analyze, compare, reduced_reset, time_to_event

# ---------------------------------------------------------------------------- variable flow time
TILTED = """
# Test model: phase th, slow (y1, y2); the guard is tilted in y and the reset depends on th, so the
# time-to-event correction of eq. (4) (npDRgeneral) matters.
name = "tilted"
[state]
phase = "th"
slow = ["y1", "y2"]
[parameters]
eps = 0.3
[averaging]
eps = "eps"
fixed_point = { th = "1", y1 = "1", y2 = "0.5" }
[flow]
th = "1 + eps*0.2*y2*sin(2*pi*th)"
y1 = "eps*(1 - y1 + 0.3*sin(2*pi*th)*y2)"
y2 = "eps*(0.5 - y2 + 0.2*cos(2*pi*th)*y1**2)"
[[guards]]
name = "tilted"
expr = "th - 1 - eps*(0.3*(y1 - 1) - 0.25*(y2 - 0.5) + (y1 - 1)*(y2 - 0.5))"
direction = "rising"
[guards.reset]
th = "0"
y1 = "y1 + 0.4*(th - 1)*y2"
y2 = "y2 + 0.3*sin(th - 1)"
"""


@pytest.fixture(scope="module")
def tilted() -> hybavg.HybridSystem:
    return hybavg.model.files.loads(TILTED, source="<tilted>")


def _tilted_DRbar(eps: float) -> np.ndarray:
    # At x* = (1, 1, 0.5): D_2 R = I, D_1 R_2 = (0.4 y2, 0.3 cos 0) = (0.2, 0.3), F(x*) = (1, 0, 0.2 eps),
    # so DR.F = (0.2, 0.3 + 0.2 eps); D_2 gamma = -eps (0.3, -0.25), D gamma.F = 1 + 0.05 eps^2.
    # eq. (4) (npDRgeneral): DR_bar = I - (DR.F)(D_2 gamma)/(D gamma.F).
    drf = np.array([0.2, 0.3 + 0.2 * eps])
    d2g = -eps * np.array([0.3, -0.25])
    return np.eye(2) - np.outer(drf, d2g) / (1 + 0.05 * eps**2)


def test_tilted_DRbar_closed_form_and_tau_correction(tilted) -> None:
    rep = analyze(tilted)
    assert np.allclose(rep.DRbar, _tilted_DRbar(0.3), rtol=0, atol=1e-14)
    # D_2 R = I: the correction (largest entry 0.3 (0.36)/(1.0045) = 0.0323) is all of DR_bar - I
    assert np.max(np.abs(rep.DRbar - np.eye(2))) > 0.03
    assert np.allclose(rep.S0, np.eye(2), atol=1e-15)
    assert np.allclose(rep.S1, [[0.06, -0.05], [0.09, -0.075]], atol=1e-14)
    assert np.allclose(rep.averaged_field.jacobian_at_fixed_point, -np.eye(2), atol=1e-14)
    assert all(c.status == "pass" for c in rep.conditions)
    # S0 = I: W = S1 - I, W + W^T = [[-1.88, 0.04], [0.04, -2.15]] < 0
    assert rep.orthogonal_reset.negative_definite and rep.verdict == "stable"


def test_tilted_DRbar_against_finite_differences(tilted) -> None:
    rep = analyze(tilted)
    x2s = np.array([1.0, 0.5])
    h = 1e-5
    fd = np.empty((2, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd[:, j] = (reduced_reset(tilted, x2s + e) - reduced_reset(tilted, x2s - e)) / (2 * h)
    assert np.max(np.abs(fd - rep.DRbar)) < 1e-7
    # tau takes both signs around x2*: forward and backward flow to the guard (docs/paper-notes.md#4)
    taus = [time_to_event(tilted, x2s + d) for d in ([0.1, 0.0], [-0.1, 0.0])]
    assert taus[0] * taus[1] < 0
    assert time_to_event(tilted, x2s) == 0.0
    # R_bar(x2*) = x2* (Def. 1(v)(b) with tau = 0)
    assert np.allclose(reduced_reset(tilted, x2s), x2s, atol=1e-15)


def test_hopper_DRbar_against_finite_differences() -> None:
    # The tan guard at eps = 2: DR_bar = 1 - eps g beta^2/(k omega^3) = 0.96076 (eq. (4) (npDRgeneral))
    hopper = hybavg.load_model("hopper")
    a = 0.04
    h = 1e-6
    fd = (reduced_reset(hopper, [a + h])[0] - reduced_reset(hopper, [a - h])[0]) / (2 * h)
    assert fd == pytest.approx(1 - 2 * 9.81 * 100 / (0.4 * 50**3), abs=1e-7)
    assert time_to_event(hopper, [a + 0.001]) * time_to_event(hopper, [a - 0.001]) < 0


# ---------------------------------------------------------------------------- orthogonal S0 = J
def rotation(s: float) -> hybavg.HybridSystem:
    """Two slow states, reset (u, v) -> (1 + s eps) J (u, v), J the quarter turn (no symmetric part).

    DR_bar = (1 + s eps) J: S0 = J, S1 = s J. f_bar = -(u, v)/2 (the cos/sin couplings average out),
    x1* = 1. W = S0^T S1 + x1* Df_bar = (s - 1/2) I, while the printed S0 S1 + x1* Df_bar = (-s - 1/2) I.
    """
    return hybavg.hybrid_system(
        name=f"rotation{s:+g}", states=["th", "u", "v"], params={"eps": 0.05, "s": s},
        flow={"th": "1 + eps*0.3*u*sin(2*pi*th)",
              "u": "eps*(-0.5*u + cos(2*pi*th)*v)",
              "v": "eps*(-0.5*v + sin(2*pi*th)*u)"},
        guards=[hybavg.Guard(name="turn", expr="th - 1", direction="rising",
                             reset={"th": "0", "u": "-(1 + s*eps)*v", "v": "(1 + s*eps)*u"})],
        averaging={"phase": "th", "slow": ["u", "v"], "eps": "eps",
                   "fixed_point": {"th": "1", "u": "0", "v": "0"}})


J = np.array([[0.0, -1.0], [1.0, 0.0]])


@pytest.mark.parametrize("s, verdict", [(1.0, "unstable"), (-1.0, "stable")])
def test_rotation_W_uses_S0_transpose(s: float, verdict: str) -> None:
    system = rotation(s)
    rep = analyze(system)
    assert np.allclose(rep.S0, J, atol=1e-15) and np.allclose(rep.S1, s * J, atol=1e-15)
    assert rep.orthogonal_reset.applies
    assert np.allclose(rep.orthogonal_reset.W, (s - 0.5) * np.eye(2), atol=1e-14)
    assert np.allclose(rep.orthogonal_reset.W_printed, (-s - 0.5) * np.eye(2), atol=1e-14)
    assert rep.verdict == verdict
    assert rep.orthogonal_reset.negative_definite == (verdict == "stable")
    # the truth agrees with the S0^T form at small eps (and not with the printed one)
    _, Jt = _scipy_true_fixed_point(system.with_params(eps=0.01), np.zeros(2))
    rho = np.max(np.abs(np.linalg.eigvals(Jt)))
    assert (rho < 1) == (verdict == "stable")
    assert rho == pytest.approx(1 + 0.01 * (s - 0.5), abs=2e-3 * 0.01 * 10)


def test_rotation_prediction_is_second_order() -> None:
    eps = np.geomspace(0.005, 0.05, 5)
    cmp = compare(rotation(1.0), eps, true_map=_scipy_true_fixed_point)
    assert cmp.method == "user-supplied true map"
    assert 1.8 <= cmp.slope <= 2.2
    for t, p in zip(cmp.true_eigenvalues, cmp.predicted_eigenvalues, strict=True):
        assert len(t) == 2 and np.all(np.abs(t.imag) > 0.9)    # a rotation: +-i (1 + O(eps))
        assert len(p) == 2
    assert np.all(cmp.error < 2 * cmp.eps**2)
    assert np.allclose(np.array(cmp.true_fixed_points), 0.0, atol=1e-12)


# ---------------------------------------------------------------------------- stability rules
def test_verdict_S0_off_the_unit_circle() -> None:
    z = np.zeros((1, 1))
    assert stability.leading_order_verdict(np.array([[0.5]]), z, z, 1.0).verdict == "stable"
    v = stability.leading_order_verdict(np.array([[2.0]]), z, np.array([[-5.0]]), 1.0)
    assert v.verdict == "unstable" and v.rule == "S0"


def test_verdict_zero_rate_is_inconclusive() -> None:
    v = stability.leading_order_verdict(np.eye(1), np.array([[1.0]]), np.array([[-1.0]]), 1.0)
    assert v.verdict == "inconclusive" and v.rule == "orthogonal"


def test_verdict_general_non_orthogonal_S0() -> None:
    # S0 = diag(1, 0.5) is not orthogonal; on mu = 1 the rate is (X^-1 A1 X)_11 = S1_11 + x1* Df_11.
    S0 = np.diag([1.0, 0.5])
    S1 = np.array([[0.3, 7.0], [1.0, 2.0]])
    v = stability.leading_order_verdict(S0, S1, -np.eye(2), 1.0)
    assert v.rule == "general" and v.verdict == "stable" and v.rates == pytest.approx((-0.7,))
    v = stability.leading_order_verdict(S0, S1, -0.2 * np.eye(2), 1.0)
    assert v.verdict == "unstable" and v.rates == pytest.approx((0.1,))


def test_jordan_block_and_singular_values() -> None:
    ok, alg, geo, _ = stability.unit_eigenvalue_blocks(np.array([[1.0, 1.0], [0.0, 1.0]]))
    assert not ok and (alg, geo) == (2, 1)
    ok, alg, geo, _ = stability.unit_eigenvalue_blocks(np.eye(2))
    assert ok and (alg, geo) == (2, 2)
    inv, smin, tol = stability.invertibility(np.array([[1.0, 1.0], [1.0, 1.0 + 1e-12]]))
    assert not inv and smin < tol
    assert stability.is_orthogonal(J)[0] and not stability.is_orthogonal(2 * J)[0]
    assert math.isclose(stability.orthogonality_defect(2 * J), 3.0)


# ---------------------------------------------------------------------------- several modes
def two_mode(s: float = 1.0) -> hybavg.HybridSystem:
    """Remark "Multiple hybrid modes": a -> b -> a in one space, a quarter-turn reset after each mode.

    Mode a: phase rate 1, f_bar_a = diag(-0.5, -0.3), guard th = 1, R_a(u, v) = (-(1 + s eps) v, u).
    Mode b: phase rate 2 (divided out: F/2), f_bar_b = [[-1/2, 1/pi], [0, -1/10]] (the average of
    sin(pi th) over [0, 1/2] is 2/pi, halved by the phase rate), guard th = 1/2,
    R_b(u, v) = (-v, (1 + eps) u).
    """
    modes = [
        hybavg.Mode(name="a", flow={"th": "1 + eps*0.3*u*sin(2*pi*th)", "u": "eps*(-0.5*u + cos(2*pi*th)*v)",
                                    "v": "eps*(-0.3*v + sin(2*pi*th)*u)"},
                    guards=(hybavg.Guard(name="ab", expr="th - 1", direction="rising",
                                         reset={"th": "0", "u": "-(1 + s*eps)*v", "v": "u"}, target="b"),)),
        hybavg.Mode(name="b", flow={"th": "2 + eps*u*cos(pi*th)", "u": "eps*(-u + v*sin(pi*th))",
                                    "v": "eps*(-0.2*v)"},
                    guards=(hybavg.Guard(name="ba", expr="th - 0.5", direction="rising",
                                         reset={"th": "0", "u": "-v", "v": "(1 + eps)*u"}, target="a"),)),
    ]
    return hybavg.hybrid_system(name="two-mode", states=["th", "u", "v"], params={"eps": 0.05, "s": s},
                                modes=modes, averaging={"phase": "th", "slow": ["u", "v"], "eps": "eps",
                                                        "fixed_point": {"th": "1", "u": "0", "v": "0"}})


def _two_mode_reference(system: hybavg.HybridSystem, guess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Independent reference for two_mode(): both flows by solve_ivp to th = 1 and th = 1/2, the resets
    by hand, the Jacobian by central differences (the map is linear in (u, v), the fixed point is 0)."""
    from scipy.integrate import solve_ivp

    eps, s = system.params["eps"], system.params["s"]

    def fa(t, x):
        th, u, v = x
        return [1 + eps * 0.3 * u * math.sin(2 * math.pi * th), eps * (-0.5 * u + math.cos(2 * math.pi * th) * v),
                eps * (-0.3 * v + math.sin(2 * math.pi * th) * u)]

    def fb(t, x):
        th, u, v = x
        return [2 + eps * u * math.cos(math.pi * th), eps * (-u + v * math.sin(math.pi * th)), eps * (-0.2 * v)]

    def leg(f, x0, th_end):
        ev = lambda t, x: x[0] - th_end  # noqa: E731
        ev.terminal, ev.direction = True, 1
        return solve_ivp(f, (0, 10), x0, events=ev, method="DOP853", rtol=1e-13, atol=1e-15).y_events[0][0]

    def P(y):
        _, u, v = leg(fa, [0.0, *y], 1.0)
        _, u, v = leg(fb, [0.0, -(1 + s * eps) * v, u], 0.5)
        return np.array([-v, (1 + eps) * u])

    h = 1e-6
    Jm = np.column_stack([(P(h * e) - P(-h * e)) / (2 * h) for e in np.eye(2)])
    return np.zeros(2), Jm


def test_two_mode_cycle_composition() -> None:
    system = two_mode()
    rep = analyze(system)
    assert all(c.status == "pass" for c in rep.conditions), [c for c in rep.conditions if c.status != "pass"]
    eps = 0.05
    DRa = np.array([[0, -(1 + eps)], [1, 0]])
    DRb = np.array([[0, -1], [1 + eps, 0]])
    Dfa = np.diag([-0.5, -0.3])
    Dfb = np.array([[-0.5, 1 / math.pi], [0, -0.1]])
    want = DRb @ (np.eye(2) + eps * 0.5 * Dfb) @ DRa @ (np.eye(2) + eps * 1.0 * Dfa)
    assert np.allclose(rep.DPbar, want, rtol=0, atol=1e-14)
    assert np.allclose(rep.S0, -np.eye(2), atol=1e-15)
    modes = rep.to_dict()["averaged_field"]["modes"]
    assert [m["mode"] for m in modes] == ["a", "b"]
    assert modes[1]["phase_period"] == pytest.approx(0.5) and modes[1]["phase_rate"] == "2"
    assert np.allclose(modes[1]["jacobian_at_fixed_point"], Dfb, atol=1e-14)
    # A1 = S0_b (S1_a + S0_a Df_a) + (S1_b + 0.5 S0_b Df_b) S0_a, W = S0^T A1 = -A1 has eigenvalues
    # -0.55 and 1.45: |lambda| = 1 + 1.45 eps for one multiplier, so unstable
    assert np.allclose(sorted(np.linalg.eigvals(rep.orthogonal_reset.W).real), [-0.55, 1.45], atol=1e-12)
    assert rep.verdict == "unstable"


def test_two_mode_prediction_is_second_order() -> None:
    cmp = compare(two_mode(), [0.005, 0.01, 0.02, 0.04], true_map=_two_mode_reference)
    assert 1.8 <= cmp.slope <= 2.2
    rho = [np.max(np.abs(t)) for t in cmp.true_eigenvalues]
    assert all(r > 1 for r in rho)            # the truth agrees with the verdict


# ---------------------------------------------------------------------------- property: Cor. 1's rule
@given(n=st.integers(1, 3), data=st.data())
def test_orthogonal_rule_matches_the_eigenvalues_for_tiny_eps(n: int, data) -> None:
    # For orthogonal S0 with distinct eigenvalues, |lambda(S0 (I + eps W))| = 1 + eps Re(nu) + O(eps^2):
    # the verdict must agree with the moduli of DP_bar = S0 (I + eps W) at a tiny eps.
    elems = st.floats(-2, 2, allow_nan=False, allow_infinity=False)
    M = data.draw(arrays(np.float64, (n, n), elements=elems))
    S1 = data.draw(arrays(np.float64, (n, n), elements=elems))
    Df = data.draw(arrays(np.float64, (n, n), elements=elems))
    L = data.draw(st.floats(0.1, 3.0))
    assume(abs(np.linalg.det(M)) > 1e-2)
    S0, _ = np.linalg.qr(M)
    mu = np.linalg.eigvals(S0)
    gaps = [abs(a - b) for i, a in enumerate(mu) for b in mu[i + 1:]]
    assume(not gaps or min(gaps) > 1e-2)
    v = stability.leading_order_verdict(S0, S1, Df, L)
    assert v.rule == "orthogonal"
    assume(min(abs(r) for r in v.rates) > 1e-3)
    eps = 1e-7
    W = stability.W_matrix(S0, S1, Df, L)
    moduli = np.abs(np.linalg.eigvals(S0 @ (np.eye(n) + eps * W)))
    if v.verdict == "stable":
        assert np.all(moduli < 1)
    else:
        assert v.verdict == "unstable" and np.any(moduli > 1)
    # Thm. 1's DP_bar with DR_bar = S0 + eps S1 agrees with S0 (I + eps W) to O(eps^2)
    dp = (S0 + eps * S1) @ (np.eye(n) + eps * L * Df)
    assert np.max(np.abs(dp - S0 @ (np.eye(n) + eps * W))) < 100 * eps**2
