"""Identifiability of theta from the ICL data, and the null-space term on the estimated array.

Findings (see flightsw/control/icl.py): with u = (G Theta^)^+ u_d the command lies in
Theta^ range(G^T); for the journal's 6-wheel array G diag(d) G^T = 0 for d = [-1, 1, -1, 1, -1, 1],
so the data cannot see theta~ = d while theta_hat = 1, whatever the manoeuvre.
"""
import numpy as np

from flightsw.config import ControllerConfig
from flightsw.control.icl import ICLController, ICLParams

G6 = np.array([[0.5] * 6, [0, 0.75, 0.75, 0, -0.75, -0.75],
               [0.866, 0.433, -0.433, -0.866, -0.433, 0.433]])
G4 = np.array([[1, -1, 1, -1], [1, 1, -1, -1], [1, 1, 1, 1]]) / np.sqrt(3.0)
D6 = np.array([-1.0, 1, -1, 1, -1, 1]) / np.sqrt(6.0)


def cfg(G, **kw):
    axes = tuple(tuple(c / np.linalg.norm(c)) for c in G.T)
    return ControllerConfig(spin_axes=axes, bias_speeds_rad_s=(0.0,) * G.shape[1], **kw)


def test_six_wheel_array_has_a_blind_health_direction():
    # G diag(d) G^T = sum d_i s_i s_i^T vanishes: the 6 outer products span only 5 dimensions
    # exactly for the hexagonal geometry the printed G rounds (0.866 = sqrt(3)/2, 0.433 = sqrt(3)/4)
    c, q = np.sqrt(3.0) / 2, np.sqrt(3.0) / 4
    Gx = np.array([[0.5] * 6, [0, 0.75, 0.75, 0, -0.75, -0.75], [c, q, -q, -c, -q, q]])
    M = np.array([np.outer(s, s)[np.triu_indices(3)] for s in Gx.T]).T
    sv = np.linalg.svd(M, compute_uv=False)
    assert sv[-1] < 1e-12 * sv[0]
    assert np.abs(Gx @ np.diag(D6) @ Gx.T).max() < 1e-12
    # and to the rounding of the printed values for the normalised axes the controller uses
    Gn = G6 / np.linalg.norm(G6, axis=0)
    assert np.abs(Gn @ np.diag(D6) @ Gn.T).max() < 1e-4
    # the 4-wheel pyramid has no such direction
    M4 = np.array([np.outer(s, s)[np.triu_indices(3)] for s in G4.T]).T
    assert np.linalg.svd(M4, compute_uv=False)[-1] > 0.5


def _run(G, kns, steps=600, seed=1):
    """Drive the law with varied states; degraded true wheels make Omega drift in the null space."""
    p = ICLParams.from_config(cfg(G, null_space_gain=kns, max_torque_Nm=1.0, lambda_bar=1e9))
    ctl = ICLController(p, 0.1)
    n = p.n
    rng = np.random.default_rng(seed)
    phi = np.ones(n)
    phi[1] = 0.0
    phi[4 % n] = 0.5
    Om = 50.0 * rng.normal(size=n)
    for k in range(steps):
        ctl.omega_BN_B[:] = 0.02 * np.sin(0.3 * k + np.arange(3))
        ctl.sigma_BN[:] = 0.4 * np.sin(0.05 * k + np.array([0.0, 1.0, 2.0]))
        ctl.Omega_rad_s[:] = Om
        ctl.step(0.1 * k)
        Om -= phi * ctl.u_Nm * 0.1 / p.wheel_inertia_kg_m2       # u = -J_RW Omega_dot, scaled by phi
    return ctl


def test_pinv_allocation_alone_leaves_S_YY_singular_along_d_for_six_wheels():
    ctl = _run(G6, 0.0)        # lambda_bar huge: theta_hat stays at 1 (ICL off, gradient only small)
    S = ctl.S_YY
    lam_max = np.linalg.eigvalsh(S)[-1]
    assert lam_max > 1e-6                          # the data is not empty
    dth = ctl.theta_hat - 1.0
    # d^T S d is tiny relative to the spread, set only by how far theta_hat moved from 1
    assert D6 @ S @ D6 < 1e-6 * lam_max + 10 * lam_max * float(dth @ dth)
    w, V = np.linalg.eigh(S)
    assert abs(V[:, 0] @ D6) > 0.99


def test_null_space_term_excites_the_blind_direction():
    S0 = _run(G6, 0.0).S_YY
    S1 = _run(G6, 0.5).S_YY
    assert D6 @ S1 @ D6 > 1e3 * (D6 @ S0 @ D6)
    assert np.linalg.eigvalsh(S1)[0] > 1e2 * max(np.linalg.eigvalsh(S0)[0], 1e-30)


def test_null_space_term_is_torque_free_for_the_estimated_array():
    # u_ns = k J_RW (I - A^+ A)(Omega - bias), A = G diag(theta_hat): A u_ns = 0 for any theta_hat
    rng = np.random.default_rng(5)
    for G in (G4, G6):
        n = G.shape[1]
        p = ICLParams.from_config(cfg(G, null_space_gain=0.7, max_torque_Nm=10.0))
        a = ICLController(p, 0.1)
        b = ICLController(ICLParams.from_config(cfg(G, null_space_gain=0.0, max_torque_Nm=10.0)), 0.1)
        for trial in range(5):
            th = rng.uniform(0.2, 1.4, size=n)
            W = 200.0 * rng.normal(size=n)
            for c in (a, b):
                c.reset()
                c.theta_hat[:] = th
                c.sigma_BN[:] = 0.1 * rng.normal(size=3) if c is a else a.sigma_BN
                c.omega_BN_B[:] = [0.01, -0.02, 0.005]
                c.Omega_rad_s[:] = W
                c.step(0.0)
            du = a.u_Nm - b.u_Nm
            A = G / np.linalg.norm(G, axis=0) @ np.diag(th)
            assert np.linalg.norm(du) > 1e-4                      # the term is really there
            assert np.abs(A @ du).max() < 1e-12 * np.linalg.norm(du) + 1e-15
            # and it is the orthogonal null-space projection of k J_RW (Omega - bias)
            P = np.eye(n) - np.linalg.pinv(A) @ A
            np.testing.assert_allclose(du, 0.7 * p.wheel_inertia_kg_m2 * P @ W, rtol=1e-9, atol=1e-15)
