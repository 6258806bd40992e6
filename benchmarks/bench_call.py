"""Per-call overhead of the Python layer: P(x) and P.jacobian(x) against the same compiled cycle
called from a compiled loop, in one process (the hopper's return map at a*, DOP853, rtol 1e-12).

Run: python benchmarks/bench_call.py [--cpu]. Prints medians (us per call) and the ratios.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time

import numpy as np
from numba import njit

import hybavg
from hybavg._engine import rmap
from hybavg._engine.contract import RM_OP_MAP

CLOCK = time.perf_counter


def median_time(fn, repeat: int, number: int) -> float:
    fn()
    out = []
    gc.disable()
    try:
        for _ in range(repeat):
            t = CLOCK()
            for _ in range(number):
                fn()
            out.append((CLOCK() - t) / number)
    finally:
        gc.enable()
    return statistics.median(out)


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
    args = ap.parse_args()
    if args.cpu:
        CLOCK = time.process_time
    P = hybavg.return_map(args.model)
    u = P.default_guess() * 1.1
    c = P._compiled
    nc = P.dimension
    U, PP = u.reshape(1, nc), P._pk.reshape(1, -1)
    out_U, out_J = np.empty((1, nc)), np.empty((1, nc, nc))
    out_X, info, st = np.empty((1, len(P.reference))), np.zeros((1, 6)), np.zeros(1, dtype=np.int64)
    args_ = (c.md, U, PP, P._icfg, P._fcfg, P.reference)
    rows = {}
    n = 2000
    for jac in (False, True):
        _loop(1, *args_, jac, out_U, out_J, out_X, info, st)
        t_loop = median_time(lambda j=jac: _loop(n, *args_, j, out_U, out_J, out_X, info, st), 11, 1) / n
        t_raw = median_time(lambda j=jac: rmap.rm_batch(c.md, RM_OP_MAP, U, PP, P._icfg, P._fcfg, P.reference, j,
                                                        1.0, 0, out_U, out_J, out_X, info, st, 0, 1), 11, 500)
        t_py = median_time((lambda: P.jacobian(u)) if jac else (lambda: P(u)), 11, 500)
        rows["P.jacobian(x)" if jac else "P(x)"] = (t_loop, t_raw, t_py)
    print(f"{args.model}: per call, median (us)        compiled loop   kernel from Python   hybavg API   API/loop")
    for k, (a, b, d) in rows.items():
        print(f"  {k:<36} {a * 1e6:12.2f} {b * 1e6:18.2f} {d * 1e6:14.2f} {d / a:9.2f}x")


if __name__ == "__main__":
    main()
