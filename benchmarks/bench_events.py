"""Events per second of hybavg.simulate: the elastic ball (two states, one guard) for 10^4 .. 10^6
impacts (max_events), best of a few runs.

    PYTHONPATH=src python -m benchmarks.bench_events [--counts 10000,100000,1000000] [--repeat 2]

Per count it prints the whole call, the part spent in the compiled event loop
(``_engine.kernels.run_events``, timed by wrapping it) and the rest (arguments, buffers, the result),
microseconds per event (linear in the count when the rest stays small), the process's peak
resident memory after the runs of that count, and what asking for every record afterwards costs
(``list(tr.events)``, ``list(tr.segments)``: the records are made only then).
"""

from __future__ import annotations

import argparse
import resource
import time
from typing import Any

import hybavg
from hybavg._engine import kernels

_loop = {"s": 0.0}
_run_events = kernels.run_events


def _timed_run_events(*args: Any) -> Any:
    t = time.perf_counter()
    try:
        return _run_events(*args)
    finally:
        _loop["s"] += time.perf_counter() - t


def run(n: int) -> tuple[float, float, float]:
    """(whole call, compiled loop, materialising every record) in seconds for n events."""
    _loop["s"] = 0.0
    t = time.perf_counter()
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, params={"e": 1.0}, t_max=1e12, max_events=n,
                         max_steps=100 * n)
    dt = time.perf_counter() - t
    assert tr.n_events == n, tr.message
    t = time.perf_counter()
    recs = len(list(tr.events)) + len(list(tr.segments))
    dm = time.perf_counter() - t
    assert recs == 2 * n + 1
    return dt, _loop["s"], dm


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", default="10000,100000,1000000")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    kernels.run_events = _timed_run_events
    try:
        run(10)  # compile / load
        print("   events |  simulate | us/event | compiled loop | rest   | peak RSS | list(events) + list(segments)")
        for n in (int(c) for c in args.counts.split(",")):
            best = min((run(n) for _ in range(args.repeat)), key=lambda r: r[0])
            total, loop, mat = best
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            print(f"{n:>9d} | {total:7.2f} s | {total / n * 1e6:8.2f} | {loop:11.2f} s | {total - loop:4.2f} s | "
                  f"{rss:5.0f} MB | {mat:6.2f} s")
    finally:
        kernels.run_events = _run_events


if __name__ == "__main__":
    main()
