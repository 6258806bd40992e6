"""Start-up cost of the command line and the package, each case a new process, with the engine
already compiled (unlike bench_compile.py, which compiles it first in an empty cache):

- import: ``python -c "import hybavg"``;
- numba-import: ``python -c "import numpy, numba"``, the floor of every command that runs compiled code;
- help: ``hybavg --help``;
- warm returnmap: ``hybavg returnmap hopper`` (engine and model cached, and the model's description:
  no SymPy);
- edited returnmap: ``hybavg returnmap FILE`` of the hopper's text with a comment never seen before
  (a model file just edited: engine and compiled model cached, the description not);
- warm compare: ``hybavg compare hopper`` (engine and models cached);
- first compare: ``hybavg compare hopper`` with only the engine in the cache;
- first simulate / first returnmap: a 2-state model never seen before (engine cached).

The engine is taken from ``$HYBAVG_CACHE_DIR`` (run ``hybavg warmup`` first): every case that
needs a cache without models gets a new temporary cache holding a copy of the engine.

``--src DIR`` (repeatable) measures other checkouts' ``src`` directories as well (e.g. the code
before a change): every repeat runs every checkout, in an order rotated from repeat to repeat, so
that all see the same machine load. Reports, per case and checkout, the median and minimum of the
CPU time (user + system of the process: steadier than the wall clock on a shared machine) and of
the wall clock, and the load average before and after.

Run: python benchmarks/bench_startup.py [--repeat 5] [--src DIR ...] [--cases warm-returnmap,import]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_compile import model_text  # noqa: E402  (the 2-state model of bench_compile.py)

SRC = str(Path(__file__).resolve().parents[1] / "src")
CASES = ("import", "numba-import", "help", "warm-returnmap", "edited-returnmap", "warm-compare", "first-compare",
         "first-simulate", "first-returnmap")


def run(src: str, cache: Path, argv: list[str]) -> tuple[float, float]:
    """(wall, CPU) seconds of one new process."""
    env = dict(os.environ, HYBAVG_CACHE_DIR=str(cache), PYTHONPATH=src)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, *argv], env=env, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime


def _hopper_text() -> str:
    return (Path(SRC) / "hybavg" / "model" / "builtins" / "hopper.toml").read_text(encoding="utf-8")


def seeded_cache(base: Path, shared: Path) -> Path:
    """A new cache directory holding a copy of every compiled engine of ``shared`` (no models)."""
    d = Path(tempfile.mkdtemp(dir=base))
    os.chmod(d, 0o700)
    for e in shared.glob("engine-*"):
        shutil.copytree(e, d / e.name)
    for f in shared.glob("hybavg_engine_*.py"):
        shutil.copy2(f, d / f.name)
    return d


def one(case: str, src: str, shared: Path, base: Path, serial: int) -> tuple[float, float]:
    cli = ["-m", "hybavg", "--quiet"]
    if case == "import":
        return run(src, shared, ["-c", "import hybavg"])
    if case == "numba-import":
        return run(src, shared, ["-c", "import numpy, numba"])
    if case == "help":
        return run(src, shared, ["-m", "hybavg", "--help"])
    if case == "warm-returnmap":
        return run(src, shared, [*cli, "returnmap", "hopper"])
    if case == "warm-compare":
        return run(src, shared, [*cli, "compare", "hopper"])
    if case == "edited-returnmap":
        m = base / f"edited{serial}.toml"
        m.write_text(f"# edit {serial} {time.time()!r}\n" + _hopper_text())
        return run(src, shared, [*cli, "returnmap", str(m)])
    cache = seeded_cache(base, shared)
    try:
        if case == "first-compare":
            return run(src, cache, [*cli, "compare", "hopper"])
        m = base / f"m{serial}.toml"
        m.write_text(model_text(500 + serial))
        if case == "first-simulate":
            return run(src, cache, [*cli, "simulate", str(m), "--x0", "th=0,r=1.5", "--t-max", "20"])
        return run(src, cache, [*cli, "returnmap", str(m)])
    finally:
        shutil.rmtree(cache, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--src", action="append", default=[], help="another checkout's src directory to measure too")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    args = ap.parse_args()
    shared = Path(os.environ.get("HYBAVG_CACHE_DIR") or Path.home() / ".cache" / "hybavg")
    srcs = [SRC, *args.src]
    cases = [c for c in args.cases.split(",") if c]
    unknown = set(cases) - set(CASES)
    if unknown:
        ap.error(f"unknown cases {sorted(unknown)}")
    for src in srcs:  # prime: byte code written, models of the warm cases compiled
        for case in ("warm-returnmap", "warm-compare"):
            if case in cases:
                run(src, shared, ["-m", "hybavg", "--quiet", *case.split("-")[1:], "hopper"])
    res: dict[tuple[str, str], list[tuple[float, float]]] = {}
    load0 = os.getloadavg()
    serial = 0
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeat):
            order = srcs[rep % len(srcs):] + srcs[:rep % len(srcs)]
            for case in cases:
                for src in order:
                    serial += 1
                    res.setdefault((case, src), []).append(one(case, src, shared, Path(tmp), serial))
    load1 = os.getloadavg()
    print(f"start-up, new processes, {args.repeat} repeats; load average {' '.join(f'{x:.1f}' for x in load0)} "
          f"at the start, {' '.join(f'{x:.1f}' for x in load1)} at the end")
    print(f"{'case':<16} {'src':<40} {'CPU median':>10} {'CPU min':>8} {'wall median':>11} {'wall min':>8}")
    for case in cases:
        for src in srcs:
            walls, cpus = zip(*res[(case, src)], strict=True)
            print(f"{case:<16} {src[-40:]:<40} {statistics.median(cpus):9.2f}s {min(cpus):7.2f}s "
                  f"{statistics.median(walls):10.2f}s {min(walls):7.2f}s")


if __name__ == "__main__":
    main()
