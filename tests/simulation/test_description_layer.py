"""The description cache's key covers every module that decides what a model file's text describes:
each hybavg module that the layer's modules import (but the error classes, the cache's location and the
package itself) is one of the hashed files (the engine's contract and tableaus too: the generated
``stages_d8`` holds the work array's row numbers and the DOP853 weights), so an edit of any of them (such
as the generator's pole-free guards, hybavg._pole_free) gives new keys."""

from __future__ import annotations

import ast

from hybavg import _described

from .._paths import SRC

NOT_DESCRIBING = {"errors", "_cache", "_engine", ""}


def _imports(rel: str) -> set[str]:
    path = SRC / "hybavg" / rel
    pkg = rel.split("/")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = pkg[: len(pkg) - (node.level - 1)]
            mod = [*base, *(node.module.split(".") if node.module else [])]
            out.add("/".join(mod))
    return out


def test_every_module_the_layer_imports_is_hashed() -> None:
    files = set(_described._LAYER_FILES)
    names = {f.removesuffix(".py") for f in files}
    for f in files:
        for mod in _imports(f):
            if mod in NOT_DESCRIBING or mod == "model":
                continue
            assert mod in names, f"{f} imports {mod}, which the description key does not hash"
