"""Step caps of guards with poles (kernels._step_cap, _pole_cap): the hopper's tan guard, searched as
written (its region widened to psi > 0.5 so that it holds the pole at pi/2: the built-in's region
lets the engine search the pole-free multiple instead, tests/engine/test_pole_free_guard.py), takes the
steps of its pole-free multiple cos(psi) gamma, and the caps still keep every crossing of a guard that
grows away from zero ever faster (as tan before its pole) and then turns back, or of one that has
passed a pole."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

import hybavg
from hybavg.model.files import builtin_text, loads
from hybavg.simulate import SimulationStatus

from ._event_models import POLE_INSIDE, line_guard

# the benchmark's settings and its pole-free guard (benchmarks/__main__.py)
OPTS = {"rtol": 3e-10, "atol": 3e-10, "max_step": 0.02}
POLE_FREE = ('expr = "omega*tan(psi) - eps*(k/a - beta)"\ndirection = "rising"',
             'expr = "omega*sin(psi) - eps*(k/a - beta)*cos(psi)"\ndirection = "falling"')


@pytest.fixture(scope="module")
def hoppers() -> tuple[hybavg.HybridSystem, hybavg.HybridSystem]:
    text = builtin_text("hopper")
    assert POLE_FREE[0] in text and POLE_INSIDE[0] in text
    return loads(text.replace(*POLE_INSIDE)), loads(text.replace(*POLE_FREE))


def _stance(model: hybavg.HybridSystem, k: float, beta: float) -> hybavg.HybridTrajectory:
    tr = hybavg.simulate(model, {"psi": 0.0, "a": 1.25 * k / beta}, params={"k": k, "beta": beta},
                         max_events=1, t_max=1.0, **OPTS)
    assert tr.status is SimulationStatus.MAX_EVENTS, tr.message
    return tr


@pytest.mark.parametrize(("k", "beta", "steps"), [(0.2, 5.0, 7), (0.5, 12.0, 8), (0.8, 20.0, 9)])
def test_tan_guard_takes_the_pole_free_steps(hoppers, k: float, beta: float, steps: int) -> None:
    """The three maps of benchmarks/RESULTS.md ('Where the tan guard's extra steps are'): the tan guard
    took 7, 9 and 11 steps (the step across the pole or the first one after it cut short), the
    pole-free guard 7, 8 and 9; now both take the latter, and their liftoffs agree to the tolerance."""
    tan, free = (_stance(m, k, beta) for m in hoppers)
    assert tan.n_steps == free.n_steps == steps
    assert tan.events[0].t == pytest.approx(free.events[0].t, rel=1e-9)


def test_tan_guard_steps_over_a_grid(hoppers) -> None:
    """Over a 10 x 10 grid of the benchmark's (k, beta): the tan guard's steps per stance within 1% of
    the pole-free guard's (they were 5% more over the 100 x 100 grid: 8.59 against 8.19 per map), no
    stance more than one step apart, the liftoff states equal to the tolerance."""
    n_tan, n_free = [], []
    for k in np.linspace(0.2, 0.8, 10):
        for beta in np.linspace(5.0, 20.0, 10):
            tan, free = (_stance(m, k, beta) for m in hoppers)
            n_tan.append(tan.n_steps)
            n_free.append(free.n_steps)
            np.testing.assert_allclose(tan.events[0].x_minus, free.events[0].x_minus, rtol=0, atol=1e-9)
    assert np.max(np.abs(np.subtract(n_tan, n_free))) <= 1
    assert np.mean(n_tan) <= 1.01 * np.mean(n_free)


def _roots(f, a: float, b: float, n: int = 200_000) -> np.ndarray:
    x = np.linspace(a, b, n + 1)
    v = f(x)
    idx = np.nonzero(np.sign(v[:-1]) != np.sign(v[1:]))[0]
    return np.array([brentq(f, x[i], x[i + 1], xtol=1e-15) for i in idx])


def _assert_events_at(expr: str, x0: float, t_max: float, scale: float, rtol: float, roots: np.ndarray) -> None:
    """The line from x = x0 (x = x0 + t) with guard ``expr`` fires exactly at the guard's roots, once each."""
    tr = hybavg.simulate(line_guard(expr), {"x": x0, "y": 0.0}, t_max=t_max, params={"s": scale},
                         rtol=rtol, atol=rtol * 1e-3)
    assert tr.status is SimulationStatus.T_MAX, tr.message
    np.testing.assert_allclose(tr.event_times, roots - x0, rtol=0, atol=1e-8)


TWO_PEAKS = "s*(1/(0.01 + (x - 1)**2) + 1/(0.01 + (x - 3)**2) - 1.985)"


def _two_peaks(x):
    return 1 / (0.01 + (x - 1) ** 2) + 1 / (0.01 + (x - 3) ** 2) - 1.985


@pytest.mark.parametrize("scale", [1.0, 1e-8, 1e8])
@pytest.mark.parametrize("rtol", [1e-6, 1e-9, 1e-12])
def test_guard_growing_away_then_turning_back(scale: float, rtol: float) -> None:
    """Two peaks of height 100 at x = 1 and 3 over a valley 0.005 below zero: from x = 0.5 the guard
    climbs the first peak with every derivative pointing away from zero (as tan before its pole, where
    the bound on the Hermite cubic's nonlinear part is now dropped), then turns back down: the narrow
    crossing pair in the valley (0.058 apart) and the root beyond the second peak are all found, once
    each, at every tolerance and scale of gamma."""
    want = _roots(_two_peaks, 0.5, 6.0)
    assert len(want) == 3 and want[1] - want[0] < 0.06
    _assert_events_at(TWO_PEAKS, 0.5, 5.5, scale, rtol, want)


def _tan_bump(x1: float) -> tuple[str, object]:
    """tan(x) plus a bump of width 0.3 at x1 that lifts it 2% above zero (text, function)."""
    h = float(-math.tan(x1) * 1.02)
    return (f"s*(tan(x) + {h!r}*exp(-((x - {x1!r})/0.3)**2))",
            lambda x: np.tan(x) + h * np.exp(-(((x - x1) / 0.3) ** 2)))


@pytest.mark.parametrize("x1", [2.2, 2.5])
@pytest.mark.parametrize("scale", [1.0, 1e-8, 1e8])
@pytest.mark.parametrize("rtol", [1e-6, 1e-9, 1e-12])
def test_crossing_pair_after_a_pole(x1: float, scale: float, rtol: float) -> None:
    """After the pole at pi/2 (no event), where the cap is lifted to the reciprocal's, a bump lifts
    tan(x) above zero: the crossing pair on it (0.20 and 0.23 apart) and the root near pi are all
    found, once each. (For x1 = 2.2 at rtol 1e-6 the step across the pole, 1.2 long as the pole-free
    multiple's, ends 0.05 before the first root of the pair: the cap there keeps gamma's linear
    prediction of that root, which is not the echo of the pole; without it the next step, 1.0
    long, hid the pair.)"""
    expr, f = _tan_bump(x1)
    want = _roots(f, 1.6, 3.5)
    assert len(want) == 3 and want[1] - want[0] < 0.25
    _assert_events_at(expr, 0.1, 3.4, scale, rtol, want)
