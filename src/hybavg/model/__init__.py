"""The model layer: expressions, the hybrid-system builder, model files and the built-in models.

Nothing here knows of compilation or analysis; :func:`hybavg._codegen.compile_model` turns a
:class:`HybridSystem` into compiled functions, and the analysis reads the symbolic system.

- :mod:`.expressions`: the whitelist parser of expression text (never ``eval``) and its printer;
- :mod:`.system`: :class:`HybridSystem` (immutable, validated when built) and :func:`hybrid_system`;
- :mod:`.files`: model files (TOML) and the built-in models in ``builtins/``;
- :mod:`.writer`: a system written back as a model file.
"""

from .files import builtin_models, builtin_text, load, load_model, loads
from .system import DEFAULT_MODE, Averaging, Guard, HybridSystem, Mode, hybrid_system
from .writer import dump, dumps, same_system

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
