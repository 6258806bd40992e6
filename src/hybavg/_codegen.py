"""Compiled numeric form of a :class:`~hybavg.model.HybridSystem`: the model's own small functions.

From the symbolic spec we generate one Python source file per model structure: the flow and its
Jacobian, the flow fused with the variational product, the guards and their gradients, the
``where`` regions, the resets and their Jacobians, each differentiated once by SymPy with
common-subexpression elimination, each a Numba ``cfunc`` (C calling convention, see
:mod:`hybavg._engine.contract` for the signatures). The engine (:mod:`hybavg._engine`) is compiled
once for all models and calls these functions through their addresses, which travel in the model
descriptor ``md``; so a new or edited model compiles only its own functions, in about a second.

The generated text holds the model's mathematics and nothing else: no model, state, parameter,
guard or mode name, no parameter value, and only the parameters its expressions use (indexed in
declaration order among those; :attr:`CompiledModel.used_params`). Its file name is the SHA-256 of
the text, so renaming a model, describing it anew, changing parameter values or adding an unused
parameter reuses the compiled code, while any change of its mathematics or of this generator gives
a new file. The files live in hybavg's private cache directory (:mod:`hybavg._cache`), are written
atomically, and are compiled from their text (never from a ``.pyc``).
"""

from __future__ import annotations

import functools
import hashlib
import logging
import sys
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _cache
from ._engine.contract import (
    MD_FLOW_GUARD_VG,
    MD_GUARD_VG,
    MD_HEADER,
    MD_N,
    MD_NG,
    MD_NM,
    MD_NP,
    MD_PHASE,
    MD_STAGES_D8,
    MODEL_FUNCTION_SLOTS,
    MODEL_FUNCTIONS,
)
from .errors import ModelError, ParameterError

if TYPE_CHECKING:
    from .model import HybridSystem

#: version of the generated text and of its calling convention (part of every file's hash; read by
#: :mod:`hybavg._generate`, which writes the text)
GENERATOR_VERSION = "8"

logger = logging.getLogger("hybavg")
_lock = threading.Lock()
_loaded: dict[str, ModuleType] = {}


def generate(system: HybridSystem) -> tuple[str, tuple[int, ...]]:
    """The generated module text for ``system`` and the indices of the parameters it uses
    (:func:`hybavg._generate.generate`, imported with SymPy on first use)."""
    from ._generate import generate as _generate

    return _generate(system)


def generate_source(system: HybridSystem) -> str:
    """The generated module text for ``system``."""
    return generate(system)[0]


def source_key(source: str) -> str:
    """The cache key of a generated text: its SHA-256 (first 24 hex digits)."""
    return hashlib.sha256(source.encode()).hexdigest()[:24]


def cache_dir() -> Path:
    """Where generated model modules and their Numba caches live (see :mod:`hybavg._cache`)."""
    return _cache.models_dir()


def _marker(path: Path) -> Path:
    return path.with_suffix(".compiled")


def _load_module(source: str, modname: str, path: Path) -> ModuleType:
    """Compile the generated text (the file's own bytes, never a .pyc) into a module."""
    _cache.install_numba_hooks()
    module = ModuleType(modname)
    module.__file__ = str(path)
    sys.modules[modname] = module
    try:
        exec(compile(source, str(path), "exec"), module.__dict__)  # noqa: S102 - our own generated text
    except BaseException:
        sys.modules.pop(modname, None)
        raise
    return module


def _import_generated(source: str, label: str) -> ModuleType:
    """The module of a generated text: written (atomically) into the cache and compiled, or loaded
    from Numba's cache of an earlier process. A compile is announced on the 'hybavg' logger."""
    key = source_key(source)
    modname = f"hybavg_model_{key}"
    with _lock:
        module = _loaded.get(modname)
        if module is not None:
            return module
        d = cache_dir()
        path = d / f"{modname}.py"
        try:
            current = path.read_text(encoding="utf-8") if path.is_file() else None
        except (OSError, UnicodeDecodeError):
            current = None
        if current != source:  # absent, or damaged: (re)write it
            _cache.atomic_write(path, source.encode())
            _marker(path).unlink(missing_ok=True)
        fresh = not _marker(path).is_file()
        t0 = time.perf_counter()
        if fresh:
            logger.info("compiling kernels for %r (first use of this model structure; cached in %s)", label, d)
        module = _load_module(source, modname, path)
        if fresh:
            _cache.atomic_write(_marker(path), b"ok\n")
            logger.info("compiled kernels for %r in %.1f s", label, time.perf_counter() - t0)
        _loaded[modname] = module
    return module


class ModelFunctions:
    """The model's compiled functions, callable from Python with the full parameter vector
    (declaration order), as the engine calls them (for tests and diagnostics). ``guard`` is the
    function the engine searches: gamma, or its pole-free multiple (:mod:`hybavg._pole_free`).

    Attributes ``N``, ``NP`` (declared parameters), ``NG``, ``NM``, ``PHASE_INDEX``, ``GUARD_MODE``,
    ``GUARD_TARGET``, ``GUARD_DIRECTION``; methods ``flow``, ``flow_jac``, ``flow_var``, ``guard``,
    ``guard_grad``, ``guard_active``, ``reset``, ``reset_jac`` with the signatures of the
    contract (matrices as N x N arrays).
    """

    def __init__(self, compiled: CompiledModel) -> None:
        from ._engine import calls

        self._c = compiled
        self._calls = calls
        md = compiled.md
        ng = int(md[MD_NG])
        self.N = int(md[MD_N])
        self.NP = len(compiled.param_names)
        self.NG = ng
        self.NM = int(md[MD_NM])
        self.PHASE_INDEX = int(md[MD_PHASE])
        self.GUARD_MODE = md[MD_HEADER:MD_HEADER + ng].copy()
        self.GUARD_TARGET = md[MD_HEADER + ng:MD_HEADER + 2 * ng].copy()
        self.GUARD_DIRECTION = md[MD_HEADER + 2 * ng:MD_HEADER + 3 * ng].copy()

    def _p(self, p: Any) -> np.ndarray:
        return self._c.kernel_params(np.asarray(p, dtype=np.float64))

    @staticmethod
    def _a(x: Any) -> np.ndarray:
        a = np.asarray(x)
        if a.dtype != np.float64 or not a.flags.c_contiguous:
            raise TypeError("model functions take C-contiguous float64 arrays")
        return a

    def flow(self, m: int, x: Any, p: Any, out: np.ndarray) -> None:
        self._calls.mf_flow(self._c.md, int(m), self._a(x), self._p(p), self._a(out))

    def flow_jac(self, m: int, x: Any, p: Any, out: np.ndarray) -> None:
        self._calls.mf_flow_jac(self._c.md, int(m), self._a(x), self._p(p), self._a(out))

    def flow_var(self, m: int, y: Any, p: Any, out: np.ndarray, ncol: int) -> None:
        self._calls.mf_flow_var(self._c.md, int(m), self._a(y), self._p(p), self._a(out), int(ncol))

    def guard(self, g: int, x: Any, p: Any) -> float:
        return float(self._calls.mf_guard(self._c.md, int(g), self._a(x), self._p(p)))

    def guard_grad(self, g: int, x: Any, p: Any, out: np.ndarray) -> None:
        self._calls.mf_guard_grad(self._c.md, int(g), self._a(x), self._p(p), self._a(out))

    def guard_active(self, g: int, x: Any, p: Any) -> bool:
        return bool(self._calls.mf_guard_active(self._c.md, int(g), self._a(x), self._p(p)))

    def reset(self, g: int, x: Any, p: Any, out: np.ndarray) -> None:
        self._calls.mf_reset(self._c.md, int(g), self._a(x), self._p(p), self._a(out))

    def reset_jac(self, g: int, x: Any, p: Any, out: np.ndarray) -> None:
        self._calls.mf_reset_jac(self._c.md, int(g), self._a(x), self._p(p), self._a(out))


@dataclass(frozen=True, eq=False)
class CompiledModel:
    """The compiled numeric form of a system: its generated functions and the descriptor ``md``
    through which the engine calls them (:mod:`hybavg._engine.contract`).

    ``used_params`` are the indices (declaration order) of the parameters the model's expressions
    use: the kernels take the vector ``kernel_params(p)`` of those only.
    """

    generated: ModuleType
    key: str
    path: str
    state_names: tuple[str, ...]
    param_names: tuple[str, ...]
    guard_names: tuple[str, ...]
    mode_names: tuple[str, ...]
    default_params: tuple[float, ...]
    used_params: np.ndarray
    md: np.ndarray

    @property
    def phase_index(self) -> int:
        """Index of the averaging phase state, -1 when none."""
        return int(self.md[MD_PHASE])

    @property
    def guard_target(self) -> np.ndarray:
        """Mode entered after each guard's reset."""
        ng = int(self.md[MD_NG])
        return self.md[MD_HEADER + ng:MD_HEADER + 2 * ng]

    @property
    def functions(self) -> ModelFunctions:
        """The model's compiled functions, callable from Python (see :class:`ModelFunctions`)."""
        cached = self.__dict__.get("_functions")
        if cached is None:
            cached = ModelFunctions(self)
            object.__setattr__(self, "_functions", cached)
        return cached

    def call_direct(self, name: str, index: int, x: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
        """Call the generated C function ``name`` of signature (index, x, p, out) (``flow``,
        ``guard_grad``, ``reset``, ...) with the full parameter vector ``p`` through ctypes: the
        same machine code the engine calls, without loading an engine dispatcher (a warm process
        that needs one value, such as the phase rate of a return map's default ``max_time``)."""
        import ctypes

        dp = ctypes.POINTER(ctypes.c_double)
        xs, outs = self._c_array(x), self._c_array(out)
        pk = self.kernel_params(np.asarray(p, dtype=np.float64))
        getattr(self.generated, name).ctypes(int(index), xs.ctypes.data_as(dp), pk.ctypes.data_as(dp),
                                             outs.ctypes.data_as(dp))

    @staticmethod
    def _c_array(a: np.ndarray) -> np.ndarray:
        if not isinstance(a, np.ndarray) or a.dtype != np.float64 or not a.flags.c_contiguous:
            raise TypeError("model functions take C-contiguous float64 arrays")
        return a

    @functools.cached_property
    def defaults(self) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
        """(the declared parameter values as a vector, ``kernel_params`` of it, name -> value), made
        once per model for runs without overrides. The arrays are the engine's arguments (writable,
        so that they match the kernels' one signature): do not modify them."""
        p = self.params_array()
        return p, self.kernel_params(p), dict(zip(self.param_names, p.tolist(), strict=True))

    def kernel_params(self, p: np.ndarray) -> np.ndarray:
        """The parameters the kernels take (the used ones) from full vectors (NP,) or (M, NP)."""
        return np.ascontiguousarray(p[..., self.used_params], dtype=np.float64)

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


def descriptor(n: int, n_used: int, n_modes: int, phase: int, generated: Any, guard_modes: Any,
               guard_targets: Any, guard_directions: Any) -> np.ndarray:
    """The model descriptor ``md`` (layout: :mod:`hybavg._engine.contract`), read-only, from the
    sizes, the generated module's C functions and the guard tables (mode, target, direction)."""
    ng = len(guard_modes)
    md = np.zeros(MD_HEADER + 3 * ng, dtype=np.int64)
    md[MD_N], md[MD_NP], md[MD_NG], md[MD_NM], md[MD_PHASE] = n, n_used, ng, n_modes, phase
    for name, slot in zip(MODEL_FUNCTIONS, MODEL_FUNCTION_SLOTS, strict=True):
        md[slot] = getattr(generated, name).address
    vg = getattr(generated, "guard_vg", None)  # optional (hand-written test models have none)
    md[MD_GUARD_VG] = vg.address if vg is not None else 0
    fvg = getattr(generated, "flow_guard_vg", None)  # optional, as guard_vg
    md[MD_FLOW_GUARD_VG] = fvg.address if fvg is not None else 0
    st = getattr(generated, "stages_d8", None)  # optional, as guard_vg
    md[MD_STAGES_D8] = st.address if st is not None else 0
    md[MD_HEADER:MD_HEADER + ng] = guard_modes
    md[MD_HEADER + ng:MD_HEADER + 2 * ng] = guard_targets
    md[MD_HEADER + 2 * ng:MD_HEADER + 3 * ng] = guard_directions
    md.flags.writeable = False
    return md


def _descriptor(system: HybridSystem, generated: ModuleType, n_used: int) -> np.ndarray:
    guards = system.guards
    return descriptor(len(system.states), n_used, len(system.modes),
                      system.states.index(system.averaging.phase) if system.averaging is not None else -1,
                      generated, list(system.guard_mode_indices),
                      [system.mode_names.index(g.target) for g in guards], [g.direction_sign for g in guards])


_generated_by_structure: dict[str, tuple[str, tuple[int, ...]]] = {}


def _index_path(skey: str) -> Path:
    """The structure index's file: named by the structure and by the hash of the code that writes the
    generated text (:func:`hybavg._described.layer_hash`: the model layer, this module, the generator,
    its pole-free guards, the engine's contract and tableaus, which ``stages_d8`` is written with), so
    that no edit of that code reuses a text an older version wrote."""
    from ._described import layer_hash

    return cache_dir() / f"structure-{GENERATOR_VERSION}-{layer_hash()[:12]}-{skey[:32]}.json"


def _read_structure_index(skey: str) -> tuple[str, tuple[int, ...]] | None:
    """The generated text of a structure seen by an earlier process (its SymPy work skipped): the
    index (JSON data) names the source file, whose text must hash to its name."""
    import json

    try:
        data = json.loads(_index_path(skey).read_text(encoding="utf-8"))
        key, used = str(data["key"]), tuple(int(j) for j in data["used"])
        if data.get("structure") != skey:
            return None
        source = (cache_dir() / f"hybavg_model_{key}.py").read_text(encoding="utf-8")
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return (source, used) if source_key(source) == key else None


def _write_structure_index(skey: str, hit: tuple[str, tuple[int, ...]]) -> None:
    import json

    try:
        _cache.atomic_write(_index_path(skey), json.dumps(
            {"structure": skey, "key": source_key(hit[0]), "used": list(hit[1])}).encode())
    except OSError:  # the index only saves time
        pass


def compile_model(system: HybridSystem) -> CompiledModel:
    """Generate (or find in the cache) and load the compiled functions of ``system``.

    The result is remembered for the life of ``system`` (systems are immutable), so repeated calls
    are free. The generated text depends on the system's structure only, so it is also remembered by
    :meth:`HybridSystem.structure_key` for the process: a system with other parameter values (an
    eps scan, a sweep) costs no SymPy work at all.
    """
    hit_model = _compiled_by_system.get(id(system))
    if hit_model is not None and hit_model[0]() is system:
        return hit_model[1]
    compiled = _compile_model(system)
    _compiled_by_system[id(system)] = (weakref.ref(system), compiled)
    weakref.finalize(system, _compiled_by_system.pop, id(system), None)
    return compiled


# id(system) -> (weak reference to the system, its compiled model); entries leave with the system.
_compiled_by_system: dict[int, tuple[weakref.ref[Any], CompiledModel]] = {}


def _compile_model(system: HybridSystem) -> CompiledModel:
    """:func:`compile_model` without the per-system memo."""
    skey = system.structure_key()
    hit = _generated_by_structure.get(skey) or _read_structure_index(skey)
    if hit is None:
        hit = generate(system)
        _write_structure_index(skey, hit)
    _generated_by_structure[skey] = hit
    source, used = hit
    generated = _import_generated(source, system.name)
    return CompiledModel(
        generated=generated,
        key=source_key(source),
        path=str(generated.__file__),
        state_names=tuple(system.states),
        param_names=tuple(system.params),
        guard_names=tuple(g.name for g in system.guards),
        mode_names=system.mode_names,
        default_params=tuple(float(v) for v in system.params.values()),
        used_params=np.array(used, dtype=np.int64),
        md=_descriptor(system, generated, len(used)),
    )
