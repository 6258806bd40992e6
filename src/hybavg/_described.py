"""The description of a built model: what a return map needs of it, as data, cached without SymPy.

Building a system from a model file parses every expression into SymPy (and imports SymPy: about
half of a warm ``hybavg returnmap``'s start-up), yet once the model has been built and compiled a
return map needs only plain data: the names of the states, parameters, guards and modes, the
parameter values, the guard tables of the descriptor, the averaging phase and slow states, the
averaging fixed point x* evaluated at the parameter values, and the content key of the generated
model functions (:mod:`hybavg._codegen`). :class:`ModelDescription` holds exactly that.

:func:`hybavg.return_map` of a model given by name or file records the description in the cache
(``models/description-<key>.json``), keyed by the SHA-256 of the model file's text, of the
parameter overrides, and of the source of the layers that turn text into a description (the model
layer, the generator, this module: :func:`layer_hash`), so that editing the file (any byte) or any
of that code gives a new key. A later process finds the description and the compiled functions
without parsing the model: SymPy is imported only if the symbolic system is asked for
(``ReturnMap.system``), and then built from the text the description was found for.

The entries obey the cache's rules (:mod:`hybavg._cache`): they live in its private directory, are
written atomically, are JSON (data, never executed or unpickled) carrying a SHA-256 of their body,
and a damaged entry is discarded with one warning and rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import _cache
from .errors import ModelError

if TYPE_CHECKING:
    from ._codegen import CompiledModel
    from .model import HybridSystem

__all__ = ["DESCRIPTION_FORMAT", "ModelDescription", "ModelText", "averaging_point", "compiled_model",
           "describe", "description_key", "layer_hash", "lookup", "record"]

#: version of the description's layout and meaning (part of every key)
DESCRIPTION_FORMAT = "1"

#: the modules whose code decides what a model file's text describes (hashed into every key)
_LAYER_FILES = ("model/expressions.py", "model/system.py", "model/files.py", "model/source.py", "_codegen.py",
                "_generate.py", "_pole_free.py", "_engine/contract.py", "_engine/tableaus.py", "_described.py")


@lru_cache(maxsize=1)
def layer_hash() -> str:
    """SHA-256 of the description format and of the source of the modules that turn a model
    file's text into a system, its generated functions and its description."""
    h = hashlib.sha256(DESCRIPTION_FORMAT.encode())
    root = Path(__file__).resolve().parent
    for name in _LAYER_FILES:
        h.update(f"\0{name}\0".encode())
        h.update((root / name).read_bytes())
    return h.hexdigest()


def description_key(text: str, overrides: Mapping[str, Any] | None) -> str | None:
    """The key of the description of the model of ``text`` with parameter ``overrides``; None when
    an override is not a finite real number (the full path then judges it)."""
    items = []
    for k, v in sorted((overrides or {}).items()):
        if not isinstance(k, str) or isinstance(v, bool) or not isinstance(v, numbers.Real):
            return None
        try:
            fv = float(v)
        except (OverflowError, ValueError):
            return None
        if not math.isfinite(fv):
            return None
        items.append([k, fv.hex()])
    h = hashlib.sha256(layer_hash().encode())
    h.update(b"\0text\0" + text.encode("utf-8", "surrogatepass"))
    h.update(b"\0params\0" + json.dumps(items).encode())
    return h.hexdigest()[:40]


@dataclass(frozen=True, eq=False)
class ModelText:
    """A model known by its text (and the parameter overrides applied to it), built into a
    :class:`~hybavg.model.HybridSystem` only when asked (:meth:`build`)."""

    text: str
    source: str
    overrides: Mapping[str, float]
    name: str

    def build(self) -> HybridSystem:
        """The system of the text with the overrides (SymPy), built once."""
        cached = self.__dict__.get("_system")
        if cached is None:
            from .model.files import loads

            cached = loads(self.text, source=self.source)
            if self.overrides:
                cached = cached.with_params(**self.overrides)
            object.__setattr__(self, "_system", cached)
        return cached


@dataclass(frozen=True, eq=False)
class ModelDescription:
    """What a return map needs of a built model, as plain data (see the module docstring).

    Attributes
    ----------
    name : str
        The model's name.
    states, guards, modes : tuple of str
        Names, in declaration order (guards in the order of the descriptor).
    params : dict str -> float
        Parameter values (declaration order), overrides applied.
    guard_modes, guard_targets, guard_directions : tuple of int
        Per guard: the index of its mode, of the mode entered after its reset, its direction sign.
    phase : str or None
        The averaging phase state (None without averaging data); ``slow`` the slow states.
    slow : tuple of str
    fixed_point : dict str -> float or None
        The averaging fixed point x* at the parameter values.
    source_key : str
        Content key of the generated model functions (:func:`hybavg._codegen.source_key`).
    used : tuple of int
        Indices of the parameters the generated functions use.
    """

    name: str
    states: tuple[str, ...]
    params: dict[str, float]
    guards: tuple[str, ...]
    modes: tuple[str, ...]
    guard_modes: tuple[int, ...]
    guard_targets: tuple[int, ...]
    guard_directions: tuple[int, ...]
    phase: str | None
    slow: tuple[str, ...]
    fixed_point: dict[str, float] | None
    source_key: str
    used: tuple[int, ...]

    def guard_mode_index(self, guard: str) -> int:
        """Index of the mode a guard belongs to."""
        return self.guard_modes[self.guards.index(guard)]

    def to_json(self) -> dict[str, Any]:
        """The description as JSON data (floats exactly: JSON numbers are written with ``repr``)."""
        return {"name": self.name, "states": list(self.states), "params": [[k, v] for k, v in self.params.items()],
                "guards": list(self.guards), "modes": list(self.modes), "guard_modes": list(self.guard_modes),
                "guard_targets": list(self.guard_targets), "guard_directions": list(self.guard_directions),
                "phase": self.phase, "slow": list(self.slow),
                "fixed_point": None if self.fixed_point is None else list(self.fixed_point.items()),
                "source_key": self.source_key, "used": list(self.used)}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> ModelDescription:
        """The description of :meth:`to_json`'s data; raises KeyError, TypeError or ValueError when
        the data do not have that layout."""
        def names(v: Any) -> tuple[str, ...]:
            if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
                raise TypeError("expected a list of names")
            return tuple(v)

        def ints(v: Any) -> tuple[int, ...]:
            if not isinstance(v, list) or not all(type(i) is int for i in v):
                raise TypeError("expected a list of integers")
            return tuple(v)

        def floats(v: Any) -> dict[str, float]:
            if not isinstance(v, list) or not all(isinstance(kv, list) and len(kv) == 2 and isinstance(kv[0], str)
                                                  and type(kv[1]) in (int, float) for kv in v):
                raise TypeError("expected a list of [name, number] pairs")
            return {k: float(x) for k, x in v}

        phase, key, fp = d["phase"], d["source_key"], d["fixed_point"]
        if not isinstance(d["name"], str) or not (phase is None or isinstance(phase, str)) or not isinstance(key, str):
            raise TypeError("name, phase or source_key of the wrong type")
        out = cls(name=d["name"], states=names(d["states"]), params=floats(d["params"]), guards=names(d["guards"]),
                  modes=names(d["modes"]), guard_modes=ints(d["guard_modes"]), guard_targets=ints(d["guard_targets"]),
                  guard_directions=ints(d["guard_directions"]), phase=phase, slow=names(d["slow"]),
                  fixed_point=None if fp is None else floats(fp), source_key=key, used=ints(d["used"]))
        ng = len(out.guards)
        if not (len(out.guard_modes) == len(out.guard_targets) == len(out.guard_directions) == ng):
            raise ValueError("guard tables of different lengths")
        return out


def averaging_point(system: HybridSystem, values: Mapping[str, float]) -> dict[str, float]:
    """x* of the averaging data, evaluated at the parameter values (30 digits, then rounded)."""
    import sympy as sp

    assert system.averaging is not None
    subs = {system.symbol(k): sp.Float(v, 30) for k, v in values.items()}
    out = {}
    for name, expr in system.averaging.fixed_point.items():
        val = sp.N(system.expand(expr).xreplace(subs), 30)
        try:
            out[name] = float(val)
        except TypeError:
            raise ModelError(f"averaging fixed point {name} = {expr} is not real at these parameters") from None
    return out


def describe(system: HybridSystem, compiled: CompiledModel) -> ModelDescription:
    """The description of a built system and its compiled model (x* evaluated with SymPy)."""
    md = compiled.md
    ng = len(compiled.guard_names)
    from ._engine.contract import MD_HEADER

    avg = system.averaging
    values = {k: float(v) for k, v in system.params.items()}
    return ModelDescription(
        name=system.name, states=compiled.state_names, params=values, guards=compiled.guard_names,
        modes=compiled.mode_names, guard_modes=tuple(int(i) for i in md[MD_HEADER:MD_HEADER + ng]),
        guard_targets=tuple(int(i) for i in md[MD_HEADER + ng:MD_HEADER + 2 * ng]),
        guard_directions=tuple(int(i) for i in md[MD_HEADER + 2 * ng:MD_HEADER + 3 * ng]),
        phase=None if avg is None else avg.phase, slow=() if avg is None else tuple(avg.slow),
        fixed_point=None if avg is None else averaging_point(system, values),
        source_key=compiled.key, used=tuple(int(j) for j in compiled.used_params))


def _path(key: str) -> Path:
    return _cache.models_dir() / f"description-{key}.json"


def lookup(key: str) -> ModelDescription | None:
    """The cached description of ``key``, or None (absent; or damaged: then it is deleted, with one
    warning, and the caller rebuilds it)."""
    path = _path(key)
    try:
        blob = path.read_bytes()
    except OSError:
        return None
    try:
        head, _, body = blob.partition(b"\n")
        if hashlib.sha256(body).hexdigest().encode() != head:
            raise ValueError("checksum mismatch")
        data = json.loads(body.decode("utf-8"))
        if data.get("format") != DESCRIPTION_FORMAT or data.get("key") != key:
            raise ValueError("not the entry of this key")
        return ModelDescription.from_json(data["description"])
    except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError, RecursionError) as exc:
        _cache.warn_once("description:" + str(path),
                         f"hybavg: discarding a damaged model-description cache entry {path} "
                         f"({type(exc).__name__}: {exc}); it is rebuilt")
        try:
            path.unlink()
        except OSError:
            pass
        return None


def record(key: str, description: ModelDescription) -> None:
    """Write the description of ``key`` into the cache (atomically; a failure only costs time)."""
    body = json.dumps({"format": DESCRIPTION_FORMAT, "key": key, "description": description.to_json()},
                      sort_keys=True).encode()
    try:
        _cache.atomic_write(_path(key), hashlib.sha256(body).hexdigest().encode() + b"\n" + body)
    except OSError:
        pass


def compiled_model(description: ModelDescription) -> CompiledModel | None:
    """The compiled model of a description: the generated text from the cache (its content must hash
    to the description's key), loaded as :func:`hybavg._codegen.compile_model` loads it; None
    when the text is no longer in the cache."""
    import numpy as np

    from . import _codegen

    key = description.source_key
    try:
        source = (_codegen.cache_dir() / f"hybavg_model_{key}.py").read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    if _codegen.source_key(source) != key:
        return None
    generated = _codegen._import_generated(source, description.name)
    d = description
    phase = d.states.index(d.phase) if d.phase is not None else -1
    return _codegen.CompiledModel(
        generated=generated, key=key, path=str(generated.__file__), state_names=d.states,
        param_names=tuple(d.params), guard_names=d.guards, mode_names=d.modes,
        default_params=tuple(d.params.values()), used_params=np.array(d.used, dtype=np.int64),
        md=_codegen.descriptor(len(d.states), len(d.used), len(d.modes), phase, generated, d.guard_modes,
                               d.guard_targets, d.guard_directions))
