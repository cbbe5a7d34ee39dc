"""The pointer helpers (flightsw/nbptr.py): an address read or written through them is the
memory at that address (a numpy array's, a bytearray's, as the EPOS4 driver writes a CAN
frame's payload); the same kernels run under NUMBA_DISABLE_JIT=1."""
from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from flightsw.kernels import kernel
from flightsw.nbptr import carray, p_f64, p_i64, p_u8, p_u16

ROOT = Path(__file__).resolve().parents[2]


@kernel
def _read_f64(p, i):
    return carray(p_f64(p), i + 1)[i]


@kernel
def _copy_through_pointers(p_src, p_dst, p_counts, p_flags, p_words, n):
    """dst (float64) <- src (float64) * 2; counts (int64) += 1; flags (uint8) <- 1 where
    src > 0; words (uint16) <- i + 65530."""
    src = carray(p_f64(p_src), n)
    dst = carray(p_f64(p_dst), n)
    counts = carray(p_i64(p_counts), n)
    flags = carray(p_u8(p_flags), n)
    words = carray(p_u16(p_words), n)
    for i in range(n):
        dst[i] = 2.0 * src[i]
        counts[i] += 1
        flags[i] = 1 if src[i] > 0.0 else 0
        words[i] = i + 65530


@kernel
def _fill_bytes(p, n):
    b = carray(p_u8(p), n)
    for i in range(n):
        b[i] = 250 + i


def _arrays(n=4):
    return (np.array([1.5, -2.0, 0.0, 3.25])[:n].copy(), np.zeros(n), np.arange(n, dtype=np.int64),
            np.zeros(n, np.uint8), np.zeros(n, np.uint16))


def test_read_through_an_address_equals_the_array():
    a = np.array([0.125, -7.0, 1e300, np.pi])
    for i in range(a.size):
        assert _read_f64(a.ctypes.data, i) == a[i]


def test_writes_through_addresses_land_in_the_memory_of_every_dtype():
    src, dst, counts, flags, words = arrs = _arrays()
    ps = [a.ctypes.data for a in arrs]
    _copy_through_pointers(*ps, 4)
    np.testing.assert_array_equal(dst, 2.0 * src)
    np.testing.assert_array_equal(counts, [1, 2, 3, 4])
    np.testing.assert_array_equal(flags, [1, 0, 0, 1])
    np.testing.assert_array_equal(words, [65530, 65531, 65532, 65533])
    src[:] = [-1.0, 1.0, 2.0, -3.0]           # written in place: the same addresses see it
    _copy_through_pointers(*ps, 4)
    np.testing.assert_array_equal(dst, [-2.0, 2.0, 4.0, -6.0])
    np.testing.assert_array_equal(counts, [2, 3, 4, 5])


def test_a_view_into_a_larger_buffer_is_addressed_at_its_first_element():
    buf = np.arange(10.0)
    v = buf[3:7]
    assert v.ctypes.data == buf.ctypes.data + 3 * 8
    assert _read_f64(v.ctypes.data, 0) == 3.0


def test_a_bytearray_is_written_in_place():
    """What the EPOS4 cycle kernel does to a python-can Message's payload: the bytearray (not a
    numpy array) is pinned by a ctypes view and written through its address."""
    from flightsw.drivers.epos4.cyclic import _buffer_address
    ba = bytearray(6)
    addr, view = _buffer_address(ba)
    _fill_bytes(addr, 4)
    assert bytes(ba) == bytes([250, 251, 252, 253, 0, 0])
    assert addr == ctypes.addressof(view)


def test_the_same_kernels_run_without_the_jit():
    """Under NUMBA_DISABLE_JIT=1 the casts give ctypes pointers and numba.carray views them."""
    code = textwrap.dedent("""
        import numpy as np
        from numba import carray
        from flightsw import kernels, nbptr
        assert not kernels.JIT
        src = np.array([1.5, -2.0, 0.5]); dst = np.zeros(3); cnt = np.zeros(3, np.int64)
        b = np.zeros(3, np.uint8); w = np.zeros(3, np.uint16); ba = bytearray(3)
        s = carray(nbptr.p_f64(src.ctypes.data), 3)
        d = carray(nbptr.p_f64(dst.ctypes.data), 3)
        c = carray(nbptr.p_i64(cnt.ctypes.data), 3)
        u = carray(nbptr.p_u8(b.ctypes.data), 3)
        h = carray(nbptr.p_u16(w.ctypes.data), 3)
        from flightsw.drivers.epos4.cyclic import _buffer_address
        addr, _view = _buffer_address(ba)
        y = carray(nbptr.p_u8(addr), 3)
        for i in range(3):
            d[i] = 2.0 * s[i]; c[i] += 7; u[i] = 200 + i; h[i] = 60000 + i; y[i] = 100 + i
        assert list(dst) == [3.0, -4.0, 1.0], dst
        assert list(cnt) == [7, 7, 7] and list(b) == [200, 201, 202] and list(w) == [60000, 60001, 60002]
        assert bytes(ba) == bytes([100, 101, 102])
        print("ok")
    """)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
