"""Multiplicative extended Kalman filter (Lefferts, Markley, Shuster 1982), DESIGN section 5.

State: the attitude quaternion q of B relative to N (vector part first, scalar last; the
attitude matrix A(q) = (q4^2 - |e|^2) I + 2 e e^T - 2 q4 [e x] is C_BN) and the gyro bias b.
Error state (6): the small rotation dtheta with A_true = (I - [dtheta x]) A_est, and db.

- propagate(omega_meas, dt): omega_hat = omega_meas - b_hat, quaternion by the exact
  zeroth-order-hold transition, covariance P <- Phi P Phi^T + Qd with the closed-form Phi of
  the attitude/bias model and the discrete Farrenkopf process noise
  Qd = [[sv^2 dt + su^2 dt^3 / 3, -su^2 dt^2 / 2], [-su^2 dt^2 / 2, su^2 dt]] (x I3).
- update_vector(b_meas, r_N, sigma): one unit-vector measurement b = A r + v, v ~ N(0, s^2 I);
  H = [[(A r) x], 0], Joseph-form covariance update; then the reset: the attitude error is
  folded into q (q <- normalise(q + 1/2 Xi(q) dtheta)), db into b_hat, and the error state
  returns to zero. Measurements are processed one at a time (sequential updates).

Outputs: ``omega_BN_B`` (bias-corrected rate of the latest gyro reading), ``sigma_BN`` (MRP
of the estimate, short set), ``bias_rad_s``, ``P`` (6 x 6).

The filter's arithmetic runs in compiled kernels (``@kernel``, flightsw/kernels.py): explicit
loops over the 6 x 6 / 6 x 3 / 3 x 3 arrays, the 3 x 3 innovation covariance inverted in closed
form (cofactors), no BLAS or LAPACK (scipy is not a runtime dependency). The state arrays ``q``,
``b``, ``P``, ``omega_hat`` are written in place; the work arrays are preallocated. The module's
numpy helpers (``quat_to_dcm``, ``attitude_error``, ...) are the reference the kernels follow
term for term (the numbers agree to rounding, tests/ground/test_mekf.py); they are kept for
set-up code and tests. With ``NUMBA_DISABLE_JIT=1`` the kernels run as plain Python.
"""
from __future__ import annotations

import math

import numpy as np

from flightsw.control.mrp import mrp_C_into
from flightsw.kernels import kernel

# ---- numpy helpers (set-up code, tests; the reference of the kernels below) -------------------

I3 = np.eye(3)


def skew(v) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def quat_to_dcm(q) -> np.ndarray:
    """A(q) (= C_BN) for q = [e1, e2, e3, q4]."""
    e = np.asarray(q[:3])
    q4 = q[3]
    return (q4 * q4 - e @ e) * I3 + 2.0 * np.outer(e, e) - 2.0 * q4 * skew(e)


def quat_to_mrp(q) -> np.ndarray:
    """MRP sigma = e / (1 + q4) on the short set (|sigma| <= 1)."""
    q = np.asarray(q, dtype=float)
    if q[3] < 0.0:
        q = -q
    return q[:3] / (1.0 + q[3])


def mrp_to_quat(s) -> np.ndarray:
    s = np.asarray(s, dtype=float)
    ss = s @ s
    return np.concatenate([2.0 * s, [1.0 - ss]]) / (1.0 + ss)


def dcm_to_quat(A) -> np.ndarray:
    """Shepperd's method, for A = A(q) above (q4 >= 0)."""
    tr = np.trace(A)
    d = np.array([A[0, 0], A[1, 1], A[2, 2], tr])
    i = int(np.argmax(d))
    if i == 3:
        q4 = 0.5 * math.sqrt(1.0 + tr)
        e = np.array([A[1, 2] - A[2, 1], A[2, 0] - A[0, 2], A[0, 1] - A[1, 0]]) / (4.0 * q4)
        q = np.concatenate([e, [q4]])
    else:
        j, k = (i + 1) % 3, (i + 2) % 3
        qi = 0.5 * math.sqrt(1.0 + 2.0 * A[i, i] - tr)
        q = np.zeros(4)
        q[i] = qi
        q[j] = (A[i, j] + A[j, i]) / (4.0 * qi)
        q[k] = (A[i, k] + A[k, i]) / (4.0 * qi)
        q[3] = (A[j, k] - A[k, j]) / (4.0 * qi)
    if q[3] < 0:
        q = -q
    return q / np.linalg.norm(q)


def attitude_error(A_true, A_est) -> np.ndarray:
    """dtheta with A_true = (I - [dtheta x]) A_est (small-angle, from the skew part)."""
    E = A_true @ A_est.T
    return 0.5 * np.array([E[1, 2] - E[2, 1], E[2, 0] - E[0, 2], E[0, 1] - E[1, 0]])


# ---- kernels (the filter's arithmetic; explicit loops, results in the caller's arrays) --------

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
def mekf_propagate(q, b, P, omega_hat, z, dt, sv2, su2, Phi, T):
    """MEKF.propagate: omega_hat = z - b, q by the zeroth-order-hold transition, and
    P <- Phi P Phi^T + Qd (symmetrised). Phi, T: 6x6 work arrays."""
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
def mekf_update_vector(q, b, P, b_meas, r_N, sigma, sigma_per_r, res, A, H, S, PHt, K, IKH, T):
    """MEKF.update_vector (sequential update with one unit-vector measurement, then the reset).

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


@kernel
def mekf_outputs(q, b, P, z, have_z, A_true, bias_true, A, omega_out, sigma_out, out):
    """The estimate and its comparison with the truth, as SensorsAndMekf.update reports them.

    omega_out = z - b (if have_z), sigma_out = the short-set MRP of q; out[0:3] = the attitude
    error dtheta (attitude_error(A_true, A(q))), out[3:6] = sqrt(diag P_att), out[6:9] =
    bias_true - b. Returns |dtheta|. A: 3x3 work array (A(q)).
    """
    if have_z:
        for i in range(3):
            omega_out[i] = z[i] - b[i]
    if q[3] < 0.0:                                # short set: q -> -q
        for i in range(3):
            sigma_out[i] = -q[i] / (1.0 - q[3])
    else:
        for i in range(3):
            sigma_out[i] = q[i] / (1.0 + q[3])
    quat_to_dcm_into(q, A)
    # E = A_true A^T, only its skew part: E[i, j] = A_true[i, :] . A[j, :]
    e12 = A_true[1, 0] * A[2, 0] + A_true[1, 1] * A[2, 1] + A_true[1, 2] * A[2, 2]
    e21 = A_true[2, 0] * A[1, 0] + A_true[2, 1] * A[1, 1] + A_true[2, 2] * A[1, 2]
    e20 = A_true[2, 0] * A[0, 0] + A_true[2, 1] * A[0, 1] + A_true[2, 2] * A[0, 2]
    e02 = A_true[0, 0] * A[2, 0] + A_true[0, 1] * A[2, 1] + A_true[0, 2] * A[2, 2]
    e01 = A_true[0, 0] * A[1, 0] + A_true[0, 1] * A[1, 1] + A_true[0, 2] * A[1, 2]
    e10 = A_true[1, 0] * A[0, 0] + A_true[1, 1] * A[0, 1] + A_true[1, 2] * A[0, 2]
    out[0] = 0.5 * (e12 - e21)
    out[1] = 0.5 * (e20 - e02)
    out[2] = 0.5 * (e01 - e10)
    for i in range(3):
        out[3 + i] = math.sqrt(P[i, i])
        out[6 + i] = bias_true[i] - b[i]
    return math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])


# ---- the filter ---------------------------------------------------------------------------

def _f64(v) -> np.ndarray:
    """v as a float64 array (itself when it is one already)."""
    return np.asarray(v, dtype=np.float64)


class MEKF:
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
        self._M = np.zeros((6, 6))                 # Phi (propagate), I - K H (update)
        self._T = np.zeros((6, 6))

    # -- properties ---------------------------------------------------------------------
    @property
    def A(self) -> np.ndarray:
        A = np.empty((3, 3))
        quat_to_dcm_into(self.q, A)
        return A

    @property
    def sigma_BN(self) -> np.ndarray:
        return quat_to_mrp(self.q)

    @property
    def omega_BN_B(self) -> np.ndarray:
        return self.omega_hat.copy()

    @property
    def bias_rad_s(self) -> np.ndarray:
        return self.b.copy()

    # -- filter -------------------------------------------------------------------------
    def propagate(self, omega_meas_B, dt: float) -> None:
        mekf_propagate(self.q, self.b, self.P, self.omega_hat, _f64(omega_meas_B), float(dt),
                       self.sv2, self.su2, self._M, self._T)
        self.propagations += 1

    def update_vector(self, b_meas_B, r_N, sigma_rad: float) -> np.ndarray:
        """One unit-vector measurement (both arguments normalised here); returns the residual."""
        res = np.empty(3)
        self._update(_f64(b_meas_B), _f64(r_N), float(sigma_rad), 0.0, res)
        return res

    def _update(self, b_meas_B, r_N, sigma_rad: float, sigma_per_r: float, res) -> None:
        """update_vector with the noise sigma_rad + sigma_per_r / |r_N| and the residual into res
        (float64 arrays expected)."""
        mekf_update_vector(self.q, self.b, self.P, b_meas_B, r_N, sigma_rad, sigma_per_r, res,
                           self._A, self._H, self._S, self._PHt, self._K, self._M, self._T)
        self.updates += 1

    def _reset(self, dx) -> None:
        dx = _f64(dx)
        mekf_reset_attitude(self.q, float(dx[0]), float(dx[1]), float(dx[2]))
        self.b += dx[3:]


class SensorsAndMekf:
    """Truth -> sensors (gyro 10 Hz, magnetometer 2 Hz, sun 2 Hz) -> MEKF -> estimate.

    ``update(t_s, x, r_N)`` with the truth state x (x[0:3] omega_BN_B, x[3:6] sigma_BN) and the
    position r_N (m), called at the ground's step (e.g. the 10 Hz control period). Each call
    propagates the filter from the previous call with the previous gyro reading (zero-order
    hold), applies the vector measurements due at t (sequential updates), then takes the
    gyro reading due at t. Afterwards ``omega_BN_B`` (latest reading minus the estimated bias)
    and ``sigma_BN`` (short-set MRP) are the estimate sent to the flight software (both
    written in place); ``attitude_error_rad`` / ``att_sigma_rad`` / ``bias_error_rad_s``
    (and ``last_error``, the error vector) compare it with the truth (new arrays each call).

    Sensor and environment settings come from ``sc.sensors`` / ``sc.environment`` when the
    scenario has them (SensorConfig / EnvironmentConfig), else the defaults; ``seed`` seeds
    the sensor noise and the initial estimation error (drawn from the initial covariance).
    """

    name = "mekf"

    def __init__(self, sc=None, seed: int = 0, dt_s: float = 0.1, sensor_cfg=None, env_cfg=None,
                 att_sigma0_rad: float = math.radians(1.0)):
        from dataclasses import replace

        from ground.environment import Environment, EnvironmentConfig
        from ground.sensors import SensorConfig, SensorSuite
        scfg = sensor_cfg or getattr(sc, "sensors", None) or SensorConfig()
        scfg = replace(scfg, seed=int(seed))
        ecfg = env_cfg or getattr(sc, "environment", None) or EnvironmentConfig()
        self.sensors = SensorSuite(scfg, Environment(ecfg))
        self.cfg = scfg
        self.dt_s = float(dt_s)
        self._rng = np.random.default_rng(10_000 + int(seed))
        self.att_sigma0_rad = float(att_sigma0_rad)
        self.filter: MEKF | None = None
        self._z = None
        self._t_prop = None
        self.omega_BN_B = np.zeros(3)
        self.sigma_BN = np.zeros(3)
        self.attitude_error_rad = 0.0
        self.att_sigma_rad = np.zeros(3)
        self.bias_error_rad_s = np.zeros(3)
        self._mag_noise_nT = max(self.cfg.mag_noise_nT, 1e-3)
        self._sun_noise_rad = max(self.cfg.sun_noise_rad, 1e-9)
        self._A_true = np.zeros((3, 3))
        self._res = np.zeros(3)
        self._out = np.zeros(9)                   # error vector, att sigma, bias error

    def update(self, t_s: float, x, r_N) -> None:
        x = np.asarray(x, dtype=float)
        omega_true = x[0:3]
        A_true = self._A_true                     # C_BN of the truth; the sensors only read it
        mrp_C_into(x[3:6], A_true)
        s = self.sensors
        if self.filter is None:
            d0 = self._rng.normal(0.0, self.att_sigma0_rad, 3)
            self.filter = MEKF(self.cfg.gyro_arw, self.cfg.gyro_rrw,
                               q0=dcm_to_quat((I3 - skew(d0)) @ A_true),
                               att_sigma0_rad=self.att_sigma0_rad,
                               bias_sigma0_rad_s=max(self.cfg.gyro_bias0_sigma_rad_s, 1e-9))
            self._t_prop = t_s
        f = self.filter
        if self._z is not None and t_s > self._t_prop:
            f.propagate(self._z, t_s - self._t_prop)
            self._t_prop = t_s
        if s.due("mag", t_s):
            Bm, BN = s.mag.measure(t_s, A_true, r_N)
            f._update(_f64(Bm), _f64(BN), 0.0, self._mag_noise_nT, self._res)   # nT / |B_N|
        if s.due("sun", t_s):
            u = s.sun.measure(A_true, r_N)
            if u is not None:
                f._update(_f64(u), s.env.sun_N, self._sun_noise_rad, 0.0, self._res)
        if s.due("gyro", t_s):
            self._z = _f64(s.gyro.measure(omega_true))
        z = self._z
        o = self._out
        self.attitude_error_rad = mekf_outputs(f.q, f.b, f.P, f.omega_hat if z is None else z,
                                               z is not None, A_true, s.gyro.bias_rad_s, f._A,
                                               self.omega_BN_B, self.sigma_BN, o)
        o = o.copy()                              # the three comparisons: new arrays, as before
        self.last_error = o[0:3]
        self.att_sigma_rad = o[3:6]
        self.bias_error_rad_s = o[6:9]
