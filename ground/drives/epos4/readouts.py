"""The emulated drive's readouts at a SYNC, in the object dictionary's units, for a set of nodes
in one compiled call: 0x30D3:01 (velocity actual averaged, rpm), 0x606C (velocity actual, rpm),
0x30D1:01 / :02 (current actual averaged / actual, mA), 0x6077 (torque actual, per mille of
0x6076) and whether the current limit holds the reference (statusword bit 11).

The one place these conversions live: a node's ``update_readouts`` (one node, any time an
object is read) and the steady SYNC pass (:mod:`steady_sync`, every node at once) both call
:func:`readouts_at`. As the drive rounds: to the nearest integer, ties to even (Python's
``round``), then clipped to the object's type (i32, and i16 for the torque). The current is
the drive's current measurement (:func:`physics.measured_current`, also
``WheelPhysics.current_A``: one noise draw per readout).

A value that is not finite (a diverged physics state) is not converted: its row's flag is
set and the caller raises what Python's ``round`` raises for it (:func:`raise_not_finite`).
"""
from __future__ import annotations

import math

import numpy as np

from ground.drives.epos4.physics import (N_PARAMS, N_STATE, S_I, S_IAVG, S_ILIM_ACTIVE, S_OMEGA_H,
                                            S_OMEGA_R, measured_current)
from flightsw.kernels import kernel
from flightsw.nbptr import carray, p_f64 as _p_f64, p_i64 as _p_i64, p_u64 as _p_u64

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
# the columns of a node's row of readouts (int64)
R_VEL_AVG, R_VEL, R_CURRENT, R_TORQUE, R_LIMIT, R_NOT_FINITE = range(6)
N_READOUTS = 6
# the columns of a node's row in the address table (int64) and the constants (float64)
T_STATE, T_PARAMS, T_RNG = range(3)
C_KT, C_RATED = range(2)            # N·m/A, N·m: 0x3001:05 and 0x6076 as the dictionary holds them


@kernel(inline="always")
def _round_i32(x):
    r = np.rint(x)
    if r > 2147483647.0:
        return 2147483647
    if r < -2147483648.0:
        return -2147483648
    return np.int64(r)


@kernel
def readouts_at(a_tab, a_const, n, a_out):
    """For each of n nodes: a_tab int64 (n, 3) the state, parameter and rng addresses of its
    WheelPhysics; a_const float64 (n, 2) its K_t and rated torque; a_out int64 (n, 6) the row
    written (columns R_*)."""
    tab = carray(_p_i64(a_tab), (n, 3))
    const = carray(_p_f64(a_const), (n, 2))
    out = carray(_p_i64(a_out), (n, N_READOUTS))
    for j in range(n):
        s = carray(_p_f64(tab[j, T_STATE]), N_STATE)
        current = measured_current(s, carray(_p_f64(tab[j, T_PARAMS]), N_PARAMS),
                                   carray(_p_u64(tab[j, T_RNG]), 1))
        v_avg = s[S_OMEGA_R] * RPM_PER_RAD_S
        v = s[S_OMEGA_H] * RPM_PER_RAD_S
        i_mA = current * 1000.0
        if not (math.isfinite(v_avg) and math.isfinite(v) and math.isfinite(i_mA)):
            out[j, R_NOT_FINITE] = 1
            continue
        out[j, R_NOT_FINITE] = 0
        out[j, R_VEL_AVG] = _round_i32(v_avg)
        out[j, R_VEL] = _round_i32(v)
        i = _round_i32(i_mA)
        out[j, R_CURRENT] = i
        t = np.rint(i * 1e-3 * const[j, C_KT] / const[j, C_RATED] * 1000.0)
        out[j, R_TORQUE] = -32768 if t < -32768.0 else (32767 if t > 32767.0 else np.int64(t))
        out[j, R_LIMIT] = 1 if s[S_ILIM_ACTIVE] != 0.0 else 0


class ReadoutTable:
    """The buffers :func:`readouts_at` works on for a fixed list of WheelPhysics: ``read()``
    fills ``rows`` (int64 (n, 6)) and returns them as a flat list of Python ints."""

    def __init__(self, wheels):
        self.wheels = tuple(wheels)
        self.n = len(self.wheels)
        self._tab = np.array([[w._s.ctypes.data, w._p.ctypes.data, w._rng.ctypes.data] for w in self.wheels],
                             dtype=np.int64).reshape(self.n, 3)
        self._keep = tuple((w._s, w._p, w._rng) for w in self.wheels)     # the buffers stay alive
        self.const = np.ones((self.n, 2))
        self.rows = np.zeros((self.n, N_READOUTS), dtype=np.int64)
        self._args = (self._tab.ctypes.data, self.const.ctypes.data, self.n, self.rows.ctypes.data)
        readouts_at(self._tab.ctypes.data, self.const.ctypes.data, 0, self.rows.ctypes.data)  # load now

    def read(self) -> list:
        a = self._args
        readouts_at(a[0], a[1], a[2], a[3])
        return self.rows.ravel().tolist()


def raise_not_finite(physics) -> None:
    """Raise what the drive's rounding (Python's ``round``) raises for a state that is not finite."""
    s = physics._s
    for x in (s.item(S_OMEGA_R) * RPM_PER_RAD_S, s.item(S_OMEGA_H) * RPM_PER_RAD_S,
              s.item(S_I) * 1000.0, s.item(S_IAVG) * 1000.0):
        round(x)
    raise ValueError("emulated drive: a readout is not finite")
