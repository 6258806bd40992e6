"""One table from one run: hybavg against scipy's solve_ivp and against a plain Numba loop.

    PYTHONPATH=src python -m benchmarks [--rounds 5] [--grid 100] [--skip-cold] [--quick]

The map throughout is the averageable hopper's return map P(a) (``return_map("hopper")``, the model
file's guard omega tan(psi) - eps (k/a - beta)) with DOP853 at rtol = atol = 3e-10 and max_step 0.02;
the grid is N x N over k in [0.2, 0.8] and beta in [5, 20] (k slowest), at a0 = 1.25 k/beta.

Rows (all but the fresh-process ones measured in this process, in interleaved rounds: every round
runs every case once, in an order rotated from round to round, so that all cases see the same
machine load; the table gives the medians, and each ratio of a batch to a plain loop is the median
over the rounds of that round's ratio, the two runs being seconds apart):

- one map P(a0) at the base parameters: hybavg's ``P(a)`` against ``solve_ivp(method="DOP853")``
  (same tolerances and max_step, the pole-free guard as the event; benchmarks/scipy_hopper.py);
- fixed point + Jacobian from 1.25 a*: ``P.fixed_point`` against Newton with scipy (DP from the
  variational equation and the saltation correction, the same iteration);
- the N x N sweep (``hybavg.sweep``: fixed points, multipliers and the averaged prediction at every
  point) against scipy's Newton at every point, estimated from a few points per round;
- fixed points with multipliers per second: ``P.fixed_point_batch`` over the grid from x2* = k/beta;
- maps per second over the grid on 1 and 2 cores: ``P.batch`` (the model's tan guard, which the engine
  searches as its pole-free multiple -cos(psi) gamma (hybavg._pole_free); the same model with the
  pole-free guard omega sin(psi) - eps (k/a - beta) cos(psi) written out; and with the tan guard's
  region widened to psi > 0.5, which holds its pole, so that the engine's pole handling runs) against the plain Numba
  prange loops of benchmarks/plain_hopper.py (same DOP853, same steps): a transcription with small
  arrays and loops over the tableau, and the same written out with the state in scalars;
- the first call in a fresh process (``return_map("hopper").fixed_point()`` after ``import hybavg``):
  warm (the current cache), with the engine cached but not the model, and cold (an empty
  temporary HYBAVG_CACHE_DIR: the engine's one-time compile, minutes; ``--skip-cold`` leaves it out).

Every answer is checked: each batch against the plain loop at rtol = atol = 1e-13 (at most 1e-10
apart, every status OK), hybavg's single results against scipy's.
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

SRC = str(Path(__file__).resolve().parents[1] / "src")
RTOL = ATOL = 3e-10
MAX_STEP = 0.02
TOL_CHECK = 1e-10
#: the tan guard with a region that holds its pole at pi/2 (tan > 0 on (0.5, pi/2): no other root there),
#: so that the engine searches tan as written and tells its pole from its roots (the built-in's region
#: lets it search the pole-free multiple, hybavg._pole_free)
POLE_INSIDE = ('where = ["psi > pi/2"', 'where = ["psi > 0.5"')
POLE_FREE = ('expr = "omega*tan(psi) - eps*(k/a - beta)"\ndirection = "rising"',
             'expr = "omega*sin(psi) - eps*(k/a - beta)*cos(psi)"\ndirection = "falling"')
FIRST_CALL = "import hybavg; hybavg.return_map('hopper').fixed_point()"


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba
    import scipy
    return (f"nproc {os.cpu_count()}, {cpu}; Python {platform.python_version()}, NumPy {np.__version__}, "
            f"SciPy {scipy.__version__}, Numba {numba.__version__}")


def load() -> str:
    try:
        return " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def timed(fn: Callable[[], object], number: int = 1) -> float:
    """Seconds per call of fn, over a block of ``number`` calls, with the garbage collector off."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        return (time.perf_counter() - t0) / number
    finally:
        if enabled:
            gc.enable()


def fresh_process(cache: Path) -> float:
    env = dict(os.environ, HYBAVG_CACHE_DIR=str(cache), PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", FIRST_CALL], env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def fmt_t(s: float) -> str:
    if s >= 1.0:
        return f"{s:.2f} s"
    if s >= 1e-3:
        return f"{s * 1e3:.1f} ms"
    return f"{s * 1e6:.1f} us"


def fmt_rate(r: float, unit: str) -> str:
    return f"{r:,.0f} {unit}/s"


class Bench:
    def __init__(self, n: int, rounds: int, scipy_points: int) -> None:
        import numba

        import hybavg
        from hybavg.model.files import builtin_text, loads

        from . import plain_hopper as ph
        from .scipy_hopper import ScipyHopper

        self.rounds = rounds
        self.ph = ph
        self.numba = numba
        k = np.linspace(0.2, 0.8, n)
        b = np.linspace(5.0, 20.0, n)
        self.k, self.b = k, b
        KK, BB = np.meshgrid(k, b, indexing="ij")
        self.K = np.ascontiguousarray(KK.ravel())
        self.B = np.ascontiguousarray(BB.ravel())
        self.A0 = 1.25 * self.K / self.B
        self.M = self.A0.shape[0]
        opts = {"rtol": RTOL, "atol": ATOL, "max_step": MAX_STEP}
        self.P = hybavg.return_map("hopper", **opts)
        text = builtin_text("hopper")
        assert POLE_FREE[0] in text
        self.Q = hybavg.return_map(loads(text.replace(*POLE_FREE)), **opts)
        assert POLE_INSIDE[0] in text
        self.T = hybavg.return_map(loads(text.replace(*POLE_INSIDE)), **opts)
        self.S = ScipyHopper(rtol=RTOL, atol=ATOL, max_step=MAX_STEP)
        self.astar = self.P.params["k"] / self.P.params["beta"]
        self.a0 = 1.25 * self.astar
        self.hybavg = hybavg
        self.scipy_points = scipy_points
        rng = np.random.default_rng(12)
        self.sample = rng.choice(self.M, size=min(scipy_points * rounds, self.M), replace=False)
        self.times: dict[str, list[float]] = {}
        self.checks: dict[str, str] = {}

    # ------------------------------------------------------------------ cases
    def params(self) -> dict[str, np.ndarray]:
        return {"k": self.K, "beta": self.B}

    def cases(self) -> list[tuple[str, Callable[[int], float]]]:
        P, Q, S, T = self.P, self.Q, self.S, self.T
        U = self.A0[:, None]
        G = (self.K / self.B)[:, None]
        c: list[tuple[str, Callable[[int], float]]] = [
            ("map/hybavg", lambda r: timed(lambda: P(self.a0), 200)),
            ("map/scipy", lambda r: timed(lambda: S.P(self.a0), 5)),
            ("fp/hybavg", lambda r: timed(lambda: P.fixed_point(self.a0), 20)),
            ("fp/scipy", lambda r: timed(lambda: S.fixed_point(self.a0), 1)),
            ("sweep/hybavg", lambda r: timed(self.sweep)),
            ("sweep/scipy", self.scipy_sweep_points),
        ]
        for w in (1, 2):
            c += [
                (f"fpb/{w}", lambda r, w=w: timed(lambda: P.fixed_point_batch(G, self.params(), workers=w))),
                (f"fpb125/{w}", lambda r, w=w: timed(lambda: P.fixed_point_batch(1.25 * G, self.params(),
                                                                                   workers=w))),
                (f"tan/{w}", lambda r, w=w: timed(lambda: P.batch(U, self.params(), workers=w))),
                (f"free/{w}", lambda r, w=w: timed(lambda: Q.batch(U, self.params(), workers=w))),
                (f"pole/{w}", lambda r, w=w: timed(lambda: T.batch(U, self.params(), workers=w))),
                (f"plain-arrays/{w}", lambda r, w=w: self.plain(self.ph.run_arrays, w)),
                (f"plain-scalar/{w}", lambda r, w=w: self.plain(self.ph.run, w)),
            ]
        return c

    def sweep(self) -> object:
        return self.hybavg.sweep("hopper", {"k": self.k, "beta": self.b}, rtol=RTOL, atol=ATOL, max_step=MAX_STEP,
                                 progress=False)

    def scipy_sweep_points(self, r: int) -> float:
        """Seconds per point of scipy's Newton from x2* = k/beta (a few grid points per round)."""
        from .scipy_hopper import ScipyHopper
        idx = self.sample[r * self.scipy_points:(r + 1) * self.scipy_points]
        tot = 0.0
        for i in idx:
            S = ScipyHopper(k=float(self.K[i]), beta=float(self.B[i]), rtol=RTOL, atol=ATOL, max_step=MAX_STEP)
            tot += timed(lambda S=S, i=i: S.fixed_point(float(self.K[i] / self.B[i])))
        return tot / max(1, len(idx))

    def plain(self, fn: Callable[..., object], threads: int) -> float:
        self.numba.set_num_threads(threads)
        try:
            return timed(lambda: fn(self.A0, self.K, self.B))
        finally:
            self.numba.set_num_threads(self.numba.config.NUMBA_NUM_THREADS)

    # ------------------------------------------------------------------ checks
    def check(self) -> None:
        ph = self.ph
        ref, _, st = ph.run(self.A0, self.K, self.B, rtol=1e-13, atol=1e-13)
        assert np.all(st == ph.OK), "reference loop failed"
        U = self.A0[:, None]
        for name, vals, ok, steps in (
                ("tan", *self._batch(self.P, U)), ("free", *self._batch(self.Q, U)),
                ("pole", *self._batch(self.T, U)),
                ("plain-arrays", *self._plain(ph.run_arrays)), ("plain-scalar", *self._plain(ph.run))):
            err = float(np.max(np.abs(vals - ref)))
            self.checks[name] = f"max err {err:.1e}, {steps:.2f} steps/map"
            assert ok and err <= TOL_CHECK, f"{name}: error {err:.2e} against the rtol-1e-13 reference"
        p_h, p_s = float(self.P(self.a0)[0]), self.S.P(self.a0)
        self.checks["map"] = f"abs(P - P_scipy) = {abs(p_h - p_s):.1e}"
        fp = self.P.fixed_point(self.a0)
        a_s, J_s, it_s = self.S.fixed_point(self.a0)
        self.checks["fp"] = (f"abs(a* - a*_scipy) = {abs(fp.point[0] - a_s):.1e}, abs(DP - DP_scipy) = "
                             f"{abs(fp.jacobian[0, 0] - J_s):.1e}, iterations {fp.iterations}/{it_s}")
        res = self.sweep()
        fb = self.P.fixed_point_batch((self.K / self.B)[:, None], self.params())
        same = np.array_equal(res.fixed_points, fb.points, equal_nan=True)  # type: ignore[attr-defined]
        nok = int(np.sum(fb.ok))
        errs = []
        from .scipy_hopper import ScipyHopper
        for i in self.sample[: self.scipy_points]:
            S = ScipyHopper(k=float(self.K[i]), beta=float(self.B[i]), rtol=RTOL, atol=ATOL, max_step=MAX_STEP)
            errs.append(abs(S.fixed_point(float(self.K[i] / self.B[i]))[0] - fb.points[i, 0]))
        self.checks["sweep"] = (f"{nok}/{self.M} converged; sweep = fixed_point_batch bit for bit: {same}; "
                                f"max abs(a* - a*_scipy) over {len(errs)} points {max(errs):.1e}")
        self.checks["fpb"] = f"{nok}/{self.M} converged, {fb.iterations.mean():.2f} Newton iterations"
        fb2 = self.P.fixed_point_batch(1.25 * (self.K / self.B)[:, None], self.params())
        d = float(np.nanmax(np.abs(fb2.points - fb.points)))
        self.checks["fpb125"] = (f"{int(np.sum(fb2.ok))}/{self.M} converged, {fb2.iterations.mean():.2f} Newton "
                                 f"iterations, max abs(a* - a*(from x2*)) {d:.1e}")

    def _batch(self, R: object, U: np.ndarray) -> tuple[np.ndarray, bool, float]:
        from hybavg.return_map import run_batch
        res = R.batch(U, self.params())  # type: ignore[attr-defined]
        # the step counts (the compiled batch's info column 1)
        M = self.M
        out_U, out_J, out_X = np.empty((M, 1)), np.empty((M, 1, 1)), np.empty((M, 2))
        info, status = np.zeros((M, 6)), np.zeros(M, dtype=np.int64)
        PP = R._param_matrix(self.params())  # type: ignore[attr-defined]
        run_batch(R._compiled.md, 0, np.ascontiguousarray(U), R._compiled.kernel_params(PP),  # type: ignore[attr-defined]
                  R._icfg, R._fcfg, R.reference, False, 1.0, 0, out_U, out_J, out_X, info, status)  # type: ignore[attr-defined]
        return res.values[:, 0], bool(res.success), float(info[:, 1].mean())

    def _plain(self, fn: Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, bool, float]:
        v, steps, st = fn(self.A0, self.K, self.B)
        return v, bool(np.all(st == self.ph.OK)), float(steps.mean())

    # ------------------------------------------------------------------ run
    def run(self) -> None:
        cases = self.cases()
        for _, fn in cases:  # warm-up: compile or load everything outside the timing
            fn(0)
        for r in range(self.rounds):
            order = cases[r % len(cases):] + cases[: r % len(cases)]
            for name, fn in order:
                self.times.setdefault(name, []).append(fn(r))

    def med(self, name: str) -> float:
        return statistics.median(self.times[name])

    def paired(self, name: str, ref: str) -> float:
        """Median over the rounds of the rate of ``name`` against ``ref`` in the same round (their
        runs are minutes closer than the rounds are to each other: a shared machine's drift cancels)."""
        return statistics.median(r / t for t, r in zip(self.times[name], self.times[ref], strict=True))


def first_calls(rounds: int, skip_cold: bool) -> dict[str, list[float]]:
    from hybavg import _cache
    out: dict[str, list[float]] = {"warm": [], "model": [], "cold": []}
    engine = _cache.engine_dir()
    for _ in range(rounds):
        out["warm"].append(fresh_process(_cache.cache_root()))
        with tempfile.TemporaryDirectory() as tmp:
            seeded = Path(tmp) / "seeded"
            seeded.mkdir(mode=0o700)
            shutil.copytree(engine, seeded / engine.name)
            out["model"].append(fresh_process(seeded))
    if not skip_cold:
        with tempfile.TemporaryDirectory() as tmp:
            cold = Path(tmp) / "cold"
            cold.mkdir(mode=0o700)
            out["cold"].append(fresh_process(cold))
    return out


def table(b: Bench, fc: dict[str, list[float]], n: int, load0: str, load1: str, skip_cold: bool) -> str:
    M = b.M
    L = []
    w = L.append
    w(f"hybavg benchmarks: hopper P(a), DOP853 rtol = atol = {RTOL:g}, max_step {MAX_STEP}; grid {n} x {n} "
      f"(k, beta), a0 = 1.25 k/beta")
    w(f"machine: {machine()}")
    w(f"load average (1, 5, 15 min): {load0} at the start, {load1} at the end; medians of {b.rounds} "
      "interleaved rounds; a ratio to the plain loop is the median of the rounds' ratios (each P.batch "
      "against the plain loop of its round)")
    w("")
    w("| measurement | hybavg | reference | ratio | check |")
    w("| --- | --- | --- | --- | --- |")
    t_h, t_s = b.med("map/hybavg"), b.med("map/scipy")
    w(f"| one map P(a0), a0 = 1.25 a* | {fmt_t(t_h)} | scipy {fmt_t(t_s)} | {t_s / t_h:.0f}x faster | "
      f"{b.checks['map']} |")
    t_h, t_s = b.med("fp/hybavg"), b.med("fp/scipy")
    w(f"| fixed point + Jacobian from 1.25 a* | {fmt_t(t_h)} | scipy {fmt_t(t_s)} | {t_s / t_h:.0f}x faster | "
      f"{b.checks['fp']} |")
    t_h, t_s = b.med("sweep/hybavg"), b.med("sweep/scipy") * M
    w(f"| {n} x {n} sweep (hybavg.sweep: fixed points, multipliers, prediction) | {fmt_t(t_h)} | "
      f"scipy {fmt_t(t_s)} (est.: {b.scipy_points} points per round x {M}) | {t_s / t_h:.0f}x faster | "
      f"{b.checks['sweep']} |")
    for wk in (1, 2):
        cores = f"{wk} core{'s' if wk > 1 else ''}"
        w(f"| fixed points with multipliers, {cores} (fixed_point_batch from x2* = k/beta, as the sweep) | "
          f"{fmt_rate(M / b.med(f'fpb/{wk}'), 'points')} | | | {b.checks['fpb']} |")
        w(f"| fixed points with multipliers, {cores} (fixed_point_batch from 1.25 x2*) | "
          f"{fmt_rate(M / b.med(f'fpb125/{wk}'), 'points')} | | | {b.checks['fpb125']} |")
    for wk in (1, 2):
        cores = f"{wk} core{'s' if wk > 1 else ''}"
        arr, sc = M / b.med(f"plain-arrays/{wk}"), M / b.med(f"plain-scalar/{wk}")
        w(f"| maps/s, {cores}: plain Numba prange loop (arrays, tableau loops) | | {fmt_rate(arr, 'maps')} | | "
          f"{b.checks['plain-arrays']} |")
        w(f"| maps/s, {cores}: plain Numba prange loop (written out, scalars) | | {fmt_rate(sc, 'maps')} | | "
          f"{b.checks['plain-scalar']} |")
        for key, label in (("tan", "tan guard (model file; searched as its pole-free multiple)"),
                           ("free", "pole-free guard"),
                           ("pole", "tan guard with its pole in its region (psi > 0.5; the engine's pole handling)")):
            r = M / b.med(f"{key}/{wk}")
            ra, rs = b.paired(f"{key}/{wk}", f"plain-arrays/{wk}"), b.paired(f"{key}/{wk}", f"plain-scalar/{wk}")
            w(f"| maps/s, {cores}: P.batch, {label} | {fmt_rate(r, 'maps')} | | {ra:.2f}x arrays loop, "
              f"{rs:.2f}x written-out loop | {b.checks[key]} |")
    L += fresh_rows(fc, skip_cold)
    return "\n".join(L)


def fresh_rows(fc: dict[str, list[float]], skip_cold: bool) -> list[str]:
    L = []
    if fc["warm"]:
        L.append(f"| first call in a fresh process, warm cache | {fmt_t(statistics.median(fc['warm']))} | | | "
                 f"`{FIRST_CALL}`, {len(fc['warm'])} runs |")
        L.append(f"| first call in a fresh process, engine cached, model not | "
                 f"{fmt_t(statistics.median(fc['model']))} | | | {len(fc['model'])} runs |")
    if fc["cold"]:
        L.append(f"| first call in a fresh process, cold (empty cache: engine compile) | {fmt_t(fc['cold'][0])} "
                 "| | | 1 run |")
    elif skip_cold:
        L.append("| first call in a fresh process, cold | not measured (--skip-cold) | | | |")
    return L


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds (default 5)")
    ap.add_argument("--grid", type=int, default=100, help="grid points per axis (default 100)")
    ap.add_argument("--scipy-points", type=int, default=4, help="grid points per round for scipy's sweep estimate")
    ap.add_argument("--skip-cold", action="store_true", help="leave out the cold first call (an engine compile)")
    ap.add_argument("--no-fresh", action="store_true", help="leave out every fresh-process measurement")
    ap.add_argument("--fresh-only", action="store_true", help="only the fresh-process rows (with the cold one "
                    "unless --skip-cold)")
    ap.add_argument("--quick", action="store_true", help="tiny sizes (a smoke test): 4 x 4 grid, 1 round, no fresh "
                    "processes")
    args = ap.parse_args(argv)
    if args.quick:
        args.grid, args.rounds, args.scipy_points, args.no_fresh = 4, 1, 1, True
    load0 = load()
    if args.fresh_only:
        fc = first_calls(min(args.rounds, 3), args.skip_cold)
        print(f"machine: {machine()}\nload average (1, 5, 15 min): {load0} at the start, {load()} at the end\n")
        print("| measurement | hybavg | reference | ratio | check |\n| --- | --- | --- | --- | --- |")
        print("\n".join(fresh_rows(fc, args.skip_cold)))
        return
    b = Bench(args.grid, args.rounds, args.scipy_points)
    b.check()
    b.run()
    fc: dict[str, list[float]] = {"warm": [], "model": [], "cold": []}
    if not args.no_fresh:
        fc = first_calls(min(args.rounds, 3), args.skip_cold)
    print(table(b, fc, args.grid, load0, load(), args.skip_cold and not args.no_fresh))


if __name__ == "__main__":
    main()
