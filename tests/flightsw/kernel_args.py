"""Kernels of 19 and 20 array arguments for tests/flightsw/test_kernels.py's argument-count check (a
module of its own: the allocation counter's child process imports it by this name)."""
import numpy as np

from flightsw.kernels import kernel


@kernel
def k19(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18):
    a0[0] += a18[0]


@kernel
def k20(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18, a19):
    a0[0] += a19[0]


def factory19():
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18 = (np.ones(1) for _ in range(19))

    def step():
        k19(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18)
    return step


def factory20():
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18, a19 = (np.ones(1) for _ in range(20))

    def step():
        k20(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18, a19)
    return step


# ten arguments: CPython's tuple(iterable) of an iterable without a length starts with ten slots
# and shrinks the tuple in place, so each such call takes one ten-slot tuple from the free list
# for good; python-can's virtual bus does it on every frame (copy.deepcopy of each Message)
@kernel
def k9(a0, a1, a2, a3, a4, a5, a6, a7, a8):
    a0[0] += a8[0]


@kernel
def k10(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9):
    a0[0] += a9[0]


@kernel
def k11(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10):
    a0[0] += a10[0]


def _shrinking_tuples():
    """What runs between counted calls (not counted): three tuples built from a generator."""
    for _ in range(3):
        tuple(x for x in (1,))


def factory9_shrinking():
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = (np.ones(1) for _ in range(9))

    def step():
        k9(a0, a1, a2, a3, a4, a5, a6, a7, a8)
    return step, _shrinking_tuples


def factory10_shrinking():
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9 = (np.ones(1) for _ in range(10))

    def step():
        k10(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9)
    return step, _shrinking_tuples


def factory11_shrinking():
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10 = (np.ones(1) for _ in range(11))

    def step():
        k11(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10)
    return step, _shrinking_tuples
