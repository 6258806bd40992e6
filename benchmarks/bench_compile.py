"""Time to first result: the one-time engine compile, a new model's first use, a warm new process.

Each case runs the `hybavg` command line in a fresh process (so the numbers include Python,
NumPy, SciPy, SymPy and Numba start-up), with its own cache directory:

- engine: `hybavg warmup` with an empty cache (the one-time compile of the engine);
- compare: `hybavg compare hopper` with the engine compiled but no model compiled;
- new model: `hybavg simulate` and `hybavg returnmap` of a 2-state model never seen before;
- warm: `hybavg returnmap hopper` again (everything cached).

Run: python benchmarks/bench_compile.py [--repeat 3]. Medians over the repeats.

``--breakdown`` instead compiles the engine once in this process (empty cache) and prints, stage
by stage of the warm-up, the CPU time (process time, steadier than the wall clock on a shared
machine) and, per compiled function, the CPU time of its own compile (its callees' compiles
subtracted) and the part of it spent in LLVM (optimisation and machine code).
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

SRC = str(Path(__file__).resolve().parents[1] / "src")


CPU: dict[str, list[float]] = {}


def run(cache: Path, *args: str, label: str = "") -> float:
    """Wall-clock seconds of one command in a new process (its CPU seconds, user + system, are
    recorded under ``label``: steadier than the wall clock on a shared machine)."""
    env = dict(os.environ, HYBAVG_CACHE_DIR=str(cache), PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "hybavg", "--quiet", *args], env=env, check=True,
                   stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if label:
        CPU.setdefault(label, []).append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return wall


def model_text(i: int) -> str:
    return textwrap.dedent(f"""
        name = "new-model-{i}"
        [state]
        phase = "th"
        slow = ["r"]
        [parameters]
        eps = 0.05
        [averaging]
        eps = "eps"
        fixed_point = {{ th = "2*pi", r = "{1 + i / 1000}" }}
        [flow]
        th = "1 + eps*sin(th)*r"
        r = "eps*r*({1 + i / 1000} - r)*cos(th)**2"
        [[guards]]
        name = "lap"
        expr = "th - 2*pi"
        direction = "rising"
        [guards.reset]
        th = "0"
        r = "r"
    """)


def breakdown() -> None:
    """The engine compile, stage by stage and function by function (see the module docstring)."""
    import collections

    os.environ["HYBAVG_CACHE_DIR"] = tempfile.mkdtemp(prefix="hybavg-bench-")
    sys.path.insert(0, SRC)
    from numba.core import event

    clock = time.process_time
    own: dict[str, float] = collections.defaultdict(float)
    llvm: dict[str, float] = collections.defaultdict(float)
    stack: list[list] = []  # [name, start, time of nested compiles]
    llvm_start: list[float] = []

    class Listener(event.Listener):
        def on_start(self, ev):  # type: ignore[no-untyped-def]
            if ev.kind == "numba:compile":
                f = ev.data["dispatcher"].py_func
                stack.append([f"{f.__module__.rsplit('.', 1)[-1]}.{f.__name__}", clock(), 0.0])
            else:
                llvm_start.append(clock())

        def on_end(self, ev):  # type: ignore[no-untyped-def]
            if ev.kind == "numba:compile":
                name, t0, nested = stack.pop()
                dt = clock() - t0
                own[name] += dt - nested
                if stack:
                    stack[-1][2] += dt
            else:
                llvm[stack[-1][0] if stack else "-"] += clock() - llvm_start.pop()

    event.register("numba:compile", Listener())
    event.register("numba:llvm_lock", Listener())
    from hybavg._engine import warmup

    warmup._done = True  # the stages below are the warm-up's, run one by one
    total = clock()
    for label, fn in warmup._stages():
        t0, c0 = time.perf_counter(), clock()
        fn()
        print(f"stage {label:<16} {clock() - c0:6.1f} s CPU ({time.perf_counter() - t0:.1f} s wall)")
    print(f"engine compile: {clock() - total:.1f} s CPU, of which LLVM {sum(llvm.values()):.1f} s")
    for name, t in sorted(own.items(), key=lambda kv: -kv[1])[:15]:
        print(f"  {name:<32} {t:6.2f} s CPU (LLVM {llvm[name]:5.2f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--breakdown", action="store_true", help="where the engine compile spends its time")
    args = ap.parse_args()
    if args.breakdown:
        breakdown()
        return
    rows: dict[str, list[float]] = {"engine (once)": [], "first compare hopper": [], "first simulate, new model": [],
                                    "first returnmap, new model": [], "warm returnmap hopper": []}
    for rep in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            base = Path(tmp)
            cache = base / "cache"
            rows["engine (once)"].append(run(cache, "warmup", label="engine (once)"))
            engine = next(cache.glob("engine-*"))
            seeded = base / "seeded"
            seeded.mkdir(mode=0o700)
            shutil.copytree(engine, seeded / engine.name)
            rows["first compare hopper"].append(run(seeded, "compare", "hopper", label="first compare hopper"))
            m = base / f"m{rep}.toml"
            m.write_text(model_text(rep))
            rows["first simulate, new model"].append(run(seeded, "simulate", str(m), "--x0", "th=0,r=1.5",
                                                         "--t-max", "20", label="first simulate, new model"))
            m2 = base / f"n{rep}.toml"
            m2.write_text(model_text(rep + 100))
            rows["first returnmap, new model"].append(run(seeded, "returnmap", str(m2),
                                                          label="first returnmap, new model"))
            run(seeded, "returnmap", "hopper")
            rows["warm returnmap hopper"].append(run(seeded, "returnmap", "hopper", label="warm returnmap hopper"))
    print(f"time to first result (wall clock, median of {args.repeat}; each a new process)")
    for k, v in rows.items():
        cpu = CPU.get(k, [math.nan])
        print(f"  {k:<30} {statistics.median(v):7.2f} s   (runs: {', '.join(f'{x:.2f}' for x in v)}; "
              f"CPU {statistics.median(cpu):.2f} s)")


if __name__ == "__main__":
    main()
