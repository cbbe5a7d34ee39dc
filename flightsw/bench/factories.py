"""Allocation factories of the single flight tasks (for :func:`flightsw.bench.alloc.allocations_per_cycle`
and ``flightsw bench controller``): each builds one task with its real builder on its own
Ports, fills the inputs so that the task's full path runs, and returns one step per call.

Test equipment, kept out of the tasks (the flight code imports nothing from the bench).
"""
from __future__ import annotations

from flightsw.bench.alloc import ticking


def controller_task():
    from flightsw.config import FlightConfig
    from flightsw.tasks.controller import build
    from flightsw.topology import Ports
    p = Ports(4)
    p.estimate.valid = True
    p.estimate.omega_BN_B[:] = [0.001, 0.002, -0.001]
    p.estimate.sigma_RN[0] = 0.1
    p.estimate.sigma_BN[:] = [0.05, -0.02, 0.1]
    p.estimate.r_hat_N[:] = [0.6, 0.0, 0.8]          # the orbit path (r_hat_B) runs every cycle
    p.estimate.mean_motion_rad_s = 1.1e-3
    task = build(FlightConfig(), p, None)
    return ticking(task, 0.1)


def command_conversion_task():
    from flightsw.config import FlightConfig
    from flightsw.tasks.command_conversion import build
    from flightsw.topology import Ports
    p = Ports(4)
    p.torque_applied.u_Nm[:] = [0.01, -0.02, 0.005, 0.0]
    p.wheel_state.available[:] = True          # all wheels up: the integrating path
    task = build(FlightConfig(), p, None)
    return ticking(task, 0.1)


def command_conversion_task_current_model():
    """As command_conversion_task, current mode with the model inverse (friction at the measured speed)."""
    import dataclasses

    from flightsw.config import CommandConfig, FlightConfig
    from flightsw.tasks.command_conversion import build
    from flightsw.topology import Ports
    p = Ports(4)
    p.torque_applied.u_Nm[:] = [0.01, -0.02, 0.005, 0.0]
    p.wheel_state.available[:] = True
    p.wheel_state.speed_rad_s[:] = [100.0, -100.0, 0.2, 100.0]
    cfg = FlightConfig()
    cfg = dataclasses.replace(cfg, wheels=dataclasses.replace(cfg.wheels, command_mode="current"),
                              command=CommandConfig(mode="current", deadband_inverse="model",
                                                    deadband_compensation_A=0.3, coulomb_friction_Nm=2e-4,
                                                    viscous_friction_Nm_s_per_rad=1e-7))
    task = build(cfg, p, None)
    return ticking(task, 0.1)


def fault_injection_task():
    from flightsw.config import FaultProfileConfig
    from flightsw.tasks.fault_injection import FaultInjectionTask, FaultInjector
    from flightsw.topology import Ports
    p = Ports(4)
    p.torque_cmd.u_Nm[:] = [0.01, -0.02, 0.005, 0.0]
    law = FaultInjector(4, (FaultProfileConfig(wheel=3, kind="log_decay", value=0.5, start_s=10, duration_s=100),
                            FaultProfileConfig(wheel=1, kind="intermittent", value=0.3, start_s=1,
                                               duration_s=2, period_s=5),
                            FaultProfileConfig(wheel=4, kind="disabled", start_s=50)))
    task = FaultInjectionTask(law, p)
    return ticking(task, 0.1)


def flight_log_task():
    import tempfile

    from flightsw.tasks.flight_log import build
    from flightsw.topology import Ports

    class Ctx:
        recorders: list = []
        closers: list = []

    class Cfg:
        class logging:
            dir = tempfile.mkdtemp(prefix="rwhil-flightlog-")
            record_capacity = 1 << 20
    task = build(Cfg, Ports(4), Ctx())
    box = [0.0]

    def step():
        box[0] += 0.1
        task.step(box[0])
    return step
