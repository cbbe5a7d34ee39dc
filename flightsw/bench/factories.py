"""Allocation factories of the single flight tasks (for :func:`flightsw.bench.alloc.allocations_per_cycle`
and ``flightsw bench controller``): each builds one task through the topology
(:func:`flightsw.topology.build` with ``tasks=`` that task), fills its input ports so that the
task's full path runs, and returns one step per call.

Test equipment, kept out of the tasks (the flight code imports nothing from the bench).
"""
from __future__ import annotations

import dataclasses

from flightsw.bench.alloc import ticking


def _one_task(cfg, name: str):
    """(task, ports): ``name`` alone, built by the topology from ``cfg``."""
    from flightsw import topology
    topo = topology.build(cfg, None, None, tasks=(name,))
    return topo.tasks[name], topo.ports


def controller_task():
    from flightsw.config import FlightConfig
    task, p = _one_task(FlightConfig(), "controller")
    p.estimate.valid = True
    p.estimate.omega_BN_B[:] = [0.001, 0.002, -0.001]
    p.estimate.sigma_RN[0] = 0.1
    p.estimate.sigma_BN[:] = [0.05, -0.02, 0.1]
    p.estimate.r_hat_N[:] = [0.6, 0.0, 0.8]          # the orbit path (r_hat_B) runs every cycle
    p.estimate.mean_motion_rad_s = 1.1e-3
    return ticking(task, 0.1)


def command_conversion_task():
    from flightsw.config import FlightConfig
    task, p = _one_task(FlightConfig(), "command_conversion")
    p.torque_applied.u_Nm[:] = [0.01, -0.02, 0.005, 0.0]
    p.wheel_state.available[:] = True          # all wheels up: the integrating path
    return ticking(task, 0.1)


def command_conversion_task_current_model():
    """As command_conversion_task, current mode with the model inverse (friction at the measured speed)."""
    from flightsw.config import CommandConfig, FlightConfig
    cfg = FlightConfig()
    cfg = dataclasses.replace(cfg, wheels=dataclasses.replace(cfg.wheels, command_mode="current"),
                              command=CommandConfig(mode="current", deadband_inverse="model",
                                                    deadband_compensation_A=0.3, coulomb_friction_Nm=2e-4,
                                                    viscous_friction_Nm_s_per_rad=1e-7))
    task, p = _one_task(cfg, "command_conversion")
    p.torque_applied.u_Nm[:] = [0.01, -0.02, 0.005, 0.0]
    p.wheel_state.available[:] = True
    p.wheel_state.speed_rad_s[:] = [100.0, -100.0, 0.2, 100.0]
    return ticking(task, 0.1)


def fault_injection_task():
    from flightsw.config import FaultProfileConfig, FlightConfig
    profiles = (FaultProfileConfig(wheel=3, kind="log_decay", value=0.5, start_s=10, duration_s=100),
                FaultProfileConfig(wheel=1, kind="intermittent", value=0.3, start_s=1, duration_s=2, period_s=5),
                FaultProfileConfig(wheel=4, kind="disabled", start_s=50))
    task, p = _one_task(FlightConfig(fault_injection=profiles), "fault_injection")
    p.torque_cmd.u_Nm[:] = [0.01, -0.02, 0.005, 0.0]
    return ticking(task, 0.1)


def flight_log_task():
    import tempfile

    from flightsw.config import FlightConfig, LoggingConfig
    cfg = FlightConfig()
    groups = cfg.scheduler.rate_groups
    control = dataclasses.replace(groups[0], tasks=groups[0].tasks + ("flight_log",))
    cfg = dataclasses.replace(
        cfg, scheduler=dataclasses.replace(cfg.scheduler, rate_groups=(control, *groups[1:])),
        logging=LoggingConfig(dir=tempfile.mkdtemp(prefix="rwhil-flightlog-"), record_capacity=1 << 20))
    task, _ = _one_task(cfg, "flight_log")
    box = [0.0]

    def step():
        box[0] += 0.1
        task.step(box[0])
    return step


def _with_attitude(cfg):
    """cfg with the attitude task after link_in in the control group (as groundsim's
    ``--estimator flight`` configures the service)."""
    groups = cfg.scheduler.rate_groups
    tasks = list(groups[0].tasks)
    tasks.insert(tasks.index("link_in") + 1 if "link_in" in tasks else 0, "attitude")
    control = dataclasses.replace(groups[0], tasks=tuple(tasks))
    return dataclasses.replace(cfg, scheduler=dataclasses.replace(cfg.scheduler, rate_groups=(control, *groups[1:])))


class AttitudeFeed:
    """Test equipment: SENSORS samples of a spacecraft turning at a constant rate on a circular
    orbit (gyro every call, magnetometer and sun sensor every ``vector_every`` calls; the
    flight's own field model gives the field, so the updates pass the gate). ``sample(t)``
    gives one message as a :class:`flightsw.link.wire.Sensors`; calling the feed writes the next
    one into a SensorsPayload as link_in would. Allocates freely (it is not counted)."""

    def __init__(self, sensors=None, dt_s: float = 0.1, vector_every: int = 5,
                 omega_rad_s=(0.001, -0.002, 0.0015)):
        import numpy as np
        self.np = np
        self.s = sensors
        self.dt = dt_s
        self.every = vector_every
        self.omega = np.array(omega_rad_s, float)
        self.k = 0
        self.sun_N = np.array([0.6, 0.7, 0.387298334620742])
        self._last_vec_t = 0.0
        self._mag = (0.0, 0.0, 1.0)
        self._sun = (0.0, 0.0, 1.0)

    def sample(self, k: int):
        from flightsw.control.mrp import mrp_C_into
        from flightsw.estimation.refmodels import dipole_field_N_into
        from flightsw.link import wire
        np = self.np
        t = k * self.dt
        ang = self.omega * t                    # a rotation about a fixed axis: sigma = tan(angle / 4) axis
        na = np.linalg.norm(ang)
        C = np.zeros((3, 3))
        mrp_C_into(np.tan(na / 4.0) * ang / max(na, 1e-30), C)
        n = 1.1e-3
        r = 6.878e6 * np.array([np.cos(n * t), np.sin(n * t) * 0.6, np.sin(n * t) * 0.8])
        v = 6.878e6 * n * np.array([-np.sin(n * t), np.cos(n * t) * 0.6, np.cos(n * t) * 0.8])
        if k % self.every == 0:
            B = np.zeros(3)
            dipole_field_N_into(t, r, 0.0, B)
            b = C @ B
            u = C @ self.sun_N
            self._mag = tuple((b / np.linalg.norm(b)).tolist())
            self._sun = tuple((u / np.linalg.norm(u)).tolist())
            self._last_vec_t = t
        return wire.Sensors(t, t, tuple(self.omega.tolist()), self._last_vec_t, self._mag,
                            self._last_vec_t, self._sun, t, tuple(r.tolist()), tuple(v.tolist()),
                            mean_motion_rad_s=n, valid=wire.SV_ALL)

    def __call__(self) -> None:
        write_sensors(self.s, self.sample(self.k))
        self.k += 1


def write_sensors(s, m) -> None:
    """Test equipment: a wire.Sensors message into a SensorsPayload, as link_in writes a packet."""
    from flightsw.link import wire
    s.count += 1.0
    s.t_sample_s = m.t_sim_s
    s.gyro_t_s, s.mag_t_s, s.sun_t_s, s.gps_t_s = m.gyro_t_s, m.mag_t_s, m.sun_t_s, m.gps_t_s
    s.gyro_rad_s[:] = m.gyro_rad_s
    s.mag_B[:] = m.mag_B
    s.sun_B[:] = m.sun_B
    s.r_N_m[:] = m.r_N_m
    s.v_N_m_s[:] = m.v_N_m_s
    s.sigma_RN[:] = m.sigma_RN
    s.omega_RN_R[:] = m.omega_RN_R
    s.domega_RN_R[:] = m.domega_RN_R
    s.mean_motion_rad_s = m.mean_motion_rad_s
    s.mode = m.mode
    s.gyro_valid = bool(m.valid & wire.SV_GYRO)
    s.mag_valid = bool(m.valid & wire.SV_MAG)
    s.sun_valid = bool(m.valid & wire.SV_SUN)
    s.gps_valid = bool(m.valid & wire.SV_GPS)


def attitude_task():
    """The attitude task on a turning spacecraft: (step, feed): the feed writes each period's
    SENSORS message (uncounted), the step propagates every period and updates with both vector
    sensors every fifth (the path of a 10 Hz gyro and 2 Hz magnetometer and sun sensor)."""
    from flightsw.config import AttitudeConfig, FlightConfig
    cfg = dataclasses.replace(_with_attitude(FlightConfig()), attitude=AttitudeConfig(sun_motion=True))
    task, p = _one_task(cfg, "attitude")
    feed = AttitudeFeed(p.sensors)
    return ticking(task, 0.1), feed
