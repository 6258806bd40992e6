"""Fixed point + Jacobian of the hopper's true return map: hybavg (compiled) against SciPy, same run.

Both sides run the same Newton iteration on P(a) = pi_2 R(Phi(tau, (0, a))) from the same guess with
the same tolerances (DOP853, rtol 1e-12, atol 1e-14; |P(a) - a| <= 1e-12):

- hybavg: ``return_map("hopper").fixed_point(guess)`` (variational equations and the saltation
  correction in compiled code, Newton compiled too);
- SciPy: ``solve_ivp(method="DOP853", events=liftoff)`` on the stance equations with the variational
  equation appended, the same saltation correction DR (I - F Dgamma/(Dgamma . F)) at the event, and
  the Newton loop in Python.

Both integrate the one column d(psi, a)/da0 of the variational matrix that DP needs (4 components),
so both control the error of the same quantities. SciPy's guard is the pole-free cos(psi) gamma; hybavg
uses the model file's omega tan(psi) - eps (k/a - beta) and its step caps after the pole cost it about
two steps more (29 against 27).

Prints the medians over repeats (the two sides timed in alternating blocks, each after one untimed
warm-up call, so that both see the same machine load) and the ratio (target: at least 100x). Run:

    PYTHONPATH=src python3 benchmarks/bench_fixed_point.py [--repeat 15] [--eps 2.0]
"""

from __future__ import annotations

import argparse
import gc
import math
import statistics
import time

import numpy as np
from scipy.integrate import solve_ivp

from hybavg.return_map import return_map

OMEGA, K, BETA, G = 50.0, 0.4, 10.0, 9.81
RTOL, ATOL, TOL = 1e-12, 1e-14, 1e-12


def scipy_fixed_point(eps: float, a0: float, maxiter: int = 50, jacobian: str = "variational"
                      ) -> tuple[float, float, int]:
    """Newton on the hopper's return map with SciPy; returns (a*, DP(a*), iterations).

    ``jacobian='variational'``: one solve per iteration with the variational equation and the
    saltation correction; ``'fd'``: P alone, DP by central differences (three solves per iteration).
    """

    def rhs(t, y):
        # y = (psi, a, X1, X2): X = d(psi, a)/d a0, the one column of the variational matrix
        # that DP needs (hybavg integrates the same N x nc matrix)
        psi, a, X1, X2 = y
        c, s = math.cos(psi), math.sin(psi)
        v = OMEGA * (a * BETA - K) * c
        # F = (omega + eps v sin psi/(omega a), -eps v cos psi/omega), PAPER_NOTES 1
        f1 = OMEGA + eps * v * s / (OMEGA * a)
        f2 = -eps * v * c / OMEGA
        # DF, by hand: with u = a beta - k, F1 = omega + eps u s c / a, F2 = -eps u c^2
        u = a * BETA - K
        d11 = eps * u * (c * c - s * s) / a
        d12 = eps * s * c * (BETA * a - u) / (a * a)
        d21 = 2 * eps * u * c * s
        d22 = -eps * BETA * c * c
        return [f1, f2, d11 * X1 + d12 * X2, d21 * X1 + d22 * X2]

    def liftoff(t, y):
        psi, a = y[0], y[1]
        # cos(psi) * gamma, pole-free; its falling zero in (pi/2, 3pi/2) is liftoff (PAPER_NOTES 5)
        return OMEGA * math.sin(psi) - eps * (K / a - BETA) * math.cos(psi)

    liftoff.terminal = True
    liftoff.direction = -1

    def P_and_DP(a: float) -> tuple[float, float]:
        sol = solve_ivp(rhs, (0.0, 10.0), [0.0, a, 0.0, 1.0], method="DOP853", rtol=RTOL,
                        atol=ATOL, events=liftoff)
        y = sol.y_events[0][0]
        psi, am = y[0], y[1]
        X = np.array([y[2], y[3]])
        F = np.array(rhs(0.0, y)[:2])
        # gamma = omega tan psi - eps (k/a - beta): Dgamma = (omega sec^2 psi, eps k / a^2)
        dg = np.array([OMEGA / math.cos(psi) ** 2, eps * K / am**2])
        S = np.eye(2) - np.outer(F, dg) / (dg @ F)
        Rv = math.sqrt(am * am * math.cos(psi) ** 2 - 2 * G * am * math.sin(psi) / OMEGA**2)
        dR = np.array([(-2 * am * am * math.cos(psi) * math.sin(psi) - 2 * G * am * math.cos(psi) / OMEGA**2),
                       (2 * am * math.cos(psi) ** 2 - 2 * G * math.sin(psi) / OMEGA**2)]) / (2 * Rv)
        return Rv, float(dR @ S @ X)

    def P_only(a: float) -> float:
        sol = solve_ivp(lambda t, y: rhs(t, [y[0], y[1], 0.0, 0.0])[:2], (0.0, 10.0), [0.0, a],
                        method="DOP853", rtol=RTOL, atol=ATOL, events=liftoff)
        psi, am = sol.y_events[0][0]
        return math.sqrt(am * am * math.cos(psi) ** 2 - 2 * G * am * math.sin(psi) / OMEGA**2)

    def P_and_FD(a: float) -> tuple[float, float]:
        h = 1e-6 * a
        return P_only(a), (P_only(a + h) - P_only(a - h)) / (2 * h)

    step = P_and_DP if jacobian == "variational" else P_and_FD
    a = a0
    for it in range(maxiter + 1):
        Pa, J = step(a)
        r = Pa - a
        if abs(r) <= TOL * max(1.0, abs(a)):
            return a, J, it
        a = a - r / (J - 1.0)
    raise RuntimeError("SciPy Newton did not converge")


def median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def paired_medians(fa, fb, repeat: int, inner_a: int = 20) -> tuple[float, float]:
    """Medians of fa and fb timed in alternating blocks (so that both see the same machine load);
    fa is repeated inner_a times per sample (it is much faster). Each block starts with one untimed
    call: the first call after the other side's run pays for cold caches (about 35 us for hybavg
    after a SciPy run, which is noise for SciPy's milliseconds), as any benchmark's warm-up does.
    The garbage collector is off while timing, as in timeit."""
    ta, tb = [], []
    enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeat):
            fa()
            t0 = time.perf_counter()
            for _ in range(inner_a):
                fa()
            ta.append((time.perf_counter() - t0) / inner_a)
            fb()
            t0 = time.perf_counter()
            fb()
            tb.append(time.perf_counter() - t0)
    finally:
        if enabled:
            gc.enable()
    return statistics.median(ta), statistics.median(tb)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--eps", type=float, default=2.0)
    args = ap.parse_args()
    eps = args.eps
    P = return_map("hopper", params={"eps": eps}, rtol=RTOL, atol=ATOL)
    astar = K / BETA
    P.fixed_point(astar)  # compile (or load from the disk cache) outside the timing
    P.batch([[astar]])
    print(f"hopper, eps = {eps}: DOP853 rtol {RTOL:g}, atol {ATOL:g}; Newton tol {TOL:g}; "
          f"medians of {args.repeat} paired samples")
    print(f"{'case':<44} {'hybavg':>11} {'scipy':>12} {'ratio':>7}   check")
    for start, guess in (("a*", astar), ("1.25 a*", 1.25 * astar)):
        fp = P.fixed_point(guess)
        for how in ("variational", "fd"):
            a_s, J_s, it_s = scipy_fixed_point(eps, guess, jacobian=how)
            t_h, t_s = paired_medians(lambda g=guess: P.fixed_point(g),
                                      lambda g=guess, how=how: scipy_fixed_point(eps, g, jacobian=how),
                                      args.repeat)
            check = (f"|a-a_s| = {abs(fp.point[0] - a_s):.1e}, |DP-DP_s| = {abs(fp.jacobian[0, 0] - J_s):.1e}, "
                     f"Newton iterations {fp.iterations}/{it_s}")
            label = f"fixed point + DP from {start} (scipy: {'variational' if how != 'fd' else 'central FD'})"
            print(f"{label:<44} {t_h * 1e6:>8.1f} us {t_s * 1e6:>9.1f} us {t_s / t_h:>6.0f}x   {check}")
    t_p = median_time(lambda: P(1.1 * astar), args.repeat)
    t_j = median_time(lambda: P.jacobian(1.1 * astar), args.repeat)
    pts = np.linspace(0.5 * astar, 1.5 * astar, 10_000)[:, None]
    t_b = median_time(lambda: P.batch(pts, jacobian=True), 3)
    print(f"one P(a): {t_p * 1e6:.1f} us; one P and DP: {t_j * 1e6:.1f} us; "
          f"batch of 10,000 with DP: {t_b * 1e3:.1f} ms ({t_b / 1e4 * 1e6:.2f} us per point)")


if __name__ == "__main__":
    main()
