"""Truth dynamics: invariants and an independent integration (scipy solve_ivp)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ground.dynamics import Propagator

S = 0.5774
G4 = np.array([[S, S, S], [-S, S, S], [S, -S, S], [-S, -S, S]]).T
G4 = G4 / np.linalg.norm(G4, axis=0)
J1 = np.array([[0.4333, 0.01, -0.005], [0.01, 0.7042, 0.003], [-0.005, 0.003, 0.7042]])
JRW = 5.7296e-5


def skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def dcm(s):
    ss = s @ s
    S_ = skew(s)
    return np.eye(3) + (8 * S_ @ S_ - 4 * (1 - ss) * S_) / (1 + ss) ** 2


def rhs(t, x, u, J, G, jrw):
    """Independent statement of docs/design.md §2 (numpy, no shared code)."""
    w, s, Om = x[0:3], x[3:6], x[6:]
    H = J @ w + jrw * G @ Om
    wdot = np.linalg.solve(J, -np.cross(w, H) + G @ u)
    B = (1 - s @ s) * np.eye(3) + 2 * skew(s) + 2 * np.outer(s, s)
    return np.concatenate([wdot, 0.25 * B @ w, -u / jrw])


def torque_profile(k, n):
    # a deterministic, non-trivial torque history (2 mN·m, periods 7..23 s): wheel speeds
    # swing by tens of rad/s and the body by ~0.02 rad/s, as in the closed loop
    i = np.arange(n)
    periods = np.array([7.0, 11.0, 13.0, 17.0, 19.0, 23.0])[:n]
    return 2e-3 * np.sin(2 * np.pi * 0.1 * k / periods + 0.7 * i)


def test_momentum_conserved_and_energy_equals_work_over_4000_s():
    x0 = np.array([0.0017, 0.0087, 0.0017, 0.1, -0.2, 0.3, 100.0, -100.0, -100.0, 100.0])
    p = Propagator(J1, G4, JRW, x0, max_step_s=0.05)
    H0 = p.momentum_N()
    T0 = p.kinetic_energy()
    max_rel = 0.0
    switched = 0
    max_s2 = 0.0
    for k in range(40000):
        p.m[:] = torque_profile(k, 4)
        prev = p.sigma_BN.copy()
        p.step(0.1)
        max_s2 = max(max_s2, float(p.sigma_BN @ p.sigma_BN))
        # the shadow switch at |sigma| = 1: sigma -> -sigma / |sigma|^2, a jump to the opposite
        # side of the sphere (no smooth motion in 0.1 s turns sigma by more than 90 degrees)
        if float(prev @ prev) > 0.9 and float(prev @ p.sigma_BN) < 0.0:
            switched += 1
        if k % 1000 == 0:
            max_rel = max(max_rel, np.linalg.norm(p.momentum_N() - H0) / np.linalg.norm(H0))
    max_rel = max(max_rel, np.linalg.norm(p.momentum_N() - H0) / np.linalg.norm(H0))
    assert max_rel < 1e-9
    # energy: T(t) - T(0) equals the integrated power of the wheel torques
    dT = p.kinetic_energy() - T0
    W = p.work[0]
    assert abs(W) > 1e-3 * T0          # the torques did real work ...
    assert abs(dT - W) < 1e-9 * max(abs(W), T0)   # ... and it all shows up as energy
    assert p.work[1] == 0.0
    # the MRP went through its shadow switch at least once (so the invariants above hold across
    # it), and it stayed inside the unit sphere at every step
    assert switched >= 1, switched
    assert max_s2 <= 1.0 + 1e-12


def test_shadow_set_keeps_mrp_inside_unit_sphere_and_attitude_continuous():
    x0 = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])   # spin about z
    p = Propagator(np.diag([0.4, 0.7, 0.7]), G4, JRW, x0, max_step_s=0.05)
    switched = False
    prev_C = dcm(p.sigma_BN.copy())
    for _ in range(300):                  # 30 s at 0.3 rad/s: more than one half-turn
        before = p.sigma_BN.copy()
        p.step(0.1)
        assert p.sigma_BN @ p.sigma_BN <= 1.0 + 1e-12
        if before @ before > 0.9 and p.sigma_BN @ p.sigma_BN < 0.9:
            switched = True
        C = dcm(p.sigma_BN.copy())
        # DCM changes smoothly (small rotation per step) even across the switch
        ang = np.arccos(np.clip((np.trace(C @ prev_C.T) - 1) / 2, -1, 1))
        assert ang < 0.3 * 0.1 * 1.01
        prev_C = C
    assert switched
    # rotation about z of 9 rad in total: compare with the closed form
    th = 0.3 * 30.0
    Cz = np.array([[np.cos(th), np.sin(th), 0], [-np.sin(th), np.cos(th), 0], [0, 0, 1]])
    assert np.abs(dcm(p.sigma_BN.copy()) - Cz).max() < 1e-9


def test_held_torque_matches_solve_ivp():
    x0 = np.array([0.0017, 0.0087, 0.0017, 0.05, 0.02, -0.1, 50.0, -30.0, 10.0, 0.0])
    p = Propagator(J1, G4, JRW, x0, max_step_s=0.01)
    x_ref = x0.copy()
    for k in range(200):                  # 20 s, 0.1 s periods, torque held per period
        u = torque_profile(k, 4)
        p.m[:] = u
        p.step(0.1)
        sol = solve_ivp(rhs, (0.0, 0.1), x_ref, args=(u, J1, G4, JRW), method="DOP853",
                        rtol=1e-12, atol=1e-14)
        x_ref = sol.y[:, -1]
        ss = x_ref[3:6] @ x_ref[3:6]
        if ss > 1.0:                      # same attitude, shadow set
            x_ref[3:6] = -x_ref[3:6] / ss
    scale = np.abs(x_ref) + 1e-3
    assert np.max(np.abs(p.x - x_ref) / scale) < 1e-6
    # the wheels were actually spun up/down by the torques
    assert np.max(np.abs(p.Omega - x0[6:])) > 1.0


def test_coulomb_friction_sticks_and_releases():
    # one wheel along z, body heavy: friction 1e-3 N·m
    G = np.eye(3)
    x0 = np.array([0, 0, 0, 0, 0, 0, 0.5, 0.0, 0.0])
    p = Propagator(np.diag([10.0, 10.0, 10.0]), G, 1e-4, x0, max_step_s=0.01,
                   coulomb_Nm=[1e-3, 1e-3, 1e-3])
    # wheel 1 spins down under friction alone: 0.5 rad/s * 1e-4 / 1e-3 = 0.05 s to stop
    p.step(0.1)
    assert p.Omega[0] == 0.0
    # a motor torque below the friction level leaves it stuck ...
    p.m[:] = [5e-4, 0, 0]
    p.step(1.0)
    assert p.Omega[0] == 0.0
    # ... one above it spins it with the net torque (u = -J_RW Omega_dot)
    p.m[:] = [3e-3, 0, 0]
    p.step(1.0)
    assert p.Omega[0] == pytest.approx(-(3e-3 - 1e-3) / 1e-4 * 1.0, rel=1e-9)


def test_inertially_fixed_torque_grows_the_inertial_momentum_by_torque_times_time():
    """A torque fixed in N changes H_N at exactly that rate, whatever the body does (dH_N/dt =
    C^T (C t_N) = t_N), while the body turns through large angles (shadow switches included)."""
    x0 = np.array([0.02, -0.015, 0.03, 0.1, -0.2, 0.3, 100.0, -100.0, -100.0, 100.0])
    p = Propagator(J1, G4, JRW, x0, max_step_s=0.05)
    tN = np.array([3e-5, -2e-5, 1e-5])
    p.dist_N_Nm[:] = tN
    H0 = p.momentum_N()
    sig0 = p.sigma_BN.copy()
    for k in range(3000):
        p.m[:] = torque_profile(k, 4)
        p.step(0.1)
    np.testing.assert_allclose(p.momentum_N() - H0, tN * 300.0, rtol=0, atol=1e-9 * np.abs(H0).max())
    assert np.linalg.norm(p.sigma_BN - sig0) > 0.3       # the body did turn: C varied
    # the same torque held fixed in the body instead gives a different momentum change
    q = Propagator(J1, G4, JRW, x0, max_step_s=0.05)
    q.dist_Nm[:] = tN
    for k in range(3000):
        q.m[:] = torque_profile(k, 4)
        q.step(0.1)
    assert np.linalg.norm((q.momentum_N() - H0) - tN * 300.0) > 1e-4
