"""Write tests/engine/golden/golden.json: outputs of every built-in model through the public API.

Run it only when a change of results is intended and explained (the commit that regenerates the
file must say why a step sequence changed). Floats are stored as ``float.hex`` strings, so the
comparison in tests/engine/test_golden.py is bit for bit.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

import hybavg


def _hex(a) -> object:
    arr = np.asarray(a)
    if arr.dtype.kind == "c":
        return [[float(z.real).hex(), float(z.imag).hex()] for z in arr.ravel()]
    if arr.ndim == 0:
        return float(arr).hex()
    return [float(v).hex() for v in arr.ravel()]


def _trajectory(tr) -> dict:
    return {"status": tr.status.value, "t_final": _hex(tr.t_final), "x_final": _hex(tr.x_final),
            "event_times": _hex(tr.event_times), "n_steps": tr.n_steps, "n_rejected": tr.n_rejected,
            "n_fev": tr.n_fev, "samples_t": _hex(tr.t[::7]), "samples_x": _hex(tr.x[::7])}


def _fixed(fp) -> dict:
    return {"x2": _hex(fp.point), "jacobian": _hex(fp.jacobian), "eigenvalues": _hex(fp.eigenvalues),
            "iterations": int(fp.iterations), "residual": _hex(fp.residual), "flow_time": _hex(fp.flow_time)}


def golden() -> dict:
    out: dict = {}
    # simulations
    out["sim/bouncing-ball"] = _trajectory(hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t_max=3.0))
    out["sim/bouncing-ball/rk45"] = _trajectory(hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.5}, t_max=2.0,
                                                                method="RK45", rtol=1e-7, atol=1e-10))
    out["sim/bouncing-ball/zeno"] = _trajectory(hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t_max=10.0))
    out["sim/hopper-physical"] = _trajectory(hybavg.simulate("hopper-physical", {"z": 1.0, "zdot": -2.0},
                                                             t_max=2.0, rtol=1e-10, atol=1e-12))
    out["sim/hopper"] = _trajectory(hybavg.simulate("hopper", {"psi": 0.0, "a": 0.05}, t_max=1.0))
    out["sim/vanderpol"] = _trajectory(hybavg.simulate("vanderpol", {"psi": 0.0, "r": 1.0}, t_max=40.0))
    out["sim/counterexample"] = _trajectory(hybavg.simulate("counterexample", {"x1": 0.0, "x2": 0.3}, t_max=5.5))
    # return maps, fixed points, Jacobians, batches
    for name, guess in (("hopper", [0.05]), ("vanderpol", [1.7]), ("counterexample", [0.2])):
        P = hybavg.return_map(name)
        out[f"rm/{name}/P"] = _hex(P(np.array(guess)))
        out[f"rm/{name}/DP"] = _hex(P.jacobian(np.array(guess)))
        out[f"rm/{name}/fixed_point"] = _fixed(P.fixed_point())
        pts = np.linspace(0.8, 1.2, 5)[:, None] * np.array(guess)
        b = P.batch(pts, jacobian=True)
        out[f"rm/{name}/batch"] = {"values": _hex(b.values), "jacobians": _hex(b.jacobians),
                                   "flow_time": _hex(b.flow_time)}
    P = hybavg.return_map("hopper")
    fb = P.fixed_point_batch(params={"k": np.linspace(0.3, 0.5, 4), "beta": np.linspace(8, 12, 4)})
    out["rm/hopper/fixed_point_batch"] = {"x2": _hex(fb.points), "jacobians": _hex(fb.jacobians),
                                          "iterations": fb.iterations.tolist()}
    P = hybavg.return_map("hopper-physical", section="touchdown")
    out["rm/hopper-physical/touchdown/fixed_point"] = _fixed(P.fixed_point(guess=[-2.0]))
    P = hybavg.return_map("bouncing-ball", section="impact", params={"e": 1.0})
    out["rm/bouncing-ball/impact/P"] = _hex(P(np.array([-3.0])))
    out["rm/bouncing-ball/impact/DP"] = _hex(P.jacobian(np.array([-3.0])))
    cmp = hybavg.compare("hopper", [0.01, 0.02, 0.05, 0.1])
    out["compare/hopper"] = {"true": _hex(np.asarray(cmp.true_eigenvalues)),
                             "error": _hex(cmp.error), "slope": _hex(cmp.slope),
                             "fixed": _hex(np.asarray(cmp.true_fixed_points))}
    return out


if __name__ == "__main__":
    path = Path(__file__).with_name("golden.json")
    data = golden()
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    print(f"wrote {path} ({len(data)} entries)", file=sys.stderr)
