"""Tests that a wrong formula cannot pass: each one fails on a specific realistic slip.

* f_bar over a shifted phase interval is divided by the shifted period x1* - c (not x1*), and the
  method stays symbolic (a quadrature fallback must not hide a wrong closed form);
* Def. 1(vi)(c) decides with its own tolerance, scaled by the size of the terms of A1, when A1 is tiny
  against them (cancellation);
* Cor. 1's certificate is strict: W = 0, or W + W^T with a zero eigenvalue, is not negative definite;
* the multi-mode composition's A1 = sum_j S0_N..S0_{j+1} (S1_j + L_j S0_j Df_j) S0_{j-1}..S0_1 against
  its closed form with resets and fields that do not commute;
* the hopper's fixed point is converged to the requested tol (residual and distance);
* the compiled DOP853 dense output is as accurate as scipy's at loose tolerance.
"""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import sympy as sp

import hybavg
from hybavg import stability
from hybavg.averaging import analyze

return_map_module = importlib.import_module("hybavg.return_map")


# ------------------------------------------------------------------ f_bar over a shifted period
def _shifted(c: str = "1") -> hybavg.HybridSystem:
    """x1' = 1, x2' = eps (x1 - x2); the guard x1 = 2 resets x1 to c = 1 (Def. 1(v)(a) up to a shift).

    The phase runs over [c, x1*] = [1, 2], L = x1* - c = 1, and eq. (6) (AveragedSystem) gives
    f_bar(x2) = (1/L) int_1^2 (x1 - x2) dx1 = 3/2 - x2 (dividing by x1* = 2 instead: 3/4 - x2/2).
    x2* = 3/2, Df_bar = -1, DR_bar = 1, DP_bar = 1 + eps L Df_bar = 1 - eps.
    """
    return hybavg.hybrid_system(
        name="shifted", states=["x1", "x2"], params={"eps": 0.1},
        flow={"x1": "1", "x2": "eps*(x1 - x2)"},
        guards=[hybavg.Guard(name="g", expr="x1 - 2", direction="rising", reset={"x1": c, "x2": "x2"})],
        averaging={"phase": "x1", "slow": ["x2"], "eps": "eps", "fixed_point": {"x1": "2", "x2": "3/2"}})


def test_fbar_over_a_shifted_period_is_symbolic_and_exact() -> None:
    system = _shifted()
    rep = analyze(system)
    af = rep.averaged_field
    assert af.method.startswith("symbolic"), af.method
    x2 = system.symbol("x2")
    assert af.expr is not None and sp.simplify(af.expr[0] - (sp.Rational(3, 2) - x2)) == 0
    assert af.phase_shift == 1.0 and af.phase_period == 1.0
    assert af.jacobian_at_fixed_point[0, 0] == pytest.approx(-1.0, abs=1e-14)
    assert rep.DPbar[0, 0] == pytest.approx(1 - 0.1, abs=1e-14)
    assert rep.averageable and rep.verdict == "stable"


# ------------------------------------------------------------------ Def. 1(vi)(c) and Cor. 1
def _cancelling(K: float, m: float) -> hybavg.HybridSystem:
    """x1' = 1, a' = -eps m a; the guard x1 = 1 resets x1 to 0 and a to (1 + K eps) a; x* = (1, 0).

    tau(x1*, a) = 0, so R_bar(a) = (1 + K eps) a: S0 = 1, S1 = K; f_bar = -m a, Df_bar = -m; L = 1.
    A1 = S1 + L S0 Df_bar = K - m and W = S0^T S1 + L Df_bar = K - m.
    """
    return hybavg.hybrid_system(
        name="cancel", states=["x1", "a"], params={"eps": 0.01, "K": K, "m": m},
        flow={"x1": "1", "a": "-eps*m*a"},
        guards=[hybavg.Guard(name="g", expr="x1 - 1", direction="rising",
                             reset={"x1": "0", "a": "a*(1 + K*eps)"})],
        averaging={"phase": "x1", "slow": ["a"], "eps": "eps", "fixed_point": {"x1": "1", "a": "0"}})


def test_vi_c_uses_the_tolerance_of_the_terms_of_A1() -> None:
    # A1 = 1000 - (1000 - 1e-7) ~ 1e-7: invertible against 1e-9 max(1, |A1|), but below the tolerance
    # 1e-9 max(1, |S1|, L |Df_bar|) = 1e-6 of the terms it cancels from: singular (fail).
    c = analyze(_cancelling(1000.0, 1000.0 - 1e-7)).condition("vi_c")
    assert c.tolerance == pytest.approx(1e-9 * 1000.0, rel=1e-6)
    assert c.values["sigma_min"] == pytest.approx(1e-7, rel=1e-6)
    assert c.status == "fail"
    # 1e-4 is well above the tolerance: pass
    c = analyze(_cancelling(1000.0, 1000.0 - 1e-4)).condition("vi_c")
    assert c.values["sigma_min"] == pytest.approx(1e-4, rel=1e-6) and c.status == "pass"


def test_cor1_certificate_is_strict_for_W_zero() -> None:
    rep = analyze(_cancelling(3.0, 3.0))
    o = rep.orthogonal_reset
    assert o.applies and np.allclose(o.W, 0.0, atol=1e-12)
    assert o.negative_definite is False
    assert rep.verdict != "stable"


@pytest.mark.parametrize(("W", "expected"), [
    (np.zeros((2, 2)), False),
    (np.array([[-1.0, 0.0], [0.0, 0.0]]), False),            # W + W^T has the eigenvalue 0
    (np.array([[-1.0, 3.0], [-3.0, 0.0]]), False),           # skew part does not help: eig(W + W^T) = -2, 0
    (np.array([[-1.0, 3.0], [-3.0, -1e-3]]), True),          # eig(W + W^T) = -2, -2e-3
    (-np.eye(3), True),
    (np.array([[-1.0, 0.0], [0.0, 1e-12]]), False),
])
def test_negative_definite_is_strict(W: np.ndarray, expected: bool) -> None:
    ok, ev, tol = stability.negative_definite(W)
    assert ok is expected
    assert np.allclose(np.sort(ev), np.sort(np.linalg.eigvalsh(W + W.T)))


# ------------------------------------------------------------------ several modes, non-commuting
Q1 = np.array([[0.0, -1.0], [1.0, 0.0]])    # quarter turn (after mode a)
Q2 = np.array([[1.0, 0.0], [0.0, -1.0]])    # reflection (after mode b); Q1 Q2 != Q2 Q1
M1 = np.array([[-1.0, 2.0], [0.0, -3.0]])   # f_bar_a = M1 (u, v)
M2 = np.array([[-2.0, 0.0], [1.0, -1.0]])   # f_bar_b = M2 (u, v)
S = 2.0                                       # R_b = (1 + S eps) Q2: S1_b = S Q2


def _two_mode_linear() -> hybavg.HybridSystem:
    def lin(M: np.ndarray) -> dict[str, str]:
        return {"th": "1", "u": f"eps*({M[0, 0]}*u + {M[0, 1]}*v)", "v": f"eps*({M[1, 0]}*u + {M[1, 1]}*v)"}

    modes = [
        hybavg.Mode(name="a", flow=lin(M1), guards=(hybavg.Guard(
            name="ab", expr="th - 1", direction="rising", reset={"th": "0", "u": "-v", "v": "u"}, target="b"),)),
        hybavg.Mode(name="b", flow=lin(M2), guards=(hybavg.Guard(
            name="ba", expr="th - 0.5", direction="rising",
            reset={"th": "0", "u": f"(1 + {S}*eps)*u", "v": f"-(1 + {S}*eps)*v"}, target="a"),)),
    ]
    return hybavg.hybrid_system(name="two-linear", states=["th", "u", "v"], params={"eps": 0.01}, modes=modes,
                                averaging={"phase": "th", "slow": ["u", "v"], "eps": "eps",
                                           "fixed_point": {"th": "1", "u": "0", "v": "0"}})


def test_two_mode_composition_against_its_closed_form() -> None:
    """Mode a: L_a = 1, S0_a = Q1, S1_a = 0, Df_a = M1; mode b: L_b = 1/2, S0_b = Q2, S1_b = S Q2,
    Df_b = M2. DP_bar = (1 + S eps) Q2 (I + eps M2 / 2) Q1 (I + eps M1) = S0 + eps A1 + O(eps^2) with
    S0 = Q2 Q1, A1 = Q2 (0 + Q1 M1) + (S Q2 + Q2 M2 / 2) Q1, W = S0^T A1."""
    eps = 0.01
    assert not np.allclose(Q1 @ M1, M1 @ Q1) and not np.allclose(Q2 @ M2, M2 @ Q2)
    rep = analyze(_two_mode_linear())
    I2 = np.eye(2)
    DP = (1 + S * eps) * Q2 @ (I2 + eps * 0.5 * M2) @ Q1 @ (I2 + eps * M1)
    S0 = Q2 @ Q1
    A1 = Q2 @ (Q1 @ M1) + (S * Q2 + 0.5 * Q2 @ M2) @ Q1
    W = S0.T @ A1
    assert np.allclose(rep.DPbar, DP, rtol=0, atol=1e-12), rep.DPbar
    assert np.allclose(np.asarray(rep.condition("vi_c").values["matrix"]), A1, rtol=0, atol=1e-9)
    assert np.allclose(rep.orthogonal_reset.W, W, rtol=0, atol=1e-9), rep.orthogonal_reset.W
    ok, ev, _ = stability.negative_definite(W)
    assert rep.orthogonal_reset.negative_definite is ok
    # the commuted formula (Df_j S0_j) would give a different W here
    A1_wrong = Q2 @ (M1 @ Q1) + (S * Q2 + 0.5 * M2 @ Q2) @ Q1
    assert np.max(np.abs(S0.T @ A1_wrong - W)) > 1.0


# ------------------------------------------------------------------ hopper fixed point vs tol
@pytest.fixture(scope="module")
def hopper_map():  # type: ignore[no-untyped-def]
    return return_map_module.return_map("hopper")


@pytest.mark.parametrize("guess", [0.02, 0.1])
@pytest.mark.parametrize("tol", [1e-12, 1e-10])
def test_hopper_fixed_point_meets_tol(hopper_map, guess: float, tol: float) -> None:  # type: ignore[no-untyped-def]
    """From guesses away from it (the default guess x2* = k/beta is the fixed point itself, so Newton
    takes no step there): the residual |P(a) - a|, recomputed, and the distance to the fixed point
    a* = k/beta are within tol max(1, |a|) (the distance divided by |1 - DP|: Newton's estimate)."""
    P = hopper_map
    a_star = P.system.params["k"] / P.system.params["beta"]
    assert abs(float(P(np.array([a_star]))[0]) - a_star) <= 1e-14  # a* is the fixed point
    fp = P.fixed_point(np.array([guess]), tol=tol)
    assert fp.iterations >= 2
    a = float(fp.point[0])
    scale = tol * max(1.0, abs(a))
    res = abs(float(P(np.array([a]))[0]) - a)  # recomputed, not the reported value
    assert res <= scale, (res, scale)
    assert fp.residual <= scale
    dp = float(P.jacobian(np.array([a]))[0, 0])
    assert abs(1.0 - dp) > 0.1
    assert abs(a - a_star) <= scale / abs(1.0 - dp) + 4 * np.spacing(a_star), (a - a_star, scale)


# ------------------------------------------------------------------ dense output at loose rtol
def test_dop853_dense_samples_as_accurate_as_scipy_at_rtol_1e6() -> None:
    """Van der Pol's averaging form before its first event, at rtol = 1e-6 (events are located on the
    interpolant at such tolerances): (1) against a tight reference the samples are as accurate as
    scipy's own DOP853 dense output; (2) within each step, the interior samples (the interpolant) are
    as close to the exact local solution from the step's start as the step's end is, and within the
    tolerance. A wrong interpolant row (error ~1e-5) fails both."""
    from scipy.integrate import solve_ivp

    rtol, atol, k = 1e-6, 1e-9, 8
    system = hybavg.load_model("vanderpol")
    traj = hybavg.simulate(system, _vdp_start(system), rtol=rtol, atol=atol, samples_per_step=k,
                           t_max=_vdp_t_end(system))
    assert traj.status is hybavg.SimulationStatus.T_MAX and traj.n_events == 0 and len(traj.segments) == 1
    seg = traj.segments[0]
    t, x = seg.t, seg.x
    f = _vdp_rhs(system)
    ref = solve_ivp(f, (t[0], t[-1]), x[0], method="DOP853", rtol=1e-13, atol=1e-15, t_eval=t).y.T
    sc = solve_ivp(f, (t[0], t[-1]), x[0], method="DOP853", rtol=rtol, atol=atol, dense_output=True)
    err_ours = np.max(np.abs(x - ref) / (atol + rtol * np.abs(ref)))
    err_scipy = np.max(np.abs(sc.sol(t).T - ref) / (atol + rtol * np.abs(ref)))
    assert err_ours <= max(3.0 * err_scipy, 1.0), (err_ours, err_scipy)
    # (2) per step: samples t[i], ..., t[i + k] with t[i] and t[i + k] step ends
    assert len(t) == k * traj.n_steps + 1
    interior = ends = 0.0
    for i in range(0, len(t) - 1, k):
        loc = solve_ivp(f, (t[i], t[i + k]), x[i], method="DOP853", rtol=1e-13, atol=1e-15,
                        t_eval=t[i:i + k + 1]).y.T
        units = np.max(np.abs(x[i:i + k + 1] - loc) / (atol + rtol * np.abs(loc)), axis=1)
        interior = max(interior, float(np.max(units[1:-1])))
        ends = max(ends, float(units[-1]))
    assert interior <= 1.0 and interior <= 3.0 * max(ends, 0.05), (interior, ends)


def _vdp_start(system: hybavg.HybridSystem) -> dict[str, float]:
    fp = system.averaging.fixed_point  # type: ignore[union-attr]
    sub = {system.symbol(k): v for k, v in system.params.items()}
    x = {k: float(sp.sympify(e).xreplace(sub)) for k, e in fp.items()}
    x[system.averaging.phase] = 0.0  # type: ignore[union-attr]
    for k in system.averaging.slow:  # type: ignore[union-attr]
        x[k] = 1.3 * x[k] + 0.2
    return x


def _vdp_t_end(system: hybavg.HybridSystem) -> float:
    # stop before the phase guard: just short of one period of the phase
    fp = system.averaging.fixed_point  # type: ignore[union-attr]
    sub = {system.symbol(k): v for k, v in system.params.items()}
    return 0.9 * float(sp.sympify(fp[system.averaging.phase]).xreplace(sub))  # type: ignore[union-attr]


def _vdp_rhs(system: hybavg.HybridSystem):  # type: ignore[no-untyped-def]
    X = system.state_symbols
    sub = {system.symbol(k): v for k, v in system.params.items()}
    F = sp.lambdify([X], [system.expand(e).xreplace(sub) for e in system.modes[0].flow], "math")
    return lambda t, x: F(list(x))

