"""Closed-loop sanity check of the ICL law on an ideal rigid body (no noise, no effects).

The truth model, the orbit and the nadir reference are written here, independently of the
ground package: RK4 of J w' = -w x (J w + J_RW G W) + G Phi u, sigma' = B(sigma) w / 4,
W' = -Phi u / J_RW, with u held over each 0.1 s control period. Journal case 1 gains,
phi_3 = 0; ECI pointing, nadir from 720 s (the journal's schedule up to 1600 s).
"""
import numpy as np
import pytest

from flightsw.config import ControllerConfig
from flightsw.control.icl import ICLController, ICLParams

MU = 3.986004418e14
A_M = 6878e3
INC, ARGP, RAAN, NU0 = 0.8901, 0.5236, 0.3491, 0.7854
N_MEAN = np.sqrt(MU / A_M ** 3)


def rot1(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, s], [0, -s, c]])


def rot3(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])


PN = (rot3(-RAAN) @ rot1(-INC) @ rot3(-ARGP))   # perifocal -> inertial


def skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def dcm_to_mrp(C):
    # quaternion from DCM (trace method is enough away from 180 deg; use the robust branch)
    q0 = 0.5 * np.sqrt(max(1 + np.trace(C), 0.0))
    if q0 > 1e-3:
        q = np.array([q0, (C[1, 2] - C[2, 1]) / (4 * q0), (C[2, 0] - C[0, 2]) / (4 * q0),
                      (C[0, 1] - C[1, 0]) / (4 * q0)])
    else:
        i = int(np.argmax(np.diag(C)))
        qi = 0.5 * np.sqrt(1 + 2 * C[i, i] - np.trace(C))
        q = np.zeros(4)
        q[i + 1] = qi
        j, k = (i + 1) % 3, (i + 2) % 3
        q[0] = (C[j, k] - C[k, j]) / (4 * qi)
        q[j + 1] = (C[i, j] + C[j, i]) / (4 * qi)
        q[k + 1] = (C[i, k] + C[k, i]) / (4 * qi)
    if q[0] < 0:
        q = -q
    return q[1:] / (1 + q[0])


def nadir_reference(t):
    nu = NU0 + N_MEAN * t
    r_hat = PN @ np.array([np.cos(nu), np.sin(nu), 0.0])
    h_hat = PN @ np.array([0.0, 0.0, 1.0])
    o3 = r_hat
    o2 = h_hat
    o1 = np.cross(o2, o3)
    C_ON = np.vstack([o1, o2, o3])
    return dcm_to_mrp(C_ON), np.array([0.0, N_MEAN, 0.0])


def case1_config(**over):
    base = dict(inertia_kg_m2=((0.4333, 0, 0), (0, 0.7042, 0), (0, 0, 0.7042)),
                wheel_inertia_kg_m2=5.7296e-5, max_torque_Nm=0.02, K=0.5, alpha=0.03,
                beta=5e-3, gamma=100.0, k_icl=10.0, lambda_bar=1e-7,
                bias_speeds_rad_s=(0.0, 0.0, 0.0, 0.0))
    base.update(over)
    return ControllerConfig(**base)


def simulate(cfg, phi, t_end, reference=None, dt=0.1, sub=1):
    p = ICLParams.from_config(cfg)
    ctl = ICLController(p, dt_s=dt)
    J = p.J_kg_m2
    Jinv = np.linalg.inv(J)
    G = p.G
    jrw = p.wheel_inertia_kg_m2
    phi = np.asarray(phi, float)
    w = np.array([0.0017, 0.0087, 0.0017])
    s = np.zeros(3)
    W = np.zeros(p.n)

    def f(x, u):
        w, s, W = x[:3], x[3:6], x[6:]
        tau = G @ (phi * u)
        wd = Jinv @ (-np.cross(w, J @ w + jrw * G @ W) + tau)
        B = (1 - s @ s) * np.eye(3) + 2 * skew(s) + 2 * np.outer(s, s)
        return np.concatenate([wd, 0.25 * B @ w, -phi * u / jrw])

    x = np.concatenate([w, s, W])
    hist = []
    steps = int(round(t_end / dt))
    for k in range(steps):
        t = k * dt
        ctl.omega_BN_B[:] = x[:3]
        ctl.sigma_BN[:] = x[3:6]
        ctl.Omega_rad_s[:] = x[6:]
        sRN, wRN = (reference or journal_schedule)(t)
        ctl.sigma_RN[:] = sRN
        ctl.omega_RN_R[:] = wRN
        ctl.domega_RN_R[:] = 0.0
        ctl.step(t)
        u = ctl.u_Nm.copy()
        h = dt / sub
        for _ in range(sub):
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ss = x[3:6] @ x[3:6]
        if ss > 1:
            x[3:6] = -x[3:6] / ss
        hist.append((t, ctl.lambda_min, *ctl.theta_hat, np.linalg.norm(ctl.sigma_BR),
                     np.max(np.abs(u))))
    return np.array(hist), ctl


def journal_schedule(t):
    """ECI until 720 s, nadir to 1440 s, ECI to 2000 s, nadir after (both papers)."""
    if t < 720.0 or 1440.0 <= t < 2000.0:
        return np.zeros(3), np.zeros(3)
    return nadir_reference(t)


def test_case1_regression_is_consistent_after_first_slew():
    """After the 720 s slew the ICL sums alone determine the truth: S_YY theta = S_YU."""
    hist, ctl = simulate(case1_config(), [1, 1, 0, 1], 800.0)
    lam = hist[:, 1]
    t = hist[:, 0]
    cross = t[np.argmax(lam >= 1e-7)]
    assert lam[-1] >= 1e-7 and abs(cross - 720.0) <= 150.0
    theta_ls = np.linalg.solve(ctl.S_YY, ctl.S_YU)
    np.testing.assert_allclose(theta_ls, [1, 1, 0, 1], atol=1e-4)
    assert np.max(hist[:, 7]) <= 0.02 + 1e-12           # saturation holds
    assert np.all((hist[:, 2:6] >= 0.0) & (hist[:, 2:6] <= 1.5))   # projection bounds


@pytest.mark.slow
def test_case1_identifies_failed_wheel():
    cfg = case1_config()
    hist, ctl = simulate(cfg, [1, 1, 0, 1], 2600.0, reference=journal_schedule)
    th = hist[:, 2:6]
    assert th[-1, 2] < 0.05                           # phi_3 = 0 identified
    assert np.all(np.abs(th[-1, [0, 1, 3]] - 1.0) < 0.01)
    # theta_3 decreases over the nadir segments (heading to 0)
    assert th[14000, 2] < th[9000, 2] < th[7300, 2]
    # attitude error back under 0.01 within 300 s of the 2000 s switch
    assert hist[23000, 6] < 0.01


def test_no_icl_gradient_only_does_not_identify_within_same_time():
    """Journal case 2 in short: K1 = 0 keeps theta_hat_3 far from 0 (the ICL term matters)."""
    cfg = case1_config(k_icl=0.0)
    hist, _ = simulate(cfg, [1, 1, 0, 1], 900.0)
    assert hist[-1, 4] > 0.3
