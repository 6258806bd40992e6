"""The step loop `segment` is compiled once, as a C function, and reached through its address in
the model descriptor (``md[MD_SEGMENT]``, see docs/architecture.md): the address is written by
`kernels.bind`, and `calls.c_caller` hands each array over as its data pointer and shape."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from numba import cfunc, njit, types

from hybavg import load_model
from hybavg._codegen import compile_model
from hybavg._engine import kernels
from hybavg._engine.calls import as_array, c_argument_types, c_caller
from hybavg._engine.contract import MD_SEGMENT

_KINDS = (types.float64[:, ::1], types.int64, types.float64)
_call = c_caller(_KINDS)


@cfunc(types.int64(*c_argument_types(_KINDS)))
def _probe(ptr, rows, cols, k, x):
    a = as_array(ptr, (rows, cols))
    s = 0.0
    for i in range(rows):
        for j in range(cols):
            s += a[i, j] * (i + 1)
    return int(s) * 1000 + rows * 100 + cols * 10 + k + int(x)


@njit
def _through(addr, a, k, x):
    return _call(addr, (a, k, x))


def test_bind_writes_the_address_and_keeps_a_read_only_descriptor_read_only() -> None:
    md = compile_model(load_model("bouncing-ball")).md
    assert not md.flags.writeable
    assert kernels.bind(md) is md
    assert md[MD_SEGMENT] == kernels.segment_address() != 0
    assert not md.flags.writeable


def test_a_c_function_receives_each_array_as_data_pointer_and_shape() -> None:
    a = np.arange(12.0).reshape(4, 3)
    rows = a[1:3]                      # a leading row slice of a C array is C-contiguous
    # the C function returns its float as int64 bits are not needed: exact small integers
    got = _through(_probe.address, rows, 7, 2.0)
    want = int((rows * np.array([[1.0], [2.0]])).sum()) * 1000 + 2 * 100 + 3 * 10 + 7 + 2
    assert got == want


def test_strided_arrays_and_wrong_kinds_are_refused_when_the_caller_is_typed() -> None:
    a = np.zeros((4, 6))
    with pytest.raises(numba.TypingError):
        _through(_probe.address, a[:, ::2], 1, 1.0)     # not C-contiguous: the C side would misread it
    with pytest.raises(numba.TypingError):
        _through(_probe.address, a, 1.5, 1.0)            # a float where an integer is expected
    with pytest.raises(numba.TypingError):
        _through(_probe.address, a[0], 1, 1.0)           # one dimension where two are expected
