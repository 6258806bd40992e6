"""Golden outputs: every built-in model through the public API, bit for bit.

tests/engine/golden/golden.json was written by tests/engine/golden/make_golden.py. A change of the engine that
changes a step sequence must say why in its commit and regenerate the file; anything else must
leave these numbers identical to the last bit.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from .golden.make_golden import golden

GOLDEN = json.loads((Path(__file__).parent / "golden" / "golden.json").read_text())


@pytest.fixture(scope="module")
def current() -> dict:
    return golden()


@pytest.mark.parametrize("key", sorted(GOLDEN))
def test_golden_output_is_bit_identical(current: dict, key: str) -> None:
    assert current[key] == GOLDEN[key], key
