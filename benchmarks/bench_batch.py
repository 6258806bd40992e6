"""Where the time of ``P.batch`` goes, against the plain Numba loop, in one process.

For the hopper's return map over the N x N grid of ``python -m benchmarks`` (k in [0.2, 0.8], beta
in [5, 20], a0 = 1.25 k/beta; DOP853 at rtol = atol = 3e-10, max_step 0.02), with the model file's
tan guard (which the engine searches as its pole-free multiple), the pole-free guard written out, and the
tan guard with its pole inside its region (the engine's pole handling), interleaved rounds of:

- ``P.batch(U, params, workers=w)`` for w = 1, 2 (the whole Python call);
- the compiled batch kernel alone (``rm_batch`` over all tasks in one call, arrays made beforehand:
  no thread pool, no ranges, no parameter or result packing);
- ``plain_hopper.run_arrays`` (the arrays loop of benchmarks/plain_hopper.py) on 1 and 2 threads.

Run: python benchmarks/bench_batch.py [--grids 50,100] [--rounds 7] [--cpu]. Prints maps per second
(medians) and each case's ratio to the plain loop on as many threads, plus the steps per map of both.
With --cpu the clock is the process's CPU time (all threads), which a loaded machine disturbs less.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import hybavg  # noqa: E402
from benchmarks import plain_hopper as ph  # noqa: E402
from benchmarks.__main__ import ATOL, MAX_STEP, POLE_FREE, POLE_INSIDE, RTOL  # noqa: E402
from hybavg._engine import rmap  # noqa: E402
from hybavg._engine.contract import RM_OP_MAP  # noqa: E402
from hybavg.model.files import builtin_text, loads  # noqa: E402


def grid(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k, b = np.linspace(0.2, 0.8, n), np.linspace(5.0, 20.0, n)
    KK, BB = np.meshgrid(k, b, indexing="ij")
    K, B = np.ascontiguousarray(KK.ravel()), np.ascontiguousarray(BB.ravel())
    return K, B, 1.25 * K / B


def kernel_alone(R: hybavg.ReturnMap, A0: np.ndarray, params: dict[str, np.ndarray]
                 ) -> tuple[Callable[[], None], np.ndarray]:
    """The compiled batch over all tasks in one call, and its info array (column 1: steps)."""
    M = A0.shape[0]
    U = np.ascontiguousarray(A0[:, None])
    PK = R._compiled.kernel_params(R._param_matrix(params))
    oU, oJ, oX = np.empty((M, 1)), np.empty((M, 1, 1)), np.empty((M, len(R.reference)))
    info, st = np.zeros((M, 6)), np.zeros(M, dtype=np.int64)

    def run() -> None:
        rmap.rm_batch(R._md, RM_OP_MAP, U, PK, R._icfg, R._fcfg, R.reference, False, 1.0, 0,
                      oU, oJ, oX, info, st, 0, M)
    return run, info


def plain(A0: np.ndarray, K: np.ndarray, B: np.ndarray, w: int) -> None:
    numba.set_num_threads(w)
    try:
        ph.run_arrays(A0, K, B)
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)


def one_grid(n: int, rounds: int, clock: Callable[[], float], maps: dict[str, hybavg.ReturnMap]) -> None:
    K, B, A0 = grid(n)
    pr = {"k": K, "beta": B}
    cases: dict[str, Callable[[], object]] = {}
    infos = {}
    for w in (1, 2):
        for label, R in maps.items():
            cases[f"P.batch {label}, {w} thread(s)"] = lambda R=R, w=w: R.batch(A0[:, None], pr, workers=w)
        cases[f"plain arrays loop, {w} thread(s)"] = lambda w=w: plain(A0, K, B, w)
    for label, R in maps.items():
        cases[f"rm_batch alone {label}, 1 thread(s)"], infos[label] = kernel_alone(R, A0, pr)
    names = list(cases)
    for name in names:  # warm-up
        cases[name]()
    times: dict[str, list[float]] = {name: [] for name in names}
    for r in range(rounds):
        for name in names[r % len(names):] + names[: r % len(names)]:
            gc.collect()
            t0 = clock()
            cases[name]()
            times[name].append(clock() - t0)
    steps = ph.run_arrays(A0, K, B)[1].mean()
    print(f"grid {n} x {n}: steps/map plain {steps:.2f}, "
          + ", ".join(f"{label} {info[:, 1].mean():.2f}" for label, info in infos.items()))
    for name in names:
        ref = f"plain arrays loop, {name.split(', ')[-1]}"
        med = statistics.median(times[name])
        per_round = statistics.median(a / b for a, b in zip(times[ref], times[name], strict=True))
        print(f"  {name:40s} {A0.shape[0] / med:10,.0f} maps/s  {statistics.median(times[ref]) / med:.2f}x "
              f"of the plain loop (median of the per-round ratios {per_round:.2f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--grids", default="50,100", help="grid points per axis, comma-separated")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--cpu", action="store_true", help="process CPU time instead of wall clock")
    a = ap.parse_args()
    opts = {"rtol": RTOL, "atol": ATOL, "max_step": MAX_STEP}
    maps = {"tan guard": hybavg.return_map("hopper", **opts),
            "pole-free": hybavg.return_map(loads(builtin_text("hopper").replace(*POLE_FREE)), **opts),
            "pole inside": hybavg.return_map(loads(builtin_text("hopper").replace(*POLE_INSIDE)), **opts)}
    clock = time.process_time if a.cpu else time.perf_counter
    print(f"clock: {'process CPU time' if a.cpu else 'wall'}; medians of {a.rounds} interleaved rounds")
    for n in (int(s) for s in a.grids.split(",")):
        one_grid(n, a.rounds, clock, maps)


if __name__ == "__main__":
    main()
