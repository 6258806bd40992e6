"""Time to first result: the one-time engine compile, a new model's first use, a warm new process.

Each case runs the `hybavg` command line in a fresh process (so the numbers include Python,
NumPy, SciPy, SymPy and Numba start-up), with its own cache directory:

- engine: `hybavg warmup` with an empty cache (the one-time compile of the engine);
- compare: `hybavg compare hopper` with the engine compiled but no model compiled;
- new model: `hybavg simulate` and `hybavg returnmap` of a 2-state model never seen before;
- warm: `hybavg returnmap hopper` again (everything cached).

Run: python benchmarks/bench_compile.py [--repeat 3]. Medians over the repeats.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

SRC = str(Path(__file__).resolve().parents[1] / "src")


def run(cache: Path, *args: str) -> float:
    env = dict(os.environ, HYBAVG_CACHE_DIR=str(cache), PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "hybavg", "--quiet", *args], env=env, check=True,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rows: dict[str, list[float]] = {"engine (once)": [], "first compare hopper": [], "first simulate, new model": [],
                                    "first returnmap, new model": [], "warm returnmap hopper": []}
    for rep in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            base = Path(tmp)
            cache = base / "cache"
            rows["engine (once)"].append(run(cache, "warmup"))
            engine = next(cache.glob("engine-*"))
            seeded = base / "seeded"
            seeded.mkdir(mode=0o700)
            shutil.copytree(engine, seeded / engine.name)
            rows["first compare hopper"].append(run(seeded, "compare", "hopper"))
            m = base / f"m{rep}.toml"
            m.write_text(model_text(rep))
            rows["first simulate, new model"].append(run(seeded, "simulate", str(m), "--x0", "th=0,r=1.5",
                                                         "--t-max", "20"))
            m2 = base / f"n{rep}.toml"
            m2.write_text(model_text(rep + 100))
            rows["first returnmap, new model"].append(run(seeded, "returnmap", str(m2)))
            run(seeded, "returnmap", "hopper")
            rows["warm returnmap hopper"].append(run(seeded, "returnmap", "hopper"))
    print(f"time to first result (wall clock, median of {args.repeat}; each a new process)")
    for k, v in rows.items():
        print(f"  {k:<30} {statistics.median(v):7.2f} s   (runs: {', '.join(f'{x:.2f}' for x in v)})")


if __name__ == "__main__":
    main()
