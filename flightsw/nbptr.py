"""Raw addresses in kernels: for memory that is not a numpy array a kernel can be given.

The project's rule (``docs/hotpath.md``, :mod:`flightsw.kernels`): kernels take plain numpy
arrays; with the project's kernel options a call with array arguments allocates nothing. An
address (a Python int) viewed inside the kernel with ``carray(p_f64(addr), n)`` (this
module's ``carray``: ``numba.carray`` needs numba's runtime) is used only where the memory is
not such an array:

- a C library call's buffers: the link's socket arena (:mod:`flightsw.link.udp`), whose
  regions ``recvfrom``/``poll``/``send`` read and write through pointers;
- a CAN frame's payload (a python-can ``Message.data`` bytearray, written in place by the
  EPOS4 driver's cyclic kernel, ``flightsw.drivers.epos4.cyclic._buffer_address``);
- memory handed over by address to a kernel in another module, e.g. the MAC scratch of
  :class:`flightsw.link.wire.MacScratch`.

The caller keeps the memory alive and never moves it (a bytearray is pinned by a ctypes
view of it, ``flightsw.drivers.epos4.cyclic._buffer_address``; a numpy array is written with
``np.copyto`` / slice assignment, never rebound). The flight software passes numpy arrays to
its kernels as arguments, not through tables of their addresses (the EPOS4 emulator, test
equipment, is the one place that still does: ``physics.py``, ``readouts.py`` and
``steady_sync.py`` in ``flightsw/drivers/epos4/``).

Under ``NUMBA_DISABLE_JIT=1`` the casts return ctypes pointers and ``carray`` is
``numba.carray``, which views them in plain Python, so these kernels still run uncompiled.
"""
from __future__ import annotations

import ctypes

from flightsw.kernels import JIT


def ptr_intrinsic(nbtype):
    """An intrinsic turning an int64 address into a ``CPointer(nbtype)`` inside a kernel."""
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def _cast(typingctx, addr):
        ptr_t = types.CPointer(nbtype)
        sig = ptr_t(addr)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(ptr_t))
        return sig, codegen
    return _cast


def _carray_intrinsic():
    """``carray(ptr, shape)``: a C-contiguous array view of ``shape`` elements at the typed
    pointer ``ptr`` (no owner, nothing allocated), built inline like ``numba.carray``.

    ``numba.carray`` itself is an overload, i.e. a function returning a new array, which numba
    refuses to compile without its runtime; this intrinsic is the same construction without
    the function boundary, so kernels on raw addresses run with the project's options too.
    """
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic
    from numba.np.arrayobj import make_array, populate_array

    @intrinsic
    def carray(typingctx, ptr, shape):
        if not isinstance(ptr, types.CPointer):
            return None
        if isinstance(shape, types.Integer):
            shapety = (shape,)
        elif isinstance(shape, types.BaseTuple) and all(isinstance(t, types.Integer) for t in shape):
            shapety = tuple(shape)
        else:
            return None
        aryty = types.Array(ptr.dtype, len(shapety), "C")

        def codegen(context, builder, sig, args):
            p, shp = args
            vals = cgutils.unpack_tuple(builder, shp) if isinstance(sig.args[1], types.BaseTuple) else (shp,)
            dims = [context.cast(builder, v, t, types.intp) for t, v in zip(shapety, vals)]
            itemsize = context.get_abi_sizeof(context.get_data_type(ptr.dtype))
            stride = cgutils.intp_t(itemsize)
            strides = []
            for d in reversed(dims):
                strides.append(stride)
                stride = builder.mul(stride, d)
            strides.reverse()
            ary = make_array(aryty)(context, builder)
            populate_array(ary, data=builder.bitcast(p, context.get_data_type(ptr.dtype).as_pointer()),
                           shape=dims, strides=strides, itemsize=itemsize, meminfo=None)
            return ary._getvalue()
        return aryty(ptr, shape), codegen
    return carray


def _ctypes_cast(ctype):
    """Plain-Python twin of :func:`ptr_intrinsic`: address -> ctypes pointer."""
    ptr_t = ctypes.POINTER(ctype)

    def _cast(addr):
        return ctypes.cast(int(addr), ptr_t)
    return _cast


if JIT:
    from numba import types as _t
    p_u8 = ptr_intrinsic(_t.uint8)
    p_u16 = ptr_intrinsic(_t.uint16)
    p_i64 = ptr_intrinsic(_t.int64)
    p_u64 = ptr_intrinsic(_t.uint64)
    p_f64 = ptr_intrinsic(_t.float64)
    carray = _carray_intrinsic()
else:
    from numba import carray                      # plain Python: views ctypes pointers
    p_u8 = _ctypes_cast(ctypes.c_uint8)
    p_u16 = _ctypes_cast(ctypes.c_uint16)
    p_i64 = _ctypes_cast(ctypes.c_int64)
    p_u64 = _ctypes_cast(ctypes.c_uint64)
    p_f64 = _ctypes_cast(ctypes.c_double)

