"""The pointer helpers (flightsw/nbptr.py): an address read or written through them is the
numpy array's memory; bad tables are refused; the same kernels run under NUMBA_DISABLE_JIT=1."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from flightsw.nbptr import carray

from flightsw.kernels import kernel
from flightsw.nbptr import addresses, p_f64, p_i64, p_u8, p_u16

ROOT = Path(__file__).resolve().parents[1]


@kernel
def _read_f64(p, i):
    return carray(p_f64(p), i + 1)[i]


@kernel
def _copy_through_table(p_tab, n):
    """dst (tab[1], float64) <- src (tab[0], float64) * 2; counts (tab[2], int64) += 1;
    flags (tab[3], uint8) <- 1 where src > 0; words (tab[4], uint16) <- i + 65530."""
    tab = carray(p_i64(p_tab), 5)
    src = carray(p_f64(tab[0]), n)
    dst = carray(p_f64(tab[1]), n)
    counts = carray(p_i64(tab[2]), n)
    flags = carray(p_u8(tab[3]), n)
    words = carray(p_u16(tab[4]), n)
    for i in range(n):
        dst[i] = 2.0 * src[i]
        counts[i] += 1
        flags[i] = 1 if src[i] > 0.0 else 0
        words[i] = i + 65530


def _arrays(n=4):
    return (np.array([1.5, -2.0, 0.0, 3.25])[:n].copy(), np.zeros(n), np.arange(n, dtype=np.int64),
            np.zeros(n, np.uint8), np.zeros(n, np.uint16))


def test_address_table_holds_the_arrays_data_addresses():
    arrs = _arrays()
    tab, keep = addresses(*arrs)
    assert tab.dtype == np.int64 and tab.shape == (len(arrs),)
    assert [int(a) for a in tab] == [a.ctypes.data for a in arrs]
    assert keep == arrs and all(k is a for k, a in zip(keep, arrs))


def test_read_through_an_address_equals_the_array():
    a = np.array([0.125, -7.0, 1e300, np.pi])
    for i in range(a.size):
        assert _read_f64(a.ctypes.data, i) == a[i]


def test_write_through_a_table_lands_in_the_numpy_arrays():
    src, dst, counts, flags, words = arrs = _arrays()
    tab, _keep = addresses(*arrs)
    _copy_through_table(tab.ctypes.data, 4)
    np.testing.assert_array_equal(dst, 2.0 * src)
    np.testing.assert_array_equal(counts, [1, 2, 3, 4])
    np.testing.assert_array_equal(flags, [1, 0, 0, 1])
    np.testing.assert_array_equal(words, [65530, 65531, 65532, 65533])
    src[:] = [-1.0, 1.0, 2.0, -3.0]           # written in place: the same addresses see it
    _copy_through_table(tab.ctypes.data, 4)
    np.testing.assert_array_equal(dst, [-2.0, 2.0, 4.0, -6.0])
    np.testing.assert_array_equal(counts, [2, 3, 4, 5])


def test_a_view_into_a_larger_buffer_is_addressed_at_its_first_element():
    buf = np.arange(10.0)
    v = buf[3:7]
    (p,), _ = addresses(v)
    assert int(p) == buf.ctypes.data + 3 * 8
    assert _read_f64(int(p), 0) == 3.0


def test_non_contiguous_arrays_are_refused():
    a = np.zeros((4, 4))
    with pytest.raises(ValueError, match="C-contiguous"):
        addresses(a[:, 1])
    with pytest.raises(ValueError, match="C-contiguous"):
        addresses(np.zeros(3), a.T)


def test_non_arrays_are_refused():
    with pytest.raises(TypeError, match="not a numpy array"):
        addresses(np.zeros(3), [1.0, 2.0])
    with pytest.raises(TypeError, match="not a numpy array"):
        addresses(bytearray(8))


def test_the_same_kernels_run_without_the_jit():
    """Under NUMBA_DISABLE_JIT=1 the casts give ctypes pointers and numba.carray views them."""
    code = textwrap.dedent("""
        import numpy as np
        from numba import carray
        from flightsw import kernels, nbptr
        assert not kernels.JIT
        src = np.array([1.5, -2.0, 0.5]); dst = np.zeros(3); cnt = np.zeros(3, np.int64)
        b = np.zeros(3, np.uint8); w = np.zeros(3, np.uint16)
        tab, keep = nbptr.addresses(src, dst, cnt, b, w)
        s = carray(nbptr.p_f64(int(tab[0])), 3)
        d = carray(nbptr.p_f64(int(tab[1])), 3)
        c = carray(nbptr.p_i64(int(tab[2])), 3)
        u = carray(nbptr.p_u8(int(tab[3])), 3)
        h = carray(nbptr.p_u16(int(tab[4])), 3)
        for i in range(3):
            d[i] = 2.0 * s[i]; c[i] += 7; u[i] = 200 + i; h[i] = 60000 + i
        assert list(dst) == [3.0, -4.0, 1.0], dst
        assert list(cnt) == [7, 7, 7] and list(b) == [200, 201, 202] and list(w) == [60000, 60001, 60002]
        print("ok")
    """)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
