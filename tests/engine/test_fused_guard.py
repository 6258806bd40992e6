"""The step's end with `flow_guard_vg` (the flow and the mode's first guard in one model call) gives the
bits of the step's end without it (the flow, then `guard_vg` for every guard).

The same segments, from the same states, with the model's descriptor and with a copy whose
``flow_guard_vg`` slot is 0 (the engine then calls ``flow`` and ``guard_vg`` as before): every status,
count, time and state must agree to the last bit, in modes with one guard and with two (the
kitchen-sink model's mode "one": the first guard fused, the second from ``guard_vg``), with and
without samples, for DOP853 and RK45 (which never fuses).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybavg import load_model
from hybavg._codegen import compile_model
from hybavg._engine import kernels as K
from hybavg._engine.contract import (
    INFO_GUARD,
    INFO_NFEV,
    INFO_NREJECT,
    INFO_NSTEPS,
    INFO_T,
    MD_FLOW_GUARD_VG,
    METHOD_DOP853,
    METHOD_RK45,
)

from .test_codegen import MODELS

RNG = np.random.default_rng(20261222)


def _bits(a) -> list[int]:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64).tolist()


def _run(md, c, mode: int, x0: np.ndarray, method: int, cap: int) -> tuple:
    W, GW, gg, info = K.make_workspace(md, 0)
    W[K._Y, :] = x0
    out_t, out_y = np.zeros(cap), np.zeros((cap, len(x0)))
    code = K.segment(md, mode, 0.0, 10.0, c.kernel_params(c.params_array()), 1e-9, 1e-12, math.inf, 0.0, method, 0,
                     4, 5000, 2, W, GW, gg, info, out_t, out_y)
    counts = [info[k] for k in (INFO_T, INFO_NSTEPS, INFO_NREJECT, INFO_NFEV, INFO_GUARD)]
    return code, _bits(counts), _bits(W[K._Y, :len(x0)]), _bits(out_t), _bits(out_y)


BUILTINS = ("hopper-physical", "bouncing-ball", "vanderpol", "counterexample")


@pytest.mark.parametrize("name", sorted(MODELS) + list(BUILTINS))
def test_fused_step_end_is_bit_identical(name: str) -> None:
    if name in MODELS:
        system, lo, hi = MODELS[name]()
    else:
        system, lo, hi = load_model(name), np.full(2, -1.0), np.full(2, 1.0)
    c = compile_model(system)
    md = K.bind(c.md)
    assert md[MD_FLOW_GUARD_VG] != 0
    plain = md.copy()
    plain[MD_FLOW_GUARD_VG] = 0
    K.bind(plain)
    fired = 0
    for x0 in lo + (hi - lo) * RNG.random((12, len(lo))):
        for mode in range(len(c.mode_names)):
            for method in (METHOD_DOP853, METHOD_RK45):
                for cap in (0, 400):
                    fused = _run(md, c, mode, x0, method, cap)
                    assert fused == _run(plain, c, mode, x0, method, cap), (name, x0, mode, method, cap)
                    fired += fused[0] == K.SEG_EVENT
    assert fired > 0  # some segments end at a guard, so the fused values decided an event
