"""JIT warm-up of the flight kernels, before ``READY=1`` (``scheduler.warm_up``).

:func:`warm_up` compiles (or loads from the numba cache) every kernel the configured tasks
call in the loop, so that no compilation ever happens inside it: a first boot on a cold cache
compiles for seconds. It calls each kernel once, with the argument types the loop gives it,
by building the configured tasks with their own builders (or the objects they are made of) on
a private set of ports filled with small plausible inputs, and stepping them a few times:

- ``controller``, ``fault_injection``, ``command_conversion``: built by
  :func:`flightsw.topology.build` (``tasks=`` the configured ones), as for the service (ICL,
  MRP, plausibility, fault and command kernels);
- ``wheels``: built by its own module for the warm-up
  (:func:`flightsw.tasks.wheels.build_for_warm_up`: the EPOS4 master as the wheel task's
  builder configures it, on a bus that drops what it is given and receives nothing; no CAN
  interface is opened, nothing is brought up, no recorder): cyclic, publish and log-row
  kernels; with an emulated bus configured (``rwhil-emulated``), its drives' kernels too,
  through the interface;
- ``link_in`` / ``link_out``: built by the topology too, on a flight endpoint it is given
  (``link=``): an ephemeral loopback port (not the configured one) with an all-zero key held
  in memory (no key file is read or written), whose sends are discarded
  (``FlightEndpoint.discard_sends``) so that nothing can leave it; link_in's own
  ``warm()`` reaches the kernels a quiet link never does (an arrived estimate or SENSORS
  message, the lockstep wait).

The contract: each task warms itself, through its builder or its module (its ``warm()``
method, a warm-up builder on private ports); this module only fills ports, steps and closes,
and touches no private part of another module.

No CAN bus, emulator, key file, log folder or temporary directory is made; the ports are
dropped and the endpoint closed before it returns. Tasks it does not know (``flight_log`` has
no kernel) are skipped. The service reports the time it took and :func:`flightsw.jitstats.summary`
in its ``started`` event; ``tools/install-target`` runs it to fill the cache.
"""
from __future__ import annotations

import dataclasses
import time


def _configured_tasks(cfg) -> list[str]:
    return [name for g in cfg.scheduler.rate_groups for name in g.tasks]


def _fill_inputs(ports) -> None:
    """A valid, plausible estimate with the orbit path on, all wheels up, a small torque."""
    e = ports.estimate
    e.valid = True
    e.omega_BN_B[:] = [0.001, 0.002, -0.001]
    e.sigma_RN[0] = 0.1
    e.sigma_BN[:] = [0.05, -0.02, 0.1]
    e.r_hat_N[:] = [0.6, 0.0, 0.8]
    e.mean_motion_rad_s = 1.1e-3
    ports.wheel_state.available[:] = True
    ports.wheel_state.speed_rad_s[:] = 100.0
    ports.torque_cmd.u_Nm[:] = 0.001
    ports.torque_applied.u_Nm[:] = 0.001


def _feed_sensors(ports, t_s: float) -> None:
    """A SENSORS message of t_s for the attitude task: body = inertial (sigma_BN = 0), the
    field and sun directions its models give at a LEO position, every sensor with a new
    sample (so it initialises, propagates and updates: every kernel of its path)."""
    from flightsw.estimation.refmodels import dipole_field_N_into
    s = ports.sensors
    s.count += 1.0
    s.t_sample_s = s.gyro_t_s = s.mag_t_s = s.sun_t_s = s.gps_t_s = t_s
    s.gyro_valid = s.mag_valid = s.sun_valid = s.gps_valid = True
    s.r_N_m[:] = [6.878e6, 0.0, 0.0]
    s.v_N_m_s[:] = [0.0, 7.6e3, 0.0]
    s.gyro_rad_s[:] = 0.0
    dipole_field_N_into(t_s, s.r_N_m, 0.0, s.mag_B)
    s.mag_B /= (s.mag_B @ s.mag_B) ** 0.5
    s.sun_B[:] = [0.6, 0.7 + 1e-4 * t_s, 0.387298334620742]     # a new sample each time (not frozen)
    s.sun_B /= (s.sun_B @ s.sun_B) ** 0.5


def _link_endpoint(cfg):
    from flightsw.link.auth import Key, KeyRing
    from flightsw.link.udp import FlightEndpoint
    lc = dataclasses.replace(cfg.link, bind_host="127.0.0.1", bind_port=0, ground_host="127.0.0.1")
    ep = FlightEndpoint(lc, KeyRing(Key(key_id=1, secret=bytes(32)), source="<warm-up>"))
    ep.discard_sends()          # every send fails (counted in the endpoint's own tx_errors)
    return ep


# built through the topology (link_in and link_out on the warm-up's endpoint)
_BUILT = ("link_in", "attitude", "controller", "fault_injection", "command_conversion", "link_out")


def warm_up(cfg, cycles: int = 5) -> float:
    """Compile (or load) every kernel of ``cfg``'s tasks by stepping private copies of them
    ``cycles`` times, then once in safe mode; returns the wall time it took (s)."""
    from flightsw import topology

    t0 = time.perf_counter()
    names = _configured_tasks(cfg)
    ports = topology.Ports(len(cfg.controller.spin_axes))
    _fill_inputs(ports)
    ep = _link_endpoint(cfg) if ("link_in" in names or "link_out" in names) else None
    topo = None
    try:
        # the tasks whose builders open nothing (the link ones on the warm-up's endpoint): built
        # by the topology, as the service builds them
        topo = topology.build(cfg, None, None, ports=ports, tasks=[n for n in names if n in _BUILT], link=ep)
        link_in = topo.tasks.get("link_in")
        steps = []
        for name in names:
            if name == "wheels":            # its builder would open the bus and bring the drives up
                from flightsw.tasks.wheels import build_for_warm_up
                steps.append(build_for_warm_up(cfg, ports))
            elif name in topo.tasks and name != "link_in":
                steps.append(topo.tasks[name])
        period_s = cfg.scheduler.control_period_s
        if link_in is not None:
            link_in.step(0.0)               # poll a quiet socket (receive kernels)
            link_in.warm()                  # the kernels of an arrived estimate, the lockstep wait
            _fill_inputs(ports)
        on_board = "attitude" in topo.tasks
        for k in range(1, cycles + 1):
            if on_board:
                _feed_sensors(ports, k * period_s)
            for task in steps:
                task.step(k * period_s)
        topo.ctx.modes.request_safe(ports.system.REASON_STALE_ESTIMATE)    # the held path of every task
        for task in steps:
            task.step((cycles + 1) * period_s)
    finally:
        if topo is not None:
            topo.ctx.close_all()
        if ep is not None:
            ep.close()
    return time.perf_counter() - t0
