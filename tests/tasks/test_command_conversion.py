import numpy as np

from flightsw.config import CommandConfig, FlightConfig
from flightsw.ports import DriveCommandPayload
from flightsw.tasks.command_conversion import CommandConverter, build


def conv(mode="velocity", **kw):
    a = dict(mode=mode, dt_s=0.1, wheel_inertia_kg_m2=8e-5, torque_constant_Nm_per_A=0.05,
             max_torque_Nm=0.05, max_speed_rad_s=366.0, max_current_A=5.0,
             bias_speeds_rad_s=[100.0, -100.0, -100.0, 100.0])
    a.update(kw)
    return CommandConverter(**a)


def test_velocity_sign_integration_and_bias_start():
    c = conv()
    np.testing.assert_array_equal(c.velocity_rad_s, [100, -100, -100, 100])
    u = np.array([0.01, -0.01, 0.0, 0.02])
    en = np.ones(4, dtype=bool)
    for _ in range(10):
        c.apply(u, en)
    # u = -J_RW Omega_dot: a positive u decelerates the wheel; 10 steps of 0.1 s
    expect = np.array([100, -100, -100, 100]) - 1.0 * u / 8e-5
    np.testing.assert_allclose(c.velocity_rad_s, expect, rtol=1e-12)
    np.testing.assert_allclose(c.torque_Nm, -u)


def test_velocity_torque_and_speed_saturation():
    c = conv()
    en = np.ones(4, dtype=bool)
    c.apply(np.array([1.0, -1.0, 0.0, 0.0]), en)     # torque saturates at 0.05
    np.testing.assert_allclose(c.velocity_rad_s[:2], [100 - 0.1 * 0.05 / 8e-5, -100 + 0.1 * 0.05 / 8e-5])
    for _ in range(100):
        c.apply(np.array([1.0, -1.0, 0.0, 0.0]), en)
    np.testing.assert_allclose(c.velocity_rad_s[:2], [-366.0, 366.0])


def test_current_mode_and_deadband():
    c = conv("current", deadband_compensation_A=0.3)
    en = np.ones(4, dtype=bool)
    u = np.array([0.01, -0.02, 0.0, 1.0])
    c.apply(u, en)
    np.testing.assert_allclose(c.current_A, [-0.2 - 0.3, 0.4 + 0.3, 0.0, -(1.0 + 0.3)])
    c2 = conv("current")
    c2.apply(u, en)
    np.testing.assert_allclose(c2.current_A, [-0.2, 0.4, 0.0, -1.0])   # 0.05 N m / 0.05 = 1 A


def test_disabled_wheel_holds_velocity_and_zero_current():
    c = conv()
    en = np.array([True, False, True, True])
    c.apply(np.array([0.01, 0.01, 0.01, 0.01]), en)
    assert c.velocity_rad_s[1] == -100.0 and not c.enabled[1]


def test_task_uses_wheels_config():
    from flightsw.topology import Ports
    p = Ports(4)
    p.wheel_state.available[:] = True
    cfg = FlightConfig(command=CommandConfig(mode="current"))
    t = build(cfg, p, None)
    p.torque_applied.u_Nm[:] = [0.0525, 0, 0, 0]
    t.step(0.1)
    assert p.drive_cmd.mode == DriveCommandPayload.MODE_CURRENT
    np.testing.assert_allclose(p.drive_cmd.current_A[0], -0.05 / cfg.wheels.torque_constant_Nm_per_A)


def test_zero_allocations():
    from flightsw.bench.alloc import allocations_per_cycle
    r = allocations_per_cycle("flightsw.bench.factories:command_conversion_task", n1=1000, n2=3000, warm=200)
    assert r["allocations_per_cycle"] == 0, r


def test_zero_allocations_current_model_inverse():
    from flightsw.bench.alloc import allocations_per_cycle
    r = allocations_per_cycle("flightsw.bench.factories:command_conversion_task_current_model",
                              n1=1000, n2=3000, warm=200)
    assert r["allocations_per_cycle"] == 0, r


def test_unavailable_wheel_command_zeroed_and_resumes():
    """Wheel 2 reported unavailable: its velocity command is held (as for u = 0) while the others
    integrate; once available again it integrates from where it was held."""
    from flightsw.config import FlightConfig
    from flightsw.ports import DriveCommandPayload, TorquePayload, WheelStatePayload
    from flightsw.tasks import command_conversion

    class P:
        pass
    p = P()
    p.torque_applied, p.drive_cmd, p.wheel_state = TorquePayload(4), DriveCommandPayload(4), WheelStatePayload(4)
    cfg = FlightConfig()
    task = command_conversion.build(cfg, p, None)
    jrw = cfg.wheels.rotor_inertia_kg_m2
    u = 0.004
    p.torque_applied.u_Nm[:] = u
    p.wheel_state.available[:] = [True, False, True, True]
    bias = list(cfg.controller.bias_speeds_rad_s)
    for _ in range(10):
        task.step(0.0)
    v = p.drive_cmd.velocity_rad_s
    dt = 0.1
    assert abs(v[0] - (bias[0] - 10 * dt * u / jrw)) < 1e-9
    assert v[1] == bias[1]
    assert p.drive_cmd.enabled.all()
    p.wheel_state.available[1] = True
    task.step(0.0)
    assert abs(v[1] - (bias[1] - dt * u / jrw)) < 1e-9


# ---- current mode with the model-based inverse, through the emulated drive ----

def _track(u_of_t, inverse, deadband_A, coulomb_Nm, T=30.0, dt=0.1, omega0=100.0):
    """Requested body torque u(t) -> command conversion -> the emulator's wheel physics
    (faithful EPOS4 chain, 300 mA deadband, friction): (requested, delivered) per period.
    Delivered: the wheel's mean torque on the body over the period, -J dOmega/dt, from the rotor."""
    from ground.drives.epos4.physics import WheelPhysics, WheelTruth
    truth = WheelTruth.ec60_flat_faithful()
    c = CommandConverter("current", dt, truth.inertia_kg_m2, truth.torque_constant_Nm_per_A, 0.05, 366.0,
                         5.0, deadband_compensation_A=deadband_A, bias_speeds_rad_s=[omega0], n=1,
                         deadband_inverse=inverse, coulomb_friction_Nm=coulomb_Nm,
                         viscous_friction_Nm_s_per_rad=1e-7 if coulomb_Nm else 0.0)
    ph = WheelPhysics(truth, seed=2, initial_speed_rad_s=omega0)
    en = np.ones(1, dtype=bool)
    u = np.zeros(1)
    speed = np.zeros(1)
    n = int(T / dt)
    req, got = np.zeros(n), np.zeros(n)
    for k in range(n):
        u[0] = u_of_t(k * dt)
        speed[0] = ph.measured_speed_rad_s        # what the wheel task reports
        c.apply(u, en, speed)
        ph.set_command("current", c.current_A[0])
        w0 = ph.speed_rad_s
        ph.advance(dt)
        req[k] = u[0]
        got[k] = -truth.inertia_kg_m2 * (ph.speed_rad_s - w0) / dt
    return req, got


def test_model_inverse_tracks_step_and_sine_where_uncompensated_stays_in_deadband():
    umax = 0.05
    step = lambda t: 0.0 if t < 5.0 else -0.010                           # noqa: E731  10 mN m
    sine = lambda t: 0.012 * np.sin(2 * np.pi * 0.05 * t)                 # noqa: E731  12 mN m, 0.05 Hz
    for name, f in (("step", step), ("sine", sine)):
        req, got = _track(f, "model", 0.3, 2e-4)
        err = float(np.max(np.abs(got - req)))
        req0, got0 = _track(f, "sign", 0.0, 0.0)                          # no compensation
        err0 = float(np.max(np.abs(got0 - req0)))
        reqs, gots = _track(f, "sign", 0.3, 0.0)                          # the seed's sign * 300 mA
        errs = float(np.max(np.abs(gots - reqs)))
        print(f"\n{name}: max |delivered - requested| model inverse {err * 1e3:.3f} mN m, "
              f"uncompensated {err0 * 1e3:.3f} mN m, seed sign*0.3 A {errs * 1e3:.3f} mN m "
              f"(bound 10 % of the limit: {0.1 * umax * 1e3:.1f} mN m)")
        assert err < 0.1 * umax
        # uncompensated: every current command lies inside the 300 mA deadband, the motor
        # makes no torque and only friction (2e-4 N m, decelerating the wheel) reaches the body
        assert np.all(np.abs(req0 / 0.0525) < 0.3)
        np.testing.assert_allclose(got0, 2e-4 + 1e-7 * 100.0, atol=2e-5)
        assert err0 > 0.1 * umax


def test_model_inverse_breaks_a_resting_wheel_away():
    """A wheel at rest (stiction): the Coulomb term takes the demand's sign, so a 1 mN m demand
    is delivered from the first periods on (friction included)."""
    req, got = _track(lambda t: 1e-3, "model", 0.3, 2e-4, T=5.0, omega0=0.0)
    err = np.abs(got[5:] - req[5:])
    print(f"\nfrom rest: max |delivered - requested| after 0.5 s: {err.max() * 1e3:.3f} mN m")
    assert err.max() < 0.1 * 1e-3 + 1e-4
