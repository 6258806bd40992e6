"""Model files (TOML) and the built-in models (their text is read by :mod:`.source`).

The layout is documented in ``docs/model-files.md``. Reading a file never executes anything: TOML is
parsed by the standard library and every expression by :mod:`hybavg.model.expressions`'s whitelist parser.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import ModelFileError
from .source import MAX_FILE_BYTES, builtin_models, builtin_text, model_text, read_file_text
from .system import HybridSystem, hybrid_system

__all__ = ["MAX_FILE_BYTES", "builtin_models", "builtin_text", "load", "load_model", "loads", "system_from_dict"]

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

_TOP_KEYS = {"name", "description", "state", "parameters", "averaging", "definitions", "flow", "guards",
             "modes", "oscillator"}
# [oscillator] declares the phase-amplitude derivation (read and checked by hybavg.derive; the
# system itself is the physical model as written)
OSCILLATOR_KEYS = {"mode", "coordinate", "omega", "eps", "convention", "phase", "amplitude"}


def _table(data: Mapping[str, Any], key: str, where: str, *, required: bool = False) -> dict[str, Any]:
    value = data.get(key)
    if value is None:
        if required:
            raise ModelFileError(f"{where}: missing table [{key}]")
        return {}
    if not isinstance(value, dict):
        raise ModelFileError(f"{where}: [{key}] must be a table, got {type(value).__name__}")
    return value


def _list_of_tables(data: Mapping[str, Any], key: str, where: str) -> list[dict[str, Any]]:
    value = data.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ModelFileError(f"{where}: {key} must be an array of tables ([[{key}]])")
    return value


def _guard_spec(g: dict[str, Any], where: str, *, multi_mode: bool) -> dict[str, Any]:
    allowed = {"name", "expr", "direction", "where", "reset", "to"}
    unknown = set(g) - allowed
    if unknown:
        raise ModelFileError(f"{where}: unknown key(s) {sorted(unknown)} in a guard (allowed: {sorted(allowed)})")
    if "name" not in g:
        raise ModelFileError(f"{where}: a guard needs a 'name'")
    if multi_mode and "to" not in g:
        raise ModelFileError(f"{where}: guard {g['name']!r} of a multi-mode model needs 'to' (the target mode)")
    reset = g.get("reset")
    if reset is not None and not isinstance(reset, dict):
        raise ModelFileError(f"{where}: guard {g['name']!r}: [guards.reset] must be a table")
    return {
        "name": g["name"],
        "expr": g.get("expr"),
        "direction": g.get("direction", "either"),
        "where": g.get("where", []),
        "reset": reset,
        "target": g.get("to"),
    }


def _header(data: Mapping[str, Any], where: str) -> tuple[str, str]:
    """The top level's keys checked; (name, description)."""
    if not isinstance(data, Mapping):
        raise ModelFileError(f"{where}: expected a table at the top level")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ModelFileError(f"{where}: unknown top-level key(s) {sorted(unknown)} "
                             f"(allowed: {sorted(_TOP_KEYS)})")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ModelFileError(f"{where}: missing top-level 'name' (a string)")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ModelFileError(f"{where}: 'description' must be a string")
    return name, description


def _state_names(state: Mapping[str, Any], where: str) -> list[str]:
    """[state]: either ``names``, or ``phase`` with ``slow`` (an averageable model)."""
    extra_state = set(state) - {"names", "phase", "slow"}
    if "names" in state:
        if "phase" in state or "slow" in state:
            raise ModelFileError(f"{where}: [state] has either 'names' or 'phase'/'slow', not both")
        states = state["names"]
        if not isinstance(states, list) or not all(isinstance(s, str) for s in states):
            raise ModelFileError(f"{where}: [state] names must be a list of strings")
    elif "phase" in state:
        phase, slow = state["phase"], state.get("slow", [])
        if not isinstance(phase, str) or not isinstance(slow, list) or not all(isinstance(s, str) for s in slow):
            raise ModelFileError(f"{where}: [state] phase must be a string and slow a list of strings")
        states = [phase, *slow]
    else:
        raise ModelFileError(f"{where}: [state] needs 'names' or 'phase' (with 'slow')")
    if extra_state:
        raise ModelFileError(f"{where}: unknown key(s) {sorted(extra_state)} in [state]")
    return states


def _check_oscillator(data: Mapping[str, Any], where: str) -> None:
    """[oscillator] (read by :func:`hybavg.derive.declared_oscillator`): only its layout here."""
    osc = _table(data, "oscillator", where)
    if set(osc) - OSCILLATOR_KEYS or (osc and "coordinate" not in osc):
        raise ModelFileError(f"{where}: [oscillator] needs 'coordinate' and may have {sorted(OSCILLATOR_KEYS)}; "
                             f"got {sorted(osc)}")
    if not all(isinstance(v, str) for v in osc.values()):
        raise ModelFileError(f"{where}: [oscillator] values must be strings")


def _averaging(data: Mapping[str, Any], state: Mapping[str, Any], where: str) -> dict[str, Any] | None:
    """[averaging] with the phase and slow states of [state], or None."""
    avg_table = _table(data, "averaging", where)
    if not avg_table:
        return None
    if "phase" not in state:
        raise ModelFileError(f"{where}: [averaging] needs [state] phase and slow")
    extra = set(avg_table) - {"eps", "fixed_point"}
    if extra:
        raise ModelFileError(f"{where}: unknown key(s) {sorted(extra)} in [averaging]")
    return {"phase": state["phase"], "slow": state.get("slow", []), "eps": avg_table.get("eps"),
            "fixed_point": avg_table.get("fixed_point")}


def _modes(data: Mapping[str, Any], where: str) -> list[dict[str, Any]]:
    """[[modes]], each with its flow and guards."""
    if "flow" in data or "guards" in data:
        raise ModelFileError(f"{where}: a model has either [[modes]] or top-level [flow]/[[guards]], not both")
    modes = []
    for i, m in enumerate(_list_of_tables(data, "modes", where)):
        mw = f"{where}: modes[{i}]"
        extra = set(m) - {"name", "flow", "guards"}
        if extra:
            raise ModelFileError(f"{mw}: unknown key(s) {sorted(extra)}")
        guards = [_guard_spec(g, mw, multi_mode=True) for g in _list_of_tables(m, "guards", mw)]
        modes.append({"name": m.get("name", ""), "flow": _table(m, "flow", mw, required=True), "guards": guards})
    return modes


def system_from_dict(data: Mapping[str, Any], *, source: str | None = None) -> HybridSystem:
    """Build a system from the (already parsed) contents of a model file (layout:
    ``docs/model-files.md``)."""
    where = source or "model"
    name, description = _header(data, where)
    state = _table(data, "state", where, required=True)
    states = _state_names(state, where)
    _check_oscillator(data, where)
    common: dict[str, Any] = {
        "name": name, "states": states, "params": _table(data, "parameters", where),
        "definitions": _table(data, "definitions", where), "averaging": _averaging(data, state, where),
        "description": description, "source": source,
    }
    if "modes" in data:
        return hybrid_system(modes=_modes(data, where), **common)
    guards = [_guard_spec(g, where, multi_mode=False) for g in _list_of_tables(data, "guards", where)]
    return hybrid_system(flow=_table(data, "flow", where, required=True), guards=guards, **common)


def loads(text: str, *, source: str | None = None) -> HybridSystem:
    """Build a system from model-file text."""
    if len(text.encode("utf-8", "replace")) > MAX_FILE_BYTES:
        raise ModelFileError(f"{source or 'model'}: file larger than {MAX_FILE_BYTES} bytes")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(f"{source or 'model'}: not valid TOML: {exc}") from None
    except (ValueError, TypeError, RecursionError) as exc:  # e.g. absurdly nested arrays
        raise ModelFileError(f"{source or 'model'}: cannot parse TOML: {exc}") from None
    return system_from_dict(data, source=source)


def load(path: str | Path) -> HybridSystem:
    """Read a model file (a regular file of at most ``MAX_FILE_BYTES`` bytes; no more is read)."""
    return loads(read_file_text(path), source=str(Path(path)))


def load_model(name_or_path: str | Path | HybridSystem, **params: float) -> HybridSystem:
    """Load a built-in model by name, or a model file by path, and apply parameter overrides.

    Parameters
    ----------
    name_or_path : str, Path or HybridSystem
        A built-in name (``hybavg models`` lists them), or a path to a ``.toml`` file. A
        HybridSystem is passed through (with the overrides applied).
    **params : float
        Parameter values that replace the model's defaults.

    Raises
    ------
    UnknownModelError
        When the name is neither a built-in nor an existing file.
    ModelError
        For any problem in the model itself.
    """
    if isinstance(name_or_path, HybridSystem):
        system = name_or_path
    else:
        text, source = model_text(name_or_path)
        system = loads(text, source=source)
    return system.with_params(**params) if params else system
