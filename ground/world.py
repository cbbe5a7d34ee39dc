"""The simulated world of one scenario, built in one place for MIL and SIL/HIL.

:class:`World` holds the truth (:class:`ground.dynamics.Propagator` with the scenario's truth
effects from :mod:`ground.effects`), the orbit, the guidance and the plant step
(:class:`ground.plant_step.PlantStep`). One control period [t_k, t_k+1) of either loop::

    world.step(t_k)        orbit r, v (t_k) -> guidance -> the truth effects at r
    ... the control law (in process, or the flight over the link) ...
    prop.m                 the motor torque on the body (the wheel model or the wheel feedback)
    world.propagate()      truth RK4 over the period, the delivered torque u_body

:class:`ControlLawCopy` is the ground's copy of the flight's control law: the tasks of
:data:`flightsw.topology.CONTROL_LAW_TASKS` built by the flight's topology from the
scenario's flight config, run as the rate group of the config that holds them
(:class:`flightsw.scheduler.RateGroup`, the service's own), on the topology's ports. MIL steps
it in place of the flight; SIL steps it beside the flight (HIL-a: it drives the wheels; HIL-c:
the parallel check).
"""
from __future__ import annotations

import numpy as np
import structlog

from flightsw import topology
from flightsw.clock import ManualClock
from flightsw.scheduler import RateGroup
from ground.dynamics import Propagator
from ground.effects import TruthEffects
from ground.guidance import Guidance
from ground.orbit import orbit_rv
from ground.plant_step import PlantStep


def truth(sat, max_step_s: float, truth_effects=()) -> tuple[Propagator, TruthEffects]:
    """The truth of satellite ``sat`` (its file's initial state, RK4 sub-steps no longer than
    ``max_step_s``) with ``truth_effects`` installed: the world's, and ``groundsim replay``'s
    (open loop, no effects, on the recorded time grid instead of a control period)."""
    prop = Propagator(sat.J(), sat.G(), sat.wheels.inertia_kg_m2, sat.initial_state(),
                      max_step_s=max_step_s)
    effects = TruthEffects(tuple(truth_effects), sat.n_wheels)
    effects.install(prop)
    return prop, effects


class World:
    """Truth, effects, orbit, guidance and plant step of scenario ``sc`` for a control period
    of ``dt_s``. ``absorb_wheel_friction``: the drives' velocity loops absorb the wheels'
    friction (it changes the motor current, not the wheels' momentum), so the truth has none.

    Read after :meth:`step`: ``r_N``, ``v_N`` (m, m/s), ``guid`` (sigma_RN, omega_RN_R,
    domega_RN_R, mode); always: ``x`` (the truth state), ``prop.m`` (set it before
    :meth:`propagate`), ``u_body`` (the torque each wheel delivered over the last period)."""

    def __init__(self, sc, dt_s: float, absorb_wheel_friction: bool = False):
        sat = sc.satellite
        n = sat.n_wheels
        self.n = n
        self.dt = dt_s
        self.prop, self.effects = truth(sat, sc.file.max_step_s, sc.file.truth_effects)
        prop = self.prop
        self.velocity_mode = sc.flight.command.mode == "velocity"
        if absorb_wheel_friction:
            prop.coul[:] = 0.0
            prop.visc[:] = 0.0
        self.guid = Guidance(sc.file.schedule)
        self.el = sc.file.orbit.elements()
        self.mean_motion = sc.file.orbit.mean_motion_rad_s   # for the controller's gravity-gradient model
        self.r_N = np.zeros(3)
        self.v_N = np.zeros(3)
        self.plant = PlantStep(prop, sat.wheels.inertia_kg_m2, sc.flight.wheels.torque_constant_Nm_per_A,
                               dt_s, self.velocity_mode)
        self.x = prop.x
        self.u_body = self.plant.u_body
        # the orbit kernel's first call loads it from numba's cache (~0.5 s): here, before the
        # periods are timed, as the flight service warms its kernels before READY=1
        orbit_rv(0.0, self.el, np.zeros(3), np.zeros(3))

    def step(self, t_s: float) -> None:
        """The world at t_s: the orbit, the guidance's reference, the truth effects there."""
        orbit_rv(t_s, self.el, self.r_N, self.v_N)
        self.guid.update(t_s, self.r_N, self.v_N)
        self.effects.update(self.prop, self.r_N)

    def propagate(self) -> None:
        """The truth over the period with ``prop.m`` held; then ``u_body``."""
        self.plant.propagate()


def phi_of(fault_task, n: int):
    """The truth health array of the fault-injection task, if it exposes one."""
    for obj in (fault_task, getattr(fault_task, "law", None)):
        for name in ("phi", "health", "phi_now"):
            a = getattr(obj, name, None)
            if isinstance(a, np.ndarray) and a.shape == (n,):
                return a
    return None


class ControlLawCopy:
    """The flight's control-law tasks of config ``cfg``, built by its topology and run as its
    rate group. ``tasks``: the tasks to build (default the control law; MIL with the on-board
    estimator adds ``attitude``, stepped on its own before the law). The ground writes
    ``ports.estimate`` and ``ports.wheel_state`` in place of link_in and the wheel task; the
    wheels count as available with fresh speeds, the estimate as valid."""

    def __init__(self, cfg, n: int, tasks=topology.CONTROL_LAW_TASKS, log_name: str = "groundsim.mil"):
        self.clock = ManualClock()
        self.topo = topology.build(cfg, self.clock, structlog.get_logger(log_name), tasks=tasks)
        self.ports = ports = self.topo.ports
        self.tasks = self.topo.tasks
        law = [self.tasks[name] for name in topology.CONTROL_LAW_TASKS]
        group = next(g for g in cfg.scheduler.rate_groups if "controller" in g.tasks)
        self.group = RateGroup(group.name, law, group.divisor, group.offset, group.budget_s)
        self.phi_src = phi_of(self.tasks["fault_injection"], n)
        ports.wheel_state.available[:] = True
        ports.wheel_state.age_s[:] = 0.0
        ports.estimate.valid = True

    def step(self, t_s: float) -> None:
        """One run of the control law at t_s: controller, fault injection, command conversion."""
        self.clock.t_s = t_s
        self.group.run(t_s, 0.0)

    def close(self) -> None:
        errors = self.topo.ctx.close_all()
        if errors:
            raise RuntimeError("closing the control-law tasks: " + "; ".join(errors))
