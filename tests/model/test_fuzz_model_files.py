"""Mutation fuzzing of the shipped model files: every mutant loads or raises a HybavgError subclass.

Deterministic (fixed seeds), at least 1,000 mutants in well under a minute. The mutation operators
insert, delete and replace characters, lines and tokens, and plant wrong types, huge or non-finite
numbers, hostile expressions, Unicode look-alikes and NUL bytes.
"""

from __future__ import annotations

import random
import re
import time
from pathlib import Path

import pytest

from hybavg import load_model
from hybavg.errors import HybavgError
from hybavg.model import HybridSystem
from hybavg.model.files import builtin_models, builtin_text, loads

N_MUTANTS = 1200
PER_MUTANT_SECONDS = 2.0

TOKENS = [
    "0", "-1", "1e308", "1e400", "-1e400", "nan", "inf", "-inf", "1e-320", "10**10**10", "9**9**9**9",
    "2**3000", "2**1000000", "sqrt(-1)", "log(0)", "1/0", "x/(h - h)", "asin(2)", "(-8)**(1/3)",
    "__import__('os')", "().__class__", "lambda: 0", "a.b", "x[0]", "'s'", "true", "[]", "{}",
    "sin(" * 120 + "h" + ")" * 120, "+".join(["h"] * 400), "\u0000", "\uff47", "\u0435", "\u212a",
    "\ufeff", "\u202e", "\U0001f600", "h" * 300, "\\", '"', "'", "=", "[", "]", "[[", "]]", ",", "#",
    "\n", "\t", "\r", " ", "",
]
VALUES = [  # whole TOML values for `key = VALUE`
    '"10**10**10"', '"v*1e200*1e200"', '"sqrt(-1)"', '"h < sqrt(-1)"', "1e400", "nan", "inf", "-inf",
    "true", "[]", "[1, 2]", "{}", '{a = 1}', "1979-05-27", '"\\u0000"', '"ｇ"', '""', "0", "-0.0",
    '["h", "h"]', '"rising"', '"sideways"', '"' + "x" * 20000 + '"', "[[]]", '"__class__"',
]
VALUE_RE = re.compile(r"^(\s*[\w.\"]+\s*=\s*)(.+)$", re.M)


def _shipped() -> dict[str, str]:
    return {f"{name}.toml": builtin_text(name) for name in builtin_models()}


def mutate(text: str, rng: random.Random) -> str:
    """One to three random edits of ``text``."""
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(9)
        if not text:
            text = rng.choice(TOKENS)
            continue
        i = rng.randrange(len(text))
        if op == 0:  # insert a character (ASCII, control, or any code point)
            ch = rng.choice([chr(rng.randrange(32, 127)), chr(rng.randrange(0, 32)), chr(rng.randrange(0x110000))])
            if 0xD800 <= ord(ch) < 0xE000:  # no lone surrogates: not encodable text
                ch = "\ufffd"
            text = text[:i] + ch + text[i:]
        elif op == 1:  # delete a run of characters
            text = text[:i] + text[i + rng.randint(1, 8):]
        elif op == 2:  # replace a character
            text = text[:i] + chr(rng.randrange(32, 127)) + text[i + 1:]
        elif op == 3:  # insert a token
            text = text[:i] + rng.choice(TOKENS) + text[i:]
        elif op in (4, 5):  # replace a whole value by a hostile one, or by a wrong type
            matches = list(VALUE_RE.finditer(text))
            if matches:
                m = rng.choice(matches)
                text = text[:m.start(2)] + rng.choice(VALUES) + text[m.end(2):]
        elif op == 6:  # delete or duplicate a line
            lines = text.split("\n")
            k = rng.randrange(len(lines))
            if rng.random() < 0.5:
                del lines[k]
            else:
                lines.insert(k, lines[k])
            text = "\n".join(lines)
        elif op == 7:  # replace a number by an extreme one
            nums = list(re.finditer(r"(?<![\w.])\d+(\.\d+)?(e-?\d+)?", text))
            if nums:
                m = rng.choice(nums)
                text = text[:m.start()] + rng.choice(["1e400", "nan", "10**400", "-0", "1e-400", "9" * 500,
                                                      "2**1025"]) + text[m.end():]
        else:  # swap two lines
            lines = text.split("\n")
            a, b = rng.randrange(len(lines)), rng.randrange(len(lines))
            lines[a], lines[b] = lines[b], lines[a]
            text = "\n".join(lines)
    return text


def _check(text: str, source: str) -> str:
    """'ok' or the error class name; fails the test on anything that is not a HybavgError."""
    t0 = time.monotonic()
    try:
        system = loads(text, source=source)
    except HybavgError as exc:
        assert str(exc), f"empty message for {source}"
        outcome = type(exc).__name__
    else:
        assert isinstance(system, HybridSystem)
        outcome = "ok"
    assert time.monotonic() - t0 < PER_MUTANT_SECONDS, f"{source} took {time.monotonic() - t0:.1f} s"
    return outcome


def test_shipped_models_survive_1000_mutations() -> None:
    files = _shipped()
    assert set(files) == {f"{n}.toml" for n in builtin_models()} and len(files) >= 5
    rng = random.Random(20261216)
    names = sorted(files)
    outcomes: dict[str, int] = {}
    t0 = time.monotonic()
    for k in range(N_MUTANTS):
        name = names[k % len(names)]
        mutant = mutate(files[name], rng)
        try:
            outcome = _check(mutant, f"mutant {k} of {name}")
        except AssertionError:
            raise
        except Exception as exc:  # noqa: BLE001 - the point of the test
            pytest.fail(f"mutant {k} of {name} raised {type(exc).__name__}: {exc}\n--- mutant ---\n{mutant}")
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
    elapsed = time.monotonic() - t0
    assert elapsed < 60.0, f"{N_MUTANTS} mutants took {elapsed:.1f} s"
    # the fuzzer reaches past the TOML layer: models load, and several kinds of model error occur
    assert outcomes.get("ok", 0) > 50, outcomes
    assert sum(1 for k in outcomes if k not in ("ok", "ModelFileError")) >= 4, outcomes


@pytest.mark.parametrize("seed", range(4))
def test_mutants_through_load_model_on_disk(tmp_path: Path, seed: int) -> None:
    """The file path (bytes, encoding, size checks) as well: load_model(path) on written mutants."""
    files = _shipped()
    rng = random.Random(seed)
    for k in range(25):
        name = rng.choice(sorted(files))
        mutant = mutate(files[name], rng)
        f = tmp_path / f"m{k}.toml"
        f.write_bytes(mutant.encode("utf-8", "surrogatepass") if rng.random() < 0.9
                      else mutant.encode("utf-8")[: rng.randrange(1, 200)] + b"\xff\xfe\x00")
        try:
            load_model(f)
        except HybavgError as exc:
            assert str(exc)


@pytest.mark.parametrize("value", VALUES)
@pytest.mark.parametrize("key", ["v", "g", "expr", "direction", "names", "eps", "name"])
def test_every_hostile_value_in_every_slot(key: str, value: str) -> None:
    text = _shipped()["bouncing-ball.toml"]
    mutant = re.sub(rf"^(\s*{key}\s*=\s*).+$", lambda m: m.group(1) + value, text, count=1, flags=re.M)
    _check(mutant, f"{key} = {value[:20]}")
