"""Multiplicative extended Kalman filter (Lefferts, Markley, Shuster 1982), docs/design.md §5.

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

The filter's arithmetic runs in compiled kernels (``@kernel``, flightsw/kernels.py), which
live in flightsw/estimation/mekf.py with the :class:`MEKF` object (the flight's attitude task
uses the same ones); this module keeps the sensors-and-filter loop of the ground, the numpy
reference helpers and the comparison with the truth (``mekf_outputs``). Explicit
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
# the filter's kernels and its state object live on the flight side (the flight's attitude task
# runs the same filter); re-exported here for the ground's code and tests
from flightsw.estimation.mekf import (MEKF, _f64, mekf_propagate, mekf_reset_attitude,  # noqa: F401
                                      mekf_update_vector, quat_to_dcm_into, skew_into)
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


# ---- the ground's estimator ----------------------------------------------------------------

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
