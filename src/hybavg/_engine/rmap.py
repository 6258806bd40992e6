"""Compiled return-map kernels: one cycle through the guards, its exact Jacobian, Newton, batches.

Compiled once for every model, like :mod:`hybavg._engine.kernels`: the model arrives as the
descriptor ``md`` (:mod:`hybavg._engine.contract`) and its functions are called through their
addresses (:mod:`hybavg._engine.calls`).

Mathematics
-----------
Each flow segment is the engine's :func:`hybavg._engine.kernels.segment` (DOP853 with its dense output,
guard-crossing detection by direction and 'where' region, root location on the interpolant, the
phase-rate check of averageable models), with the variational equation dX/dt = DF(x) X alongside
when the Jacobian is wanted. The cycle starts on the section, resets at every event and stops at
the section guard (after its reset for the reset-image section, before it for the guard section).

Saltation: with tau(x0) defined by gamma(Phi(tau(x0), x0)) = 0, differentiating (the paper's eq. (1)
(TTI) at a point of the orbit rather than at t = 0) gives, as in eq. (3) (gradTTI),
Dtau = -Dgamma Phi_x / (Dgamma . F), with F and Dgamma at the event point x^- before the reset.
Hence D x^- = F Dtau + Phi_x = (I - F Dgamma / (Dgamma . F)) Phi_x and, through the reset,
D(R o Phi) = DR (I - F Dgamma / (Dgamma . F)) Phi_x. At t = 0 (Phi_x = I) restricted to the slow
columns this is the paper's eq. (4) (npDRgeneral). The chain rule composes these factors over the
events of one cycle (the Remark "Multiple hybrid modes": the product of the DR_bar_i).
The engine has one implementation of each factor, :func:`hybavg._engine.kernels.saltation` and
:func:`hybavg._engine.kernels.reset_jacobian_product`.

Charts: on the reset-image section {x1 = 0} (Def. 1(v)(a)) the coordinates are the slow states and
Dx/dx2 is the embedding; on a guard section {gamma = 0} one state x_j is solved from gamma = 0 by
Newton's method, and Dx/du has the columns e_c - e_j (dgamma/dx_c) / (dgamma/dx_j), tangent to the
guard; the projected Jacobian at the end lies in ker Dgamma, so reading off the coordinate rows is
the derivative in the chart.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .calls import (
    guard_target,
    inlined,
    inner,
    inner_alloc,
    mf_flow,
    mf_guard,
    mf_guard_active,
    mf_guard_grad,
    mf_reset,
    mf_reset_jac,
)
from .contract import (
    INFO_GUARD,
    INFO_NOUT,
    INFO_NSTEPS,
    INFO_T,
    METHOD_DOP853,
    RM_F_ATOL,
    RM_F_MAXSTEP,
    RM_F_MAXTIME,
    RM_F_PHASE,
    RM_F_RTOL,
    RM_FLOW_NONFINITE,
    RM_GUARD_NOT_REACHED,
    RM_I_COORDS,
    RM_I_ELIM,
    RM_I_GUARD,
    RM_I_KIND,
    RM_I_MAXEVENTS,
    RM_I_MAXSTEPS,
    RM_I_NC,
    RM_MAX_EVENTS,
    RM_MAX_STEPS,
    RM_NEWTON_DIVERGED,
    RM_NEWTON_MAXITER,
    RM_NEWTON_SINGULAR,
    RM_NEWTON_STAGNATED,
    RM_OFF_SECTION,
    RM_OK,
    RM_OP_MAP,
    RM_PHASE_RATE,
    RM_RESET_NONFINITE,
    RM_SECTION_START,
    RM_SLIDING,
    RM_STEP_UNDERFLOW,
    RM_TANGENTIAL,
    RM_VAR_OVERFLOW,
    SEG_EVENT,
    SEG_FLOW_NONFINITE,
    SEG_GRAZING,
    SEG_MAX_STEPS,
    SEG_PHASE_RATE,
    SEG_SLIDING,
    SEG_T_END,
)
from .contract import W_Y as _Y
from .kernels import _all_finite, call_segment, make_workspace, reset_jacobian_product, saltation

RM_EPS = 2.220446049250313e-16
RM_NSAMP = 4         # interpolant samples per step scanned for guard crossings (engine default)

# Kernels called only from compiled code carry no CPython or C wrapper (``inner``). A kernel called
# from one place is inlined into it by Numba (``inlined``), so that it is not compiled, optimised and
# linked as a library of its own and then optimised again in its caller (Numba links every callee's
# module into its caller's and optimises the whole module again).
_inline = inlined


@inner_alloc
def rm_workspace(md, n, nc):
    """The work arrays of :func:`rm_cycle_ws` for n states and nc section coordinates (allocated
    once per Newton search or evaluation: a cycle itself allocates nothing)."""
    W, GW, gg, sinfo = make_workspace(md, nc)
    return (W, GW, gg, sinfo, np.zeros(0), np.zeros((0, n)), np.empty(n), np.zeros((n, n)),
            np.zeros((n, n)), np.empty(n), np.empty((n, n)), np.empty(n), np.empty(n))


@_inline
def _solve_onto_guard(md, gs, jel, x, p, grad):
    """Place x on the section guard gamma_gs = 0 by Newton's method in x_jel alone, from the value
    x holds; True when it converged and the guard's region holds there."""
    ok = False
    for _it in range(60):
        gv = mf_guard(md, gs, x, p)
        mf_guard_grad(md, gs, x, p, grad)
        if not (math.isfinite(gv) and math.isfinite(grad[jel])) or grad[jel] == 0.0:
            break
        dxj = gv / grad[jel]
        x[jel] -= dxj
        if gv == 0.0 or abs(dxj) <= 4.0 * RM_EPS * abs(x[jel]):
            ok = True
            break
    return ok and mf_guard_active(md, gs, x, p)


@_inline
def _start_on_guard(md, p, icfg, n, nc, x, X, grad, xo, DR):
    """The start of a cycle on a guard section: x(u) on gamma_gs = 0 (the chart u -> x(u)) and,
    through the section guard's reset, x <- R_gs(x(u)), X <- DR_gs Dx/du. Returns a status."""
    gs = icfg[RM_I_GUARD]
    jel = icfg[RM_I_ELIM]
    if not _solve_onto_guard(md, gs, jel, x, p, grad):
        return RM_SECTION_START
    # Dx/du: column c is e_{coord c} - e_jel (dgamma/dx_coord) / (dgamma/dx_jel), tangent to G;
    # then through the section's reset: X0 = DR_gs Dx/du
    mf_guard_grad(md, gs, x, p, grad)
    mf_reset(md, gs, x, p, xo)
    if not _all_finite(xo, n):
        return RM_RESET_NONFINITE
    mf_reset_jac(md, gs, x, p, DR)
    for c in range(nc):
        jc = icfg[RM_I_COORDS + c]
        s = -grad[jc] / grad[jel]
        for i in range(n):
            X[i, c] = DR[i, jc] + DR[i, jel] * s
    for i in range(n):
        x[i] = xo[i]
    return RM_OK


@_inline
def _start(md, u, p, icfg, fcfg, xref, n, nc, x, X, grad, xo, DR):
    """The state x and its derivative X (N x nc) with respect to the section coordinates u where
    the cycle starts. Returns a status."""
    for i in range(n):
        for j in range(n):
            X[i, j] = 0.0
    for i in range(n):
        x[i] = xref[i]
    for c in range(nc):
        x[icfg[RM_I_COORDS + c]] = u[c]
    if icfg[RM_I_KIND] == 0:
        # Def. 1(v)(a): the reset image of the section guard is {x1 = const}; chart x2 -> (c, x2)
        x[icfg[RM_I_ELIM]] = fcfg[RM_F_PHASE]
        for c in range(nc):
            X[icfg[RM_I_COORDS + c], c] = 1.0
        return RM_OK
    return _start_on_guard(md, p, icfg, n, nc, x, X, grad, xo, DR)


@_inline
def _segment_failure(md, m, code, want_jac, x, p, fx, n):
    """The return-map status of a segment that ended without an event (``code`` != SEG_EVENT)."""
    if code == SEG_T_END:
        return RM_GUARD_NOT_REACHED
    if code == SEG_MAX_STEPS:
        return RM_MAX_STEPS
    if code == SEG_FLOW_NONFINITE:
        if want_jac:
            # a finite state with a finite field: only the variational matrix overflowed
            mf_flow(md, m, x, p, fx)
            if _all_finite(x, n) and _all_finite(fx, n):
                return RM_VAR_OVERFLOW
        return RM_FLOW_NONFINITE
    if code == SEG_PHASE_RATE:
        return RM_PHASE_RATE
    if code == SEG_GRAZING:
        return RM_TANGENTIAL
    if code == SEG_SLIDING:
        return RM_SLIDING
    return RM_STEP_UNDERFLOW


@_inline
def _flow_segment(md, m, t, p, icfg, fcfg, want_jac, n, nc, nsteps, x, X, ws):
    """Flow mode m from (t, x, X) to its first event, or to the end of the time or step budget;
    x receives the final state, the workspace's W[_Y] the augmented one. Returns the SEG_* code."""
    W, GW, gg, sinfo, out_t, out_y = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5]
    # run-time (not literal) values, so that segment is the same specialisation simulate() uses
    zero = nc - nc
    nvar = nc if want_jac else zero
    for i in range(n):
        W[_Y, i] = x[i]
    if want_jac:
        for i in range(n):
            for j in range(nc):
                W[_Y, n * (1 + j) + i] = X[i, j]
    sinfo[INFO_NOUT] = 0.0
    code = call_segment(md, m, t, fcfg[RM_F_MAXTIME], p, fcfg[RM_F_RTOL], fcfg[RM_F_ATOL], fcfg[RM_F_MAXSTEP],
                        -1.0, zero + METHOD_DOP853, nvar, zero + RM_NSAMP, icfg[RM_I_MAXSTEPS] - nsteps,
                        int(nc >= 0), W, GW, gg, sinfo, out_t, out_y)
    for i in range(n):
        x[i] = W[_Y, i]
    return code


@_inline
def _cross(md, m, g, p, want_jac, end_here, n, nc, x, X, ws):
    """The event of guard g at x = x^-: with the Jacobian, the saltation (eq. (3) (gradTTI)) of the
    variational columns the segment carried; then, unless the cycle ends here (before the section
    guard's reset), the reset x <- R_g(x^-) and X <- DR_g X (eq. (4) (npDRgeneral)). Returns a status."""
    W, Xs, xo, DR, grad, fx = ws[0], ws[8], ws[9], ws[10], ws[11], ws[12]
    if want_jac:
        for i in range(n):
            for j in range(nc):
                Xs[i, j] = W[_Y, n * (1 + j) + i]
        den = saltation(md, m, g, x, p, Xs, nc, fx, grad)
        if not (math.isfinite(den) and den != 0.0):
            return RM_TANGENTIAL
    if end_here:
        if want_jac:
            for i in range(n):
                for k in range(nc):
                    X[i, k] = Xs[i, k]
        return RM_OK
    mf_reset(md, g, x, p, xo)
    if not _all_finite(xo, n):
        return RM_RESET_NONFINITE
    if want_jac:
        reset_jacobian_product(md, g, x, p, Xs, X, nc, DR)
    for i in range(n):
        x[i] = xo[i]
    return RM_OK


@_inline
def _read_off(icfg, fcfg, want_jac, nc, x, X, out_u, out_J):
    """P(u) and DP(u) in the section's coordinates from the state where the cycle ended."""
    if icfg[RM_I_KIND] == 0 and abs(x[icfg[RM_I_ELIM]] - fcfg[RM_F_PHASE]) > 1e-9 * (1.0 + abs(fcfg[RM_F_PHASE])):
        return RM_OFF_SECTION
    for c in range(nc):
        out_u[c] = x[icfg[RM_I_COORDS + c]]
        if want_jac:
            for k in range(nc):
                out_J[c, k] = X[icfg[RM_I_COORDS + c], k]
    return RM_OK


@inner
def rm_cycle_ws(md, u, p, icfg, fcfg, xref, want_jac, out_u, out_J, out_x, info, ws):
    """Evaluate the return map at section coordinates u, with the work arrays ``ws`` of
    :func:`rm_workspace` (every entry that is read is written first, so a reused workspace gives
    the same bits as a fresh one).

    out_u[:] = P(u); out_J[:, :] = DP(u) when want_jac; out_x[:] = the full state where the cycle
    ends (after the section guard's reset for kind 0, before it for kind 1); info[0] = flow time,
    info[1] = number of steps, info[2] = number of events. Returns a status code (RM_OK on success).

    Each flow segment is the engine's ``segment`` (DOP853, dense output, event location, phase-rate
    check), with the variational equation when want_jac; X, the derivative of the state with respect
    to the nc section coordinates, is carried as N x nc (the engine integrates only those columns).
    """
    n = xref.shape[0]  # == N, but a run-time size: LLVM then does not unroll every loop (compile time)
    nc = icfg[RM_I_NC]
    gs = icfg[RM_I_GUARD]
    x, X = ws[6], ws[7]
    info[0] = 0.0
    info[1] = 0.0
    info[2] = 0.0
    status = _start(md, u, p, icfg, fcfg, xref, n, nc, x, X, ws[11], ws[9], ws[10])
    if status != RM_OK:
        for i in range(n):
            out_x[i] = x[i]
        return status
    m = guard_target(md, gs)
    t = 0.0
    nsteps = 0
    nevents = 0
    while True:
        code = _flow_segment(md, m, t, p, icfg, fcfg, want_jac, n, nc, nsteps, x, X, ws)
        t = ws[3][INFO_T]
        nsteps += int(ws[3][INFO_NSTEPS])
        if code != SEG_EVENT:
            status = _segment_failure(md, m, code, want_jac, x, p, ws[12], n)
            break
        g = int(ws[3][INFO_GUARD])
        nevents += 1
        # the cycle ends on the section guard: before its reset on a guard section (kind 1)
        status = _cross(md, m, g, p, want_jac, g == gs and icfg[RM_I_KIND] == 1, n, nc, x, X, ws)
        if status != RM_OK or g == gs:
            break
        if nevents >= icfg[RM_I_MAXEVENTS]:
            status = RM_MAX_EVENTS
            break
        m = guard_target(md, g)
    info[0] = t
    info[1] = nsteps
    info[2] = nevents
    for i in range(n):
        out_x[i] = x[i]
    if status != RM_OK:
        return status
    return _read_off(icfg, fcfg, want_jac, nc, x, X, out_u, out_J)


@inner_alloc
def rm_solve(A, b, out):
    """Solve A out = b by Gaussian elimination with partial pivoting; False when singular."""
    n = b.shape[0]
    M = A.copy()
    r = b.copy()
    for k in range(n):
        piv = k
        big = abs(M[k, k])
        for i in range(k + 1, n):
            if abs(M[i, k]) > big:
                big = abs(M[i, k])
                piv = i
        if not (big > 1e-300) or not math.isfinite(big):
            return False
        if piv != k:
            for j in range(n):
                tmp = M[k, j]
                M[k, j] = M[piv, j]
                M[piv, j] = tmp
            tmp = r[k]
            r[k] = r[piv]
            r[piv] = tmp
        for i in range(k + 1, n):
            f = M[i, k] / M[k, k]
            for j in range(k, n):
                M[i, j] -= f * M[k, j]
            r[i] -= f * r[k]
    for i in range(n - 1, -1, -1):
        s = r[i]
        for j in range(i + 1, n):
            s -= M[i, j] * out[j]
        out[i] = s / M[i, i]
        if not math.isfinite(out[i]):
            return False
    return True


@inner
def rm_norm(v):
    s = 0.0
    for i in range(v.shape[0]):
        s = max(s, abs(v[i]))
    return s


@_inline
def _newton_correction(Jm, res, A, b, d, nc):
    """Newton's correction d solving (DP - I) d = -(P(u) - u); False when the system is singular."""
    for i in range(nc):
        for j in range(nc):
            A[i, j] = Jm[i, j] - (1.0 if i == j else 0.0)
        b[i] = -res[i]
    return rm_solve(A, b, d)


@_inline
def _line_search(md, p, icfg, fcfg, xref, tol, jac, nres, u, d, res, Jm, out_x, inf_, tr, ws):
    """The full Newton step u + d when it reduces the residual, else the step halved (up to 20
    times; a trial point where the map fails counts as no reduction). On success u, res, Jm, out_x
    and inf_ take the accepted point's values. Returns (accepted, residual, last failing status)."""
    ut, rt, Jt, xt, inf_t = tr
    nc = u.shape[0]
    lam = 1.0
    last_st = RM_OK
    for _h in range(21):
        for i in range(nc):
            ut[i] = u[i] + lam * d[i]
        st = rm_cycle_ws(md, ut, p, icfg, fcfg, xref, jac, rt, Jt, xt, inf_t, ws)
        if st == RM_OK:
            nt = 0.0
            for i in range(nc):
                nt = max(nt, abs(rt[i] - ut[i]))
            if nt < nres or nt <= tol * max(1.0, rm_norm(ut)):
                for i in range(nc):
                    u[i] = ut[i]
                    res[i] = rt[i] - ut[i]
                    for j in range(nc):
                        Jm[i, j] = Jt[i, j]
                for i in range(xt.shape[0]):
                    out_x[i] = xt[i]
                for i in range(3):
                    inf_[i] = inf_t[i]
                return True, nt, last_st
        else:
            last_st = st
        lam *= 0.5
    return False, nres, last_st


@_inline
def rm_newton(md, u0, p, icfg, fcfg, xref, tol, maxiter, out_u, out_J, out_x, info):
    """Newton's method for P(u) = u with the exact Jacobian and a backtracking (damped) fallback.

    Converged when |P(u) - u|_inf <= tol max(1, |u|_inf) and Newton's correction (the estimated
    distance to the fixed point) is that small too, or after one more full step once the residual is
    (so a multiplier near 1 cannot stop the iteration far from the fixed point, and integration
    noise cannot keep it going). A full Newton step is taken when it reduces the residual;
    otherwise the step is halved (`_line_search`). info: [iterations, residual, flow time, inner
    status, steps, events]. Returns a status code; on RM_OK out_u, out_J, out_x belong to the
    converged point.
    """
    nc = u0.shape[0]
    n = xref.shape[0]
    u = u0.copy()
    r = np.empty(nc)
    Jm = np.empty((nc, nc))
    trial = (np.empty(nc), np.empty(nc), np.empty((nc, nc)), np.empty(n), np.zeros(3))
    A = np.empty((nc, nc))
    b = np.empty(nc)
    res = np.empty(nc)
    dvec = np.empty(nc)
    inf_ = np.zeros(3)
    info[0] = 0.0
    info[1] = math.inf
    info[3] = 0.0
    jac = nc >= 0  # a run-time True (a literal would make Numba compile rm_cycle_ws twice)
    ws = rm_workspace(md, n, nc)  # one workspace for every cycle of the search
    st = rm_cycle_ws(md, u, p, icfg, fcfg, xref, jac, r, Jm, out_x, inf_, ws)
    if st != RM_OK:
        info[3] = st
        return st
    for i in range(nc):
        res[i] = r[i] - u[i]
    nres = rm_norm(res)
    it = 0
    polished = False
    status = RM_NEWTON_MAXITER
    while True:
        info[1] = nres
        scale = tol * max(1.0, rm_norm(u))
        # |d| estimates the distance to the fixed point, which exceeds the residual by
        # 1/|1 - lambda| for a multiplier lambda near 1
        solved = _newton_correction(Jm, res, A, b, dvec, nc)
        if nres <= scale and (polished or (solved and rm_norm(dvec) <= scale)):
            status = RM_OK
            break
        if not solved:
            status = RM_OK if nres <= scale else RM_NEWTON_SINGULAR
            break
        if it >= maxiter:
            status = RM_NEWTON_MAXITER
            break
        if nres <= scale:
            polished = True  # one more full step, then stop (the residual is at the tolerance)
        it += 1
        accepted, nres, last_st = _line_search(md, p, icfg, fcfg, xref, tol, jac, nres, u, dvec, res, Jm, out_x,
                                               inf_, trial, ws)
        if not accepted:
            if polished:
                status = RM_OK  # the polishing step did not help: keep the converged point
                break
            info[3] = last_st
            status = last_st if last_st != RM_OK else RM_NEWTON_STAGNATED
            break
        if not math.isfinite(nres) or rm_norm(u) > 1e300:
            status = RM_NEWTON_DIVERGED
            break
    info[0] = it
    info[1] = nres
    info[2] = inf_[0]
    info[4] = inf_[1]
    info[5] = inf_[2]
    for i in range(nc):
        out_u[i] = u[i]
        for j in range(nc):
            out_J[i, j] = Jm[i, j]
    return status


@njit(cache=True, nogil=True, error_model="numpy")
def rm_batch(md, op, U, PP, icfg, fcfg, xref, want_jac, tol, maxiter, out_U, out_J, out_X, out_info, out_status,
             q0, q1):
    """Tasks q0 .. q1-1 of a batch, without the GIL (the Python layer runs ranges of tasks on a
    pool of threads, checking for interrupts and reporting progress between them):
    op RM_OP_MAP evaluates the map at U[q] with parameters PP[q] (rm_cycle_ws),
    op RM_OP_NEWTON runs rm_newton from the guess U[q]. Outputs are indexed by task; out_info has
    6 columns (the map uses the first 3). One workspace serves the range (a reused workspace gives
    the same bits as a fresh one, so no result depends on how the tasks are split or on the number
    of threads)."""
    n = xref.shape[0]
    nc = icfg[RM_I_NC]
    ws = rm_workspace(md, n, nc)
    # task q's rows are copied into these arrays and its results back: a view per row (U[q], PP[q],
    # out_U[q], ...) increments and decrements the reference count of the whole array, which every
    # thread of a batch shares, 12 atomic operations per task on cache lines all cores write (about
    # 1% of a map's samples in perf on one thread); the outputs are copied in too, so an entry a task
    # leaves unwritten keeps its value, as with the views
    npk = PP.shape[1]
    ni = out_info.shape[1]
    u = np.empty(nc)
    pq = np.empty(npk)
    ou = np.empty(nc)
    oJ = np.empty((nc, nc))
    ox = np.empty(n)
    oi = np.empty(ni)
    for q in range(q0, q1):
        for c in range(nc):
            u[c] = U[q, c]
            ou[c] = out_U[q, c]
            for k in range(nc):
                oJ[c, k] = out_J[q, c, k]
        for j in range(npk):
            pq[j] = PP[q, j]
        for i in range(n):
            ox[i] = out_X[q, i]
        for j in range(ni):
            oi[j] = out_info[q, j]
        if op == RM_OP_MAP:
            out_status[q] = rm_cycle_ws(md, u, pq, icfg, fcfg, xref, want_jac, ou, oJ, ox, oi, ws)
        else:
            out_status[q] = rm_newton(md, u, pq, icfg, fcfg, xref, tol, maxiter, ou, oJ, ox, oi)
        for c in range(nc):
            out_U[q, c] = ou[c]
            for k in range(nc):
                out_J[q, c, k] = oJ[c, k]
        for i in range(n):
            out_X[q, i] = ox[i]
        for j in range(ni):
            out_info[q, j] = oi[j]
