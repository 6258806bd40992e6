"""Every public function and class of hybavg has a docstring, and its documented parameters
(numpydoc ``Parameters``; ``Attributes`` for dataclasses) are exactly those of its signature."""

from __future__ import annotations

import dataclasses
import enum
import inspect
import re

import pytest

import hybavg

_SECTION = re.compile(r"^(?P<title>[A-Z][A-Za-z ]+)\n-{3,}\n", re.M)
_ENTRY = re.compile(r"^(?P<names>\*{0,2}[A-Za-z_]\w*(?:\s*,\s*\*{0,2}[A-Za-z_]\w*)*)\s*(?::.*)?$")


def sections(doc: str) -> dict[str, list[str]]:
    """Numpydoc sections of a docstring -> the names documented in each (entries at the section's
    own indentation; descriptions are indented further)."""
    out: dict[str, list[str]] = {}
    heads = list(_SECTION.finditer(doc))
    for i, h in enumerate(heads):
        body = doc[h.end(): heads[i + 1].start() if i + 1 < len(heads) else len(doc)]
        names: list[str] = []
        for line in body.splitlines():
            if not line.strip() or line[0].isspace():
                continue
            m = _ENTRY.match(line.rstrip())
            if m:
                names += [n.strip().lstrip("*") for n in m.group("names").split(",")]
        out[h.group("title").strip()] = names
    return out


def public_objects() -> list[tuple[str, object]]:
    objs = []
    for name in sorted(dir(hybavg)):
        obj = getattr(hybavg, name)
        if name.startswith("_") or inspect.ismodule(obj):
            continue
        if inspect.isfunction(obj) or inspect.isclass(obj):
            objs.append((name, obj))
    return objs


def signature_names(obj: object) -> list[str]:
    """Parameters a caller passes (for a dataclass: its public fields)."""
    if dataclasses.is_dataclass(obj):
        return [f.name for f in dataclasses.fields(obj) if not f.name.startswith("_") and f.init]
    sig = inspect.signature(obj)  # type: ignore[arg-type]
    return [p for p in sig.parameters if p not in ("self", "cls")]


def test_the_section_parser() -> None:
    doc = inspect.cleandoc("""Summary.

        Parameters
        ----------
        a, b : float
            Two numbers.
            second line: not an entry
        **kw
            More.

        Returns
        -------
        float
        """)
    assert sections(doc) == {"Parameters": ["a", "b", "kw"], "Returns": ["float"]}


@pytest.mark.parametrize(("name", "obj"), public_objects(), ids=[n for n, _ in public_objects()])
def test_public_docstring_documents_its_signature(name: str, obj: object) -> None:
    doc = inspect.getdoc(obj)
    assert doc and len(doc.splitlines()[0]) > 10, f"{name} has no docstring"
    if inspect.isclass(obj) and (issubclass(obj, (enum.Enum, Exception))):
        return  # members / a message: documented in docs/errors.md and by their own docstrings
    wanted = signature_names(obj)
    if not wanted:
        return
    secs = sections(doc)
    titles = ("Parameters", "Attributes") if dataclasses.is_dataclass(obj) else ("Parameters",)
    title = next((t for t in titles if t in secs), None)
    assert title is not None, f"{name}: no {' or '.join(titles)} section (expected {wanted})"
    documented = secs[title]
    missing = [p for p in wanted if p not in documented]
    extra = [p for p in documented if p not in wanted and not _is_property(obj, p)]
    assert not missing and not extra, f"{name}: {title} missing {missing}, not in the signature {extra}"


def _is_property(obj: object, attr: str) -> bool:
    return inspect.isclass(obj) and isinstance(getattr(obj, attr, None), (property, type(lambda: 0)))
