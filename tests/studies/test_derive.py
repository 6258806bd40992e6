"""From the physical model to the averageable form: hybavg.derive (oscillator_form, fold_modes, check).

Expected results are derived here by hand, independently of the code (which pushes the flow forward
through the chart and never types the phase-amplitude equations in):

* Hopper stance, y = z0 - z: z'' = omega^2 (z0 - z) + eps (k/a - beta) zdot, so
  y'' + omega^2 y = -eps (k/a - beta) zdot, and with eq. (23) (vhEPcoords), zdot = -a omega cos psi,
  g = omega (k - a beta) cos psi. Then psi' = omega - eps g sin psi/(a omega) and
  a' = eps g cos psi/omega = eps (k - a beta) cos^2 psi = -eps v cos psi / omega with
  v = omega (a beta - k) cos psi: eq. (25) (vertHopVF) with its 1/omega (docs/paper-notes.md#1).
* Liftoff: zacc = omega^2 a sin psi + eps omega (a beta - k) cos psi = omega a cos psi gamma_h with
  gamma_h = omega tan psi - eps (k/a - beta) the printed guard (vertHopGuard).
* Ballistic flight from (z, zdot): z(t) = z + zdot t - g t^2/2 reaches z0 falling at
  t = (zdot + sqrt(zdot^2 + 2 g (z - z0)))/g, where zdot(t) = -sqrt(zdot^2 + 2 g (z - z0)); so
  a+ = |zdot(t)|/omega = sqrt(a^2 cos^2 psi - 2 g a sin psi/omega^2), psi+ = 0: eq. (30) (vertHopReset).
* The true multiplier at a* = k/beta: (1 - eps g beta^2/(k omega^3)) exp(-pi eps beta/(2 omega)).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

import hybavg
from hybavg.derive import Derivation, _event_root, derive, oscillator_form, parse_oscillator_spec
from hybavg.errors import DerivationError
from hybavg.model.files import builtin_text, loads
from hybavg.model.writer import dumps, same_system

OMEGA, K, BETA, G = 50.0, 0.4, 10.0, 9.81


def hopper_multiplier(eps: float) -> float:
    return (1 - eps * G * BETA**2 / (K * OMEGA**3)) * math.exp(-math.pi * eps * BETA / (2 * OMEGA))


def by_name(e: sp.Basic) -> sp.Basic:
    """The expression over plain symbols (name only), so different assumptions compare equal."""
    e = sp.sympify(e)
    return e.xreplace({s: sp.Symbol(s.name) for s in e.free_symbols})


def same(e1: sp.Basic, e2: sp.Basic, *, positive: tuple[str, ...] = ()) -> bool:
    d = by_name(e1) - by_name(e2)
    d = d.xreplace({sp.Symbol(n): sp.Symbol(n, positive=True) for n in positive})
    return bool(sp.simplify(d) == 0)


S = {n: sp.Symbol(n) for n in ("psi", "a", "omega", "k", "beta", "g", "eps", "z", "zdot", "z0", "r", "w",
                                "delta", "alpha")}


@pytest.fixture(scope="module")
def der() -> Derivation:
    return derive("hopper-physical", "stance", "z0 - z")


@pytest.fixture(scope="module")
def hopper() -> hybavg.HybridSystem:
    return hybavg.load_model("hopper")


# ------------------------------------------------------------------------------------- oscillator form
def test_hopper_chart_and_g(der):
    f = der.form
    assert f.states == ("psi", "a") and f.solved == ("z", "zdot") and f.convention == "sin"
    assert same(f.omega, S["omega"])
    # eq. (23) (vhEPcoords): a sin psi = z0 - z, a omega cos psi = -zdot
    assert same(f.chart["z"], S["z0"] - S["a"] * sp.sin(S["psi"]))
    assert same(f.chart["zdot"], -S["a"] * S["omega"] * sp.cos(S["psi"]))
    assert same(f.g, S["omega"] * (S["k"] - S["a"] * S["beta"]) * sp.cos(S["psi"]))
    # the inverse chart T(X(u)) = u on a > 0, psi in (-pi, pi)
    for psi, a in [(0.3, 0.04), (-2.0, 0.1), (3.0, 0.02)]:
        u = f.inverse_point(f.chart_point({"psi": psi, "a": a}))
        assert abs(u["psi"] - psi) < 1e-14 and abs(u["a"] - a) < 1e-15


def test_hopper_flow_equals_builtin_with_the_corrected_a_equation(der, hopper):
    flow = der.system.modes[0].flow
    want = hopper.flow_matrix()
    assert der.system.states == hopper.states
    assert same(flow[0], want[0], positive=("a",))
    assert same(flow[1], want[1], positive=("a",))
    # a' = -eps v cos(psi)/omega with v = omega (a beta - k) cos psi; the printed form lacks 1/omega
    v = S["omega"] * (S["a"] * S["beta"] - S["k"]) * sp.cos(S["psi"])
    assert same(flow[1], -S["eps"] * v * sp.cos(S["psi"]) / S["omega"])
    assert not same(flow[1], -S["eps"] * v * sp.cos(S["psi"]))
    # the closed-form identities of the chart (the code's own check, repeated here)
    psi_rate, a_rate = der.form.expected_flow()
    assert same(flow[0], psi_rate) and same(flow[1], a_rate)


def test_hopper_guard_same_zero_set_up_to_a_positive_factor(der, hopper):
    gd, gh = der.system.guards[0], hopper.guards[0]
    # gamma_d = omega a cos(psi) gamma_h; on the derived region -a omega cos(psi) > 0 the factor
    # c = -omega a cos(psi) is positive and -gamma_d = c gamma_h: the same zero set, and gamma_d falling
    # is gamma_h rising (the built-in's direction)
    c = -S["omega"] * S["a"] * sp.cos(S["psi"])
    assert same(-gd.expr, c * gh.expr, positive=("a",))
    assert gd.direction == "falling" and gh.direction == "rising"
    assert len(gd.where) == 1 and same(gd.where[0].lhs - gd.where[0].rhs, c)
    # the two regions agree on psi in (0, 2 pi) (cos psi < 0 <=> pi/2 < psi < 3 pi/2) and contain x*
    p = dict(hopper.params)
    for psi in np.linspace(0.01, 2 * math.pi - 0.01, 401):
        if abs(abs(psi - math.pi) - math.pi / 2) < 1e-9:
            continue
        vals = {**{hopper.symbol(n): v for n, v in p.items()}, hopper.symbol("psi"): psi, hopper.symbol("a"): 0.04}
        dvals = {der.system.symbol(n): vals[hopper.symbol(n)] for n in ("psi", "a", *p)}
        assert bool(gd.where[0].xreplace(dvals)) == all(bool(w.xreplace(vals)) for w in gh.where)
    # near the fixed point the guards vanish together: the derived one has no poles of tan
    fx = sp.lambdify([der.system.symbol("psi"), der.system.symbol("a")],
                     gd.expr.xreplace({der.system.symbol(n): v for n, v in p.items()}))
    for a in (0.03, 0.04, 0.05):
        psi_h = math.pi + math.atan(p["eps"] * (p["k"] / a - p["beta"]) / p["omega"])
        assert abs(fx(psi_h, a)) < 1e-12


def test_folded_reset_equals_vertHopReset(der, hopper):
    rd, rh = der.system.guards[0].reset, hopper.guards[0].reset
    assert rd[0] == 0 and rh[0] == 0
    assert same(rd[1], rh[1])
    assert der.method == "symbolic" and der.exit_guard == "liftoff" and der.entry_guard == "touchdown"
    # flight time at x* (psi = pi, a = k/beta): z = z0, zdot = omega a, so t = 2 omega a / g
    step = der.steps[0]
    assert step.mode == "flight" and step.method == "symbolic"
    tau = step.flight_time.xreplace({der.form.symbols["psi"]: sp.pi})
    assert same(tau, 2 * S["omega"] * S["a"] / S["g"], positive=("a", "omega", "g"))
    # the averaging data: x* = (pi, k/beta) found from the guard at eps = 0 and f_bar = 0
    fp = der.system.averaging.fixed_point
    assert fp["psi"] == sp.pi and same(fp["a"], S["k"] / S["beta"])


def test_analyze_derived_equals_builtin_hopper(der, hopper):
    rd, rh = hybavg.analyze(der.system), hybavg.analyze(hopper)
    assert rd.averageable and rh.averageable
    assert len(rd.averaged_field.expr) == 1
    assert same(rd.averaged_field.expr[0], rh.averaged_field.expr[0])
    assert same(rd.averaged_field.expr[0], (S["k"] - S["a"] * S["beta"]) / (2 * S["omega"]))
    for name in ("DRbar", "S0", "S1", "DPbar"):
        np.testing.assert_allclose(getattr(rd, name), getattr(rh, name), rtol=1e-12, atol=1e-15)
    for name in ("DRbar_expr", "S0_expr", "S1_expr"):
        assert same(getattr(rd, name)[0, 0], getattr(rh, name)[0, 0])
    np.testing.assert_allclose(rd.orthogonal_reset.W, rh.orthogonal_reset.W, rtol=1e-12)
    assert same(rd.orthogonal_reset.W_expr[0, 0], rh.orthogonal_reset.W_expr[0, 0])
    # W = S0^T S1 + x1* Df_bar = -g beta^2/(k omega^3) - pi beta/(2 omega)
    assert float(rd.orthogonal_reset.W[0, 0]) == pytest.approx(
        -G * BETA**2 / (K * OMEGA**3) - math.pi * BETA / (2 * OMEGA), rel=1e-12)
    assert rd.verdict == rh.verdict == "stable"


@pytest.mark.parametrize("eps", [2.0, 0.5])
def test_true_multiplier_derived_equals_physical_and_closed_form(der, eps):
    c = der.check(eps=eps)
    assert c.eps == eps
    assert c.derived_multipliers.shape == (1,) and c.original_multipliers.shape == (1,)
    assert abs(c.derived_multipliers[0] - hopper_multiplier(eps)) <= 1e-9
    assert abs(c.original_multipliers[0] - hopper_multiplier(eps)) <= 1e-9
    assert c.multiplier_gap <= 1e-9 and c.fixed_point_gap <= 1e-9 and c.agree
    assert abs(c.derived_fixed_point["a"] - K / BETA) <= 1e-12 and c.derived_fixed_point["psi"] == 0.0
    assert abs(c.original_fixed_point["zdot"] + OMEGA * K / BETA) <= 1e-10


def test_phase_convention_is_a_parameter(der):
    f = oscillator_form("hopper-physical", "stance", "z0 - z", convention="cos")
    # y = a cos psi, y' = -a omega sin psi: psi_cos = psi_sin - pi/2, same amplitude
    assert same(f.chart["z"], S["z0"] - S["a"] * sp.cos(S["psi"]))
    assert same(f.chart["zdot"], S["a"] * S["omega"] * sp.sin(S["psi"]))
    shifted = der.form.flow[1].xreplace({der.form.symbols["psi"]: der.form.symbols["psi"] + sp.pi / 2})
    assert same(f.flow[1], shifted, positive=("a",))
    d = derive("hopper-physical", "stance", "z0 - z", convention="cos")
    assert d.system.guards[0].reset[0] == -sp.pi / 2       # touchdown (y = 0, y' > 0) is psi = -pi/2
    assert d.system.averaging.fixed_point["psi"] == sp.pi / 2
    # the analysis does not depend on where psi = 0 is: the cycle runs over (-pi/2, pi/2]
    rc, rh = hybavg.analyze(d.system), hybavg.analyze("hopper")
    assert rc.averageable and rc.averaged_field.phase_shift == pytest.approx(-math.pi / 2, abs=1e-15)
    assert same(rc.averaged_field.expr[0], rh.averaged_field.expr[0])
    for name in ("DRbar", "S0", "S1", "DPbar"):
        np.testing.assert_allclose(getattr(rc, name), getattr(rh, name), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(rc.orthogonal_reset.W, rh.orthogonal_reset.W, rtol=1e-12)
    assert rc.verdict == rh.verdict


# ------------------------------------------------------------------------------------- root choice
@pytest.mark.parametrize(("h", "direction", "root"), [
    ((S["z"] - 1) * (S["z"] - 3), "rising", 3), ((S["z"] - 1) * (S["z"] - 3), "falling", 1),
    (-(S["z"] - 1) * (S["z"] - 3), "rising", 1), (-(S["z"] - 1) * (S["z"] - 3), "falling", 3),
    (2 * S["z"] - 4, "rising", 2),
])
def test_event_root_by_direction(h, direction, root):
    t = S["z"]
    got, slope = _event_root(h, t, direction)
    assert sp.simplify(got - root) == 0
    hdot = sp.diff(h, t).subs(t, got)
    assert sp.simplify(hdot - slope) == 0
    assert (hdot > 0) == (direction == "rising")


def test_event_root_declines_what_it_cannot_decide():
    t = S["z"]
    assert _event_root(t**2 - 1, t, "either") is None
    assert _event_root(t**3 - 1, t, "rising") is None
    assert _event_root(sp.exp(t) - 2, t, "rising") is None


# ------------------------------------------------------------------------------------- classical oscillators
def _oscillator(name, acc, params):
    return hybavg.hybrid_system(name=name, states=["x", "v"], params=params, flow={"x": "v", "v": acc})


def test_van_der_pol_matches_builtin_and_textbook():
    """x'' + x = eps (1 - x^2) x'. With x = r cos psi, x' = -r sin psi (Guckenheimer & Holmes 4.1):
    g = -(1 - r^2 cos^2 psi) r sin psi, r' = -eps g sin psi = eps r sin^2 psi (1 - r^2 cos^2 psi),
    averaged with <sin^2> = 1/2, <sin^2 cos^2> = 1/8: r' = eps (r/2 - r^3/8) = eps r (1 - r^2/4)/2."""
    system = _oscillator("vdp-xv", "-x + eps*(1 - x**2)*v", {"eps": 0.05})
    f = oscillator_form(system, coordinate="x", convention="cos", amplitude="r")
    builtin = hybavg.load_model("vanderpol")
    want = builtin.flow_matrix()
    assert same(f.flow[0], want[0], positive=("r",)) and same(f.flow[1], want[1], positive=("r",))
    avg = f.averaged()
    assert same(avg[1], S["eps"] * S["r"] * (1 - S["r"] ** 2 / 4) / 2)
    assert same(avg[0], 1)
    d = derive(system, coordinate="x", convention="cos", amplitude="r")
    assert d.method == "none" and d.system.averaging.fixed_point["r"] == 2
    rep = hybavg.analyze(d.system)
    assert same(rep.averaged_field.expr[0], S["r"] / 2 - S["r"] ** 3 / 8)
    assert float(rep.averaged_field.jacobian_at_fixed_point[0, 0]) == pytest.approx(-1.0, abs=1e-12)
    assert float(rep.DPbar[0, 0]) == pytest.approx(1 - 2 * math.pi * 0.05, abs=1e-12)
    assert rep.verdict == hybavg.analyze(builtin).verdict == "stable"


def test_rayleigh_textbook_average():
    """x'' + x = eps (x' - x'^3/3): g = -r sin psi + r^3 sin^3 psi/3 (cos convention), so
    r' = eps (r sin^2 psi - r^3 sin^4 psi/3), averaged (<sin^4> = 3/8): eps (r/2 - r^3/8), psi' = 1 + O(eps^2);
    limit cycle r* = 2, Df_bar(2) = -1."""
    system = _oscillator("rayleigh", "-x + eps*(v - v**3/3)", {"eps": 0.1})
    f = oscillator_form(system, coordinate="x", convention="cos", amplitude="r")
    avg = f.averaged()
    assert same(avg[0], 1) and same(avg[1], S["eps"] * (S["r"] / 2 - S["r"] ** 3 / 8))
    rep = hybavg.analyze(derive(system, coordinate="x", convention="cos", amplitude="r").system)
    assert float(rep.averaged_field.jacobian_at_fixed_point[0, 0]) == pytest.approx(-1.0, abs=1e-12)


@pytest.mark.parametrize("convention", ["cos", "sin"])
def test_damped_duffing_textbook_average(convention):
    """x'' + w^2 x = eps (-delta x' - alpha x^3). Cos convention: g = delta r w sin psi - alpha r^3 cos^3 psi,
    r' = -eps g sin psi / w -> -eps delta r/2 (<sin psi cos^3 psi> = 0), psi' = w - eps g cos psi/(r w) ->
    w + 3 eps alpha r^2/(8 w) (<cos^4> = 3/8): exponential decay and the backbone curve. The averages do
    not depend on where psi = 0 is (the sin convention shifts psi by pi/2). omega is read off the flow."""
    system = _oscillator("duffing", "-w**2*x + eps*(-delta*v - alpha*x**3)",
                         {"w": 2.0, "delta": 0.1, "alpha": 1.0, "eps": 0.01})
    f = oscillator_form(system, coordinate="x", convention=convention, amplitude="r")
    assert same(f.omega, S["w"])
    avg = f.averaged()
    assert same(avg[1], -S["eps"] * S["delta"] * S["r"] / 2)
    assert same(avg[0], S["w"] + 3 * S["eps"] * S["alpha"] * S["r"] ** 2 / (8 * S["w"]))
    with pytest.raises(DerivationError, match="solutions with r > 0"):
        derive(system, coordinate="x", convention=convention, amplitude="r")   # r' = -eps delta r/2: no r* > 0


# ------------------------------------------------------------------------------------- numeric folding
def _drag_model() -> hybavg.HybridSystem:
    text = builtin_text("hopper-physical").replace("z0 = 1.0", "z0 = 1.0\ndrag = 0.5")
    text = text.replace('zdot = "-g"', 'zdot = "-g - drag*zdot"').replace('name = "hopper-physical"',
                                                                           'name = "hopper-drag"')
    return loads(text, source="<hopper with linear drag>")


@pytest.fixture(scope="module")
def drag() -> Derivation:
    return derive(_drag_model(), "stance", "z0 - z")


@pytest.mark.parametrize("eps", [2.0, 0.5])
def test_linear_drag_folds_numerically_and_agrees(drag, eps):
    assert drag.method == "numeric" and any("does not terminate" in n for n in drag.notes)
    with pytest.raises(DerivationError, match="does not terminate"):
        derive(_drag_model(), "stance", "z0 - z", numeric=False)
    c = drag.check(eps=eps)
    assert c.multiplier_gap <= 1e-9 and c.fixed_point_gap <= 1e-9 and c.agree
    # drag changes the cycle: the multiplier is not the ballistic one (the test can fail)
    assert abs(c.derived_multipliers[0] - hopper_multiplier(eps)) > 1e-3


def test_numeric_fold_without_drag_gives_the_closed_form():
    """drag = 0 (a parameter, so still no closed form for SymPy): the numeric fold, the engine in the chart,
    against the closed-form multiplier of the ballistic hopper."""
    d0 = derive(_drag_model().with_params(drag=0.0), "stance", "z0 - z")
    assert d0.method == "numeric"
    for eps in (2.0, 0.5):
        c = d0.check(eps=eps)
        assert abs(c.derived_multipliers[0] - hopper_multiplier(eps)) <= 1e-9
        assert abs(c.derived_fixed_point["a"] - K / BETA) <= 1e-11 and c.agree


# ------------------------------------------------------------------------------------- errors
def test_bad_input_gives_derivation_errors():
    with pytest.raises(DerivationError, match="not y'' \\+ omega\\^2 y"):
        derive("hopper-physical", "flight", "z0 - z")
    with pytest.raises(DerivationError, match="does not depend on the states"):
        oscillator_form("hopper-physical", "stance", "z0")
    with pytest.raises(DerivationError, match="convention"):
        oscillator_form("hopper-physical", "stance", "z0 - z", convention="tan")
    with pytest.raises(DerivationError, match="name the oscillator mode"):
        oscillator_form("hopper-physical", None, "z0 - z")
    with pytest.raises(DerivationError, match="eps parameter 'mu'"):
        oscillator_form("hopper-physical", "stance", "z0 - z", eps="mu")
    with pytest.raises(DerivationError, match="already a parameter"):
        oscillator_form("hopper-physical", "stance", "z0 - z", amplitude="k")
    with pytest.raises(DerivationError, match="MODE:EXPR"):
        parse_oscillator_spec("stance:")
    with pytest.raises(hybavg.errors.ModeError):
        oscillator_form("hopper-physical", "swing", "z0 - z")
    with pytest.raises(hybavg.ModelSyntaxError):
        oscillator_form("hopper-physical", "stance", "__import__('os')")
    assert parse_oscillator_spec("stance: z0 - z") == ("stance", "z0 - z")
    assert parse_oscillator_spec("x") == (None, "x")


# ------------------------------------------------------------------------------------- model-file writer
@pytest.mark.parametrize("name", sorted(hybavg.builtin_models()))
def test_writer_round_trip_builtins(name):
    s = hybavg.load_model(name)
    text = dumps(s, comment="a comment\nsecond line")
    assert text.startswith("# a comment\n# second line\n")
    assert same_system(loads(text), s)
    assert not same_system(loads(text), s.with_params(**{next(iter(s.params)): 1.2345}))


def test_writer_round_trip_derived(der, drag, tmp_path):
    for d in (der, drag):
        path = tmp_path / f"{d.system.name}.toml"
        hybavg.model.writer.dump(d.system, path)
        back = hybavg.load_model(str(path))
        assert same_system(back, d.system)
    with pytest.raises(hybavg.errors.ModelFileError, match="cannot write"):
        hybavg.model.writer.dump(der.system, tmp_path / "missing-dir" / "x.toml")


# ------------------------------------------------------------------------------------- numeric folded reset
def _DRbar(system, DR, eps):
    """Eq. (4) (npDRgeneral) at x* = (pi, a*): DR_bar = pi_2 (D_2 R - (DR F)(D_2 gamma)/(D gamma . F)), with the
    stance flow F and the liftoff guard gamma of the derived model and a given DR."""
    s = system.with_params(eps=eps)
    vals = {s.symbol(p): v for p, v in s.params.items()}
    vals.update({s.symbol("psi"): math.pi, s.symbol("a"): K / BETA})
    F = np.array([float(f.xreplace(vals)) for f in s.modes[0].flow])
    gam = s.guards[0].expr
    Dg = np.array([float(sp.diff(gam, s.symbol(n)).xreplace(vals)) for n in ("psi", "a")])
    return DR[1, 1] - (DR @ F)[1] * Dg[1] / (Dg @ F)


def test_folded_reset_numeric_equals_symbolic_for_ballistic_flight(der):
    """The numeric flow-to-event map (variational equations + saltation) against the closed-form fold
    (eq. (30) (vertHopReset)) and its Jacobian by SymPy; and eq. (4) (npDRgeneral) with it gives the closed-form
    DR_bar(x2*) = 1 - eps g beta^2/(k omega^3)."""
    from hybavg.derive import folded_reset

    s = der.system
    R = sp.Matrix(s.guards[0].reset)
    for u in ({"psi": math.pi + 0.05, "a": 0.04}, {"psi": math.pi - 0.1, "a": 0.03}, {"psi": 3.0, "a": 0.06}):
        got = folded_reset(der, u)
        vals = {s.symbol(p): v for p, v in s.params.items()}
        vals.update({s.symbol(k): v for k, v in u.items()})
        want = [float(e.xreplace(vals)) for e in R]
        Jwant = np.array(R.jacobian(s.state_symbols).xreplace(vals).evalf(), dtype=float)
        assert abs(got.value["psi"]) <= 1e-12 and abs(got.value["a"] - want[1]) <= 1e-12
        assert np.abs(got.jacobian - Jwant).max() <= 1e-9
    for eps in (2.0, 0.5):
        xs = {"psi": math.pi, "a": K / BETA}
        DR = folded_reset(der, xs, params={"eps": eps}).jacobian
        assert abs(_DRbar(der.system, DR, eps) - (1 - eps * G * BETA**2 / (K * OMEGA**3))) <= 1e-9


def test_folded_reset_numeric_with_drag_matches_differences(drag):
    from hybavg.derive import folded_reset

    u = {"psi": math.pi + 0.02, "a": 0.04}
    r = folded_reset(drag, u)
    h = 1e-6
    fd = np.zeros((2, 2))
    for j, k in enumerate(("psi", "a")):
        up, um = dict(u), dict(u)
        up[k] += h
        um[k] -= h
        vp, vm = folded_reset(drag, up).value, folded_reset(drag, um).value
        fd[:, j] = [(vp[n] - vm[n]) / (2 * h) for n in ("psi", "a")]
    assert np.abs(r.jacobian - fd).max() <= 1e-6
    # drag takes energy: the amplitude at touchdown is below the ballistic one
    ball = folded_reset(derive(_drag_model().with_params(drag=0.0), "stance", "z0 - z"), u)
    assert r.value["a"] < ball.value["a"] - 1e-4 and r.flight_times[0] < ball.flight_times[0]


def test_compare_accepts_the_derived_model(der):
    """Thm. 1 on the derived model: the gap between true and predicted multipliers is O(eps^2), and the
    true multipliers are the built-in hopper's."""
    got = hybavg.compare(der.system, [0.01, 0.02, 0.05, 0.1])
    want = hybavg.compare("hopper", [0.01, 0.02, 0.05, 0.1])
    assert abs(got.slope - 2.0) < 0.1
    for t, e in zip(got.true_eigenvalues, got.eps, strict=True):
        assert abs(t[0] - hopper_multiplier(float(e))) <= 1e-9
    np.testing.assert_allclose(np.concatenate(got.predicted_eigenvalues),
                               np.concatenate(want.predicted_eigenvalues), rtol=1e-12)


def test_a_derivation_is_remembered_for_the_same_model_and_options() -> None:
    """Same structure, values, name and options: the same Derivation object (no SymPy work again);
    another parameter value, option or source: a new one, with that value."""
    a = derive("hopper-physical")
    assert derive("hopper-physical") is a
    assert derive(hybavg.load_model("hopper-physical")) is a
    b = derive(hybavg.load_model("hopper-physical", k=0.5))
    assert b is not a and b.system.params["k"] == 0.5 and a.system.params["k"] != 0.5
    c = derive("hopper-physical", "stance", "z0 - z", phase="phi")
    assert c is not a and "phi" in c.system.states
