"""The reference for the batch throughput: a plain Numba DOP853 loop over a parameter grid (prange),
with the averageable hopper's flow, guard and reset written by hand. Not part of hybavg.

The map is the one ``return_map("hopper")`` computes: from (psi, a) = (0, a0) integrate the stance
flow eq. (vertHopVF) with the a-equation's 1/omega (docs/paper-notes.md),

    v = omega (a beta - k) cos psi,  psi' = omega + eps v sin psi / (omega a),  a' = -eps v cos psi / omega,

i.e. with u = a beta - k: psi' = omega + eps u cos psi sin psi / a, a' = -eps u cos^2 psi, to liftoff,
the zero of the guard eq. (vertHopGuard) with psi in (pi/2, 3 pi/2), and apply the reset
a+ = sqrt(a^2 cos^2 psi - 2 g a sin psi / omega^2). The guard is used in its pole-free form
G = cos(psi) (omega tan psi - eps (k/a - beta)) = omega sin psi - eps (k/a - beta) cos psi: cos psi < 0
on the liftoff branch, so the rising zero of the tan form is the falling zero of G.

The integrator is DOP853 as in scipy's solve_ivp (Hairer, Norsett & Wanner, Solving ODEs I,
Sec. II.10; coefficients from scipy's ``dop853_coefficients``, step control, starting step and
error norm as in scipy, the step bounded by max_step): the same steps as hybavg's engine takes on
a pole-free guard. Events as in scipy: a sign test of G at each step end; in the step where G falls
through zero, the dense output (three extra stages) and the Illinois method on the interpolant to
4 ulps of theta. The stages are written out from the tableau (generated text, zero weights
skipped) with the state as scalars: the fastest plain code for this map.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange
from scipy.integrate._ivp import dop853_coefficients as _dc

SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
EXPO = -1.0 / 8.0  # -1 / (error estimator order 7 + 1)
EPS = 2.220446049250313e-16

# status codes (hybavg's numbering where it has one)
OK, NOT_REACHED, MAX_STEPS, STEP_UNDERFLOW = 0, 1, 2, 5


@njit(inline="always")
def flow(psi, a, omega, k, beta, eps):
    """The stance flow, by hand (see the module docstring)."""
    c = math.cos(psi)
    s = math.sin(psi)
    u = a * beta - k
    return omega + eps * u * c * s / a, -eps * u * c * c


@njit(inline="always")
def guard(psi, a, omega, k, beta, eps):
    """omega sin psi - eps (k/a - beta) cos psi: cos psi times the model's tan guard."""
    return omega * math.sin(psi) - eps * (k / a - beta) * math.cos(psi)


def _lin(terms: list[tuple[float, str]]) -> str:
    return " + ".join(f"{c!r} * {v}" for c, v in terms if c != 0.0)


def _source() -> str:
    """The text of ``hopper_map``: DOP853 written out from scipy's tableau."""
    A, B, E3, E5, D = _dc.A, _dc.B, _dc.E3, _dc.E5, _dc.D
    ind = "    "
    L: list[str] = []
    w = L.append

    def stage(s: int, lo: int, hi: int, target: str = "t") -> None:
        for comp in ("p", "a"):
            terms = _lin([(float(A[s, j]), f"K{j}{comp}") for j in range(lo, hi)])
            w(f"{ind * 3}{target}{comp} = y{comp} + hh * ({terms})")

    w("def hopper_map(a0, omega, k, beta, eps, g, rtol, atol, max_step, t_end, max_steps):")
    w(f"{ind}yp = 0.0")
    w(f"{ind}ya = a0")
    w(f"{ind}t = 0.0")
    w(f"{ind}K0p, K0a = flow(yp, ya, omega, k, beta, eps)")
    # starting step: Hairer-Norsett-Wanner II.4 as scipy's select_initial_step (order 7)
    w(f"{ind}sp = atol + abs(yp) * rtol")
    w(f"{ind}sa = atol + abs(ya) * rtol")
    w(f"{ind}d0 = math.sqrt(((yp / sp) ** 2 + (ya / sa) ** 2) / 2.0)")
    w(f"{ind}d1 = math.sqrt(((K0p / sp) ** 2 + (K0a / sa) ** 2) / 2.0)")
    w(f"{ind}h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1")
    w(f"{ind}h0 = min(h0, t_end)")
    w(f"{ind}f1p, f1a = flow(yp + h0 * K0p, ya + h0 * K0a, omega, k, beta, eps)")
    w(f"{ind}d2 = math.sqrt((((f1p - K0p) / sp) ** 2 + ((f1a - K0a) / sa) ** 2) / 2.0) / h0")
    w(f"{ind}if d1 <= 1e-15 and d2 <= 1e-15:")
    w(f"{ind * 2}h1 = max(1e-6, h0 * 1e-3)")
    w(f"{ind}else:")
    w(f"{ind * 2}h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)")
    w(f"{ind}h = min(100.0 * h0, h1, t_end, max_step)")
    w(f"{ind}G0 = guard(yp, ya, omega, k, beta, eps)")
    w(f"{ind}nsteps = 0")
    w(f"{ind}while True:")
    w(f"{ind * 2}if t >= t_end:")
    w(f"{ind * 3}return math.nan, nsteps, NOT_REACHED")
    w(f"{ind * 2}if nsteps >= max_steps:")
    w(f"{ind * 3}return math.nan, nsteps, MAX_STEPS")
    w(f"{ind * 2}min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)")
    w(f"{ind * 2}if h > max_step:")
    w(f"{ind * 3}h = max_step")
    w(f"{ind * 2}if h < min_step:")
    w(f"{ind * 3}h = min_step")
    w(f"{ind * 2}rejected = False")
    w(f"{ind * 2}while True:")
    w(f"{ind * 3}if h < min_step:")
    w(f"{ind * 4}return math.nan, nsteps, STEP_UNDERFLOW")
    w(f"{ind * 3}t_new = min(t + h, t_end)")
    w(f"{ind * 3}hh = t_new - t")
    for s in range(1, 12):
        stage(s, 0, s)
        w(f"{ind * 3}K{s}p, K{s}a = flow(tp, ta, omega, k, beta, eps)")
    for comp in ("p", "a"):
        terms = _lin([(float(B[j]), f"K{j}{comp}") for j in range(12)])
        w(f"{ind * 3}z{comp} = y{comp} + hh * ({terms})")
    w(f"{ind * 3}K12p, K12a = flow(zp, za, omega, k, beta, eps)")
    # error norm (scipy's _estimate_error_norm): E3/E5 weigh K_0 .. K_12
    for comp in ("p", "a"):
        w(f"{ind * 3}sc{comp} = atol + max(abs(y{comp}), abs(z{comp})) * rtol")
        w(f"{ind * 3}e5{comp} = ({_lin([(float(E5[j]), f'K{j}{comp}') for j in range(13)])}) / sc{comp}")
        w(f"{ind * 3}e3{comp} = ({_lin([(float(E3[j]), f'K{j}{comp}') for j in range(13)])}) / sc{comp}")
    w(f"{ind * 3}n5 = e5p * e5p + e5a * e5a")
    w(f"{ind * 3}n3 = e3p * e3p + e3a * e3a")
    w(f"{ind * 3}if n5 == 0.0 and n3 == 0.0:")
    w(f"{ind * 4}err = 0.0")
    w(f"{ind * 3}else:")
    w(f"{ind * 4}err = hh * n5 / math.sqrt((n5 + 0.01 * n3) * 2.0)")
    w(f"{ind * 3}if err < 1.0:")
    w(f"{ind * 4}factor = MAX_FACTOR if err == 0.0 else min(MAX_FACTOR, SAFETY * err ** EXPO)")
    w(f"{ind * 4}if rejected:")
    w(f"{ind * 5}factor = min(1.0, factor)")
    w(f"{ind * 4}h_next = hh * factor")
    w(f"{ind * 4}break")
    w(f"{ind * 3}h = hh * max(MIN_FACTOR, SAFETY * err ** EXPO)")
    w(f"{ind * 3}rejected = True")
    w(f"{ind * 2}nsteps += 1")
    w(f"{ind * 2}G1 = guard(zp, za, omega, k, beta, eps)")
    w(f"{ind * 2}if G0 >= 0.0 and G1 <= 0.0:")
    # dense output: three extra stages and the coefficients F0 .. F6 (scipy's Dop853DenseOutput)
    for s in range(13, 16):
        for comp in ("p", "a"):
            terms = _lin([(float(A[s, j]), f"K{j}{comp}") for j in range(s)])
            w(f"{ind * 3}t{comp} = y{comp} + hh * ({terms})")
        w(f"{ind * 3}K{s}p, K{s}a = flow(tp, ta, omega, k, beta, eps)")
    for comp in ("p", "a"):
        w(f"{ind * 3}F0{comp} = z{comp} - y{comp}")
        w(f"{ind * 3}F1{comp} = hh * K0{comp} - F0{comp}")
        w(f"{ind * 3}F2{comp} = 2.0 * F0{comp} - hh * (K12{comp} + K0{comp})")
        for r in range(4):
            w(f"{ind * 3}F{3 + r}{comp} = hh * ({_lin([(float(D[r, j]), f'K{j}{comp}') for j in range(16)])})")
    w(f"{ind * 3}th, xp, xa = _root(yp, ya, F0p, F1p, F2p, F3p, F4p, F5p, F6p, F0a, F1a, F2a, F3a, F4a, F5a, "
      "F6a, G0, G1, omega, k, beta, eps)")
    w(f"{ind * 3}if 0.5 * math.pi < xp < 1.5 * math.pi:")
    w(f"{ind * 4}c = math.cos(xp)")
    w(f"{ind * 4}return math.sqrt(xa * xa * c * c - 2.0 * g * xa * math.sin(xp) / (omega * omega)), nsteps, OK")
    w(f"{ind * 2}yp = zp")
    w(f"{ind * 2}ya = za")
    w(f"{ind * 2}K0p = K12p")
    w(f"{ind * 2}K0a = K12a")
    w(f"{ind * 2}t = t_new")
    w(f"{ind * 2}G0 = G1")
    w(f"{ind * 2}h = h_next")
    return "\n".join(L) + "\n"


@njit(inline="always")
def _interp(y0, F0, F1, F2, F3, F4, F5, F6, x):
    """scipy's Dop853DenseOutput at theta = x (nested form)."""
    acc = F6 * x
    acc = (acc + F5) * (1.0 - x)
    acc = (acc + F4) * x
    acc = (acc + F3) * (1.0 - x)
    acc = (acc + F2) * x
    acc = (acc + F1) * (1.0 - x)
    acc = (acc + F0) * x
    return y0 + acc


@njit
def _root(yp, ya, F0p, F1p, F2p, F3p, F4p, F5p, F6p, F0a, F1a, F2a, F3a, F4a, F5a, F6a, G0, G1,
          omega, k, beta, eps):
    """Falling zero of G on the step's interpolant: Illinois regula falsi on [0, 1] to 4 ulps."""
    lo, flo, hi, fhi = 0.0, G0, 1.0, G1
    side = 0
    it = 0
    while hi - lo > 4.0 * EPS and it < 200 and fhi != 0.0:
        it += 1
        c = hi - fhi * (hi - lo) / (fhi - flo)
        if not (lo < c < hi) or it % 4 == 0:
            c = 0.5 * (lo + hi)
        fc = guard(_interp(yp, F0p, F1p, F2p, F3p, F4p, F5p, F6p, c),
                   _interp(ya, F0a, F1a, F2a, F3a, F4a, F5a, F6a, c), omega, k, beta, eps)
        if fc == 0.0:
            lo = hi = c
            break
        if fc < 0.0:
            hi, fhi = c, fc
            if side == -1:
                flo *= 0.5
            side = -1
        else:
            lo, flo = c, fc
            if side == 1:
                fhi *= 0.5
            side = 1
    x = hi
    return x, _interp(yp, F0p, F1p, F2p, F3p, F4p, F5p, F6p, x), _interp(ya, F0a, F1a, F2a, F3a, F4a, F5a, F6a, x)


_ns: dict = {"math": math, "np": np, "flow": flow, "guard": guard, "_root": _root, "SAFETY": SAFETY,
             "MIN_FACTOR": MIN_FACTOR, "MAX_FACTOR": MAX_FACTOR, "EXPO": EXPO, "OK": OK,
             "NOT_REACHED": NOT_REACHED, "MAX_STEPS": MAX_STEPS, "STEP_UNDERFLOW": STEP_UNDERFLOW}
exec(compile(_source(), "<plain_hopper.hopper_map>", "exec"), _ns)  # generated DOP853 text
hopper_map = njit(_ns["hopper_map"])


@njit(parallel=True)
def plain_batch(A0, K, B, omega, g, eps, rtol, atol, max_step, t_end, out, steps, status):
    """out[i] = P(A0[i]) at k = K[i], beta = B[i], in parallel (prange over the points)."""
    for i in prange(A0.shape[0]):
        v, n, st = hopper_map(A0[i], omega, K[i], B[i], eps, g, rtol, atol, max_step, t_end, 100000)
        out[i] = v
        steps[i] = n
        status[i] = st


def run(A0: np.ndarray, K: np.ndarray, B: np.ndarray, *, omega: float = 50.0, g: float = 9.81, eps: float = 2.0,
        rtol: float = 3e-10, atol: float = 3e-10, max_step: float = 0.02, t_end: float = 10.0
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P, steps, status) over the points (threads: numba.set_num_threads)."""
    M = A0.shape[0]
    out = np.empty(M)
    steps = np.empty(M, dtype=np.int64)
    status = np.empty(M, dtype=np.int64)
    plain_batch(A0, K, B, omega, g, eps, rtol, atol, max_step, t_end, out, steps, status)
    return out, steps, status


# ------------------------------------------------------------------------------------------------
# The same algorithm as a straight transcription of scipy's DOP853 into Numba: the state and the
# stages in small arrays, the stages as loops over the tableau (what a Numba user writes first).
# ------------------------------------------------------------------------------------------------
_A = np.ascontiguousarray(_dc.A)
_B = np.ascontiguousarray(_dc.B)
_E3 = np.ascontiguousarray(_dc.E3)
_E5 = np.ascontiguousarray(_dc.E5)
_D = np.ascontiguousarray(_dc.D)


@njit
def _rhs_row(y, omega, k, beta, eps, K, s):
    """K[s] = the stance flow at y (by hand)."""
    c = math.cos(y[0])
    sn = math.sin(y[0])
    u = y[1] * beta - k
    K[s, 0] = omega + eps * u * c * sn / y[1]
    K[s, 1] = -eps * u * c * c


@njit
def _combine(y, K, s, row, h, out):
    """out = y + h sum_{j < s} row[j] K[j]."""
    for i in range(2):
        acc = 0.0
        for j in range(s):
            acc += row[j] * K[j, i]
        out[i] = y[i] + h * acc


@njit
def _interp_arr(y, F, x, out):
    for i in range(2):
        acc = 0.0
        for r in range(6, -1, -1):
            acc = (acc + F[r, i]) * (x if r % 2 == 0 else 1.0 - x)
        out[i] = y[i] + acc


# Exempt from the C901 ceiling: a written-out reference integrator (DOP853 step, error norm, step-size
# control and dense-output event location in one loop), kept whole so that it measures one plain
# Numba loop, as the written-out tableaus are.
@njit
def hopper_map_arrays(a0, omega, k, beta, eps, g, rtol, atol, max_step, t_end, max_steps):  # noqa: C901
    """hopper_map with arrays and tableau loops; the same steps and answers."""
    y = np.array([0.0, a0])
    ynew = np.empty(2)
    ytmp = np.empty(2)
    K = np.empty((16, 2))
    F = np.empty((7, 2))
    t = 0.0
    _rhs_row(y, omega, k, beta, eps, K, 0)
    d0 = 0.0
    d1 = 0.0
    for i in range(2):
        sc = atol + abs(y[i]) * rtol
        d0 += (y[i] / sc) ** 2
        d1 += (K[0, i] / sc) ** 2
    d0 = math.sqrt(d0 / 2.0)
    d1 = math.sqrt(d1 / 2.0)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, t_end)
    for i in range(2):
        ytmp[i] = y[i] + h0 * K[0, i]
    _rhs_row(ytmp, omega, k, beta, eps, K, 1)
    d2 = 0.0
    for i in range(2):
        d2 += ((K[1, i] - K[0, i]) / (atol + abs(y[i]) * rtol)) ** 2
    d2 = math.sqrt(d2 / 2.0) / h0
    h1 = max(1e-6, h0 * 1e-3) if (d1 <= 1e-15 and d2 <= 1e-15) else (0.01 / max(d1, d2)) ** (1.0 / 8.0)
    h = min(100.0 * h0, h1, t_end, max_step)
    G0 = guard(y[0], y[1], omega, k, beta, eps)
    nsteps = 0
    while True:
        if t >= t_end:
            return math.nan, nsteps, NOT_REACHED
        if nsteps >= max_steps:
            return math.nan, nsteps, MAX_STEPS
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        h = min(h, max_step)
        if h < min_step:
            h = min_step
        rejected = False
        while True:
            if h < min_step:
                return math.nan, nsteps, STEP_UNDERFLOW
            t_new = min(t + h, t_end)
            hh = t_new - t
            for s in range(1, 12):
                _combine(y, K, s, _A[s], hh, ytmp)
                _rhs_row(ytmp, omega, k, beta, eps, K, s)
            _combine(y, K, 12, _B, hh, ynew)
            _rhs_row(ynew, omega, k, beta, eps, K, 12)
            n5 = 0.0
            n3 = 0.0
            for i in range(2):
                sc = atol + max(abs(y[i]), abs(ynew[i])) * rtol
                e5 = 0.0
                e3 = 0.0
                for j in range(13):
                    e5 += _E5[j] * K[j, i]
                    e3 += _E3[j] * K[j, i]
                n5 += (e5 / sc) ** 2
                n3 += (e3 / sc) ** 2
            err = 0.0 if (n5 == 0.0 and n3 == 0.0) else hh * n5 / math.sqrt((n5 + 0.01 * n3) * 2.0)
            if err < 1.0:
                factor = MAX_FACTOR if err == 0.0 else min(MAX_FACTOR, SAFETY * err ** EXPO)
                if rejected:
                    factor = min(1.0, factor)
                h_next = hh * factor
                break
            h = hh * max(MIN_FACTOR, SAFETY * err ** EXPO)
            rejected = True
        nsteps += 1
        G1 = guard(ynew[0], ynew[1], omega, k, beta, eps)
        if G0 >= 0.0 and G1 <= 0.0:
            for s in range(13, 16):
                _combine(y, K, s, _A[s], hh, ytmp)
                _rhs_row(ytmp, omega, k, beta, eps, K, s)
            for i in range(2):
                F[0, i] = ynew[i] - y[i]
                F[1, i] = hh * K[0, i] - F[0, i]
                F[2, i] = 2.0 * F[0, i] - hh * (K[12, i] + K[0, i])
                for r in range(4):
                    acc = 0.0
                    for j in range(16):
                        acc += _D[r, j] * K[j, i]
                    F[3 + r, i] = hh * acc
            th, xp, xa = _root(y[0], y[1], F[0, 0], F[1, 0], F[2, 0], F[3, 0], F[4, 0], F[5, 0], F[6, 0],
                               F[0, 1], F[1, 1], F[2, 1], F[3, 1], F[4, 1], F[5, 1], F[6, 1], G0, G1,
                               omega, k, beta, eps)
            if 0.5 * math.pi < xp < 1.5 * math.pi:
                c = math.cos(xp)
                return math.sqrt(xa * xa * c * c - 2.0 * g * xa * math.sin(xp) / (omega * omega)), nsteps, OK
        for i in range(2):
            y[i] = ynew[i]
            K[0, i] = K[12, i]
        t = t_new
        G0 = G1
        h = h_next


@njit(parallel=True)
def plain_batch_arrays(A0, K, B, omega, g, eps, rtol, atol, max_step, t_end, out, steps, status):
    """plain_batch with hopper_map_arrays."""
    for i in prange(A0.shape[0]):
        v, n, st = hopper_map_arrays(A0[i], omega, K[i], B[i], eps, g, rtol, atol, max_step, t_end, 100000)
        out[i] = v
        steps[i] = n
        status[i] = st


def run_arrays(A0: np.ndarray, K: np.ndarray, B: np.ndarray, *, omega: float = 50.0, g: float = 9.81,
               eps: float = 2.0, rtol: float = 3e-10, atol: float = 3e-10, max_step: float = 0.02,
               t_end: float = 10.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`run` with the array transcription."""
    M = A0.shape[0]
    out = np.empty(M)
    steps = np.empty(M, dtype=np.int64)
    status = np.empty(M, dtype=np.int64)
    plain_batch_arrays(A0, K, B, omega, g, eps, rtol, atol, max_step, t_end, out, steps, status)
    return out, steps, status
