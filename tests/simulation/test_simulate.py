"""hybavg.simulate on the built-in models: known answers, invariants, errors, result objects, CLI, plot."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import hybavg
from hybavg.cli import main
from hybavg.errors import FlowError, PhaseRateError, ResetError, SimulationError
from hybavg.simulate import HybridTrajectory, SimulationStatus, simulate

G = 9.81


@pytest.fixture(scope="module")
def ball():
    return hybavg.load_model("bouncing-ball")


@pytest.fixture(scope="module")
def hopper():
    return hybavg.load_model("hopper")


@pytest.fixture(scope="module")
def hopper_phys():
    return hybavg.load_model("hopper-physical")


# ----------------------------------------------------------------------------- bouncing ball
def test_elastic_ball_impact_times_energy_and_height(ball):
    h0 = 50.0
    T = math.sqrt(2 * h0 / G)
    tr = simulate(ball, {"h": h0, "v": 0.0}, t_max=1e3, max_events=20, params={"e": 1.0, "g": G})
    assert tr.status is SimulationStatus.MAX_EVENTS and tr.n_events == 20
    want = [(2 * n - 1) * T for n in range(1, 21)]
    np.testing.assert_allclose(tr.event_times, want, rtol=0, atol=1e-9)
    for e in tr.events:
        assert abs(e.x_minus[0]) <= 1e-12
        energy = 0.5 * e.x_plus[1] ** 2 + G * e.x_plus[0]
        assert abs(energy - G * h0) <= 1e-8 * G * h0
    energy = 0.5 * tr.x[:, 1] ** 2 + G * tr.x[:, 0]
    assert np.max(np.abs(energy - G * h0)) <= 1e-8 * G * h0


def test_ball_with_restitution_is_zeno(ball):
    h0, e = 1.0, 0.8
    tr = simulate(ball, {"h": h0, "v": 0.0}, t_max=100.0, params={"e": e})
    assert tr.status is SimulationStatus.ZENO
    assert not tr.success
    T0 = math.sqrt(2 * h0 / G)
    want = T0 * (1 + e) / (1 - e)
    assert abs(tr.zeno_time - want) <= 1e-6
    assert tr.state("h").min() >= -1e-9
    # Bounded work, exactly: after impact n the time left is 2 T0 e^n / (1 - e); the run stops at the
    # first n where that is <= zeno_resolution * t_acc (default 1e-6).
    n_stop = math.ceil(math.log(1e-6 * want * (1 - e) / (2 * T0)) / math.log(e))
    assert tr.n_events == n_stop and tr.n_steps < 10 * n_stop
    assert want - tr.t_final <= 1e-6 * want
    assert "Zeno" in tr.message and tr.to_dict()["zeno_time"] == pytest.approx(want, abs=1e-6)


def test_ball_zeno_beyond_the_horizon_is_an_ordinary_run(ball):
    """An accumulation point after t_max does not cut the run short: every impact before t_max is there."""
    h0, e, t_max = 1.0, 0.8, 3.0
    tr = simulate(ball, {"h": h0, "v": 0.0}, t_max=t_max, params={"e": e})
    T0 = math.sqrt(2 * h0 / G)
    impacts = [T0 + 2 * T0 * sum(e**k for k in range(1, n)) for n in range(1, 40)]
    want = [t for t in impacts if t <= t_max]
    assert tr.status is SimulationStatus.T_MAX and tr.zeno_time is None
    np.testing.assert_allclose(tr.event_times, want, rtol=0, atol=1e-9)
    assert tr.t_final == t_max


@pytest.mark.parametrize("e", [0.3, 0.9])
def test_zeno_resolution_sets_how_close_the_run_gets(ball, e):
    T0 = math.sqrt(2 / G)
    want = T0 * (1 + e) / (1 - e)
    for res in (1e-3, 1e-8):
        tr = simulate(ball, {"h": 1.0, "v": 0.0}, t_max=100.0, params={"e": e}, zeno_resolution=res)
        assert tr.status is SimulationStatus.ZENO and abs(tr.zeno_time - want) <= 1e-9
        assert 0 <= want - tr.t_final <= res * want


def test_start_on_guard_moving_away_no_event_at_zero(ball):
    tr = simulate(ball, {"h": 0.0, "v": 5.0}, t_max=1.5, params={"e": 1.0})
    assert tr.n_events == 1
    assert abs(tr.events[0].t - 2 * 5.0 / G) < 1e-12


def test_guard_not_reached_is_a_status(ball):
    tr = simulate(ball, {"h": 50.0, "v": 0.0}, t_max=1.0, until="impact")
    assert tr.status is SimulationStatus.GUARD_NOT_REACHED
    assert "impact" in tr.message and tr.t_final == 1.0
    tr = simulate(ball, {"h": 50.0, "v": 0.0}, t_max=10.0, until="impact")
    assert tr.status is SimulationStatus.GUARD_REACHED
    assert abs(tr.t_final - math.sqrt(100 / G)) < 1e-12


def test_result_objects(ball):
    tr = simulate(ball, {"h": 1.0, "v": 0.0}, t_max=1.0, params={"e": 0.5})
    assert isinstance(tr, HybridTrajectory)
    with pytest.raises(AttributeError):
        tr.status = SimulationStatus.T_MAX  # type: ignore[misc]
    d = tr.to_dict(samples=True)
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert back["status"] == "t_max" and back["n_events"] == tr.n_events
    ev = back["events"][0]
    assert set(ev) == {"t", "guard", "mode_from", "mode_to", "x_minus", "x_plus"}
    assert ev["x_plus"]["v"] == pytest.approx(-0.5 * ev["x_minus"]["v"], rel=1e-15)
    assert back["x_final"]["h"] == pytest.approx(float(tr.x_final[0]))
    assert len(back["segments"]) == len(tr.segments) == tr.n_events + 1
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="pandas"):
            tr.to_pandas()
    else:  # pragma: no cover - pandas is optional
        df = tr.to_pandas()
        assert list(df.columns) == ["t", "segment", "mode", "h", "v"]


def test_bad_arguments(ball):
    with pytest.raises(SimulationError, match="'w'"):
        simulate(ball, {"h": 1.0, "w": 0.0})
    with pytest.raises(SimulationError, match="'v'"):
        simulate(ball, {"h": 1.0})
    with pytest.raises(SimulationError, match="mode"):
        simulate(ball, [1.0, 0.0], mode="nope")
    with pytest.raises(SimulationError, match="not finite"):
        simulate(ball, [math.nan, 0.0])


# ----------------------------------------------------------------------------- hopper
def _abstract_map(hopper, a):
    tr = simulate(hopper, {"psi": 0.0, "a": a}, t_max=1.0, max_events=1, rtol=1e-13, atol=1e-15)
    assert tr.n_events == 1
    return tr.events[0]


def test_physical_and_abstract_hopper_give_the_same_map(hopper, hopper_phys):
    omega = hopper.params["omega"]
    for a in np.linspace(0.01, 0.07, 7):
        ev = _abstract_map(hopper, a)
        tr = simulate(hopper_phys, {"z": 1.0, "zdot": -a * omega}, mode="stance", t_max=5.0,
                      max_events=2, rtol=1e-13, atol=1e-15)
        assert [e.guard for e in tr.events] == ["liftoff", "touchdown"]
        a_phys = -tr.events[1].x_minus[1] / omega
        assert abs(a_phys - ev.x_plus[1]) <= 1e-10, (a, a_phys, ev.x_plus[1])
        # the liftoff states agree too: z0 - z = a sin(psi), zdot = -a omega cos(psi)
        psi, aa = ev.x_minus
        z, zd = tr.events[0].x_minus
        assert abs((1.0 - z) - aa * math.sin(psi)) < 1e-10
        assert abs(zd + aa * omega * math.cos(psi)) < 1e-9


@pytest.mark.parametrize("a", [0.015, 0.02, 0.03])
def test_abstract_hopper_lifts_off_near_pi_not_at_the_false_root(hopper, a):
    p = hopper.params
    assert a < p["k"] / p["beta"]
    ev = _abstract_map(hopper, a)
    psi = ev.x_minus[0]
    assert math.pi / 2 < psi < 3 * math.pi / 2
    assert abs(psi - math.pi) < 0.5
    # the printed guard also vanishes near psi ~ 0.1-0.3 (the false root): never taken
    false_root = math.atan(p["eps"] * (p["k"] / a - p["beta"]) / p["omega"])
    assert 0.05 < false_root < 0.8 and abs(psi - false_root) > 2.0


def test_abstract_hopper_at_fixed_point_returns_to_it(hopper):
    p = hopper.params
    astar = p["k"] / p["beta"]
    tr = simulate(hopper, {"psi": 0.0, "a": astar}, t_max=10.0, max_events=5, rtol=1e-12, atol=1e-14)
    assert tr.n_events == 5
    for i, e in enumerate(tr.events):
        assert abs(e.x_minus[0] - math.pi) < 1e-9
        assert abs(e.x_plus[1] - astar) < 1e-12
        assert abs(e.t - (i + 1) * math.pi / p["omega"]) < 1e-9


def test_phase_rate_error(hopper):
    # psi' = omega + eps (beta - k/a) sin(psi) cos(psi) = 50 - 3900 * 0.42 < 0 at psi = 0.5, a = 0.001
    with pytest.raises(PhaseRateError, match="phase rate") as ei:
        simulate(hopper, {"psi": 0.5, "a": 0.001}, t_max=1.0, params={"eps": 10.0})
    want = 50.0 + 10.0 * (10.0 - 400.0) * math.sin(0.5) * math.cos(0.5)
    assert ei.value.rate == pytest.approx(want, rel=1e-12) and ei.value.t == 0.0
    assert "t = 0" in str(ei.value) and "psi = 0.5" in str(ei.value)


def test_hopper_physical_runs_many_strides(hopper_phys):
    tr = simulate(hopper_phys, {"z": 1.0, "zdot": -0.02 * 50}, mode="stance", t_max=100.0, max_events=200)
    assert tr.status is SimulationStatus.MAX_EVENTS
    modes = [e.mode_from for e in tr.events]
    assert modes == ["stance", "flight"] * 100
    a_td = [-e.x_minus[1] / 50 for e in tr.events if e.guard == "touchdown"]
    # converges towards the averaged fixed point k/beta = 0.04 (within O(eps), paper Sec. IV)
    assert abs(a_td[-1] - a_td[-2]) < 1e-6 and abs(a_td[-1] - 0.04) < 0.005


# ----------------------------------------------------------------------------- errors via models
RESET_NAN = """
name = "bad-reset"
[state]
names = ["h", "v"]
[parameters]
g = 9.81
[flow]
h = "v"
v = "-g"
[[guards]]
name = "impact"
expr = "h"
direction = "falling"
[guards.reset]
h = "0"
v = "sqrt(v)"
"""

FLOW_NAN = """
name = "bad-flow"
[state]
names = ["x", "y"]
[parameters]
c = 1.0
[flow]
x = "c"
y = "sqrt(1 - x)"
"""


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    (d / "bad-reset.toml").write_text(RESET_NAN)
    (d / "bad-flow.toml").write_text(FLOW_NAN)
    return d


def test_reset_error_before_integrating(bad_files):
    with pytest.raises(ResetError) as ei:
        simulate(str(bad_files / "bad-reset.toml"), {"h": 1.0, "v": 0.0}, t_max=5.0)
    err = ei.value
    assert abs(err.t - math.sqrt(2 / G)) < 1e-12
    assert err.x_minus[1] < 0 and abs(err.x_minus[0]) < 1e-12
    assert "impact" in str(err) and "x_minus" in str(err)


def test_flow_error(bad_files):
    with pytest.raises(FlowError) as ei:
        simulate(str(bad_files / "bad-flow.toml"), {"x": 0.0, "y": 0.0}, t_max=5.0)
    assert abs(ei.value.t - 1.0) < 1e-6
    with pytest.raises(FlowError, match="t = 0"):
        simulate(str(bad_files / "bad-flow.toml"), {"x": 2.0, "y": 0.0}, t_max=5.0)


# ----------------------------------------------------------------------------- CLI
def test_cli_json(capsys):
    code = main(["simulate", "bouncing-ball", "--x0", "h=1", "--x0", "v=0", "--param", "e=0.8", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1   # Zeno is not a success
    assert out["status"] == "zeno"
    want = math.sqrt(2 / G) * 1.8 / 0.2
    assert abs(out["zeno_time"] - want) < 1e-6
    for key in ("status", "message", "t_final", "x_final", "n_events", "events", "zeno_time"):
        assert key in out
    assert set(out["x_final"]) == {"h", "v"}


def _cli_start(name):
    """--x0 arguments for a built-in: near the fixed point for averageable models."""
    explicit = {"bouncing-ball": ["h=1,v=0"], "hopper-physical": ["z=1,zdot=-1.5", "--mode", "stance"]}
    if name in explicit:
        return explicit[name]
    system = hybavg.load_model(name)
    assert system.averaging is not None, f"add a start state for the built-in {name!r} to this test"
    a = system.averaging
    subs = {system.symbol(k): v for k, v in system.params.items()}
    vals = {a.phase: 0.0}
    for sname in a.slow:
        vals[sname] = 1.1 * float(a.fixed_point[sname].subs(subs))
    return [",".join(f"{k}={v!r}" for k, v in vals.items())]


def test_cli_csv_plot_on_every_builtin(tmp_path, capsys):
    for name in hybavg.builtin_models():
        csv_path = tmp_path / f"{name}.csv"
        png = tmp_path / f"{name}.png"
        args = ["simulate", name, "--x0", *_cli_start(name), "--t-max", "0.5", "--max-events", "6",
                "--csv", str(csv_path), "--plot", str(png), "--json"]
        code = main(args)
        out = json.loads(capsys.readouterr().out)
        assert code == 0, (name, out)
        assert out["status"] in ("t_max", "max_events")
        lines = csv_path.read_text().splitlines()
        assert lines[0].startswith("t,segment,mode,")
        assert len(lines) > 10
        assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"


def test_cli_errors_one_line(tmp_path, bad_files, capsys):
    cases = [
        (["simulate", str(bad_files / "bad-reset.toml"), "--x0", "h=1,v=0"], "ResetError"),
        (["simulate", str(bad_files / "bad-flow.toml"), "--x0", "x=0,y=0"], "FlowError"),
        (["simulate", "hopper", "--x0", "psi=0.5,a=0.001", "--param", "eps=10"], "PhaseRateError"),
        (["simulate", "bouncing-ball", "--x0", "h=1"], "SimulationError"),
    ]
    for args, cls in cases:
        code = main(args)
        err = capsys.readouterr().err
        assert code != 0
        assert err.count("\n") == 1 and cls in err, err


def test_cli_guard_not_reached(capsys):
    code = main(["simulate", "bouncing-ball", "--x0", "h=50,v=0", "--t-max", "1", "--until", "impact", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["status"] == "guard_not_reached"


# ----------------------------------------------------------------------------- plot
def test_plot_artists(hopper_phys, monkeypatch):
    import matplotlib.pyplot as plt

    from hybavg.plotting import plot_trajectory

    monkeypatch.setattr(plt, "show", lambda *a, **k: (_ for _ in ()).throw(AssertionError("show called")))
    tr = simulate(hopper_phys, {"z": 1.0, "zdot": -1.5}, mode="stance", t_max=1.0, max_events=4)
    fig, ax = plt.subplots()
    out = plot_trajectory(tr, ["z"], ax=ax)
    assert out is ax
    nseg = len(tr.segments)
    data_lines = [ln for ln in ax.get_lines() if ln.get_linestyle() != "None" and np.asarray(ln.get_xdata()).size > 2]
    assert len(data_lines) == sum(1 for s in tr.segments if len(s.t) > 2)
    markers = [ln for ln in ax.get_lines() if ln.get_marker() in ("x", "o")]
    assert len(markers) == 2 and all(len(m.get_xdata()) == 4 for m in markers)
    np.testing.assert_allclose(markers[0].get_xdata(), tr.event_times)
    spans = [p for p in ax.patches]
    assert len(spans) == sum(1 for s in tr.segments if len(s.t) >= 2) and nseg == 5
    plt.close(fig)
    fig2 = plt.figure()
    ax2 = plot_trajectory(tr)   # ax=None: the current Axes
    assert ax2 is plt.gca() and ax2.figure is fig2
    plt.close(fig2)


def test_start_on_guard_moving_into_it_fires_at_once(ball):
    tr = simulate(ball, {"h": 0.0, "v": -1.0}, t_max=1.0, params={"e": 1.0}, max_events=1)
    assert tr.n_events == 1 and tr.events[0].t == 0.0
    assert tr.events[0].x_plus[1] == 1.0


def test_ball_without_restitution_does_not_tunnel(ball):
    tr = simulate(ball, {"h": 1.0, "v": 0.0}, t_max=10.0, params={"e": 0.0})
    assert tr.status is SimulationStatus.ZENO
    assert abs(tr.zeno_time - math.sqrt(2 / G)) < 1e-12
    assert tr.state("h").min() >= -1e-9 and tr.n_events == 2


def test_long_run_resumes_after_full_buffers(ball):
    # > 4096 samples: the engine returns when its buffer is full and resumes with the same state
    tr = simulate(ball, {"h": 1.0, "v": 0.0}, t_max=400.0, params={"e": 1.0}, max_events=10_000,
                  samples_per_step=16)
    assert len(tr.t) > 3 * 4096
    assert np.all(np.diff(tr.t) >= 0.0)
    T = math.sqrt(2 / G)
    n = tr.n_events
    assert n == int((400.0 / T + 1) // 2)
    np.testing.assert_allclose(tr.event_times, (2 * np.arange(1, n + 1) - 1) * T, rtol=0, atol=1e-9)
    for seg in tr.segments[1:-1]:
        assert seg.t[0] < seg.t[-1] and abs(seg.x[0, 0]) == 0.0


def test_rk45_method_finds_the_same_events(ball):
    ref = simulate(ball, {"h": 50.0, "v": 0.0}, t_max=100.0, params={"e": 0.9}, max_events=5)
    tr = simulate(ball, {"h": 50.0, "v": 0.0}, t_max=100.0, params={"e": 0.9}, max_events=5, method="RK45")
    np.testing.assert_allclose(tr.event_times, ref.event_times, rtol=0, atol=1e-9)
    assert tr.method == "RK45" and tr.n_steps > 0


def test_max_steps_is_a_status(ball):
    tr = simulate(ball, {"h": 50.0, "v": 0.0}, t_max=100.0, max_steps=3, max_step=0.1)
    assert tr.status is SimulationStatus.MAX_STEPS and tr.n_steps == 3


def test_plot_states_one_panel_per_state(hopper_phys):
    import matplotlib.pyplot as plt

    from hybavg.plotting import plot_states

    tr = simulate(hopper_phys, {"z": 1.0, "zdot": -1.5}, mode="stance", t_max=1.0)
    out = plot_states(tr)
    try:
        assert out.states == ("z", "zdot") and len(out.axes) == 2
        assert out.axes[0].get_shared_x_axes().joined(out.axes[0], out.axes[1])
        for ax, i in zip(out.axes, (0, 1), strict=True):
            assert ax.get_ylabel() == tr.state_names[i]
            curve = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")][0]
            # the first curve of each panel is that state's first flow segment
            np.testing.assert_array_equal(curve.get_ydata(), tr.segments[0].x[:, i])
        # one vertical event line per event on every panel
        for ax in out.axes:
            vlines = [ln for ln in ax.get_lines() if list(ln.get_xdata()) == [ln.get_xdata()[0]] * 2
                      and ln.get_linestyle() == "-" and ln.get_linewidth() == 0.5]
            assert len(vlines) == tr.n_events
    finally:
        plt.close(out.figure)
