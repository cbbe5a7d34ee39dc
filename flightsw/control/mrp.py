"""Modified Rodrigues parameters (MRP): the algebra the ICL controller needs (docs/design.md §2).

Kernels (``@kernel``) write into caller-provided arrays and allocate nothing; the
thin Python wrappers (``B``, ``Bdot``, ...) allocate their result and are for tests, tools
and set-up code, never for a hot path.

Conventions:
- sigma = sigma_BN is the MRP of frame B relative to N; C(sigma) = [BN] maps N components to
  B components.
- B(s) = (1 - s.s) I + 2 [s x] + 2 s s^T, so that sigma_dot = 1/4 B(sigma) omega_BN_B.
- Exact derivative (no shortened form): Bdot = -2 (s.sdot) I + 2 [sdot x] + 2 (sdot s^T + s sdot^T).
- B^-1 = B^T / (1 + s.s)^2 (from B^T B = (1 + s.s)^2 I).
- Shadow set: when s.s > 1, s -> -s / (s.s) (same attitude, |s| <= 1).
- Error MRP s_e = s (-) s_d with C(s_e) = C(s) C(s_d)^T, switched to its shadow set when |s_e| > 1.
"""
from __future__ import annotations

import numpy as np
from flightsw.kernels import kernel


@kernel
def mrp_B_into(s, out):
    """out (3x3) = B(s)."""
    s1 = s[0]
    s2 = s[1]
    s3 = s[2]
    a = 1.0 - (s1 * s1 + s2 * s2 + s3 * s3)
    out[0, 0] = a + 2.0 * s1 * s1
    out[0, 1] = 2.0 * (s1 * s2 - s3)
    out[0, 2] = 2.0 * (s1 * s3 + s2)
    out[1, 0] = 2.0 * (s2 * s1 + s3)
    out[1, 1] = a + 2.0 * s2 * s2
    out[1, 2] = 2.0 * (s2 * s3 - s1)
    out[2, 0] = 2.0 * (s3 * s1 - s2)
    out[2, 1] = 2.0 * (s3 * s2 + s1)
    out[2, 2] = a + 2.0 * s3 * s3


@kernel
def mrp_Bdot_into(s, sd, out):
    """out (3x3) = dB/dt for sigma = s, sigma_dot = sd (exact)."""
    d = s[0] * sd[0] + s[1] * sd[1] + s[2] * sd[2]
    for i in range(3):
        for j in range(3):
            out[i, j] = 2.0 * (sd[i] * s[j] + s[i] * sd[j])
        out[i, i] -= 2.0 * d
    # + 2 [sd x]
    out[0, 1] -= 2.0 * sd[2]
    out[0, 2] += 2.0 * sd[1]
    out[1, 0] += 2.0 * sd[2]
    out[1, 2] -= 2.0 * sd[0]
    out[2, 0] -= 2.0 * sd[1]
    out[2, 1] += 2.0 * sd[0]


@kernel
def mrp_Binv_into(s, out):
    """out (3x3) = B(s)^-1 = B(s)^T / (1 + s.s)^2."""
    q = 1.0 + s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    k = 1.0 / (q * q)
    mrp_B_into(s, out)
    for i in range(3):
        for j in range(i + 1, 3):
            a = out[i, j]
            out[i, j] = out[j, i] * k
            out[j, i] = a * k
        out[i, i] *= k


@kernel
def mrp_C_into(s, out):
    """out (3x3) = C(s) = I + [8 [s x]^2 - 4 (1 - s.s) [s x]] / (1 + s.s)^2."""
    ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    q = 1.0 + ss
    k = 1.0 / (q * q)
    c = 4.0 * (1.0 - ss)
    # [s x]^2 = s s^T - (s.s) I
    for i in range(3):
        for j in range(3):
            out[i, j] = 8.0 * s[i] * s[j] * k
        out[i, i] += 1.0 - 8.0 * ss * k
    out[0, 1] -= c * (-s[2]) * k
    out[0, 2] -= c * (s[1]) * k
    out[1, 0] -= c * (s[2]) * k
    out[1, 2] -= c * (-s[0]) * k
    out[2, 0] -= c * (-s[1]) * k
    out[2, 1] -= c * (s[0]) * k


@kernel
def mrp_shadow_into(s, out):
    """out = shadow set of s if s.s > 1, else s (out may be s). Returns 1 if switched, else 0."""
    ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    if ss > 1.0:
        k = -1.0 / ss
        out[0] = s[0] * k
        out[1] = s[1] * k
        out[2] = s[2] * k
        return 1
    out[0] = s[0]
    out[1] = s[1]
    out[2] = s[2]
    return 0


@kernel
def mrp_subtract_into(s, sd, out):
    """out = s (-) sd, the MRP of B relative to R for s = sigma_BN, sd = sigma_RN, shadow-switched.

    s_e = [(1 - |sd|^2) s - (1 - |s|^2) sd + 2 s x sd] / [1 + |sd|^2 |s|^2 + 2 sd.s].
    The denominator vanishes only for a 360-degree relative rotation representation; then the
    shadow set of ``s`` is used first (same attitude, different MRP), which makes it nonzero.
    """
    s1 = s[0]
    s2 = s[1]
    s3 = s[2]
    ss = s1 * s1 + s2 * s2 + s3 * s3
    dd = sd[0] * sd[0] + sd[1] * sd[1] + sd[2] * sd[2]
    den = 1.0 + dd * ss + 2.0 * (sd[0] * s1 + sd[1] * s2 + sd[2] * s3)
    if abs(den) < 1e-12 and ss > 0.0:
        k = -1.0 / ss
        s1 *= k
        s2 *= k
        s3 *= k
        ss = 1.0 / ss
        den = 1.0 + dd * ss + 2.0 * (sd[0] * s1 + sd[1] * s2 + sd[2] * s3)
    a = 1.0 - dd
    b = 1.0 - ss
    e1 = (a * s1 - b * sd[0] + 2.0 * (s2 * sd[2] - s3 * sd[1])) / den
    e2 = (a * s2 - b * sd[1] + 2.0 * (s3 * sd[0] - s1 * sd[2])) / den
    e3 = (a * s3 - b * sd[2] + 2.0 * (s1 * sd[1] - s2 * sd[0])) / den
    ee = e1 * e1 + e2 * e2 + e3 * e3
    if ee > 1.0:
        k = -1.0 / ee
        e1 *= k
        e2 *= k
        e3 *= k
    out[0] = e1
    out[1] = e2
    out[2] = e3


# ---- thin Python wrappers (allocate; not for hot paths) ----------------------------------------

def B(s) -> np.ndarray:
    out = np.empty((3, 3))
    mrp_B_into(np.asarray(s, dtype=np.float64), out)
    return out


def Bdot(s, sdot) -> np.ndarray:
    out = np.empty((3, 3))
    mrp_Bdot_into(np.asarray(s, dtype=np.float64), np.asarray(sdot, dtype=np.float64), out)
    return out


def Binv(s) -> np.ndarray:
    out = np.empty((3, 3))
    mrp_Binv_into(np.asarray(s, dtype=np.float64), out)
    return out


def C(s) -> np.ndarray:
    out = np.empty((3, 3))
    mrp_C_into(np.asarray(s, dtype=np.float64), out)
    return out


def shadow(s) -> np.ndarray:
    out = np.empty(3)
    mrp_shadow_into(np.asarray(s, dtype=np.float64), out)
    return out


def subtract(s, sd) -> np.ndarray:
    """sigma (-) sigma_d: the error MRP (shadow-switched)."""
    out = np.empty(3)
    mrp_subtract_into(np.asarray(s, dtype=np.float64), np.asarray(sd, dtype=np.float64), out)
    return out


def from_dcm(Cm) -> np.ndarray:
    """MRP (|s| <= 1) of a proper rotation matrix [BN] (Shepperd-style via the quaternion)."""
    Cm = np.asarray(Cm, dtype=np.float64)
    tr = np.trace(Cm)
    # quaternion (scalar first) with the largest-component method
    q = np.empty(4)
    cands = np.array([tr, Cm[0, 0], Cm[1, 1], Cm[2, 2]])
    k = int(np.argmax(cands))
    if k == 0:
        q[0] = 0.5 * np.sqrt(1 + tr)
        q[1] = (Cm[1, 2] - Cm[2, 1]) / (4 * q[0])
        q[2] = (Cm[2, 0] - Cm[0, 2]) / (4 * q[0])
        q[3] = (Cm[0, 1] - Cm[1, 0]) / (4 * q[0])
    elif k == 1:
        q[1] = 0.5 * np.sqrt(1 + 2 * Cm[0, 0] - tr)
        q[0] = (Cm[1, 2] - Cm[2, 1]) / (4 * q[1])
        q[2] = (Cm[0, 1] + Cm[1, 0]) / (4 * q[1])
        q[3] = (Cm[2, 0] + Cm[0, 2]) / (4 * q[1])
    elif k == 2:
        q[2] = 0.5 * np.sqrt(1 + 2 * Cm[1, 1] - tr)
        q[0] = (Cm[2, 0] - Cm[0, 2]) / (4 * q[2])
        q[1] = (Cm[0, 1] + Cm[1, 0]) / (4 * q[2])
        q[3] = (Cm[1, 2] + Cm[2, 1]) / (4 * q[2])
    else:
        q[3] = 0.5 * np.sqrt(1 + 2 * Cm[2, 2] - tr)
        q[0] = (Cm[0, 1] - Cm[1, 0]) / (4 * q[3])
        q[1] = (Cm[2, 0] + Cm[0, 2]) / (4 * q[3])
        q[2] = (Cm[1, 2] + Cm[2, 1]) / (4 * q[3])
    if q[0] < 0:
        q = -q
    return q[1:] / (1.0 + q[0])
