"""The generated text of a model's compiled functions (SymPy: derivatives, common subexpressions).

Split from :mod:`hybavg._codegen`, which loads the compiled functions, so that loading a model
whose text is already in the cache imports no SymPy; :func:`hybavg._codegen.generate` calls
:func:`generate` here. The text holds the model's mathematics and nothing else (see
:mod:`hybavg._codegen`).
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from ._codegen import GENERATOR_VERSION
from ._engine.contract import W_Y, W_YNEW
from ._engine.tableaus import _D8_A
from ._pole_free import pole_free_guard
from .model.system import where_margin

if TYPE_CHECKING:
    from .model import HybridSystem

__all__ = ["generate"]


class _Printer(PythonCodePrinter):
    """Python code printer whose output Numba compiles (math module, builtins)."""

    def __init__(self) -> None:
        super().__init__({"standard": "python3", "fully_qualified_modules": True, "strict": True})

    def _print_DiracDelta(self, expr: sp.Basic) -> str:  # derivative of sign/Heaviside: 0 a.e.
        return "0.0"

    def _print_Heaviside(self, expr: sp.Basic) -> str:
        arg = self._print(expr.args[0])
        return f"(0.0 if ({arg}) < 0 else (1.0 if ({arg}) > 0 else 0.5))"

    def _print_Float(self, expr: sp.Float) -> str:
        return repr(float(expr))

    def _print_Rational(self, expr: sp.Rational) -> str:
        return f"({float(expr.p)!r}/{float(expr.q)!r})"

    def _print_Integer(self, expr: sp.Integer) -> str:
        return f"{float(expr)!r}"

    def _print_Pow(self, expr: sp.Pow, rational: bool = False) -> str:
        base, exp = expr.args
        if exp.is_Integer and abs(int(exp)) <= 4:
            b = self.parenthesize(base, 60)
            n = abs(int(exp))
            prod = "*".join([b] * n) if n else "1.0"
            return f"(1.0/({prod}))" if int(exp) < 0 else f"({prod})"
        return super()._print_Pow(expr, rational=rational)


def _cse_body(exprs: list[sp.Basic], printer: _Printer, indent: str) -> tuple[list[str], list[str]]:
    """Lines assigning common subexpressions, and the printed reduced expressions."""
    reps, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("c_"), optimizations="basic")
    lines = [f"{indent}{printer.doprint(sym)} = {printer.doprint(val)}" for sym, val in reps]
    return lines, [printer.doprint(e) for e in reduced]


#: a common subexpression's name in printed text (``c_0``, ``c_12``)
_CSE_NAME = re.compile(r"\bc_(\d+)\b")


def _value_and_gradient(gexpr: sp.Basic, grad: list[sp.Basic], printer: _Printer, out: str) -> list[str]:
    """Lines of a guard case: its value v and its gradient into ``out`` (each printed as in guard
    and guard_grad, the gradient's common subexpressions renamed e_k), then ``return v``."""
    vbody, vprinted = _cse_body([gexpr], printer, "        ")
    gbody, gprinted = _cse_body(grad, printer, "        ")
    renamed = [_CSE_NAME.sub(r"e_\1", v) for v in gprinted]
    return [*vbody, f"        v = {vprinted[0]}", *(_CSE_NAME.sub(r"e_\1", ln) for ln in gbody),
            *(f"        {out}[{k}] = {v}" for k, v in enumerate(renamed)), "        return v"]


def _used_parameters(system: HybridSystem, exprs: list[sp.Basic]) -> tuple[int, ...]:
    """Indices (declaration order) of the parameters that the expressions use."""
    free: set[sp.Basic] = set()
    for e in exprs:
        free |= e.free_symbols
    return tuple(j for j, s in enumerate(system.param_symbols) if s in free)


def _engine_guard(gexpr: sp.Basic, margins: list[sp.Basic], xs: tuple[sp.Symbol, ...]) -> sp.Basic:
    """The guard function the engine searches: the pole-free multiple when one can be shown."""
    hit = pole_free_guard(gexpr, margins, xs)
    return gexpr if hit is None else hit[0]


def _stages_d8(lines: list[str], flows: list[list[sp.Basic]], printer: _Printer, n: int, n_par: int) -> None:
    """``stages_d8(m, w, p, h, s)`` (contract: hybavg._engine.contract): DOP853's stages 1 .. 11 and the
    new state of one step in mode m, without the variational equation, the stage states in locals.

    Each stage state is y + h (A[j, i0] K_i0 + A[j, i1] K_i1 + ...) over the nonzero weights of the
    tableau's row j in increasing i, component by component, exactly as the engine's `_stages_d8`
    writes it (kernels.py), and each K_j is the flow printed exactly as in ``flow``: the same
    operations in the same order (Numba compiles without fast-math), so the same bits. The engine
    calls it when the model has it and the step carries no variational equation (a map, a batch of
    maps, a simulation): one model call per step attempt instead of eleven, and the stage states
    stay in registers instead of going through the work array to the flow and back."""
    A = _D8_A
    xs = ", ".join(f"x_{i}" for i in range(n))
    ps = ", ".join(f"p_{k}" for k in range(n_par))
    args = ", ".join(a for a in (xs, ps) if a)
    # each mode's flow as a function of scalars, typed and compiled once and called at every stage
    # (eleven copies of its text in stages_d8 took about a second more to compile for a two-mode model)
    for mi, f in enumerate(flows):
        body, printed = _cse_body(list(f), printer, "    ")
        lines.append('@njit(cache=True, error_model="numpy")')
        lines.append(f"def _flow_{mi}({args}):")
        lines.extend(body)
        lines.append(f"    return ({', '.join(printed)},)")
        lines.append("")
    lines.append('@cfunc(_STAGES, cache=True, error_model="numpy")')
    lines.append("def stages_d8(m, w, p, h, s):")
    lines.extend(f"    p_{k} = p[{k}]" for k in range(n_par))
    ind = "        "
    for mi, _f in enumerate(flows):
        lines.append(f"    if m == {mi}:")
        lines.extend(f"{ind}y_{i} = w[{W_Y} * s + {i}]" for i in range(n))
        lines.extend(f"{ind}k0_{i} = w[{i}]" for i in range(n))
        for j in range(1, 13):
            terms = [(i, float(A[j, i])) for i in range(j) if A[j, i] != 0.0]
            comb = " + ".join(f"{a!r} * k{i}_{{c}}" for i, a in terms)
            if j == 12:  # the new state, into W_YNEW
                lines.extend(f"{ind}w[{W_YNEW} * s + {c}] = y_{c} + h * ({comb.format(c=c)})" for c in range(n))
                continue
            lines.extend(f"{ind}x_{c} = y_{c} + h * ({comb.format(c=c)})" for c in range(n))
            ks = ", ".join(f"k{j}_{c}" for c in range(n))
            lines.append(f"{ind}{ks}, = _flow_{mi}({args})" if n == 1 else f"{ind}{ks} = _flow_{mi}({args})")
            lines.extend(f"{ind}w[{j} * s + {c}] = k{j}_{c}" for c in range(n))
        lines.append(f"{ind}return")
    lines.append("")


def generate(system: HybridSystem) -> tuple[str, tuple[int, ...]]:
    """The generated module text for ``system`` and the indices of the parameters it uses."""
    printer = _Printer()
    n = len(system.states)
    xs = sp.symbols(f"x_0:{n}", real=True) if n > 1 else (sp.Symbol("x_0", real=True),)
    guards = system.guards
    flows_raw = [[system.expand(e) for e in m.flow] for m in system.modes]
    gexprs_raw = [system.expand(g.expr) for g in guards]
    wheres_raw = [[system.expand(w) for w in g.where] for g in guards]
    resets_raw = [[system.expand(e) for e in g.reset] for g in guards]
    every = [e for f in flows_raw for e in f] + gexprs_raw + [e for r in resets_raw for e in r]
    every += [e for w in wheres_raw for e in w]
    used = _used_parameters(system, every)
    ps = [sp.Symbol(f"p_{k}", real=True) for k in range(len(used))]
    sub: dict[sp.Basic, sp.Basic] = dict(zip(system.state_symbols, xs, strict=True))
    sub.update({system.param_symbols[j]: ps[k] for k, j in enumerate(used)})
    state_vec = sp.Matrix(xs)

    def prep(e: sp.Basic) -> sp.Basic:
        return e.xreplace(sub)

    unpack = [f"    x_{i} = x[{i}]" for i in range(n)] + [f"    p_{k} = p[{k}]" for k in range(len(used))]
    lines = [
        f"# Generated by hybavg._codegen (generator {GENERATOR_VERSION}): a model's compiled functions.",
        "# Do not edit: the file name is the hash of this text (see hybavg._engine.contract).",
        "import math",
        "from numba import cfunc, njit, types",
        "",
        "_P = types.CPointer(types.float64)",
        "_VOID = types.void(types.int64, _P, _P, _P)",
        "_VOID_NCOL = types.void(types.int64, _P, _P, _P, types.int64)",
        "_FLOAT = types.float64(types.int64, _P, _P)",
        "_INT = types.int64(types.int64, _P, _P)",
        "_FLOAT_OUT = types.float64(types.int64, _P, _P, _P)",
        "_FLOAT_OUT2 = types.float64(types.int64, _P, _P, _P, _P)",
        "_STAGES = types.void(types.int64, _P, _P, types.float64, types.int64)",
        "",
    ]

    def emit(name: str, sig: str, args: str, cases: list[tuple[str, list[sp.Basic], str]], ret: str | None) -> None:
        """cases: (condition, expressions, kind), kind 'vec', 'mat', 'scalar' or 'all_pos'."""
        lines.append(f'@cfunc({sig}, cache=True, error_model="numpy")')
        lines.append(f"def {name}({args}):")
        lines.extend(unpack)
        for cond, exprs, kind in cases:
            lines.append(f"    if {cond}:")
            if not exprs:
                lines.append("        return 1" if kind == "all_pos" else "        return")
                continue
            body, printed = _cse_body(exprs, printer, "        ")
            lines.extend(body)
            if kind in ("vec", "mat"):  # a matrix is written row-major: out[i N + j]
                lines.extend(f"        out[{k}] = {v}" for k, v in enumerate(printed))
                lines.append("        return")
            elif kind == "scalar":
                lines.append(f"        return {printed[0]}")
            elif kind == "all_pos":
                cond_all = " and ".join(f"({v}) > 0.0" for v in printed)
                lines.append(f"        return 1 if {cond_all} else 0")
        if ret is not None:
            lines.append(f"    return {ret}")
        lines.append("")

    flows = [[prep(e) for e in f] for f in flows_raw]
    emit("flow", "_VOID", "m, x, p, out", [(f"m == {i}", f, "vec") for i, f in enumerate(flows)], None)
    emit("flow_jac", "_VOID", "m, x, p, out",
         [(f"m == {i}", list(sp.Matrix(f).jacobian(state_vec)), "mat") for i, f in enumerate(flows)], None)
    # flow_var: the variational right-hand side dX/dt = DF(x) X fused with the flow, so that F and
    # DF share their common subexpressions and structurally zero entries of DF cost nothing
    lines.append('@cfunc(_VOID_NCOL, cache=True, error_model="numpy")')
    lines.append("def flow_var(m, x, p, out, ncol):")
    lines.extend(unpack)
    for i, f in enumerate(flows):
        jac = sp.Matrix(f).jacobian(state_vec)
        nz = [(r, c) for r in range(n) for c in range(n) if jac[r, c] != 0]
        lines.append(f"    if m == {i}:")
        body, printed = _cse_body(list(f) + [jac[r, c] for r, c in nz], printer, "        ")
        lines.extend(body)
        lines.extend(f"        out[{r}] = {v}" for r, v in enumerate(printed[:n]))
        dnames = {}
        for (r, c), v in zip(nz, printed[n:], strict=True):
            dnames[r, c] = f"d_{r}_{c}"
            lines.append(f"        d_{r}_{c} = {v}")
        lines.append("        for c in range(ncol):")
        lines.append(f"            o = {n} * (1 + c)")
        for r in range(n):
            terms = [f"{dnames[r, k]} * x[o + {k}]" for k in range(n) if (r, k) in dnames]
            lines.append(f"            out[o + {r}] = {' + '.join(terms) if terms else '0.0'}")
        lines.append("        return")
    lines.append("")
    _stages_d8(lines, flows, printer, n, len(used))
    # what the engine searches for events: a guard with trigonometric poles outside its region as its
    # pole-free multiple s P gamma of the same sign on the region (hybavg._pole_free), else gamma
    gexprs = [_engine_guard(prep(e), [where_margin(prep(w)) for w in ws], xs)
              for e, ws in zip(gexprs_raw, wheres_raw, strict=True)]
    emit("guard", "_FLOAT", "g, x, p", [(f"g == {i}", [e], "scalar") for i, e in enumerate(gexprs)], "math.nan")
    ggrads = [list(sp.Matrix([e]).jacobian(state_vec)) for e in gexprs]  # guard_grad's and guard_vg's
    emit("guard_grad", "_VOID", "g, x, p, out", [(f"g == {i}", d, "vec") for i, d in enumerate(ggrads)], None)
    # guard_vg: gamma and its gradient in one call (the engine wants both at every step's end). Each
    # is printed exactly as in guard and guard_grad (its own common subexpressions; the gradient's
    # renamed e_k), so both are the same operations in the same order, hence the same bits (Numba
    # compiles without fast-math); LLVM evaluates a call both share (tan, sin, cos of a state) once.
    lines.append('@cfunc(_FLOAT_OUT, cache=True, error_model="numpy")')
    lines.append("def guard_vg(g, x, p, out):")
    lines.extend(unpack)
    for i in range(len(gexprs)):
        lines.append(f"    if g == {i}:")
        lines.extend(_value_and_gradient(gexprs[i], ggrads[i], printer, "out"))
    lines.append("    return math.nan")
    lines.append("")
    # flow_guard_vg: at a step's end the engine wants the flow there (the next step's first stage)
    # and the value and gradient of the mode's first guard. The flow is printed exactly as in flow
    # (its common subexpressions renamed f_k), the guard exactly as in guard_vg, so every value has
    # the bits of those functions; LLVM evaluates once what they share (sin and cos of a state; a
    # guard that is a component of the flow, as a liftoff at zero stance force).
    lines.append('@cfunc(_FLOAT_OUT2, cache=True, error_model="numpy")')
    lines.append("def flow_guard_vg(g, x, p, out, gout):")
    lines.extend(unpack)
    for i, mode in enumerate(system.guard_mode_indices):
        lines.append(f"    if g == {i}:")
        fbody, fprinted = _cse_body(flows[mode], printer, "        ")
        lines.extend(_CSE_NAME.sub(r"f_\1", ln) for ln in fbody)
        fvals = [_CSE_NAME.sub(r"f_\1", v) for v in fprinted]
        lines.extend(f"        out[{k}] = {v}" for k, v in enumerate(fvals))
        lines.extend(_value_and_gradient(gexprs[i], ggrads[i], printer, "gout"))
    lines.append("    return math.nan")
    lines.append("")
    region = []
    for i, ws in enumerate(wheres_raw):
        # the region: every margin positive (lhs < rhs becomes rhs - lhs > 0)
        region.append((f"g == {i}", [where_margin(prep(w)) for w in ws], "all_pos"))
    emit("guard_active", "_INT", "g, x, p", region, "0")
    resets = [[prep(e) for e in r] for r in resets_raw]
    emit("reset", "_VOID", "g, x, p, out", [(f"g == {i}", r, "vec") for i, r in enumerate(resets)], None)
    emit("reset_jac", "_VOID", "g, x, p, out",
         [(f"g == {i}", list(sp.Matrix(r).jacobian(state_vec)), "mat") for i, r in enumerate(resets)], None)
    return "\n".join(lines) + "\n", used
