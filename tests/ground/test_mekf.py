"""MEKF: conventions against independent references, then consistency (NEES, 3-sigma bounds)
and bias convergence over a few hundred seconds with the paper's sensor rates."""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from flightsw.control import mrp
from ground.environment import Environment
from ground.mekf import (MEKF, SensorsAndMekf, attitude_error, dcm_to_quat, mrp_to_quat, quat_to_dcm,
                         quat_to_mrp, skew)
from ground.orbit import OrbitConfig, orbit_rv
from ground.sensors import SensorConfig, SensorSuite


def _rand_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def test_quaternion_mrp_dcm_conventions_agree_with_flight_mrp():
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = _rand_quat(rng)
        s = quat_to_mrp(q)
        assert np.linalg.norm(s) <= 1.0 + 1e-12
        np.testing.assert_allclose(mrp.C(s), quat_to_dcm(q), atol=1e-12)   # flightsw's MRP -> DCM
        np.testing.assert_allclose(quat_to_dcm(mrp_to_quat(s)), quat_to_dcm(q), atol=1e-12)
        np.testing.assert_allclose(quat_to_dcm(dcm_to_quat(quat_to_dcm(q))), quat_to_dcm(q), atol=1e-12)


def test_propagation_matches_matrix_exponential():
    """A_dot = -[w x] A  =>  A(T) = expm(-[w x] T) A(0) for constant body rate."""
    rng = np.random.default_rng(1)
    q0 = _rand_quat(rng)
    w = np.array([0.02, -0.05, 0.03])
    f = MEKF(1e-6, 1e-8, q0=q0)
    for _ in range(200):
        f.propagate(w, 0.1)
    np.testing.assert_allclose(f.A, expm(-skew(w) * 20.0) @ quat_to_dcm(q0), atol=1e-12)
    np.testing.assert_allclose(f.omega_BN_B, w)


def test_reset_applies_the_error_rotation():
    rng = np.random.default_rng(2)
    f = MEKF(1e-6, 1e-8, q0=_rand_quat(rng))
    A0 = f.A
    d = np.array([2e-4, -1e-4, 3e-4])
    f._reset(np.concatenate([d, np.zeros(3)]))
    np.testing.assert_allclose(f.A, (np.eye(3) - skew(d)) @ A0, atol=1e-7)
    np.testing.assert_allclose(attitude_error((np.eye(3) - skew(d)) @ A0, A0), d, atol=1e-12)


def _rodrigues(w, h):
    """exp(-[w x] h)."""
    n = np.linalg.norm(w)
    W = skew(w)
    th = n * h
    if n < 1e-15:
        return np.eye(3)
    return np.eye(3) - math.sin(th) / n * W + (1 - math.cos(th)) / n ** 2 * W @ W


def run_filter(T_s: float, seed: int, scfg: SensorConfig | None = None):
    """Truth (rates varying slowly, circular orbit), sensors at 10/2/2 Hz, the MEKF."""
    rng = np.random.default_rng(100 + seed)
    scfg = scfg or SensorConfig(seed=seed)
    sens = SensorSuite(scfg, Environment())
    el = OrbitConfig().elements()
    r_N, v_N = np.zeros(3), np.zeros(3)
    A = quat_to_dcm(_rand_quat(rng))
    att0 = math.radians(1.0)
    dth0 = rng.normal(0.0, att0, 3)
    f = MEKF(scfg.gyro_arw, scfg.gyro_rrw, q0=dcm_to_quat((np.eye(3) - skew(dth0)) @ A),
             att_sigma0_rad=att0, bias_sigma0_rad_s=scfg.gyro_bias0_sigma_rad_s)
    w0 = np.array([0.0017, 0.0087, 0.0017])
    ph = rng.uniform(0, 2 * math.pi, 3)

    def omega(t):
        return w0 + 2e-3 * np.sin(0.01 * t + ph)
    dt = 1.0 / scfg.gyro_rate_hz
    n = int(round(T_s / dt))
    err = np.zeros((n, 3)); sig = np.zeros((n, 3)); nees = np.zeros(n)
    berr = np.zeros((n, 3)); bsig = np.zeros((n, 3))
    b_err0 = np.linalg.norm(f.b - sens.gyro.bias_rad_s)
    for k in range(n):
        t = k * dt
        orbit_rv(t, el, r_N, v_N)
        if sens.due("mag", t):
            Bm, BN = sens.mag.measure(t, A, r_N)
            f.update_vector(Bm, BN, scfg.mag_noise_nT / np.linalg.norm(BN))
        if sens.due("sun", t):
            s = sens.sun.measure(A, r_N)
            if s is not None:
                f.update_vector(s, sens.env.sun_N, scfg.sun_noise_rad)
        e = attitude_error(A, f.A)
        Pa = f.P[:3, :3]
        err[k] = e
        sig[k] = np.sqrt(np.diag(Pa))
        nees[k] = e @ np.linalg.solve(Pa, e)
        berr[k] = sens.gyro.bias_rad_s - f.b
        bsig[k] = np.sqrt(np.diag(f.P[3:, 3:]))
        sens.due("gyro", t)
        z = sens.gyro.measure(omega(t))
        f.propagate(z, dt)
        for j in range(10):                            # truth: 10 substeps, midpoint rate
            A = _rodrigues(omega(t + (j + 0.5) * dt / 10), dt / 10) @ A
    return dict(err=err, sig=sig, nees=nees, berr=berr, bsig=bsig, b_err0=b_err0, f=f)


def test_mekf_consistency_nees_and_three_sigma():
    T = 300.0
    res = [run_filter(T, seed) for seed in range(12)]
    inside = np.concatenate([(np.abs(r["err"]) <= 3 * r["sig"]).ravel() for r in res])
    frac = inside.mean()
    nees = np.concatenate([r["nees"] for r in res])
    print(f"3-sigma fraction {frac:.4f}, mean attitude NEES {nees.mean():.3f}, "
          f"per run {[round(float(r['nees'].mean()), 3) for r in res]}")
    assert frac >= 0.99                           # 99.7 % for a Gaussian; samples are correlated
    # chi-square with 3 dof: mean 3. The attitude error is correlated over ~100 s, so one run's
    # mean NEES scatters by ~0.75 (measured over 8 runs of 400 s); the mean of 12 runs by ~0.25:
    # +-3 of those. A filter with Q or R off by a factor 2 lands outside.
    assert 2.25 <= nees.mean() <= 3.75
    for r in res:                                 # the covariance shrinks to the sensor level
        assert r["sig"][-1].max() < math.radians(0.1)


def test_gyro_bias_converges():
    r = run_filter(400.0, 7)
    be, bs = r["berr"], r["bsig"]
    print(f"bias error |b - b_hat|: start {r['b_err0']:.3e}, end {np.linalg.norm(be[-1]):.3e} rad/s; "
          f"3 sigma end {3 * bs[-1]}")
    assert np.all(np.abs(be[-1]) <= 3 * bs[-1])
    assert np.linalg.norm(be[-1]) < 0.05 * r["b_err0"]
    # bias NEES over the second half is consistent too
    half = len(be) // 2
    z = (be[half:] / bs[half:]) ** 2
    assert 0.3 <= z.mean() <= 2.0


def test_outputs_rate_and_mrp():
    f = MEKF(1e-5, 1e-7, bias0=[1e-3, 0.0, -1e-3])
    f.propagate([0.011, 0.02, -0.031], 0.1)
    np.testing.assert_allclose(f.omega_BN_B, [0.01, 0.02, -0.03])
    s = f.sigma_BN
    np.testing.assert_allclose(mrp.C(s), f.A, atol=1e-12)


def test_sensors_and_mekf_wrapper_tracks_truth():
    """The estimator the ground runner uses, fed with a truth trajectory at 10 Hz."""
    from ground.mekf import SensorsAndMekf
    est = SensorsAndMekf(None, seed=3, dt_s=0.1)
    rng = np.random.default_rng(4)
    A = quat_to_dcm(_rand_quat(rng))
    el = OrbitConfig().elements()
    r_N, v_N = np.zeros(3), np.zeros(3)
    w0 = np.array([0.0017, 0.0087, 0.0017])
    inside, errs = [], []
    for k in range(2000):
        t = 0.1 * k
        w = w0 + 1e-3 * np.sin(0.02 * t)
        orbit_rv(t, el, r_N, v_N)
        x = np.concatenate([w, quat_to_mrp(dcm_to_quat(A))])
        est.update(t, x, r_N)
        inside.append(np.all(np.abs(est.last_error) <= 3 * est.att_sigma_rad))
        errs.append(est.attitude_error_rad)
        A = _rodrigues(w, 0.1) @ A
        # the rate estimate is the gyro reading minus the estimated bias: close to the truth
    assert np.mean(inside) >= 0.98
    assert np.mean(errs[-500:]) < math.radians(0.05)
    assert np.linalg.norm(est.omega_BN_B - w) < 1e-4
    assert np.linalg.norm(est.bias_error_rad_s) < 2e-5


# ---- the compiled filter against the numpy filter it replaced ------------------------------------
# The reference: ground/mekf.py's numpy implementation as of a133e2a (propagate, update_vector,
# _reset, and the wrapper's update), copied here so the kernels are checked against an
# independent statement of the same math.

def _skew_np(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _dcm_np(q):
    e = np.asarray(q[:3])
    q4 = q[3]
    return (q4 * q4 - e @ e) * np.eye(3) + 2.0 * np.outer(e, e) - 2.0 * q4 * _skew_np(e)


class _NumpyMEKF(MEKF):
    """MEKF with the numpy propagate / update_vector / _reset (new arrays at each step)."""

    def propagate(self, omega_meas_B, dt):
        I3 = np.eye(3)
        w = np.asarray(omega_meas_B, dtype=float) - self.b
        self.omega_hat = w
        wn = float(np.linalg.norm(w))
        if wn > 1e-15:
            c = math.cos(0.5 * wn * dt)
            psi = math.sin(0.5 * wn * dt) * w / wn
        else:
            c = 1.0
            psi = 0.5 * dt * w
        Om = np.empty((4, 4))
        Om[:3, :3] = c * I3 - _skew_np(psi)
        Om[:3, 3] = psi
        Om[3, :3] = -psi
        Om[3, 3] = c
        q = Om @ self.q
        self.q = q / np.linalg.norm(q)
        W = _skew_np(w)
        W2 = W @ W
        if wn * dt > 1e-6:
            s, co = math.sin(wn * dt), math.cos(wn * dt)
            P11 = I3 - W * s / wn + W2 * (1.0 - co) / wn ** 2
            P12 = W * (1.0 - co) / wn ** 2 - I3 * dt - W2 * (wn * dt - s) / wn ** 3
        else:
            P11 = I3 - W * dt + 0.5 * W2 * dt * dt
            P12 = -I3 * dt + 0.5 * W * dt * dt - W2 * dt ** 3 / 6.0
        Phi = np.eye(6)
        Phi[:3, :3] = P11
        Phi[:3, 3:] = P12
        Q = np.zeros((6, 6))
        Q[:3, :3] = (self.sv2 * dt + self.su2 * dt ** 3 / 3.0) * I3
        Q[:3, 3:] = Q[3:, :3] = -0.5 * self.su2 * dt * dt * I3
        Q[3:, 3:] = self.su2 * dt * I3
        P = Phi @ self.P @ Phi.T + Q
        self.P = 0.5 * (P + P.T)
        self.propagations += 1

    def update_vector(self, b_meas_B, r_N, sigma_rad):
        b = np.asarray(b_meas_B, dtype=float)
        b = b / np.linalg.norm(b)
        r = np.asarray(r_N, dtype=float)
        r = r / np.linalg.norm(r)
        bh = _dcm_np(self.q) @ r
        H = np.zeros((3, 6))
        H[:, :3] = _skew_np(bh)
        R = sigma_rad ** 2 * np.eye(3)
        S = H @ self.P @ H.T + R
        K = self.P @ H.T @ np.linalg.inv(S)
        res = b - bh
        dx = K @ res
        IKH = np.eye(6) - K @ H
        P = IKH @ self.P @ IKH.T + K @ R @ K.T
        self.P = 0.5 * (P + P.T)
        self._reset(dx)
        self.updates += 1
        return res

    def _reset(self, dx):
        dth = dx[:3]
        e, q4 = self.q[:3], self.q[3]
        Xi = np.empty((4, 3))
        Xi[:3, :] = q4 * np.eye(3) + _skew_np(e)
        Xi[3, :] = -e
        q = self.q + 0.5 * Xi @ dth
        self.q = q / np.linalg.norm(q)
        self.b = self.b + dx[3:]


def _agreement(new, ref):
    """(max |dq|, max |db|, max |dP_ij| / sqrt(P_ii P_jj)) of two filters (the last one relative
    per element, on the scale of each entry's standard deviations)."""
    dq = np.abs(new.q - ref.q).max()
    db = np.abs(new.b - ref.b).max()
    sd = np.sqrt(np.diag(ref.P))
    dP = (np.abs(new.P - ref.P) / np.outer(sd, sd)).max()
    return dq, db, dP


def test_compiled_filter_equals_the_numpy_filter():
    """2400 steps (240 s at 10 Hz) of a tumbling body (about 1 deg/s, rates varying), gyro / mag /
    sun readings from the sensor models (seeded), fed to the compiled filter and to the numpy
    reference: q, b and P agree at every step (measured, seeds 21 to 26: q within 3e-15, b within
    6e-16, P within 5e-14 relative; the summation order differs, the math is the same)."""
    rng = np.random.default_rng(21)
    scfg = SensorConfig(seed=21)
    sens = SensorSuite(scfg, Environment())
    el = OrbitConfig().elements()
    r_N, v_N = np.zeros(3), np.zeros(3)
    A = quat_to_dcm(_rand_quat(rng))
    q0 = dcm_to_quat((np.eye(3) - skew(rng.normal(0.0, 0.02, 3))) @ A)
    args = dict(q0=q0, att_sigma0_rad=0.02, bias_sigma0_rad_s=scfg.gyro_bias0_sigma_rad_s)
    new = MEKF(scfg.gyro_arw, scfg.gyro_rrw, **args)
    ref = _NumpyMEKF(scfg.gyro_arw, scfg.gyro_rrw, **args)
    w0 = rng.normal(0.0, 0.01, 3)
    ph = rng.uniform(0, 2 * math.pi, 3)
    worst = np.zeros(3)
    dt = 0.1
    for k in range(2400):
        t = k * dt
        w = w0 + 5e-3 * np.sin(0.05 * t + ph)
        orbit_rv(t, el, r_N, v_N)
        if sens.due("mag", t):
            Bm, BN = sens.mag.measure(t, A, r_N)
            sig = scfg.mag_noise_nT / np.linalg.norm(BN)
            np.testing.assert_allclose(new.update_vector(Bm, BN, sig), ref.update_vector(Bm, BN, sig),
                                       rtol=0, atol=1e-12)
        if sens.due("sun", t):
            u = sens.sun.measure(A, r_N)
            if u is not None:
                new.update_vector(u, sens.env.sun_N, scfg.sun_noise_rad)
                ref.update_vector(u, sens.env.sun_N, scfg.sun_noise_rad)
        sens.due("gyro", t)
        z = sens.gyro.measure(w)
        new.propagate(z, dt)
        ref.propagate(z, dt)
        worst = np.maximum(worst, _agreement(new, ref))
        A = _rodrigues(w, dt) @ A
    print(f"max |dq| {worst[0]:.2e}, max |db| {worst[1]:.2e}, max relative |dP| {worst[2]:.2e}")
    assert new.updates == ref.updates >= 900 and new.propagations == ref.propagations == 2400
    assert worst[0] <= 1e-12 and worst[1] <= 1e-12 and worst[2] <= 1e-9
    np.testing.assert_allclose(new.A, _dcm_np(ref.q), rtol=0, atol=1e-12)
    np.testing.assert_allclose(new.omega_BN_B, ref.omega_hat, rtol=0, atol=1e-15)
    np.testing.assert_allclose(new.sigma_BN, quat_to_mrp(ref.q), rtol=0, atol=1e-12)


def test_compiled_propagation_small_and_zero_rate_branches():
    """The small-angle transition (|w| dt <= 1e-6) and the zero-rate quaternion step."""
    rng = np.random.default_rng(22)
    q0 = _rand_quat(rng)
    new = MEKF(1e-5, 1e-7, q0=q0, bias0=[1e-3, -2e-3, 5e-4])
    ref = _NumpyMEKF(1e-5, 1e-7, q0=q0, bias0=[1e-3, -2e-3, 5e-4])
    for z in ([1e-3 + 3e-6, -2e-3, 5e-4 - 4e-6], [1e-3, -2e-3, 5e-4], [0.02, -0.01, 0.03]):
        for _ in range(20):
            new.propagate(z, 0.1)
            ref.propagate(np.array(z), 0.1)
        dq, db, dP = _agreement(new, ref)
        assert dq <= 1e-15 and db == 0.0 and dP <= 1e-12


class _NumpySensorsAndMekf(SensorsAndMekf):
    """The wrapper's update as it was, on the numpy filter."""

    def update(self, t_s, x, r_N):
        x = np.asarray(x, dtype=float)
        omega_true = x[0:3]
        A_true = mrp.C(x[3:6])
        s = self.sensors
        if self.filter is None:
            d0 = self._rng.normal(0.0, self.att_sigma0_rad, 3)
            self.filter = _NumpyMEKF(self.cfg.gyro_arw, self.cfg.gyro_rrw,
                                     q0=dcm_to_quat((np.eye(3) - _skew_np(d0)) @ A_true),
                                     att_sigma0_rad=self.att_sigma0_rad,
                                     bias_sigma0_rad_s=max(self.cfg.gyro_bias0_sigma_rad_s, 1e-9))
            self._t_prop = t_s
        f = self.filter
        if self._z is not None and t_s > self._t_prop:
            f.propagate(self._z, t_s - self._t_prop)
            self._t_prop = t_s
        if s.due("mag", t_s):
            Bm, BN = s.mag.measure(t_s, A_true, r_N)
            f.update_vector(Bm, BN, max(self.cfg.mag_noise_nT, 1e-3) / np.linalg.norm(BN))
        if s.due("sun", t_s):
            u = s.sun.measure(A_true, r_N)
            if u is not None:
                f.update_vector(u, s.env.sun_N, max(self.cfg.sun_noise_rad, 1e-9))
        if s.due("gyro", t_s):
            self._z = s.gyro.measure(omega_true)
        if self._z is not None:
            self.omega_BN_B[:] = self._z - f.b
        self.sigma_BN[:] = quat_to_mrp(f.q)
        e = attitude_error(A_true, _dcm_np(f.q))
        self.attitude_error_rad = float(np.linalg.norm(e))
        self.att_sigma_rad = np.sqrt(np.diag(f.P[:3, :3]))
        self.bias_error_rad_s = s.gyro.bias_rad_s - f.b
        self.last_error = e


def test_sensors_and_mekf_outputs_equal_the_numpy_wrapper():
    """The wrapper's outputs over 2000 steps at 10 Hz (truth rotating, orbit through eclipse
    or not), compiled against the numpy wrapper, with the same seeds; omega_BN_B and sigma_BN
    stay the same arrays (callers hold them)."""
    new = SensorsAndMekf(None, seed=5, dt_s=0.1)
    ref = _NumpySensorsAndMekf(None, seed=5, dt_s=0.1)
    w_out, s_out = new.omega_BN_B, new.sigma_BN
    rng = np.random.default_rng(6)
    A = quat_to_dcm(_rand_quat(rng))
    el = OrbitConfig().elements()
    r_N, v_N = np.zeros(3), np.zeros(3)
    w0 = np.array([0.0017, 0.0087, 0.0017])
    worst = 0.0
    for k in range(2000):
        t = 0.1 * k
        w = w0 + 1e-3 * np.sin(0.02 * t)
        orbit_rv(t, el, r_N, v_N)
        x = np.concatenate([w, quat_to_mrp(dcm_to_quat(A))])
        new.update(t, x, r_N)
        ref.update(t, x, r_N)
        for a, b in ((new.omega_BN_B, ref.omega_BN_B), (new.sigma_BN, ref.sigma_BN),
                     (new.last_error, ref.last_error), (new.att_sigma_rad, ref.att_sigma_rad),
                     (new.bias_error_rad_s, ref.bias_error_rad_s),
                     (new.attitude_error_rad, ref.attitude_error_rad)):
            worst = max(worst, float(np.abs(np.asarray(a) - b).max()))
        A = _rodrigues(w, 0.1) @ A
    print(f"max output difference {worst:.2e}")
    assert worst <= 1e-12
    assert new.omega_BN_B is w_out and new.sigma_BN is s_out
    assert new.filter.updates == ref.filter.updates and new.filter.propagations == 1999
    assert isinstance(new.attitude_error_rad, float)


_NOJIT_RUN = r"""
import sys
import numpy as np
from flightsw import kernels
from ground.mekf import SensorsAndMekf, dcm_to_quat, quat_to_dcm, quat_to_mrp
from ground.orbit import OrbitConfig, orbit_rv
est = SensorsAndMekf(None, seed=8, dt_s=0.1)
el = OrbitConfig().elements()
r_N, v_N = np.zeros(3), np.zeros(3)
rng = np.random.default_rng(9)
q = rng.normal(size=4)
A = quat_to_dcm(q / np.linalg.norm(q))
rows = []
for k in range(300):
    t = 0.1 * k
    w = np.array([0.01, -0.02, 0.015]) + 2e-3 * np.sin(0.05 * t)
    orbit_rv(t, el, r_N, v_N)
    est.update(t, np.concatenate([w, quat_to_mrp(dcm_to_quat(A))]), r_N)
    f = est.filter
    rows.append(np.concatenate([f.q, f.b, f.P.ravel(), est.omega_BN_B, est.sigma_BN, est.last_error,
                                est.att_sigma_rad, est.bias_error_rad_s, [est.attitude_error_rad]]))
    th = 0.1 * np.linalg.norm(w)
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / np.linalg.norm(w)
    A = (np.eye(3) - np.sin(th) * W + (1 - np.cos(th)) * W @ W) @ A
np.save(sys.argv[1], np.array(rows))
print("jit" if kernels.JIT else "python")
"""


def test_kernels_in_plain_python_equal_the_compiled_ones(tmp_path, jit_switched):
    """The wrapper over 300 steps (30 s, 60 magnetometer and sun updates) with NUMBA_DISABLE_JIT=1
    gives the compiled result (each run in its own process: the switch is read at numba's import;
    measured: bit for bit)."""
    res = {}
    for jit in (True, False):
        out = tmp_path / f"{jit}.npy"
        jit_switched(_NOJIT_RUN, [out], jit, timeout_s=600)
        res[jit] = np.load(out)
    assert res[True].shape == res[False].shape == (300, 4 + 3 + 36 + 16)
    assert np.all(np.isfinite(res[False]))
    d = np.abs(res[True] - res[False]).max()
    print(f"plain Python vs compiled: max difference {d:.1e}")
    assert d <= 1e-12
