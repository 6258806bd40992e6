"""Calls from the compiled engine into a model's compiled functions, through their addresses.

A model's functions are Numba ``cfunc``s (C calling convention, compiled and disk-cached per model by
:mod:`hybavg._codegen`); their addresses travel in the model descriptor ``md`` (see
:mod:`hybavg._engine.contract`) as run-time int64 values. The intrinsics below turn an address into a
function pointer and call it with the data pointers of float64 arrays. Because no function object or
address is a compile-time constant of the engine, Numba can cache the engine once for every model.

Arrays handed to a model function must have unit stride (whole rows of C-contiguous arrays, or
their leading slices): the function sees only the data pointer.
"""

from __future__ import annotations

from typing import Any

from .. import _cache

_cache.install_numba_hooks()  # before any cached engine function is defined

from llvmlite import ir  # noqa: E402
from numba import njit, types  # noqa: E402
from numba.extending import intrinsic  # noqa: E402

from .contract import (  # noqa: E402
    MD_FLOW,
    MD_FLOW_JAC,
    MD_FLOW_VAR,
    MD_GUARD,
    MD_GUARD_ACTIVE,
    MD_GUARD_GRAD,
    MD_HEADER,
    MD_NG,
    MD_RESET,
    MD_RESET_JAC,
)

#: Decorator of the engine's kernels that only compiled code calls: they carry no CPython or C
#: wrapper, so each compiles less code (the entry points called from Python use plain ``njit``).
_INNER_OPTIONS: dict[str, Any] = {"cache": True, "error_model": "numpy", "no_cpython_wrapper": True,
                                  "no_cfunc_wrapper": True}
inner = njit(**_INNER_OPTIONS)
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
