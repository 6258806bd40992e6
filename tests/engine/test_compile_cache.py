"""Compile once: models are keyed by their mathematics, the cache is private, atomic and
self-healing, and compiles are announced (log record for the API, stderr for the CLI)."""

from __future__ import annotations

import json
import logging
import os
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import hybavg
from hybavg import _cache
from hybavg._codegen import compile_model, generate_source

from .._paths import SRC as SRC_DIR

SRC = str(SRC_DIR)


def _ball(**kw):
    spec = dict(name="ball", states=["h", "v"], params={"g": 9.81, "e": 0.8}, flow={"h": "v", "v": "-g"},
                guards=[hybavg.Guard(name="impact", expr="h", direction="falling", reset={"h": "0", "v": "-e*v"})])
    spec.update(kw)
    return hybavg.hybrid_system(**spec)


def _artefacts() -> set[str]:
    """Compiled artefacts of the model cache (generated sources, Numba's cache files); the small
    structure-index entries (JSON) that only skip SymPy work are not compiled code."""
    return {p.name for p in _cache.models_dir().iterdir() if not p.name.startswith("structure-")}


def test_labels_values_and_unused_parameters_reuse_the_compiled_code(caplog) -> None:
    base = _ball()
    compile_model(base)  # compiled (or loaded) once
    caplog.clear()  # the base's own compile on a cold cache is not a variant's (a logger at INFO records it)
    before = _artefacts()
    variants = [
        _ball(name="another-name"),
        _ball(description="described anew"),
        _ball(params={"g": 1.62, "e": 0.3}),
        _ball(params={"g": 9.81, "unused": 4.0, "e": 0.8}),   # an extra parameter no expression uses
        _ball(params={"zeta": 1.0, "g": 9.81, "e": 0.8}),     # ... also before the used ones
    ]
    with caplog.at_level(logging.INFO, logger="hybavg"):
        keys = {compile_model(s).key for s in variants}
    assert keys == {compile_model(base).key}
    assert _artefacts() == before
    assert not [r for r in caplog.records if "compiling" in r.getMessage()]
    # the extra parameter is not passed to the kernels, and results do not depend on it
    c = compile_model(variants[4])
    assert c.param_names == ("zeta", "g", "e") and list(c.used_params) == [1, 2]
    a = hybavg.simulate(base, {"h": 1.0, "v": 0.0}, t_max=2.0)
    b = hybavg.simulate(variants[4], {"h": 1.0, "v": 0.0}, t_max=2.0)
    assert np.array_equal(a.event_times, b.event_times) and np.array_equal(a.x_final, b.x_final)


def test_generated_text_holds_no_names_or_values() -> None:
    s = _ball(name="secret-model-name", params={"gravity_xyz": 9.81, "e": 0.8},
              flow={"h": "v", "v": "-gravity_xyz"})
    text = generate_source(s)
    assert "secret" not in text and "gravity_xyz" not in text and "9.81" not in text and "impact" not in text
    assert "@cfunc" in text


def test_new_structure_is_announced_once_on_the_logger(caplog) -> None:
    # a structure no other test uses (the constant makes it unique to this test file's run)
    s = _ball(flow={"h": "v", "v": f"-g*{1 + (os.getpid() % 997) * 1e-6!r}"})
    with caplog.at_level(logging.INFO, logger="hybavg"):
        compile_model(s)
        first = [r.getMessage() for r in caplog.records if r.name == "hybavg"]
        caplog.clear()
        compile_model(s.with_params(g=3.0))
        second = [r.getMessage() for r in caplog.records if r.name == "hybavg"]
    if any("compiling kernels for 'ball'" in m for m in first):  # a fresh cache directory
        assert any(m.startswith("compiled kernels for 'ball' in ") for m in first)
    assert second == []


def _seeded_cache(tmp_path: Path) -> Path:
    """A new cache directory that already holds the compiled engine (so that a test of model
    compiles does not recompile the engine), and nothing else."""
    d = tmp_path / "cache"
    d.mkdir(mode=0o700)
    src = _cache.engine_dir()
    hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, t_max=0.1)  # the engine is compiled
    shutil.copytree(src, d / src.name)
    return d


_SCRIPT = textwrap.dedent("""
    import json, sys, numpy as np, hybavg
    s = hybavg.hybrid_system(name="race", states=["x", "y"], params={"w": 3.0},
        flow={"x": "y", "y": "-w**2*x + 0.125*y*(1 - x**2)"},
        guards=[hybavg.Guard(name="up", expr="x - 0.1", direction="rising", reset={"x": "x", "y": "0.9*y"})])
    tr = hybavg.simulate(s, {"x": 0.0, "y": 1.0}, t_max=5.0)
    print(json.dumps({"t": [float(v).hex() for v in tr.event_times], "x": [float(v).hex() for v in tr.x_final]}))
""")


def _run(cache: Path, *args: str, script: str = _SCRIPT) -> subprocess.Popen:
    env = dict(os.environ, HYBAVG_CACHE_DIR=str(cache), PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-c", script, *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_two_processes_compile_one_new_model_together(tmp_path) -> None:
    cache = _seeded_cache(tmp_path)
    procs = [_run(cache), _run(cache)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1] for o in outs]
    a, b = (json.loads(o[0]) for o in outs)
    assert a == b and len(a["t"]) >= 3
    # nothing half-written is left behind
    assert not [p for p in (cache / "models").iterdir() if p.name.endswith(".tmp")]


def test_damaged_cache_entries_are_rebuilt(tmp_path) -> None:
    cache = _seeded_cache(tmp_path)
    p = _run(cache)
    ref, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    models = cache / "models"
    nbc = sorted(models.glob("*.nbc"))
    nbi = sorted(models.glob("*.nbi"))
    assert nbc and nbi
    nbc[0].write_bytes(nbc[0].read_bytes()[:40])                     # truncated
    data = bytearray(nbc[1].read_bytes())
    data[len(data) // 2] ^= 0xFF                                       # one flipped byte
    nbc[1].write_bytes(bytes(data))
    nbi[2].write_bytes(b"garbage")                                     # garbled index
    src = next(models.glob("hybavg_model_*.py"))
    src.write_text(src.read_text()[:100])                              # truncated source
    for _ in range(2):  # rebuilt once, then loaded
        p = _run(cache)
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
        assert json.loads(out) == json.loads(ref)
        assert "Traceback" not in err


def test_unsafe_cache_directory_is_never_used(tmp_path, monkeypatch) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)  # writable by everybody: code planted there must not run
    (shared / "models").mkdir()
    monkeypatch.setenv("HYBAVG_CACHE_DIR", str(shared))
    try:
        root = _cache.cache_root()
        assert root != shared.resolve() and not str(root).startswith(str(shared))
        st = os.stat(root)
        assert stat.S_IMODE(st.st_mode) == 0o700 and st.st_uid == os.getuid()
    finally:
        monkeypatch.undo()
        _cache.cache_root()


def test_the_private_fallback_directory_is_removed_when_the_process_exits(tmp_path) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    env = {**os.environ, "HYBAVG_CACHE_DIR": str(shared), "PYTHONPATH": SRC}
    code = "from hybavg import _cache; r = _cache.cache_root(); (r / 'models').mkdir(); print(r)"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 0, p.stderr
    root = Path(p.stdout.strip())
    assert root.name.startswith("hybavg-cache-") and root.parent != shared
    assert not root.exists()


def test_cache_directory_is_created_private(tmp_path, monkeypatch) -> None:
    target = tmp_path / "new" / "hybavg-cache"
    monkeypatch.setenv("HYBAVG_CACHE_DIR", str(target))
    try:
        assert _cache.cache_root() == target.resolve()
        assert stat.S_IMODE(os.stat(target).st_mode) == 0o700
    finally:
        monkeypatch.undo()
        _cache.cache_root()


@pytest.mark.parametrize("quiet", [False, True])
def test_cli_announces_compiles_on_stderr_unless_quiet(tmp_path, quiet: bool) -> None:
    cache = _seeded_cache(tmp_path)
    model = tmp_path / "m.toml"
    model.write_text(textwrap.dedent("""
        name = "announce-me"
        [state]
        names = ["x", "v"]
        [parameters]
        k = 2.0
        [flow]
        x = "v"
        v = "-k*x - 0.01*v"
        [[guards]]
        name = "cross"
        expr = "x"
        direction = "rising"
        [guards.reset]
        x = "x"
        v = "v"
    """))
    cli = "import sys; from hybavg.cli import main; sys.exit(main(sys.argv[1:]))"
    args = (["--quiet"] if quiet else []) + ["simulate", str(model), "--x0", "x=1,v=0", "--t-max", "3"]
    first = _run(cache, *args, script=cli)
    _, err1 = first.communicate(timeout=600)
    second = _run(cache, *args, script=cli)
    _, err2 = second.communicate(timeout=600)
    assert first.returncode == 0 and second.returncode == 0, (err1, err2)
    if quiet:
        assert "compiling" not in err1
    else:
        assert "compiling kernels for 'announce-me'" in err1 and "compiled kernels for 'announce-me' in" in err1
    assert "compiling" not in err2


def test_a_known_structure_needs_no_symbolic_work_in_a_new_process(monkeypatch) -> None:
    """The structure index on disk maps a system's structure to its generated text, so a later
    process loads the compiled functions without running SymPy's differentiation and CSE again."""
    from hybavg import _codegen

    s = _ball(name="indexed", params={"g": 3.0, "e": 0.5})
    first = compile_model(s)
    monkeypatch.setattr(_codegen, "_generated_by_structure", {})  # as in a new process

    def no_sympy(system):  # pragma: no cover - must not be called
        raise AssertionError("generate() ran although the structure is indexed")

    monkeypatch.setattr(_codegen, "generate", no_sympy)
    again = compile_model(s)
    assert again.key == first.key and list(again.used_params) == list(first.used_params)
    # a damaged index entry is ignored (the text is generated again)
    monkeypatch.undo()
    monkeypatch.setattr(_codegen, "_generated_by_structure", {})
    _codegen._index_path(s.structure_key()).write_text("{not json")
    assert compile_model(s).key == first.key
