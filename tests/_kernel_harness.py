"""Test harness: build a model module from a hand-written header plus the kernel text.

It mirrors what ``hybavg._codegen`` does (header of model functions + the text of ``_kernels.py``
after its marker), so the engine can be tested independently of the model layer. Modules are
written under the system temp directory keyed by the hash of their text, so numba's disk cache
(``cache=True``) is reused between test runs.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from hybavg._kernels import kernel_source


@dataclass
class GuardSpec:
    expr: str                      # python expression in x, p (numba-compatible)
    grad: list[str]                # one expression per state
    reset: list[str]               # one expression per state
    reset_jac: list[list[str]] | None = None   # rows; None: identity
    direction: int = 0
    active: str = "True"
    to: int = 0
    name: str = "g"


@dataclass
class ModeSpec:
    flow: list[str]
    jac: list[list[str]]
    guards: list[GuardSpec] = field(default_factory=list)
    name: str = "m"


def _body(lines: list[str], indent: str = "        ") -> str:
    return "".join(indent + ln + "\n" for ln in lines)


def make_header(n: int, n_params: int, modes: list[ModeSpec], phase_index: int = -1) -> str:
    guards = [(mi, g) for mi, md in enumerate(modes) for g in md.guards]
    ng = len(guards)
    src = ["import math", "import numpy as np", "from numba import njit", ""]
    src.append(f"N = {n}\nNP = {n_params}\nNG = {ng}\nNM = {len(modes)}")
    gm = [mi for mi, _ in guards] or [0]
    gt = [g.to for _, g in guards] or [0]
    gd = [g.direction for _, g in guards] or [0]
    src.append(f"GUARD_MODE = np.array({gm}, dtype=np.int64)")
    src.append(f"GUARD_TARGET = np.array({gt}, dtype=np.int64)")
    src.append(f"GUARD_DIRECTION = np.array({gd}, dtype=np.int64)")
    src.append(f"PHASE_INDEX = {phase_index}\n")

    def dispatch(var: str, blocks: list[str], default: str) -> str:
        out = ""
        for i, b in enumerate(blocks):
            out += f"    {'if' if i == 0 else 'elif'} {var} == {i}:\n{b}"
        out += f"    {default}\n" if not blocks else f"    else:\n        {default}\n"
        return out

    fl = [_body([f"out[{i}] = {e}" for i, e in enumerate(md.flow)]) for md in modes]
    src.append("@njit(cache=True)\ndef flow(m, x, p, out):\n" + dispatch("m", fl, "out[:] = np.nan"))
    jb = [_body([f"out[{i}, {j}] = {e}" for i, row in enumerate(md.jac) for j, e in enumerate(row)])
          for md in modes]
    src.append("@njit(cache=True)\ndef flow_jac(m, x, p, out):\n" + dispatch("m", jb, "out[:] = np.nan"))
    # flow_var from flow and flow_jac (the generator fuses them; the engine only needs the values):
    # out[:N] = F, out[N(1 + c) + i] = (DF X)[i, c] for X stored column by column in x[N:]
    src.append("@njit(cache=True)\ndef flow_var(m, x, p, out, ncol):\n"
               "    flow(m, x, p, out)\n"
               "    J = np.empty((N, N))\n"
               "    flow_jac(m, x, p, J)\n"
               "    for c in range(ncol):\n"
               "        o = N * (1 + c)\n"
               "        for i in range(N):\n"
               "            acc = 0.0\n"
               "            for k in range(N):\n"
               "                acc += J[i, k] * x[o + k]\n"
               "            out[o + i] = acc\n")
    gb = [_body([f"return {g.expr}"]) for _, g in guards]
    src.append("@njit(cache=True)\ndef guard(g, x, p):\n" + dispatch("g", gb, "return np.nan")
               + "    return np.nan\n")
    gg = [_body([f"out[{i}] = {e}" for i, e in enumerate(g.grad)]) for _, g in guards]
    src.append("@njit(cache=True)\ndef guard_grad(g, x, p, out):\n" + dispatch("g", gg, "out[:] = np.nan"))
    ga = [_body([f"return {g.active}"]) for _, g in guards]
    src.append("@njit(cache=True)\ndef guard_active(g, x, p):\n" + dispatch("g", ga, "return False")
               + "    return False\n")
    rb = [_body([f"out[{i}] = {e}" for i, e in enumerate(g.reset)]) for _, g in guards]
    src.append("@njit(cache=True)\ndef reset(g, x, p, out):\n" + dispatch("g", rb, "out[:] = np.nan"))
    rj = []
    for _, g in guards:
        rows = g.reset_jac or [["1.0" if i == j else "0.0" for j in range(n)] for i in range(n)]
        rj.append(_body([f"out[{i}, {j}] = {e}" for i, row in enumerate(rows) for j, e in enumerate(row)]))
    src.append("@njit(cache=True)\ndef reset_jac(g, x, p, out):\n" + dispatch("g", rj, "out[:] = np.nan"))
    return "\n\n".join(src) + "\n\n"


def build_module(header: str) -> ModuleType:
    text = header + kernel_source()
    key = hashlib.sha256(text.encode()).hexdigest()[:16]
    d = Path(tempfile.gettempdir()) / "hybavg-kernel-tests" / key
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"hybmod_{key}.py"
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    name = f"hybmod_{key}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@dataclass
class HarnessModel:
    """Duck-typed stand-in of ``hybavg._codegen.CompiledModel``."""

    module: ModuleType
    state_names: tuple[str, ...]
    param_names: tuple[str, ...]
    guard_names: tuple[str, ...]
    mode_names: tuple[str, ...]
    params: dict[str, float]
    name: str = "harness"

    def params_array(self, **overrides: Any) -> np.ndarray:
        vals = dict(self.params)
        vals.update(overrides)
        return np.array([float(vals[k]) for k in self.param_names], dtype=np.float64)


def harness_model(n: int, params: dict[str, float], modes: list[ModeSpec], state_names: tuple[str, ...],
                  phase_index: int = -1, name: str = "harness") -> HarnessModel:
    mod = build_module(make_header(n, max(len(params), 1), modes, phase_index))
    pn = tuple(params) if params else ("_unused",)
    pv = dict(params) if params else {"_unused": 0.0}
    return HarnessModel(
        module=mod, state_names=state_names, param_names=pn,
        guard_names=tuple(g.name for md in modes for g in md.guards),
        mode_names=tuple(md.name for md in modes), params=pv, name=name)
