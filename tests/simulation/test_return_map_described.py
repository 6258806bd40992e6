"""The warm return map: a model file's cached description (hybavg._described) instead of SymPy.

A return map of a model given by name or file whose description is in the cache imports no SymPy
and gives the full path's numbers bit for bit; editing the file (any byte) gives a new description;
a damaged entry is discarded with one warning and rebuilt."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

import hybavg
from hybavg import _cache, _described
from hybavg.model import builtin_text, load_model, same_system
from hybavg.model.source import model_text

from .._paths import SRC

BUILTINS = ("hopper", "vanderpol", "counterexample", "hopper-physical", "bouncing-ball")


def _unique_file(tmp_path: Path, text: str) -> Path:
    """A model file of ``text`` with a comment no other test writes: a description key of its own."""
    path = tmp_path / f"m-{uuid.uuid4().hex[:8]}.toml"
    path.write_text(f"# {uuid.uuid4().hex}\n{text}", encoding="utf-8")
    return path


def _key(path: Path | str, params: dict[str, float] | None = None) -> str:
    key = _described.description_key(model_text(path)[0], params)
    assert key is not None
    return key


def _section(name: str) -> dict[str, str]:
    """Default section for a model with averaging data, else its last guard."""
    system = load_model(name)
    return {} if system.averaging is not None else {"section": system.guards[-1].name}


def _same_map(warm: hybavg.ReturnMap, full: hybavg.ReturnMap) -> None:
    """The two maps' configuration, bit for bit."""
    assert warm.coords == full.coords and warm.section == full.section and warm.on == full.on
    assert warm.eliminated == full.eliminated and dict(warm.params) == dict(full.params)
    assert np.array_equal(warm.reference, full.reference) and warm.max_time == full.max_time
    for a in ("_icfg", "_fcfg", "_p", "_pk"):
        assert np.array_equal(getattr(warm, a), getattr(full, a)), a
    assert warm._compiled.key == full._compiled.key
    assert np.array_equal(warm._compiled.used_params, full._compiled.used_params)
    md_w, md_f = warm._compiled.md, full._compiled.md
    assert md_w.shape == md_f.shape
    # the function addresses are those of one loaded module (the same content key)
    assert np.array_equal(md_w, md_f)


@pytest.mark.parametrize("name", BUILTINS)
def test_warm_map_is_the_full_path_bit_for_bit(name: str, tmp_path: Path) -> None:
    path = _unique_file(tmp_path, builtin_text(name))
    kw = _section(name)
    first = hybavg.return_map(path, **kw)              # builds the system and records its description
    assert isinstance(first._model, hybavg.HybridSystem)
    warm = hybavg.return_map(path, **kw)               # from the description: no system built
    assert isinstance(warm._model, _described.ModelText)
    full = hybavg.return_map(load_model(path), **kw)   # a system: today's path, no description
    _same_map(warm, full)
    u = full.default_guess()
    for point in (u, u * (1 + 1e-3) + 1e-4):
        rw, rf = warm.evaluate(point, jacobian=True), full.evaluate(point, jacobian=True)
        assert rw.status == rf.status
        assert np.array_equal(rw.value, rf.value, equal_nan=True)
        assert np.array_equal(rw.jacobian, rf.jacobian, equal_nan=True)
        assert rw.flow_time == rf.flow_time or (np.isnan(rw.flow_time) and np.isnan(rf.flow_time))
    try:
        ff = full.fixed_point()
    except hybavg.errors.FixedPointError as exc:
        with pytest.raises(hybavg.errors.FixedPointError) as got:
            warm.fixed_point()
        assert str(got.value) == str(exc)
        return
    fw = warm.fixed_point()
    assert np.array_equal(fw.point, ff.point) and np.array_equal(fw.jacobian, ff.jacobian)
    assert np.array_equal(fw.eigenvalues, ff.eigenvalues) and fw.flow_time == ff.flow_time
    assert fw.to_dict() == ff.to_dict()


def test_hopper_warm_fixed_point_is_k_over_beta_with_overrides(tmp_path: Path) -> None:
    path = _unique_file(tmp_path, builtin_text("hopper"))
    hybavg.return_map(path, params={"eps": 0.5, "k": 0.3})
    warm = hybavg.return_map(path, params={"k": 0.3, "eps": 0.5})  # the order of overrides does not matter
    assert isinstance(warm._model, _described.ModelText)
    full = hybavg.return_map(load_model(path, k=0.3, eps=0.5))
    _same_map(warm, full)
    fw, ff = warm.fixed_point(), full.fixed_point()
    assert fw.point[0] == pytest.approx(0.3 / 10, abs=1e-12)   # a* = k / beta (the reset fixes it)
    assert np.array_equal(fw.point, ff.point) and np.array_equal(fw.eigenvalues, ff.eigenvalues)
    # other overrides, another description: eps = 0.5 only is not the entry with k = 0.3
    assert _key(path, {"eps": 0.5}) != _key(path, {"eps": 0.5, "k": 0.3})


def test_the_system_of_a_warm_map_is_built_from_its_text_on_demand(tmp_path: Path) -> None:
    path = _unique_file(tmp_path, builtin_text("hopper"))
    hybavg.return_map(path, params={"eps": 0.25})
    warm = hybavg.return_map(path, params={"eps": 0.25})
    assert isinstance(warm._model, _described.ModelText)
    assert same_system(warm.system, load_model(path, eps=0.25)) and warm.system is warm.system
    assert warm.system.params["eps"] == 0.25
    moved = warm.with_params(k=0.2)                    # the text travels: no file is read again
    assert moved.fixed_point().point[0] == pytest.approx(0.02, abs=1e-12)
    assert repr(warm).startswith("ReturnMap(model='vertical-hopper'")


def test_editing_the_file_gives_a_new_description(tmp_path: Path) -> None:
    text = builtin_text("hopper")
    assert "k = 0.4\n" in text
    path = _unique_file(tmp_path, text)
    hybavg.return_map(path)
    key = _key(path)
    assert _described.lookup(key) is not None
    warm = hybavg.return_map(path)
    assert isinstance(warm._model, _described.ModelText)
    assert warm.fixed_point().point[0] == pytest.approx(0.04, abs=1e-12)
    path.write_text(path.read_text(encoding="utf-8").replace("k = 0.4\n", "k = 0.5\n"), encoding="utf-8")
    assert _key(path) != key
    edited = hybavg.return_map(path)                   # not the stale description of k = 0.4
    assert isinstance(edited._model, hybavg.HybridSystem)
    assert edited.params["k"] == 0.5 and edited.fixed_point().point[0] == pytest.approx(0.05, abs=1e-12)
    # any byte: a trailing space changes the key as well
    before = _key(path)
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(" ")
    assert _key(path) != before


def _damage_garble(p: Path) -> None:
    blob = bytearray(p.read_bytes())
    blob[len(blob) // 2] ^= 0x20
    p.write_bytes(bytes(blob))


def _damage_truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[:40])


def _damage_layout(p: Path) -> None:
    """Checksum right, content wrong: a description whose guard tables do not fit."""
    import hashlib

    data = json.loads(p.read_bytes().partition(b"\n")[2])
    data["description"]["guard_modes"] = "0"
    body = json.dumps(data).encode()
    p.write_bytes(hashlib.sha256(body).hexdigest().encode() + b"\n" + body)


@pytest.mark.parametrize("damage", [_damage_garble, _damage_truncate, _damage_layout])
def test_a_damaged_description_is_discarded_with_one_warning_and_rebuilt(damage, tmp_path: Path) -> None:
    path = _unique_file(tmp_path, builtin_text("hopper"))
    want = hybavg.return_map(path).fixed_point()
    key = _key(path)
    entry = _described._path(key)
    assert entry.is_file()
    damage(entry)
    records: list[logging.LogRecord] = []

    class _Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    log, keep = logging.getLogger("hybavg"), _Keep(logging.WARNING)
    log.addHandler(keep)
    try:
        P = hybavg.return_map(path)
        again = hybavg.return_map(path)
    finally:
        log.removeHandler(keep)
    warnings = [r.getMessage() for r in records if "model-description" in r.getMessage()]
    assert len(warnings) == 1 and str(entry) in warnings[0]
    assert isinstance(P._model, hybavg.HybridSystem)      # rebuilt through the full path ...
    assert isinstance(again._model, _described.ModelText)  # ... and recorded again
    got = P.fixed_point()
    assert np.array_equal(got.point, want.point) and np.array_equal(got.eigenvalues, want.eigenvalues)
    assert _described.lookup(key) is not None
    assert entry.read_bytes().partition(b"\n")[0].decode() != ""


def test_description_entries_are_private_checked_json(tmp_path: Path) -> None:
    path = _unique_file(tmp_path, builtin_text("hopper"))
    hybavg.return_map(path)
    entry = _described._path(_key(path))
    assert entry.parent == _cache.models_dir()            # the cache's private directory
    head, _, body = entry.read_bytes().partition(b"\n")
    import hashlib

    assert hashlib.sha256(body).hexdigest().encode() == head
    data = json.loads(body)
    assert data["format"] == _described.DESCRIPTION_FORMAT
    assert data["description"]["name"] == "vertical-hopper"
    assert not [p for p in entry.parent.iterdir() if p.name.startswith(f".{entry.name}.")]  # no temp left


def test_a_description_whose_generated_text_is_gone_is_rebuilt(tmp_path: Path) -> None:
    path = _unique_file(tmp_path, builtin_text("hopper"))
    hybavg.return_map(path)
    desc = _described.lookup(_key(path))
    assert desc is not None
    import dataclasses

    gone = dataclasses.replace(desc, source_key="0" * 24)
    assert _described.compiled_model(gone) is None
    _described.record(_key(path), gone)
    P = hybavg.return_map(path)                            # no compiled text for it: the full path
    assert isinstance(P._model, hybavg.HybridSystem)
    assert P.fixed_point().point[0] == pytest.approx(0.04, abs=1e-12)


def test_overrides_that_are_not_real_numbers_take_the_full_path() -> None:
    assert _described.description_key("x", {"k": True}) is None
    assert _described.description_key("x", {"k": "0.1"}) is None
    assert _described.description_key("x", {"k": float("nan")}) is None
    assert _described.description_key("x", {"k": 10**400}) is None
    assert _described.description_key("x", {"k": 1}) == _described.description_key("x", {"k": 1.0})
    with pytest.raises(hybavg.errors.ParameterError):
        hybavg.return_map("hopper", params={"k": True})


_WARM_CHILD = """
import json, sys
import hybavg
P = hybavg.return_map(sys.argv[1])
fp = P.fixed_point()
assert type(P._model).__name__ == "ModelText", type(P._model)
loaded = sorted(m for m in sys.modules if m == "sympy" or m.startswith("sympy."))
print(json.dumps({"sympy": loaded, "point": [v.hex() for v in fp.point.tolist()],
                  "jacobian": [v.hex() for v in fp.jacobian.ravel().tolist()],
                  "eig": [[z.real.hex(), z.imag.hex()] for z in fp.eigenvalues.tolist()],
                  "flow_time": fp.flow_time.hex(), "max_time": P.max_time.hex()}))
P.system  # the symbolic system on demand: now SymPy is imported
print(json.dumps("sympy" in sys.modules))
"""


def test_a_warm_return_map_in_a_new_process_imports_no_sympy(tmp_path: Path) -> None:
    path = _unique_file(tmp_path, builtin_text("hopper"))
    full = hybavg.return_map(path)                    # records the description (and the model is compiled)
    ff = full.fixed_point()
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", _WARM_CHILD, str(path)], env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    got, later = json.loads(lines[-2]), json.loads(lines[-1])
    assert got["sympy"] == []
    assert later is True
    assert got["point"] == [v.hex() for v in ff.point.tolist()]
    assert got["jacobian"] == [v.hex() for v in ff.jacobian.ravel().tolist()]
    assert got["eig"] == [[z.real.hex(), z.imag.hex()] for z in ff.eigenvalues.tolist()]
    assert got["flow_time"] == ff.flow_time.hex() and got["max_time"] == full.max_time.hex()


def test_the_warm_cli_returnmap_imports_no_sympy_and_prints_the_same(tmp_path: Path) -> None:
    path = _unique_file(tmp_path, builtin_text("vanderpol"))
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    code = ("import sys, json\nfrom hybavg.cli.main import main\n"
            "rc = main(['-q', 'returnmap', sys.argv[1], '--json'])\n"
            "print(json.dumps([rc, 'sympy' in sys.modules]), file=sys.stderr)")
    outs = []
    for _ in range(2):  # the first run records the description, the second uses it
        r = subprocess.run([sys.executable, "-c", code, str(path)], env=env, capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 0, r.stderr
        outs.append((r.stdout, json.loads(r.stderr.strip().splitlines()[-1])))
    (cold, (rc0, sympy0)), (warm, (rc1, sympy1)) = outs
    assert rc0 == rc1 == 0 and sympy0 is True and sympy1 is False
    assert warm == cold and json.loads(warm)["model"] == "vanderpol"
