"""Shared test configuration: deterministic hypothesis, Agg backend, a per-run model cache, and the
engine compiled once before the first test (by one process: see :func:`_compile_engine`)."""

from __future__ import annotations

import os
from collections.abc import Callable

import matplotlib
import pytest
from hypothesis import settings

matplotlib.use("Agg")

settings.register_profile("hybavg", derandomize=True, database=None, deadline=None, max_examples=50)
settings.load_profile("hybavg")

# Keep generated modules out of the user's cache unless the caller chose a place.
os.environ.setdefault("HYBAVG_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".hybavg-cache"))


# `ready`: the engine is compiled or loaded in this process.
_state = {"ready": False}


def _with_helper(ensure_engine: Callable[..., None]) -> Callable[..., None]:
    """``ensure_engine`` whose first call in this process, on a cold cache, starts a second process
    taking the compile's stages from the other end (as ``hybavg warmup`` does). One process compiles
    each stage (the library locks it, hybavg._engine.warmup): another worker, or a test that reaches
    the engine without having asked for it (a file wrongly listed in ``_ENGINE_FREE``), waits for
    the stages being compiled and loads them rather than compiling them again."""

    def first(*args: object, **kwargs: object) -> None:
        if _state["ready"]:
            ensure_engine(*args, **kwargs)
            return
        from hybavg._engine import warmup

        helpers = warmup.compile_in_background(processes=1)
        try:
            ensure_engine(*args, **kwargs)
        finally:
            for proc in helpers:
                proc.wait()
        _state["ready"] = True

    return first


def pytest_configure(config: pytest.Config) -> None:
    from hybavg._engine import warmup

    warmup.ensure_engine = _with_helper(warmup.ensure_engine)  # type: ignore[method-assign]


def _compile_engine() -> None:
    """Compile (or load) the engine, once per process, before the first test that needs it, so that no
    test's time or log records include the one-time engine compile (it is the setup of that test).

    With xdist every worker is a process of its own; the library lets one process compile each stage
    of the engine, and the others wait for it and then find it in the cache (see `_with_helper`).
    """
    from hybavg._engine import warmup

    warmup.ensure_engine()


# Files none of whose tests run the engine (pure SymPy, the model-file parser, documentation checks:
# checked by recording every call of ensure_engine while each file ran alone in a new process; in one
# process with other files a result remembered from an earlier file hides the call). Their tests
# do not wait for the engine: while one worker compiles it on a cold cache, the other runs these
# (they are handed out first, see below). A file listed here by mistake is still correct, only
# slower: its first call into the engine waits for the compile (the library's stage locks).
_ENGINE_FREE = frozenset({
    "tests/model/test_fuzz_model_files.py",
    "tests/model/test_hardening_input.py",
    "tests/model/test_model.py",
    "tests/model/test_modelwriter.py",
    "tests/model/test_parser.py",
    "tests/model/test_parser_fuzz.py",
    "tests/model/test_parser_fuzz_regressions.py",
    "tests/model/test_system_helpers.py",
    "tests/project/test_citations.py",
    "tests/project/test_docstrings.py",
    "tests/averaging/test_averaging.py",
    "tests/averaging/test_averaging_models.py",
    "tests/averaging/test_stability_units.py",
    "tests/averaging/test_compare_pairing.py",
    "tests/averaging/test_compare_slope.py",
})


def _needs_engine(nodeid: str) -> bool:
    return nodeid.split("::", 1)[0] not in _ENGINE_FREE


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """The engine before every test outside _ENGINE_FREE, and before its module's fixtures (some
    call the kernels directly, not through the library)."""
    if _needs_engine(item.nodeid):
        _compile_engine()


# ---------------------------------------------------------------------------------- xdist scheduling
# `--dist loadfile` sends whole files to workers, so that a module fixture is computed once. Three changes
# to it, all for the wall time of a run on few cores:
#
# * files that share per-process results form one unit: the derive tests meet the same SymPy
#   derivations and simplifications (remembered per process by hybavg.derive) in three files;
# * units are handed out costliest first (CPU seconds of a warm run, below; the other files after them,
#   in collection order), so that the run does not end with one worker on a long file while the
#   other idles. xdist's own order (most tests first) puts a file of 180 quick tests before one of 32
#   slow ones;
# * but the engine-free units (_ENGINE_FREE) right after the first unit: on a cold cache the first
#   worker compiles the engine for that unit while the others run these instead of waiting for it
#   (xdist gives each worker one unit to start with, and the next when it is nearly done).
_GROUPS = {
    "tests/studies/test_derive.py": "derive",
    "tests/studies/test_derive_numeric_fold.py": "derive",
    "tests/cli/test_derive.py": "derive",
}
_COSTLIEST_FIRST = (
    "derive",                                           # about 80 s CPU together
    "tests/studies/test_continuation_def1.py",          # 60 s
    "tests/simulation/test_return_map_random.py",       # 60 s on a cold cache (a new model each)
    "tests/simulation/test_event_storage.py",           # 36 s on a cold cache
    "tests/studies/test_continuation.py",               # 27 s
    "tests/engine/test_multiple_root_guards.py",        # 25 s on a cold cache
    "tests/averaging/test_averaging.py",                # 12 s
    "tests/report/test_report.py",
    "tests/project/test_benchmarks_smoke.py",           # a subprocess: its CPU is not the worker's
    "tests/engine/test_compile_cache.py",               # subprocesses
    "tests/cli/test_sweep.py",                          # subprocesses
    "tests/engine/test_event_throughput.py",
    "tests/cli/test_continuation.py",
    "tests/averaging/test_averaging_compare.py",
    "tests/averaging/test_averaging_models.py",
    "tests/simulation/test_simulate.py",
    "tests/studies/test_continuation_bifurcations.py",
    "tests/studies/test_sweep.py",
    "tests/engine/test_codegen.py",
    "tests/studies/test_sweep_dask.py",
)


def _unit(nodeid: str) -> str:
    path = nodeid.split("::", 1)[0]
    return _GROUPS.get(path, path)


def _engine_free_unit(paths: set[str]) -> bool:
    return all(p in _ENGINE_FREE for p in paths)


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    """Items in the order their units are handed out (see above); within a file, as written."""
    rank = {u: i for i, u in enumerate(_COSTLIEST_FIRST)}
    paths: dict[str, set[str]] = {}
    for it in items:
        paths.setdefault(_unit(it.nodeid), set()).add(it.nodeid.split("::", 1)[0])
    first_seen = {u: k for k, u in enumerate(paths)}
    by_cost = sorted(paths, key=lambda u: (rank.get(u, len(rank)), first_seen[u]))
    free = [u for u in by_cost if _engine_free_unit(paths[u])]
    engine = [u for u in by_cost if not _engine_free_unit(paths[u])]
    # the costliest unit that needs the engine first (its worker compiles the engine on a cold cache),
    # then every engine-free unit (for the other workers meanwhile), then the rest, costliest first
    position = {u: i for i, u in enumerate(engine[:1] + free + engine[1:])}
    order = {id(it): (position[_unit(it.nodeid)], k) for k, it in enumerate(items)}
    items.sort(key=lambda it: order[id(it)])


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config: pytest.Config, log: object) -> object:
    """`--dist loadfile` with the units above, in collection order."""
    if config.getvalue("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class _Units(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return _unit(nodeid)

    config.option.loadscopereorder = False
    return _Units(config, log)
