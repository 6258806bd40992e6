"""The engine is compiled once: every library path reaches each compiled entry point with the same
argument types, so that Numba compiles (and caches) one specialisation of each, not one per path.
A second specialisation would be a second full compile of the engine's return-map code on first use."""

from __future__ import annotations

import numpy as np

import hybavg
from hybavg._engine import kernels, rmap


def test_every_return_map_path_shares_one_batch_specialisation() -> None:
    P = hybavg.return_map("hopper")
    a = P.default_guess()
    P(a)
    P.jacobian(a)
    fp = P.fixed_point()
    ro = np.array([[a[0] * 0.9], [a[0] * 1.1]])
    ro.flags.writeable = False  # a read-only batch (e.g. a broadcast view) takes the same path
    P.batch(ro, jacobian=True, workers=1)
    P.fixed_point_batch(np.broadcast_to(fp.point, (2, 1)), workers=1)
    P.batch(np.linspace(0.9, 1.1, 3) * a[0], workers=2)
    assert len(rmap.rm_batch.signatures) == 1, rmap.rm_batch.signatures


def test_every_simulation_path_shares_one_segment_specialisation() -> None:
    system = hybavg.load_model("bouncing-ball")
    x0 = {s: 0.5 for s in system.states}
    for method in ("DOP853", "RK45"):
        hybavg.simulate(system, x0, t_max=0.5, method=method)
    # the entry point simulate calls; the step loop (kernels.segment) is compiled inside it, so its own
    # dispatcher holds no signature when the engine was loaded from the cache
    assert len(kernels.run_events.signatures) == 1, kernels.run_events.signatures


def test_engine_codegen_options_are_part_of_the_engine_hash_and_leave_numba_as_it_was(monkeypatch) -> None:
    from numba.core import config

    from hybavg import _cache

    before = config.LOOP_VECTORIZE
    hybavg.simulate(hybavg.load_model("bouncing-ball"), {"h": 1.0, "v": 0.0}, t_max=0.5)
    assert config.LOOP_VECTORIZE == before  # set only while an engine module is optimised
    h = _cache.engine_hash()
    _cache.engine_hash.cache_clear()
    monkeypatch.setattr(_cache, "ENGINE_CODEGEN", _cache.ENGINE_CODEGEN + ",other")
    try:
        assert _cache.engine_hash() != h
    finally:
        _cache.engine_hash.cache_clear()
        monkeypatch.undo()
        assert _cache.engine_hash() == h
