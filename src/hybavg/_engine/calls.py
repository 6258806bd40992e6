"""Calls from the compiled engine into a model's compiled functions, through their addresses.

A model's functions are Numba ``cfunc``s (C calling convention, compiled and disk-cached per model by
:mod:`hybavg._codegen`); their addresses travel in the model descriptor ``md`` (see
:mod:`hybavg._engine.contract`) as run-time int64 values. The intrinsics below turn an address into a
function pointer and call it with the data pointers of float64 arrays. Because no function object or
address is a compile-time constant of the engine, Numba can cache the engine once for every model.

Arrays handed to a model function must have unit stride (whole rows of C-contiguous arrays, or
their leading slices): the function sees only the data pointer. The ``*_at`` forms take each array
with an element offset (``mf_flow_at(md, m, W, r * D, p, W, s * D)``: rows r and s of the C array
W with D columns) and pass its data pointer plus the offset: no row view is made.
"""

from __future__ import annotations

from typing import Any

from .. import _cache

_cache.install_numba_hooks()  # before any cached engine function is defined

from llvmlite import ir  # noqa: E402
from numba import njit, types  # noqa: E402
from numba.core import cgutils  # noqa: E402
from numba.extending import intrinsic  # noqa: E402

from .contract import (  # noqa: E402
    MD_FLOW,
    MD_FLOW_GUARD_VG,
    MD_FLOW_JAC,
    MD_FLOW_VAR,
    MD_GUARD,
    MD_GUARD_ACTIVE,
    MD_GUARD_GRAD,
    MD_GUARD_VG,
    MD_HEADER,
    MD_NG,
    MD_RESET,
    MD_RESET_JAC,
    MD_STAGES_D8,
)

#: Decorator of the engine's kernels that only compiled code calls: they carry no CPython or C
#: wrapper, so each compiles less code (the entry points called from Python use plain ``njit``).
#: They allocate nothing, so they are compiled without Numba's reference counting (``_nrt=False``):
#: every array they take or view (a row W[r], a workspace entry ws[k]) is borrowed from a caller
#: that holds it, and no atomic increment and decrement is paid per call, per view and per copy of
#: an array variable (they took about 30% of the compiled time of a hopper batch).
_INNER_OPTIONS: dict[str, Any] = {"cache": True, "error_model": "numpy", "no_cpython_wrapper": True,
                                  "no_cfunc_wrapper": True, "_nrt": False}
inner = njit(**_INNER_OPTIONS)
#: The same for the few inner kernels that allocate (they need Numba's reference counting).
inner_alloc = njit(**{**_INNER_OPTIONS, "_nrt": True})
#: Entry points called from Python that allocate nothing: no reference counting either.
_ENTRY_NOALLOC_OPTIONS: dict[str, Any] = {"cache": True, "error_model": "numpy", "_nrt": False}
entry_noalloc = njit(**_ENTRY_NOALLOC_OPTIONS)
#: The same for a kernel called from one place: Numba inlines it into its caller, so that it adds no
#: library of its own (compiled, optimised, then linked into the caller and optimised again there).
inlined = njit(**_INNER_OPTIONS, inline="always")

_I64 = ir.IntType(64)
_DBL = ir.DoubleType()


def _array_ok(ty: types.Type) -> bool:
    return isinstance(ty, types.Array) and ty.dtype == types.float64


def _int_arg(context, builder, ty, val):
    return context.cast(builder, val, ty, types.int64)


def _data(context, builder, ty, val):
    return context.make_array(ty)(context, builder, value=val).data


def _codegen_call(ret: str, narr: int):
    """LLVM code calling the C function at args[0] with (int64 args[1], double* of the next narr
    arrays, int64 of the rest), returning void, double or int64."""

    def codegen(context, builder, signature, args):
        vals = [_int_arg(context, builder, signature.args[1], args[1])]
        for ty, v in zip(signature.args[2:2 + narr], args[2:2 + narr], strict=True):
            vals.append(_data(context, builder, ty, v))
        for ty, v in zip(signature.args[2 + narr:], args[2 + narr:], strict=True):
            vals.append(_int_arg(context, builder, ty, v))
        lret = {"void": ir.VoidType(), "float": _DBL, "int": _I64}[ret]
        ntail = len(signature.args) - 2 - narr
        fnty = ir.FunctionType(lret, [_I64] + [_DBL.as_pointer()] * narr + [_I64] * ntail)
        fn = builder.inttoptr(_int_arg(context, builder, signature.args[0], args[0]), fnty.as_pointer())
        res = builder.call(fn, vals)
        return context.get_dummy_value() if ret == "void" else res

    return codegen


def _codegen_call_at(ret: str, narr: int):
    """LLVM code calling the C function at args[0] with (int64 args[1], then for each of narr
    (array, int64 offset) argument pairs the array's data pointer plus the offset, then int64 of
    the rest), returning void, double or int64."""

    def codegen(context, builder, signature, args):
        vals = [_int_arg(context, builder, signature.args[1], args[1])]
        for k in range(2, 2 + 2 * narr, 2):
            ptr = _data(context, builder, signature.args[k], args[k])
            vals.append(builder.gep(ptr, [_int_arg(context, builder, signature.args[k + 1], args[k + 1])]))
        for ty, v in zip(signature.args[2 + 2 * narr:], args[2 + 2 * narr:], strict=True):
            vals.append(_int_arg(context, builder, ty, v))
        lret = {"void": ir.VoidType(), "float": _DBL, "int": _I64}[ret]
        ntail = len(signature.args) - 2 - 2 * narr
        fnty = ir.FunctionType(lret, [_I64] + [_DBL.as_pointer()] * narr + [_I64] * ntail)
        fn = builder.inttoptr(_int_arg(context, builder, signature.args[0], args[0]), fnty.as_pointer())
        res = builder.call(fn, vals)
        return context.get_dummy_value() if ret == "void" else res

    return codegen


def _ints(*tys) -> bool:
    return all(isinstance(t, types.Integer) for t in tys)


def _arrays(*tys) -> bool:
    return all(_array_ok(t) for t in tys)


@intrinsic
def _call_v3(typingctx, addr, i, a, b, c):
    """void f(int64 i, double* a, double* b, double* c) at address addr."""
    if _ints(addr, i) and _arrays(a, b, c):
        return types.void(addr, i, a, b, c), _codegen_call("void", 3)
    return None


@intrinsic
def _call_v3i(typingctx, addr, i, a, b, c, j):
    """void f(int64 i, double* a, double* b, double* c, int64 j) at address addr."""
    if _ints(addr, i, j) and _arrays(a, b, c):
        return types.void(addr, i, a, b, c, j), _codegen_call("void", 3)
    return None


@intrinsic
def _call_f2(typingctx, addr, i, a, b):
    """double f(int64 i, double* a, double* b) at address addr."""
    if _ints(addr, i) and _arrays(a, b):
        return types.float64(addr, i, a, b), _codegen_call("float", 2)
    return None


@intrinsic
def _call_i2(typingctx, addr, i, a, b):
    """int64 f(int64 i, double* a, double* b) at address addr."""
    if _ints(addr, i) and _arrays(a, b):
        return types.int64(addr, i, a, b), _codegen_call("int", 2)
    return None


@intrinsic
def _call_v3_at(typingctx, addr, i, a, oa, b, ob, c, oc):
    """void f(int64 i, a.data + oa, b.data + ob, c.data + oc) at address addr."""
    if _ints(addr, i, oa, ob, oc) and _arrays(a, b, c):
        return types.void(addr, i, a, oa, b, ob, c, oc), _codegen_call_at("void", 3)
    return None


@intrinsic
def _call_v3i_at(typingctx, addr, i, a, oa, b, ob, c, oc, j):
    """void f(int64 i, a.data + oa, b.data + ob, c.data + oc, int64 j) at address addr."""
    if _ints(addr, i, oa, ob, oc, j) and _arrays(a, b, c):
        return types.void(addr, i, a, oa, b, ob, c, oc, j), _codegen_call_at("void", 3)
    return None


@intrinsic
def _call_f2_at(typingctx, addr, i, a, oa, b, ob):
    """double f(int64 i, a.data + oa, b.data + ob) at address addr."""
    if _ints(addr, i, oa, ob) and _arrays(a, b):
        return types.float64(addr, i, a, oa, b, ob), _codegen_call_at("float", 2)
    return None


@intrinsic
def _call_f3_at(typingctx, addr, i, a, oa, b, ob, c, oc):
    """double f(int64 i, a.data + oa, b.data + ob, c.data + oc) at address addr."""
    if _ints(addr, i, oa, ob, oc) and _arrays(a, b, c):
        return types.float64(addr, i, a, oa, b, ob, c, oc), _codegen_call_at("float", 3)
    return None


@intrinsic
def _call_f4_at(typingctx, addr, i, a, oa, b, ob, c, oc, d, od):
    """double f(int64 i, a.data + oa, b.data + ob, c.data + oc, d.data + od) at address addr."""
    if _ints(addr, i, oa, ob, oc, od) and _arrays(a, b, c, d):
        return types.float64(addr, i, a, oa, b, ob, c, oc, d, od), _codegen_call_at("float", 4)
    return None


@intrinsic
def _call_stages(typingctx, addr, m, w, p, h, s):
    """void f(int64 m, double *w, double *p, double h, int64 s) at address addr (``stages_d8``)."""
    if _ints(addr, m, s) and _arrays(w, p) and isinstance(h, types.Float):
        def codegen(context, builder, signature, args):
            fnty = ir.FunctionType(ir.VoidType(), [_I64, _DBL.as_pointer(), _DBL.as_pointer(), _DBL, _I64])
            fn = builder.inttoptr(_int_arg(context, builder, signature.args[0], args[0]), fnty.as_pointer())
            builder.call(fn, [_int_arg(context, builder, signature.args[1], args[1]),
                              _data(context, builder, signature.args[2], args[2]),
                              _data(context, builder, signature.args[3], args[3]),
                              context.cast(builder, args[4], signature.args[4], types.float64),
                              _int_arg(context, builder, signature.args[5], args[5])])
            return context.get_dummy_value()
        return types.void(addr, m, w, p, h, s), codegen
    return None


@intrinsic
def _call_i2_at(typingctx, addr, i, a, oa, b, ob):
    """int64 f(int64 i, a.data + oa, b.data + ob) at address addr."""
    if _ints(addr, i, oa, ob) and _arrays(a, b):
        return types.int64(addr, i, a, oa, b, ob), _codegen_call_at("int", 2)
    return None


# ------------------------------------------------------------------ engine functions by address
# An engine kernel compiled once as a C function (a ``cfunc``) and called from other engine code
# through its address (a run-time value): its code is then compiled, optimised and emitted once,
# instead of being linked into every caller and optimised and emitted again there. Its arguments
# travel in C form: an array as its data pointer followed by its shape (int64 each), an integer as
# int64, a float as double.

def c_argument_types(argtypes: tuple[types.Type, ...]) -> list[types.Type]:
    """The C argument types of a kernel taking ``argtypes`` (arrays C-contiguous), by the rule above."""
    out: list[types.Type] = []
    for ty in argtypes:
        if isinstance(ty, types.Array):
            out += [types.CPointer(ty.dtype)] + [types.int64] * ty.ndim
        elif isinstance(ty, types.Integer):
            out.append(types.int64)
        else:
            out.append(types.float64)
    return out


def _array_view(ptr, shape, readonly: bool):
    if not (isinstance(ptr, types.CPointer) and isinstance(shape, types.UniTuple)
            and isinstance(shape.dtype, types.Integer)):
        return None
    return _view_codegen(ptr, shape, types.Array(ptr.dtype, len(shape), "C", readonly=readonly))


@intrinsic
def as_array(typingctx, ptr, shape):
    """The C-contiguous array of shape ``shape`` (a tuple of integers) at data pointer ``ptr``,
    borrowed (no owner: ``numba.carray`` does the same, but cannot be used where reference
    counting is off)."""
    return _array_view(ptr, shape, False)


@intrinsic
def as_readonly_array(typingctx, ptr, shape):
    """`as_array` typed read-only: hybavg passes the model descriptor read-only everywhere, so that
    each kernel taking it keeps one specialisation."""
    return _array_view(ptr, shape, True)


def _view_codegen(ptr, shape, arrty):
    nd = len(shape)

    def codegen(context, builder, signature, args):
        ary = context.make_array(arrty)(context, builder)
        dims = [context.cast(builder, d, shape.dtype, types.intp) for d in cgutils.unpack_tuple(builder, args[1], nd)]
        itemsize = context.get_abi_sizeof(context.get_data_type(ptr.dtype))
        strides = []
        acc = context.get_constant(types.intp, itemsize)
        for d in reversed(dims):
            strides.append(acc)
            acc = builder.mul(acc, d)
        strides.reverse()
        context.populate_array(ary, data=args[0], shape=cgutils.pack_array(builder, dims),
                               strides=cgutils.pack_array(builder, strides),
                               itemsize=context.get_constant(types.intp, itemsize), meminfo=None)
        return ary._getvalue()

    return arrty(ptr, shape), codegen


def _same_kind(got: types.Type, want: types.Type) -> bool:
    if isinstance(want, types.Array):
        return (isinstance(got, types.Array) and got.dtype == want.dtype and got.ndim == want.ndim
                and got.layout == "C")
    if isinstance(want, types.Integer):
        return isinstance(got, types.Integer)
    return isinstance(got, types.Float)


def c_caller(argtypes: tuple[types.Type, ...]):
    """An intrinsic ``call(addr, args)`` calling the C function at address ``addr`` (int64) with the
    tuple ``args`` of the kinds ``argtypes`` (C-contiguous arrays of the same dtype and dimension,
    integers, floats; anything else is a typing error) in C form; it returns the int64 result."""
    argtypes = tuple(argtypes)

    def codegen(context, builder, signature, llargs):
        tup_ty = signature.args[1]
        vals = []
        for i, ty in enumerate(tup_ty.types):
            v = builder.extract_value(llargs[1], i)
            if isinstance(ty, types.Array):
                ary = context.make_array(ty)(context, builder, value=v)
                vals.append(ary.data)
                vals += cgutils.unpack_tuple(builder, ary.shape, ty.ndim)
            elif isinstance(ty, types.Integer):
                vals.append(context.cast(builder, v, ty, types.int64))
            else:
                vals.append(context.cast(builder, v, ty, types.float64))
        fnty = ir.FunctionType(_I64, [v.type for v in vals])
        fn = builder.inttoptr(_int_arg(context, builder, signature.args[0], llargs[0]), fnty.as_pointer())
        return builder.call(fn, vals)

    @intrinsic
    def call(typingctx, addr, args):
        if (isinstance(addr, types.Integer) and isinstance(args, types.BaseTuple) and len(args) == len(argtypes)
                and all(_same_kind(g, w) for g, w in zip(args.types, argtypes, strict=True))):
            return types.int64(addr, args), codegen
        return None

    return call


# ------------------------------------------------------------------ the model functions, by slot
@njit(cache=True, error_model="numpy")
def mf_flow(md, m, x, p, out):
    """out[:N] = F_m(x; p)."""
    _call_v3(md[MD_FLOW], m, x, p, out)


@njit(cache=True, error_model="numpy")
def mf_flow_jac(md, m, x, p, out):
    """out (N x N, row-major) = DF_m(x; p)."""
    _call_v3(md[MD_FLOW_JAC], m, x, p, out)


@njit(cache=True, error_model="numpy")
def mf_flow_var(md, m, y, p, out, ncol):
    """out[:N] = F_m(x); out[N (1 + c) + i] = (DF_m(x) X)[i, c] for y = (x, X), X column by column."""
    _call_v3i(md[MD_FLOW_VAR], m, y, p, out, ncol)


@njit(cache=True, error_model="numpy")
def mf_guard(md, g, x, p):
    """gamma_g(x; p)."""
    return _call_f2(md[MD_GUARD], g, x, p)


@njit(cache=True, error_model="numpy")
def mf_guard_grad(md, g, x, p, out):
    """out[:N] = d gamma_g/dx."""
    _call_v3(md[MD_GUARD_GRAD], g, x, p, out)


@njit(cache=True, error_model="numpy")
def mf_guard_active(md, g, x, p):
    """Every strict inequality of guard g's region holds at x."""
    return _call_i2(md[MD_GUARD_ACTIVE], g, x, p) != 0


@njit(cache=True, error_model="numpy")
def mf_reset(md, g, x, p, out):
    """out[:N] = R_g(x; p)."""
    _call_v3(md[MD_RESET], g, x, p, out)


@njit(cache=True, error_model="numpy")
def mf_reset_jac(md, g, x, p, out):
    """out (N x N, row-major) = DR_g(x; p)."""
    _call_v3(md[MD_RESET_JAC], g, x, p, out)


# The same with each state and output array given as (array, element offset), for the engine's
# step path (see the module docstring); the parameter vector p is passed whole.
@inner
def mf_flow_at(md, m, x, ox, p, out, oo):
    """out[oo:oo + N] = F_m(x[ox:ox + N]; p) (flat element offsets into C arrays)."""
    _call_v3_at(md[MD_FLOW], m, x, ox, p, ox - ox, out, oo)


@inner
def mf_flow_var_at(md, m, y, oy, p, out, oo, ncol):
    """`mf_flow_var` on y[oy:], into out[oo:]."""
    _call_v3i_at(md[MD_FLOW_VAR], m, y, oy, p, oy - oy, out, oo, ncol)


@inner
def mf_guard_at(md, g, x, ox, p):
    """gamma_g(x[ox:ox + N]; p)."""
    return _call_f2_at(md[MD_GUARD], g, x, ox, p, ox - ox)


@inner
def mf_guard_grad_at(md, g, x, ox, p, out):
    """out[:N] = d gamma_g/dx at x[ox:ox + N]."""
    _call_v3_at(md[MD_GUARD_GRAD], g, x, ox, p, ox - ox, out, ox - ox)


@inner
def mf_guard_vg_at(md, g, x, ox, p, out):
    """gamma_g(x[ox:ox + N]; p), and out[:N] = d gamma_g/dx there, in one call when the model has
    ``guard_vg`` (md[MD_GUARD_VG] != 0), else by ``guard`` and ``guard_grad``: the same bits."""
    if md[MD_GUARD_VG] != 0:
        return _call_f3_at(md[MD_GUARD_VG], g, x, ox, p, ox - ox, out, ox - ox)
    _call_v3_at(md[MD_GUARD_GRAD], g, x, ox, p, ox - ox, out, ox - ox)
    return _call_f2_at(md[MD_GUARD], g, x, ox, p, ox - ox)


@inner
def mf_flow_guard_vg_at(md, g, x, ox, p, out, oo, gout):
    """out[oo:oo + N] = F_m(x[ox:ox + N]; p) for guard g's mode m, and gamma_g there (returned) with
    gout[:N] = its gradient, in one call (``flow_guard_vg``; md[MD_FLOW_GUARD_VG] != 0): the bits of
    ``flow`` and ``guard_vg``."""
    return _call_f4_at(md[MD_FLOW_GUARD_VG], g, x, ox, p, ox - ox, out, oo, gout, ox - ox)


@inner
def mf_stages_d8(md, m, W, p, h):
    """DOP853's stages 1 .. 11 and W[W_YNEW] of a step of size h in mode m from W[W_Y] and K_0 = W[0],
    without the variational equation, in one model call (``stages_d8``; md[MD_STAGES_D8] != 0):
    the bits of the engine's own stages with ``flow``."""
    _call_stages(md[MD_STAGES_D8], m, W, p, h, W.shape[1])


@inner
def mf_guard_active_at(md, g, x, ox, p):
    """Every strict inequality of guard g's region holds at x[ox:ox + N]."""
    return _call_i2_at(md[MD_GUARD_ACTIVE], g, x, ox, p, ox - ox) != 0


@inner
def mf_reset_at(md, g, x, ox, p, out, oo):
    """out[oo:oo + N] = R_g(x[ox:ox + N]; p)."""
    _call_v3_at(md[MD_RESET], g, x, ox, p, ox - ox, out, oo)


@inner
def guard_mode(md, g):
    """The mode guard g belongs to."""
    return md[MD_HEADER + g]


@inner
def guard_target(md, g):
    """The mode entered after guard g's reset."""
    return md[MD_HEADER + md[MD_NG] + g]


@inner
def guard_direction(md, g):
    """+1 rising, -1 falling, 0 either."""
    return md[MD_HEADER + 2 * md[MD_NG] + g]
