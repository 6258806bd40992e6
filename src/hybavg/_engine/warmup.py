"""Compile every engine entry point once, ahead of its first real use, and say so.

The engine is compiled by Numba on the first call of each entry point with a cache miss and then
loaded from hybavg's cache (:mod:`hybavg._cache`). :func:`ensure_engine` runs once per process
before the first kernel call: when the engine's cache directory has no completion marker, it
announces the one-time compile on the ``hybavg`` logger (INFO), compiles every entry point for
the argument types the library passes (no model is involved), writes the marker and reports the
elapsed time. With a progress bar (tqdm) when ``progress`` is true and stderr is a terminal.

The compile is in stages (``_stages``), each compiled by one process at a time: a stage's compile
holds a lock in the engine's cache directory, and a process that needs the engine meanwhile
compiles the stages nobody holds and then waits for the others (and says so), loading what the
others compiled. :func:`compile_in_background` starts two processes taking the stages from both
ends, so that the compile uses two cores and a caller with engine-free work to do first
(``hybavg report``) overlaps it with that work.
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
from typing import Any

logger = logging.getLogger("hybavg")

_lock = threading.Lock()
_done = False

_MARKER = "engine.compiled"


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


#: the stages in the order one process compiles them; a second process (see
#: :func:`compile_in_background`) takes them from the other end
_ORDER = ("flow and events", "model calls", "return maps")


@contextlib.contextmanager
def _stage_lock(d: Path, label: str, wait: bool) -> Iterator[bool]:
    """Hold the lock of one compile stage (an advisory lock on a file in the engine's cache
    directory) for the block, which receives True; with ``wait`` false and the lock held by
    another process it receives False at once. With ``wait`` it waits (and says so). Where no lock
    can be taken (no ``fcntl``, a read-only cache) the block runs without one."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on this platform's CI
        yield True
        return
    try:
        fd = os.open(d / f"compile-{label.replace(' ', '-')}.lock", os.O_RDWR | os.O_CREAT, 0o600)
    except OSError:
        yield True
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not wait:
                yield False
                return
            t0 = time.perf_counter()
            logger.info("waiting for the hybavg engine compile in another process (%s; cached in %s)", label, d)
            fcntl.flock(fd, fcntl.LOCK_EX)
            logger.info("the hybavg engine compile in another process (%s) ended after %.1f s of waiting", label,
                        time.perf_counter() - t0)
        yield True
    finally:
        os.close(fd)  # releases the lock


def _stage_done(d: Path, label: str) -> Path:
    return d / f"stage-{label.replace(' ', '-')}.compiled"


def is_compiled() -> bool:
    """Whether this installation's engine is compiled and cached (its completion marker exists)."""
    from .. import _cache

    try:
        return (_cache.engine_dir() / _MARKER).is_file()
    except OSError:
        return False


def compile_in_background(processes: int = 2) -> list[subprocess.Popen]:
    """Start compiling the engine in two separate processes when it is not compiled yet and the
    cache persists across processes, and return them (none when nothing was started). The two
    take the stages from the two ends of the list, so on two cores the compile takes about the
    time of its largest stage (the step loop's call tree is compiled once, as a C function, and
    the return maps only call it: the stages share little code). A caller with other work to do
    first (the report's symbolic analysis, its models' own functions) overlaps it with the compile;
    its first kernel call waits for the stages still running (:func:`ensure_engine`) and loads them.
    With ``processes=1`` the one process takes the stages from the end that :func:`ensure_engine`
    (in the caller) does not start from."""
    from .. import _cache

    try:
        import fcntl  # noqa: F401  (without the stage locks the processes would compile the same stages)
    except ImportError:  # pragma: no cover - not on this platform's CI
        return []
    if _done or is_compiled() or not _cache.is_persistent():
        return []
    procs = []
    for order in ((_ORDER[::-1], _ORDER) if processes > 1 else (_ORDER[::-1],)):
        try:
            procs.append(subprocess.Popen([sys.executable, "-m", "hybavg._engine.warmup", *order],
                                          stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
        except OSError:
            break
    return procs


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
        _done = True  # nothing below calls back into the library, but a reentrant call must not recurse
        try:
            compile_stages(_ORDER, progress)
        except BaseException:
            _done = False
            raise


def compile_stages(order: tuple[str, ...] | list[str], progress: bool = False) -> None:
    """Compile the engine's stages in ``order``, each unless another process has compiled it or is
    compiling it (its lock is held): those are waited for at the end, so that on return every stage
    is compiled and cached; then the engine's completion marker is written."""
    from .. import _cache

    d = _cache.engine_dir()
    stages = dict(_stages())
    todo = [label for label in order if not _stage_done(d, label).is_file()]
    t0 = time.perf_counter()
    bar: list[Any] = []   # [] before the first compile of this call, then [tqdm bar or None]

    def run(label: str) -> None:
        """Compile one stage (its lock held) unless another process has; announce the first."""
        if _stage_done(d, label).is_file():
            return
        if not bar:
            logger.info("compiling the hybavg engine (once per installation; cached in %s)", d)
            show = progress and sys.stderr.isatty() and logger.isEnabledFor(logging.INFO)
            if show:
                from tqdm import tqdm
            bar.append(tqdm(total=len(todo), desc="hybavg engine", unit="stage", file=sys.stderr, leave=False)
                       if show else None)
        if bar[0] is not None:
            bar[0].set_postfix_str(label)
        stages[label]()
        _cache.atomic_write(_stage_done(d, label), b"ok\n")
        if bar[0] is not None:
            bar[0].update(1)

    busy = []
    for label in todo:
        with _stage_lock(d, label, wait=False) as mine:
            if mine:
                run(label)
            else:
                busy.append(label)
    for label in busy:                         # held by another process: wait, and take over if it stopped
        with _stage_lock(d, label, wait=True):
            run(label)
    _cache.atomic_write(d / _MARKER, b"ok\n")
    if bar:
        if bar[0] is not None:
            bar[0].close()
        logger.info("compiled the hybavg engine in %.1f s", time.perf_counter() - t0)


if __name__ == "__main__":  # python -m hybavg._engine.warmup STAGE ...: compile_in_background's processes
    from hybavg._engine import warmup as _warmup  # this module under its own name (one `_done`)

    _warmup.compile_stages(sys.argv[1:])
