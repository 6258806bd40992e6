"""The compiled flow-and-event engine: DOP853 / Dormand-Prince 5(4), dense output, event location.

Compiled once (``numba.njit(cache=True)``) for every model: a model reaches it as the descriptor
``md`` (an int64 array, :mod:`hybavg._engine.contract`), whose slots hold the model's sizes, its
guard tables and the addresses of its compiled functions (called through
:mod:`hybavg._engine.calls`).

Entry points for other compiled code (for instance the return maps of :mod:`hybavg._engine.rmap`) are
:func:`call_segment` (the step loop, compiled once and called through ``md[MD_SEGMENT]``, which
:func:`bind` fills; Python calls :func:`segment`), :func:`make_workspace` (allocate once, reuse for
many segments), :func:`dense_eval`,
:func:`apply_reset`, and the two factors of the event-to-event Jacobian, :func:`saltation` and
:func:`reset_jacobian_product` (:func:`saltation_jacobian` composes them for Python callers).
Status codes are the ``SEG_*`` constants, ``info`` slots the ``INFO_*`` constants of the contract.
Pass every argument of :func:`segment` with the types hybavg.simulate uses (floats as float64,
``method``/``nsamp``/``max_steps``/``fresh`` and ``nvar`` as int64), so that one specialisation
serves every caller; ``fresh`` is 2 for the first
segment of a run, 1 for a segment that starts from a reset (or on a section), 0 to resume.

Algorithms: DOP853 and Dormand-Prince 5(4) with the step-size control and the starting step of
Hairer, Norsett & Wanner (Solving ODEs I, Sec. II.4) as in scipy's solve_ivp (same steps at equal
tolerances); events located by the Illinois method on the dense output; step caps from a
quadratic model of each guard along the solution (see `_step_cap`).
"""

from __future__ import annotations

import math
import threading

import numpy as np
from numba import cfunc, njit, types

from .calls import (
    as_array,
    as_readonly_array,
    c_argument_types,
    c_caller,
    entry_noalloc,
    guard_direction,
    guard_mode,
    guard_target,
    mf_flow,
    mf_flow_at,
    mf_flow_guard_vg_at,
    mf_flow_var_at,
    mf_guard_active_at,
    mf_guard_at,
    mf_guard_grad,
    mf_guard_grad_at,
    mf_guard_vg_at,
    mf_reset,
    mf_reset_at,
    mf_reset_jac,
    mf_stages_d8,
)
from .calls import inlined as _inline
from .calls import inner as _inner
from .contract import (
    GW_COLS as _GWCOLS,
)
from .contract import (
    GW_CURV as _G_CURV,
)
from .contract import (
    GW_DOT as _G_DOT,
)
from .contract import (
    GW_NOISE as _G_NOISE,
)
from .contract import (
    GW_SIGN as _G_SIGN,
)
from .contract import (
    GW_VAL as _G_VAL,
)
from .contract import (
    GW_WCURV as _G_WCURV,
)
from .contract import (
    INFO_AUX,
    INFO_AUX_T,
    INFO_GUARD,
    INFO_H,
    INFO_NFEV,
    INFO_NOUT,
    INFO_NREJECT,
    INFO_NSTEPS,
    INFO_SIZE,
    INFO_T,
    MAX_SAMPLES,
    MD_FLOW_GUARD_VG,
    MD_N,
    MD_NG,
    MD_PHASE,
    MD_SEGMENT,
    MD_STAGES_D8,
    METHOD_DOP853,
    RUN_F_H,
    RUN_F_RATIO,
    RUN_F_SAME,
    RUN_F_T,
    RUN_I_CHUNK,
    RUN_I_FRESH,
    RUN_I_MAXEV,
    RUN_I_MODE,
    RUN_I_NEV,
    RUN_I_NFEV,
    RUN_I_NOUT,
    RUN_I_NREJ,
    RUN_I_NSEG,
    RUN_I_NSTEPS,
    RUN_I_SEG0,
    RUN_I_UNTIL,
    RUN_RESET_NONFINITE,
    RUN_ROOM,
    SEG_BUFFER_FULL,
    SEG_EVENT,
    SEG_FLOW_NONFINITE,
    SEG_GRAZING,
    SEG_MAX_STEPS,
    SEG_PHASE_RATE,
    SEG_SLIDING,
    SEG_STEP_TOO_SMALL,
    SEG_T_END,
)
from .contract import (
    W_F0 as _F0,
)
from .contract import (
    W_ROWS as _WROWS,
)
from .contract import (
    W_Y as _Y,
)
from .contract import (
    W_YNEW as _YNEW,
)
from .contract import (
    W_YS as _YS,
)
from .contract import (
    W_YS2 as _YS2,
)
from .contract import (
    W_YTMP as _YTMP,
)
from .tableaus import _D5_A, _D5_C, _D5_DENSE, _D5_E, _D8_A, _D8_C, _D8_D, _D8_E3, _D8_E5

_SAFETY = 0.9
_MIN_FACTOR = 0.2
_MAX_FACTOR = 10.0
_EPS = 2.220446049250313e-16
_NOISE_FACTOR = 64.0     # guard values within this many ulps of the natural scale count as zero
_POLE_RATIO = 1e-2       # a root must shrink |gamma| by this factor relative to its bracket
_GRAZE_FACTOR = 10.0     # tangential touch within this multiple of the integration tolerance

# Kernels called only from compiled code are ``_inner`` (no CPython or C wrapper: less code to
# compile and to link into every caller); the entry points (segment, make_workspace, apply_reset,
# saltation_jacobian) keep theirs.



# All kernels use numba's numpy error model: a division by zero gives inf/nan (which the engine
# detects and reports) instead of raising inside compiled code; it also makes the code smaller
# and faster. Callers must pass atol > 0 (the error scale atol + rtol |y| is then positive).
# ---------------------------------------------------------------------------------------------
# Right-hand side, optionally with the variational equation dX/dt = DF(x) X.
# The augmented state is y = (x, X) with X (N x nvar) stored column by column: y[N*(1 + j) + i] = X[i, j]
# (blocks of N entries, so that loops over y run over blocks of compile-time length N).
# ---------------------------------------------------------------------------------------------
# Not inlined by Numba (typing its body again at each of the 15 stage sites cost about 4 s of the
# engine's compile); LLVM still inlines it into the stages, so the run time is the same (measured).
@_inner
def rhs(md, m, W, iy, p, nvar, io):
    """W[io] = F_m(W[iy, :N]); with ``nvar`` > 0 also W[io, N:] = DF_m(x) X for the N x nvar matrix
    X stored column by column in W[iy, N:N + N*nvar] (the generated ``flow_var``: F and DF share
    their common subexpressions, and zero entries of DF cost nothing).

    The rows reach the model function as W's data pointer plus the row's offset (no row view; see
    `calls.mf_flow_at`). The model functions index only
    the first N entries of a row (flow_var: N + N*nvar).
    """
    S = W.shape[1]  # the row stride (W may have more columns than this segment's D)
    if nvar > 0:
        mf_flow_var_at(md, m, W, iy * S, p, W, io * S, nvar)
    else:
        mf_flow_at(md, m, W, iy * S, p, W, io * S)


@_inline
def _row_finite(W, r, n):
    for i in range(n):
        if not math.isfinite(W[r, i]):
            return False
    return True


@_inner
def _all_finite(v, n):
    for i in range(n):
        if not math.isfinite(v[i]):
            return False
    return True


@njit(cache=True, error_model="numpy")
def make_workspace(md, nvar):
    """Allocate the work arrays of :func:`segment` once (reuse them for many segments).

    nvar : int, number of columns of the variational matrix X carried along (0: none).
    Returns (W, GW, gg, info): W (_WROWS, D) with D = N + N*nvar, GW (max(md[MD_NG], 1), _GWCOLS), gg (N,),
    info (INFO_SIZE,).
    """
    N = md[MD_N]
    D = N + N * nvar
    W = np.zeros((_WROWS, D))
    GW = np.zeros((max(md[MD_NG], 1), _GWCOLS))
    gg = np.zeros(N)
    info = np.zeros(INFO_SIZE)
    return W, GW, gg, info


# ---------------------------------------------------------------------------------------------
# One Runge-Kutta step from W[_Y] with size h: stages in W[0..], the new state in W[_YNEW]; the
# derivative at the new state (FSAL) in W[12] (DOP853, once the step is accepted: `_fsal_stage`) or
# W[6] (RK45). W[0] must hold F(y).
# ---------------------------------------------------------------------------------------------
@_inner
def _stages_d8(md, m, h, p, nvar, W, D):
    """DOP853 stages 1..11 and ynew (D = N + N*nvar with the variational equation); K_12 = F(ynew)
    is `_fsal_stage`'s, after the error test.

    Written out (generated from _D8_A, zero weights skipped): with the tableau a compile-time
    constant this runs about twice as fast as the loop over the tableau. The loops over the D
    components run over blocks of N (the state, then each column of X), so that the inner loop
    has a compile-time length that LLVM unrolls; a plain loop to the run-time D costs ~30% more.
    """
    # one reference to each global tableau (Numba embeds a copy of a global array at every reference)
    A = _D8_A
    z = D - D  # run-time 0: rhs's row arguments as int64, not one Literal[int] specialisation each
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[1, 0] * W[0, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 1)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[2, 0] * W[0, i] + A[2, 1] * W[1, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 2)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[3, 0] * W[0, i] + A[3, 2] * W[2, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 3)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[4, 0] * W[0, i] + A[4, 2] * W[2, i] + A[4, 3] * W[3, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 4)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[5, 0] * W[0, i] + A[5, 3] * W[3, i] + A[5, 4] * W[4, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 5)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[6, 0] * W[0, i] + A[6, 3] * W[3, i] + A[6, 4] * W[4, i] +
            A[6, 5] * W[5, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 6)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[7, 0] * W[0, i] + A[7, 3] * W[3, i] + A[7, 4] * W[4, i] +
            A[7, 5] * W[5, i] + A[7, 6] * W[6, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 7)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[8, 0] * W[0, i] + A[8, 3] * W[3, i] + A[8, 4] * W[4, i] +
            A[8, 5] * W[5, i] + A[8, 6] * W[6, i] + A[8, 7] * W[7, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 8)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[9, 0] * W[0, i] + A[9, 3] * W[3, i] + A[9, 4] * W[4, i] +
            A[9, 5] * W[5, i] + A[9, 6] * W[6, i] + A[9, 7] * W[7, i] + A[9, 8] * W[8, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 9)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[10, 0] * W[0, i] + A[10, 3] * W[3, i] + A[10, 4] * W[4, i] +
            A[10, 5] * W[5, i] + A[10, 6] * W[6, i] + A[10, 7] * W[7, i] + A[10, 8] * W[8, i] +
            A[10, 9] * W[9, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 10)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[11, 0] * W[0, i] + A[11, 3] * W[3, i] + A[11, 4] * W[4, i] +
            A[11, 5] * W[5, i] + A[11, 6] * W[6, i] + A[11, 7] * W[7, i] + A[11, 8] * W[8, i] +
            A[11, 9] * W[9, i] + A[11, 10] * W[10, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 11)
    for i in range(D):
        W[_YNEW, i] = W[_Y, i] + h * (A[12, 0] * W[0, i] + A[12, 5] * W[5, i] + A[12, 6] * W[6, i] +
            A[12, 7] * W[7, i] + A[12, 8] * W[8, i] + A[12, 9] * W[9, i] +
            A[12, 10] * W[10, i] + A[12, 11] * W[11, i])



@_inner
def _extra_stages_d8(md, m, h, p, nvar, W, D):
    """The three extra DOP853 stages 13..15 of the dense output (D = N + N*nvar with the variational eq.)"""
    # one reference to each global tableau (Numba embeds a copy of a global array at every reference)
    A = _D8_A
    z = D - D  # run-time 0: rhs's row arguments as int64, not one Literal[int] specialisation each
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[13, 0] * W[0, i] + A[13, 6] * W[6, i] + A[13, 7] * W[7, i] +
            A[13, 8] * W[8, i] + A[13, 9] * W[9, i] + A[13, 10] * W[10, i] +
            A[13, 11] * W[11, i] + A[13, 12] * W[12, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 13)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[14, 0] * W[0, i] + A[14, 5] * W[5, i] + A[14, 6] * W[6, i] +
            A[14, 7] * W[7, i] + A[14, 10] * W[10, i] + A[14, 11] * W[11, i] +
            A[14, 12] * W[12, i] + A[14, 13] * W[13, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 14)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h * (A[15, 0] * W[0, i] + A[15, 5] * W[5, i] + A[15, 6] * W[6, i] +
            A[15, 7] * W[7, i] + A[15, 8] * W[8, i] + A[15, 12] * W[12, i] +
            A[15, 13] * W[13, i] + A[15, 14] * W[14, i])
    rhs(md, m, W, z + _YTMP, p, nvar, z + 15)



@_inner
def _combine_d5(W, s, h, ro, D):
    """W[ro] = y + h * sum_{j < s} A[s, j] K_j for Dormand-Prince 5(4)."""
    for i in range(D):
        acc = 0.0
        for j in range(s):
            acc += _D5_A[s, j] * W[j, i]
        W[ro, i] = W[_Y, i] + h * acc


@_inline
def _stages(md, method, m, h, p, nvar, W, D):
    """One step's stages K_1 .. K_s-1 and the new state W[_YNEW] (RK45: also its FSAL stage F(ynew),
    which its error estimate weighs; DOP853's, which its estimates do not, `_fsal_stage` evaluates
    after the error test). Returns the flow evaluations.

    Row s-1 of each tableau holds the weights b, so its combination is the new state. Inlined
    into the step (one call site); `_stages_d8` stays a call: inlining its body too saved 0.1 us of
    a 15-attempt stance and cost about 4 s of the engine compile (measured).
    """
    if method == METHOD_DOP853:
        if nvar == 0 and md[MD_STAGES_D8] != 0:
            # the model's own stages (the same bits; see the contract's ``stages_d8``)
            mf_stages_d8(md, m, W, p, h)
        else:
            _stages_d8(md, m, h, p, nvar, W, D)
        return 11
    for s in range(1, 7):
        ro = _YNEW if s == 6 else _YTMP
        _combine_d5(W, s, h, ro, D)
        rhs(md, m, W, ro, p, nvar, s)
    return 6


# The work array is indexed in place (W[j, i]) rather than through row views (K0 = W[0]): a view
# is a new array object whose reference count Numba increments and decrements (two atomic
# operations), and in the step loop those cost more than the error norm itself. Same arithmetic.
@_inline
def _error_sums(md, W, rtol, atol, lo, hi, method, inv):
    """Sums of the squared scaled error estimates over components lo..hi-1 of the step from W[_Y] to
    W[_YNEW] (DOP853: the 5th- and 3rd-order estimates; RK45: the 4th-order one and 0), each estimate
    multiplied by ``inv`` (1.0, an exact no-op, or a power of 2 that keeps the squares from
    overflowing). DOP853's weights are written out (only K_0 and K_5 .. K_11 enter them): a loop over
    the 13 weights costs about twice as much."""
    # one reference to each global tableau (Numba embeds a copy of a global array at every reference)
    E5 = _D8_E5
    E3 = _D8_E3
    E = _D5_E
    e5 = 0.0
    e3 = 0.0
    if method == METHOD_DOP853:
        for i in range(lo, hi):
            sc = atol + rtol * max(abs(W[_Y, i]), abs(W[_YNEW, i]))
            a5 = (E5[0] * W[0, i] + E5[5] * W[5, i] + E5[6] * W[6, i] + E5[7] * W[7, i] +
                  E5[8] * W[8, i] + E5[9] * W[9, i] + E5[10] * W[10, i] + E5[11] * W[11, i]) / sc * inv
            a3 = (E3[0] * W[0, i] + E3[5] * W[5, i] + E3[6] * W[6, i] + E3[7] * W[7, i] +
                  E3[8] * W[8, i] + E3[9] * W[9, i] + E3[10] * W[10, i] + E3[11] * W[11, i]) / sc * inv
            e5 += a5 * a5
            e3 += a3 * a3
        return e5, e3
    for i in range(lo, hi):
        sc = atol + rtol * max(abs(W[_Y, i]), abs(W[_YNEW, i]))
        a5 = 0.0
        for j in range(7):
            a5 += E[j] * W[j, i]
        a5 = a5 / sc * inv
        e5 += a5 * a5
    return e5, 0.0


@_inline
def _error_norm(md, method, h, rtol, atol, W, D):
    """Scaled error norm of the step just taken (the RMS norm of Hairer's codes, as in scipy)."""
    err = _error_norm_scaled(md, method, h, rtol, atol, W, D, 1.0)
    if not math.isfinite(err):
        # the squares overflowed (atol = 1e-200 at a component that is 0, a flow of size 1e200):
        # the same norm with every estimate scaled by 2^-512, and the result by 2^512
        err = _error_norm_rescaled(md, method, h, rtol, atol, W, D, _TWO_M512) * _TWO_P512
    return err


_TWO_M512 = 2.0 ** -512
_TWO_P512 = 2.0 ** 512


def _error_norm_scaled_py(md, method, h, rtol, atol, W, D, inv):
    """The norm of `_error_norm` with each scaled estimate multiplied by ``inv`` (so divided by inv)."""
    N = md[MD_N]
    lo = D - D  # a run-time 0: a literal would give Numba a second specialisation to compile
    e5, e3 = _error_sums(md, W, rtol, atol, lo, N, method, inv)
    if D > N:
        f5, f3 = _error_sums(md, W, rtol, atol, N, D, method, inv)
        e5 += f5
        e3 += f3
    if method == METHOD_DOP853:
        if e5 == 0.0 and e3 == 0.0:
            return 0.0
        return abs(h) * e5 / math.sqrt((e5 + 0.01 * e3) * D)
    return abs(h) * math.sqrt(e5 / D)


# The error norm of every step attempt is inlined into the step (`_error_norm`, the common path of
# `_error_norm_scaled` and both `_error_sums`): as calls between compiled functions, each passing the
# work array and the descriptor as Numba's exploded array structs, the three levels took 0.8 us of
# a 9.4 us stance of 15 attempts and about 5% of a batch of return maps (benchmarks/RESULTS.md). The
# overflow retry, rare, stays a call (`_error_norm_rescaled`, the same function): a second inlined
# copy would add about 5 s to the engine compile for nothing.
_error_norm_scaled = _inline(_error_norm_scaled_py)
_error_norm_rescaled = _inner(_error_norm_scaled_py)


@_inner
def _dense_rows(W, h, lo, hi, method):
    """The dense-output coefficients W[_F0 ..] of components lo..hi-1 of the accepted step.

    DOP853's four higher rows are written out (only K_0 and K_5 .. K_15 have nonzero weights in
    _D8_D) and summed in a register, in the order of the weights and from 0.0 as the loop over the
    tableau summed them in W (so the same bits): the loop, adding into W[_F0 + 3 + r, i] one weight
    at a time, waited on a store and a load per term and took about a fifth of an event loop."""
    if method == METHOD_DOP853:
        Dd = _D8_D  # one reference to the global tableau (Numba embeds a copy at every reference)
        for i in range(lo, hi):
            dy = W[_YNEW, i] - W[_Y, i]
            W[_F0, i] = dy
            W[_F0 + 1, i] = h * W[0, i] - dy
            W[_F0 + 2, i] = 2.0 * dy - h * (W[12, i] + W[0, i])
            k0 = W[0, i]
            k5 = W[5, i]
            k6 = W[6, i]
            k7 = W[7, i]
            k8 = W[8, i]
            k9 = W[9, i]
            k10 = W[10, i]
            k11 = W[11, i]
            k12 = W[12, i]
            k13 = W[13, i]
            k14 = W[14, i]
            k15 = W[15, i]
            for r in range(4):
                acc = (0.0 + Dd[r, 0] * k0 + Dd[r, 5] * k5 + Dd[r, 6] * k6 + Dd[r, 7] * k7 + Dd[r, 8] * k8 +
                       Dd[r, 9] * k9 + Dd[r, 10] * k10 + Dd[r, 11] * k11 + Dd[r, 12] * k12 + Dd[r, 13] * k13 +
                       Dd[r, 14] * k14 + Dd[r, 15] * k15)
                W[_F0 + 3 + r, i] = acc * h
        return
    for i in range(lo, hi):
        dy = W[_YNEW, i] - W[_Y, i]
        bspl = h * W[0, i] - dy
        W[_F0, i] = dy
        W[_F0 + 1, i] = bspl
        W[_F0 + 2, i] = dy - h * W[6, i] - bspl
        acc = 0.0
        for j in range(7):
            acc += _D5_DENSE[j] * W[j, i]
        W[_F0 + 3, i] = h * acc


@_inner
def _dense_coefficients(md, method, m, h, p, nvar, W, D):
    """Fill W[_F0 ..] with the dense-output coefficients of the accepted step; returns their number
    and the flow evaluations it took.

    The interpolant is y(theta) = y0 + theta (F0 + (1 - theta) (F1 + theta (F2 + (1 - theta) (F3 +
    ...)))), theta = (t - t0)/h (Hairer's contd8 / contd5). DOP853 needs three more stages.
    """
    if method == METHOD_DOP853:
        _extra_stages_d8(md, m, h, p, nvar, W, D)
    _dense_rows(W, h, 0, D, method)  # state and variational columns alike, component by component
    if method == METHOD_DOP853:
        return 7, 3
    return 4, 0


@_inline
def _interp(W, nf, theta, n):
    """W[_YS, :n] = interpolant of the last accepted step at theta (the nested form of
    `_dense_coefficients`). DOP853's seven coefficients are written out: the same operations in the
    same order as the loop over them (from acc = 0.0, so the same bits), without the loop's
    run-time length and parity test, which cost about a tenth of an event loop."""
    if nf == 7:
        s = 1.0 - theta
        for i in range(n):
            acc = (0.0 + W[_F0 + 6, i]) * theta
            acc = (acc + W[_F0 + 5, i]) * s
            acc = (acc + W[_F0 + 4, i]) * theta
            acc = (acc + W[_F0 + 3, i]) * s
            acc = (acc + W[_F0 + 2, i]) * theta
            acc = (acc + W[_F0 + 1, i]) * s
            acc = (acc + W[_F0, i]) * theta
            W[_YS, i] = W[_Y, i] + acc
        return
    for i in range(n):
        acc = 0.0
        for r in range(nf - 1, -1, -1):
            if r % 2 == 0:
                acc = (acc + W[_F0 + r, i]) * theta
            else:
                acc = (acc + W[_F0 + r, i]) * (1.0 - theta)
        W[_YS, i] = W[_Y, i] + acc


@_inner
def dense_eval(W, nf, theta, n):
    """W[_YS, :n] = interpolant of the last accepted step at theta in [0, 1]."""
    _interp(W, nf, theta, n)


@_inner
def _dense_deriv(W, nf, theta, n):
    """W[_YS2, :n] = d/dtheta of the interpolant (forward-mode differentiation of the nested form)."""
    for i in range(n):
        acc = 0.0
        dacc = 0.0
        for r in range(nf - 1, -1, -1):
            if r % 2 == 0:
                dacc = dacc * theta + (acc + W[_F0 + r, i])
                acc = (acc + W[_F0 + r, i]) * theta
            else:
                dacc = dacc * (1.0 - theta) - (acc + W[_F0 + r, i])
                acc = (acc + W[_F0 + r, i]) * (1.0 - theta)
        W[_YS2, i] = dacc


@_inner
def _rms_scaled(a, b, kb, y, rtol, atol, D):
    """RMS of (a_i - kb b_i) / (atol + rtol |y_i|), computed without overflow of the squares.

    The plain sums of squares overflow once a ratio exceeds ~1e154 (atol = 1e-200 at a state
    component that is zero, or a flow of size 1e200), which would read as a non-finite flow;
    only then is this (slower) form used, so ordinary runs keep their bits.
    """
    m = 0.0
    for i in range(D):
        z = abs((a[i] - kb * b[i]) / (atol + abs(y[i]) * rtol))
        if z > m or not math.isfinite(z):
            m = z
    if m == 0.0 or not math.isfinite(m):
        return m
    s = 0.0
    for i in range(D):
        z = ((a[i] - kb * b[i]) / (atol + abs(y[i]) * rtol)) / m
        s += z * z
    return m * math.sqrt(s / D)


@_inner
def _step_finite(W, nst, D):
    """True when the stages K_0 .. K_nst and the new state of the step just taken are finite (a
    non-finite error norm then only means an error estimate too large for float64's squares)."""
    for r in range(nst + 1):
        if not _row_finite(W, r, D):
            return False
    return _row_finite(W, _YNEW, D)


@_inner
def _initial_step(md, method, m, p, nvar, W, D, rtol, atol, t_span, max_step):
    """Starting step size, Hairer-Norsett-Wanner Sec. II.4 (algorithm as in scipy's solve_ivp).
    y = W[_Y], f0 = W[0] (scratch: W[_YTMP], W[1])."""
    d0 = 0.0
    d1 = 0.0
    for i in range(D):
        sc = atol + abs(W[_Y, i]) * rtol
        d0 += (W[_Y, i] / sc) ** 2
        d1 += (W[0, i] / sc) ** 2
    d0 = math.sqrt(d0 / D)
    d1 = math.sqrt(d1 / D)
    if not math.isfinite(d0):
        d0 = _rms_scaled(W[_Y], W[_Y], 0.0, W[_Y], rtol, atol, D)
    if not math.isfinite(d1):
        d1 = _rms_scaled(W[0], W[0], 0.0, W[_Y], rtol, atol, D)
    if d0 < 1e-5 or d1 < 1e-5:
        h0 = 1e-6
    else:
        h0 = 0.01 * d0 / d1
    h0 = min(h0, t_span)
    for i in range(D):
        W[_YTMP, i] = W[_Y, i] + h0 * W[0, i]
    z = D - D  # run-time 0 (see _stages_d8)
    rhs(md, m, W, z + _YTMP, p, nvar, z + 1)
    d2 = 0.0
    for i in range(D):
        sc = atol + abs(W[_Y, i]) * rtol
        d2 += ((W[1, i] - W[0, i]) / sc) ** 2
    d2 = math.sqrt(d2 / D) / h0
    if not math.isfinite(d2) and h0 > 0.0:
        d2 = _rms_scaled(W[1], W[0], 1.0, W[_Y], rtol, atol, D) / h0
    if not math.isfinite(d2):
        return min(h0, max_step)
    order = 7.0 if method == METHOD_DOP853 else 4.0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / (order + 1.0))
    return min(100.0 * h0, h1, t_span, max_step)


# ---------------------------------------------------------------------------------------------
# Guards.
# ---------------------------------------------------------------------------------------------
@_inline
def _guard_rate(md, g, W, rx, rf, p, gg):
    """(d gamma/dt, rounding level of gamma) at x = W[rx] with flow f = W[rf]; gg receives the
    gradient."""
    mf_guard_grad_at(md, g, W, rx * W.shape[1], p, gg)
    return _rate_and_scale(md, W, rx, rf, gg)


@_inline
def _rate_and_scale(md, W, rx, rf, gg):
    """(d gamma/dt = D gamma . f, rounding level sum |D gamma_i| |x_i|) from the gradient gg at
    x = W[rx] and the flow f = W[rf]."""
    rate = 0.0
    scale = 0.0
    for i in range(md[MD_N]):
        rate += gg[i] * W[rf, i]
        scale += abs(gg[i]) * abs(W[rx, i])
    return rate, scale


@_inline
def _guard_value_rate(md, g, W, rx, rf, p, gg):
    """(gamma, d gamma/dt, rounding level of gamma) at x = W[rx] with flow f = W[rf]; gg receives the
    gradient. gamma and its gradient come from one model call (``guard_vg``: the bits of ``guard``
    and ``guard_grad``, with a call they share, a tan or sin and cos of a state, made once)."""
    gv = mf_guard_vg_at(md, g, W, rx * W.shape[1], p, gg)
    rate, scale = _rate_and_scale(md, W, rx, rf, gg)
    return gv, rate, scale


@_inner
def _guard_tol(md, g, W, p, gg, rtol, atol):
    """Size of gamma that the integration error can account for at x = W[_YS] (scale-invariant in
    gamma)."""
    N = md[MD_N]
    mf_guard_grad_at(md, g, W, _YS * W.shape[1], p, gg)
    s = 0.0
    for i in range(N):
        s += abs(gg[i]) * (atol + rtol * abs(W[_YS, i]))
    return s


@_inner
def _sign(v):
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


@_inner
def _gamma_at(md, g, W, nf, theta, p):
    """gamma on the interpolant at theta (theta = 1: the new state itself), which W[_YS] receives."""
    N = md[MD_N]
    if theta == 1.0:
        for i in range(N):
            W[_YS, i] = W[_YNEW, i]
    else:
        _interp(W, nf, theta, N)  # dense_eval inlined: one call less on the hot path
    return mf_guard_at(md, g, W, _YS * W.shape[1], p)


@_inner
def _gamma_dtheta(md, g, W, nf, theta, p, gg):
    """d gamma(x(theta))/d theta on the interpolant (W[_YS] receives x(theta), W[_YS2] its derivative)."""
    N = md[MD_N]
    dense_eval(W, nf, theta, N)
    _dense_deriv(W, nf, theta, N)
    mf_guard_grad_at(md, g, W, _YS * W.shape[1], p, gg)
    acc = 0.0
    for i in range(N):
        acc += gg[i] * W[_YS2, i]
    return acc


@_inner
def _illinois(md, g, W, nf, a, fa, b, fb, p, gg, tol, deriv, keep):
    """Root of e(theta) in [a, b] with sign(fa) = -sign(fb) != 0, where e is gamma(x(theta))
    (``deriv`` false) or d gamma(x(theta))/d theta (``deriv`` true: an extremum of gamma).

    Illinois variant of regula falsi (Dowell & Jarratt, BIT 11 (1971) 168-174): the end value that
    stays twice in a row is halved. Safeguarded by bisection at every third iteration while the
    bracket is wider than ``keep`` times its width three iterations before (keep = 0.5: whenever
    two iterations fail to halve it; keep = 0: at every third iteration). Stops when the bracket
    is at most ``tol`` wide. Returns (hit, theta, e(theta), a, b, e(b) unhalved, b moved): hit when
    e(theta) is zero or not finite at the iterate theta, otherwise the final bracket [a, b] (the
    far side b keeps the sign of fb).
    """
    side = 0
    width_ref = b - a
    it = 0
    fb_true = fb  # e at b itself (fb may be halved by the Illinois rule): no re-evaluation
    moved = False
    while b - a > tol and it < 200:
        it += 1
        if it % 3 == 0 and b - a > keep * width_ref:
            c = 0.5 * (a + b)
        else:
            c = b - fb * (b - a) / (fb - fa)
            if not (a < c < b):
                c = 0.5 * (a + b)
        if it % 3 == 0:
            width_ref = b - a
        if deriv:
            fc = _gamma_dtheta(md, g, W, nf, c, p, gg)
        else:
            fc = _gamma_at(md, g, W, nf, c, p)
        if fc == 0.0 or not math.isfinite(fc):
            return True, c, fc, a, b, fb_true, moved
        if _sign(fc) == _sign(fb):
            b = c
            fb = fc
            fb_true = fc
            moved = True
            if side == 1:
                fa *= 0.5
            side = 1
        else:
            a = c
            fa = fc
            if side == -1:
                fb *= 0.5
            side = -1
    return False, b, fb_true, a, b, fb_true, moved


@_inner
def _locate(md, g, W, nf, a, fa, b, fb, p, gg, tol_theta):
    """Root of gamma(x(theta)) in [a, b] with sign(fa) = -sign(fb) != 0 (`_illinois`, bisection
    whenever two iterations fail to halve the bracket). Returns (theta, gamma) on the far
    (post-crossing) side b, so that the state there has crossed the guard."""
    zero = nf - nf  # run-time False below: a literal would give _illinois a specialisation of its own
    hit, c, fc, a, b, fb_true, moved = _illinois(md, g, W, nf, a, fa, b, fb, p, gg, tol_theta, zero != 0, 0.5)
    if hit:
        return c, (0.0 if fc == 0.0 else fc)
    if not moved:
        # b is the caller's end point: evaluate it here (also leaves W[_YS] at x(b))
        return b, _gamma_at(md, g, W, nf, b, p)
    return b, fb_true


@_inner
def _extremum(md, g, W, nf, a, b, p, gg):
    """Zero of d gamma/d theta in [a, b] (sign change assumed): `_illinois` on the derivative,
    bisection at every third iteration, to 4 ulps of theta."""
    fa = _gamma_dtheta(md, g, W, nf, a, p, gg)
    fb = _gamma_dtheta(md, g, W, nf, b, p, gg)
    if fa == 0.0:
        return a
    if fb == 0.0 or _sign(fa) == _sign(fb):
        return b
    zero = nf - nf  # run-time True below: a literal would give _illinois a specialisation of its own
    hit, c, _, a, b, _, _ = _illinois(md, g, W, nf, a, fa, b, fb, p, gg, 4.0 * _EPS, zero == 0, 0.0)
    if hit:
        return c
    return 0.5 * (a + b)


@_inner
def _slides(md, g, p, s, W, gg):
    """Is guard g, on which the state y = W[_Y] sits and which the flow moves into its firing side s, a
    sliding (chattering) surface?

    Yes when both sides' flows point into it: with y+ = R_g(y) and C the mode g leads to, C's
    flow at y+ moves gamma_g back (d gamma_g/dt of sign -s there), and y+ sits on a guard of C
    that C's flow moves into its firing side, so that C would fire at once too and the run
    would alternate between the two modes without time advancing (x' = -1 above and x' = +1
    below a surface x = 0 with identity resets). A reset that moves the state off the guard's
    region of immediate firing (a ball's velocity reversed at the floor: C's guard is then left,
    not fired) or a flow that continues across (d gamma_g/dt of sign s on both sides) is not.
    Scratch: W[_YTMP] (y+), W[1] (C's flow), gg; called only at the start of a segment.
    """
    N = md[MD_N]
    S = W.shape[1]  # the row stride
    mf_reset_at(md, g, W, _Y * S, p, W, _YTMP * S)
    if not _row_finite(W, _YTMP, N):
        return False
    c = guard_target(md, g)
    mf_flow_at(md, c, W, _YTMP * S, p, W, S)
    if not _row_finite(W, 1, N):
        return False
    back, _ = _guard_rate(md, g, W, _YTMP, 1, p, gg)
    if not back * s < 0.0:
        return False
    for g2 in range(md[MD_NG]):
        if guard_mode(md, g2) != c:
            continue
        gv2 = mf_guard_at(md, g2, W, _YTMP * S, p)
        r2, sc2 = _guard_rate(md, g2, W, _YTMP, 1, p, gg)
        if not (math.isfinite(gv2) and math.isfinite(r2)) or r2 == 0.0:
            continue
        if abs(gv2) <= _NOISE_FACTOR * _EPS * (sc2 + abs(gv2)) and _direction_ok(md, g2, _sign(r2)) \
                and mf_guard_active_at(md, g2, W, _YTMP * S, p):
            return True
    return False


@_inner
def _beyond_graze_band(md, g, W, nf, theta, f, p, gg, rtol, atol):
    """|gamma| = |f| at x(theta) exceeds what the graze tolerance allows there.

    A sample on the far side of a crossing that lies beyond the band shows that the orbit went
    through the guard, not along it, whatever gamma's time derivative at the root (which vanishes at
    a multiple root such as gamma = h**3, where the quadratic excursion model of `_scan_guard` says
    nothing). Measured, like the graze tests, in units of the integration tolerance along
    D gamma, which is invariant under scaling gamma and under powers of it (h**k / |D(h**k)| ~ h/k).
    """
    N = md[MD_N]
    if theta == 1.0:
        for i in range(N):
            W[_YS, i] = W[_YNEW, i]
    else:
        dense_eval(W, nf, theta, N)
    return abs(f) > _GRAZE_FACTOR * _guard_tol(md, g, W, p, gg, rtol, atol)


@_inner
def _graze_confirmed(md, g, W, nf, h, p, gg, rtol, atol, th_last, f_last, th, fj, thr, rate):
    """Is a crossing that the quadratic model calls a graze (slope ``rate`` at the root thr, the
    curvature over the step turning it back, the excursion within the tolerance) one?

    The model describes a simple root. A multiple root of odd order (gamma = h**3 where the orbit
    crosses h = 0) has an inflection there: d gamma/dt vanishes at the root and grows again on the
    far side, so the slope at the far sample th more than twice the slope at the root says the
    orbit crosses the guard's zero set transversally (at a simple root that turns back, the far
    slope is the smaller). When the root search stopped at the time resolution without refining
    the bracket (thr = th, steps shrink towards a multiple root), the root's slope comes from a
    search in theta alone. A far side beyond the graze band (`_beyond_graze_band`) is a crossing
    too. Only graze candidates get here, so events keep their bits.
    """
    if _beyond_graze_band(md, g, W, nf, th, fj, p, gg, rtol, atol):
        return False
    r = rate
    if th <= thr:
        tr, fr = _locate(md, g, W, nf, th_last, f_last, th, fj, p, gg, 2.0 * _EPS)
        if not (math.isfinite(fr) and tr < th):
            return True
        r = _gamma_dtheta(md, g, W, nf, tr, p, gg) / h
    rj = _gamma_dtheta(md, g, W, nf, th, p, gg) / h
    return not abs(r) < 0.5 * abs(rj)


@_inner
def _direction_ok(md, g, new_sign):
    d = guard_direction(md, g)
    return d == 0 or (d > 0 and new_sign > 0.0) or (d < 0 and new_sign < 0.0)


@_inner
def _active_at(md, g, W, nf, theta, p):
    N = md[MD_N]
    if theta == 1.0:
        for i in range(N):
            W[_YS, i] = W[_YNEW, i]
    else:
        dense_eval(W, nf, theta, N)
    return mf_guard_active_at(md, g, W, _YS * W.shape[1], p)


# The guard scan of a step, in named steps: the samples (`_scan_guard`), a sign change between
# two of them (`_sign_change`: a start on the guard, then the crossing itself, `_crossing`), the
# graze test of a located root (`_is_graze`) and, without a sign change, the extremum between the
# samples (`_scan_extremum`). The two steps that run only when a sign change or a turn towards zero
# shows up, `_sign_change` and `_scan_extremum`, are functions of their own (compiled once; LLVM may
# still inline them), so that Numba does not type and lower them again inside `_scan_guard`; the
# small steps within them are inlined into them by Numba (each is called from one place).
@_inline
def _is_root(fr, f_last, fj, noise):
    """The located point is a root, not a pole: |gamma| there at most _POLE_RATIO times the
    bracket's values (or within the rounding level)."""
    return math.isfinite(fr) and (abs(fr) <= _POLE_RATIO * max(abs(f_last), abs(fj)) or abs(fr) <= noise)


@_inline
def _is_graze(md, g, W, nf, h, p, GW, gg, gdot_end, rtol, atol, th_last, f_last, th, fj, thr):
    """Transversality of the root thr (W[_YS] holds x(thr)): a crossing whose excursion beyond zero
    stays within the integration tolerance is a graze, not an event."""
    rate = _gamma_dtheta(md, g, W, nf, thr, p, gg) / h
    curv = (gdot_end - GW[g, _G_DOT]) / h
    if not rate * curv < 0.0:
        return False
    excursion = abs(rate) * (abs(rate) / (2.0 * abs(curv)))
    gtol = _GRAZE_FACTOR * _guard_tol(md, g, W, p, gg, rtol, atol)
    return excursion <= gtol and _graze_confirmed(md, g, W, nf, h, p, gg, rtol, atol, th_last, f_last, th, fj,
                                                  thr, rate)


@_inline
def _crossing(md, g, W, nf, h, p, GW, gg, gdot_end, rtol, atol, tol_theta, noise, th_last, f_last, th, fj):
    """A sign change in the guard's direction between (th_last, f_last) and (th, fj): returns
    (kind, theta) with kind 0 when it is no event (a pole, or outside the guard's region)."""
    thr, fr = _locate(md, g, W, nf, th_last, f_last, th, fj, p, gg, tol_theta)
    ok = _is_root(fr, f_last, fj, noise)
    if not ok and math.isfinite(fr) and tol_theta > 4.0 * _EPS:
        # at a large |t| the time resolution (tol_theta) can stop the bracket before gamma
        # has shrunk enough to tell a root from a pole: locate again in theta alone, whose
        # resolution does not depend on t (the event time then rounds to the nearest
        # representable time; the state is the interpolant's at the root)
        thr, fr = _locate(md, g, W, nf, th_last, f_last, th, fj, p, gg, 2.0 * _EPS)
        ok = _is_root(fr, f_last, fj, noise)
    if not (ok and _active_at(md, g, W, nf, thr, p)):
        return 0, 1.0
    if _is_graze(md, g, W, nf, h, p, GW, gg, gdot_end, rtol, atol, th_last, f_last, th, fj, thr):
        return 2, thr
    return 1, thr


@_inline
def _definite_before(md, g, W, nf, th, p, noise, s_ref):
    """A point of (0, th) where gamma is beyond its rounding level on the reference side, halving
    towards the start: (found, theta, gamma)."""
    tt = th
    for _q in range(64):
        tt *= 0.5
        ft = _gamma_at(md, g, W, nf, tt, p)
        if math.isfinite(ft) and abs(ft) > noise and _sign(ft) == s_ref:
            return True, tt, ft
    return False, th, 0.0


@_inner
def _sign_change(md, g, W, nf, h, p, GW, gg, gdot_end, rtol, atol, tol_theta, noise, s_ref, have_last, th_last,
                 f_last, th, fj, sj):
    """The sign of gamma changed from s_ref (last definite at (th_last, f_last) when have_last) to sj
    at the sample (th, fj): returns (kind, theta) of the event there, kind 0 for none."""
    if not have_last:
        # the step started within the rounding level of zero (an event or a reset there): look
        # for a point of (0, th) on the reference side; without one the crossing is at the start
        found, th_last, f_last = _definite_before(md, g, W, nf, th, p, noise, s_ref)
        if not found:
            if _direction_ok(md, g, sj) and _active_at(md, g, W, nf, 0.0, p):
                return 1, 0.0
            return 0, 1.0
    if not _direction_ok(md, g, sj):
        return 0, 1.0
    return _crossing(md, g, W, nf, h, p, GW, gg, gdot_end, rtol, atol, tol_theta, noise, th_last, f_last, th, fj)


@_inline
def _crossing_pair(md, g, W, nf, p, GW, gg, tol_theta, noise, s_ref, the, fe):
    """gamma at the extremum the is on the far side (-s_ref): a crossing pair that the samples
    straddled, one root in [0, the] (to -s_ref), one in [the, 1] (back); the first that counts."""
    f0 = GW[g, _G_VAL]
    if _direction_ok(md, g, -s_ref) and _sign(f0) == s_ref and abs(f0) > noise:
        thr, fr = _locate(md, g, W, nf, 0.0, f0, the, fe, p, gg, tol_theta)
        if math.isfinite(fr) and _active_at(md, g, W, nf, thr, p):
            return 1, thr, -s_ref
    f1 = _gamma_at(md, g, W, nf, 1.0, p)
    if _direction_ok(md, g, s_ref) and _sign(f1) == s_ref and abs(f1) > noise:
        thr, fr = _locate(md, g, W, nf, the, fe, 1.0, f1, p, gg, tol_theta)
        if math.isfinite(fr) and _active_at(md, g, W, nf, thr, p):
            return 1, thr, s_ref
    return 0, 1.0, s_ref


@_inner
def _scan_extremum(md, g, W, nf, p, GW, gg, gdot_end, rtol, atol, tol_theta, noise, s_ref):
    """No crossing on the samples: when gamma turns towards zero and back within the step, its
    extremum there is a graze or the middle of a crossing pair. Returns (kind, theta, new_sign)."""
    if not (s_ref != 0.0 and GW[g, _G_DOT] * s_ref < 0.0 and gdot_end * s_ref >= 0.0):
        return 0, 1.0, s_ref
    the = _extremum(md, g, W, nf, 0.0, 1.0, p, gg)
    fe = _gamma_at(md, g, W, nf, the, p)
    if not math.isfinite(fe):
        return 0, 1.0, s_ref
    if _sign(fe) == -s_ref and abs(fe) > noise:
        return _crossing_pair(md, g, W, nf, p, GW, gg, tol_theta, noise, s_ref, the, fe)
    if _direction_ok(md, g, -s_ref):
        gtol = _GRAZE_FACTOR * _guard_tol(md, g, W, p, gg, rtol, atol)
        if abs(fe) <= gtol and _active_at(md, g, W, nf, the, p):
            return 2, the, s_ref
    return 0, 1.0, s_ref


@_inner
def _scan_guard(md, g, W, nf, nsamp, h, t, p, GW, gg, gend, gdot_end, rtol, atol, tol_theta):
    """Look for the first event of guard g inside the accepted step (gend, gdot_end: gamma and its
    rate at the step's end, already evaluated by the caller).

    Returns (kind, theta, new_sign): kind 0 nothing, 1 event, 2 grazing; new_sign is the guard's
    reference sign at the end of the step when nothing happened.
    """
    s_ref = GW[g, _G_SIGN]
    noise = GW[g, _G_NOISE]
    th_last = 0.0
    f_last = GW[g, _G_VAL]
    have_last = s_ref != 0.0 and abs(f_last) > noise and _sign(f_last) == s_ref
    for j in range(1, nsamp + 1):
        th = j / nsamp
        if j == nsamp:
            # the last sample is the step's end (theta = 1: the new state itself), whose guard
            # value the caller has: the same bits as evaluating it again
            fj = gend
        else:
            fj = _gamma_at(md, g, W, nf, th, p)
        if not math.isfinite(fj) or abs(fj) <= noise:
            continue
        sj = _sign(fj)
        if s_ref == 0.0:
            # the flow started on the guard (e.g. right after a reset) and now leaves it: towards
            # the side a directional guard fires to, that is an event at the start (a ball reset
            # onto the floor with zero velocity falls through it otherwise); towards the other
            # side, or for an 'either' guard, it is not an event
            if guard_direction(md, g) != 0 and _direction_ok(md, g, sj) and _active_at(md, g, W, nf, 0.0, p):
                return 1, 0.0, sj
        elif sj != s_ref:
            kind, thr = _sign_change(md, g, W, nf, h, p, GW, gg, gdot_end, rtol, atol, tol_theta, noise, s_ref,
                                     have_last, th_last, f_last, th, fj, sj)
            if kind != 0:
                return kind, thr, sj
        s_ref = sj
        th_last = th
        f_last = fj
        have_last = True
    return _scan_extremum(md, g, W, nf, p, GW, gg, gdot_end, rtol, atol, tol_theta, noise, s_ref)


@_inline
def _needs_scan(md, g, W, fsal, h, p, GW, gend, gdot_end, nsamp):
    """Cheap test whether guard g may cross or touch zero in the step just accepted.

    False only when the guard has a reference sign, is away from zero (beyond its rounding level)
    at both ends with that sign, does not turn towards zero and back (d gamma/dt at the ends), and
    keeps the sign at the interior samples of the cubic Hermite interpolant built from the step's
    end values and derivatives (no dense output needed). Otherwise the step is scanned on the
    accurate interpolant by `_scan_guard`.

    The samples are skipped when gamma's own cubic Hermite interpolant on the step (from the end
    values gamma_0, gamma_1 and rates gamma'_0, gamma'_1, all known) keeps its sign with a margin
    of 2: with theta in [0, 1] its value is h00 gamma_0 + h01 gamma_1 + h (h10 gamma'_0 + h11
    gamma'_1), where h00, h01 >= 0 sum to 1 and |h10|, |h11| <= 4/27, so it cannot reach zero
    when min(|gamma_0|, |gamma_1|) > (4/27) h (|gamma'_0| + |gamma'_1|); we ask for twice that.
    """
    N = md[MD_N]
    s_ref = GW[g, _G_SIGN]
    noise = GW[g, _G_NOISE]
    if s_ref == 0.0 or not math.isfinite(gend):
        return True
    g0 = GW[g, _G_VAL]
    if abs(gend) <= noise or _sign(gend) != s_ref or abs(g0) <= noise:
        return True
    if s_ref * GW[g, _G_DOT] < 0.0 and s_ref * gdot_end >= 0.0:
        return True
    if min(abs(g0), abs(gend)) > (8.0 / 27.0) * h * (abs(GW[g, _G_DOT]) + abs(gdot_end)):
        return False
    for j in range(1, nsamp):
        th = j / nsamp
        th2 = th * th
        h00 = 1.0 - 3.0 * th2 + 2.0 * th2 * th
        h10 = th - 2.0 * th2 + th2 * th
        h01 = 3.0 * th2 - 2.0 * th2 * th
        h11 = th2 * th - th2
        for i in range(N):
            W[_YS, i] = h00 * W[_Y, i] + h01 * W[_YNEW, i] + h * (h10 * W[0, i] + h11 * W[fsal, i])
        gj = mf_guard_at(md, g, W, _YS * W.shape[1], p)
        if not math.isfinite(gj) or abs(gj) <= noise or _sign(gj) != s_ref:
            return True
    return False


@_inline
def _moves_further_away(f0, d0, f1, d1):
    """True when the Hermite cubic of a guard moving away from zero continues away in every term.

    f0, f1: the guard's values at the ends of the last step; d0 = h gamma'_0, d1 = h gamma'_1 its
    rates times the step. The cubic on theta in [0, 1] is f0 + d0 theta + a2 theta^2 + a3 theta^3
    with a2 = 3 (f1 - f0) - 2 d0 - d1 and a3 = 2 (f0 - f1) + d0 + d1; its Taylor expansion at the
    step's end, in sigma = theta - 1 (the next step in units of the last one), is
    E(sigma) = f1 + d1 sigma + B sigma^2 + a3 sigma^3 with B = a2 + 3 a3 = d0 + 2 d1 - 3 (f1 - f0).
    With s = sign(f1) and s d1, s B, s a3 >= 0, s E(sigma) >= |f1| for every sigma >= 0: the model
    shows no turn back towards zero, so the bound on the size of its nonlinear part (there to
    catch such a turn) has nothing to catch. B and a3 must point away by more than the rounding
    of their sums (64 eps times the sum of the magnitudes): a term at the rounding level has no
    sign (a parabola's a3 is 0: the bouncing ball falling through its floor keeps its steps). A
    guard that grows away ever faster (tan before its pole, every derivative pointing away) is
    then limited by its curvature time scale alone, like its pole-free multiple. A guard that
    oscillates keeps the bound: a harmonic part
    b + R sin(w t + phi) has third derivative -w^2 times its first, so while it moves away its
    cubic term points back towards zero. Invariant under scaling gamma (signs of products with f1).
    """
    if f1 == 0.0:
        return False
    a3 = 2.0 * (f0 - f1) + d0 + d1
    b = d0 + 2.0 * d1 - 3.0 * (f1 - f0)
    tol = _NOISE_FACTOR * _EPS * (3.0 * (abs(f0) + abs(f1)) + abs(d0) + 2.0 * abs(d1))
    s = _sign(f1)
    return s * d1 >= 0.0 and s * b > tol and s * a3 > tol


# a function of its own: called from two places (the first step and every accepted step), and
# Numba's typing of its body at each inlined site cost about 4-5 s of the engine compile
@_inner
def _step_cap(g, GW, gval, gdot, h):
    """Largest next step that keeps a predicted zero of guard g inside the step (not beyond it).

    Quadratic model q(s) = gamma + gamma' s + c s^2/2 with c from the change of gamma' over the
    last step. One predicted root s1 ahead: cap 3 s1 (the root falls in the first third of the
    step, which the interior samples and the turning test of `_needs_scan` then watch); two roots
    ahead: the vertex between them, at most 3 s1; no root but an extremum towards zero ahead that
    comes within half the distance to zero: the vertex. (With
    3 s1 the hopper stance takes exactly scipy's DOP853 steps; 2 s1 cost one step more.)

    Whatever the model predicts, a step never exceeds the guard's own time scale
    max(|gamma'|/C, sqrt(|gamma|/C)) with C the largest recent |c| (the time in which its slope
    changes by itself, or its curvature moves it by its size), so a guard that oscillates cannot
    hide a whole excursion
    inside one step of an exactly integrated flow, whose steps would otherwise grow tenfold each
    time. While the guard moves away from zero, the extrapolated nonlinear part of gamma (from
    its Hermite cubic on the last step) must also stay below |gamma|; this catches the turn that
    the curvature estimate misses at an inflection point. That limit is dropped when the cubic's
    continuation beyond the step's end moves the guard further away in all its terms (see
    `_moves_further_away`): then it shows no turn to catch. An affine guard has no such limits.
    All of this is invariant under scaling gamma.
    """
    if GW[g, _G_SIGN] == 0.0 or abs(gval) <= GW[g, _G_NOISE]:
        return math.inf
    c = (gdot - GW[g, _G_DOT]) / h
    if not math.isfinite(c):
        return math.inf
    a2 = 0.5 * c
    if abs(a2) * abs(gval) <= 1e-12 * gdot * gdot or a2 == 0.0:
        # (nearly) linear
        if gval * gdot < 0.0:
            return 3.0 * (-gval / gdot)
        return math.inf
    # curvature scale: the largest recent |c| (halved each step), so that a step across an
    # inflection point, where the difference quotient c is small, does not lift the limit
    cm = max(abs(c), 0.5 * GW[g, _G_CURV])
    GW[g, _G_CURV] = cm
    cap = max(abs(gdot) / cm, math.sqrt(abs(gval) / cm))
    if gval * gdot >= 0.0 and not _moves_further_away(GW[g, _G_VAL], h * GW[g, _G_DOT], gval, h * gdot):
        # moving away, but the Hermite cubic's continuation has a term towards zero: the nonlinear
        # part of gamma over the next step, extrapolated from the quadratic and cubic coefficients
        # of its Hermite cubic on the last step, must stay below the distance |gamma| to zero, so
        # that gamma cannot turn back and cross inside one step
        f0 = GW[g, _G_VAL]
        d0 = h * GW[g, _G_DOT]
        d1 = h * gdot
        a3 = abs(2.0 * (f0 - gval) + d0 + d1)
        b2 = abs(3.0 * (gval - f0) - 2.0 * d0 - d1)
        dist = abs(gval)
        if b2 > 0.0:
            cap = min(cap, h * math.sqrt(dist / b2))
        if a3 > 0.0:
            # the cube root (a pow call) only when it may lower the cap: it cannot when
            # dist/a3 > (cap/h)^3 by a margin far above the rounding of both sides
            q = dist / a3
            r = cap / h
            if not (r > 1e-90 and q > 1.000001 * (r * r * r)):
                cap = min(cap, h * q ** (1.0 / 3.0))
    disc = gdot * gdot - 4.0 * a2 * gval
    if disc >= 0.0:
        return min(cap, _roots_ahead_cap(gval, gdot, a2, disc))
    sv = -gdot / c
    if sv > 0.0 and gval * gdot < 0.0:
        # the model's extremum q(sv) = gamma + gamma' sv / 2 (= gamma - gamma'^2 / (2 c)): stop at
        # the vertex only when it comes within half the distance to zero (a possible touch); an
        # extremum far from zero says no more than the time scale above (after a pole of tan, say,
        # the secant curvature overstates c and the vertex would throttle several steps)
        if abs(gval + 0.5 * gdot * sv) < 0.5 * abs(gval):
            return min(cap, sv)
    return cap


# ---------------------------------------------------------------------------------------------
# Guards with poles (omega tan(psi) - c, 1/x, ...): after a pole the quadratic model of gamma that
# `_step_cap` uses is the model of a function like -1/s, whose curvature is large for a long time
# after the pole although gamma only climbs towards zero; its time-scale cap then throttles several
# steps (the hopper's tan guard took 1.6 times the steps of its pole-free multiple cos(psi) gamma).
# The reciprocal w = 1/gamma has the same sign changes with roots and poles swapped, and is smooth
# where gamma has a pole. Once a guard has passed a pole, its cap is the larger of gamma's and
# w's time-scale cap: where w varies slowly, w stays near its quadratic model over the step, so it
# cannot reach +-inf, i.e. gamma cannot reach zero, in the step; near a root of gamma, w's
# curvature grows and gamma's own cap decides. The lifted cap keeps gamma's root rules of
# `_step_cap`: its linear prediction 3 s1, s1 = -gamma/gamma', and the roots of its quadratic
# model (`_quadratic_root_cap`: a predicted crossing pair keeps its vertex), for where the two
# models disagree the cautious one wins.
#
# Except in the step across the pole, where gamma's secant curvature (gamma'_1 - gamma'_0)/h means
# nothing, and where s1 = w/w' can be the distance back to w's root (the pole) mirrored ahead:
# gamma = -1/s, a time s after the pole, predicts its root a time s ahead and never gets there.
# A step that ends just past the pole would throttle the next one to 3 times that (it cut the
# hopper's tan guard's first step after the pole short). The time since the pole is about
# h w1/(w1 - w0) (the root of w's chord over the step); s1 is an echo of it when it comes near it,
# and a root of gamma when it is well below it (gamma reaching zero long before its -1/s shape
# would): below half of it, 3 s1 caps the step. Otherwise the cap is w's time scale, at most
# max(h, 3 s1): w's curvature memory starts afresh across the pole, and its secant can miss w's
# curvature there (tan's reciprocal cot has an inflection at the pole), so the step after the pole
# does not grow beyond the one across it (or the echo). After the step across, the echo 3 s1
# lets the steps grow to about 4 times the time since the pole, geometrically. A guard that never
# passes a pole is not affected.
# ---------------------------------------------------------------------------------------------
@_inline
def _pole_cap(g, GW, gval, gdot, h, new_sign, cap):
    """The step cap of guard g after the accepted step: ``cap`` (from `_step_cap`), raised to the
    reciprocal's time scale once the guard has passed a pole (its sign flipped in a step while its
    slope at both ends pointed away from the new side, as tan's at pi/2). GW still holds the
    start-of-step values; GW[g, _G_WCURV] is w's curvature memory (-1: no pole yet)."""
    s0 = GW[g, _G_SIGN]
    g0 = GW[g, _G_VAL]
    d0 = GW[g, _G_DOT]
    across = s0 != 0.0 and new_sign == -s0 and d0 * s0 > 0.0 and gdot * s0 > 0.0
    if across and GW[g, _G_WCURV] < 0.0:
        GW[g, _G_WCURV] = 0.0
    if GW[g, _G_WCURV] < 0.0 or g0 == 0.0 or gval == 0.0:
        return cap
    w0 = 1.0 / g0
    w1 = 1.0 / gval
    dw0 = -d0 * w0 * w0
    dw1 = -gdot * w1 * w1
    c = (dw1 - dw0) / h
    if not math.isfinite(c):
        return cap
    cm = max(abs(c), 0.5 * GW[g, _G_WCURV])
    GW[g, _G_WCURV] = cm
    if not cm > 0.0:
        return cap
    capw = max(abs(dw1) / cm, math.sqrt(abs(w1) / cm))
    if across:
        # (gval gdot < 0 and w0 w1 < 0 here: the sign flipped, the slopes did not)
        s1 = -gval / gdot
        if s1 < 0.5 * h * (w1 / (w1 - w0)):
            capw = min(capw, 3.0 * s1)
        else:
            capw = min(capw, max(h, 3.0 * s1))
    else:
        capw = min(capw, _quadratic_root_cap(gval, gdot, (gdot - d0) / h))
        if gval * gdot < 0.0:
            capw = min(capw, 3.0 * (-gval / gdot))
    return max(cap, capw)


@_inline
def _quadratic_root_cap(gval, gdot, c):
    """The root rules of `_step_cap` alone: for the guard's quadratic model
    gamma + gamma' s + c s^2/2 with its first root s1 > 0 ahead, 3 s1, and with both roots ahead
    (a predicted crossing pair) at most the vertex between them; in the nearly linear case
    s1 = -gamma/gamma'. inf when the model has no root ahead. Invariant under scaling gamma."""
    a2 = 0.5 * c
    if not math.isfinite(a2):
        return math.inf
    if a2 == 0.0 or abs(a2) * abs(gval) <= 1e-12 * gdot * gdot:
        if gval * gdot < 0.0:
            return 3.0 * (-gval / gdot)
        return math.inf
    disc = gdot * gdot - 4.0 * a2 * gval
    if disc < 0.0:
        return math.inf
    return _roots_ahead_cap(gval, gdot, a2, disc)


@_inline
def _roots_ahead_cap(gval, gdot, a2, disc):
    """The cap from the real roots of gamma + gamma' s + a2 s^2 (discriminant disc >= 0, a2 != 0):
    with both roots ahead (a predicted crossing pair) the vertex between them, at most 3 times the
    first; with one root s1 ahead, 3 s1; inf with none ahead. The roots in the numerically stable
    form (no cancellation between gamma' and the square root)."""
    sq = math.sqrt(disc)
    qq = -0.5 * (gdot + (sq if gdot >= 0.0 else -sq))
    r1 = qq / a2
    r2 = gval / qq if qq != 0.0 else math.inf
    lo = min(r1, r2)
    hi = max(r1, r2)
    if lo > 0.0:
        return min(0.5 * (lo + hi), 3.0 * lo)
    if hi > 0.0:
        return 3.0 * hi
    return math.inf


@_inline
def _store(md, out_t, out_y, n_out, t, W, r):
    """Sample n_out: (t, W[r, :N])."""
    N = md[MD_N]
    out_t[n_out] = t
    for i in range(N):
        out_y[n_out, i] = W[r, i]
    return n_out + 1


# ---------------------------------------------------------------------------------------------
# `segment` in named steps: the start (the flow at the initial state, the guards' reference signs,
# the first step size), then per step the step attempt with its error control, the event detection
# over the mode's guards, the phase-rate check, and either the event (samples up to it, the state
# at it) or the step's output. The per-step steps are inlined into `segment` by Numba (each is
# called from one place), and so are the step's error norm, the guards' scan test `_needs_scan` and
# the phase-rate check: a call between compiled functions passes each array as Numba's exploded
# struct (the work array alone is nine arguments), which for these cost 3-8% of a batch of return
# maps (`benchmarks/RESULTS.md`). The steps that run once per segment (`_init_guards`, `_take_event`)
# and the step cap `_step_cap` (inlined, Numba typed its large body at both of its call sites, about
# 4-5 s of the engine compile's front end) are functions of their own, compiled once without
# reference counting (`calls.inner`). `segment` is compiled without
# reference counting (`calls.entry_noalloc`): inlined, each array parameter of a step is a copy of
# the caller's variable, which would otherwise cost a reference-count pair in the step loop.
# ---------------------------------------------------------------------------------------------
@_inline
def _finish(info, code, t, h, nsteps, nrej, nfev, n_out):
    """Fill the info slots every return of `segment` leaves (so that none keeps a previous call's
    counts) and return ``code``."""
    info[INFO_T] = t
    info[INFO_H] = h
    info[INFO_NSTEPS] = nsteps
    info[INFO_NREJECT] = nrej
    info[INFO_NFEV] = nfev
    info[INFO_NOUT] = n_out
    return code


@_inline
def _start_status(md, W, D, t, info):
    """SEG_FLOW_NONFINITE or SEG_PHASE_RATE when the initial state or its flow W[0] cannot be
    integrated, else -1."""
    if not (_row_finite(W, 0, D) and _row_finite(W, _Y, D)):
        return SEG_FLOW_NONFINITE
    if md[MD_PHASE] >= 0 and not W[0, md[MD_PHASE]] > 0.0:
        info[INFO_AUX] = W[0, md[MD_PHASE]]
        info[INFO_AUX_T] = t
        return SEG_PHASE_RATE
    return -1


@_inner
def _init_guards(md, m, p, fresh, W, GW, gg):
    """Each guard's value, rate and rounding level at the start of the segment (GW) and, on a fresh
    start, its reference sign and curvature memories. Returns (has_guards, the guard of a sliding
    surface the state sits on, -1 for none)."""
    has_guards = False
    slide_g = -1
    for g in range(md[MD_NG]):
        if guard_mode(md, g) != m:
            continue
        has_guards = True
        gv, rate, scale = _guard_value_rate(md, g, W, _Y, 0, p, gg)
        GW[g, _G_VAL] = gv
        GW[g, _G_DOT] = rate
        GW[g, _G_NOISE] = _NOISE_FACTOR * _EPS * (scale + abs(gv))
        if fresh != 0:
            GW[g, _G_CURV] = 0.0
            GW[g, _G_WCURV] = -1.0
            if _fresh_sign(md, g, p, fresh, W, GW, gg, gv, rate, slide_g < 0):
                slide_g = g
    return has_guards, slide_g


@_inline
def _fresh_sign(md, g, p, fresh, W, GW, gg, gv, rate, may_slide):
    """Guard g's reference sign at a fresh start (see `segment`); True (the sign left as it was)
    when ``may_slide`` and the state sits on it and it is a sliding surface (`_slides`)."""
    if math.isfinite(gv) and abs(gv) > GW[g, _G_NOISE]:
        GW[g, _G_SIGN] = _sign(gv)
        return False
    if (may_slide and rate != 0.0 and math.isfinite(rate) and _direction_ok(md, g, _sign(rate))
            and mf_guard_active_at(md, g, W, _Y * W.shape[1], p) and _slides(md, g, p, _sign(rate), W, gg)):
        # on the guard, moving into its firing side, and the mode it leads to moves back
        # and fires at once: a sliding surface (reported, not crossed; see `_slides`)
        return True
    if rate != 0.0 and math.isfinite(rate) and (
            fresh == 1 or guard_direction(md, g) == 0 or not _direction_ok(md, g, _sign(rate))):
        GW[g, _G_SIGN] = _sign(rate)
    else:
        GW[g, _G_SIGN] = 0.0
    return False


@_inline
def _first_step(md, method, m, p, nvar, W, D, GW, rtol, atol, t_span, max_step, h_init, has_guards):
    """The first step size: h_init, else the automatic one; at most every guard's step cap.
    Returns (h, flow evaluations)."""
    nfev = 0
    if h_init > 0.0:
        h = h_init
    else:
        h = _initial_step(md, method, m, p, nvar, W, D, rtol, atol, t_span, max_step)
        nfev += 1
    if has_guards:
        for g in range(md[MD_NG]):
            if guard_mode(md, g) == m:
                c0 = _step_cap(g, GW, GW[g, _G_VAL], GW[g, _G_DOT], 1.0)
                if c0 < h:
                    h = c0
    return h, nfev


@_inline
def _stop_status(t, t_end, nsteps, max_steps, cap, n_out, nsamp):
    """The status that ends the step loop before the next step (t_end, step budget, full buffer), -1."""
    if t >= t_end:
        return SEG_T_END
    if nsteps >= max_steps:
        return SEG_MAX_STEPS
    if cap > 0 and n_out + nsamp + 1 > cap:
        return SEG_BUFFER_FULL
    return -1


@_inline
def _clamp_step(h, max_step, min_step):
    """h bounded by max_step and then from below by min_step (the time resolution)."""
    if h > max_step:
        h = max_step
    if h < min_step:
        h = min_step
    return h


@_inline
def _step_factor(err, expo, rejected):
    """Factor of the next step size after an accepted step with error norm err < 1 (Hairer's
    control as in scipy: at most _MAX_FACTOR, at most 1 right after a rejection)."""
    if err == 0.0:
        factor = _MAX_FACTOR
    else:
        factor = min(_MAX_FACTOR, _SAFETY * err ** expo)
    if rejected:
        factor = min(1.0, factor)
    return factor


@_inline
def _fsal_stage(md, method, m, p, nvar, W, D, g_fused, gg):
    """DOP853's K_12 = F(ynew), the next step's K_0 (first same as last), for the dense output, the
    guards' rates and the phase-rate test. Its weights in both error estimates are zero (_D8_E5[12] =
    _D8_E3[12] = 0, Hairer-Norsett-Wanner II.10), so it is evaluated after the error test, as in
    Hairer's dop853.f: for an accepted step, and for a rejected one only when its error norm is not
    finite (`_step_finite` then looks at all 13 stages). A rejected step costs 11 evaluations, not
    12; the steps and every value are unchanged.

    With ``g_fused`` >= 0 (`_fused_guard`) the same call gives guard g_fused's value at ynew
    (returned) and its gradient (into gg), which `_detect_events` then uses: one model call instead
    of the flow's and the guard's, with the bits of both. Returns (flow evaluations (0 for RK45,
    whose K_6 its estimate weighs: `_stages` evaluates it), the guard's value or nan)."""
    gv = math.nan
    if method == METHOD_DOP853:
        S = W.shape[1]
        if g_fused >= 0:
            gv = mf_flow_guard_vg_at(md, g_fused, W, _YNEW * S, p, W, 12 * S, gg)
        else:
            z = D - D
            rhs(md, m, W, z + _YNEW, p, nvar, z + 12)
        return 1, gv
    return 0, gv


@_inline
def _fused_guard(md, method, m, nvar):
    """The guard whose value and gradient at a step's end come with the flow there in one model call
    (`_fsal_stage`): mode m's first guard, for DOP853 without the variational equation and a model
    that has ``flow_guard_vg``; -1 otherwise."""
    if method != METHOD_DOP853 or nvar != 0 or md[MD_FLOW_GUARD_VG] == 0:
        return -1
    for g in range(md[MD_NG]):
        if guard_mode(md, g) == m:
            return g
    return -1


@_inline
def _attempt_step(md, method, m, t, t_end, h, min_step, p, nvar, W, D, rtol, atol, nst, expo, g_fused, gg):
    """Steps from (t, W[_Y]) with size h, shrunk after each rejection, until one is accepted or h
    falls below min_step. Returns (accepted, a non-finite step was rejected, the step's size hh, its
    end t_new, the next step size, the last size tried, flow evaluations, rejections, guard
    g_fused's value at the accepted step's end (`_fsal_stage`))."""
    rejected = False
    nonfinite = False
    hh = h
    t_new = t
    nfev = 0
    nrej = 0
    while not h < min_step:
        t_new = t + h
        if t_new > t_end:
            t_new = t_end
        hh = t_new - t
        nfev += _stages(md, method, m, hh, p, nvar, W, D)
        err = _error_norm(md, method, hh, rtol, atol, W, D)
        if not math.isfinite(err):
            # a finite step whose error estimate overflowed is just a step far too large
            k, gv = _fsal_stage(md, method, m, p, nvar, W, D, -1, gg)
            nfev += k
            nonfinite = not _step_finite(W, nst, D)
            h = hh * _MIN_FACTOR
        elif err < 1.0:
            k, gv = _fsal_stage(md, method, m, p, nvar, W, D, g_fused, gg)
            nfev += k
            return True, nonfinite, hh, t_new, hh * _step_factor(err, expo, rejected), h, nfev, nrej, gv
        else:
            h = hh * max(_MIN_FACTOR, _SAFETY * err ** expo)
        rejected = True
        nrej += 1
    return False, nonfinite, hh, t_new, h, h, nfev, nrej, math.nan


@_inline
def _detect_events(md, method, m, t, t_new, hh, p, nvar, W, D, GW, gg, nf, nsamp, fsal, rtol, atol, h_next,
                   g_fused, gv_fused):
    """The earliest event of mode m's guards in the accepted step, and their step caps; GW moves to
    the step's end. Guard g_fused's value at the step's end is gv_fused, its gradient in gg
    (`_fsal_stage`). Returns (kind 0/1/2, theta, guard, next step size, nf, flow evaluations)."""
    ev_kind = 0
    ev_theta = 2.0
    ev_g = -1
    nfev = 0
    tol_theta = max(2.0 * _EPS * max(abs(t), abs(t_new)) / hh, 2.0 * _EPS)
    for g in range(md[MD_NG]):
        if guard_mode(md, g) != m:
            continue
        if g == g_fused:
            gend = gv_fused
            rate_end, scale_end = _rate_and_scale(md, W, _YNEW, fsal, gg)
        else:
            gend, rate_end, scale_end = _guard_value_rate(md, g, W, _YNEW, fsal, p, gg)
        if nf == 0 and not _needs_scan(md, g, W, fsal, hh, p, GW, gend, rate_end, nsamp):
            kind = 0
            th = 1.0
            ns = GW[g, _G_SIGN]
        else:
            if nf == 0:
                # dense output only for a guard that may cross or touch zero in this step
                nf, k = _dense_coefficients(md, method, m, hh, p, nvar, W, D)
                nfev += k
            kind, th, ns = _scan_guard(md, g, W, nf, nsamp, hh, t, p, GW, gg, gend, rate_end, rtol, atol,
                                       tol_theta)
        if kind != 0 and th < ev_theta:
            ev_kind = kind
            ev_theta = th
            ev_g = g
        capg = _pole_cap(g, GW, gend, rate_end, hh, ns, _step_cap(g, GW, gend, rate_end, hh))
        if capg < h_next:
            h_next = capg
        GW[g, _G_SIGN] = ns
        GW[g, _G_VAL] = gend
        GW[g, _G_DOT] = rate_end
        GW[g, _G_NOISE] = _NOISE_FACTOR * _EPS * (scale_end + abs(gend))
    return ev_kind, ev_theta, ev_g, h_next, nf, nfev


@_inline
def _phase_rate_stop(ph, method, W, nst, nf, lim, t, hh, info):
    """Averageable model (phase state ph): True (info[INFO_AUX], info[INFO_AUX_T] = the rate and its
    time) when the phase rate is <= 0 at a stage of the step at or before theta = lim."""
    C8 = _D8_C
    C5 = _D5_C
    bad = -1
    # the rate's sign first: it is almost always positive, and the node c_s (a load from the
    # tableau, chosen by the method) is then not needed (the same test, run every step)
    for s in range(nst + 1):
        if not W[s, ph] > 0.0 and (C8[s] if method == METHOD_DOP853 else C5[s]) <= lim:
            bad = s
            break
    if bad < 0 and method == METHOD_DOP853 and nf > 0:
        for s in range(13, 16):
            if not W[s, ph] > 0.0 and C8[s] <= lim:
                bad = s
                break
    if bad < 0:
        return False
    c_s = C8[bad] if method == METHOD_DOP853 else C5[bad]
    info[INFO_AUX] = W[bad, ph]
    info[INFO_AUX_T] = t + c_s * hh
    return True


@_inner
def _take_event(md, W, D, nf, nsamp, t, hh, t_new, ev_theta, out_t, out_y, n_out):
    """Store the samples before the event and the event state; W[_Y] becomes x_minus. Returns
    (event time, samples stored)."""
    N = md[MD_N]
    cap = out_t.shape[0]
    if cap > 0:
        for j in range(1, nsamp + 1):
            th = j / nsamp
            if th >= ev_theta:
                break
            dense_eval(W, nf, th, N)
            n_out = _store(md, out_t, out_y, n_out, t + th * hh, W, _YS)
    if ev_theta >= 1.0:
        t_ev = t_new
        for i in range(D):
            W[_YS, i] = W[_YNEW, i]
    else:
        t_ev = t + ev_theta * hh
        dense_eval(W, nf, ev_theta, D)
    if cap > 0:
        n_out = _store(md, out_t, out_y, n_out, t_ev, W, _YS)
    for i in range(D):
        W[_Y, i] = W[_YS, i]
    return t_ev, n_out


@_inline
def _store_step(md, W, nf, nsamp, t, hh, t_new, out_t, out_y, n_out):
    """Store the accepted step's interior samples and its end; returns the samples stored."""
    N = md[MD_N]
    for j in range(1, nsamp):
        th = j / nsamp
        dense_eval(W, nf, th, N)
        n_out = _store(md, out_t, out_y, n_out, t + th * hh, W, _YS)
    return _store(md, out_t, out_y, n_out, t_new, W, _YNEW)


@_inline
def _advance(W, D, fsal):
    """Move to the accepted step's end: W[_Y] and, first same as last, the flow W[0] there."""
    for i in range(D):
        W[_Y, i] = W[_YNEW, i]
        W[0, i] = W[fsal, i]


@_inline
def _segment_body(md, m, t0, t_end, p, rtol, atol, max_step, h_init, method, nvar, nsamp, max_steps, fresh,
                  W, GW, gg, info, out_t, out_y):
    """Integrate mode m from (t0, W[_Y]) to the first event of its guards, or to t_end.

    Compiled once, as the C function `_segment_c` (see :func:`call_segment`); Python calls it
    through :func:`segment`.

    Parameters (all positional, numba types fixed by the Python wrapper)
    ----------
    m : int, mode.  t0, t_end : float.  p : (NP,) parameters.  rtol, atol, max_step : float.
    h_init : float, first step (<= 0: automatic, Hairer-Norsett-Wanner II.4).
    method : METHOD_DOP853 or METHOD_RK45.  nvar : int, columns of X (N x nvar, column by column
    in W[_Y, N:], X[i, j] = W[_Y, N*(1 + j) + i]) integrated along with X' = DF X (D = N + N*nvar); 0: none.
    nsamp : int, interpolant samples per step scanned for guard sign changes (1..MAX_SAMPLES).
    max_steps : int, step budget of this call.  fresh : int, 2: the first segment of a run, 1: a
    segment that starts from a reset, 0: resume after SEG_BUFFER_FULL / SEG_MAX_STEPS (same GW).
    W, GW, gg, info : work arrays from :func:`make_workspace`; W[_Y, :D] holds the initial
    state on entry and the final state on exit (x_minus at an event).
    out_t (cap,), out_y (cap, N) : sample buffer (cap = 0 disables it); info[INFO_NOUT] holds the
    number of samples already stored on entry and on exit.

    Returns one of the SEG_* codes; info[INFO_T] is the final time, info[INFO_GUARD] the guard.

    Notes
    -----
    Events (see the module docstring of hybavg.simulate for the user-level rules): every step's
    interpolant is sampled at theta = j/nsamp; a sign change of a guard between two samples whose
    values exceed its rounding level is a crossing; it counts if it is in the guard's direction,
    if the located root is a root (|gamma| there at most _POLE_RATIO times the bracket values, so
    a pole is rejected whatever the guard's scale) and if the guard's region holds at the root.
    The earliest event of all guards of the mode wins; at equal times the guard listed first
    (lowest global index) wins. The next step is capped so that a predicted zero of any guard
    falls inside it (`_step_cap`).

    A guard whose value is within rounding of zero at the start: when the flow there moves it
    strictly to one side (d gamma/dt != 0), that side is its reference sign, so continuing across
    (an identity-like reset on the guard just crossed) or moving away is not an event; the one
    exception is the first segment of a run moving into the side a rising/falling guard fires to,
    which fires at once. When d gamma/dt = 0 (e.g. a ball reset onto the floor at rest) the
    guard has no reference sign until it leaves zero; leaving it towards the side a directional
    guard fires to is then an event at the start time, the other way (or for 'either') is not.
    A guard that stays at zero never fires.
    """
    N = md[MD_N]
    D = N + N * nvar
    fsal = 12 if method == METHOD_DOP853 else 6
    nst = 12 if method == METHOD_DOP853 else 6
    expo = -1.0 / 8.0 if method == METHOD_DOP853 else -1.0 / 5.0
    nsamp = max(1, min(nsamp, MAX_SAMPLES))
    cap = out_t.shape[0]
    n_out = int(info[INFO_NOUT])
    info[INFO_GUARD] = -1.0
    info[INFO_AUX] = 0.0
    info[INFO_AUX_T] = t0
    zero = nvar - nvar  # run-time 0 (a literal would give the helpers a second specialisation)

    rhs(md, m, W, zero + _Y, p, nvar, zero)
    code = _start_status(md, W, D, t0, info)
    if code >= 0:
        return _finish(info, code, t0, h_init, zero, zero, zero + 1, n_out)
    has_guards, slide_g = _init_guards(md, m, p, fresh, W, GW, gg)
    if fresh != 0 and cap > 0 and n_out < cap:
        n_out = _store(md, out_t, out_y, n_out, t0, W, _Y)
    if slide_g >= 0:
        info[INFO_GUARD] = slide_g
        info[INFO_AUX] = guard_target(md, slide_g)
        return _finish(info, SEG_SLIDING, t0, h_init, zero, zero, zero + 1, n_out)
    if t0 >= t_end:
        return _finish(info, SEG_T_END, t0, h_init, zero, zero, zero + 1, n_out)
    h, nfev = _first_step(md, method, m, p, nvar, W, D, GW, rtol, atol, t_end - t0, max_step, h_init, has_guards)
    g_fused = _fused_guard(md, method, m, nvar)
    nfev += 1
    nsteps = 0
    nrej = 0
    t = t0
    while True:
        code = _stop_status(t, t_end, nsteps, max_steps, cap, n_out, nsamp)
        if code >= 0:
            break
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        h = _clamp_step(h, max_step, min_step)
        accepted, nonfinite, hh, t_new, h_next, h, k, r, gv_fused = _attempt_step(
            md, method, m, t, t_end, h, min_step, p, nvar, W, D, rtol, atol, nst, expo, g_fused, gg)
        nfev += k
        nrej += r
        if not accepted:
            code = SEG_FLOW_NONFINITE if nonfinite else SEG_STEP_TOO_SMALL
            info[INFO_AUX_T] = t
            break
        nsteps += 1
        # dense output: always when samples are stored, otherwise only for a guard that may
        # cross or touch zero in this step (`_detect_events`); DOP853 pays three stages for it
        nf = 0
        if cap > 0:
            nf, k = _dense_coefficients(md, method, m, hh, p, nvar, W, D)
            nfev += k
        ev_kind = 0
        ev_theta = 2.0
        ev_g = -1
        if has_guards:
            ev_kind, ev_theta, ev_g, h_next, nf, k = _detect_events(md, method, m, t, t_new, hh, p, nvar, W, D, GW,
                                                                   gg, nf, nsamp, fsal, rtol, atol, h_next,
                                                                   g_fused, gv_fused)
            nfev += k
        if md[MD_PHASE] >= 0 and _phase_rate_stop(md[MD_PHASE], method, W, nst, nf, ev_theta if ev_kind != 0 else 1.0,
                                                  t, hh, info):
            code = SEG_PHASE_RATE
            break
        h = h_next
        if ev_kind != 0:
            t, n_out = _take_event(md, W, D, nf, nsamp, t, hh, t_new, ev_theta, out_t, out_y, n_out)
            info[INFO_GUARD] = ev_g
            code = SEG_EVENT if ev_kind == 1 else SEG_GRAZING
            break
        if cap > 0:
            n_out = _store_step(md, W, nf, nsamp, t, hh, t_new, out_t, out_y, n_out)
        _advance(W, D, fsal)
        t = t_new
    return _finish(info, code, t, h, nsteps, nrej, nfev, n_out)


# ---------------------------------------------------------------------------------------------
# `segment` is compiled once, as a C function, and called through its address (md[MD_SEGMENT])
# by run_events, the return-map cycle and Python: linked into each caller instead, its whole call
# tree was optimised and emitted again in run_events, rm_cycle_ws and rm_batch (about a sixth of
# the engine's compile). The arrays it takes are C-contiguous (hybavg passes whole work arrays
# and leading row slices of them); a call with another layout is a typing error.
# ---------------------------------------------------------------------------------------------
_F1 = types.float64[::1]
_F2 = types.float64[:, ::1]
_I = types.int64
_F = types.float64
#: the argument types of `segment` (md, m, t0, t_end, p, rtol, atol, max_step, h_init, method,
#: nvar, nsamp, max_steps, fresh, W, GW, gg, info, out_t, out_y)
SEGMENT_ARGS = (types.int64[::1], _I, _F, _F, _F1, _F, _F, _F, _F, _I, _I, _I, _I, _I, _F2, _F2, _F1, _F1, _F1, _F2)
_call_segment_at = c_caller(SEGMENT_ARGS)


def _segment_c(md, nmd, m, t0, t_end, p, n_p, rtol, atol, max_step, h_init, method, nvar, nsamp, max_steps, fresh,
               W, w0, w1, GW, g0, g1, gg, ngg, info, ninfo, out_t, nt, out_y, y0, y1):
    """`segment` in C form (arrays as data pointer and shape; see :func:`hybavg._engine.calls.c_caller`)."""
    return _segment_body(as_readonly_array(md, (nmd,)), m, t0, t_end, as_array(p, (n_p,)), rtol, atol, max_step, h_init,
                         method, nvar, nsamp, max_steps, fresh, as_array(W, (w0, w1)), as_array(GW, (g0, g1)),
                         as_array(gg, (ngg,)), as_array(info, (ninfo,)), as_array(out_t, (nt,)),
                         as_array(out_y, (y0, y1)))


#: no reference counting (see :mod:`hybavg._engine.calls`): the C form allocates nothing
_SEGMENT_C_OPTIONS: dict = {"cache": True, "error_model": "numpy", "_nrt": False}
_segment_lock = threading.Lock()
_segment_cfunc: list = []


def segment_address() -> int:
    """The address of the compiled `segment` (compiled, or loaded from the cache, on first use)."""
    if not _segment_cfunc:
        with _segment_lock:
            if not _segment_cfunc:
                sig = types.int64(*c_argument_types(SEGMENT_ARGS))
                _segment_cfunc.append(cfunc(sig, **_SEGMENT_C_OPTIONS)(_segment_c))
    return int(_segment_cfunc[0].address)


def bind(md: np.ndarray) -> np.ndarray:
    """Write the address of the compiled `segment` into the model descriptor (md[MD_SEGMENT]) and
    return md: every kernel that integrates reaches `segment` through it. A read-only md (as
    :func:`hybavg._codegen.compile_model` makes it) stays read-only."""
    addr = segment_address()
    if md[MD_SEGMENT] != addr:
        ro = not md.flags.writeable
        if ro:
            md.flags.writeable = True
        md[MD_SEGMENT] = addr
        if ro:
            md.flags.writeable = False
    return md


@_inline
def call_segment(md, m, t0, t_end, p, rtol, atol, max_step, h_init, method, nvar, nsamp, max_steps, fresh,
                 W, GW, gg, info, out_t, out_y):
    """`segment` for compiled callers: the one compiled copy, at md[MD_SEGMENT]."""
    return _call_segment_at(md[MD_SEGMENT], (md, m, t0, t_end, p, rtol, atol, max_step, h_init, method, nvar, nsamp,
                                             max_steps, fresh, W, GW, gg, info, out_t, out_y))


@entry_noalloc
def _segment_entry(md, m, t0, t_end, p, rtol, atol, max_step, h_init, method, nvar, nsamp, max_steps, fresh,
                   W, GW, gg, info, out_t, out_y):
    return call_segment(md, m, t0, t_end, p, rtol, atol, max_step, h_init, method, nvar, nsamp, max_steps, fresh,
                        W, GW, gg, info, out_t, out_y)


def segment(md, m, t0, t_end, p, rtol, atol, max_step, h_init, method, nvar, nsamp, max_steps, fresh,
            W, GW, gg, info, out_t, out_y):
    """`_segment_body` (its docstring has the parameters and the rules) called from Python; binds md."""
    bind(md)
    return _segment_entry(md, m, t0, t_end, p, rtol, atol, max_step, h_init, method, nvar, nsamp, max_steps, fresh,
                          W, GW, gg, info, out_t, out_y)


@njit(cache=True, error_model="numpy")
def apply_reset(md, g, x, p, out):
    """out[:N] = R_g(x); returns False when the result is not finite."""
    N = md[MD_N]
    mf_reset(md, g, x[:N], p, out[:N])
    return _all_finite(out, N)


@_inner
def saltation(md, m, g, x, p, X, ncol, f, gg):
    """Apply the saltation of guard g of mode m at the event state x = x^- to the columns of X:
    X[:, :ncol] <- (I - F Dgamma / (Dgamma . F)) X[:, :ncol], F = F_m(x) and Dgamma = Dgamma_g(x)
    (f and gg receive them). Returns Dgamma . F; when it is zero or not finite (grazing: the
    saltation is undefined) X is left as it is.

    Derivation (the paper's eq. (3) (gradTTI) at a point of the orbit rather than at t = 0): the event
    time tau(x0) of gamma(Phi(tau(x0), x0)) = 0 has Dtau = -Dgamma Phi_x / (Dgamma . F), so the event
    state x^- = Phi(tau(x0), x0) has D x^- = F Dtau + Phi_x = (I - F Dgamma / (Dgamma . F)) Phi_x
    (Aizerman & Gantmacher's saltation; e.g. Burden, Revzen & Sastry, IEEE TAC 60 (2015), eq. (20)).
    """
    N = md[MD_N]
    mf_flow(md, m, x, p, f)
    mf_guard_grad(md, g, x, p, gg)
    den = 0.0
    for i in range(N):
        den += gg[i] * f[i]
    if not (math.isfinite(den) and den != 0.0):
        return den
    for k in range(ncol):
        w = 0.0
        for i in range(N):
            w += gg[i] * X[i, k]
        w /= den
        for i in range(N):
            X[i, k] -= f[i] * w
    return den


@_inner
def reset_jacobian_product(md, g, x, p, X, out, ncol, DR):
    """out[:, :ncol] = DR_g(x) X[:, :ncol] (DR receives the reset's Jacobian): the chain rule through
    the reset, D(R o Phi) = DR (I - F Dgamma / (Dgamma . F)) Phi_x (eq. (4) (npDRgeneral))."""
    N = md[MD_N]
    mf_reset_jac(md, g, x, p, DR)
    for i in range(N):
        for k in range(ncol):
            s = 0.0
            for j in range(N):
                s += DR[i, j] * X[j, k]
            out[i, k] = s


@njit(cache=True, error_model="numpy")
def saltation_jacobian(md, m, g, x, X, p, out):
    """Jacobian of the event-to-event map across guard g of mode m at the event state x:
    out = DR_g(x) (I - F Dgamma / (Dgamma . F)) X, with F = F_m(x) and X the flow's state-transition
    matrix up to the event (:func:`saltation`, then :func:`reset_jacobian_product`; the return-map
    cycle uses the same two steps). Returns Dgamma . F; when it is zero or not finite (grazing) out
    is DR_g(x) X, without the undefined saltation.
    """
    N = md[MD_N]
    f = np.empty(N)
    gg = np.empty(N)
    S = X.copy()
    DR = np.empty((N, N))
    den = saltation(md, m, g, x, p, S, N, f, gg)
    reset_jacobian_product(md, g, x, p, S, out, N, DR)
    return den


# ---------------------------------------------------------------------------------------------
# The event loop of a simulation: segments, resets and their bookkeeping without a round trip to
# Python per event (hybavg.simulate decides every status; this loop only hands back the events
# that may end the run).
# ---------------------------------------------------------------------------------------------
@entry_noalloc
def run_events(md, t_end, p, rtol, atol, max_step, h_first, method, nsamp, max_steps, W, GW, gg, info,
               out_t, out_y, seg_end, seg_mode, ev_t, ev_g, ev_xm, ev_xp, ictl, fctl):
    """Integrate from event to event, applying each reset, until something may end the run.

    The run's state is in ``ictl`` (int64: RUN_I_* slots: samples stored, events, segments, steps,
    rejected steps, evaluations, mode, ``fresh`` of `segment`, first sample of the open segment, the
    `until` guard, max_events, the sample window) and ``fctl`` (float64: RUN_F_* slots: t, the
    first step of the next call, the Zeno ratio threshold, the same-time threshold in ulps). Each
    `segment` call writes its samples into the next ``ictl[RUN_I_CHUNK]`` rows of out_t/out_y (the
    window simulate always gave it, so the steps do not depend on what was stored before); a
    segment that ends (at an event or a stop) records (end, mode) in seg_end/seg_mode when it has
    samples; an event records t, guard, x_minus, x_plus = R(x_minus) in ev_t, ev_g, ev_xm, ev_xp and
    continues in the guard's target mode.

    Returns a SEG_* code other than SEG_EVENT/SEG_BUFFER_FULL when the last segment stopped (its
    segment closed), RUN_RESET_NONFINITE when a reset gave a non-finite state (the event row is
    filled but not counted), RUN_ROOM when a buffer has no room left (grow it and call again), or
    SEG_EVENT after an event that may end the run: the `until` guard fired, max_events reached, the
    last inter-event ratio below the Zeno threshold, or two events within the same-time threshold.
    """
    N = md[MD_N]
    zero = nsamp - nsamp       # run-time zero: `segment` keeps the specialisation simulate uses
    chunk = ictl[RUN_I_CHUNK]
    while True:
        k = ictl[RUN_I_NOUT]
        ne = ictl[RUN_I_NEV]
        if (k + chunk > out_t.shape[0] or ne >= ev_t.shape[0] or ictl[RUN_I_NSEG] >= seg_end.shape[0]):
            return RUN_ROOM
        m = ictl[RUN_I_MODE]
        t = fctl[RUN_F_T]
        info[INFO_NOUT] = 0.0
        code = call_segment(md, m, t, t_end, p, rtol, atol, max_step, fctl[RUN_F_H], method, zero, nsamp,
                            max_steps - ictl[RUN_I_NSTEPS], ictl[RUN_I_FRESH], W, GW, gg, info,
                            out_t[k:k + chunk], out_y[k:k + chunk])
        k += int(info[INFO_NOUT])
        ictl[RUN_I_NOUT] = k
        ictl[RUN_I_NSTEPS] += int(info[INFO_NSTEPS])
        ictl[RUN_I_NREJ] += int(info[INFO_NREJECT])
        ictl[RUN_I_NFEV] += int(info[INFO_NFEV])
        t = info[INFO_T]
        fctl[RUN_F_T] = t
        if code == SEG_BUFFER_FULL or (code == SEG_MAX_STEPS and ictl[RUN_I_NSTEPS] < max_steps):
            ictl[RUN_I_FRESH] = 0
            fctl[RUN_F_H] = info[INFO_H]
            continue
        if code != SEG_EVENT:
            _close_segment(ictl, seg_end, seg_mode, m)
            return code
        g = int(info[INFO_GUARD])
        xm = ev_xm[ne]
        xp = ev_xp[ne]
        for i in range(N):
            xm[i] = W[_Y, i]
        if not apply_reset(md, g, xm, p, xp):
            _close_segment(ictl, seg_end, seg_mode, m)
            ev_t[ne] = t
            ev_g[ne] = g
            return RUN_RESET_NONFINITE
        ev_t[ne] = t
        ev_g[ne] = g
        ne += 1
        ictl[RUN_I_NEV] = ne
        _close_segment(ictl, seg_end, seg_mode, m)
        m_next = guard_target(md, g)
        ictl[RUN_I_MODE] = m_next
        for i in range(N):
            W[_Y, i] = xp[i]
        ictl[RUN_I_FRESH] = 1
        # back in the same mode (the same vector field), the next segment starts with the step the
        # integration had reached (the error control's proposal at the event, capped by the guards
        # there): the automatic first step (Hairer-Norsett-Wanner II.4) is a cautious guess that the
        # step control then grows back over several steps after every reset. In another mode the
        # flow's scales are others: the automatic step. A user's first_step is kept.
        fctl[RUN_F_H] = h_first if (h_first > 0.0 or m_next != m) else info[INFO_H]
        if g == ictl[RUN_I_UNTIL] or ne >= ictl[RUN_I_MAXEV]:
            return SEG_EVENT
        if ne >= 2 and ev_t[ne - 1] - ev_t[ne - 2] <= fctl[RUN_F_SAME] * (np.nextafter(abs(t), np.inf) - abs(t)):
            return SEG_EVENT
        if ne >= 3:
            d1 = ev_t[ne - 1] - ev_t[ne - 2]
            d0 = ev_t[ne - 2] - ev_t[ne - 3]
            if d1 > 0.0 and d0 > 0.0 and d1 / d0 < fctl[RUN_F_RATIO]:
                return SEG_EVENT


@_inner
def _close_segment(ictl, seg_end, seg_mode, m):
    k = ictl[RUN_I_NOUT]
    if k > ictl[RUN_I_SEG0]:
        ns = ictl[RUN_I_NSEG]
        seg_end[ns] = k
        seg_mode[ns] = m
        ictl[RUN_I_NSEG] = ns + 1
    ictl[RUN_I_SEG0] = k
