"""Compile every engine entry point once, ahead of its first real use, and say so.

The engine is compiled by Numba on the first call of each entry point with a cache miss and then
loaded from hybavg's cache (:mod:`hybavg._cache`). :func:`ensure_engine` runs once per process
before the first kernel call: when the engine's cache directory has no completion marker, it
announces the one-time compile on the ``hybavg`` logger (INFO), compiles every entry point for
the argument types the library passes (no model is involved), writes the marker and reports the
elapsed time. With a progress bar (tqdm) when ``progress`` is true and stderr is a terminal.

One process compiles at a time: the compile holds a lock in the engine's cache directory, and a
process that needs the engine meanwhile waits for it (and says so), then loads what the other
compiled. :func:`compile_in_background` starts the compile in a separate process, so that a caller
with engine-free work to do first (``hybavg report``) overlaps the two.
"""

from __future__ import annotations

import contextlib
import logging
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

logger = logging.getLogger("hybavg")

_lock = threading.Lock()
_done = False

_MARKER = "engine.compiled"
_LOCK_FILE = "compile.lock"


def _stages():
    """(label, function) for each group of entry points, in the order they are compiled.

    Each entry point is compiled for the one signature every library path passes it (the arrays
    C-contiguous and writable, the model descriptor ``md`` read-only; floats float64, counts int64;
    tests/engine/test_engine_specialisations.py checks that the library adds no other): no model is
    needed, so neither SymPy nor a model's own compile is on the way to the engine."""
    from numba import types

    from . import calls, kernels, rmap

    md = types.Array(types.int64, 1, "C", readonly=True)
    f1, f2, f3, i1 = types.float64[::1], types.float64[:, ::1], types.float64[:, :, ::1], types.int64[::1]
    f, i, b = types.float64, types.int64, types.boolean

    def compile_all(pairs) -> None:
        for dispatcher, sig in pairs:
            dispatcher.compile(sig)

    def model_functions() -> None:
        # the model functions as Python calls them (CompiledModel.functions), and the saltation
        compile_all([(calls.mf_flow, (md, i, f1, f1, f1)), (calls.mf_flow_jac, (md, i, f1, f1, f2)),
                     (calls.mf_flow_var, (md, i, f1, f1, f1, i)), (calls.mf_guard, (md, i, f1, f1)),
                     (calls.mf_guard_grad, (md, i, f1, f1, f1)), (calls.mf_guard_active, (md, i, f1, f1)),
                     (calls.mf_reset, (md, i, f1, f1, f1)), (calls.mf_reset_jac, (md, i, f1, f1, f2)),
                     (kernels.saltation_jacobian, (md, i, i, f1, f2, f1, f2)), (kernels.make_workspace, (md, i))])

    def simulation() -> None:
        kernels.segment_address()  # the step loop, a C function of its own
        compile_all([(kernels.run_events, (md, f, f1, f, f, f, f, i, i, i, f2, f2, f1, f1, f1, f2, i1, i1, f1, i1,
                                           f2, f2, i1, f1))])

    def return_maps() -> None:
        # every return-map path (P, DP, Newton, batches) is one compiled entry point: rm_batch
        compile_all([(rmap.rm_batch, (md, i, f2, f2, i1, f1, f1, b, f, i, f2, f3, f2, f2, i1, i, i))])

    return [("model calls", model_functions), ("flow and events", simulation), ("return maps", return_maps)]


@contextlib.contextmanager
def _compile_lock(d: Path) -> Iterator[None]:
    """Hold the engine directory's compile lock (an advisory lock on a file in it) for the block:
    a second process that needs the engine while one compiles it waits for it and then loads it
    from the cache instead of compiling it again. Where no lock can be taken (no ``fcntl``, a
    read-only cache) the block runs without one."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on this platform's CI
        yield
        return
    try:
        fd = os.open(d / _LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o600)
    except OSError:
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            t0 = time.perf_counter()
            logger.info("waiting for the hybavg engine compile in another process (cached in %s)", d)
            fcntl.flock(fd, fcntl.LOCK_EX)
            logger.info("the hybavg engine compile in another process ended after %.1f s of waiting",
                        time.perf_counter() - t0)
        yield
    finally:
        os.close(fd)  # releases the lock


def is_compiled() -> bool:
    """Whether this installation's engine is compiled and cached (its completion marker exists)."""
    from .. import _cache

    try:
        return (_cache.engine_dir() / _MARKER).is_file()
    except OSError:
        return False


def compile_in_background() -> subprocess.Popen | None:
    """Start compiling the engine in a separate process (``python -m hybavg --quiet warmup``) when
    it is not compiled yet and the cache persists across processes, and return that process (None
    when nothing was started). A caller with other work to do first (the report's symbolic
    analysis, its model's own functions) overlaps it with the compile; its first kernel call then
    waits for the compile (:func:`ensure_engine` holds the compile lock) and loads the engine."""
    from .. import _cache

    if _done or is_compiled() or not _cache.is_persistent():
        return None
    try:
        return subprocess.Popen([sys.executable, "-m", "hybavg", "--quiet", "warmup"], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        return None


def ensure_engine(progress: bool = True) -> None:
    """Compile the engine now if this installation has not (see the module docstring)."""
    global _done
    if _done:
        return
    with _lock:
        if _done:
            return
        from .. import _cache

        d = _cache.engine_dir()
        marker = d / _MARKER
        if marker.is_file():
            _done = True
            return
        with _compile_lock(d):
            if marker.is_file():  # compiled by another process while this one waited
                _done = True
                return
            _compile(d, marker, progress)


def _compile(d: Path, marker: Path, progress: bool) -> None:
    global _done
    from .. import _cache

    _done = True  # the warm-up calls below go through the library, which calls us again
    try:
        t0 = time.perf_counter()
        logger.info("compiling the hybavg engine (once per installation; cached in %s)", d)
        stages = _stages()
        bar = None
        if progress and sys.stderr.isatty() and logger.isEnabledFor(logging.INFO):
            from tqdm import tqdm

            bar = tqdm(total=len(stages), desc="hybavg engine", unit="stage", file=sys.stderr, leave=False)
        for label, fn in stages:
            if bar is not None:
                bar.set_postfix_str(label)
            fn()
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
        _cache.atomic_write(marker, b"ok\n")
        logger.info("compiled the hybavg engine in %.1f s", time.perf_counter() - t0)
    except BaseException:
        _done = False
        raise
