"""Tracking a health that changes: the residual-tied ICL memory and the normalised ICL gain
(docs/health-tracking.md), against numpy computations written here."""
import numpy as np
import pytest

from flightsw.config import ControllerConfig
from flightsw.control.icl import ICLController, ICLParams, spd_solve
from tests.flightsw.control.test_icl_law import drive_inputs


def test_spd_solve_against_numpy_solve():
    rng = np.random.default_rng(21)
    for n in (3, 4, 6):
        work = np.zeros(n * n)
        out = np.zeros(n)
        for _ in range(200):
            X = rng.normal(size=(rng.integers(1, 2 * n), n)) * 10.0 ** rng.uniform(-4, 0)
            A = X.T @ X                                  # PSD, often singular (fewer rows than n)
            delta = 10.0 ** rng.uniform(-9, -3)
            b = rng.normal(size=n)
            spd_solve(A.ravel().copy(), n, delta, b.copy(), out, work)
            M = A + delta * np.eye(n)
            ref = np.linalg.solve(M, b)
            cond = np.linalg.cond(M)                     # forward error bound ~ cond x machine epsilon
            np.testing.assert_allclose(out, ref, rtol=0, atol=1e-13 * cond * np.abs(ref).max())
            assert np.linalg.norm(M @ out - b) <= 1e-12 * np.linalg.norm(M, 2) * np.linalg.norm(out) + 1e-12
            e = b.copy()                                 # in place (rhs and out the same array)
            spd_solve(A.ravel().copy(), n, delta, e, e, work)
            np.testing.assert_allclose(e, out, rtol=1e-12, atol=0)


def _track_cfg(**kw):
    base = dict(icl_forgetting_s=5.0, icl_forgetting_min_s=1.0, null_excitation_rad_s=50.0,
                null_excitation_period_s=3.0, lambda_bar=1e-9, max_torque_Nm=1.0, theta_init=0.9,
                theta_max=1.0, null_excitation_residual_ref_Nm=0.03)
    base.update(kw)
    return ControllerConfig(**base)


def test_memory_shortens_with_the_misfit_gain():
    """S_YY <- exp(-ds ((1 - g) / tau_max + g / tau_min)) S_YY + Y^T Y, g = r2 / (r2 + ref^2) from the
    low-passed residual, all recomputed here from the law's own outputs; g really moves, so the
    memory is neither tau_max nor tau_min throughout."""
    c = _track_cfg()
    p = ICLParams.from_config(c)
    a = ICLController(p, 0.1)
    rng = np.random.default_rng(5)
    S = np.zeros((4, 4))
    r2 = 0.0
    u_prev = None
    gains = []
    for k in range(300):
        drive_inputs(a, rng, k, 4)
        a.step(0.1 * k)
        if u_prev is not None:
            r2 += (0.1 / c.null_excitation_period_s) * (float(a.residual_Nm @ a.residual_Nm) - r2)
            g = r2 / (r2 + c.null_excitation_residual_ref_Nm ** 2)
            gains.append(g)
            Y = p.G @ np.diag(u_prev) * 0.1
            S = np.exp(-0.1 * ((1 - g) / c.icl_forgetting_s + g / c.icl_forgetting_min_s)) * S + Y.T @ Y
        u_prev = a.u_Nm.copy()
        np.testing.assert_allclose(a.S_YY, S, rtol=1e-9, atol=1e-22)
    assert 0.3 < min(gains[20:]) and max(gains[20:]) < 0.95 and max(gains) - min(gains[20:]) > 0.1
    # without the residual level the option is refused (it has no misfit gain to follow)
    with pytest.raises(ValueError, match="null_excitation_residual_ref_Nm"):
        _track_cfg(null_excitation_residual_ref_Nm=0.0).validate()
    with pytest.raises(ValueError, match="must not exceed"):
        _track_cfg(icl_forgetting_min_s=6.0).validate()


def _converge(scale, tconv, k_icl=10.0, steps=50):
    """theta_hat after ``steps`` ICL-only updates on a fixed memory S = scale X^T X, S_YU = S theta*."""
    c = ControllerConfig(lambda_bar=1e-9, icl_convergence_s=tconv, k_icl=k_icl, gamma=100.0,
                         theta_init=1.0, theta_max=1.0)
    a = ICLController(ICLParams.from_config(c), 0.1)
    X = np.array([[1.0, 0.2, 0.0, 0.1], [0.0, 1.0, 0.3, 0.0], [0.2, 0.0, 1.0, 0.4], [0.1, 0.1, 0.0, 0.8]])
    S = scale * X.T @ X
    th_true = np.array([1.0, 0.9, 0.4, 1.0])
    traj = []
    for k in range(steps):
        a.S_YY[:] = S
        a.S_YU[:] = S @ th_true
        a.skip()                                   # no new ICL sample: the memory is the one set here
        a.step(0.1 * k)                            # at rest: u = 0, the gradient term is 0
        traj.append(a.theta_hat.copy())
    return np.array(traj), th_true, S


@pytest.mark.parametrize("scale", [1e-4, 1e-3])
def test_normalised_gain_converges_in_its_time_constant_whatever_the_information(scale):
    """With icl_convergence_s = T_c the ICL term is (S + lambda_bar I)^-1 (S_YU - S theta_hat) / T_c: the
    error to the memory's solution follows e <- (I - dt / T_c (S + lambda_bar I)^-1 S) e, so decays as
    (1 - dt / T_c)^k in every well-informed direction, the same for ten times the information."""
    T_c = 2.0
    traj, th_true, S = _converge(scale, T_c)
    e0 = np.ones(4) - th_true
    M = S + 1e-9 * np.eye(4)
    step = np.eye(4) - 0.1 / T_c * np.linalg.solve(M, S)
    e = e0.copy()
    for k in range(traj.shape[0]):
        e = step @ e
        np.testing.assert_allclose(traj[k] - th_true, e, rtol=1e-6, atol=1e-12)
    ratio = np.linalg.norm(traj[-1] - th_true) / np.linalg.norm(e0)
    assert ratio == pytest.approx((1 - 0.1 / T_c) ** traj.shape[0], rel=1e-3)


def test_classic_gain_convergence_depends_on_the_information():
    """The contrast: with gamma k_icl (S_YU - S theta_hat) the same memory ten times larger converges
    far faster, which is why a shorter memory (less information) slowed the classic law down."""
    e = []
    for scale in (1e-4, 1e-3):
        traj, th_true, _ = _converge(scale, 0.0)
        e.append(np.linalg.norm(traj[-1] - th_true) / np.linalg.norm(np.ones(4) - th_true))
    assert e[1] < 0.5 * e[0]
    assert e[0] > 0.2                             # 5 s on the small memory: far from converged


def test_gamma_or_k_icl_zero_still_switches_the_icl_term_off():
    """The non-adaptive baseline (gamma = 0, k_icl = 0) holds theta_hat with the normalised gain too,
    and k_icl = 0 alone (a law without ICL) leaves only the gradient term (0 here: at rest)."""
    traj, _, _ = _converge(1e-3, 2.0, k_icl=0.0)
    np.testing.assert_array_equal(traj[-1], np.ones(4))
    moved, _, _ = _converge(1e-3, 2.0)
    assert np.abs(moved[-1] - 1.0).max() > 0.1
