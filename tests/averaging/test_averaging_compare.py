"""Thm. 1's prediction against the true return map (compare), its plot, and the analyze/compare CLI."""

from __future__ import annotations

import json
import math

import matplotlib
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import hybavg
from hybavg.averaging import _scipy_true_fixed_point, analyze, compare, plot_comparison
from hybavg.cli import main
from hybavg.errors import ParameterError
from hybavg.formatting import format_comparison, format_report

matplotlib.use("Agg")

OMEGA, K, BETA, G = 50.0, 0.4, 10.0, 9.81


def hopper_true_multiplier(eps: float) -> float:
    # Linearise the corrected stance flow about a = k/beta (docs/paper-notes.md#1): a' = -eps (a beta - k) cos^2 psi,
    # psi' = omega + O(a - k/beta), so d(da)/dpsi = -eps beta cos^2(psi) da / omega over [0, pi] gives
    # exp(-eps beta pi/(2 omega)); then section-to-guard-and-reset is DR_bar = 1 - eps g beta^2/(k omega^3).
    return math.exp(-eps * BETA * math.pi / (2 * OMEGA)) * (1 - eps * G * BETA**2 / (K * OMEGA**3))


def _fd_true_map(system: hybavg.HybridSystem, guess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A small, separate reference of the hopper's true map: solve_ivp with an event, reset, central
    finite differences (used only to cross-check the library's true maps)."""
    p = dict(system.params)
    om, k, beta, g, eps = p["omega"], p["k"], p["beta"], p["g"], p["eps"]

    def rhs(t, x):
        psi, a = x
        v = om * (a * beta - k) * math.cos(psi)
        return [om + eps * v * math.sin(psi) / (om * a), -eps * v * math.cos(psi) / om]

    def liftoff(t, x):
        psi, a = x
        if not (math.pi / 2 < psi < 3 * math.pi / 2):
            return -1.0
        return om * math.tan(psi) - eps * (k / a - beta)
    liftoff.terminal, liftoff.direction = True, 1

    def P(a0: float) -> float:
        sol = solve_ivp(rhs, (0, 1.0), [0.0, a0], events=liftoff, method="DOP853", rtol=1e-13, atol=1e-15)
        psi, a = sol.y_events[0][0]
        return math.sqrt(a**2 * math.cos(psi) ** 2 - 2 * g * a * math.sin(psi) / om**2)

    a = k / beta      # the exact fixed point
    h = 1e-6
    return np.array([a]), np.array([[(P(a + h) - P(a - h)) / (2 * h)]])


# ---------------------------------------------------------------------------- compare
@pytest.fixture(scope="module")
def hopper_cmp():
    return compare("hopper", [0.01, 0.02, 0.05, 0.1])


def test_hopper_compare_slope_and_truth(hopper_cmp) -> None:
    cmp = hopper_cmp
    assert cmp.method == "hybavg.return_map"
    assert 1.8 <= cmp.slope <= 2.2
    for e, t, p, x2 in zip(cmp.eps, cmp.true_eigenvalues, cmp.predicted_eigenvalues, cmp.true_fixed_points,
                           strict=True):
        assert t[0].real == pytest.approx(hopper_true_multiplier(e), abs=1e-9)
        dp = (1 - e * G * BETA**2 / (K * OMEGA**3)) * (1 - e * math.pi * BETA / (2 * OMEGA))
        assert p[0].real == pytest.approx(dp, abs=1e-14)
        assert x2[0] == pytest.approx(K / BETA, abs=1e-12)
    assert np.allclose(cmp.error, [abs(hopper_true_multiplier(e) - p[0].real)
                                   for e, p in zip(cmp.eps, cmp.predicted_eigenvalues, strict=True)],
                       rtol=1e-4, atol=0)


def test_true_maps_agree_on_the_hopper() -> None:
    system = hybavg.load_model("hopper", eps=0.1)
    _, J_ref = _scipy_true_fixed_point(system, np.array([0.04]))
    _, J_fd = _fd_true_map(system, np.array([0.04]))
    assert J_ref[0, 0] == pytest.approx(hopper_true_multiplier(0.1), abs=1e-10)
    assert J_fd[0, 0] == pytest.approx(hopper_true_multiplier(0.1), abs=1e-7)


def test_compare_with_a_user_true_map() -> None:
    cmp = compare("hopper", [0.02, 0.05], true_map=_fd_true_map)
    assert cmp.method == "user-supplied true map"
    assert cmp.true_eigenvalues[1][0].real == pytest.approx(hopper_true_multiplier(0.05), abs=1e-7)


def test_vanderpol_compare_is_second_order() -> None:
    # classical averaging: the Floquet multiplier of the van der Pol cycle is 1 - 2 pi eps + O(eps^2)
    cmp = compare("vanderpol", [0.005, 0.01, 0.02, 0.04], true_map=_scipy_true_fixed_point)
    assert 1.8 <= cmp.slope <= 2.2
    assert all(abs(x2[0] - 2) < 0.1 for x2 in cmp.true_fixed_points)


def test_compare_to_dict_and_text(hopper_cmp) -> None:
    d = json.loads(json.dumps(hopper_cmp.to_dict(), allow_nan=False))
    assert set(d) >= {"eps", "true_eigenvalues", "predicted_eigenvalues", "error", "slope"}
    assert d["eps"] == [0.01, 0.02, 0.05, 0.1] and len(d["error"]) == 4
    assert d["true_eigenvalues"][0][0][0] == pytest.approx(hopper_true_multiplier(0.01), abs=1e-9)
    text = format_comparison(hopper_cmp)
    assert "slope" in text and f"{hopper_cmp.slope:.3f}" in text


def test_compare_rejects_bad_eps() -> None:
    with pytest.raises(ParameterError):
        compare("hopper", [0.1, -0.1])
    with pytest.raises(ParameterError):
        compare("hopper", [])


# ---------------------------------------------------------------------------- plot
def test_plot_has_error_line_and_slope_two_guide(hopper_cmp) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    try:
        out = plot_comparison(hopper_cmp, ax=ax)
        assert out is ax
        lines = ax.get_lines()
        assert len(lines) == 2
        x, y = lines[0].get_data()
        assert np.allclose(x, hopper_cmp.eps) and np.allclose(y, hopper_cmp.error)
        gx, gy = lines[1].get_data()
        slope = np.diff(np.log(gy)) / np.diff(np.log(gx))
        assert np.allclose(slope, 2.0)
        assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
        assert hopper_cmp.plot(ax=ax) is ax
    finally:
        plt.close(fig)


# ---------------------------------------------------------------------------- CLI
def test_cli_analyze_json(capsys) -> None:
    assert main(["analyze", "hopper", "--json"]) == 0
    out = capsys.readouterr().out
    d = json.loads(out)
    assert d["verdict"] == "stable" and d["averageable"] is True
    assert d["DRbar"][0][0] == pytest.approx(1 - 2 * G * BETA**2 / (K * OMEGA**3))
    assert [c["status"] for c in d["conditions"]] == ["pass"] * 9


def test_cli_analyze_param_and_text(capsys) -> None:
    assert main(["analyze", "hopper", "--param", "eps=0.5"]) == 0
    out = capsys.readouterr().out
    assert "verdict: STABLE" in out
    assert "-beta**2*g/(k*omega**3) - pi*beta/(2*omega)" in out
    assert "eps = 0.5" in out
    assert main(["analyze", "counterexample"]) == 0
    out = capsys.readouterr().out
    assert "vi_c  fail" in out and "verdict: INCONCLUSIVE" in out


def test_cli_compare_json_and_plot(tmp_path, capsys) -> None:
    png = tmp_path / "err.png"
    assert main(["compare", "hopper", "--eps", "0.01,0.02,0.05", "--json", "--plot", str(png)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert len(d["eps"]) == 3 and 1.8 <= d["slope"] <= 2.2
    assert png.is_file() and png.stat().st_size > 1000


@pytest.mark.parametrize("argv, match", [
    (["analyze", "hopper", "--param", "eps=abc"], "ParameterError"),
    (["analyze", "bouncing-ball"], "NoAveragingDataError"),
    (["compare", "hopper", "--eps", "0.1,x"], "ParameterError"),
    (["analyze", "nosuchmodel"], "UnknownModelError"),
])
def test_cli_errors_are_one_line(argv, match, capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and "\n" not in err


def test_format_report_mentions_printed_W_when_it_differs() -> None:
    from .test_averaging_models import rotation

    text = format_report(analyze(rotation(1.0)))
    assert "printed W" in text and "verdict: UNSTABLE" in text


def test_compare_fit_max_eps(hopper_cmp) -> None:
    cmp = compare("hopper", [0.01, 0.02, 0.05, 0.1], fit_max_eps=0.03)
    assert np.allclose(cmp.error, hopper_cmp.error, rtol=1e-9, atol=0)
    slope2 = np.diff(np.log(cmp.error[:2])) / np.diff(np.log(cmp.eps[:2]))
    assert cmp.slope == pytest.approx(float(slope2[0]), rel=1e-12)


def test_counterexample_compare_says_thm1_does_not_apply() -> None:
    # prediction 1 - eps^2, truth (1 + eps) e^{-eps} = 1 - eps^2/2 + ...: the error is eps^2/2 + O(eps^3),
    # but Def. 1(vi)(c) fails, so the comparison says that Thm. 1 gives no guarantee here.
    cmp = compare("counterexample", [0.01, 0.02, 0.04], true_map=_scipy_true_fixed_point)
    assert not cmp.averageable and cmp.verdict == "inconclusive"
    for e, err in zip(cmp.eps, cmp.error, strict=True):
        assert err == pytest.approx(abs((1 + e) * math.exp(-e) - (1 - e**2)), abs=1e-11)
    assert "Thm. 1 does not apply" in format_comparison(cmp)
    assert cmp.to_dict()["averageable"] is False
