"""flightsw/kernels.py: the one kernel decorator (its options really reach numba, an array
call allocates nothing) and the flat-buffer Layout (offsets, views, kernel constants)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flightsw import kernels
from flightsw.kernels import Layout, kernel

pytestmark = pytest.mark.skipif(not kernels.JIT, reason="needs the JIT (NUMBA_DISABLE_JIT is set)")


@kernel
def _axpy(a, x, y):
    for i in range(x.shape[0]):
        y[i] += a * x[i]


@kernel
def _div(a, b):
    return a / b


def test_every_kernel_gets_the_project_options():
    _axpy(2.0, np.ones(3), np.zeros(3))
    opts = _axpy.targetoptions
    assert type(_axpy._cache).__name__ == "FunctionCache"        # cache=True
    assert opts["nogil"] is False and opts["error_model"] == "python"
    assert opts["_nrt"] is False and not opts.get("fastmath")
    # ... and numba honours the private switch: the code was compiled without its runtime
    (cres,) = _axpy.overloads.values()
    assert cres.target_context.enable_nrt is False


def test_only_nogil_and_inline_may_change():
    with pytest.raises(TypeError, match="fixed for the project"):
        kernel(fastmath=True)
    with pytest.raises(TypeError, match="fixed for the project"):
        kernel(cache=False)
    k = kernel(nogil=True)(lambda x: x + 1)
    assert k(1) == 2 and k.targetoptions["nogil"] is True and k.targetoptions["_nrt"] is False


def test_python_error_model_raises_like_plain_python():
    with pytest.raises(ZeroDivisionError):
        _div(1.0, 0.0)
    assert _div.py_func(3.0, 2.0) == _div(3.0, 2.0)


def test_no_kernel_in_the_project_uses_numba_directly():
    """Every dispatcher in flightsw/ and ground/ was made by kernel(): the project options."""
    import importlib
    import pkgutil
    import sys

    import flightsw
    import ground
    from numba.core.registry import CPUDispatcher
    for pkg in (flightsw, ground):
        for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            try:
                importlib.import_module(m.name)
            except Exception:           # optional extras (dask, matplotlib back ends): not kernels
                continue
    seen = 0
    for name, mod in list(sys.modules.items()):
        if not (name.startswith("flightsw") or name.startswith("ground")):
            continue
        for obj in vars(mod).values():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == name:
                seen += 1
                o = obj.targetoptions
                assert (o.get("_nrt"), o.get("error_model"), type(obj._cache).__name__) == \
                    (False, "python", "FunctionCache"), f"{name}.{obj.py_func.__name__}: {o}"
    assert seen > 50


def test_an_array_call_allocates_nothing():
    """The reason for the no-runtime option, measured with the benchmarks' counter: kernels
    called with 2 and 3 plain numpy arrays."""
    from flightsw.bench.alloc import allocations_per_cycle
    r = allocations_per_cycle("tests.flightsw.test_kernels:array_call_factory", n1=1000, n2=3000, warm=200)
    assert r["allocations_per_cycle"] == 0, r


def array_call_factory():
    # project kernels (a kernel defined in this file would be cached under pytest's module
    # name, which the measuring child cannot import)
    from flightsw.control.mrp import mrp_C_into, mrp_subtract_into
    s = np.array([0.1, -0.2, 0.3])
    sr = np.array([0.05, 0.0, -0.1])
    d = np.zeros(3)
    C = np.zeros((3, 3))

    def step():
        mrp_subtract_into(s, sr, d)
        mrp_C_into(d, C)
    return step


def test_at_most_19_arguments_allocate_nothing_and_the_20th_costs():
    """docs/hotpath.md's argument rule: a kernel call with 19 arrays allocates nothing, one with
    20 allocates on every call (CPython's free list of argument tuples stops at 19 items). If
    this starts failing, the rule (and the driver's state blocks built around it) can change."""
    from flightsw.bench.alloc import allocations_per_cycle
    r19 = allocations_per_cycle("tests.flightsw.kernel_args:factory19", n1=1000, n2=3000, warm=200)
    r20 = allocations_per_cycle("tests.flightsw.kernel_args:factory20", n1=1000, n2=3000, warm=200)
    assert r19["allocations_per_cycle"] == 0, r19
    assert r20["allocations_per_cycle"] >= 1, r20



def test_ten_arguments_allocate_once_tuples_are_built_from_iterators():
    """docs/hotpath.md's second argument rule: while anything between cycles builds a tuple from
    an iterator (``tuple(gen)``, as python-can's virtual bus does for every frame), a call with
    exactly ten arguments allocates (CPython starts such a tuple with ten slots and shrinks it,
    so the free list of ten-slot tuples stays empty); nine and eleven do not."""
    from flightsw.bench.alloc import allocations_per_cycle
    r = {n: allocations_per_cycle(f"tests.flightsw.kernel_args:factory{n}_shrinking",
                                  n1=1000, n2=3000, warm=200)["allocations_per_cycle"]
         for n in (9, 10, 11)}
    assert r[9] == 0 and r[11] == 0, r
    assert r[10] >= 1, r


def _kernel_arity_calls_from_python():
    """(file, line, kernel, arity) of every call from plain Python code in flightsw/ to a kernel
    whose arity allocates (exactly 10, or 20 and more); calls inside kernels are native."""
    import ast
    root = Path(__file__).resolve().parents[2] / "flightsw"

    def is_kernel(fn):
        return any((isinstance(d, ast.Name) and d.id == "kernel")
                   or (isinstance(d, ast.Call) and getattr(d.func, "id", "") == "kernel")
                   for d in fn.decorator_list)
    trees = {p: ast.parse(p.read_text()) for p in root.rglob("*.py")}
    bad = {n.name: len(n.args.args) for t in trees.values() for n in ast.walk(t)
           if isinstance(n, ast.FunctionDef) and is_kernel(n)
           and (len(n.args.args) == 10 or len(n.args.args) >= 20)}
    out = []

    def walk(node, in_kernel, path):
        for c in ast.iter_child_nodes(node):
            if isinstance(c, (ast.FunctionDef, ast.AsyncFunctionDef)):
                walk(c, is_kernel(c), path)
                continue
            if isinstance(c, ast.Call) and not in_kernel:
                f = c.func
                name = f.id if isinstance(f, ast.Name) else getattr(f, "attr", None)
                if name in bad:
                    out.append((str(path.relative_to(root.parent)), c.lineno, name, bad[name]))
            walk(c, in_kernel, path)
    for p, t in trees.items():
        walk(t, False, p)
    return out


def test_no_flight_code_calls_a_kernel_with_an_allocating_arity():
    """The rules above, on the flight package: no Python call to a kernel of 10 or >= 20
    parameters (the cycle bench's chain allocated 2 blocks per cycle through one such call)."""
    assert _kernel_arity_calls_from_python() == []

# ---- Layout -----------------------------------------------------------------------------------

def test_table_layout_offsets_sizes_and_views():
    L = Layout("t", first_index=10)
    a = L.field("a", 3)
    b = L.field("b", (3, "n"))
    c = L.field("c")
    d = L.field("d", ("n", "n"))
    assert (a, b, c, d) == (10, 11, 12, 13)
    assert list(L.offsets(n=4)) == [0, 3, 15, 16]
    assert L.size(n=4) == 32 and L.size(n=2) == 3 + 6 + 1 + 4
    buf = L.allocate(n=4)
    assert buf.dtype == np.float64 and buf.shape == (32,)
    vb = L.view(buf, "b", n=4)
    assert vb.shape == (3, 4) and np.shares_memory(vb, buf)
    vb[:] = np.arange(12.0).reshape(3, 4)
    assert list(buf[3:15]) == list(range(12))
    assert L.view(buf, "d", n=4).shape == (4, 4)
    assert L.offset("d", n=4) == 16
    with pytest.raises(TypeError, match="dimension 'n' not given"):
        L.offsets()
    with pytest.raises(ValueError, match="declared twice"):
        L.field("a", 1)
    with pytest.raises(ValueError, match="holds float64 only"):
        L.field("e", 2, np.int64)


def test_byte_arena_constants_are_aligned_byte_offsets():
    A = Layout("arena", kind="bytes", align=8)
    x = A.field("x", 5, np.uint8)
    y = A.field("y", 2, np.int64)
    z = A.field("z", (2, 3), np.uint16)
    w = A.field("w", "W", np.float64)
    assert (x, y, z, w) == (0, 8, 24, 40)
    with pytest.raises(ValueError, match="only the last field"):
        A.field("v", 1, np.uint8)
    ar = A.allocate(W=3)
    assert ar.dtype == np.uint8 and ar.size == 64 and ar.ctypes.data % 8 == 0
    vz = A.view(ar, "z", W=3)
    assert vz.dtype == np.uint16 and vz.shape == (2, 3)
    vw = A.view(ar, "w", W=3)
    vw[:] = (1.0, 2.0, 3.0)
    assert vw.ctypes.data == ar.ctypes.data + w
    assert list(ar[40:64].view(np.float64)) == [1.0, 2.0, 3.0]


def test_icl_buffers_are_declared_once_and_views_do_not_overlap():
    from flightsw.control import icl
    n = 6
    for lay, prefix, base in ((icl.PAR, "P_", 0), (icl.BUF, "B_", len(icl.PAR))):
        for i, (name, _, _) in enumerate(lay.fields):
            assert getattr(icl, prefix + name) == base + i, name     # the kernels' constants
        off = lay.offsets(n=n)
        sizes = np.diff(np.append(off, lay.size(n=n)))
        assert (sizes > 0).all()


def test_udp_arena_fields_are_eight_byte_aligned():
    from flightsw.link import udp
    for name, _, _ in udp.ARENA.fields:
        assert getattr(udp, "A_" + name.upper()) == udp.ARENA.offset(name, W=4)
        assert udp.ARENA.offset(name, W=4) % 8 == 0
