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
