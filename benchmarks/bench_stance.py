"""Benchmark: one stance phase of the physical vertical hopper, hybavg's engine against scipy.

Integrates the stance of ``hopper-physical`` from touchdown (z = z0, zdot = -a omega) to liftoff
(falling zero of the stance acceleration) with DOP853 at the same tolerances in both codes, and
prints median times, step counts and the speed-up, all measured in this run.

    python3 benchmarks/bench_stance.py [--rtol 1e-10] [--atol 1e-12] [--a 0.03] [--cpu]

Three numbers for hybavg: the compiled segment called from a compiled loop (what a return map or
a sweep pays), the same called once from Python (adds the dispatch overhead of one call), and the
full ``hybavg.simulate`` call (result objects included).

C reference (the target: within 1.3x of a hand-written C DOP853; the C code is not part of hybavg):
a straight C transcription of the same DOP853 (same tableau, error norm, step control and
starting step, hence the same 11 steps), for this stance ODE, gcc -O2, timed
with CLOCK_PROCESS_CPUTIME_ID over 41 x 2000 stances, median. On the development machine (2 cores,
shared, load average 2-3.5): 5.2 us per stance without event location, 5.8 us with scipy-style
event location (sign test of the guard at each step end, dense output and Illinois on the falling
crossing). In the same sessions the compiled loop below took 7.3-7.9 us (process time, ``--cpu``), about
1.25-1.35x the C code with events, while it also samples every step's interpolant for the
crossing pairs and grazes that a step-end sign test misses. Wall-clock medians on a loaded machine
are noisier (8.6-16 us observed for the same build).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

import hybavg
from hybavg._codegen import compile_model
from hybavg.simulate import simulate

MIN = False
CLOCK = time.perf_counter


def median_time(fn, repeat: int, number: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = CLOCK()
        for _ in range(number):
            fn()
        times.append((CLOCK() - t0) / number)
    return min(times) if MIN else statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rtol", type=float, default=1e-10)
    ap.add_argument("--atol", type=float, default=1e-12)
    ap.add_argument("--a", type=float, default=0.03, help="touchdown energy coordinate")
    ap.add_argument("--nsamp", type=int, default=4, help="interpolant samples per step (event scan)")
    ap.add_argument("--cpu", action="store_true",
                    help="time with process CPU time instead of wall clock (steadier on a loaded machine)")
    args = ap.parse_args()
    global CLOCK
    if args.cpu:
        CLOCK = time.process_time

    system = hybavg.load_model("hopper-physical")
    t_c = time.perf_counter()
    cm = compile_model(system)
    from hybavg._engine import kernels
    from hybavg._engine.contract import INFO_NSTEPS, INFO_T, SEG_EVENT, W_Y

    md = kernels.bind(cm.md)  # the address of the compiled step loop, for kernels.call_segment
    p = cm.kernel_params(cm.params_array())
    omega, k, beta, eps, z0 = (system.params[n] for n in ("omega", "k", "beta", "eps", "z0"))
    y0 = np.array([z0, -args.a * omega])
    rtol, atol = args.rtol, args.atol
    stance = cm.mode_names.index("stance")
    W, GW, gg, info = kernels.make_workspace(md, 0)
    no_t = np.empty(0)
    no_y = np.empty((0, 2))
    seg = kernels.segment
    seg_jit = kernels.call_segment  # the same compiled code, called from compiled code
    Y = W_Y
    nsamp = args.nsamp

    def one_stance() -> int:
        W[Y, 0] = y0[0]
        W[Y, 1] = y0[1]
        return seg(md, stance, 0.0, 10.0, p, rtol, atol, math.inf, 0.0, 0, 0, nsamp, 100000, 2,
                   W, GW, gg, info, no_t, no_y)

    code = one_stance()
    t_compile = time.perf_counter() - t_c
    assert code == SEG_EVENT, code
    t_lo, z_lo, zd_lo = info[INFO_T], W[Y, 0], W[Y, 1]
    steps_ours = int(info[INFO_NSTEPS])

    @njit
    def loop(n, md, W, GW, gg, info, p, y0, rtol, atol, nsamp, no_t, no_y):
        acc = 0.0
        for _ in range(n):
            W[Y, 0] = y0[0]
            W[Y, 1] = y0[1]
            seg_jit(md, stance, 0.0, 10.0, p, rtol, atol, math.inf, 0.0, 0, 0, nsamp, 100000, 2,
                    W, GW, gg, info, no_t, no_y)
            acc += info[INFO_T]
        return acc

    n_loop = 2000
    loop(1, md, W, GW, gg, info, p, y0, rtol, atol, nsamp, no_t, no_y)
    t_loop = median_time(lambda: loop(n_loop, md, W, GW, gg, info, p, y0, rtol, atol, nsamp, no_t, no_y),
                         21, 1) / n_loop
    t_call = median_time(one_stance, 7, 500)
    x0 = {"z": float(y0[0]), "zdot": float(y0[1])}
    t_sim = median_time(lambda: simulate(cm, x0, mode="stance", t_max=10.0, max_events=1, rtol=rtol,
                                         atol=atol), 5, 50)

    def rhs(t, y):
        z, zd = y
        a = math.sqrt((z0 - z) ** 2 + (zd / omega) ** 2)
        return [zd, omega ** 2 * (z0 - z) + eps * k * zd / a - eps * beta * zd]

    def liftoff(t, y):
        return rhs(t, y)[1] if y[1] > 0 else 1.0

    liftoff.terminal = True  # type: ignore[attr-defined]
    liftoff.direction = -1  # type: ignore[attr-defined]

    def scipy_stance():
        return solve_ivp(rhs, (0.0, 10.0), y0, method="DOP853", rtol=rtol, atol=atol, events=liftoff)

    sol = scipy_stance()
    t_scipy = median_time(scipy_stance, 9, 10)
    steps_scipy = len(sol.t) - 1
    t_lo_s = sol.t_events[0][0]

    print(f"hopper-physical stance, a = {args.a}, rtol = {rtol:g}, atol = {atol:g}, DOP853")
    print(f"  first call (load/compile + run): {t_compile:.2f} s")
    print(f"  liftoff time: hybavg {t_lo:.15f}  scipy {t_lo_s:.15f}  (diff {abs(t_lo - t_lo_s):.1e})")
    print(f"  liftoff state: z = {z_lo:.15f}, zdot = {zd_lo:.15f}")
    print(f"  steps: hybavg {steps_ours}  scipy {steps_scipy}")
    print(f"  hybavg segment, compiled loop : {t_loop * 1e6:9.2f} us per stance")
    print(f"  hybavg segment, Python call   : {t_call * 1e6:9.2f} us per stance")
    print(f"  hybavg.simulate (full result) : {t_sim * 1e6:9.2f} us per stance")
    print(f"  scipy solve_ivp DOP853        : {t_scipy * 1e6:9.2f} us per stance")
    print(f"  speed-up (compiled loop / Python call / simulate): {t_scipy / t_loop:.0f}x / "
          f"{t_scipy / t_call:.0f}x / {t_scipy / t_sim:.0f}x")


if __name__ == "__main__":
    main()
