"""Attitude reference: inertial (ECI) hold and nadir pointing, and the schedule as data.

Nadir frame O (the reference R when nadir pointing): o3 = r_hat (zenith), o2 = h_hat (orbit
normal, h = r x v), o1 = o2 x o3. [RN] has rows o1, o2, o3 in N. The frame turns about o2 at
the argument-of-latitude rate f_dot = |h| / r^2, so omega_RN_R = [0, f_dot, 0] and
domega_RN_R = [0, f_ddot, 0] with f_ddot = -2 |h| (r . v) / r^4 (zero on a circular orbit).
ECI hold: sigma_RN = 0, omega_RN_R = 0, domega_RN_R = 0.

Schedule (scenario data): a list of ``{start_s, mode}`` segments, mode ``inertial`` or
``nadir``; each segment lasts until the next one starts. Mode words on the wire: 0 inertial,
1 nadir (``EstimatePayload.mode``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from flightsw.kernels import kernel

from flightsw.configschema import rng

MODE_WORDS = {"inertial": 0, "nadir": 1}


@dataclass(frozen=True)
class ScheduleSegment:
    start_s: float = field(metadata=rng(ge=0))
    mode: Literal["inertial", "nadir"]


@kernel
def dcm_to_mrp(C, s):
    """MRP (|s| <= 1) of the DCM C via the Shepperd quaternion."""
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    b0 = 0.25 * (1.0 + tr); b1 = 0.25 * (1.0 + 2.0 * C[0, 0] - tr)
    b2 = 0.25 * (1.0 + 2.0 * C[1, 1] - tr); b3 = 0.25 * (1.0 + 2.0 * C[2, 2] - tr)
    if b0 >= b1 and b0 >= b2 and b0 >= b3:
        q0 = math.sqrt(b0)
        q1 = (C[1, 2] - C[2, 1]) / (4.0 * q0); q2 = (C[2, 0] - C[0, 2]) / (4.0 * q0)
        q3 = (C[0, 1] - C[1, 0]) / (4.0 * q0)
    elif b1 >= b2 and b1 >= b3:
        q1 = math.sqrt(b1)
        q0 = (C[1, 2] - C[2, 1]) / (4.0 * q1); q2 = (C[0, 1] + C[1, 0]) / (4.0 * q1)
        q3 = (C[2, 0] + C[0, 2]) / (4.0 * q1)
    elif b2 >= b3:
        q2 = math.sqrt(b2)
        q0 = (C[2, 0] - C[0, 2]) / (4.0 * q2); q1 = (C[0, 1] + C[1, 0]) / (4.0 * q2)
        q3 = (C[1, 2] + C[2, 1]) / (4.0 * q2)
    else:
        q3 = math.sqrt(b3)
        q0 = (C[0, 1] - C[1, 0]) / (4.0 * q3); q1 = (C[2, 0] + C[0, 2]) / (4.0 * q3)
        q2 = (C[1, 2] + C[2, 1]) / (4.0 * q3)
    if q0 < 0.0:
        q0 = -q0; q1 = -q1; q2 = -q2; q3 = -q3
    s[0] = q1 / (1.0 + q0); s[1] = q2 / (1.0 + q0); s[2] = q3 / (1.0 + q0)


@kernel
def nadir_reference(r_N, v_N, C_RN, sigma_RN, omega_RN_R, domega_RN_R):
    """Nadir frame from r, v: fills C_RN (rows o1, o2, o3), sigma_RN, omega_RN_R, domega_RN_R."""
    r = math.sqrt(r_N[0] ** 2 + r_N[1] ** 2 + r_N[2] ** 2)
    hx = r_N[1] * v_N[2] - r_N[2] * v_N[1]
    hy = r_N[2] * v_N[0] - r_N[0] * v_N[2]
    hz = r_N[0] * v_N[1] - r_N[1] * v_N[0]
    h = math.sqrt(hx * hx + hy * hy + hz * hz)
    o3x = r_N[0] / r; o3y = r_N[1] / r; o3z = r_N[2] / r
    o2x = hx / h; o2y = hy / h; o2z = hz / h
    C_RN[0, 0] = o2y * o3z - o2z * o3y
    C_RN[0, 1] = o2z * o3x - o2x * o3z
    C_RN[0, 2] = o2x * o3y - o2y * o3x
    C_RN[1, 0] = o2x; C_RN[1, 1] = o2y; C_RN[1, 2] = o2z
    C_RN[2, 0] = o3x; C_RN[2, 1] = o3y; C_RN[2, 2] = o3z
    dcm_to_mrp(C_RN, sigma_RN)
    rv = r_N[0] * v_N[0] + r_N[1] * v_N[1] + r_N[2] * v_N[2]
    omega_RN_R[0] = 0.0; omega_RN_R[1] = h / (r * r); omega_RN_R[2] = 0.0
    domega_RN_R[0] = 0.0; domega_RN_R[1] = -2.0 * h * rv / (r * r * r * r); domega_RN_R[2] = 0.0


class Guidance:
    """Schedule + reference generator writing into preallocated arrays (no allocation)."""

    def __init__(self, schedule: tuple[ScheduleSegment, ...]):
        segs = sorted(schedule, key=lambda s: s.start_s)
        if not segs:
            segs = [ScheduleSegment(start_s=0.0, mode="inertial")]
        # plain lists: indexing them allocates nothing (numpy scalars would)
        self.starts = [float(s.start_s) for s in segs] + [math.inf]
        self.modes = [MODE_WORDS[s.mode] for s in segs]
        self.C_RN = np.eye(3)
        self.sigma_RN = np.zeros(3)
        self.omega_RN_R = np.zeros(3)
        self.domega_RN_R = np.zeros(3)
        self.mode = 0
        self._k = 0
        self.switch_times_s = [float(s.start_s) for s in segs[1:]]

    def update(self, t_s: float, r_N, v_N) -> None:
        while t_s >= self.starts[self._k + 1]:
            self._k += 1
        mode = self.modes[self._k] if t_s >= self.starts[0] else 0
        self.mode = mode
        if mode == 1:
            nadir_reference(r_N, v_N, self.C_RN, self.sigma_RN, self.omega_RN_R, self.domega_RN_R)
        else:
            self.C_RN[:] = 0.0
            self.C_RN[0, 0] = 1.0; self.C_RN[1, 1] = 1.0; self.C_RN[2, 2] = 1.0
            self.sigma_RN[:] = 0.0
            self.omega_RN_R[:] = 0.0
            self.domega_RN_R[:] = 0.0
