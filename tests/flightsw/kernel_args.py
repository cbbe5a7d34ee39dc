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
