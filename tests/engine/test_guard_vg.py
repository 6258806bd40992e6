"""``guard_vg`` (a guard's value and gradient from one call) gives the bits of ``guard`` and
``guard_grad``, ``flow_guard_vg`` (the flow of the guard's mode with them, the engine's call at every
step's end) the bits of ``flow`` too, and the descriptor holds their addresses."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from hybavg import load_model
from hybavg._codegen import compile_model
from hybavg._engine.contract import MD_FLOW_GUARD_VG, MD_GUARD_VG, MD_HEADER

from .test_codegen import MODELS

RNG = np.random.default_rng(20261222)
_DP = ctypes.POINTER(ctypes.c_double)
BUILTINS = ("bouncing-ball", "counterexample", "hopper", "hopper-physical", "vanderpol")


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_DP)


def _bits(a: np.ndarray) -> list[int]:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64).tolist()


def _check(c, pts: np.ndarray) -> None:
    gen = c.generated
    p = c.kernel_params(c.params_array())
    n = pts.shape[1]
    assert c.md[MD_GUARD_VG] == gen.guard_vg.address
    assert c.md[MD_FLOW_GUARD_VG] == gen.flow_guard_vg.address
    for x in pts:
        x = np.ascontiguousarray(x)
        for g in range(len(c.guard_names)):
            grad, grad_vg = np.full(n, np.nan), np.full(n, np.nan)
            v = gen.guard.ctypes(g, _ptr(x), _ptr(p))
            gen.guard_grad.ctypes(g, _ptr(x), _ptr(p), _ptr(grad))
            v_vg = gen.guard_vg.ctypes(g, _ptr(x), _ptr(p), _ptr(grad_vg))
            assert _bits(np.array([v_vg])) == _bits(np.array([v])), (g, x)
            assert _bits(grad_vg) == _bits(grad), (g, x)
            f, f_fvg, grad_fvg = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
            gen.flow.ctypes(int(c.md[MD_HEADER + g]), _ptr(x), _ptr(p), _ptr(f))
            v_fvg = gen.flow_guard_vg.ctypes(g, _ptr(x), _ptr(p), _ptr(f_fvg), _ptr(grad_fvg))
            assert _bits(f_fvg) == _bits(f), (g, x)
            assert _bits(np.array([v_fvg])) == _bits(np.array([v])), (g, x)
            assert _bits(grad_fvg) == _bits(grad), (g, x)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_guard_vg_and_flow_guard_vg_bit_for_bit(name: str) -> None:
    system, lo, hi = MODELS[name]()
    _check(compile_model(system), lo + (hi - lo) * RNG.random((200, len(system.states))))


@pytest.mark.parametrize("name", BUILTINS)
def test_guard_vg_of_the_builtins(name: str) -> None:
    system = load_model(name)
    n = len(system.states)
    # the built-ins' states are of order one; outside a function's domain both sides give the same nan
    _check(compile_model(system), RNG.uniform(-3.0, 3.0, (200, n)) + 0.5)
