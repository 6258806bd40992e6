"""The model layer: expressions, the hybrid-system builder, model files and the built-in models.

Nothing here knows of compilation or analysis; :func:`hybavg._codegen.compile_model` turns a
:class:`HybridSystem` into compiled functions, and the analysis reads the symbolic system.

- :mod:`.expressions`: the whitelist parser of expression text (never ``eval``) and its printer;
- :mod:`.system`: :class:`HybridSystem` (immutable, validated when built) and :func:`hybrid_system`;
- :mod:`.files`: model files (TOML) and the built-in models in ``builtins/``;
- :mod:`.source`: reading a model file's text (or a built-in's), without SymPy;
- :mod:`.writer`: a system written back as a model file.

The names below are imported on first access (PEP 562): importing :mod:`.source` alone (as a
warm return map does, :mod:`hybavg._described`) does not import SymPy.
"""

from __future__ import annotations

import importlib as _importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .files import builtin_models, builtin_text, load, load_model, loads
    from .system import DEFAULT_MODE, Averaging, Guard, HybridSystem, Mode, hybrid_system
    from .writer import dump, dumps, same_system

#: public name -> the submodule that defines it
_LAZY: dict[str, str] = {
    "DEFAULT_MODE": "system", "Averaging": "system", "Guard": "system", "HybridSystem": "system",
    "Mode": "system", "hybrid_system": "system",
    "builtin_models": "files", "builtin_text": "files", "load": "files", "load_model": "files", "loads": "files",
    "dump": "writer", "dumps": "writer", "same_system": "writer",
}

__all__ = [
    "DEFAULT_MODE",
    "Averaging",
    "Guard",
    "HybridSystem",
    "Mode",
    "builtin_models",
    "builtin_text",
    "dump",
    "dumps",
    "hybrid_system",
    "load",
    "load_model",
    "loads",
    "same_system",
]

_SUBMODULES = ("expressions", "files", "source", "system", "writer")


def __getattr__(name: str) -> object:
    if name in _LAZY:
        value = getattr(_importlib.import_module(f".{_LAZY[name]}", __name__), name)
    elif name in _SUBMODULES:
        value = _importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__) | set(_SUBMODULES))
