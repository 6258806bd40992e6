"""Every return of the engine's `segment` leaves its own counts in `info`.

A segment that stops before its first step (it starts at t_end, or its initial state or flow is not
finite, or the phase rate is not positive there) took no step: info[INFO_NSTEPS] and
info[INFO_NREJECT] must be 0 and info[INFO_NFEV] the one evaluation of the flow at the start, not
what the previous call on the same workspace left there. The event loop of `simulate`
(`run_events`) and the return-map cycle add these counts up, so a stale count was counted twice.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybavg._engine import kernels as K
from hybavg._engine.contract import (
    INFO_NFEV,
    INFO_NREJECT,
    INFO_NSTEPS,
    INFO_T,
    METHOD_DOP853,
    METHOD_RK45,
    RUN_F_RATIO,
    RUN_F_SAME,
    RUN_F_SIZE,
    RUN_I_CHUNK,
    RUN_I_FRESH,
    RUN_I_MAXEV,
    RUN_I_MODE,
    RUN_I_NEV,
    RUN_I_NREJ,
    RUN_I_NSTEPS,
    RUN_I_SIZE,
    RUN_I_UNTIL,
)

from ._kernel_harness import GuardSpec, ModeSpec, harness_model

ZERO2 = [["0.0", "0.0"], ["0.0", "0.0"]]


@pytest.fixture(scope="module")
def eng():
    modes = [
        # x'' = -x, no guards
        ModeSpec(flow=["x[1]", "-x[0]"], jac=[["0.0", "1.0"], ["-1.0", "0.0"]], name="osc"),
        # x' = 1 up to the rising guard x - 1, whose reset leads to "root" at x = 1
        ModeSpec(flow=["1.0", "0.0"], jac=ZERO2, name="line",
                 guards=[GuardSpec(expr="x[0] - 1.0", grad=["1.0", "0.0"], reset=["x[0]", "x[1]"], direction=1,
                                   to=2, name="one")]),
        # x' = sqrt(x - 2): not finite for x < 2, so a segment entered at x = 1 stops at its start
        ModeSpec(flow=["math.sqrt(x[0] - 2.0)", "0.0"], jac=ZERO2, name="root"),
    ]
    return harness_model(2, {"c": 0.0}, modes, ("x", "y"), phase_index=-1, name="segment-info")


@pytest.fixture(scope="module")
def phase_eng():
    # the phase x[0] advances at the rate x[1]: a start with x[1] <= 0 is a phase-rate stop
    modes = [ModeSpec(flow=["x[1]", "0.0"], jac=[["0.0", "1.0"], ["0.0", "0.0"]], name="phase")]
    return harness_model(2, {"c": 0.0}, modes, ("psi", "r"), phase_index=0, name="segment-info-phase")


def _segment(model, mode, t0, t_end, ws):
    W, GW, gg, info = ws
    return K.segment(model.md, mode, t0, t_end, model.params_array(), 1e-9, 1e-12, math.inf, 0.0, 0, 0, 4, 10000, 2,
                     W, GW, gg, info, np.empty(0), np.empty((0, 2)))


def _steps_then(model, ws, x0):
    """A first segment of the oscillator with steps (so that info holds counts), then W[_Y] = x0."""
    W, _, _, info = ws
    W[K._Y, :] = [1.0, 0.0]
    assert _segment(model, 0, 0.0, 5.0, ws) == K.SEG_T_END
    assert info[INFO_NSTEPS] > 5 and info[INFO_NFEV] > 50
    W[K._Y, :] = x0


def test_a_segment_that_starts_at_t_end_reports_no_steps(eng) -> None:
    ws = K.make_workspace(eng.md, 0)
    _steps_then(eng, ws, [0.3, 0.2])
    info = ws[3]
    assert _segment(eng, 0, 7.0, 7.0, ws) == K.SEG_T_END
    assert info[INFO_T] == 7.0
    assert (info[INFO_NSTEPS], info[INFO_NREJECT], info[INFO_NFEV]) == (0.0, 0.0, 1.0)


def test_a_segment_that_starts_on_a_non_finite_state_reports_no_steps(eng) -> None:
    ws = K.make_workspace(eng.md, 0)
    _steps_then(eng, ws, [math.nan, 0.2])
    info = ws[3]
    assert _segment(eng, 0, 1.0, 2.0, ws) == K.SEG_FLOW_NONFINITE
    assert (info[INFO_NSTEPS], info[INFO_NREJECT], info[INFO_NFEV]) == (0.0, 0.0, 1.0)


def test_a_segment_that_starts_with_a_negative_phase_rate_reports_no_steps(eng, phase_eng) -> None:
    ws = K.make_workspace(phase_eng.md, 0)
    W, _, _, info = ws
    W[K._Y, :] = [0.0, 1.0]
    assert _segment(phase_eng, 0, 0.0, 5.0, ws) == K.SEG_T_END
    assert info[INFO_NSTEPS] > 0
    W[K._Y, :] = [0.0, -1.0]
    assert _segment(phase_eng, 0, 0.0, 5.0, ws) == K.SEG_PHASE_RATE
    assert (info[INFO_NSTEPS], info[INFO_NREJECT], info[INFO_NFEV]) == (0.0, 0.0, 1.0)


def test_the_event_loop_counts_the_steps_of_a_run_that_stops_after_an_event_once(eng) -> None:
    # from x = 0 the line reaches its guard at t = 1; the mode it leads to cannot start there
    ws = K.make_workspace(eng.md, 0)
    W, GW, gg, info = ws
    W[K._Y, :] = [0.0, 0.0]
    assert _segment(eng, 1, 0.0, 10.0, ws) == K.SEG_EVENT
    steps, rejected = int(info[INFO_NSTEPS]), int(info[INFO_NREJECT])
    assert steps > 0
    # the same run through the compiled event loop of hybavg.simulate (its argument types)
    chunk, room = 512, 8
    ictl = np.zeros(RUN_I_SIZE, dtype=np.int64)
    fctl = np.zeros(RUN_F_SIZE)
    ictl[RUN_I_MODE] = 1
    ictl[RUN_I_FRESH] = 2
    ictl[RUN_I_UNTIL] = -1
    ictl[RUN_I_MAXEV] = 100
    ictl[RUN_I_CHUNK] = chunk
    fctl[RUN_F_RATIO] = 0.95
    fctl[RUN_F_SAME] = 16.0
    W[K._Y, :] = [0.0, 0.0]
    code = K.run_events(eng.md, 10.0, eng.params_array(), 1e-9, 1e-12, math.inf, 0.0, 0, 4, 10000, W, GW, gg, info,
                        np.empty(2 * chunk), np.empty((2 * chunk, 2)), np.zeros(room, dtype=np.int64),
                        np.zeros(room, dtype=np.int64), np.zeros(room), np.zeros(room, dtype=np.int64),
                        np.zeros((room, 2)), np.zeros((room, 2)), ictl, fctl)
    assert code == K.SEG_FLOW_NONFINITE
    assert ictl[RUN_I_NEV] == 1
    assert (ictl[RUN_I_NSTEPS], ictl[RUN_I_NREJ]) == (steps, rejected)


@pytest.mark.parametrize(("method", "per_rejected", "per_accepted"), [(METHOD_DOP853, 11, 12), (METHOD_RK45, 6, 6)])
def test_flow_evaluations_per_step(eng, method, per_rejected, per_accepted) -> None:
    # DOP853's last stage K_12 = F(ynew) has zero weight in both error estimates (_D8_E5[12] = _D8_E3[12]
    # = 0): it is evaluated only for an accepted step (Hairer's dop853.f), so a rejected step costs 11
    # evaluations and an accepted one 12. RK45's K_6 is in its estimate: 6 for every attempt. With a
    # first step given (no automatic first step) and no guard (no dense output), the one more
    # evaluation is the flow at the start.
    ws = K.make_workspace(eng.md, 0)
    W, GW, gg, info = ws
    W[K._Y, :] = [1.0, 0.0]
    code = K.segment(eng.md, 0, 0.0, 5.0, eng.params_array(), 1e-9, 1e-12, math.inf, 3.0, method, 0, 4, 10000, 2,
                     W, GW, gg, info, np.empty(0), np.empty((0, 2)))
    assert code == K.SEG_T_END
    nsteps, nrej = int(info[INFO_NSTEPS]), int(info[INFO_NREJECT])
    assert nrej >= 1 and nsteps >= 5  # the first step of 3.0 is far too large
    assert info[INFO_NFEV] == 1 + per_accepted * nsteps + per_rejected * nrej
    # the steps themselves are those of the oscillator x = cos t: at t = 5 the state is (cos 5, -sin 5)
    assert abs(W[K._Y, 0] - math.cos(5.0)) < 1e-7 and abs(W[K._Y, 1] + math.sin(5.0)) < 1e-7
