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
    P.fixed_point_batch(np.broadcast_to(fp.x2, (2, 1)), workers=1)
    P.batch(np.linspace(0.9, 1.1, 3) * a[0], workers=2)
    assert len(rmap.rm_batch.signatures) == 1, rmap.rm_batch.signatures


def test_every_simulation_path_shares_one_segment_specialisation() -> None:
    system = hybavg.load_model("bouncing-ball")
    x0 = {s: 0.5 for s in system.states}
    for method in ("DOP853", "RK45"):
        hybavg.simulate(system, x0, t_max=0.5, method=method)
    assert len(kernels.segment.signatures) == 1, kernels.segment.signatures
