"""Parameter sweeps: truth against Thm. 1's prediction over grids (hybavg.sweep).

Closed forms (hopper of Sec. IV, corrected stance equations, docs/paper-notes.md#1; derived in
test_return_map.hopper_multiplier): the fixed point is a* = k/beta for every eps, the true multiplier is
    (1 - eps g beta^2/(k omega^3)) exp(-pi eps beta/(2 omega))
(stance: da(pi/omega) = exp(-eps beta pi/(2 omega)) da(0); the liftoff reset and the guard's flow-time
correction give the factor DR_bar = 1 - eps g beta^2/(k omega^3)), and Thm. 1 predicts
    DP_bar = DR_bar (1 + eps x1* Df_bar) = (1 - eps g beta^2/(k omega^3)) (1 - pi eps beta/(2 omega))
with x1* = pi and Df_bar = -beta/(2 omega) (f_bar(a) = (k - a beta)/(2 omega)).
Sec. V's counterexample: P(x2) = (1 + eps x1*) exp(-eps x1*) x2, DP_bar = (1 + eps x1*)(1 - eps x1*),
and Def. 1(vi)(c) fails (S1 + x1* S0 Df_bar = 0).
"""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

import hybavg
from hybavg.errors import ParameterError
from hybavg.return_map import ReturnMapStatus, return_map
from hybavg.sweep import SweepResult, plot_sweep

OMEGA, G = 50.0, 9.81


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


def assert_same_bits(a: SweepResult, b: SweepResult) -> None:
    for name in ("x2", "eigenvalues", "status", "iterations", "residual", "flow_time", "guesses",
                 "predicted_eigenvalues"):
        assert _bits(getattr(a, name)) == _bits(getattr(b, name)), name
    assert list(a.verdict) == list(b.verdict)
    assert list(a.prediction_status) == list(b.prediction_status)


def test_sweep_equals_pointwise_fixed_point_from_x2_star() -> None:
    # Default start x2*(p) = k/beta: the same start as return_map(model, params=p).fixed_point().
    grid = {"k": [0.3, 0.55], "eps": [0.5, 2.0, 6.0]}
    res = hybavg.sweep("hopper", grid, quantities=["true"], progress=False)
    assert res.shape == (2, 3) and len(res) == 6
    for i, (k, eps) in enumerate([(k, e) for k in grid["k"] for e in grid["eps"]]):
        fp = return_map("hopper", params={"k": k, "eps": eps}).fixed_point()
        assert res.params[i, res.param_names.index("k")] == k
        assert res.params[i, res.param_names.index("eps")] == eps
        assert res.status[i] == ReturnMapStatus.OK
        assert _bits(res.fixed_points[i]) == _bits(fp.point)
        assert _bits(res.eigenvalues[i]) == _bits(fp.eigenvalues)
        assert res.iterations[i] == fp.iterations
        assert _bits(res.residual[i]) == _bits(np.float64(fp.residual))
        assert _bits(res.flow_time[i]) == _bits(np.float64(fp.flow_time))
        assert res.fixed_points[i, 0] == pytest.approx(k / 10.0, rel=1e-12)


def test_sweep_equals_pointwise_fixed_point_from_a_guess() -> None:
    # A start 60% above a* makes Newton iterate; per-point guesses are used as given.
    k = np.array([0.3, 0.4, 0.7])
    guesses = 1.6 * k / 10.0
    res = hybavg.sweep("hopper", {"k": k}, guess=guesses[:, None], quantities=["true"], progress=False)
    assert np.all(res.iterations >= 3)
    for i, kk in enumerate(k):
        fp = return_map("hopper", params={"k": float(kk)}).fixed_point(guess=[guesses[i]])
        assert _bits(res.fixed_points[i]) == _bits(fp.point)
        assert _bits(res.eigenvalues[i]) == _bits(fp.eigenvalues)
        assert res.iterations[i] == fp.iterations
        assert _bits(res.guesses[i]) == _bits(np.array([guesses[i]]))


def test_hopper_20x20_grid_against_the_closed_forms() -> None:
    k = np.linspace(0.2, 0.8, 20)
    beta = np.linspace(5.0, 20.0, 20)
    res = hybavg.sweep("hopper", {"k": k, "beta": beta}, progress=False)
    assert res.prediction_method == "closed form"
    assert np.all(res.ok)
    K, B = np.meshgrid(k, beta, indexing="ij")
    K, B = K.ravel(), B.ravel()
    eps = 2.0
    dr = 1.0 - eps * G * B**2 / (K * OMEGA**3)
    true = np.abs(dr * np.exp(-math.pi * eps * B / (2 * OMEGA)))
    pred = np.abs(dr * (1.0 - math.pi * eps * B / (2 * OMEGA)))
    np.testing.assert_allclose(res.fixed_points[:, 0], K / B, rtol=1e-12, atol=0)
    np.testing.assert_allclose(res.spectral_radius, true, rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.predicted_spectral_radius, pred, rtol=0, atol=1e-10)
    # a scalar map: the error is |lambda_true - lambda_pred| (both real here)
    np.testing.assert_allclose(res.prediction_error, np.abs(dr * np.exp(-math.pi * eps * B / (2 * OMEGA))
                                                            - dr * (1.0 - math.pi * eps * B / (2 * OMEGA))),
                               rtol=0, atol=1e-8)
    # S0 = 1 is orthogonal; W = -g beta^2/(k omega^3) - pi beta/(2 omega) < 0: stable to leading order
    assert set(res.verdict) == {"stable"}
    assert set(res.prediction_status) == {"ok"}
    assert res.grid(res.spectral_radius).shape == (20, 20)
    assert res.grid(res.spectral_radius)[3, 7] == res.spectral_radius[3 * 20 + 7]


def test_workers_one_and_chunking_give_identical_bits() -> None:
    grid = {"k": np.linspace(0.25, 0.75, 5), "beta": np.linspace(6.0, 18.0, 4)}
    guess = [0.03]  # one start for every point, away from a*: Newton iterates
    a = hybavg.sweep("hopper", grid, guess=guess, progress=False)
    b = hybavg.sweep("hopper", grid, guess=guess, workers=1, chunk_size=3, progress=False)
    c = hybavg.sweep("hopper", grid, guess=guess, workers=2, chunk_size=7, progress=False)
    assert np.all(a.iterations > 0)
    assert_same_bits(a, b)
    assert_same_bits(a, c)


def test_continuation_along_the_last_axis() -> None:
    grid = {"k": [0.3, 0.6], "beta": np.linspace(6.0, 16.0, 5)}
    res = hybavg.sweep("hopper", grid, continuation=True, guess=[0.05], quantities=["true"], progress=False)
    assert res.continuation
    g, x = res.grid(res.guesses)[..., 0], res.grid(res.fixed_points)[..., 0]
    # each line starts at the given guess; every later point starts at its predecessor's fixed point
    assert np.all(g[:, 0] == 0.05)
    assert _bits(g[:, 1:]) == _bits(x[:, :-1])
    for i in range(len(res)):
        p = dict(zip(res.param_names, res.params[i].tolist(), strict=True))
        fp = return_map("hopper", params=p).fixed_point(guess=res.guesses[i])
        assert _bits(res.fixed_points[i]) == _bits(fp.point)
        assert res.iterations[i] == fp.iterations
    # chunks are whole lines: the same bits with one line per chunk
    again = hybavg.sweep("hopper", grid, continuation=True, guess=[0.05], quantities=["true"], chunk_size=1,
                         progress=False)
    assert_same_bits(res, again)


def test_failing_points_are_reported_and_the_sweep_goes_on() -> None:
    # k < 0: x2* = k/beta < 0, the liftoff reset sqrt(...) returns |a|, so pi_2 R(x*) != x2* (Def. 1(v)(b))
    # and the true map does not return within the step budget; k > 0 points are unaffected.
    res = hybavg.sweep("hopper", {"k": [0.4, -0.4, 0.2]}, max_steps=2000, progress=False)
    assert res.status_names == ["OK", "MAX_STEPS", "OK"]
    assert res.messages[1] == ReturnMapStatus.MAX_STEPS.message
    assert np.isnan(res.fixed_points[1, 0]) and np.isnan(res.spectral_radius[1]) and np.isnan(res.prediction_error[1])
    assert res.fixed_points[0, 0] == pytest.approx(0.04, rel=1e-12)
    assert res.fixed_points[2, 0] == pytest.approx(0.02, rel=1e-12)
    assert res.prediction_status[1].startswith("Def. 1 (v_b) fails")
    assert list(res.verdict) == ["stable", "inconclusive", "stable"]
    assert res.prediction_status[0] == res.prediction_status[2] == "ok"
    assert res.prediction_method == "closed form"  # one more analysis for the sign pattern k < 0
    df = res.to_pandas()
    assert list(df["status"]) == ["OK", "MAX_STEPS", "OK"]


def test_counterexample_rank_condition_fails_at_every_point() -> None:
    eps = np.array([0.01, 0.1, 0.5])
    res = hybavg.sweep("counterexample", {"eps": eps}, progress=False)
    assert np.all(res.ok)
    np.testing.assert_allclose(res.spectral_radius, (1 + eps) * np.exp(-eps), rtol=0, atol=1e-10)
    np.testing.assert_allclose(res.predicted_spectral_radius, (1 + eps) * (1 - eps), rtol=0, atol=1e-14)
    assert all(s.startswith("Def. 1 (vi_c) fails") for s in res.prediction_status)
    assert set(res.verdict) == {"inconclusive"}


def test_list_of_points_and_tables(tmp_path: object) -> None:
    pd = pytest.importorskip("pandas")
    pts = [{"k": 0.4, "beta": 10.0}, {"k": 0.5}, {"beta": 12.0}]
    res = hybavg.sweep("hopper", pts, progress=False)
    assert res.shape == (3,) and res.axes == {}
    beta = res.params[:, res.param_names.index("beta")]
    k = res.params[:, res.param_names.index("k")]
    np.testing.assert_array_equal(k, [0.4, 0.5, 0.4])
    np.testing.assert_array_equal(beta, [10.0, 10.0, 12.0])
    df = res.to_pandas()
    want = ["omega", "k", "beta", "g", "eps", "status", "fixed_point.a", "eigenvalue_0_re", "eigenvalue_0_im",
            "spectral_radius", "predicted_spectral_radius", "verdict", "prediction_error"]
    assert all(c in df.columns for c in want)
    buf = io.StringIO()
    res.to_csv(buf)
    back = pd.read_csv(io.StringIO(buf.getvalue()))
    assert list(back.columns) == list(df.columns)
    # 17 significant digits: the CSV round-trips every float exactly
    np.testing.assert_array_equal(back["spectral_radius"].to_numpy(), res.spectral_radius)
    np.testing.assert_array_equal(back["fixed_point.a"].to_numpy(), res.fixed_points[:, 0])
    with pytest.raises(ParameterError, match="grid sweep"):
        res.to_xarray()


def test_to_xarray_is_grid_shaped() -> None:
    pytest.importorskip("xarray")
    res = hybavg.sweep("hopper", {"k": [0.3, 0.5, 0.7], "beta": [8.0, 12.0]}, progress=False)
    ds = res.to_xarray()
    assert ds["spectral_radius"].dims == ("k", "beta")
    np.testing.assert_array_equal(ds["spectral_radius"].values, res.grid(res.spectral_radius))
    np.testing.assert_array_equal(ds["k"].values, [0.3, 0.5, 0.7])
    assert ds["status"].values[1, 1] == "OK"


def test_plot_has_boundaries_and_error_panel() -> None:
    # |DR_bar| = |1 - eps g beta^2/(k omega^3)| > 1 for small k / large beta: both the true and the predicted
    # spectral radius cross 1 inside the grid.
    res = hybavg.sweep("hopper", {"k": np.linspace(0.004, 0.1, 8), "beta": np.linspace(5.0, 20.0, 7)},
                       progress=False)
    rho, prho = res.spectral_radius, res.predicted_spectral_radius
    assert np.nanmin(rho) < 1 < np.nanmax(rho) and np.nanmin(prho) < 1 < np.nanmax(prho)
    out = plot_sweep(res)
    a0, a1 = out.axes
    assert out.true_boundary is not None and out.predicted_boundary is not None
    assert list(out.true_boundary.levels) == [1.0] and list(out.predicted_boundary.levels) == [1.0]
    assert a0.get_xlabel() == "k" and a0.get_ylabel() == "beta"
    assert "error" in a1.get_title()
    np.testing.assert_allclose(out.image.get_array().reshape(8, 7), res.grid(rho))
    assert [t.get_text() for t in a0.get_legend().get_texts()] == ["true |lambda| = 1", "predicted |lambda| = 1"]
    import matplotlib.pyplot as plt

    plt.close(out.figure)


def test_plot_legend_says_when_a_boundary_is_not_in_the_grid() -> None:
    # k in [0.3, 0.7], beta in [5, 20]: the paper's hopper is stable on the whole grid (true and predicted)
    res = hybavg.sweep("hopper", {"k": np.linspace(0.3, 0.7, 3), "beta": np.linspace(5.0, 20.0, 3)},
                       progress=False)
    assert np.nanmax(res.spectral_radius) < 1 and np.nanmax(res.predicted_spectral_radius) < 1
    out = plot_sweep(res)
    assert out.true_boundary is None and out.predicted_boundary is None
    assert [t.get_text() for t in out.axes[0].get_legend().get_texts()] == [
        "true |lambda| = 1: not in the grid (all < 1)", "predicted |lambda| = 1: not in the grid (all < 1)"]
    import matplotlib.pyplot as plt

    plt.close(out.figure)


@pytest.mark.parametrize(("grid", "match"), [
    ({"kk": [1.0]}, "not a parameter"),
    ({"k": []}, "non-empty"),
    ({"k": [0.1, float("nan")]}, "finite"),
    ({}, "empty"),
    ("k=1", "list of points"),
    ([{"k": "x"}], "not a number"),
])
def test_bad_grids_are_refused(grid: object, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        hybavg.sweep("hopper", grid, progress=False)  # type: ignore[arg-type]


@pytest.mark.parametrize(("kw", "match"), [
    ({"workers": 0}, "workers"),
    ({"chunk_size": -1}, "chunk_size"),
    ({"quantities": ["truth"]}, "quantities"),
    ({"scheduler": 42}, "scheduler"),
])
def test_bad_options_are_refused(kw: dict[str, object], match: str) -> None:
    if "scheduler" in kw:
        pytest.importorskip("dask.distributed")
    with pytest.raises(ParameterError, match=match):
        hybavg.sweep("hopper", {"k": [0.4]}, progress=False, **kw)  # type: ignore[arg-type]


def test_scalar_checks_agree_with_the_matrix_versions() -> None:
    # The vectorised 1 x 1 path must give the same Def. 1 messages and verdicts as _ClosedForm._def1 and
    # stability.leading_order_verdict, including the edge cases of each rule (|s0| = 1, S0 - 1 near the
    # vi_b tolerance, A1 = 0, x1* <= 0, f_bar(x2*) != 0).
    from hybavg import stability
    from hybavg.sweep import _ClosedForm, _scalar_verdicts

    s0v = [1.0, -1.0, 1.0 + 1e-12, 1.0 - 1e-12, 1.0 + 1e-7, 1.0 + 1e-4, 0.5, -0.7, 2.0, -3.0, 1e-12, 0.0]
    s1v = [-0.3, 0.0, 0.25, 1e-12]
    dfv = [-0.1, 0.0, 0.2]
    Lv = [math.pi, 0.0, -1.0]
    fbv = [0.0, 1e-3]
    rows = np.array([(a, b, c, d, e) for a in s0v for b in s1v for c in dfv for d in Lv for e in fbv])
    rng = np.random.default_rng(7)
    rows = np.vstack([rows, np.column_stack([rng.normal(1, 0.5, 200), rng.normal(0, 1, 200), rng.normal(0, 1, 200),
                                             rng.uniform(0.1, 7, 200), np.zeros(200)])])
    why, verdict = _scalar_verdicts(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 4], rows[:, 3])
    for i, (s0, s1, df, L, fb) in enumerate(rows):
        m = [np.array([[v]]) for v in (s0, s1, df)]
        want = _ClosedForm._def1(m[0], m[1], m[2], np.array([fb]), float(L))
        assert why[i] == want, (s0, s1, df, L, fb)
        if not want:
            assert verdict[i] == stability.leading_order_verdict(m[0], m[1], m[2], float(L)).verdict, (s0, s1, df, L)


def test_analyze_per_point_fallback_agrees_with_the_closed_forms(monkeypatch: pytest.MonkeyPatch) -> None:
    # Without closed forms (as for a model SymPy cannot integrate) analyze() runs at every point; its
    # DP_bar eigenvalues are the same numbers as the lambdified closed forms'.
    import sys

    mod = sys.modules["hybavg.sweep"]  # the module (the attribute hybavg.sweep is the function)
    grid = {"k": [0.3, 0.6], "beta": [8.0, 14.0]}
    closed = hybavg.sweep("hopper", grid, quantities=["prediction"], progress=False)
    monkeypatch.setattr(mod, "_closed_form", lambda *a, **k: None)
    numeric = hybavg.sweep("hopper", grid, quantities=["prediction"], progress=False)
    assert closed.prediction_method == "closed form" and numeric.prediction_method == "analyze per point"
    np.testing.assert_allclose(numeric.predicted_spectral_radius, closed.predicted_spectral_radius, rtol=1e-12)
    assert list(numeric.verdict) == list(closed.verdict) == ["stable"] * 4
    assert list(numeric.prediction_status) == ["ok"] * 4
