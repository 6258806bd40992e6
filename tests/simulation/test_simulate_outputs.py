"""The exact shape of a trajectory's outputs (dictionary, CSV rows) and the Zeno estimator's window
and threshold as literal numbers (written against survivors of a mutation run, docs/testing.md)."""

from __future__ import annotations

import json

import pytest

import hybavg
from hybavg.simulate import zeno_estimate


@pytest.fixture(scope="module")
def traj() -> hybavg.HybridTrajectory:
    return hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t_max=1.0, params={"e": 1.0})


def test_to_dict_keys_and_solver(traj) -> None:
    d = traj.to_dict(samples=True)
    json.dumps(d, allow_nan=False)
    assert set(d) == {"model", "status", "success", "message", "t0", "t_final", "x_final", "mode_final",
                      "n_events", "events", "zeno_time", "grazing_guard", "sliding_guard", "n_steps",
                      "n_rejected", "n_fev", "params", "solver", "segments"}
    assert d["n_fev"] == traj.n_fev > 0 and d["n_steps"] == traj.n_steps > 0
    assert d["solver"] == {"method": "DOP853", "rtol": 1e-9, "atol": 1e-12}
    assert traj.method == "DOP853"
    seg = d["segments"][0]
    assert set(seg) == {"mode", "t", "x"} and seg["mode"] == "main" and set(seg["x"]) == {"h", "v"}
    assert set(d["events"][0]) == {"t", "guard", "mode_from", "mode_to", "x_minus", "x_plus"}


def test_csv_rows(traj) -> None:
    header, rows = traj.to_csv_rows()
    assert header == ["t", "segment", "mode", "h", "v"]
    assert len(rows) == sum(len(s.t) for s in traj.segments)
    assert rows[0] == [repr(0.0), 0, "main", repr(1.0), repr(0.0)]


def test_zeno_window_is_six_ratios() -> None:
    # eight times give six ratios: enough; seven times (five ratios): not
    eight = [3.0 - 0.5**k for k in range(8)]
    assert zeno_estimate(eight) == pytest.approx(3.0, abs=1e-12)
    assert zeno_estimate(eight[1:]) is None


def test_zeno_threshold_is_exclusive_at_0_95() -> None:
    # gaps 20^7, 19 20^6, ... (exact in float64): every ratio is exactly the float 0.95
    g = [20.0**7]
    for _ in range(7):
        g.append(g[-1] * 19.0 / 20.0)
    times = [0.0]
    for d in g:
        times.append(times[-1] + d)
    ratios = [b / a for a, b in zip(g[:-1], g[1:], strict=True)]
    assert all(r == 0.95 for r in ratios)
    assert zeno_estimate(times[-8:]) is None
    # just below: accepted
    g2 = [20.0**7]
    for _ in range(7):
        g2.append(g2[-1] * 18.9 / 20.0)
    t2 = [0.0]
    for d in g2:
        t2.append(t2[-1] + d)
    assert zeno_estimate(t2[-8:]) is not None


def test_zeno_threshold_applies_to_every_ratio_of_the_window() -> None:
    # five ratios exactly 0.95 and a last one of 15/16: the last is below the threshold, the window
    # is not (the ratios agree within the spread, so only the threshold refuses it)
    g = [16.0 * 20.0**5]
    for _ in range(5):
        g.append(g[-1] * 19.0 / 20.0)
    g.append(g[-1] * 15.0 / 16.0)
    times = [0.0]
    for d in g:
        times.append(times[-1] + d)
    ratios = [b / a for a, b in zip(g[:-1], g[1:], strict=True)]
    assert ratios[:5] == [0.95] * 5 and ratios[5] == 0.9375
    assert zeno_estimate(times[-8:]) is None
