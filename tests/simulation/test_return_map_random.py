"""Return-map Jacobians of random smooth averageable models (n = 1..4 slow states) against central
finite differences of the map, on both kinds of section and through a two-guard cycle.

One model structure per n; the samples vary only parameter values, so each n compiles once.
"""

from __future__ import annotations

import numpy as np
import pytest

from hybavg.model import Guard, hybrid_system
from hybavg.return_map import return_map


def family(n: int):
    """x1' = 1 + eps sum_i a_i sin(x1 + y_i),
    y_i' = eps (sum_j B_ij y_j + c_i cos(x1 + d_i y_i) + e_i y_i^2 sin x1);
    guard 'mid' x1 = L/2 (reset y_i -> y_i + eps q_i sin(y_i + x1), x1 kept), then guard 'hit'
    x1 = L + eps h sin(y_1) (reset x1 -> 0, y_i -> sum_j R_ij y_j + eps r_i sin y_i)."""
    ys = [f"y{i}" for i in range(1, n + 1)]
    params = {"eps": 0.3, "L": 1.0, "h": 0.0}
    for i in range(1, n + 1):
        params.update({f"a{i}": 0.0, f"c{i}": 0.0, f"d{i}": 0.0, f"e{i}": 0.0, f"q{i}": 0.0, f"r{i}": 0.0})
        for j in range(1, n + 1):
            params[f"B{i}{j}"] = 0.0
            params[f"R{i}{j}"] = 1.0 if i == j else 0.0
    flow = {"x1": "1 + eps*(" + " + ".join(f"a{i}*sin(x1 + y{i})" for i in range(1, n + 1)) + ")"}
    for i in range(1, n + 1):
        lin = " + ".join(f"B{i}{j}*y{j}" for j in range(1, n + 1))
        flow[f"y{i}"] = f"eps*({lin} + c{i}*cos(x1 + d{i}*y{i}) + e{i}*y{i}**2*sin(x1))"
    mid = {"x1": "x1", **{f"y{i}": f"y{i} + eps*q{i}*sin(y{i} + x1)" for i in range(1, n + 1)}}
    hit = {"x1": "0", **{f"y{i}": " + ".join(f"R{i}{j}*y{j}" for j in range(1, n + 1)) + f" + eps*r{i}*sin(y{i})"
                         for i in range(1, n + 1)}}
    return hybrid_system(
        name=f"random-{n}", states=["x1", *ys], params=params, flow=flow,
        guards=[Guard(name="mid", expr="x1 - L/2", direction="rising", reset=mid),
                Guard(name="hit", expr="x1 - L - eps*h*sin(y1)", direction="rising", reset=hit)],
        averaging={"phase": "x1", "slow": ys, "eps": "eps", "fixed_point": {"x1": "L", **dict.fromkeys(ys, "0")}})


COUNTEREXAMPLE = {"eps": 0.1, "L": 1.0, "B11": -1.0, "R11": 1.1}


def draw(n: int, rng: np.random.Generator) -> dict[str, float]:
    p = {"eps": rng.uniform(0.1, 0.5), "L": rng.uniform(1.0, 2.0), "h": rng.uniform(-0.5, 0.5)}
    for i in range(1, n + 1):
        p[f"a{i}"] = rng.uniform(-0.3, 0.3)
        for k in "cdeqr":
            p[f"{k}{i}"] = rng.uniform(-1.0, 1.0)
        for j in range(1, n + 1):
            p[f"B{i}{j}"] = rng.uniform(-1.0, 1.0)
            p[f"R{i}{j}"] = (1.0 if i == j else 0.0) + rng.uniform(-0.3, 0.3)
    return p


def central_differences(P, u: np.ndarray, h: float = 1e-5) -> np.ndarray:
    nc = len(u)
    J = np.empty((nc, nc))
    for k in range(nc):
        e = np.zeros(nc)
        e[k] = h
        J[:, k] = (P(u + e) - P(u - e)) / (2 * h)
    return J


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_jacobian_matches_central_differences(n):
    system = family(n)
    rng = np.random.default_rng(100 + n)
    for _sample in range(3):
        params = draw(n, rng)
        for section, on in ((None, None), ("hit", "guard"), ("mid", "guard")):
            P = return_map(system, section, on=on, params=params)
            assert P.dimension == n and P.coords == tuple(f"y{i}" for i in range(1, n + 1))
            u = rng.uniform(-0.5, 0.5, size=n)
            res = P.evaluate(u, jacobian=True)
            assert res.success and res.events == 2, (section, res.message)
            # P(u) does not depend on whether the Jacobian is wanted beyond the integration tolerance
            assert np.allclose(res.value, P(u), rtol=1e-11, atol=1e-13)
            fd = central_differences(P, u)
            scale = np.abs(res.jacobian).max()
            assert np.abs(res.jacobian - fd).max() <= 1e-6 * scale, (section, res.jacobian, fd)


def test_rank_counterexample_as_a_family_member():
    """The paper's Sec. V counterexample: F = (1, -eps x2), guard x1 = x1*, R = (0, x2 + eps x1* x2).

    In the family: a = c = e = q = r = h = 0, B = -1, L = x1*, R11 = 1 + eps x1* (the 'mid' guard's
    reset is then the identity, which leaves the map unchanged). x2(x1*) = x2 exp(-eps x1*), so the
    exact map is linear, P(x2) = (1 + eps x1*) exp(-eps x1*) x2, and the flow time is x1*."""
    system = family(1)
    for eps, x1s in ((0.1, 1.0), (0.5, 1.0), (0.4, 1.3)):
        P = return_map(system, params={"eps": eps, "L": x1s, "B11": -1.0, "R11": 1 + eps * x1s})
        slope = (1 + eps * x1s) * np.exp(-eps * x1s)
        for x2 in (-0.7, 0.0, 0.2, 1.5):
            assert abs(P.jacobian(x2)[0, 0] - slope) <= 1e-10
            assert abs(P(x2)[0] - slope * x2) <= 1e-10 * max(1.0, abs(x2))
        assert P.evaluate(0.3).flow_time == pytest.approx(x1s, rel=1e-12)
        fp = P.fixed_point(0.5)
        assert abs(fp.point[0]) <= 1e-12 and abs(fp.eigenvalues[0] - slope) <= 1e-10
