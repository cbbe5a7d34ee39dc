"""The hot-path idiom in one module: the kernel decorator and the flat-buffer layout.

Read ``docs/hotpath.md`` first. In short:

- Every numba kernel of the project (``flightsw/`` and ``ground/``) is declared with
  :func:`kernel`, nothing else: ``@kernel`` or ``@kernel(inline="always")`` /
  ``@kernel(nogil=True)``. The project's numba options live here and only here.
- Kernels take plain numpy arrays and scalars. With the options below a call with array
  arguments allocates nothing (``flightsw bench ... --json``, ``allocations_per_cycle``).
  Raw addresses (:mod:`flightsw.nbptr`) are for memory that is not a numpy array the caller
  can pass: a C library call's buffers (the socket arena), a CAN frame's bytearray.
- A flat buffer (one array holding many fields) is declared once with :class:`Layout`: the
  field list gives the offsets, the views and the constants a kernel indexes with.

The options:

- ``cache=True``: compiled code is kept on disk (``NUMBA_CACHE_DIR``); the service's warm-up
  loads it (``flightsw/jitstats.py`` counts what was compiled instead).
- no reference-counted runtime (NRT): with NRT on, the dispatcher wraps each array argument in
  a runtime MemInfo, one ``malloc`` per array per call (measured: 1 allocation per array
  argument per call with the benchmarks' counter); without it a call allocates nothing. No
  kernel creates arrays (``np.empty`` & co. need NRT and fail to compile here: a kernel
  writes into arrays its caller preallocated). numba spells the switch ``_nrt=False``, a
  private option that its maintainers do not promise to keep: this module is the only place
  that names it, and ``tests/flightsw/test_kernels.py`` fails at once if numba stops honouring it.
- ``error_model="python"`` (numba's default, stated): a float division by zero raises
  ``ZeroDivisionError`` as it does in plain Python, so a kernel behaves the same compiled
  and under ``NUMBA_DISABLE_JIT=1``. No ``fastmath``: the compiled arithmetic is IEEE like
  Python's (the MIL case-1 result matches the plain-Python run, ``tests/flightsw/test_nojit.py``).
- ``nogil``: off by default (a kernel called from the one scheduler thread has no reason to
  release the GIL, and keeping it keeps the buffers single-threaded); ``@kernel(nogil=True)``
  for a kernel that blocks in a system call (the link's ``poll``).

``NUMBA_DISABLE_JIT=1`` (or numba missing): :func:`kernel` returns the plain Python function
and :func:`extern` a ctypes function, so every law can be stepped through in a debugger.
"""
from __future__ import annotations

import ctypes

import numpy as np

try:
    import numba
    from numba import config as _nb_config
    JIT = not _nb_config.DISABLE_JIT
except ImportError:                               # no numba: plain Python everywhere
    numba = None
    JIT = False

# the project's numba options (see the module docstring); _nrt is numba's private name
OPTIONS = {"cache": True, "nogil": False, "error_model": "python", "_nrt": False}
_ALLOWED = {"nogil", "inline"}


def kernel(fn=None, **overrides):
    """Compile ``fn`` with the project's numba options (``@kernel`` or ``@kernel(**options)``).

    Only ``nogil`` (True for a kernel that blocks in a system call) and ``inline``
    (``"always"`` for tiny helpers) may be changed. Without the JIT, ``fn`` itself.
    """
    bad = set(overrides) - _ALLOWED
    if bad:
        raise TypeError(f"kernel: options {sorted(bad)} are fixed for the project "
                        f"(only {sorted(_ALLOWED)} may be given; see flightsw/kernels.py)")

    def wrap(f):
        if not JIT:
            return f
        return numba.njit(**{**OPTIONS, **overrides})(f)
    return wrap if fn is None else wrap(fn)


_C_TYPES = {"int32": ctypes.c_int32, "intp": ctypes.c_ssize_t, "uintp": ctypes.c_size_t}


def extern(name: str, restype: str, *argtypes: str):
    """A C library function by symbol name, callable from kernels (and from plain Python).

    Types by name: ``"int32"``, ``"intp"``, ``"uintp"`` (pointer arguments are passed as
    ``uintp`` addresses). Compiled: a ``numba.types.ExternalFunction`` (keeps the kernel
    cacheable); without the JIT: the same symbol through ctypes.
    """
    if JIT:
        from numba import types
        return types.ExternalFunction(name, getattr(types, restype)(*(getattr(types, a) for a in argtypes)))
    f = getattr(ctypes.CDLL(None, use_errno=True), name)
    f.restype = _C_TYPES[restype]
    f.argtypes = [_C_TYPES[a] for a in argtypes]
    return f


class Layout:
    """A flat buffer declared once: an ordered field list -> offsets, sizes, views, constants.

    ``field(name, shape, dtype)`` appends a field and returns the constant a kernel uses to
    find it (kernels see module-level ints as compile-time constants):

    - ``Layout(kind="table")`` (default): the field's index into the offset table
      ``offsets(**dims)`` (an int64 array the kernel gets as an argument), for buffers whose
      offsets depend on a dimension (``shape`` may name dimensions: ``(3, "n")``). Offsets
      are in elements of ``dtype`` (all fields share it). ``first_index`` lets two layouts
      share one table (``np.concatenate`` of their offsets).
    - ``Layout(kind="bytes", align=8)``: the field's byte offset (a byte arena whose fields
      have their own dtypes, each aligned); only the last field may have a named dimension.

    ``size(**dims)`` is the buffer length, ``view(buf, name, **dims)`` a typed, shaped view
    of one field, ``offset(name, **dims)`` its offset.
    """

    def __init__(self, name: str, kind: str = "table", dtype=np.float64, align: int = 8,
                 first_index: int = 0):
        if kind not in ("table", "bytes"):
            raise ValueError(f"Layout kind: 'table' or 'bytes', got {kind!r}")
        self.name = name
        self.kind = kind
        self.dtype = np.dtype(dtype)
        self.align = align if kind == "bytes" else 1
        self.first_index = first_index
        self.fields: list[tuple[str, tuple, np.dtype]] = []
        self._index: dict[str, int] = {}

    def field(self, name: str, shape=1, dtype=None) -> int:
        if name in self._index:
            raise ValueError(f"{self.name}: field {name!r} declared twice")
        shape = tuple(shape) if isinstance(shape, (tuple, list)) else (shape,)
        dt = np.dtype(dtype) if dtype is not None else self.dtype
        if self.kind == "table" and dt != self.dtype:
            raise ValueError(f"{self.name}: field {name!r}: a table layout holds {self.dtype} only")
        if self.kind == "bytes" and any(isinstance(d, str) for f in self.fields for d in f[1]):
            raise ValueError(f"{self.name}: only the last field of a byte arena may have a named size")
        if self.kind == "bytes":
            at = self._offsets({})[1]             # the fields before it have fixed sizes
        self._index[name] = len(self.fields)
        self.fields.append((name, shape, dt))
        return at if self.kind == "bytes" else self.first_index + len(self.fields) - 1

    def __len__(self) -> int:
        return len(self.fields)

    @staticmethod
    def _count(shape, dims) -> int:
        c = 1
        for d in shape:
            c *= int(dims[d]) if isinstance(d, str) else int(d)
        return c

    def _extent(self, shape, dt, dims) -> int:
        """Units the field takes (elements for a table, aligned bytes for an arena)."""
        c = self._count(shape, dims)
        if self.kind == "table":
            return c
        nbytes = c * dt.itemsize
        return -(-nbytes // self.align) * self.align

    def _offsets(self, dims) -> tuple[list[int], int]:
        """(the fields' offsets, the buffer's length)."""
        out, off = [], 0
        for _, shape, dt in self.fields:
            out.append(off)
            try:
                off += self._extent(shape, dt, dims)
            except KeyError as e:
                raise TypeError(f"{self.name}: dimension {e.args[0]!r} not given") from None
        return out, off

    def offsets(self, **dims) -> np.ndarray:
        """int64 array of the fields' offsets, in declaration order (the kernels' table)."""
        return np.array(self._offsets(dims)[0], dtype=np.int64)

    def offset(self, name: str, **dims) -> int:
        return self._offsets(dims)[0][self._index[name]]

    def size(self, **dims) -> int:
        """Length of the buffer (elements of a table, bytes of an arena)."""
        return self._offsets(dims)[1]

    def shape(self, name: str, **dims) -> tuple:
        return tuple(int(dims[d]) if isinstance(d, str) else int(d)
                     for d in self.fields[self._index[name]][1])

    def allocate(self, **dims) -> np.ndarray:
        """A zeroed buffer for this layout (an arena is uint8, 8-byte aligned: numpy's
        allocations are 16-byte aligned)."""
        dt = self.dtype if self.kind == "table" else np.uint8
        buf = np.zeros(self.size(**dims), dt)
        assert buf.ctypes.data % self.align == 0
        return buf

    def view(self, buf: np.ndarray, name: str, **dims) -> np.ndarray:
        """The field ``name`` of ``buf``: a view with the field's dtype and shape."""
        i = self._index[name]
        _, _, dt = self.fields[i]
        shape = self.shape(name, **dims)
        off = self._offsets(dims)[0][i]
        count = self._count(shape, {})
        if self.kind == "table":
            return buf[off:off + count].reshape(shape)
        return buf[off:off + count * dt.itemsize].view(dt).reshape(shape)
