"""Events per second of hybavg.simulate: the elastic ball (two states, one guard) for 10^4 .. 10^6
impacts (max_events), best of a few runs; prints microseconds per event (linear in the count)."""

from __future__ import annotations

import argparse
import time

import hybavg


def run(n: int) -> float:
    t = time.perf_counter()
    tr = hybavg.simulate("bouncing-ball", {"h": 1.0, "v": 0.0}, params={"e": 1.0}, t_max=1e12, max_events=n,
                         max_steps=100 * n)
    dt = time.perf_counter() - t
    assert tr.n_events == n, tr.message
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--counts", default="10000,100000,1000000")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    run(10)  # compile / load
    for n in (int(c) for c in args.counts.split(",")):
        best = min(run(n) for _ in range(args.repeat))
        print(f"{n:>9d} events: {best:8.2f} s  {best / n * 1e6:7.2f} us/event")


if __name__ == "__main__":
    main()
