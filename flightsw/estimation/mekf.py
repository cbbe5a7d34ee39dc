"""The MEKF's arithmetic: the kernels of the multiplicative extended Kalman filter (Lefferts,
Markley, Shuster 1982; docs/design.md §5) and the :class:`MEKF` object that owns their arrays.

Both estimators use them: the flight's attitude task (flightsw/tasks/attitude.py) and the
ground's sensors-and-MEKF estimator (ground/mekf.py, which imports them from here; the flight
imports nothing from the ground).

State: the attitude quaternion q of B relative to N (vector part first, scalar last; the
attitude matrix A(q) = (q4^2 - |e|^2) I + 2 e e^T - 2 q4 [e x] is C_BN) and the gyro bias b.
Error state (6): the small rotation dtheta with A_true = (I - [dtheta x]) A_est, and db.

- ``mekf_propagate``: omega_hat = omega_meas - b_hat, quaternion by the exact zeroth-order-hold
  transition, covariance P <- Phi P Phi^T + Qd with the closed-form Phi and the discrete
  Farrenkopf process noise Qd = [[sv^2 dt + su^2 dt^3 / 3, -su^2 dt^2 / 2], [-su^2 dt^2 / 2,
  su^2 dt]] (x I3).
- ``mekf_update_vector``: one unit-vector measurement b = A r + v, v ~ N(0, s^2 I);
  H = [[(A r) x], 0], Joseph-form covariance update, then the reset (the attitude error folded
  into q, db into b_hat). It returns the normalised innovation squared and rejects the
  measurement when that is above the caller's gate (the flight's innovation gate; the ground
  passes inf).
- ``triad_into``: the TRIAD attitude of two vector pairs (the flight's initialisation).

Explicit loops over the 6 x 6 / 6 x 3 / 3 x 3 arrays, the 3 x 3 innovation covariance inverted
in closed form (cofactors), no BLAS or LAPACK; results in the caller's arrays (docs/hotpath.md).
"""
from __future__ import annotations

import math

import numpy as np

from flightsw.kernels import kernel

@kernel(inline="always")
def skew_into(M, x, y, z):
    """M[:3, :3] = [v x] for v = (x, y, z) (the rest of M untouched)."""
    M[0, 0] = 0.0
    M[0, 1] = -z
    M[0, 2] = y
    M[1, 0] = z
    M[1, 1] = 0.0
    M[1, 2] = -x
    M[2, 0] = -y
    M[2, 1] = x
    M[2, 2] = 0.0


@kernel
def quat_to_dcm_into(q, A):
    """A (3x3) = A(q) = (q4^2 - |e|^2) I + 2 e e^T - 2 q4 [e x], as quat_to_dcm."""
    e0 = q[0]
    e1 = q[1]
    e2 = q[2]
    q4 = q[3]
    d = q4 * q4 - (e0 * e0 + e1 * e1 + e2 * e2)
    t = 2.0 * q4
    A[0, 0] = d + 2.0 * (e0 * e0)
    A[0, 1] = 2.0 * (e0 * e1) + t * e2
    A[0, 2] = 2.0 * (e0 * e2) - t * e1
    A[1, 0] = 2.0 * (e1 * e0) - t * e2
    A[1, 1] = d + 2.0 * (e1 * e1)
    A[1, 2] = 2.0 * (e1 * e2) + t * e0
    A[2, 0] = 2.0 * (e2 * e0) + t * e1
    A[2, 1] = 2.0 * (e2 * e1) - t * e0
    A[2, 2] = d + 2.0 * (e2 * e2)


@kernel
def mekf_propagate(q, b, P, omega_hat, z, dt, sv2, su2, work):
    """MEKF.propagate: omega_hat = z - b, q by the zeroth-order-hold transition, and
    P <- Phi P Phi^T + Qd (symmetrised). work: (2, 6, 6), Phi and T (nine arguments, not ten:
    docs/hotpath.md)."""
    Phi = work[0]
    T = work[1]
    w0 = z[0] - b[0]
    w1 = z[1] - b[1]
    w2 = z[2] - b[2]
    omega_hat[0] = w0
    omega_hat[1] = w1
    omega_hat[2] = w2
    wn = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    # quaternion: q_{k+1} = Omega(psi) q_k
    if wn > 1e-15:
        c = math.cos(0.5 * wn * dt)
        sh = math.sin(0.5 * wn * dt)
        p0 = sh * w0 / wn
        p1 = sh * w1 / wn
        p2 = sh * w2 / wn
    else:
        c = 1.0
        h = 0.5 * dt
        p0 = h * w0
        p1 = h * w1
        p2 = h * w2
    a0 = q[0]
    a1 = q[1]
    a2 = q[2]
    a3 = q[3]
    n0 = c * a0 + p2 * a1 - p1 * a2 + p0 * a3
    n1 = -p2 * a0 + c * a1 + p0 * a2 + p1 * a3
    n2 = p1 * a0 - p0 * a1 + c * a2 + p2 * a3
    n3 = -p0 * a0 - p1 * a1 - p2 * a2 + c * a3
    nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    q[0] = n0 / nn
    q[1] = n1 / nn
    q[2] = n2 / nn
    q[3] = n3 / nn
    # covariance: W = [w x] in T[:3, :3], W^2 in T[:3, 3:] (T is free until Phi P below)
    skew_into(T, w0, w1, w2)
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += T[i, k] * T[k, j]
            T[i, 3 + j] = acc
    for i in range(6):
        for j in range(6):
            Phi[i, j] = 1.0 if i == j else 0.0
    if wn * dt > 1e-6:
        s = math.sin(wn * dt)
        co = math.cos(wn * dt)
        wn2 = wn ** 2
        wn3 = wn ** 3
        for i in range(3):
            for j in range(3):
                W = T[i, j]
                W2 = T[i, 3 + j]
                d = 1.0 if i == j else 0.0
                Phi[i, j] = d - W * s / wn + W2 * (1.0 - co) / wn2
                Phi[i, 3 + j] = W * (1.0 - co) / wn2 - d * dt - W2 * (wn * dt - s) / wn3
    else:
        dt3 = dt ** 3
        for i in range(3):
            for j in range(3):
                W = T[i, j]
                W2 = T[i, 3 + j]
                d = 1.0 if i == j else 0.0
                Phi[i, j] = d - W * dt + 0.5 * W2 * dt * dt
                Phi[i, 3 + j] = -d * dt + 0.5 * W * dt * dt - W2 * dt3 / 6.0
    # T = Phi P, then P = T Phi^T + Qd, symmetrised
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += Phi[i, k] * P[k, j]
            T[i, j] = acc
    q11 = sv2 * dt + su2 * dt ** 3 / 3.0
    q12 = -0.5 * su2 * dt * dt
    q22 = su2 * dt
    for i in range(6):
        for j in range(i, 6):
            vij = 0.0
            vji = 0.0
            for k in range(6):
                vij += T[i, k] * Phi[j, k]
                vji += T[j, k] * Phi[i, k]
            if i == j or j == i + 3:
                qv = q11 if j < 3 else (q22 if i >= 3 else q12)
                vij += qv
                vji += qv
            v = 0.5 * (vij + vji)
            P[i, j] = v
            P[j, i] = v


@kernel
def mekf_reset_attitude(q, d0, d1, d2):
    """q <- normalise(q + 1/2 Xi(q) dtheta), Xi = [[q4 I + [e x]], [-e^T]]."""
    e0 = q[0]
    e1 = q[1]
    e2 = q[2]
    q4 = q[3]
    n0 = e0 + ((0.5 * q4) * d0 + (0.5 * -e2) * d1 + (0.5 * e1) * d2)
    n1 = e1 + ((0.5 * e2) * d0 + (0.5 * q4) * d1 + (0.5 * -e0) * d2)
    n2 = e2 + ((0.5 * -e1) * d0 + (0.5 * e0) * d1 + (0.5 * q4) * d2)
    n3 = q4 + ((0.5 * -e0) * d0 + (0.5 * -e1) * d1 + (0.5 * -e2) * d2)
    nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    q[0] = n0 / nn
    q[1] = n1 / nn
    q[2] = n2 / nn
    q[3] = n3 / nn


@kernel
def mekf_update_vector(q, b, P, b_meas, r_N, sigma, sigma_per_r, gate, res, A, H, S, PHt, K, IKH, T):
    """MEKF.update_vector (sequential update with one unit-vector measurement, then the reset).

    Returns the normalised innovation squared nis = res^T S^-1 res (S = H P H^T + R); when it
    is above ``gate`` the measurement is rejected: the state and P are left as they were (the
    ground's filter passes gate = inf: every measurement is used).

    The measurement noise is s = sigma + sigma_per_r / |r_N| rad (the magnetometer's nT noise
    over the model field's magnitude, or a fixed angle). Writes the residual b - A r into res.
    Work arrays: A, H (the attitude block of H), S (its inverse): 3x3; PHt, K: 6x3; IKH, T: 6x6.
    """
    bn = math.sqrt(b_meas[0] * b_meas[0] + b_meas[1] * b_meas[1] + b_meas[2] * b_meas[2])
    rn = math.sqrt(r_N[0] * r_N[0] + r_N[1] * r_N[1] + r_N[2] * r_N[2])
    sig = sigma + sigma_per_r / rn
    var = sig ** 2                                # R = var I
    quat_to_dcm_into(q, A)
    r0 = r_N[0] / rn
    r1 = r_N[1] / rn
    r2 = r_N[2] / rn
    h0 = A[0, 0] * r0 + A[0, 1] * r1 + A[0, 2] * r2
    h1 = A[1, 0] * r0 + A[1, 1] * r1 + A[1, 2] * r2
    h2 = A[2, 0] * r0 + A[2, 1] * r1 + A[2, 2] * r2
    res[0] = b_meas[0] / bn - h0
    res[1] = b_meas[1] / bn - h1
    res[2] = b_meas[2] / bn - h2
    # H = [[b_hat x], 0]
    skew_into(H, h0, h1, h2)
    # P H^T (6x3) and S = H P H^T + R
    for i in range(6):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += P[i, k] * H[j, k]
            PHt[i, j] = acc
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += PHt[k, i] * H[j, k]
            S[i, j] = acc + (var if i == j else 0.0)
    # S^-1 by cofactors (S is symmetric positive definite)
    c00 = S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1]
    c01 = S[1, 2] * S[2, 0] - S[1, 0] * S[2, 2]
    c02 = S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0]
    c10 = S[0, 2] * S[2, 1] - S[0, 1] * S[2, 2]
    c11 = S[0, 0] * S[2, 2] - S[0, 2] * S[2, 0]
    c12 = S[0, 1] * S[2, 0] - S[0, 0] * S[2, 1]
    c20 = S[0, 1] * S[1, 2] - S[0, 2] * S[1, 1]
    c21 = S[0, 2] * S[1, 0] - S[0, 0] * S[1, 2]
    c22 = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    det = S[0, 0] * c00 + S[0, 1] * c01 + S[0, 2] * c02
    S[0, 0] = c00 / det
    S[0, 1] = c10 / det
    S[0, 2] = c20 / det
    S[1, 0] = c01 / det
    S[1, 1] = c11 / det
    S[1, 2] = c21 / det
    S[2, 0] = c02 / det
    S[2, 1] = c12 / det
    S[2, 2] = c22 / det
    nis = 0.0
    for i in range(3):
        for j in range(3):
            nis += res[i] * S[i, j] * res[j]
    if nis > gate:
        return nis
    # K = P H^T S^-1, dx = K res, I - K H
    for i in range(6):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += PHt[i, k] * S[k, j]
            K[i, j] = acc
    for i in range(6):
        for j in range(6):
            acc = 0.0
            if j < 3:
                for k in range(3):
                    acc += K[i, k] * H[k, j]
            IKH[i, j] = (1.0 if i == j else 0.0) - acc
    # Joseph form: P = (I - K H) P (I - K H)^T + K R K^T, symmetrised
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += IKH[i, k] * P[k, j]
            T[i, j] = acc
    for i in range(6):
        for j in range(i, 6):
            vij = 0.0
            vji = 0.0
            for k in range(6):
                vij += T[i, k] * IKH[j, k]
                vji += T[j, k] * IKH[i, k]
            kij = 0.0
            kji = 0.0
            for k in range(3):
                kij += K[i, k] * var * K[j, k]
                kji += K[j, k] * var * K[i, k]
            v = 0.5 * ((vij + kij) + (vji + kji))
            P[i, j] = v
            P[j, i] = v
    # reset: q <- normalise(q + 1/2 Xi(q) dtheta), b <- b + db
    d0 = K[0, 0] * res[0] + K[0, 1] * res[1] + K[0, 2] * res[2]
    d1 = K[1, 0] * res[0] + K[1, 1] * res[1] + K[1, 2] * res[2]
    d2 = K[2, 0] * res[0] + K[2, 1] * res[1] + K[2, 2] * res[2]
    for i in range(3):
        b[i] += K[3 + i, 0] * res[0] + K[3 + i, 1] * res[1] + K[3 + i, 2] * res[2]
    mekf_reset_attitude(q, d0, d1, d2)
    return nis




@kernel
def quat_to_mrp_into(q, sigma_out):
    """sigma_out = the short-set MRP of q (q -> -q when q4 < 0)."""
    if q[3] < 0.0:
        for i in range(3):
            sigma_out[i] = -q[i] / (1.0 - q[3])
    else:
        for i in range(3):
            sigma_out[i] = q[i] / (1.0 + q[3])


@kernel
def dcm_to_quat_into(A, q):
    """q (q4 >= 0) of A = A(q) by Shepperd's method (as ground/mekf.py's dcm_to_quat)."""
    tr = A[0, 0] + A[1, 1] + A[2, 2]
    i = 3
    best = tr
    for j in range(3):
        if A[j, j] > best:
            best = A[j, j]
            i = j
    if i == 3:
        q4 = 0.5 * math.sqrt(1.0 + tr)
        q[0] = (A[1, 2] - A[2, 1]) / (4.0 * q4)
        q[1] = (A[2, 0] - A[0, 2]) / (4.0 * q4)
        q[2] = (A[0, 1] - A[1, 0]) / (4.0 * q4)
        q[3] = q4
    else:
        j = (i + 1) % 3
        k = (i + 2) % 3
        qi = 0.5 * math.sqrt(1.0 + 2.0 * A[i, i] - tr)
        q[i] = qi
        q[j] = (A[i, j] + A[j, i]) / (4.0 * qi)
        q[k] = (A[i, k] + A[k, i]) / (4.0 * qi)
        q[3] = (A[j, k] - A[k, j]) / (4.0 * qi)
    if q[3] < 0.0:
        for m in range(4):
            q[m] = -q[m]
    nn = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for m in range(4):
        q[m] = q[m] / nn


@kernel(inline="always")
def _triad_frame(u, v, F):
    """F's columns: unit(u), unit(u x v), their cross product. Returns |u x v| / (|u| |v|)."""
    un = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    vn = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    a0 = u[0] / un
    a1 = u[1] / un
    a2 = u[2] / un
    c0 = (a1 * v[2] - a2 * v[1]) / vn
    c1 = (a2 * v[0] - a0 * v[2]) / vn
    c2 = (a0 * v[1] - a1 * v[0]) / vn
    cn = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    if cn < 1e-12:
        return 0.0
    c0 /= cn
    c1 /= cn
    c2 /= cn
    F[0, 0] = a0
    F[1, 0] = a1
    F[2, 0] = a2
    F[0, 1] = c0
    F[1, 1] = c1
    F[2, 1] = c2
    F[0, 2] = a1 * c2 - a2 * c1
    F[1, 2] = a2 * c0 - a0 * c2
    F[2, 2] = a0 * c1 - a1 * c0
    return cn


@kernel
def triad_into(b1, r1, b2, r2, Fb, Fr, A, q):
    """TRIAD: q of the C_BN with b1 = A r1 exactly and b2 = A r2 as nearly as the angle between
    the pair allows (b1, r1: the more accurate sensor). Fb, Fr, A: 3x3 work arrays. Returns the
    sine of the smaller of the two pairs' angles (0: a pair is parallel, q untouched)."""
    sb = _triad_frame(b1, b2, Fb)
    sr = _triad_frame(r1, r2, Fr)
    if sb == 0.0 or sr == 0.0:
        return 0.0
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += Fb[i, k] * Fr[j, k]
            A[i, j] = acc
    dcm_to_quat_into(A, q)
    return sb if sb < sr else sr


# ---- the filter ---------------------------------------------------------------------------

def _f64(v) -> np.ndarray:
    """v as a float64 array (itself when it is one already)."""
    return np.asarray(v, dtype=np.float64)


class MEKF:
    """The filter's state (q, b, P, omega_hat) and the kernels' work arrays, written in place.

    ``propagate`` / ``update_vector`` are conveniences for set-up code and tests (``update_vector``
    allocates its residual); the hot paths call the kernels on these arrays directly."""

    def __init__(self, gyro_arw: float, gyro_rrw: float, q0=None, bias0=None,
                 att_sigma0_rad: float = math.radians(2.0), bias_sigma0_rad_s: float = 1e-3):
        self.sv2 = float(gyro_arw) ** 2
        self.su2 = float(gyro_rrw) ** 2
        # the state, written in place by the kernels
        self.q = np.array([0.0, 0.0, 0.0, 1.0]) if q0 is None else np.asarray(q0, float) / np.linalg.norm(q0)
        self.b = np.zeros(3) if bias0 is None else np.array(bias0, dtype=float)
        self.P = np.diag([att_sigma0_rad ** 2] * 3 + [bias_sigma0_rad_s ** 2] * 3)
        self.omega_hat = np.zeros(3)
        self.updates = 0
        self.propagations = 0
        # work arrays of the kernels
        self._A = np.zeros((3, 3))
        self._H = np.zeros((3, 3))
        self._S = np.zeros((3, 3))
        self._PHt = np.zeros((6, 3))
        self._K = np.zeros((6, 3))
        self._work = np.zeros((2, 6, 6))
        self._M = self._work[0]                    # Phi (propagate), I - K H (update)
        self._T = self._work[1]

    # -- properties ---------------------------------------------------------------------
    @property
    def A(self) -> np.ndarray:
        A = np.empty((3, 3))
        quat_to_dcm_into(self.q, A)
        return A

    @property
    def sigma_BN(self) -> np.ndarray:
        s = np.empty(3)
        quat_to_mrp_into(self.q, s)
        return s

    @property
    def omega_BN_B(self) -> np.ndarray:
        return self.omega_hat.copy()

    @property
    def bias_rad_s(self) -> np.ndarray:
        return self.b.copy()

    # -- filter -------------------------------------------------------------------------
    def propagate(self, omega_meas_B, dt: float) -> None:
        mekf_propagate(self.q, self.b, self.P, self.omega_hat, _f64(omega_meas_B), float(dt),
                       self.sv2, self.su2, self._work)
        self.propagations += 1

    def update_vector(self, b_meas_B, r_N, sigma_rad: float) -> np.ndarray:
        """One unit-vector measurement (both arguments normalised here); returns the residual."""
        res = np.empty(3)
        self._update(_f64(b_meas_B), _f64(r_N), float(sigma_rad), 0.0, res)
        return res

    def _update(self, b_meas_B, r_N, sigma_rad: float, sigma_per_r: float, res,
                gate: float = math.inf) -> float:
        """update_vector with the noise sigma_rad + sigma_per_r / |r_N| and the residual into res
        (float64 arrays expected); returns the normalised innovation squared (above ``gate``:
        rejected, nothing changed)."""
        nis = mekf_update_vector(self.q, self.b, self.P, b_meas_B, r_N, sigma_rad, sigma_per_r, gate, res,
                                 self._A, self._H, self._S, self._PHt, self._K, self._M, self._T)
        if nis <= gate:
            self.updates += 1
        return nis

    def _reset(self, dx) -> None:
        dx = _f64(dx)
        mekf_reset_attitude(self.q, float(dx[0]), float(dx[1]), float(dx[2]))
        self.b += dx[3:]
