"""The contract between the generated model functions, the compiled engine and the Python layer.

Every constant here has exactly one definition. The engine kernels (``hybavg._engine.kernels`` and
``hybavg._engine.rmap``) read them as compile-time globals; ``hybavg.simulate``,
``hybavg.return_map`` and the code generator read them as Python integers.

Model descriptor
----------------
A compiled model reaches the engine as one int64 array ``md`` (built by
:func:`hybavg._codegen.compile_model`)::

    md[MD_N]            number of states N
    md[MD_NP]           length of the kernel parameter vector (the parameters the model's
                        expressions use, in declaration order)
    md[MD_NG]           number of guards NG (over all modes)
    md[MD_NM]           number of modes
    md[MD_PHASE]        index of the averaging phase state, -1 when none
    md[MD_FLOW] ...     addresses of the model's compiled C functions (signatures below)
    md[MD_SEGMENT]      address of the engine's own compiled `segment` (a C function, see
                        :func:`hybavg._engine.kernels.bind`), written before the first kernel call
                        in this process; 0 until then
    md[MD_GUARD_VG]     address of ``guard_vg`` (below), 0 when the model has none (the engine
                        then calls ``guard`` and ``guard_grad``)
    md[MD_FLOW_GUARD_VG]  address of ``flow_guard_vg`` (below), 0 when the model has none (the
                        engine then calls ``flow`` and ``guard_vg``)
    md[MD_STAGES_D8]    address of ``stages_d8`` (below), 0 when the model has none (the engine
                        then combines the stages itself and calls ``flow`` for each)
    md[MD_HEADER + g]                guard g's mode
    md[MD_HEADER + NG + g]           the mode entered after guard g's reset
    md[MD_HEADER + 2 NG + g]         guard g's direction: +1 rising, -1 falling, 0 either

Model functions (C calling convention; ``x``, ``p``, ``out`` point to float64 data; matrices
are row-major N x N)::

    flow(m, x, p, out)             out[i] = F_m,i(x; p)
    flow_jac(m, x, p, out)         out[i N + j] = dF_m,i/dx_j
    flow_var(m, y, p, out, ncol)   out[:N] = F_m(x); out[N (1 + c) + i] = (DF_m(x) X)[i, c] for the
                                   augmented state y = (x, X), X (N x ncol) column by column
    guard(g, x, p) -> float        gamma_g(x; p)
    guard_grad(g, x, p, out)       out[j] = d gamma_g/dx_j
    guard_vg(g, x, p, out) -> float   gamma_g(x; p), and out[j] = d gamma_g/dx_j: the two above in one
                                   call, each value the same bits as theirs (optional)
    flow_guard_vg(g, x, p, out, gout) -> float   out[:N] = F_m(x; p) for guard g's mode m, the
                                   return value gamma_g(x; p) and gout[j] = d gamma_g/dx_j: flow and
                                   guard_vg in one call, each value the same bits as theirs (optional)
    stages_d8(m, w, p, h, s)       DOP853's stages 1 .. 11 and the new state of one step of size h
                                   in mode m, without the variational equation: w points to the
                                   work array (row stride s, rows W_*): from y = w[W_Y] and
                                   K_0 = w[0] it writes K_j = F_m(y + h sum_i A[j, i] K_i) into
                                   row j and y + h sum_i A[12, i] K_i into W_YNEW, each with the
                                   operations, in the order, of the engine's own stages and of
                                   ``flow`` (the same bits), the stage states in registers (optional)
    guard_active(g, x, p) -> int   1 when every strict inequality of the guard's region holds
    reset(g, x, p, out)            out = R_g(x; p)
    reset_jac(g, x, p, out)        out[i N + j] = dR_g,i/dx_j
"""

from __future__ import annotations

# ---- model descriptor slots
MD_N = 0
MD_NP = 1
MD_NG = 2
MD_NM = 3
MD_PHASE = 4
MD_FLOW = 5
MD_FLOW_JAC = 6
MD_FLOW_VAR = 7
MD_GUARD = 8
MD_GUARD_GRAD = 9
MD_GUARD_ACTIVE = 10
MD_RESET = 11
MD_RESET_JAC = 12
MD_SEGMENT = 13
MD_GUARD_VG = 14
MD_FLOW_GUARD_VG = 15
MD_STAGES_D8 = 16
MD_HEADER = 17

#: names of the model functions in the order of their descriptor slots
MODEL_FUNCTIONS = ("flow", "flow_jac", "flow_var", "guard", "guard_grad", "guard_active", "reset", "reset_jac")
MODEL_FUNCTION_SLOTS = (MD_FLOW, MD_FLOW_JAC, MD_FLOW_VAR, MD_GUARD, MD_GUARD_GRAD, MD_GUARD_ACTIVE, MD_RESET,
                        MD_RESET_JAC)

# ---- integration methods
METHOD_DOP853 = 0
METHOD_RK45 = 1
METHODS = {"DOP853": METHOD_DOP853, "RK45": METHOD_RK45}

# ---- status codes of `segment`
SEG_T_END = 0            # reached t_end
SEG_EVENT = 1            # a guard fired; the state is x_minus, info[INFO_GUARD] = guard index
SEG_GRAZING = 2          # a guard was touched tangentially (within the integration tolerance)
SEG_FLOW_NONFINITE = 3   # the flow gave NaN/inf at the state reached
SEG_PHASE_RATE = 4       # averageable model: phase rate <= 0 (info[INFO_AUX] = rate, info[INFO_AUX_T] = time)
SEG_STEP_TOO_SMALL = 5   # the step size fell below the time resolution
SEG_MAX_STEPS = 6        # the step budget of this call is spent (resumable)
SEG_BUFFER_FULL = 7      # the sample buffer is full (resumable)
SEG_SLIDING = 8          # the state sits on a guard that both sides' flows point into (a sliding or
                         # chattering surface): the guard would fire at once, and in the mode it leads
                         # to the flow points back and fires a guard there at once; nothing is reset,
                         # info[INFO_GUARD] = the guard, info[INFO_AUX] = the mode it leads to

# ---- `run_events` (the event loop of hybavg.simulate): return codes besides the SEG_* ones, and
# the slots of its int64 / float64 control vectors ictl / fctl (state kept between calls)
RUN_RESET_NONFINITE = 9  # a reset gave a non-finite state (the event row is filled, not counted)
RUN_ROOM = 10            # a buffer (samples, events, segments) has no room: grow it, call again
RUN_I_NOUT = 0           # samples stored in out_t / out_y
RUN_I_NEV = 1            # events recorded
RUN_I_NSEG = 2           # segments closed
RUN_I_NSTEPS = 3
RUN_I_NREJ = 4
RUN_I_NFEV = 5
RUN_I_MODE = 6           # current mode
RUN_I_FRESH = 7          # `fresh` of the next segment call
RUN_I_SEG0 = 8           # first sample of the open segment
RUN_I_UNTIL = 9          # the `until` guard (-1: none)
RUN_I_MAXEV = 10         # max_events
RUN_I_CHUNK = 11         # sample rows given to each segment call
RUN_I_SIZE = 12
RUN_F_T = 0              # current time
RUN_F_H = 1              # first step of the next segment call (<= 0: automatic)
RUN_F_RATIO = 2          # hand back an event whose last inter-event ratio is below this (Zeno candidate)
RUN_F_SAME = 3           # ... or that follows the previous one within this many ulps of t
RUN_F_SIZE = 4

# ---- info[] slots filled by `segment`
INFO_T = 0
INFO_H = 1
INFO_NSTEPS = 2
INFO_NREJECT = 3
INFO_NFEV = 4
INFO_GUARD = 5
INFO_AUX = 6
INFO_NOUT = 7
INFO_AUX_T = 8
INFO_SIZE = 10

# ---- rows of the float work array W of `segment` (shape (W_ROWS, D), D = N + N*nvar)
W_NSTAGE_ROWS = 16       # stage derivatives K_0 .. K_15
W_YNEW = 16
W_YTMP = 17
W_F0 = 18                # 7 rows of dense-output coefficients
W_Y = 25                 # current state
W_YS = 26                # scratch: interpolated state
W_YS2 = 27               # scratch: derivative of the interpolant
W_ROWS = 28

# ---- columns of the per-guard work array GW (shape (NG, GW_COLS))
GW_SIGN = 0              # reference sign of the guard (0: undetermined, the state sits on it)
GW_VAL = 1               # guard value at the start of the current step
GW_DOT = 2               # d gamma/dt at the start of the current step
GW_NOISE = 3             # rounding level of gamma near the current state
GW_CURV = 4              # decaying memory of |d^2 gamma/dt^2| (see kernels._step_cap)
GW_WCURV = 5             # after a pole of gamma: decaying memory of |d^2 (1/gamma)/dt^2|; -1 before one
GW_COLS = 6

MAX_SAMPLES = 64         # upper bound of interior samples per step

# ---- return maps (hybavg._engine.rmap; hybavg.ReturnMapStatus mirrors the status codes)
# status codes
RM_OK = 0
RM_GUARD_NOT_REACHED = 1
RM_MAX_STEPS = 2
RM_FLOW_NONFINITE = 3
RM_RESET_NONFINITE = 4
RM_STEP_UNDERFLOW = 5
RM_MAX_EVENTS = 6
RM_SECTION_START = 7
RM_OFF_SECTION = 8
RM_PHASE_RATE = 10
RM_TANGENTIAL = 11
RM_VAR_OVERFLOW = 13
RM_SLIDING = 14          # the orbit reached a sliding (chattering) surface: SEG_SLIDING
RM_NEWTON_MAXITER = 20
RM_NEWTON_STAGNATED = 21
RM_NEWTON_SINGULAR = 22
RM_NEWTON_DIVERGED = 23

# integer configuration vector (icfg) layout
RM_I_KIND = 0        # 0: section = reset image of the section guard; 1: section = the guard itself
RM_I_GUARD = 1       # global index of the section guard
RM_I_ELIM = 2        # kind 1: state solved from gamma = 0; kind 0: the phase state
RM_I_MAXSTEPS = 3
RM_I_MAXEVENTS = 4
RM_I_NC = 5          # number of section coordinates
RM_I_COORDS = 6      # icfg[6 : 6 + nc] state indices of the coordinates
# float configuration vector (fcfg) layout
RM_F_RTOL = 0
RM_F_ATOL = 1
RM_F_MAXTIME = 2
RM_F_PHASE = 3       # kind 0: value of the phase on the section (Def. 1(v)(a): 0)
RM_F_MAXSTEP = 4

# rm_batch operations
RM_OP_MAP = 0
RM_OP_NEWTON = 1
