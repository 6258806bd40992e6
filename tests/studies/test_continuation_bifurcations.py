"""Bifurcations located on continued branches, in models whose bifurcation points are known in closed form.

``fold-flip`` (states s, y; no averaging data; section: the guard s = 1, coordinate y). From the guard
the reset gives s = 0, y+ = e^lam (y + mu - mu0 - c y^2); the flow s' = 1, y' = -lam y reaches s = 1
after time 1 with y = e^-lam y+, so the return map is exactly

    P(y; mu) = y + mu - mu0 - c y^2.

Fixed points: c y^2 = mu - mu0, i.e. y = +-sqrt((mu - mu0)/c) for mu >= mu0, with the multiplier
P'(y) = 1 - 2 c y. The two branches meet at the fold mu = mu0, y = 0, multiplier +1 (a saddle-node:
d^2P/dy^2 = -2c != 0, dP/dmu = 1 != 0). On y > 0 the multiplier 1 - 2 c y is 0 at y = 1/(2c),
mu = mu0 + 1/(4c), and -1 at y = 1/c, mu = mu0 + 1/c (period doubling: the second iterate's fixed
points bifurcate there; d/dmu of the multiplier is -c/(c y) != 0).

``rotor`` (states s, u, v; section s = 1, coordinates u, v): the same construction gives
P(z; r) = r Rot(theta) z + (b, 0), whose fixed point z = (I - r Rot(theta))^-1 (b, 0) exists for every r
(I - r Rot is invertible for theta not a multiple of 2 pi) and whose multipliers are r e^(+-i theta):
a complex pair crosses the unit circle at r = 1 with angle theta (Neimark-Sacker).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hybavg
from hybavg.continuation import continuation
from hybavg.model.files import loads

FOLD_FLIP = """
name = "fold-flip"
description = "P(y) = y + mu - mu0 - c y^2 on the guard s = 1: fold at mu = mu0, period doubling at mu = mu0 + 1/c"
[state]
names = ["s", "y"]
[parameters]
lam = 0.5
c = 0.5
mu0 = 0.3
mu = 1.0
[flow]
s = "1"
y = "-lam*y"
[[guards]]
name = "tick"
expr = "s - 1"
direction = "rising"
[guards.reset]
s = "0"
y = "exp(lam)*(y + mu - mu0 - c*y**2)"
"""



def fold_flip_model() -> hybavg.HybridSystem:
    return loads(FOLD_FLIP, source="<fold-flip test model>")


ROTOR = """
name = "rotor"
description = "P(z) = r Rot(theta) z + (b, 0) on the guard s = 1: Neimark-Sacker at r = 1"
[state]
names = ["s", "u", "v"]
[parameters]
lam = 0.5
theta = 0.7
b = 0.2
r = 0.5
[flow]
s = "1"
u = "-lam*u"
v = "-lam*v"
[[guards]]
name = "tick"
expr = "s - 1"
direction = "rising"
[guards.reset]
s = "0"
u = "exp(lam)*(r*(cos(theta)*u - sin(theta)*v) + b)"
v = "exp(lam)*r*(sin(theta)*u + cos(theta)*v)"
"""


@pytest.mark.parametrize(("c", "mu0"), [(0.5, 0.3), (0.25, -0.2)])
def test_fold_and_period_doubling_located_and_the_branch_turns(c: float, mu0: float) -> None:
    top = mu0 + 1 / c + 0.7                     # past the period doubling
    y_start = -math.sqrt((top - mu0) / c)       # on the branch y < 0, multiplier > 1
    br = continuation(fold_flip_model(), "mu", top, mu0 - 0.5, params={"c": c, "mu0": mu0},
                      guess=[y_start], section="tick")
    # the branch goes down in mu on y < 0, turns at the fold and comes back up on y > 0 to the start value
    assert br.coords == ("y",)
    assert br.stop_reason == f"reached start = {top:g} (mu = {top:g})"
    v, y = br.values, br.fixed_points[:, 0]
    k = int(np.argmin(v))
    assert 0 < k < len(br) - 1
    assert np.all(np.diff(v[:k + 1]) < 0) and np.all(np.diff(v[k:]) > 0)
    assert np.all(y[:k] < 0) and np.all(y[k + 1:] > 0)
    dp = np.array([q.tangent[-1] for q in br.points])
    assert np.all(dp[:k] < 0) and np.all(dp[k + 1:] > 0)
    for q in br.points:
        # accepted points: |P - y| <= tol and Newton's remaining correction <= 10 tol (tol = 1e-12)
        assert abs(c * q.fixed_point[0] ** 2 - (q.value - mu0)) <= 1e-10
        assert abs(q.eigenvalues[0].real - (1 - 2 * c * q.fixed_point[0])) <= 1e-9
    kinds = [s.kind for s in br.special_points]
    assert kinds == ["fold", "multiplier_zero", "period_doubling", "end"]
    fold, zero, pd, _ = br.special_points
    assert abs(fold.value - mu0) <= 1e-8 and abs(fold.point.fixed_point[0]) <= 1e-6
    assert abs(fold.point.eigenvalues[0] - 1) <= 1e-9 and "turns back" in fold.message
    assert abs(zero.value - (mu0 + 1 / (4 * c))) <= 1e-8
    assert abs(zero.point.fixed_point[0] - 1 / (2 * c)) <= 1e-8
    assert abs(pd.value - (mu0 + 1 / c)) <= 1e-8 and abs(pd.point.fixed_point[0] - 1 / c) <= 1e-8
    assert abs(pd.point.eigenvalues[0] + 1) <= 1e-9
    assert br.validity is None        # no averaging data, no prediction


def test_branch_towards_the_fold_comes_back_to_the_start_value() -> None:
    # from y > 0 at mu = 1 (multiplier 1 - 2 c y < 0) towards smaller mu: the multiplier's zero at
    # mu0 + 1/(4c) = 0.8, the fold at mu0 = 0.3 turns the branch, which never reaches stop = 0
    br = continuation(fold_flip_model(), "mu", 1.0, 0.0, guess=[math.sqrt(0.7 / 0.5)], section="tick")
    assert [s.kind for s in br.special_points] == ["multiplier_zero", "fold", "end"]
    assert abs(br.special_points[1].value - 0.3) <= 1e-8
    assert br.stop_reason == "reached start = 1 (mu = 1)"
    assert br.points[-1].fixed_point[0] == pytest.approx(-math.sqrt(0.7 / 0.5), abs=1e-10)


def test_neimark_sacker_located_with_its_angle() -> None:
    theta, b = 0.7, 0.2
    br = continuation(loads(ROTOR, source="<rotor test model>"), "r", 0.5, 1.5, guess=[0.1, 0.1], section="tick")
    assert br.coords == ("u", "v") and br.stop_reason == "reached stop = 1.5 (r = 1.5)"
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    for q in br.points:
        want = np.linalg.solve(np.eye(2) - q.value * rot, [b, 0.0])
        assert np.max(np.abs(q.fixed_point - want)) <= 1e-10
        lam = np.sort_complex(q.eigenvalues)
        assert np.max(np.abs(lam - q.value * np.exp(np.array([-1j, 1j]) * theta))) <= 1e-9
    assert [s.kind for s in br.special_points] == ["neimark_sacker", "end"]
    ns = br.special_points[0]
    assert abs(ns.value - 1.0) <= 1e-8
    assert np.max(np.abs(np.abs(ns.point.eigenvalues) - 1.0)) <= 1e-9
    assert "angle 0.7 rad" in ns.message


def test_parameter_derivative_has_the_stated_accuracy() -> None:
    # dP/dp is a central difference with h = 1e-4 max(1, |p|): error ~ h^2/6 |P_ppp| + 1e-12/h ~ 1e-8.
    # fold-flip: dP/dmu = 1; rotor: dP/dr = Rot(theta) z (both exact, P is linear in the parameter)
    from hybavg.continuation import _Family

    fam = _Family(hybavg.return_map(fold_flip_model(), section="tick"), "mu")
    for y, mu in ((-1.0, 1.0), (0.5, 2.0), (2.0, 30.0)):
        assert abs(fam.dP_dp(np.array([y]), mu)[0] - 1.0) <= 1e-8
    theta = 0.7
    fam = _Family(hybavg.return_map(loads(ROTOR), section="tick"), "r")
    z = np.array([0.3, -0.1])
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    assert np.max(np.abs(fam.dP_dp(z, 0.9) - rot @ z)) <= 1e-8


def test_plot_without_prediction_marks_the_bifurcations() -> None:
    import matplotlib.pyplot as plt

    br = continuation(fold_flip_model(), "mu", 3.0, 0.0, guess=[-math.sqrt(2.7 / 0.5)], section="tick")
    out = br.plot()
    try:
        assert "predicted_spectral_radius" not in out.lines and "predicted_fixed_point:y" not in out.lines
        marked = [k.split(":")[2] for k in out.lines if k.startswith("special:")]
        assert marked == ["fold", "multiplier_zero", "period_doubling"]
        x, y = out.lines["fixed_point:y"].get_data()
        assert np.array_equal(x, br.values) and np.array_equal(y, br.fixed_points[:, 0])
    finally:
        plt.close(out.figure)


@settings(max_examples=6)
@given(c=st.floats(0.2, 2.0), mu0=st.floats(-1.0, 1.0))
def test_fold_located_for_any_curvature_and_offset(c: float, mu0: float) -> None:
    # the fold of P(y) = y + mu - mu0 - c y^2 is at mu = mu0, y = 0 whatever c and mu0
    br = continuation(fold_flip_model(), "mu", mu0 + 0.5, mu0 - 0.5, params={"c": c, "mu0": mu0},
                      guess=[-math.sqrt(0.5 / c)], section="tick")
    folds = br.special("fold")
    assert len(folds) == 1 and abs(folds[0].value - mu0) <= 1e-8
    assert abs(folds[0].point.fixed_point[0]) <= 1e-6 and "turns back" in folds[0].message
    assert br.stop_reason == f"reached start = {mu0 + 0.5:g} (mu = {mu0 + 0.5:g})"
