"""Each stage of the engine compile is compiled by one process: a second process that needs the
engine meanwhile compiles the stages nobody holds and waits for the others, and `hybavg report`
can start the compile in two processes taking the stages from both ends (hybavg._engine.warmup).
The stages are replaced here by ones that record who ran them, so these tests run in seconds."""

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
        def stage(label):
            def run():
                with open(sys.argv[1], "a") as f:
                    f.write(f"{os.getpid()} {label.replace(' ', '-')}\\n")
                time.sleep(1.5)
            return run
        return [(label, stage(label)) for label in warmup._ORDER]

    warmup._stages = fake_stages
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if sys.argv[2] == "ensure":
        warmup.ensure_engine(progress=False)
    else:
        warmup.compile_stages(warmup._ORDER[::-1])
    print("compiled" if warmup.is_compiled() else "not compiled")
""")


def _run_pair(tmp_path: Path, modes: tuple[str, str]) -> tuple[list[tuple[str, str]], list[str]]:
    script = tmp_path / "fake.py"
    script.write_text(_FAKE)
    record = tmp_path / "compiled-by.txt"
    env = dict(os.environ, HYBAVG_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(SRC))
    procs = [subprocess.Popen([sys.executable, str(script), str(record), mode], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for mode in modes]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert [o[0].strip() for o in outs] == ["compiled", "compiled"]
    rows = [tuple(line.split()) for line in record.read_text().splitlines()]
    return rows, [o[1] for o in outs]  # type: ignore[misc]


@pytest.mark.skipif(sys.platform == "win32", reason="the compile lock uses fcntl")
def test_two_processes_needing_the_engine_at_once_compile_each_stage_once(tmp_path: Path) -> None:
    rows, logs = _run_pair(tmp_path, ("ensure", "ensure"))
    assert sorted(label for _, label in rows) == sorted(label.replace(" ", "-") for label in warmup._ORDER)
    assert sum("waiting for the hybavg engine compile in another process" in e for e in logs) >= 1


@pytest.mark.skipif(sys.platform == "win32", reason="the compile lock uses fcntl")
def test_two_processes_taking_the_stages_from_both_ends_share_the_work(tmp_path: Path) -> None:
    rows, _ = _run_pair(tmp_path, ("ensure", "reverse"))
    assert sorted(label for _, label in rows) == sorted(label.replace(" ", "-") for label in warmup._ORDER)
    assert len({pid for pid, _ in rows}) == 2          # each process compiled a part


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
    procs = warmup.compile_in_background()
    assert len(procs) == 2 and all(isinstance(p, FakePopen) for p in procs)
    cmd = [sys.executable, "-m", "hybavg._engine.warmup"]
    assert started == [cmd + list(warmup._ORDER[::-1]), cmd + list(warmup._ORDER)]   # from both ends
    assert len(warmup.compile_in_background(processes=1)) == 1
    assert started[-1] == cmd + list(warmup._ORDER[::-1])  # the end the caller's ensure_engine does not take
    (_cache.engine_dir() / warmup._MARKER).write_bytes(b"ok\n")      # compiled: nothing to start
    assert warmup.compile_in_background() == []
    assert len(started) == 3


def test_no_background_compile_into_a_cache_that_does_not_outlive_the_process(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(warmup.subprocess, "Popen", lambda *a, **k: pytest.fail("started"))
    monkeypatch.setattr(warmup, "_done", False)
    unsafe = tmp_path / "shared"
    unsafe.mkdir()
    unsafe.chmod(0o777)                          # writable by others: hybavg falls back to a private temporary cache
    monkeypatch.setenv("HYBAVG_CACHE_DIR", str(unsafe))
    assert not _cache.is_persistent()
    assert warmup.compile_in_background() == []
