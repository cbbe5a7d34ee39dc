"""The numba ICL law against the independent numpy reference and against numpy linear algebra."""
import numpy as np
import pytest

from flightsw.config import ControllerConfig, EffectConfig
from flightsw.control.icl import (B_nexr, ICLController, ICLParams, alloc_pinv_apply,
                                  null_space_projector, sym_eig_min)
from flightsw.control.reference import ReferenceICLController, B_of, Bdot_of, C_of, skew

G6 = np.array([[0.5] * 6, [0, 0.75, 0.75, 0, -0.75, -0.75],
               [0.866, 0.433, -0.433, -0.866, -0.433, 0.433]])


def cfg6(**kw):
    axes = tuple(tuple(c / np.linalg.norm(c)) for c in G6.T)
    return ControllerConfig(spin_axes=axes, bias_speeds_rad_s=(0.0,) * 6, **kw)


CONFIGS = {
    "4w-euler": ControllerConfig(),
    "4w-rk2-null-effects": ControllerConfig(
        integrator="rk2", null_space_gain=0.5, max_torque_Nm=0.5,
        effects=(EffectConfig("coulomb_friction", None, {"torque_Nm": 2e-4}),
                 EffectConfig("viscous_friction", 2, {"coefficient_Nm_s_per_rad": 1e-6}),
                 EffectConfig("constant_torque", None, {"torque_Nm": (1e-5, -2e-5, 3e-5)}),
                 EffectConfig("gravity_gradient", None, {}))),
    # a torque fixed in the inertial frame, rotated by the attitude estimate (beside a body one)
    "4w-inertial-torque": ControllerConfig(
        max_torque_Nm=0.5, effects=(EffectConfig("inertial_torque", None, {"torque_N_Nm": (3e-5, -2e-5, 1e-5)}),
                                    EffectConfig("constant_torque", None, {"torque_Nm": (1e-5, 0.0, 0.0)}))),
    "4w-truncate-reset": ControllerConfig(icl_mode="truncate", reset_period_s=1.0, lambda_bar=1e-9,
                                           max_torque_Nm=1.0),
    "6w": cfg6(max_torque_Nm=1.0, lambda_bar=1e-9),
    # forgetting memory (latched switch) and null-motion excitation
    "4w-forget-excite": ControllerConfig(icl_forgetting_s=5.0, null_excitation_rad_s=50.0,
                                         null_excitation_period_s=3.0, lambda_bar=1e-9, max_torque_Nm=1.0,
                                         theta_init=0.9, theta_max=1.0),
    "6w-forget-excite": cfg6(max_torque_Nm=1.0, lambda_bar=1e-9, icl_forgetting_s=2.0,
                             null_excitation_rad_s=30.0, null_excitation_period_s=5.0),
    # the excitation gated by the low-passed model residual (ref chosen so the gain moves, 0.4..0.8)
    "4w-forget-excite-gated": ControllerConfig(icl_forgetting_s=5.0, null_excitation_rad_s=50.0,
                                               null_excitation_period_s=3.0, lambda_bar=1e-9, max_torque_Nm=1.0,
                                               theta_init=0.9, theta_max=1.0, null_excitation_residual_ref_Nm=0.03),
    # tracking a changing health: the residual-tied memory and the normalised ICL gain (Euler and Heun)
    "4w-track": ControllerConfig(icl_forgetting_s=5.0, icl_forgetting_min_s=1.0, icl_convergence_s=20.0,
                                 null_excitation_rad_s=50.0, null_excitation_period_s=3.0, lambda_bar=1e-9,
                                 max_torque_Nm=1.0, theta_init=0.9, theta_max=1.0,
                                 null_excitation_residual_ref_Nm=0.03),
    "6w-track-rk2": cfg6(max_torque_Nm=1.0, lambda_bar=1e-9, icl_forgetting_s=2.0, icl_forgetting_min_s=0.5,
                         icl_convergence_s=20.0, integrator="rk2", null_excitation_rad_s=30.0,
                         null_excitation_period_s=5.0, null_excitation_residual_ref_Nm=0.03),
}


def drive_inputs(ctl, rng, k, n):
    ctl.omega_BN_B[:] = 0.02 * np.sin(0.3 * k + np.arange(3)) + 0.005 * rng.normal(size=3)
    ctl.sigma_BN[:] = 0.6 * np.sin(0.05 * k + np.array([0.0, 1.0, 2.0]))
    ctl.Omega_rad_s[:] = 100 * np.cos(0.1 * k + np.arange(n))
    ctl.sigma_RN[:] = [0.1, -0.2, 0.3 * np.cos(0.02 * k)]
    ctl.omega_RN_R[:] = [0.0, 1.1e-3, 0.0]
    ctl.domega_RN_R[:] = [1e-5, 0.0, -1e-5]
    r = np.array([np.cos(0.01 * k), np.sin(0.01 * k), 0.3])
    ctl.r_hat_B[:] = r / np.linalg.norm(r)
    ctl.mean_motion = 1.1068e-3


@pytest.mark.parametrize("name", list(CONFIGS))
def test_law_matches_reference_trajectory(name):
    p = ICLParams.from_config(CONFIGS[name])
    a = ICLController(p, 0.1)
    b = ReferenceICLController(p, 0.1)
    ra, rb = np.random.default_rng(3), np.random.default_rng(3)
    for k in range(300):
        drive_inputs(a, ra, k, p.n)
        drive_inputs(b, rb, k, p.n)
        a.step(0.1 * k)
        b.step(0.1 * k)
        np.testing.assert_allclose(a.sigma_BR, b.sigma_BR, atol=1e-12)
        np.testing.assert_allclose(a.u_d_Nm, b.u_d_Nm, rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(a.u_Nm, b.u_Nm, rtol=1e-7, atol=1e-13)
        np.testing.assert_allclose(a.theta_hat, b.theta_hat, rtol=1e-7, atol=1e-10)
        np.testing.assert_allclose(a.S_YY, b.S_YY, rtol=1e-9, atol=1e-20)
        np.testing.assert_allclose(a.S_YU, b.S_YU, rtol=1e-9, atol=1e-20)
        np.testing.assert_allclose(a.residual_Nm, b.residual_Nm, rtol=1e-6, atol=1e-12)
        assert abs(a.lambda_min - b.lambda_min) <= 1e-9 * max(1e-30, np.abs(b.S_YY).max())
        assert a.icl_active == b.icl_active
        if p.null_excitation_residual_ref_Nm > 0:
            assert abs(a.excitation_gain[0] - b.excitation_gain) <= 1e-12
    if name == "4w-truncate-reset":
        assert a.steps == 300


def test_u_d_against_direct_formula():
    """u_d typed in from docs/design.md §2 with explicit matrices (gains from the config)."""
    c = ControllerConfig()
    p = ICLParams.from_config(c)
    ctl = ICLController(p, 0.1)
    rng = np.random.default_rng(7)
    J, G, jrw = p.J_kg_m2, p.G, p.wheel_inertia_kg_m2
    for _ in range(50):
        w, s, sd = rng.normal(0, 0.05, 3), rng.uniform(-0.7, 0.7, 3), rng.uniform(-0.7, 0.7, 3)
        W, wdR, dwdR = rng.normal(0, 100, 4), rng.normal(0, 1e-3, 3), rng.normal(0, 1e-5, 3)
        ctl.reset()
        ctl.omega_BN_B[:], ctl.sigma_BN[:], ctl.Omega_rad_s[:] = w, s, W
        ctl.sigma_RN[:], ctl.omega_RN_R[:], ctl.domega_RN_R[:] = sd, wdR, dwdR
        ctl.step(0.0)
        Rt = C_of(s) @ C_of(sd).T
        se = ctl.sigma_BR
        np.testing.assert_allclose(C_of(se), Rt, atol=1e-10)
        wt = w - Rt @ wdR
        se_dot = 0.25 * B_of(se) @ wt
        r = se_dot + c.alpha * se
        ud = (np.cross(w, J @ w + jrw * G @ W) + J @ Rt @ dwdR - J @ skew(wt) @ Rt @ wdR
              + 4 * J @ np.linalg.inv(B_of(se)) @ (-0.25 * Bdot_of(se, se_dot) @ wt
                                                   - c.alpha * se_dot - c.K * r - c.beta * se))
        np.testing.assert_allclose(ctl.u_d_Nm, ud, rtol=1e-9, atol=1e-15)


def test_lambda_min_against_eigvalsh():
    rng = np.random.default_rng(11)
    for n in (4, 6):
        work = np.zeros(n * n)
        for _ in range(200):
            X = rng.normal(size=(rng.integers(1, 2 * n), n)) * 10.0 ** rng.uniform(-6, 0)
            S = X.T @ X
            lam = sym_eig_min(S.ravel().copy(), n, work)
            ref = np.linalg.eigvalsh(S)[0]
            assert abs(lam - ref) <= 1e-12 * np.abs(S).max() + 1e-300


def test_pseudo_inverse_against_numpy_pinv():
    rng = np.random.default_rng(5)
    for G in (ICLParams.from_config(ControllerConfig()).G, G6 / np.linalg.norm(G6, axis=0)):
        n = G.shape[1]
        out = np.zeros(n)
        for trial in range(300):
            th = rng.uniform(0, 1.5, n)
            if trial % 3 == 0:
                th[rng.integers(n)] = 0.0        # a wheel estimated dead: still rank 3
            ud = rng.normal(size=3)
            guard = alloc_pinv_apply(G.ravel().copy(), th, n, ud, out)
            assert guard == 0
            np.testing.assert_allclose(out, np.linalg.pinv(G @ np.diag(th)) @ ud, rtol=1e-8, atol=1e-10)
        # rank-deficient: damped least squares stays finite and close to pinv
        th = np.zeros(n)
        th[:2] = 1.0
        ud = rng.normal(size=3)
        assert alloc_pinv_apply(G.ravel().copy(), th, n, ud, out) == 1
        assert np.all(np.isfinite(out))
        np.testing.assert_allclose(out, np.linalg.pinv(G @ np.diag(th)) @ ud, atol=1e-5)


def test_null_space_projector_4_wheels():
    G = ICLParams.from_config(ControllerConfig()).G
    P = null_space_projector(G)
    nvec = np.array([1, -1, -1, 1]) / 2
    np.testing.assert_allclose(P, np.outer(nvec, nvec), atol=1e-3)


def test_projection_bounds_hold_under_large_gain():
    c = ControllerConfig(gamma=1e6, theta_min=0.1, theta_max=1.2, max_torque_Nm=1.0)
    ctl = ICLController(ICLParams.from_config(c), 0.1)
    rng = np.random.default_rng(2)
    for k in range(200):
        drive_inputs(ctl, rng, k, 4)
        ctl.step(0.1 * k)
        assert np.all(ctl.theta_hat >= 0.1) and np.all(ctl.theta_hat <= 1.2)
        assert np.all(np.abs(ctl.u_Nm) <= 1.0)
    assert np.any(ctl.theta_hat == 0.1) or np.any(ctl.theta_hat == 1.2)   # bounds were hit


def test_truncate_stops_accumulating_and_reset_clears():
    c = ControllerConfig(icl_mode="truncate", lambda_bar=1e-12, reset_period_s=5.0, max_torque_Nm=1.0)
    ctl = ICLController(ICLParams.from_config(c), 0.1)
    rng = np.random.default_rng(4)
    frozen = None
    for k in range(49):
        drive_inputs(ctl, rng, k, 4)
        ctl.step(0.1 * k)
        if ctl.icl_active and frozen is None:
            frozen = ctl.S_YY.copy()
    assert frozen is not None
    np.testing.assert_array_equal(ctl.S_YY, frozen)        # nothing added after the switch
    u_held = ctl.u_Nm.copy()
    drive_inputs(ctl, rng, 50, 4)
    ctl.step(5.0)                                         # reset period elapsed
    assert not ctl.icl_active
    Y = ICLParams.from_config(c).G @ np.diag(u_held) * 0.2   # only the newest sample remains
    np.testing.assert_allclose(ctl.S_YY, Y.T @ Y, rtol=1e-12, atol=1e-25)


def test_known_friction_removes_bias_from_regression():
    """Residual is zero when the data obey the model with the same friction (sign check)."""
    c = ControllerConfig(max_torque_Nm=1.0, gamma=1e-12,
                         effects=(EffectConfig("coulomb_friction", None, {"torque_Nm": 3e-4}),))
    p = ICLParams.from_config(c)
    ctl = ICLController(p, 0.1)
    J, G, jrw = p.J_kg_m2, p.G, p.wheel_inertia_kg_m2
    # first step: w0, then the body's omega changes by exactly the model's prediction with
    # constant rates (gyroscopic term at zero: w = 0 at both samples)
    W = np.array([100.0, -100.0, -100.0, 100.0])
    ctl.Omega_rad_s[:] = W
    ctl.omega_BN_B[:] = 0.0
    ctl.sigma_RN[:] = [0.1, 0.0, 0.0]
    ctl.step(0.0)
    u = ctl.u_Nm.copy()
    phi = np.array([1.0, 1.0, 1.0, 1.0])
    tau = G @ (phi * u + 3e-4 * np.sign(W))        # wheel reaction: phi u + friction along spin
    dw = np.linalg.solve(J, tau) * 0.1
    ctl.omega_BN_B[:] = dw
    ctl.step(0.1)
    # gyroscopic term is second order here; allow its size
    gyro = np.linalg.norm(np.cross(dw, J @ dw + jrw * G @ W)) * 0.05
    assert np.linalg.norm(ctl.residual_Nm) <= gyro + 1e-12
    # same data, friction unknown to the controller: the residual shows the friction torque
    ctl2 = ICLController(ICLParams.from_config(ControllerConfig(max_torque_Nm=1.0)), 0.1)
    ctl2.Omega_rad_s[:] = W
    ctl2.sigma_RN[:] = [0.1, 0.0, 0.0]
    ctl2.step(0.0)
    np.testing.assert_allclose(ctl2.u_Nm, u + np.linalg.pinv(G) @ (G @ (3e-4 * np.sign(W))), atol=1e-12)


def test_zero_allocations_per_step():
    from flightsw.bench.alloc import allocations_per_cycle
    for target in ("flightsw.bench.controller:factory_controller",
                   "flightsw.bench.controller:factory_controller_full",
                   "flightsw.bench.controller:factory_controller_forget_excite",
                   "flightsw.bench.controller:factory_controller_track",
                   "flightsw.bench.controller:factory_controller_track_rk2_6w"):
        r = allocations_per_cycle(target, n1=1000, n2=3000, warm=200)
        assert r["allocations_per_cycle"] == 0, r


def test_effects_config_validation_names_the_key(tmp_path):
    from flightsw.config import ConfigError, load_flight_config
    good = tmp_path / "good.yaml"
    good.write_text("controller:\n  effects:\n"
                    "    - {name: constant_torque, parameters: {torque_Nm: [1.0e-5, 0, 0]}}\n"
                    "    - {name: coulomb_friction, wheel: 2, parameters: {torque_Nm: 2.0e-4}}\n")
    p = ICLParams.from_config(load_flight_config(good).controller)
    np.testing.assert_array_equal(p.constant_torque_Nm, [1e-5, 0, 0])
    np.testing.assert_array_equal(p.coulomb_Nm, [0, 2e-4, 0, 0])
    for body, key in [("{name: current_deadband, parameters: {width_A: 0.3}}", "effects[0].name"),
                      ("{name: coulomb_friction, parameters: {torque_Nm: [1.0, 2.0]}}",
                       "effects[0].parameters.torque_Nm"),
                      ("{name: viscous_friction, wheel: 9, parameters: {coefficient_Nm_s_per_rad: 1.0}}",
                       "effects[0].wheel"),
                      ("{name: constant_torque, parameters: {}}", "effects[0].parameters.torque_Nm")]:
        bad = tmp_path / "bad.yaml"
        bad.write_text(f"controller:\n  effects:\n    - {body}\n")
        with pytest.raises(ConfigError) as e:
            load_flight_config(bad)
        assert str(bad) in str(e.value) and key in e.value.key


def _excitation_only(th_hat, t_s, period_s=20.0, amp=50.0):
    """The torque the null-motion excitation adds: the law's u with it minus u without."""
    outs = []
    for a in (amp, 0.0):
        c = ControllerConfig(null_excitation_rad_s=a, null_excitation_period_s=period_s, max_torque_Nm=1.0)
        ctl = ICLController(ICLParams.from_config(c), 0.1)
        ctl.theta_hat[:] = th_hat
        ctl.sigma_BN[:] = [0.01, -0.02, 0.03]
        ctl.omega_BN_B[:] = [1e-3, 0.0, -2e-3]
        ctl.Omega_rad_s[:] = [100.0, -100.0, -100.0, 100.0]
        ctl.step(t_s)
        outs.append((ctl.u_Nm.copy(), ctl.params))
    return outs[0][0] - outs[1][0], outs[0][1]


def test_null_motion_excitation_moves_no_body_with_the_right_health_and_does_with_a_wrong_one():
    """Issue 17: the excitation lies in the null space of G diag(theta_hat): with theta_hat = phi the
    body torque G diag(phi) du is zero; with theta_hat != phi it is G diag(phi - theta_hat) du != 0,
    the information the ICL regression measures. Amplitude: J_RW A 2 pi / T (numpy, from the formula)."""
    phi = np.array([1.0, 1.0, 0.2, 1.0])
    du, p = _excitation_only(phi, 0.0)
    G = p.G
    amp = p.wheel_inertia_kg_m2 * 50.0 * 2 * np.pi / 20.0
    assert np.linalg.norm(du) > 0.3 * amp                        # cos(0) = 1: at its peak
    assert np.linalg.norm(G @ (phi * du)) < 1e-12 * amp
    du2, _ = _excitation_only(np.ones(4), 0.0)                   # theta_hat = 1, truth phi_3 = 0.2
    body = G @ (phi * du2)
    np.testing.assert_allclose(body, G @ ((phi - 1.0) * du2), atol=1e-18)
    assert np.linalg.norm(body) > 0.05 * amp
    # theta_hat = 1: du is along n = [1, -1, -1, 1] / 2 (the null space of G), of size amp
    n = np.array([1.0, -1.0, -1.0, 1.0]) / 2.0
    np.testing.assert_allclose(np.abs(du2 @ n), amp, rtol=1e-9)
    # a quarter period later the cosine is 0
    du3, _ = _excitation_only(phi, 5.0)
    assert np.linalg.norm(du3) < 1e-12 * amp


def test_forgetting_weights_old_samples_and_latches_the_switch():
    """S_YY with forgetting is the sum of exp(-(t_k - t_i) / tau) Y_i^T Y_i (numpy, sample by
    sample), and the ICL term stays on after lambda_min falls below lambda_bar."""
    tau = 4.0
    c = ControllerConfig(icl_forgetting_s=tau, lambda_bar=1e-9, max_torque_Nm=1.0)
    p = ICLParams.from_config(c)
    a = ICLController(p, 0.1)
    rng = np.random.default_rng(5)
    S = np.zeros((4, 4))
    u_prev = None
    seen_on = False
    for k in range(500):
        drive_inputs(a, rng, k, 4)
        if k >= 100:                                  # then nothing excites: u -> 0
            a.omega_BN_B[:] = 0.0; a.sigma_BN[:] = 0.0; a.sigma_RN[:] = 0.0
            a.omega_RN_R[:] = 0.0; a.domega_RN_R[:] = 0.0; a.Omega_rad_s[:] = 0.0
        a.step(0.1 * k)
        if u_prev is not None:
            Y = p.G @ np.diag(u_prev) * 0.1
            S = np.exp(-0.1 / tau) * S + Y.T @ Y
        u_prev = a.u_Nm.copy()
        np.testing.assert_allclose(a.S_YY, S, rtol=1e-9, atol=1e-22)
        seen_on = seen_on or a.icl_active
        if seen_on:
            assert a.icl_active
    assert seen_on and a.lambda_min < 0.1 * c.lambda_bar      # forgotten below lambda_bar, still on


def test_excitation_gate_follows_the_low_passed_residual():
    """Issue 17: with null_excitation_residual_ref_Nm = ref the excitation is scaled by r2 / (r2 + ref^2),
    r2 the first-order low-pass (time constant T, the excitation period) of |residual_Nm|^2, recomputed
    here from the law's own residual outputs; 0 before any residual (the first step), floor 0."""
    T, ref, dt = 3.0, 0.03, 0.1
    c = ControllerConfig(icl_forgetting_s=5.0, null_excitation_rad_s=50.0, null_excitation_period_s=T,
                         lambda_bar=1e-9, max_torque_Nm=1.0, theta_init=0.9, theta_max=1.0,
                         null_excitation_residual_ref_Nm=ref)
    a = ICLController(ICLParams.from_config(c), dt)
    rng = np.random.default_rng(11)
    r2 = 0.0
    gains = []
    for k in range(200):
        drive_inputs(a, rng, k, 4)
        a.step(dt * k)
        if k > 0:
            r2 += (dt / T) * (float(a.residual_Nm @ a.residual_Nm) - r2)
        expect = r2 / (r2 + ref ** 2)
        assert a.excitation_gain[0] == pytest.approx(expect, rel=1e-9, abs=1e-15)
        gains.append(expect)
    assert gains[0] == 0.0 and 0.2 < min(gains[20:]) and max(gains) < 0.95    # the gate really moved
    # with the data explained (no residual: nothing moves, theta_hat = 1 = truth) the gain decays to 0
    b = ICLController(ICLParams.from_config(c), dt)
    b._buf[b._L[B_nexr]] = 1.0                   # r2 = 1 N^2 m^2: start fully open
    b.theta_hat[:] = 1.0
    for k in range(600):
        b.step(dt * k)
        if k == 0:
            assert b.excitation_gain[0] == pytest.approx(1.0 / (1.0 + ref ** 2), rel=1e-12)
            u_open = np.linalg.norm(b.u_Nm)          # open: the excitation is there (cos(0) = 1)
            assert u_open > 1e-3
        np.testing.assert_allclose(b.residual_Nm, 0.0, atol=1e-15)
    r2 = (1.0 - dt / T) ** 599                   # 599 samples of zero residual
    assert b.excitation_gain[0] == pytest.approx(r2 / (r2 + ref ** 2), rel=1e-6)
    assert b.excitation_gain[0] < 1e-5 and np.linalg.norm(b.u_Nm) < 1e-5 * u_open    # closed


def test_inertial_torque_feed_forward_is_the_body_image_of_torque_N():
    """u_d with an inertial torque configured = u_d without it − C(σ̂_BN) τ_N (C typed from the
    formula in the reference, explicit matrices), at several attitudes; zero τ_N: the same law."""
    tN = np.array([3e-5, -2e-5, 1e-5])
    with_t = ICLController(ICLParams.from_config(ControllerConfig(
        max_torque_Nm=1.0, effects=(EffectConfig("inertial_torque", None, {"torque_N_Nm": tuple(tN)}),))), 0.1)
    zero_t = ICLController(ICLParams.from_config(ControllerConfig(
        max_torque_Nm=1.0, effects=(EffectConfig("inertial_torque", None, {"torque_N_Nm": (0.0, 0.0, 0.0)}),))), 0.1)
    plain = ICLController(ICLParams.from_config(ControllerConfig(max_torque_Nm=1.0)), 0.1)
    rng = np.random.default_rng(5)
    for k in range(20):
        sig = rng.uniform(-0.8, 0.8, 3)
        for c in (with_t, zero_t, plain):
            c.reset()
            c.sigma_BN[:] = sig
            c.omega_BN_B[:] = [1e-3, -2e-3, 5e-4]
            c.Omega_rad_s[:] = [100.0, -50.0, 20.0, 80.0]
            c.sigma_RN[:] = [0.1, 0.0, -0.2]
            c.step(0.0)
        np.testing.assert_allclose(with_t.u_d_Nm, plain.u_d_Nm - C_of(sig) @ tN, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(zero_t.u_d_Nm, plain.u_d_Nm)
        np.testing.assert_array_equal(zero_t.u_Nm, plain.u_Nm)
