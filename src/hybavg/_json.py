"""Strict JSON: non-finite numbers as null with the reason (used by the library's ``to_dict`` methods
and by the CLI's ``--json``)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

__all__ = ["json_safe"]


def json_safe(data: Any) -> Any:
    """``data`` with every non-finite float (NaN, +-Infinity, which JSON cannot hold) replaced by
    null; when any was replaced and ``data`` is a mapping, a ``"non_finite"`` entry maps the JSON path
    of each null to why it is null (``"nan"``, ``"inf"`` or ``"-inf"``: the quantity could not be
    computed as a finite number)."""
    found: dict[str, str] = {}

    def walk(v: Any, path: str) -> Any:
        if isinstance(v, bool) or v is None or isinstance(v, str | int):
            return v
        if isinstance(v, float):
            if math.isfinite(v):
                return v
            found[path or "$"] = "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
            return None
        if isinstance(v, Mapping):
            return {k: walk(x, f"{path}.{k}" if path else str(k)) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [walk(x, f"{path}[{i}]") for i, x in enumerate(v)]
        if hasattr(v, "tolist"):  # NumPy scalars and arrays
            return walk(v.tolist(), path)
        return v

    out = walk(data, "")
    if found and isinstance(out, dict):
        out["non_finite"] = found
    return out
