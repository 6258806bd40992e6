"""One process compiles the engine at a time: a second process that needs it meanwhile waits for
the first one's compile and then uses it, and `hybavg report` can start the compile in a separate
process (hybavg._engine.warmup). The compile itself is replaced here by a stage that records who
ran it, so these tests run in seconds."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hybavg import _cache
from hybavg._engine import warmup

from .._paths import SRC

_FAKE = textwrap.dedent("""
    import logging, os, sys, time
    from hybavg._engine import warmup

    def fake_stages():
        def stage():
            with open(sys.argv[1], "a") as f:
                f.write(f"{os.getpid()}\\n")
            time.sleep(2.0)
        return [("fake", stage)]

    warmup._stages = fake_stages
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    warmup.ensure_engine(progress=False)
    print("compiled" if warmup.is_compiled() else "not compiled")
""")


@pytest.mark.skipif(sys.platform == "win32", reason="the compile lock uses fcntl")
def test_two_processes_needing_the_engine_at_once_compile_it_once(tmp_path: Path) -> None:
    script = tmp_path / "fake.py"
    script.write_text(_FAKE)
    record = tmp_path / "compiled-by.txt"
    env = dict(os.environ, HYBAVG_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(SRC))
    procs = [subprocess.Popen([sys.executable, str(script), str(record)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert [o[0].strip() for o in outs] == ["compiled", "compiled"]
    assert len(record.read_text().split()) == 1          # one compile, by one of the two
    logs = [o[1] for o in outs]
    assert sum("compiling the hybavg engine" in e for e in logs) == 1
    assert sum("waiting for the hybavg engine compile in another process" in e for e in logs) == 1


def test_the_background_compile_starts_only_when_it_is_needed_and_kept(tmp_path: Path, monkeypatch) -> None:
    started: list[list[str]] = []

    class FakePopen:
        def __init__(self, cmd, **kw):
            started.append(cmd)

    monkeypatch.setattr(warmup.subprocess, "Popen", FakePopen)
    monkeypatch.setattr(warmup, "_done", False)
    monkeypatch.setenv("HYBAVG_CACHE_DIR", str(tmp_path / "cache"))
    assert _cache.is_persistent()
    assert not warmup.is_compiled()
    assert isinstance(warmup.compile_in_background(), FakePopen)
    assert started == [[sys.executable, "-m", "hybavg", "--quiet", "warmup"]]
    (_cache.engine_dir() / warmup._MARKER).write_bytes(b"ok\n")      # compiled: nothing to start
    assert warmup.compile_in_background() is None
    assert len(started) == 1


def test_no_background_compile_into_a_cache_that_does_not_outlive_the_process(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(warmup.subprocess, "Popen", lambda *a, **k: pytest.fail("started"))
    monkeypatch.setattr(warmup, "_done", False)
    unsafe = tmp_path / "shared"
    unsafe.mkdir()
    unsafe.chmod(0o777)                          # writable by others: hybavg falls back to a private temporary cache
    monkeypatch.setenv("HYBAVG_CACHE_DIR", str(unsafe))
    assert not _cache.is_persistent()
    assert warmup.compile_in_background() is None
