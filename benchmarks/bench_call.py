"""Per-call overhead of the Python layer: P(x) and P.jacobian(x) against the same compiled cycle
called from a compiled loop, in one process (the hopper's return map at a*, DOP853, rtol 1e-12).

Run: python benchmarks/bench_call.py [--cpu] [--rounds 15]. Prints, per call, the median and the
minimum over interleaved rounds (us) and the ratios API / compiled loop.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time
from collections.abc import Callable

import numpy as np
from numba import njit

import hybavg
from hybavg._engine import rmap
from hybavg._engine.contract import RM_OP_MAP

CLOCK = time.perf_counter


@njit
def _loop(n, md, U, PP, icfg, fcfg, ref, jac, out_U, out_J, out_X, info, st):
    acc = 0.0
    for _ in range(n):
        # one map evaluation: the batch entry point with one task, as P(x) calls it
        rmap.rm_batch(md, RM_OP_MAP, U, PP, icfg, fcfg, ref, jac, 1.0, 0, out_U, out_J, out_X, info, st, 0, 1)
        acc += out_U[0, 0]
    return acc


def main() -> None:
    global CLOCK
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cpu", action="store_true", help="process CPU time instead of wall clock")
    ap.add_argument("--model", default="hopper")
    ap.add_argument("--rounds", type=int, default=15, help="interleaved rounds (default 15)")
    args = ap.parse_args()
    if args.cpu:
        CLOCK = time.process_time
    P = hybavg.return_map(args.model)
    u = P.default_guess() * 1.1
    nc = P.dimension
    U, PP = u.reshape(1, nc), P._pk.reshape(1, -1)
    out_U, out_J = np.empty((1, nc)), np.empty((1, nc, nc))
    out_X, info, st = np.empty((1, len(P.reference))), np.zeros((1, 6)), np.zeros(1, dtype=np.int64)
    args_ = (P._md, U, PP, P._icfg, P._fcfg, P.reference)
    n = 2000
    cases: dict[str, Callable[[], object]] = {}
    for jac in (False, True):
        name = "P.jacobian(x)" if jac else "P(x)"
        _loop(1, *args_, jac, out_U, out_J, out_X, info, st)
        cases[f"{name} loop"] = lambda j=jac: _loop(n, *args_, j, out_U, out_J, out_X, info, st)
        cases[f"{name} raw"] = lambda j=jac: [rmap.rm_batch(P._md, RM_OP_MAP, U, PP, P._icfg, P._fcfg, P.reference, j,
                                                          1.0, 0, out_U, out_J, out_X, info, st, 0, 1)
                                              for _ in range(n)]
        cases[f"{name} api"] = ((lambda: [P.jacobian(u) for _ in range(n)]) if jac
                                else (lambda: [P(u) for _ in range(n)]))
    # interleaved rounds (every case once per round, in an order rotated from round to round), so
    # that all cases see the same machine load; per call, the median and the minimum over the rounds
    times: dict[str, list[float]] = {k: [] for k in cases}
    keys = list(cases)
    for fn in cases.values():
        fn()
    gc.disable()
    try:
        for r in range(args.rounds):
            for k in keys[r % len(keys):] + keys[:r % len(keys)]:
                t = CLOCK()
                cases[k]()
                times[k].append((CLOCK() - t) / n)
    finally:
        gc.enable()
    print(f"{args.model}: per call (us), median / min of {args.rounds} interleaved rounds of {n} calls")
    print(f"  {'':<16} {'compiled loop':>17} {'kernel from Python':>20} {'hybavg API':>17} {'API/loop':>15}")
    for name in ("P(x)", "P.jacobian(x)"):
        a, b, d = (times[f"{name} {w}"] for w in ("loop", "raw", "api"))
        med = [statistics.median(x) * 1e6 for x in (a, b, d)]
        low = [min(x) * 1e6 for x in (a, b, d)]
        print(f"  {name:<16} " + " ".join(f"{m:8.2f} /{lo:7.2f}" for m, lo in zip(med, low, strict=True))
              + f"   {med[2] / med[0]:5.2f}x / {low[2] / low[0]:4.2f}x")


if __name__ == "__main__":
    main()
