"""Test harness: hand-written model functions (as ``cfunc``s) for the compiled engine.

It mirrors what ``hybavg._codegen`` generates (the C functions of the kernel contract in
``hybavg._engine.contract``) so that the engine can be tested independently of the model layer,
and wraps them in a real :class:`hybavg._codegen.CompiledModel`. The text goes through the code
generator's loader, so it is cached like any model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hybavg import _codegen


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


def make_header(n: int, modes: list[ModeSpec]) -> str:
    """Text of the model functions (cfuncs with pointer arguments; matrices row-major)."""
    guards = [g for md in modes for g in md.guards]
    src = ["import math", "import numpy as np", "from numba import cfunc, types", "",
           "_P = types.CPointer(types.float64)",
           "_V = types.void(types.int64, _P, _P, _P)",
           "_VN = types.void(types.int64, _P, _P, _P, types.int64)",
           "_F = types.float64(types.int64, _P, _P)",
           "_I = types.int64(types.int64, _P, _P)", ""]
    nan_out = "".join(f"    out[{i}] = np.nan\n" for i in range(n))
    nan_mat = "".join(f"    out[{i}] = np.nan\n" for i in range(n * n))

    def dispatch(var: str, blocks: list[str], ret: bool = False) -> str:
        return "".join(f"    if {var} == {i}:\n{b}" + ("" if ret else "        return\n") for i, b in enumerate(blocks))

    def fn(sig: str, name: str, args: str, body: str) -> str:
        return f'@cfunc({sig}, cache=True, error_model="numpy")\ndef {name}({args}):\n' + body

    fl = [_body([f"out[{i}] = {e}" for i, e in enumerate(md.flow)]) for md in modes]
    src.append(fn("_V", "flow", "m, x, p, out", dispatch("m", fl) + nan_out))
    jb = [_body([f"out[{i * n + j}] = {e}" for i, row in enumerate(md.jac) for j, e in enumerate(row)])
          for md in modes]
    src.append(fn("_V", "flow_jac", "m, x, p, out", dispatch("m", jb) + nan_mat))
    # flow_var from the flow and its Jacobian written out (the generator fuses them): out[:N] = F,
    # out[N(1 + c) + i] = (DF X)[i, c] for X stored column by column in x[N:]
    fv = []
    for md in modes:
        lines = [f"out[{i}] = {e}" for i, e in enumerate(md.flow)]
        lines += [f"j_{i}_{j} = {e}" for i, row in enumerate(md.jac) for j, e in enumerate(row)]
        lines += ["for c in range(ncol):", f"    o = {n} * (1 + c)"]
        lines += [f"    out[o + {i}] = " + " + ".join(f"j_{i}_{k} * x[o + {k}]" for k in range(n))
                  for i in range(n)]
        fv.append(_body(lines))
    src.append(fn("_VN", "flow_var", "m, x, p, out, ncol", dispatch("m", fv)))
    gb = [_body([f"return {g.expr}"]) for g in guards]
    src.append(fn("_F", "guard", "g, x, p", dispatch("g", gb, ret=True) + "    return np.nan\n"))
    gg = [_body([f"out[{i}] = {e}" for i, e in enumerate(g.grad)]) for g in guards]
    src.append(fn("_V", "guard_grad", "g, x, p, out", dispatch("g", gg) + nan_out))
    ga = [_body([f"return 1 if ({g.active}) else 0"]) for g in guards]
    src.append(fn("_I", "guard_active", "g, x, p", dispatch("g", ga, ret=True) + "    return 0\n"))
    rb = [_body([f"out[{i}] = {e}" for i, e in enumerate(g.reset)]) for g in guards]
    src.append(fn("_V", "reset", "g, x, p, out", dispatch("g", rb) + nan_out))
    rj = []
    for g in guards:
        rows = g.reset_jac or [["1.0" if i == j else "0.0" for j in range(n)] for i in range(n)]
        rj.append(_body([f"out[{i * n + j}] = {e}" for i, row in enumerate(rows) for j, e in enumerate(row)]))
    src.append(fn("_V", "reset_jac", "g, x, p, out", dispatch("g", rj) + nan_mat))
    return "\n\n".join(src) + "\n"


def harness_model(n: int, params: dict[str, float], modes: list[ModeSpec], state_names: tuple[str, ...],
                  phase_index: int = -1, name: str = "harness") -> _codegen.CompiledModel:
    """A compiled model whose functions are the hand-written ones (every parameter is used)."""
    text = make_header(n, modes)
    mod = _codegen._import_generated(text, name)
    pn = tuple(params) if params else ("_unused",)
    pv = dict(params) if params else {"_unused": 0.0}
    guards = [(mi, g) for mi, md in enumerate(modes) for g in md.guards]
    md_ = _codegen.descriptor(n, len(pn), len(modes), phase_index, mod, [mi for mi, _ in guards],
                              [g.to for _, g in guards], [g.direction for _, g in guards])
    return _codegen.CompiledModel(
        generated=mod, key=_codegen.source_key(text), path=str(mod.__file__), state_names=state_names,
        param_names=pn, guard_names=tuple(g.name for _, g in guards), mode_names=tuple(md.name for md in modes),
        default_params=tuple(float(pv[k]) for k in pn), used_params=np.arange(len(pn), dtype=np.int64), md=md_)
