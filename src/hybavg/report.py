r"""A model's averaging analysis end to end, as files: ``report.md``, ``report.html``, ``report.json``
and figures (PNG and PDF), as ``hybavg report MODEL`` / ``hybavg hopper`` write them.

:func:`build_report` runs the stages (analysis, true return map, prediction against truth over eps,
the averaged system and, for the hopper of Sec. IV, the Fig. 3 experiment and the claims of
Sec. IV-C) and returns a :class:`ModelReport`; :func:`write_report` writes the files.

The hopper experiment (Sec. IV-C, Fig. 3). Two runs, from touchdown (psi = 0, z = z0,
zdot = -a0 omega by eq. (23) (vhEPcoords)) with a0 below and above a* = k/beta:

* the physical hopper (built-in ``hopper-physical``: stance and flight in (z, zdot)) gives z(t) and
  the wall clock with flight included;
* the phase-energy hopper (built-in ``hopper``, flight folded into the reset) gives a and psi in
  stance (flow) time;
* the averaged ODE a' = eps f_bar(a) (:func:`hybavg.averaged_system`) in phase time.

The energy coordinate a along the physical trajectory is a = sqrt((z0 - z)^2 + (zdot/omega)^2) in
stance (eq. (23) (vhEPcoords)); in flight it is the value the touchdown reset will give,
a = sqrt(zdot^2 + 2 g (z - z0))/omega (flight conserves zdot^2/2 + g z; at touchdown z = z0 and
a = |zdot|/omega), constant during the flight. The averaged ODE is held during flight (the flight
is folded into the reset; the averaged flow runs in phase time only).
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from .averaging import AveragingReport, Comparison, _jsonable, analyze, compare
from .errors import HybavgError, ParameterError
from .formatting import eig_text, format_comparison, format_report
from .model import HybridSystem

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

__all__ = ["Claim", "HopperExperiment", "ModelReport", "build_report", "figure_convergence", "figure_fig3",
           "figure_multipliers", "hopper_experiment", "is_paper_hopper", "write_report"]

DEFAULT_EPS = (0.01, 0.02, 0.05, 0.1)
HOPPER_PARAMS = ("omega", "k", "beta", "g", "eps")
FIGURE_DPI = 150      # the PNGs' resolution (PDFs are vector)
PNG_COMPRESS = 1      # zlib level of the PNGs: level 1 encodes several times faster than 6, files ~10% larger
#: Titles at a fixed height (matplotlib's default position, axes.titley = 1): with y given, matplotlib does not
#: lay out every tick label at each draw to place the title above them (no axis here has labels on top).
TITLE_Y = 1.0
A_BELOW, A_ABOVE = 0.75, 1.25          # Fig. 3's initial energies, as fractions of a* = k/beta
FIG3_HOPS = 8


# ====================================================================== results
@dataclass(frozen=True)
class Claim:
    """One claim of the paper set against what hybavg computes."""

    claim: str           # short name
    paper: str           # the paper's words
    hybavg: str          # hybavg's number(s)
    verdict: str         # 'agree' | 'disagree' | 'not reproducible'
    note: str            # one line: which reading, and why

    def to_dict(self) -> dict[str, str]:
        """JSON form: ``claim``, ``paper``, ``hybavg``, ``verdict``, ``note``."""
        return {"claim": self.claim, "paper": self.paper, "hybavg": self.hybavg, "verdict": self.verdict,
                "note": self.note}


@dataclass(frozen=True, eq=False)
class HopperRun:
    """One run of the Fig. 3 experiment from a0 (see the module docstring)."""

    a0: float
    t_phys: np.ndarray          # wall clock (physical hopper), all samples
    z: np.ndarray
    a_phys: np.ndarray          # energy coordinate along the physical trajectory
    flight: np.ndarray          # bool per sample: in flight
    event_times: np.ndarray     # liftoff and touchdown times
    flight_times: np.ndarray    # duration of each flight
    a_bar_wall: np.ndarray      # averaged ODE at the physical samples (held in flight)
    s_pe: np.ndarray            # cumulative phase of the phase-energy samples (j pi + psi)
    t_pe: np.ndarray            # their stance (flow) time
    a_pe: np.ndarray
    a_touchdown: np.ndarray     # a after each touchdown reset (the hybrid sampled once per cycle), a0 first
    a_bar_cycles: np.ndarray    # the averaged ODE once per cycle
    p_bar_cycles: np.ndarray    # iterates of P_bar = R_bar o Q_bar
    residual_mm: Mapping[str, float]   # max |a - a_bar| per time axis
    physical_vs_phase_energy: float    # max |a_touchdown(physical) - a_touchdown(phase-energy)|


@dataclass(frozen=True)
class HopperExperiment:
    """Fig. 3's runs and the numbers behind the claims of Sec. IV-C."""

    eps: float
    a_star: float
    runs: tuple[HopperRun, ...]
    offsets_mm: Mapping[str, float]     # readings of "the fixed point of the averaged system is 0.15 mm away"
    hops: int


@dataclass(frozen=True, eq=False)
class ModelReport:
    """Everything ``hybavg report`` writes (:func:`build_report`)."""

    system: HybridSystem
    analysis: AveragingReport
    comparison: Comparison | None
    fixed_point_true: Mapping[str, float] | None
    multiplier_true: np.ndarray | None
    flow_time: float | None
    fixed_point_averaged: Mapping[str, float] | None
    averaged_multiplier: np.ndarray | None
    claims: tuple[Claim, ...] = ()
    hopper: HopperExperiment | None = None
    notes: tuple[str, ...] = ()
    timings: Mapping[str, float] = field(default_factory=dict)

    @property
    def multiplier_predicted(self) -> np.ndarray | None:
        """Thm. 1's prediction at the model's eps (eigenvalues of DR_bar (I + eps x1* Df_bar))."""
        return self.analysis.predicted_eigenvalues

    @property
    def gap(self) -> float | None:
        """max |true - predicted multiplier| at the model's eps."""
        if self.multiplier_true is None or self.multiplier_predicted is None:
            return None
        from .averaging import _eig_distance

        return _eig_distance(self.multiplier_true, self.multiplier_predicted)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form (no NaN or infinity: those become null).

        Multipliers are lists of numbers, or of ``[re, im]`` pairs when complex. For the hopper,
        ``fixed_point_offset_mm`` is the offset between the section fixed points of the true map and
        of P_bar (every reading is in ``fixed_point_offsets_mm``), and ``max_residual_mm`` the largest
        |a - a_bar| on the wall clock over both Fig. 3 runs (every time axis in ``residuals_mm``).
        """
        a = self.analysis
        hop = self.hopper
        offsets = dict(hop.offsets_mm) if hop else {}
        residuals = {f"a0 = {r.a0 * 1e3:g} mm": dict(r.residual_mm) for r in hop.runs} if hop else {}
        max_res = max((r.residual_mm["wall clock"] for r in hop.runs), default=None) if hop else None
        out = {
            "model": a.model,
            "params": dict(a.params),
            "eps": a.eps,
            "verdict": a.verdict,
            "reason": a.reason,
            "averageable": a.averageable,
            "conditions": [c.to_dict() for c in a.conditions],
            "f_bar": None if a.averaged_field.expr is None else [sp.sstr(e) for e in a.averaged_field.expr],
            "DRbar": a.DRbar, "S0": a.S0, "S1": a.S1,
            "W": a.orthogonal_reset.W,
            "W_expr": a.orthogonal_reset.to_dict()["W_expr"],
            "fixed_point_true": None if self.fixed_point_true is None else dict(self.fixed_point_true),
            "fixed_point_averaged": None if self.fixed_point_averaged is None else dict(self.fixed_point_averaged),
            "fixed_point_offset_mm": offsets.get("section fixed points") if hop else (
                None if self.fixed_point_true is None or self.fixed_point_averaged is None else
                1e3 * max(abs(self.fixed_point_true[k] - self.fixed_point_averaged[k]) for k in self.fixed_point_true)),
            "fixed_point_offsets_mm": offsets,
            "multiplier_true": self.multiplier_true,
            "multiplier_predicted": self.multiplier_predicted,
            "multiplier_averaged_map": self.averaged_multiplier,
            "multiplier_gap": self.gap,
            "period": self.flow_time,
            "slope": None if self.comparison is None else self.comparison.slope,
            "comparison": None if self.comparison is None else self.comparison.to_dict(),
            "max_residual_mm": max_res,
            "residuals_mm": residuals,
            "claims": [c.to_dict() for c in self.claims],
            "notes": list(self.notes),
        }
        return _jsonable(out)  # type: ignore[no-any-return]


# ====================================================================== the hopper experiment
def is_paper_hopper(system: HybridSystem) -> bool:
    """True for the built-in phase-energy hopper of Sec. IV (by its name and parameters)."""
    return system.name == "vertical-hopper" and all(p in system.params for p in HOPPER_PARAMS)


def _physical_a(z: np.ndarray, zdot: np.ndarray, flight: np.ndarray, z0: float, omega: float, g: float
                ) -> np.ndarray:
    stance_a = np.sqrt((z0 - z) ** 2 + (zdot / omega) ** 2)                    # eq. (23) (vhEPcoords)
    flight_a = np.sqrt(np.maximum(zdot**2 + 2 * g * (z - z0), 0.0)) / omega    # touchdown value
    return np.where(flight, flight_a, stance_a)


def hopper_experiment(system: HybridSystem, *, hops: int = FIG3_HOPS, a0s: Sequence[float] | None = None,
                      report: AveragingReport | None = None) -> HopperExperiment:
    """Fig. 3 of the paper: the hopper from two initial energies, hybrid against averaged; and the
    readings of the fixed-point offset claim of Sec. IV-C.

    Parameters
    ----------
    system : HybridSystem
        The built-in ``hopper`` (with any parameter values).
    hops : int
        Number of hops per run.
    a0s : sequence of float, optional
        Initial energies (default: 0.75 a* and 1.25 a*).
    report : AveragingReport, optional
        :func:`hybavg.analyze`'s result for ``system``, if already computed.
    """
    from scipy.integrate import trapezoid

    from .averaged import averaged_system
    from .model.files import load_model
    from .return_map import return_map
    from .simulate import simulate

    p = dict(system.params)
    omega, k, beta, g, eps = (float(p[n]) for n in HOPPER_PARAMS)
    a_star = k / beta
    z0 = 1.0
    phys = load_model("hopper-physical").with_params(**{n: p[n] for n in HOPPER_PARAMS})
    avg = averaged_system(system, report=report)
    L = avg.phase_period
    runs = []
    for a0 in (a0s if a0s is not None else (A_BELOW * a_star, A_ABOVE * a_star)):
        tr = simulate(phys, {"z": z0, "zdot": -a0 * omega}, mode="stance", t_max=1e3, max_events=2 * hops,
                      rtol=1e-11, atol=1e-13, samples_per_step=16)
        pe = simulate(system, {"psi": 0.0, "a": a0}, t_max=1e3, max_events=hops, rtol=1e-11, atol=1e-13,
                      samples_per_step=16)
        if tr.n_events != 2 * hops or pe.n_events != hops:
            raise HybavgError(f"the hopper from a0 = {a0:g} did not complete {hops} hops ({tr.message}; {pe.message})")
        ode = avg.simulate([a0], cycles=hops, samples_per_cycle=64)
        pbar = avg.simulate([a0], cycles=hops, samples_per_cycle=2, resets=True)
        # --- physical run: wall clock, a along it, the averaged ODE held in flight
        t_parts, z_parts, zd_parts, fl_parts, s_parts = [], [], [], [], []
        flight_total = 0.0
        flights = []
        for seg in tr.segments:
            in_flight = seg.mode == "flight"
            if in_flight and len(seg.t):
                flights.append(float(seg.t[-1] - seg.t[0]))
            tau = seg.t - flight_total if not in_flight else np.full(len(seg.t), seg.t[0] - flight_total)
            if in_flight and len(seg.t):
                flight_total += float(seg.t[-1] - seg.t[0])
            t_parts.append(seg.t)
            z_parts.append(seg.x[:, 0])
            zd_parts.append(seg.x[:, 1])
            fl_parts.append(np.full(len(seg.t), in_flight))
            s_parts.append(np.clip(omega * tau, 0.0, hops * L))
        t_phys = np.concatenate(t_parts)
        zz = np.concatenate(z_parts)
        flight = np.concatenate(fl_parts)
        a_phys = _physical_a(zz, np.concatenate(zd_parts), flight, z0, omega, g)
        a_bar_wall = ode.at(np.concatenate(s_parts))[:, 0]
        # --- phase-energy run: phase time j pi + psi, stance time t
        s_pe_parts, t_pe_parts, a_pe_parts = [], [], []
        for j, seg in enumerate(tr_seg for tr_seg in pe.segments if len(tr_seg.t)):
            s_pe_parts.append(j * L + seg.x[:, 0])
            t_pe_parts.append(seg.t)
            a_pe_parts.append(seg.x[:, 1])
        s_pe = np.concatenate(s_pe_parts)
        t_pe = np.concatenate(t_pe_parts)
        a_pe = np.concatenate(a_pe_parts)
        keep = s_pe <= hops * L                                   # the last liftoff may overshoot x1*
        a_td = np.array([a0] + [e.x_plus[1] for e in pe.events])
        td_phys = np.array([a0] + [-e.x_minus[1] / omega for e in tr.events if e.mode_to == "stance"])
        res = {
            "phase time": 1e3 * float(np.max(np.abs(a_pe[keep] - ode.at(s_pe[keep])[:, 0]))),
            "stance time": 1e3 * float(np.max(np.abs(a_pe - ode.at(np.clip(omega * t_pe, 0, hops * L))[:, 0]))),
            "wall clock": 1e3 * float(np.max(np.abs(a_phys - a_bar_wall))),
            "once per cycle (averaged ODE)": 1e3 * float(np.max(np.abs(a_td - ode.cycle_x2[:, 0]))),
            "once per cycle (P_bar = R_bar o Q_bar)": 1e3 * float(np.max(np.abs(a_td - pbar.cycle_x2[:, 0]))),
        }
        runs.append(HopperRun(
            a0=float(a0), t_phys=t_phys, z=zz, a_phys=a_phys, flight=flight, event_times=tr.event_times,
            flight_times=np.array(flights), a_bar_wall=a_bar_wall, s_pe=s_pe, t_pe=t_pe, a_pe=a_pe,
            a_touchdown=a_td, a_bar_cycles=ode.cycle_x2[:, 0].copy(), p_bar_cycles=pbar.cycle_x2[:, 0].copy(),
            residual_mm=res, physical_vs_phase_energy=float(np.max(np.abs(td_phys - a_td)))))
    # --- readings of "the fixed point of the averaged system is about 0.15 mm away from the original's"
    fp = return_map(system).fixed_point(guess=[a_star])
    a_true = float(fp.point[0])
    offsets: dict[str, float] = {"section fixed points": 1e3 * abs(a_true - float(avg.fixed_point()[0]))}
    one = simulate(system, {"psi": 0.0, "a": a_true}, t_max=1e3, max_events=1, rtol=1e-12, atol=1e-14,
                   samples_per_step=32)
    seg = one.segments[0]
    psi, a = seg.x[:, 0], seg.x[:, 1]
    offsets["orbit average in phase time"] = 1e3 * abs(float(trapezoid(a, psi) / (psi[-1] - psi[0])) - a_star)
    offsets["orbit average in stance time"] = 1e3 * abs(float(trapezoid(a, seg.t) / (seg.t[-1] - seg.t[0]))
                                                        - a_star)
    po = simulate(phys, {"z": z0, "zdot": -a_true * omega}, mode="stance", t_max=1e3, max_events=2, rtol=1e-12,
                  atol=1e-14, samples_per_step=32)
    tt = np.concatenate([s.t for s in po.segments if len(s.t) > 1])
    zz = np.concatenate([s.x[:, 0] for s in po.segments if len(s.t) > 1])
    zd = np.concatenate([s.x[:, 1] for s in po.segments if len(s.t) > 1])
    fl = np.concatenate([np.full(len(s.t), s.mode == "flight") for s in po.segments if len(s.t) > 1])
    a_energy = _physical_a(zz, zd, fl, z0, omega, g)
    a_formula = np.sqrt((z0 - zz) ** 2 + (zd / omega) ** 2)
    span = tt[-1] - tt[0]
    offsets["wall-clock orbit average, flight a = touchdown value"] = 1e3 * abs(
        float(trapezoid(a_energy, tt) / span) - a_star)
    offsets["wall-clock orbit average, flight a = sqrt((z0-z)^2+(zdot/omega)^2)"] = 1e3 * abs(
        float(trapezoid(a_formula, tt) / span) - a_star)
    offsets["end of the Fig. 3 runs, |a - a*| at the last touchdown"] = 1e3 * max(
        abs(float(r.a_touchdown[-1]) - a_star) for r in runs)
    return HopperExperiment(eps=eps, a_star=a_star, runs=tuple(runs), offsets_mm=offsets, hops=hops)


def _agree(ok: bool) -> str:
    return "agree" if ok else "disagree"


def hopper_claims(system: HybridSystem, rep: AveragingReport, exp: HopperExperiment,
                  fixed_point_true: float, multiplier_true: complex) -> tuple[Claim, ...]:
    """The claims of Sec. IV, each with the paper's words, hybavg's number and a verdict.

    Ambiguous claims are computed in every reasonable reading, one row each; none is chosen because
    it agrees. Nothing in the model is adjusted to match a claim.
    """
    p = dict(system.params)
    omega, k, beta, g, eps = (float(p[n]) for n in HOPPER_PARAMS)
    a_star = k / beta
    out: list[Claim] = []
    first = [c for c in rep.conditions if c.id in ("i", "ii", "iii", "iv", "v_a", "v_b")]
    bad = [c.id for c in first if c.status != "pass"]
    out.append(Claim("Def. 1 (i)-(v) hold", "the system H = (X, F, G, R, x*) satisfies conditions (i)-(v) from "
                     "Def. 1", ", ".join(f"({c.id.replace('_', ')(')}) {c.status}" for c in first),
                     _agree(not bad), "hybavg checks each condition at the model's parameters (eps = "
                     f"{eps:g}); a' corrected by the factor 1/omega (docs/paper-notes.md 1)"))
    fb = rep.averaged_field.expr
    a_s = system.symbol("a")
    want_f = (system.symbol("k") - a_s * system.symbol("beta")) / (2 * system.symbol("omega"))
    same_f = fb is not None and sp.simplify(sp.sympify(fb[0]) - want_f) == 0
    out.append(Claim("averaged field", "f_bar(a) = (k - a beta)/(2 omega), eq. (28) (vertHopAvgVF)",
                     f"f_bar = {sp.sstr(fb[0]) if fb else 'n/a'} ({rep.averaged_field.method})", _agree(same_f),
                     "with the corrected a-equation; with the printed one (no 1/omega) the average would be "
                     "omega times larger"))
    dr_want = 1 - eps * g * beta**2 / (k * omega**3)
    dr = float(np.atleast_2d(rep.DRbar)[0, 0])
    out.append(Claim("DR_bar", "DR_bar = 1 - eps g beta^2/(k omega^3), eq. (32) (vhResetFFT)",
                     f"DR_bar(x2*) = {sp.sstr(rep.DRbar_expr[0, 0]) if rep.DRbar_expr is not None else ''} = "
                     f"{dr:.10g} (formula: {dr_want:.10g})", _agree(abs(dr - dr_want) <= 1e-9),
                     "eq. (4) (npDRgeneral) with the variable flow time; exact in eps at x*"))
    s0 = float(np.atleast_2d(rep.S0)[0, 0])
    out.append(Claim("S0 orthogonal", "S0 = 1 satisfies the orthogonality condition", f"S0 = {s0:.12g}",
                     _agree(abs(s0 - 1) <= 1e-12 and rep.orthogonal_reset.applies), "Def. 'orthogonal reset'"))
    W = rep.orthogonal_reset.W
    w = float(np.atleast_2d(W)[0, 0]) if W is not None else math.nan
    w_want = -g * beta**2 / (k * omega**3) - beta * math.pi / (2 * omega)
    out.append(Claim("W < 0", "W := S1 + pi Df_bar = -g beta^2/(k omega^3) - beta pi/(2 omega) < 0",
                     f"W = {w:.8g} (formula: {w_want:.8g}); Def. 1(vi)(c) {rep.condition('vi_c').status}",
                     _agree(w < 0 and abs(w - w_want) <= 1e-9), "Cor. 1's W = S0^T S1 + x1* Df_bar, "
                     "the same as the printed form here because S0 = 1"))
    stable = abs(multiplier_true) < 1
    out.append(Claim("stable fixed point eps-close to x*",
                     "the vertical hopper has a stable fixed point that is eps-close to (pi, k/beta)",
                     f"true return map: a = {fixed_point_true:.12g} (k/beta = {a_star:g}), multiplier "
                     f"{eig_text([multiplier_true])} at eps = {eps:g}; verdict {rep.verdict}",
                     _agree(stable and abs(fixed_point_true - a_star) <= 1e-9 * max(1.0, a_star) + 1e-12
                            and rep.verdict == "stable"),
                     "the fixed point is exactly k/beta (at a = k/beta the stance keeps a constant and "
                     "liftoff is at psi = pi, where the reset is the identity)"))
    # --- the 0.15 mm claim, one row per reading
    target = 0.15
    for reading, val in exp.offsets_mm.items():
        verdict = "agree" if 0.5 * target <= val <= 2 * target else "disagree"
        note = "agree means within a factor 2 of 0.15 mm"
        if reading.startswith("end of the Fig. 3"):
            verdict = "not reproducible"
            note = ("depends on the initial energies and the duration, which the paper does not give (here a0 = "
                    + ", ".join(f"{r.a0 * 1e3:g} mm" for r in exp.runs) + f", {exp.hops} hops)")
        out.append(Claim(f"fixed point offset: {reading}",
                         "the fixed point of the averaged system is approximately 0.15 mm away from the original "
                         "system's fixed point", f"{val:.4g} mm", verdict, note))
    # --- the residual claim, one row per time axis (the largest over the two runs)
    for axis in exp.runs[0].residual_mm:
        val = max(r.residual_mm[axis] for r in exp.runs)
        out.append(Claim(f"residual an order of magnitude below a*: {axis}",
                         "the residual error between trajectories of the averaged and original systems is an "
                         "order of magnitude smaller than a* = k/beta = 0.04 m",
                         f"max |a - a_bar| = {val:.4g} mm over {exp.hops} hops from a0 = "
                         + ", ".join(f"{r.a0 * 1e3:g}" for r in exp.runs) + " mm (a* = "
                         f"{a_star * 1e3:g} mm)", _agree(val <= 0.1 * a_star * 1e3),
                         "agree means at most a*/10 = " + f"{a_star * 1e2:g} mm"))
    return tuple(out)


# ====================================================================== building
def _compile_models(system: HybridSystem) -> None:
    """Compile (or load) the functions of every model the report integrates, before anything needs
    the engine: while the engine's first compile runs in another process (``hybavg report``), these
    compiles overlap it instead of following it. Each is kept for the process (by content)."""
    from ._codegen import compile_model
    from .model.files import load_model

    compile_model(system)
    if is_paper_hopper(system):
        compile_model(load_model("hopper-physical"))


def build_report(model: HybridSystem | str, *, eps_values: Sequence[float] | None = None,
                 params: Mapping[str, float] | None = None,
                 progress: Callable[[str], None] | None = None) -> ModelReport:
    """Run every stage of the report for ``model`` and collect the results.

    Parameters
    ----------
    model : HybridSystem or str
        A model with averaging data (built-in name, model-file path or a system).
    eps_values : sequence of float, optional
        The eps values of the prediction-against-truth study (default 0.01, 0.02, 0.05, 0.1).
    params : mapping, optional
        Parameter overrides.
    progress : callable, optional
        Called with one line per stage (the CLI prints them on stderr).

    Returns
    -------
    ModelReport
    """
    from .averaged import averaged_system
    from .averaging import _prepare, _true_fixed_point, _x2_star

    say = progress or (lambda _msg: None)
    system = _prepare(model, None)
    if params:
        system = system.with_params(**dict(params))
    eps_list = list(DEFAULT_EPS if eps_values is None else eps_values)
    timings: dict[str, float] = {}
    notes: list[str] = []

    def stage(name: str) -> float:
        say(f"hybavg report: {name} ...")
        return time.perf_counter()

    t0 = stage("the models' compiled functions")
    _compile_models(system)
    timings["model functions"] = time.perf_counter() - t0
    t0 = stage(f"Def. 1, f_bar, DR_bar, Thm. 1 and Cor. 1 for {system.name}")
    rep = analyze(system)
    timings["analysis"] = time.perf_counter() - t0
    t0 = stage("true return map: fixed point and multipliers")
    fp_true = mult = None
    period = None
    assert system.averaging is not None
    try:
        x2f, J, method = _true_fixed_point(system, _x2_star(system))
        fp_true = {s: float(v) for s, v in zip(system.averaging.slow, x2f, strict=True)}
        mult = np.linalg.eigvals(np.atleast_2d(J))
        if method == "hybavg.return_map" and len(system.modes) == 1:
            from .return_map import return_map

            period = float(return_map(system).fixed_point(guess=x2f).flow_time)
    except HybavgError as exc:
        notes.append(f"true return map not evaluated: {exc}")
    timings["true map"] = time.perf_counter() - t0
    t0 = stage("prediction against the true map over eps = " + ", ".join(f"{e:g}" for e in eps_list))
    cmp = None
    try:
        cmp = _comparison(system, rep, eps_list)
    except HybavgError as exc:
        notes.append(f"comparison over eps not computed: {exc}")
    timings["comparison"] = time.perf_counter() - t0
    fp_avg = avg_mult = None
    if len(system.modes) == 1 and rep.averaged_field.phase_rate is not None:
        t0 = stage("averaged system: P_bar = R_bar o Q_bar and DP_bar")
        try:
            avg = averaged_system(system, report=rep)
            fp_avg = {s: float(v) for s, v in zip(avg.slow, avg.fixed_point(), strict=True)}
            avg_mult = avg.multipliers()
        except HybavgError as exc:
            notes.append(f"averaged system not built: {exc}")
        timings["averaged system"] = time.perf_counter() - t0
    else:
        notes.append("averaged system not built: it is built for a single mode with a computable f_bar")
    claims: tuple[Claim, ...] = ()
    hop = None
    if is_paper_hopper(system) and fp_true is not None and mult is not None:
        t0 = stage(f"Fig. 3: hopper-physical and the averaged ODE over {FIG3_HOPS} hops from two energies")
        hop = hopper_experiment(system, report=rep)
        timings["hopper experiment"] = time.perf_counter() - t0
        t0 = stage("claims of Sec. IV-C")
        claims = hopper_claims(system, rep, hop, fp_true["a"], complex(mult[0]))
        timings["claims"] = time.perf_counter() - t0
    return ModelReport(system=system, analysis=rep, comparison=cmp, fixed_point_true=fp_true, multiplier_true=mult,
                       flow_time=period, fixed_point_averaged=fp_avg, averaged_multiplier=avg_mult, claims=claims,
                       hopper=hop, notes=tuple(notes), timings=timings)


def _comparison(system: HybridSystem, rep: AveragingReport, eps_list: Sequence[float]) -> Comparison:
    """:func:`hybavg.compare` over ``eps_list``, with the same numbers, but one analysis instead of one per eps.

    compare() runs the analysis at every eps for Thm. 1's eigenvalues; its closed forms in the parameters
    (DR_bar, Df_bar, S0, S1; the continuation's prediction, checked there against ``rep`` at the model's
    eps) give them at any eps. Def. 1's verdict and averageability come, as in compare(), from the
    analysis at the smallest eps (``rep`` itself when that is the model's eps). Without closed forms,
    or for several modes, this is compare() itself. The slope is the least-squares slope of log error
    on log eps, computed as compare() computes it (without importing scipy.stats).
    """
    from .averaging import _eig_distance, _true_fixed_point, _x2_star
    from .continuation import _Prediction

    eps_arr = np.asarray([float(e) for e in eps_list], dtype=float)
    pred = _Prediction(system, report=rep) if len(system.modes) == 1 and rep.predicted_eigenvalues is not None \
        else None
    if pred is None or pred._fast is None or eps_arr.size == 0 or not np.all(np.isfinite(eps_arr)) \
            or np.any(eps_arr <= 0):
        return compare(system, eps_list)
    assert system.averaging is not None
    eps_name = system.averaging.eps
    e_min = float(np.min(eps_arr))
    first = rep if e_min == rep.eps else analyze(system, eps=e_min)
    trues, preds, fps, errs = [], [], [], []
    method = ""
    for e in eps_arr:
        sys_e = system.with_params(**{eps_name: float(e)})
        p = (np.asarray(rep.predicted_eigenvalues) if float(e) == rep.eps else pred.at(sys_e.params)[0])
        assert p is not None
        x2f, J, method = _true_fixed_point(sys_e, _x2_star(sys_e))
        t = np.linalg.eigvals(np.atleast_2d(J))
        trues.append(t)
        preds.append(p)
        fps.append(np.asarray(x2f, dtype=float))
        errs.append(_eig_distance(t, p))
    err = np.array(errs)
    good = (err > 0) & np.isfinite(err)
    slope = None
    if np.unique(eps_arr[good]).size >= 2:      # as in compare(): a line needs two distinct eps
        x, y = np.log(eps_arr[good]), np.log(err[good])
        xc = x - x.mean()
        slope = float(xc @ (y - y.mean()) / (xc @ xc))
    return Comparison(model=system.name, eps=eps_arr, true_eigenvalues=tuple(trues),
                      predicted_eigenvalues=tuple(preds), error=err, slope=slope, true_fixed_points=tuple(fps),
                      method=method, averageable=first.averageable, verdict=first.verdict)


# ====================================================================== figures
def _failure_note(rep: AveragingReport) -> str | None:
    failed = [c.id.replace("_", ")(") for c in rep.conditions if c.status == "fail"]
    if failed:
        return ("Def. 1 fails: (" + "), (".join(failed) + ") -- Thm. 1 does not apply; the prediction carries "
                "no guarantee")
    unknown = [c.id.replace("_", ")(") for c in rep.conditions if c.status == "unknown"]
    if unknown:
        return "Def. 1 not fully checked: (" + "), (".join(unknown) + ") unknown"
    return None


def _stamp(fig: Figure, rep: AveragingReport) -> None:
    note = _failure_note(rep)
    if note:
        fig.text(0.5, 0.995, note, ha="center", va="top", color="#b00000", fontsize=8, wrap=True)


def warm_figures() -> None:
    """Do matplotlib's one-time work (its imports, the font cache, the fonts and the mathtext parser
    loaded by the first drawing, the PNG and PDF writers) now, on a figure that is thrown away: a
    caller that waits for something else meanwhile (the engine's first compile) takes it off the
    time to its first report."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2.0, 1.5))
    ax = fig.subplots()
    ax.loglog([1e-2, 1e-1], [1e-4, 1e-2], "o-", label=r"$\varepsilon^2$")
    ax.set_title("warm-up")
    ax.set_xlabel(r"$\varepsilon$")
    ax.legend(fontsize="small")
    for fmt in ("png", "pdf"):
        fig.savefig(io.BytesIO(), format=fmt, dpi=FIGURE_DPI)


def figure_convergence(cmp: Comparison, rep: AveragingReport) -> Figure:
    """|true - predicted eigenvalue| against eps (log-log) with a slope-2 guide and the fitted slope."""
    from matplotlib.figure import Figure

    from .averaging import plot_comparison

    fig = Figure(figsize=(5.5, 4.2))
    ax = fig.subplots()
    plot_comparison(cmp, ax=ax, label=r"$\max|\lambda_{true}-\lambda_{pred}|$ (Thm. 1)")
    slope = "n/a" if cmp.slope is None else f"{cmp.slope:.3f}"
    ax.set_title(f"{cmp.model}: fitted slope {slope} (theory: 2)", y=TITLE_Y)
    ax.set_xlabel(r"$\varepsilon$ (dimensionless)")
    ax.set_ylabel(r"eigenvalue error (dimensionless)")
    _stamp(fig, rep)
    fig.subplots_adjust(left=0.16, right=0.97, bottom=0.13, top=0.86)
    return fig


def figure_multipliers(cmp: Comparison, rep: AveragingReport, true_at_model: np.ndarray | None = None) -> Figure:
    """True and predicted multipliers against eps (moduli), and in the complex plane with the unit circle;
    ``true_at_model`` adds the true and predicted multipliers at the model's own eps (``rep.eps``)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 4.2))
    ax1, ax2 = fig.subplots(1, 2)
    eps = cmp.eps
    n = max(len(v) for v in cmp.true_eigenvalues)
    for i in range(n):
        tm = [abs(v[i]) if i < len(v) else math.nan for v in cmp.true_eigenvalues]
        pm = [abs(v[i]) if i < len(v) else math.nan for v in cmp.predicted_eigenvalues]
        sfx = f" {i + 1}" if n > 1 else ""
        ax1.semilogx(eps, tm, "o-", color="C0", label=f"true multiplier{sfx}" if i == 0 or n > 1 else None)
        ax1.semilogx(eps, pm, "x--", color="C1", label=f"predicted (Thm. 1){sfx}" if i == 0 or n > 1 else None)
    ax1.axhline(1.0, color="gray", lw=0.8, ls=":", label="|multiplier| = 1")
    ax1.set(xlabel=r"$\varepsilon$ (dimensionless)", ylabel="|multiplier| (dimensionless)")
    ax1.set_title("multipliers against eps", y=TITLE_Y)
    ax1.legend(fontsize="small")
    th = np.linspace(0, 2 * np.pi, 400)
    ax2.plot(np.cos(th), np.sin(th), color="gray", lw=0.8, label="unit circle")
    tv = np.concatenate(cmp.true_eigenvalues)
    pv = np.concatenate(cmp.predicted_eigenvalues)
    ax2.plot(tv.real, tv.imag, "o", color="C0", ls="none", label="true multipliers")
    ax2.plot(pv.real, pv.imag, "x", color="C1", ls="none", label="predicted (Thm. 1)")
    if true_at_model is not None and rep.predicted_eigenvalues is not None:
        tz = np.asarray(true_at_model, dtype=complex)
        pz = np.asarray(rep.predicted_eigenvalues, dtype=complex)
        ax2.plot(tz.real, tz.imag, "s", color="C2", ls="none", fillstyle="none",
                 label=f"true at the model's eps = {rep.eps:g}")
        ax2.plot(pz.real, pz.imag, "+", color="C3", ls="none", markersize=9,
                 label=f"predicted at the model's eps = {rep.eps:g}")
    ax2.set(xlabel="Re (dimensionless)", ylabel="Im (dimensionless)")
    ax2.set_title("complex plane, eps = " + ", ".join(f"{e:g}" for e in eps), y=TITLE_Y)
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.legend(fontsize="small", loc="lower left")
    _stamp(fig, rep)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.13, top=0.86, wspace=0.28)
    return fig


def figure_fig3(exp: HopperExperiment, rep: AveragingReport) -> Figure:
    """The paper's Fig. 3: z(t) of the physical hopper (stance solid, flight dashed, events as thin
    lines); a along the hybrid trajectory with the averaged ODE; the residual. Wall clock, flight included."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 8.0))
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    colors = ("C4", "C0")
    for r, c in zip(exp.runs, colors, strict=False):
        lab = f"a0 = {r.a0 * 1e3:g} mm"
        st = np.where(r.flight, np.nan, 1.0)
        fl = np.where(r.flight, 1.0, np.nan)
        ax1.plot(r.t_phys, r.z * st, color=c, lw=1.2, label=f"z, {lab}: stance")
        ax1.plot(r.t_phys, r.z * fl, color=c, lw=1.2, ls="--", label=f"z, {lab}: flight")
        for te in r.event_times:
            ax1.axvline(te, color=c, lw=0.4, alpha=0.5)
        ax2.plot(r.t_phys, 1e3 * r.a_phys * st, color=c, lw=1.2, label=f"a (hybrid), {lab}: stance")
        ax2.plot(r.t_phys, 1e3 * r.a_phys * fl, color=c, lw=1.2, ls="--", label=f"a (hybrid), {lab}: flight")
        ax2.plot(r.t_phys, 1e3 * r.a_bar_wall, color="goldenrod", lw=1.6, alpha=0.9,
                 label=f"averaged ODE a' = eps f_bar(a), {lab}")
        ax3.plot(r.t_phys, 1e3 * (r.a_phys - r.a_bar_wall), color=c, lw=1.0, label=f"a - a_bar, {lab}")
    ax1.axhline(1.0, color="gray", lw=0.8, ls=":", label="z0 (touchdown / liftoff height)")
    ax2.axhline(1e3 * exp.a_star, color="gray", lw=1.0, ls="--", label="a* = k/beta")
    ax3.axhline(0.0, color="gray", lw=0.8)
    ax1.set_ylabel("z (m)")
    ax1.set_title(f"hopper of Sec. IV at eps = {exp.eps:g} (thin lines: liftoff and touchdown)", y=TITLE_Y)
    ax2.set_ylabel("energy coordinate a (mm)")
    ax3.set_ylabel("residual a - a_bar (mm)")
    ax3.set_xlabel("wall-clock time t (s), flight included")
    for ax in (ax1, ax2, ax3):
        ax.legend(fontsize="x-small", loc="upper right", ncol=2)
    _stamp(fig, rep)
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.07, top=0.93, hspace=0.1)
    return fig


# ====================================================================== writing
def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    def cell(s: str) -> str:
        return str(s).replace("|", "\\|").replace("\n", " ")
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _equations(system: HybridSystem) -> list[str]:
    lines = []
    for m in system.modes:
        if len(system.modes) > 1:
            lines.append(f"mode {m.name}:")
        for s, e in zip(system.states, m.flow, strict=True):
            lines.append(f"  d{s}/dt = {sp.sstr(system.expand(e))}")
        for g in m.guards:
            where = f", where {' and '.join(sp.sstr(w) for w in g.where)}" if g.where else ""
            lines.append(f"  guard {g.name}: {sp.sstr(system.expand(g.expr))} = 0, {g.direction}{where}")
            for s, e in zip(system.states, g.reset, strict=True):
                lines.append(f"    {s}+ = {sp.sstr(system.expand(e))}")
    return lines


def to_markdown(rep: ModelReport, figures: Sequence[str] = ()) -> str:
    """The report as Markdown; ``figures`` are base names of PNG files next to it."""
    a = rep.analysis
    s = rep.system
    md = [f"# hybavg report: {s.name}", ""]
    if s.description:
        md += [s.description, ""]
    md += ["## Model", "", "Parameters: " + ", ".join(f"{k} = {v:g}" for k, v in s.params.items()), "",
           "Equations as hybavg read them (definitions substituted):", "", "```", *_equations(s), "```", ""]
    if is_paper_hopper(s):
        md += ["Corrections of the printed paper that apply here (docs/paper-notes.md): the a-equation of "
               "eq. (25) (vertHopVF) carries the factor 1/omega the print lacks (item 1); the flow is divided by "
               "omega to reach phase time (item 2); the guard has poles and a false root branch, so liftoff is "
               "its rising root with psi in (pi/2, 3pi/2) (item 5).", ""]
    def1 = [("(" + c.id.replace("_", ")(") + ")", c.status, c.detail) for c in a.conditions]
    md += ["## Def. 1", "", _md_table(["condition", "status", "detail"], def1), ""]
    md += ["## Closed forms and numbers", "", "```", format_report(a), "```", ""]
    md += ["## True return map at the model's eps", ""]
    if rep.fixed_point_true is not None:
        rows = [("true fixed point", ", ".join(f"{k} = {v:.12g}" for k, v in rep.fixed_point_true.items())),
                ("averaged fixed point (P_bar)", "-" if rep.fixed_point_averaged is None else
                 ", ".join(f"{k} = {v:.12g}" for k, v in rep.fixed_point_averaged.items())),
                ("true multipliers", eig_text(rep.multiplier_true)),
                ("predicted (Thm. 1: DR_bar (I + eps x1* Df_bar))", eig_text(rep.multiplier_predicted)),
                ("averaged map (DR_bar expm(eps x1* Df_bar))", eig_text(rep.averaged_multiplier)),
                ("gap |true - predicted|", "-" if rep.gap is None else f"{rep.gap:.4g}")]
        if rep.flow_time is not None:
            rows.append(("period (flow time of one cycle)", f"{rep.flow_time:.12g}"))
        md += [_md_table(["quantity", "value"], rows), ""]
    else:
        md += ["not evaluated", ""]
    if rep.comparison is not None:
        md += ["## Prediction against truth over eps", "", "```", format_comparison(rep.comparison), "```", ""]
    if rep.hopper is not None:
        h = rep.hopper
        md += ["## Fig. 3 and the residual", "",
               f"Two runs of {h.hops} hops from touchdown with a0 = "
               + " and ".join(f"{r.a0 * 1e3:g} mm" for r in h.runs) + f" (a* = {h.a_star * 1e3:g} mm), eps = "
               f"{h.eps:g}. Max |a - a_bar| in mm, per time axis (phase time: hybrid phase j pi + psi; stance "
               "time: flow time without flight; wall clock: the physical hopper with flight included, the "
               "averaged ODE held in flight; once per cycle: a after each touchdown):", ""]
        axes = list(h.runs[0].residual_mm)
        md += [_md_table(["time axis", *[f"a0 = {r.a0 * 1e3:g} mm" for r in h.runs]],
                         [(ax, *[f"{r.residual_mm[ax]:.4g}" for r in h.runs]) for ax in axes]), ""]
        md += ["Physical (hopper-physical) against phase-energy (hopper) touchdown energies: max difference "
               + ", ".join(f"{r.physical_vs_phase_energy:.2g} m" for r in h.runs) + ".", ""]
    if rep.claims:
        md += ["## Claims of Sec. IV", "",
               _md_table(["claim", "paper", "hybavg", "verdict", "note"],
                         [(c.claim, c.paper, c.hybavg, c.verdict, c.note) for c in rep.claims]), ""]
    if figures:
        md += ["## Figures", ""]
        md += [f"![{f}]({f}.png)" for f in figures]
        md += [""]
    for n in rep.notes:
        md += [f"note: {n}", ""]
    md += [f"Verdict: **{a.verdict.upper()}** (for eps small enough). {a.reason}.", ""]
    return "\n".join(md)


def _md_to_html(md: str, images: Mapping[str, bytes]) -> str:
    """A small converter for the Markdown :func:`to_markdown` writes (headings, tables, code, images)."""
    out = []
    lines = md.split("\n")
    i = 0
    while i < len(lines):
        ln = lines[i]
        if ln.startswith("```"):
            j = i + 1
            block = []
            while j < len(lines) and not lines[j].startswith("```"):
                block.append(lines[j])
                j += 1
            out.append("<pre>" + html.escape("\n".join(block)) + "</pre>")
            i = j + 1
            continue
        if ln.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(lines[i])
                i += 1
            cells = [[c.strip().replace("\\|", "|") for c in r.strip("|").split(" | ")] for r in rows]
            head, body = cells[0], cells[2:]
            t = ["<table>", "<tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in head) + "</tr>"]
            for r in body:
                t.append("<tr>" + "".join(f"<td>{html.escape(c.strip())}</td>" for c in r) + "</tr>")
            t.append("</table>")
            out.append("\n".join(t))
            continue
        if ln.startswith("!["):
            name = ln[2:ln.index("]")]
            data = base64.b64encode(images[name]).decode("ascii")
            out.append(f'<figure><img alt="{html.escape(name)}" src="data:image/png;base64,{data}">'
                       f"<figcaption>{html.escape(name)}</figcaption></figure>")
        elif ln.startswith("## "):
            out.append(f"<h2>{html.escape(ln[3:])}</h2>")
        elif ln.startswith("# "):
            out.append(f"<h1>{html.escape(ln[2:])}</h1>")
        elif ln.strip():
            text = html.escape(ln)
            while "**" in text:
                text = text.replace("**", "<strong>", 1).replace("**", "</strong>", 1)
            out.append(f"<p>{text}</p>")
        i += 1
    style = ("body{font-family:sans-serif;max-width:72em;margin:2em auto;padding:0 1em}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:.25em .5em;"
             "vertical-align:top;text-align:left}pre{background:#f6f6f6;padding:.6em;overflow-x:auto}"
             "img{max-width:100%}")
    title = html.escape(lines[0].lstrip("# ")) if lines else "hybavg report"
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{title}</title>\n<style>{style}</style>\n</head>\n<body>\n" + "\n".join(out)
            + "\n</body>\n</html>\n")


def write_report(rep: ModelReport, out_dir: str | os.PathLike[str],
                 progress: Callable[[str], None] | None = None) -> dict[str, str]:
    """Write report.md, report.html (figures embedded), report.json and the figures (PNG, PDF).

    Returns a mapping of what was written to its path.
    """
    say = progress or (lambda _msg: None)
    out = os.fspath(out_dir)
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"--out {out!r}: cannot create the directory ({exc.strerror})") from None
    say("hybavg report: figures ...")
    figs: dict[str, Figure] = {}
    if rep.hopper is not None:
        figs["fig3"] = figure_fig3(rep.hopper, rep.analysis)
    if rep.comparison is not None:
        figs["convergence"] = figure_convergence(rep.comparison, rep.analysis)
        figs["multipliers"] = figure_multipliers(rep.comparison, rep.analysis, rep.multiplier_true)
    written: dict[str, str] = {}
    images: dict[str, bytes] = {}
    for name, fig in figs.items():
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=FIGURE_DPI, pil_kwargs={"compress_level": PNG_COMPRESS})
        images[name] = buf.getvalue()           # embedded in report.html as written, not read back
        path = os.path.join(out, f"{name}.png")
        with open(path, "wb") as fh:
            fh.write(images[name])
        written[f"{name}.png"] = path
        path = os.path.join(out, f"{name}.pdf")
        fig.savefig(path)
        written[f"{name}.pdf"] = path
    say("hybavg report: report.md, report.html, report.json ...")
    md = to_markdown(rep, list(figs))
    for name, text in (("report.md", md), ("report.html", _md_to_html(md, images))):
        path = os.path.join(out, name)
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)
        written[name] = path
    path = os.path.join(out, "report.json")
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(rep.to_dict(), fh, indent=2, allow_nan=False)
        fh.write("\n")
    written["report.json"] = path
    return written
