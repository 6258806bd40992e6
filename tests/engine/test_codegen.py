"""The compiled numeric form agrees with SymPy, its Jacobians with finite differences, and it is
loaded from the disk cache by a second process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import sympy as sp

from hybavg import Guard, HybridSystem, Mode, hybrid_system, load_model
from hybavg._codegen import compile_model, generate_source

from .._paths import SRC

RNG = np.random.default_rng(20261213)


# The guard the engine searches, where it is not the model's gamma: the pole-free multiple s P gamma
# (hybavg._pole_free), for the hopper's omega tan(psi) - eps (k/a - beta) on pi/2 < psi < 3 pi/2 (where
# cos psi < 0) -cos(psi) gamma.
ENGINE_GUARD_FACTOR = {("vertical-hopper", 0): lambda s: -sp.cos(s.symbol("psi"))}


def evaluate_symbolic(system: HybridSystem, what: str, index: int, x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Evaluate a model function with SymPy at 30 digits (the reference for the compiled code)."""
    subs = dict(zip(system.state_symbols, map(sp.Float, x), strict=True))
    subs.update(zip(system.param_symbols, map(sp.Float, p), strict=True))
    if what == "flow":
        exprs = list(system.modes[index].flow)
    elif what == "guard":
        factor = ENGINE_GUARD_FACTOR.get((system.name, index), lambda s: sp.Integer(1))
        exprs = [factor(system) * system.guards[index].expr]
    elif what == "reset":
        exprs = list(system.guards[index].reset)
    else:
        raise ValueError(what)
    return np.array([float(sp.N(system.expand(e).xreplace(subs), 30)) for e in exprs])


def hopper() -> tuple[HybridSystem, np.ndarray, np.ndarray]:
    # psi near the liftoff branch, where the reset (a square root) is real
    return load_model("hopper"), np.array([2.8, 0.01]), np.array([4.5, 0.09])


def kitchen_sink() -> tuple[HybridSystem, np.ndarray, np.ndarray]:
    """Every whitelisted function, two modes, several guards (domain: x, y in [0.2, 0.9])."""
    s = hybrid_system(
        name="sink", states=["x", "y"], params={"c": 1.3, "d": -0.4},
        definitions={"w": "sinh(x)*cosh(y) + tanh(x*y)"},
        modes=[
            Mode(name="one", flow={"x": "sin(x)*cos(y) - tan(x)/c + w", "y": "exp(-x*y)*log(1 + y) + sqrt(x)"},
                 guards=(Guard(name="g1", expr="asin(x) + acos(y) - atan(x/y)", direction="rising",
                               reset={"x": "abs(y - x) + 0.1", "y": "atan2(y, x)"}, where=["x > 0.1"],
                               target="two"),
                         Guard(name="g2", expr="x**3 - y**(3/2) + pi*d", direction="either",
                               reset={"x": "x", "y": "y/E"}))),
            Mode(name="two", flow={"x": "x**-2 + y**4/(1 + x**2)", "y": "c*x**0.7 - d/(y**3)"},
                 guards=(Guard(name="g3", expr="exp(x) - 2", direction="falling",
                               reset={"x": "x*y*c", "y": "1/(1 + exp(-y))"}, target="one"),)),
        ],
    )
    return s, np.array([0.2, 0.2]), np.array([0.9, 0.9])


def ball() -> tuple[HybridSystem, np.ndarray, np.ndarray]:
    return hybrid_system(
        name="ball", states=["h", "v"], params={"g": 9.81, "e": 0.8}, flow={"h": "v", "v": "-g"},
        guards=[Guard(name="impact", expr="h", direction="falling", reset={"h": "0", "v": "-e*v"})],
    ), np.array([-2.0, -20.0]), np.array([50.0, 20.0])


MODELS = {"hopper": hopper, "kitchen_sink": kitchen_sink, "ball": ball}


def _close(got: np.ndarray, want: np.ndarray, rel: float) -> bool:
    return bool(np.all(np.abs(got - want) <= rel * np.maximum(np.abs(want), 1e-3)))


@pytest.mark.parametrize("name", sorted(MODELS))
def test_compiled_matches_sympy(name: str) -> None:
    system, lo, hi = MODELS[name]()
    c = compile_model(system)
    m = c.functions
    p = c.params_array()
    n = len(system.states)
    out = np.empty(n)
    pts = lo + (hi - lo) * RNG.random((100, n))
    for x in pts:
        for i in range(len(system.modes)):
            m.flow(i, x, p, out)
            assert _close(out, evaluate_symbolic(system, "flow", i, x, p), 1e-12), (name, "flow", x)
        for g in range(len(system.guards)):
            assert _close(np.array([m.guard(g, x, p)]), evaluate_symbolic(system, "guard", g, x, p), 1e-12)
            m.reset(g, x, p, out)
            assert _close(out, evaluate_symbolic(system, "reset", g, x, p), 1e-12), (name, "reset", x)


def _fd_jacobian(fun, x: np.ndarray, m_out: int) -> np.ndarray:
    J = np.empty((m_out, x.size))
    for j in range(x.size):
        h = 1e-6 * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (fun(xp) - fun(xm)) / (2 * h)
    return J


@pytest.mark.parametrize("name", sorted(MODELS))
def test_compiled_jacobians_match_finite_differences(name: str) -> None:
    system, lo, hi = MODELS[name]()
    c = compile_model(system)
    m = c.functions
    p = c.params_array()
    n = len(system.states)
    J = np.empty((n, n))
    grad = np.empty(n)

    def vec(f, i):
        def call(x):
            out = np.empty(n)
            f(i, x, p, out)
            return out
        return call

    pts = lo + (hi - lo) * RNG.random((100, n))
    for x in pts:
        for i in range(len(system.modes)):
            m.flow_jac(i, x, p, J)
            assert _close(J, _fd_jacobian(vec(m.flow, i), x, n), 1e-6), (name, "flow_jac", x)
        for g in range(len(system.guards)):
            m.guard_grad(g, x, p, grad)
            fd = _fd_jacobian(lambda y, g=g: np.array([m.guard(g, y, p)]), x, 1)[0]
            assert _close(grad, fd, 1e-6), (name, "guard_grad", x)
            m.reset_jac(g, x, p, J)
            assert _close(J, _fd_jacobian(vec(m.reset, g), x, n), 1e-6), (name, "reset_jac", x)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_flow_var_is_flow_and_jacobian_times_columns(name: str) -> None:
    """flow_var(m, y, p, out, ncol): out[:N] = F(x) and the column blocks of DF(x) X, for every
    column count (the ball's DF has structural zeros, which the generator skips)."""
    system, lo, hi = MODELS[name]()
    c = compile_model(system)
    m = c.functions
    p = c.params_array()
    n = len(system.states)
    F = np.empty(n)
    J = np.empty((n, n))
    for x in lo + (hi - lo) * RNG.random((20, n)):
        for i in range(len(system.modes)):
            m.flow(i, x, p, F)
            m.flow_jac(i, x, p, J)
            for ncol in range(n + 1):
                X = RNG.standard_normal((n, ncol))
                y = np.concatenate([x, X.T.ravel()])  # column by column
                out = np.full(n * (1 + ncol), np.nan)
                m.flow_var(i, y, p, out, ncol)
                np.testing.assert_allclose(out[:n], F, rtol=1e-14, atol=1e-14)  # CSE grouping differs
                np.testing.assert_allclose(out[n:].reshape(ncol, n).T, J @ X, rtol=1e-13, atol=1e-13)


def test_metadata_and_regions() -> None:
    system, _, _ = kitchen_sink()
    c = compile_model(system)
    m = c.functions
    assert (m.N, m.NP, m.NG, m.NM) == (2, 2, 3, 2)
    assert list(m.GUARD_MODE) == [0, 0, 1]
    assert list(m.GUARD_TARGET) == [1, 0, 0]
    assert list(m.GUARD_DIRECTION) == [1, 0, -1]
    assert m.PHASE_INDEX == -1
    p = c.params_array()
    assert m.guard_active(0, np.array([0.5, 0.5]), p)
    assert not m.guard_active(0, np.array([0.05, 0.5]), p)
    assert m.guard_active(1, np.array([0.05, 0.5]), p)  # no region: always active
    h = compile_model(load_model("hopper"))
    ph = h.params_array()
    assert h.functions.PHASE_INDEX == 0
    assert h.functions.guard_active(0, np.array([3.0, 0.04]), ph)
    assert not h.functions.guard_active(0, np.array([0.2, 0.04]), ph)
    assert not h.functions.guard_active(0, np.array([4.8, 0.04]), ph)


def test_parameters_are_data_not_code() -> None:
    a = load_model("hopper")
    b = a.with_params(eps=0.1, omega=20.0)
    assert generate_source(a) == generate_source(b)
    ca, cb = compile_model(a), compile_model(b)
    assert ca.path == cb.path and ca.generated is cb.generated
    assert list(cb.params_array()) == [20.0, 0.4, 10.0, 9.81, 0.1]
    assert cb.params_array(k=1.0)[1] == 1.0


def test_second_process_loads_from_disk_cache(tmp_path) -> None:
    """The model's C functions are compiled by the first process and loaded by the second."""
    script = textwrap.dedent("""
        import json, numpy as np, hybavg
        from hybavg._codegen import compile_model
        c = compile_model(hybavg.load_model("hopper"))
        m = c.functions
        x = np.array([3.0, 0.04]); p = c.params_array(); out = np.empty(2); J = np.empty((2, 2))
        m.flow(0, x, p, out); m.flow_jac(0, x, p, J); m.guard(0, x, p); m.reset(0, x, p, out)
        hits = {n: getattr(c.generated, n).cache_hits for n in ("flow", "flow_jac", "guard", "reset")}
        print(json.dumps({"path": c.path, "hits": hits, "out": out.tolist()}))
    """)
    env = dict(os.environ, HYBAVG_CACHE_DIR=str(tmp_path))
    src = str(SRC)
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    first = json.loads(subprocess.run([sys.executable, "-c", script], env=env, check=True,
                                      capture_output=True, text=True).stdout)
    second = json.loads(subprocess.run([sys.executable, "-c", script], env=env, check=True,
                                       capture_output=True, text=True).stdout)
    assert first["path"] == second["path"] and first["path"].startswith(str(tmp_path.resolve()))
    assert all(h == 0 for h in first["hits"].values())
    assert all(h == 1 for h in second["hits"].values())
    assert first["out"] == second["out"]
