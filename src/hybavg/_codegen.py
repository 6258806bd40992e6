"""Compiled numeric form of a :class:`~hybavg.model.HybridSystem`.

From the symbolic spec we generate one Python source file per model: model-specific functions for the
flow and its Jacobian, the guards and their gradients, the ``where`` regions, the resets and their
Jacobians (each differentiated once by SymPy, with common-subexpression elimination), followed by the
text of the engine kernels (``_kernels*.py`` after their marker line). Every function is
``numba.njit(cache=True)``, so the machine code is cached on disk beside the generated file
(``__pycache__``) and a second process loads it instead of recompiling. A generic engine that took the
vector field as an argument could not be disk-cached; a model-specific module can.

The file name is the SHA-256 of its own source text, so any change of the model's structure, of the
kernels or of this generator gives a new file, and parameter values (passed as an array) never do.

Generated interface (the contract the kernels rely on)::

    N, NP, NG, NM                 numbers of states, parameters, guards (over all modes), modes
    GUARD_MODE, GUARD_TARGET      int64 arrays: mode of each guard, mode entered after its reset
    GUARD_DIRECTION               int64 array: +1 rising, -1 falling, 0 either
    PHASE_INDEX                   index of the averaging phase state, -1 when none
    flow(m, x, p, out)            out[:] = F_m(x; p)
    flow_jac(m, x, p, out)        out[i, j] = dF_i/dx_j
    flow_var(m, y, p, out, ncol)  out[:N] = F_m(x), out[N*(1 + j) + i] = (DF_m(x) X)_ij for the
                                  augmented state y = (x, X): X (N x ncol) column by column in y[N:]
    guard(g, x, p) -> float       gamma_g(x; p)
    guard_grad(g, x, p, out)      out[:] = d gamma_g/dx
    guard_active(g, x, p) -> bool every strict inequality of the guard's 'where' holds
    reset(g, x, p, out)           out[:] = R_g(x; p)
    reset_jac(g, x, p, out)       out[i, j] = dR_g,i/dx_j
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
import threading
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np
import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from .errors import ModelError, ParameterError

if TYPE_CHECKING:
    from .model import HybridSystem

GENERATOR_VERSION = "3"
KERNEL_MARKER = "# ==== KERNEL BEGIN ===="
KERNEL_FILES = ("_kernels.py", "_kernels_rmap.py")

_lock = threading.Lock()
_loaded: dict[str, ModuleType] = {}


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


@dataclass(frozen=True, eq=False)
class CompiledModel:
    """The compiled numeric form of a system.

    ``functions`` is the generated module of model functions (see the module docstring); ``module``
    is the engine module: the same names (star-imported) plus the kernels, imported on first use.
    """

    functions: ModuleType
    key: str
    path: str
    state_names: tuple[str, ...]
    param_names: tuple[str, ...]
    guard_names: tuple[str, ...]
    mode_names: tuple[str, ...]
    default_params: tuple[float, ...]

    @property
    def module(self) -> ModuleType:
        """Model functions and engine kernels in one module (generated and imported on first use)."""
        cached = self.__dict__.get("_engine")
        if cached is None:
            cached = _engine_module(self.functions.__name__)
            object.__setattr__(self, "_engine", cached)
        return cached

    def params_array(self, **overrides: float) -> np.ndarray:
        """Parameter vector (declaration order) with overrides applied."""
        values = dict(zip(self.param_names, self.default_params, strict=True))
        for k, v in overrides.items():
            if k not in values:
                raise ParameterError(f"unknown parameter {k!r} (parameters: {', '.join(self.param_names)})")
            values[k] = float(v)
        return np.array([values[k] for k in self.param_names], dtype=np.float64)

    def state_index(self, name: str) -> int:
        """Index of a state in the state vector."""
        try:
            return self.state_names.index(name)
        except ValueError:
            raise ModelError(f"{name!r} is not a state (states: {', '.join(self.state_names)})") from None

    def guard_index(self, name: str) -> int:
        """Global index of a guard."""
        try:
            return self.guard_names.index(name)
        except ValueError:
            raise ModelError(f"no guard {name!r} (guards: {', '.join(self.guard_names)})") from None

    def mode_index(self, name: str) -> int:
        """Index of a mode."""
        try:
            return self.mode_names.index(name)
        except ValueError:
            raise ModelError(f"no mode {name!r} (modes: {', '.join(self.mode_names)})") from None

    @property
    def cache_hits(self) -> int:
        """Total numba disk-cache hits over the generated model functions so far (for tests)."""
        total = 0
        for name in ("flow", "flow_jac", "guard", "guard_grad", "guard_active", "reset", "reset_jac"):
            stats = getattr(getattr(self.functions, name), "stats", None)
            if stats is not None:
                total += sum(stats.cache_hits.values())
        return total


def kernel_source() -> str:
    """Text of the engine kernels that follows the model header in every generated module."""
    parts = []
    pkg = resources.files("hybavg")
    for fname in KERNEL_FILES:
        entry = pkg.joinpath(fname)
        if not entry.is_file():
            continue
        text = entry.read_text(encoding="utf-8")
        if KERNEL_MARKER in text:
            text = text.split(KERNEL_MARKER, 1)[1]
        else:
            continue
        parts.append(f"# ---- from hybavg/{fname} ----\n{text}")
    return "\n".join(parts)


def generate_source(system: HybridSystem) -> str:
    """The generated module text for ``system`` (without the kernels)."""
    printer = _Printer()
    n = len(system.states)
    xs = sp.symbols(f"x_0:{n}", real=True) if n > 1 else (sp.Symbol("x_0", real=True),)
    np_ = len(system.params)
    ps = sp.symbols(f"p_0:{np_}", real=True) if np_ > 1 else ((sp.Symbol("p_0", real=True),) if np_ else ())
    sub = dict(zip(system.state_symbols, xs, strict=True))
    sub.update(zip(system.param_symbols, ps, strict=True))
    state_vec = sp.Matrix(xs)

    def prep(e: sp.Basic) -> sp.Basic:
        return system.expand(e).xreplace(sub)

    unpack = [f"    x_{i} = x[{i}]" for i in range(n)] + [f"    p_{j} = p[{j}]" for j in range(np_)]
    guards = system.guards
    mode_of = {g.name: i for i, m in enumerate(system.modes) for g in m.guards}
    lines = [
        f"# Generated by hybavg._codegen (version {GENERATOR_VERSION}) for model {system.name!r}.",
        "# Do not edit: the file name is the hash of this text.",
        f"# states: {', '.join(system.states)}",
        f"# parameters: {', '.join(system.params)}",
        "import math",
        "import numpy as np",
        "from numba import njit, prange",
        "",
        f"N = {n}",
        f"NP = {np_}",
        f"NG = {len(guards)}",
        f"NM = {len(system.modes)}",
        f"GUARD_MODE = np.array({[mode_of[g.name] for g in guards]!r}, dtype=np.int64)",
        f"GUARD_TARGET = np.array({[system.mode_names.index(g.target) for g in guards]!r}, dtype=np.int64)",
        f"GUARD_DIRECTION = np.array({[g.direction_sign for g in guards]!r}, dtype=np.int64)",
        "PHASE_INDEX = "
        f"{system.states.index(system.averaging.phase) if system.averaging is not None else -1}",
        "",
    ]
    def emit(name: str, args: str, cases: list[tuple[str, list[sp.Basic], str]], ret: str | None) -> None:
        """cases: (condition, expressions, kind) where kind is 'vec', 'mat', 'scalar' or 'all_pos'."""
        lines.append("@njit(cache=True, error_model=\"numpy\")")
        lines.append(f"def {name}({args}):")
        lines.extend(unpack)
        for cond, exprs, kind in cases:
            lines.append(f"    if {cond}:")
            if not exprs:
                lines.append("        return True" if kind == "all_pos" else "        return")
                continue
            body, printed = _cse_body(exprs, printer, "        ")
            lines.extend(body)
            if kind == "vec":
                lines.extend(f"        out[{i}] = {v}" for i, v in enumerate(printed))
                lines.append("        return")
            elif kind == "mat":
                for k, v in enumerate(printed):
                    lines.append(f"        out[{k // n}, {k % n}] = {v}")
                lines.append("        return")
            elif kind == "scalar":
                lines.append(f"        return {printed[0]}")
            elif kind == "all_pos":
                lines.append("        return " + " and ".join(f"({v}) > 0.0" for v in printed))
        if ret is not None:
            lines.append(f"    return {ret}")
        lines.append("")

    flows = [[prep(e) for e in m.flow] for m in system.modes]
    emit("flow", "m, x, p, out", [(f"m == {i}", f, "vec") for i, f in enumerate(flows)], None)
    emit("flow_jac", "m, x, p, out",
         [(f"m == {i}", list(sp.Matrix(f).jacobian(state_vec)), "mat") for i, f in enumerate(flows)], None)
    # flow_var: the variational right-hand side dX/dt = DF(x) X fused with the flow, so that F and
    # DF share their common subexpressions and structurally zero entries of DF cost nothing
    lines.append("@njit(cache=True, error_model=\"numpy\")")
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
        # column by column (a block of N entries each): the row loop has a compile-time length
        lines.append("        for c in range(ncol):")
        lines.append(f"            o = {n} * (1 + c)")
        for r in range(n):
            terms = [f"{dnames[r, k]} * x[o + {k}]" for k in range(n) if (r, k) in dnames]
            lines.append(f"            out[o + {r}] = {' + '.join(terms) if terms else '0.0'}")
        lines.append("        return")
    lines.append("")
    gexprs = [prep(g.expr) for g in guards]
    emit("guard", "g, x, p", [(f"g == {i}", [e], "scalar") for i, e in enumerate(gexprs)], "math.nan")
    emit("guard_grad", "g, x, p, out",
         [(f"g == {i}", list(sp.Matrix([e]).jacobian(state_vec)), "vec") for i, e in enumerate(gexprs)], None)
    region = []
    for i, g in enumerate(guards):
        # each strict inequality lhs < rhs becomes rhs - lhs > 0
        pos = []
        for w in g.where:
            w = system.expand(w).xreplace(sub)
            pos.append(w.rhs - w.lhs if isinstance(w, sp.StrictLessThan) else w.lhs - w.rhs)
        region.append((f"g == {i}", pos, "all_pos"))
    emit("guard_active", "g, x, p", region, "False")
    resets = [[prep(e) for e in g.reset] for g in guards]
    emit("reset", "g, x, p, out", [(f"g == {i}", r, "vec") for i, r in enumerate(resets)], None)
    emit("reset_jac", "g, x, p, out",
         [(f"g == {i}", list(sp.Matrix(r).jacobian(state_vec)), "mat") for i, r in enumerate(resets)], None)
    return "\n".join(lines) + "\n"


def cache_dir() -> Path:
    """Where generated modules and their numba caches live (``HYBAVG_CACHE_DIR`` overrides)."""
    env = os.environ.get("HYBAVG_CACHE_DIR")
    if env:
        base = Path(env)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = (Path(xdg) if xdg else Path.home() / ".cache") / "hybavg"
    try:
        base.mkdir(parents=True, exist_ok=True)
        probe = base / ".write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError:
        base = Path(tempfile.gettempdir()) / f"hybavg-cache-{os.getuid() if hasattr(os, 'getuid') else 0}"
        base.mkdir(parents=True, exist_ok=True)
    return base


def _import_file(path: Path, modname: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(modname, path)
    if spec is None or spec.loader is None:  # pragma: no cover
        raise ModelError(f"cannot import generated module {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[modname] = module
    spec.loader.exec_module(module)
    return module


def _write_and_import(source: str, prefix: str) -> ModuleType:
    key = hashlib.sha256(source.encode()).hexdigest()[:24]
    modname = f"{prefix}_{key}"
    with _lock:
        module = _loaded.get(modname)
        if module is None:
            path = cache_dir() / f"{modname}.py"
            if not path.is_file() or path.read_text(encoding="utf-8") != source:
                tmp = path.with_suffix(f".{os.getpid()}.tmp")
                tmp.write_text(source, encoding="utf-8")
                os.replace(tmp, path)
            module = _import_file(path, modname)
            _loaded[modname] = module
    return module


def _engine_module(functions_modname: str) -> ModuleType:
    """The engine module of a model: its functions (star-imported, so they are globals) + kernels.

    Numba caches a function that calls another module's njit function; since file names are content
    hashes, the callee never changes under a cached caller.
    """
    source = (f"# Generated by hybavg._codegen: engine kernels for {functions_modname}.\n"
              f"from {functions_modname} import *  # noqa: F403\n"
              f"from {functions_modname} import N, NP, NG, NM, GUARD_MODE, GUARD_TARGET, GUARD_DIRECTION, "
              "PHASE_INDEX  # noqa: F401\n" + kernel_source())
    return _write_and_import(source, "hybavg_engine")


def compile_model(system: HybridSystem) -> CompiledModel:
    """Generate (or find on disk) and import the compiled model functions of ``system``."""
    functions = _write_and_import(generate_source(system), "hybavg_model")
    return CompiledModel(
        functions=functions,
        key=functions.__name__.rsplit("_", 1)[1],
        path=str(functions.__file__),
        state_names=tuple(system.states),
        param_names=tuple(system.params),
        guard_names=tuple(g.name for g in system.guards),
        mode_names=system.mode_names,
        default_params=tuple(float(v) for v in system.params.values()),
    )
