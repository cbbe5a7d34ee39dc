import numpy as np

from flightsw.config import FlightConfig
from flightsw.control.icl import ICLController, ICLParams
from flightsw.ports import (ControllerTelemetryPayload, EstimatePayload, SystemStatePayload,
                            TorquePayload, WheelStatePayload)
from flightsw.tasks.controller import build


def ports():
    class P:
        pass
    p = P()
    p.estimate, p.wheel_state = EstimatePayload(), WheelStatePayload(4)
    p.torque_cmd, p.controller_tlm, p.system = TorquePayload(4), ControllerTelemetryPayload(4), SystemStatePayload()
    return p


def test_task_moves_data_and_matches_the_law():
    cfg = FlightConfig()
    p = ports()
    task = build(cfg, p, None)
    law = ICLController(ICLParams.from_config(cfg.controller), 0.1)
    p.estimate.valid = True
    for k in range(20):
        w = np.array([0.01, -0.02, 0.005]) * np.cos(0.1 * k)
        p.estimate.omega_BN_B[:] = w
        p.estimate.sigma_RN[:] = [0.2, 0, 0]
        p.wheel_state.speed_rad_s[:] = [100, -100, -100, 100]
        law.omega_BN_B[:] = w
        law.sigma_RN[:] = [0.2, 0, 0]
        law.Omega_rad_s[:] = [100, -100, -100, 100]
        task.step(0.1 * k)
        law.step(0.1 * k)
        np.testing.assert_array_equal(p.torque_cmd.u_Nm, law.u_Nm)
        np.testing.assert_array_equal(p.controller_tlm.theta_hat, law.theta_hat)
    assert np.any(p.torque_cmd.u_Nm != 0)
    assert p.controller_tlm.steps == 20


def test_safe_mode_and_invalid_estimate_zero_torque_no_adaptation():
    p = ports()
    task = build(FlightConfig(), p, None)
    p.estimate.valid = True
    p.estimate.sigma_RN[:] = [0.3, 0, 0]
    task.step(0.0)
    task.step(0.1)
    th = p.controller_tlm.theta_hat.copy()
    s_yy = task.ctl.S_YY.copy()
    p.system.safe_mode = True
    for k in range(5):
        task.step(0.2 + 0.1 * k)
        assert np.all(p.torque_cmd.u_Nm == 0)
    np.testing.assert_array_equal(task.ctl.theta_hat, th)
    np.testing.assert_array_equal(task.ctl.S_YY, s_yy)
    p.system.safe_mode = False
    p.estimate.valid = False
    task.step(0.8)
    assert np.all(p.torque_cmd.u_Nm == 0)
    assert task.held_steps == 6
    p.estimate.valid = True
    task.step(0.9)              # first step after the gap: no ICL sample across it
    np.testing.assert_array_equal(task.ctl.S_YY, s_yy)
    assert np.any(p.torque_cmd.u_Nm != 0)


def test_zero_allocations():
    from flightsw.bench.alloc import allocations_per_cycle
    r = allocations_per_cycle("flightsw.bench.factories:controller_task", n1=1000, n2=3000, warm=200)
    assert r["allocations_per_cycle"] == 0, r


def _dcm_BN_independent(sigma):
    """[BN] from the MRP via the quaternion and scipy (independent of flightsw.control.mrp)."""
    from scipy.spatial.transform import Rotation
    s = np.asarray(sigma, float)
    ss = s @ s
    q = np.r_[2 * s / (1 + ss), (1 - ss) / (1 + ss)]        # (vector, scalar)
    return Rotation.from_quat(q).as_matrix().T               # passive: N components -> B


def test_gravity_gradient_inputs_reach_the_law():
    import dataclasses
    from flightsw.config import EffectConfig
    cfg = FlightConfig()
    cfg = dataclasses.replace(cfg, controller=dataclasses.replace(
        cfg.controller, effects=(EffectConfig(name="gravity_gradient", wheel=None,
                                              parameters={"scale": 1.0}),)))
    p = ports()
    task = build(cfg, p, None)
    params = ICLParams.from_config(cfg.controller)
    with_gg, without = ICLController(params, 0.1), ICLController(params, 0.1)
    sigma = np.array([0.1, -0.25, 0.3])
    r_N = np.array([2.0, -1.0, 2.0]) / 3.0
    n = 1.1e-3
    p.estimate.valid = True
    p.estimate.sigma_BN[:] = sigma
    p.estimate.r_hat_N[:] = r_N
    p.estimate.mean_motion_rad_s = n
    p.wheel_state.speed_rad_s[:] = [100, -100, -100, 100]
    for law in (with_gg, without):
        law.sigma_BN[:] = sigma
        law.Omega_rad_s[:] = [100, -100, -100, 100]
    with_gg.r_hat_B[:] = _dcm_BN_independent(sigma) @ r_N
    with_gg.mean_motion = n
    task.step(0.0)
    with_gg.step(0.0)
    without.step(0.0)
    np.testing.assert_allclose(task.ctl.r_hat_B, with_gg.r_hat_B, rtol=0, atol=1e-14)
    np.testing.assert_allclose(p.torque_cmd.u_Nm, with_gg.u_Nm, rtol=1e-12, atol=1e-18)
    assert np.max(np.abs(p.torque_cmd.u_Nm - without.u_Nm)) > 1e-9     # the term is not inert
    # mean motion 0 (orbit not sent): the term is off again
    p.estimate.mean_motion_rad_s = 0.0
    task.step(0.1)
    assert task.ctl.mean_motion == 0.0
