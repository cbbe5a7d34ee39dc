"""Raw pointers for allocation-free numba kernels: one place for the trick the hot paths share.

A numba call boxes each *array* argument into a runtime MemInfo (one heap allocation per
array per call, measured with the benchmarks' allocation counter), while an int argument costs
nothing. Hot-path kernels therefore take the data addresses of preallocated buffers and view
them with ``numba.carray(p_f64(addr), n)``. The caller keeps the arrays alive and never
rebinds them (write with ``np.copyto`` / slice assignment, never ``x = new_array``).
"""
from __future__ import annotations

import numpy as np
from numba import types
from numba.extending import intrinsic


def ptr_intrinsic(nbtype):
    """An intrinsic turning an int64 address into a ``CPointer(nbtype)`` inside a kernel."""
    @intrinsic
    def _cast(typingctx, addr):
        ptr_t = types.CPointer(nbtype)
        sig = ptr_t(addr)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(ptr_t))
        return sig, codegen
    return _cast


p_u8 = ptr_intrinsic(types.uint8)
p_u16 = ptr_intrinsic(types.uint16)
p_i64 = ptr_intrinsic(types.int64)
p_f64 = ptr_intrinsic(types.float64)


def addresses(*arrays) -> tuple[np.ndarray, tuple]:
    """(int64 array of the arrays' data addresses, the arrays: keep this tuple alive)."""
    for a in arrays:
        if not a.flags.c_contiguous:
            raise ValueError("address table: arrays must be C-contiguous")
    return np.array([a.ctypes.data for a in arrays], np.int64), arrays
