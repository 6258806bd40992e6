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

Saltation: with tau(x0) defined by gamma(Phi(tau(x0), x0)) = 0, differentiating (the paper's eq.
(TTI) at a point of the orbit rather than at t = 0) gives, as in eq. (gradTTI),
Dtau = -Dgamma Phi_x / (Dgamma . F), with F and Dgamma at the event point x^- before the reset.
Hence D x^- = F Dtau + Phi_x = (I - F Dgamma / (Dgamma . F)) Phi_x and, through the reset,
D(R o Phi) = DR (I - F Dgamma / (Dgamma . F)) Phi_x. At t = 0 (Phi_x = I) restricted to the slow
columns this is the paper's eq. (npDRgeneral). The chain rule composes these factors over the
events of one cycle (the Remark "Multiple hybrid modes": the product of the DR_bar_i).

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

from .calls import guard_target, mf_flow, mf_guard, mf_guard_active, mf_guard_grad, mf_reset, mf_reset_jac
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
    RM_MODEL_RAISED,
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
from .kernels import make_workspace, segment

RM_EPS = 2.220446049250313e-16
RM_NSAMP = 4         # interpolant samples per step scanned for guard crossings (engine default)


@njit(cache=True, error_model="numpy")
def rm_workspace(md, n, nc):
    """The work arrays of :func:`rm_cycle_ws` for n states and nc section coordinates (allocated
    once per Newton search or evaluation: a cycle itself allocates nothing)."""
    W, GW, gg, sinfo = make_workspace(md, nc)
    return (W, GW, gg, sinfo, np.zeros(0), np.zeros((0, n)), np.empty(n), np.zeros((n, n)),
            np.zeros((n, n)), np.empty(n), np.empty((n, n)), np.empty(n), np.empty(n))


@njit(cache=True, error_model="numpy")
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
    kind = icfg[RM_I_KIND]
    gs = icfg[RM_I_GUARD]
    jel = icfg[RM_I_ELIM]
    max_steps = icfg[RM_I_MAXSTEPS]
    max_events = icfg[RM_I_MAXEVENTS]
    nc = icfg[RM_I_NC]
    rtol = fcfg[RM_F_RTOL]
    atol = fcfg[RM_F_ATOL]
    max_time = fcfg[RM_F_MAXTIME]
    max_step = fcfg[RM_F_MAXSTEP]
    # run-time (not literal) values, so that segment is the same specialisation simulate() uses
    zero = nc - nc
    meth = zero + METHOD_DOP853
    nsamp = zero + RM_NSAMP
    fresh = int(nc >= 0)
    nvar = nc if want_jac else zero
    W, GW, gg, sinfo, out_t, out_y, x, X, Xs, xo, DR, grad, fx = ws
    for i in range(n):
        for j in range(n):
            X[i, j] = 0.0
    info[0] = 0.0
    info[1] = 0.0
    info[2] = 0.0
    for i in range(n):
        x[i] = xref[i]
    for c in range(nc):
        x[icfg[RM_I_COORDS + c]] = u[c]
    # ------------------------------------------------------------ place the start point
    if kind == 0:
        # Def. 1(v)(a): the reset image of the section guard is {x1 = const}; chart x2 -> (c, x2)
        x[jel] = fcfg[RM_F_PHASE]
        for c in range(nc):
            X[icfg[RM_I_COORDS + c], c] = 1.0
    else:
        # chart u -> x(u) on gamma_gs = 0: solve for x_jel by Newton from the reference value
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
        if not ok or not mf_guard_active(md, gs, x, p):
            for i in range(n):
                out_x[i] = x[i]
            return RM_SECTION_START
        # Dx/du: column c is e_{coord c} - e_jel (dgamma/dx_coord) / (dgamma/dx_jel), tangent to G;
        # then through the section's reset: X0 = DR_gs Dx/du
        mf_guard_grad(md, gs, x, p, grad)
        mf_reset(md, gs, x, p, xo)
        for i in range(n):
            if not math.isfinite(xo[i]):
                for i2 in range(n):
                    out_x[i2] = x[i2]
                return RM_RESET_NONFINITE
        mf_reset_jac(md, gs, x, p, DR)
        for c in range(nc):
            jc = icfg[RM_I_COORDS + c]
            s = -grad[jc] / grad[jel]
            for i in range(n):
                X[i, c] = DR[i, jc] + DR[i, jel] * s
        for i in range(n):
            x[i] = xo[i]
    m = guard_target(md, gs)
    # ------------------------------------------------------------ flow through the guards
    t = 0.0
    nsteps = 0
    nevents = 0
    status = RM_GUARD_NOT_REACHED
    while True:
        for i in range(n):
            W[_Y, i] = x[i]
        if want_jac:
            for i in range(n):
                for j in range(nc):
                    W[_Y, n * (1 + j) + i] = X[i, j]
        sinfo[INFO_NOUT] = 0.0
        code = segment(md, m, t, max_time, p, rtol, atol, max_step, -1.0, meth, nvar, nsamp,
                       max_steps - nsteps, fresh, W, GW, gg, sinfo, out_t, out_y)
        t = sinfo[INFO_T]
        nsteps += int(sinfo[INFO_NSTEPS])
        for i in range(n):
            x[i] = W[_Y, i]
        if code != SEG_EVENT:
            if code == SEG_T_END:
                status = RM_GUARD_NOT_REACHED
            elif code == SEG_MAX_STEPS:
                status = RM_MAX_STEPS
            elif code == SEG_FLOW_NONFINITE:
                status = RM_FLOW_NONFINITE
                if want_jac:
                    # a finite state with a finite field: only the variational matrix overflowed
                    mf_flow(md, m, x, p, fx)
                    okx = True
                    for i in range(n):
                        if not (math.isfinite(x[i]) and math.isfinite(fx[i])):
                            okx = False
                    if okx:
                        status = RM_VAR_OVERFLOW
            elif code == SEG_PHASE_RATE:
                status = RM_PHASE_RATE
            elif code == SEG_GRAZING:
                status = RM_TANGENTIAL
            elif code == SEG_SLIDING:
                status = RM_SLIDING
            else:
                status = RM_STEP_UNDERFLOW
            break
        g = int(sinfo[INFO_GUARD])
        nevents += 1
        if want_jac:
            for i in range(n):
                for j in range(nc):
                    Xs[i, j] = W[_Y, n * (1 + j) + i]
            # saltation, eq. (gradTTI): X <- (I - F Dgamma / (Dgamma . F)) X, F and Dgamma at x^-
            mf_flow(md, m, x, p, fx)
            mf_guard_grad(md, g, x, p, grad)
            den = 0.0
            for i in range(n):
                den += grad[i] * fx[i]
            if not (math.isfinite(den) and den != 0.0):
                status = RM_TANGENTIAL
                break
            for k in range(nc):
                w = 0.0
                for i in range(n):
                    w += grad[i] * Xs[i, k]
                w /= den
                for i in range(n):
                    Xs[i, k] -= fx[i] * w
        if g == gs and kind == 1:
            # the cycle ends on the section guard itself, before its reset
            if want_jac:
                for i in range(n):
                    for k in range(nc):
                        X[i, k] = Xs[i, k]
            status = RM_OK
            break
        # reset; D(R o Phi) = DR (I - F Dgamma/(Dgamma . F)) Phi_x, eq. (npDRgeneral)
        mf_reset(md, g, x, p, xo)
        bad = False
        for i in range(n):
            if not math.isfinite(xo[i]):
                bad = True
        if bad:
            status = RM_RESET_NONFINITE
            break
        if want_jac:
            mf_reset_jac(md, g, x, p, DR)
            for i in range(n):
                for k in range(nc):
                    s = 0.0
                    for l in range(n):
                        s += DR[i, l] * Xs[l, k]
                    X[i, k] = s
        for i in range(n):
            x[i] = xo[i]
        if g == gs:
            status = RM_OK
            break
        if nevents >= max_events:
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
    if kind == 0 and abs(x[jel] - fcfg[RM_F_PHASE]) > 1e-9 * (1.0 + abs(fcfg[RM_F_PHASE])):
        return RM_OFF_SECTION
    for c in range(nc):
        out_u[c] = x[icfg[RM_I_COORDS + c]]
        if want_jac:
            for k in range(nc):
                out_J[c, k] = X[icfg[RM_I_COORDS + c], k]
    return RM_OK


@njit(cache=True, error_model="numpy")
def rm_cycle_safe(md, u, p, icfg, fcfg, xref, want_jac, out_u, out_J, out_x, info):
    """:func:`rm_cycle_safe_ws` with a fresh workspace: the entry point of single evaluations
    (called from Python). rm_batch calls rm_cycle_safe_ws itself, with a workspace per chunk of
    tasks; the bits are the same."""
    return rm_cycle_safe_ws(md, u, p, icfg, fcfg, xref, want_jac, out_u, out_J, out_x, info,
                            rm_workspace(md, xref.shape[0], icfg[RM_I_NC]))


@njit(cache=True, error_model="numpy")
def rm_cycle_safe_ws(md, u, p, icfg, fcfg, xref, want_jac, out_u, out_J, out_x, info, ws):
    """rm_cycle_ws, with an exception raised by a model function (e.g. a float division by zero
    under Numba's default error model) reported as RM_MODEL_RAISED instead of aborting a Newton
    iteration or a whole parallel batch."""
    try:
        return rm_cycle_ws(md, u, p, icfg, fcfg, xref, want_jac, out_u, out_J, out_x, info, ws)
    except Exception:  # noqa: BLE001
        return RM_MODEL_RAISED


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
def rm_norm(v):
    s = 0.0
    for i in range(v.shape[0]):
        s = max(s, abs(v[i]))
    return s


@njit(cache=True, error_model="numpy")
def rm_newton(md, u0, p, icfg, fcfg, xref, tol, maxiter, out_u, out_J, out_x, info):
    """Newton's method for P(u) = u with the exact Jacobian and a backtracking (damped) fallback.

    Converged when |P(u) - u|_inf <= tol max(1, |u|_inf) and Newton's correction (the estimated
    distance to the fixed point) is that small too, or after one more full step once the residual is
    (so a multiplier near 1 cannot stop the iteration far from the fixed point, and integration
    noise cannot keep it going). A full Newton step is taken when it reduces the residual;
    otherwise the step is halved (up to 20 times; a trial point where the map fails counts as no
    reduction). info: [iterations, residual, flow time, inner status, steps, events]. Returns a
    status code; on RM_OK out_u, out_J, out_x belong to the converged point.
    """
    nc = u0.shape[0]
    u = u0.copy()
    r = np.empty(nc)
    Jm = np.empty((nc, nc))
    ut = np.empty(nc)
    rt = np.empty(nc)
    Jt = np.empty((nc, nc))
    n = xref.shape[0]
    xt = np.empty(n)
    A = np.empty((nc, nc))
    res = np.empty(nc)
    dvec = np.empty(nc)
    inf_ = np.zeros(3)
    inf_t = np.zeros(3)
    info[0] = 0.0
    info[1] = math.inf
    info[3] = 0.0
    jac = nc >= 0  # a run-time True (a literal would make Numba compile rm_cycle_ws twice)
    ws = rm_workspace(md, n, nc)  # one workspace for every cycle of the search
    st = rm_cycle_safe_ws(md, u, p, icfg, fcfg, xref, jac, r, Jm, out_x, inf_, ws)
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
        # Newton's correction d solves (DP - I) d = -(P(u) - u); |d| estimates the distance to the
        # fixed point, which exceeds the residual by 1/|1 - lambda| for a multiplier lambda near 1
        for i in range(nc):
            for j in range(nc):
                A[i, j] = Jm[i, j] - (1.0 if i == j else 0.0)
            rt[i] = -res[i]
        solved = rm_solve(A, rt, dvec)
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
        lam = 1.0
        accepted = False
        last_st = RM_OK
        for _h in range(21):
            for i in range(nc):
                ut[i] = u[i] + lam * dvec[i]
            st = rm_cycle_safe_ws(md, ut, p, icfg, fcfg, xref, jac, rt, Jt, xt, inf_t, ws)
            if st == RM_OK:
                nt = 0.0
                for i in range(nc):
                    nt = max(nt, abs(rt[i] - ut[i]))
                if nt < nres or nt <= tol * max(1.0, rm_norm(ut)):
                    accepted = True
                    nres = nt
                    for i in range(nc):
                        u[i] = ut[i]
                        res[i] = rt[i] - ut[i]
                        for j in range(nc):
                            Jm[i, j] = Jt[i, j]
                    for i in range(n):
                        out_x[i] = xt[i]
                    for i in range(3):
                        inf_[i] = inf_t[i]
                    break
            else:
                last_st = st
            lam *= 0.5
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
    op RM_OP_MAP evaluates the map at U[q] with parameters PP[q] (rm_cycle_safe_ws),
    op RM_OP_NEWTON runs rm_newton from the guess U[q]. Outputs are indexed by task; out_info has
    6 columns (the map uses the first 3). One workspace serves the range (a reused workspace gives
    the same bits as a fresh one, so no result depends on how the tasks are split or on the number
    of threads)."""
    ws = rm_workspace(md, xref.shape[0], icfg[RM_I_NC])
    for q in range(q0, q1):
        if op == RM_OP_MAP:
            out_status[q] = rm_cycle_safe_ws(md, U[q], PP[q], icfg, fcfg, xref, want_jac, out_U[q], out_J[q],
                                             out_X[q], out_info[q], ws)
        else:
            out_status[q] = rm_newton(md, U[q], PP[q], icfg, fcfg, xref, tol, maxiter, out_U[q], out_J[q],
                                      out_X[q], out_info[q])
