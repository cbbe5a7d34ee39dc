"""Model-in-the-loop: the flight tasks and the truth model in one process, lock-step.

The SAME task code the service runs (``flightsw.tasks.controller``, ``fault_injection``,
``command_conversion``, built by the service's topology, ``flightsw.topology.build`` with
``tasks=CONTROL_LAW_TASKS``, run as the config's rate group: :class:`ground.world.ControlLawCopy`)
is stepped once per control period (``cfg.scheduler.control_period_s``), in the service's order,
on the topology's ports, in the world SIL uses too (:class:`ground.world.World`); the link task is
replaced by a direct copy of the truth into the estimate and wheel-state ports (perfect
state knowledge, no delay: "link-equivalent"). Then the truth is propagated over the period
with the torques the wheels actually deliver.

One control period at t_k::

    orbit r, v (t_k) -> guidance (sigma_RN, omega_RN_R, domega_RN_R)
    truth x(t_k) -> ports.estimate, ports.wheel_state          (link-equivalent)
    controller.step -> fault_injection.step -> command_conversion.step
    wheel model: drive_cmd -> motor torque on the body m_i, held over [t_k, t_k+1)
    truth RK4 over the period (sub-steps <= max_step_s), effects from ground.effects

Wheel model (stated, both modes):
- current mode (the journal's simulations: ideal torque actuation): the drive produces the
  commanded current exactly; command conversion's current is the motor torque on the WHEEL
  over K_t (I = -tau / K_t), so the reaction on the body is m_i = -K_t I_cmd,i
  (K_t = wheels.torque_constant_Nm_per_A, the same constant command conversion divides by),
  plus the wheel's friction when a friction effect is on (the wheel sticks if m cannot
  overcome its Coulomb level).
- velocity mode (the seed's HIL-b method 3): the drive's velocity loop brings the wheel to
  the commanded speed by the end of the period, so each wheel delivers the constant torque
  m_i = -J_RW (Omega_cmd,i - Omega_i(t_k)) / dt; friction is absorbed by the drive's loop
  (it changes the motor current, not the wheel's momentum), so it does not reach the body.
- a drive that is disabled (drive_cmd.enabled False) delivers no motor torque; the wheel
  coasts under its friction.
The torque each wheel actually delivered (``u_body``) is recorded as -J_RW dOmega / dt over
the period, so friction and sticking show up in it.
"""
from __future__ import annotations

import math
import time

import numpy as np

from flightsw import topology
from ground import interrupt as _interrupt
from ground.progress import Progress
from ground.run_result import MilResult
from ground.timeseries import TimeSeries
from ground.world import ControlLawCopy, World


def run_mil(sc, quiet: bool = False, label: str | None = None, progress: bool | None = None,
            estimator: str = "truth", seed: int = 0) -> MilResult:
    """Run one scenario (:class:`ground.scenario.Scenario`) to its duration.

    ``estimator="flight"``: the flight's attitude task runs in this process before the control
    law, on the samples of the ground's sensor models (ground/flight_estimator.py, ``seed``),
    in place of the truth copy into the estimate; ``estimation_error`` of the result is its
    attitude error against the truth (deg: RMS, max, RMS in eclipse)."""
    n = sc.satellite.n_wheels
    cfg = sc.flight
    dt = cfg.scheduler.control_period_s
    steps = int(round(sc.file.duration_s / dt))
    on_board = estimator == "flight"
    names = topology.CONTROL_LAW_TASKS
    if on_board:
        from ground.flight_estimator import SensorsForFlight, with_attitude_task
        cfg = with_attitude_task(cfg, sc)
        names = ("attitude",) + names
    elif estimator != "truth":
        raise ValueError(f"MIL estimator {estimator!r}: truth or flight")
    law = ControlLawCopy(cfg, n, tasks=names)
    ports = law.ports
    att_task = law.tasks.get("attitude")
    feed = SensorsForFlight(sc, seed=seed, dt_s=dt) if on_board else None
    att_err = np.full(steps + 1, np.nan) if on_board else None
    # the drive's velocity loop absorbs wheel friction
    world = World(sc, dt, absorb_wheel_friction=cfg.command.mode == "velocity")
    guid, x, r_N, v_N, mean_motion = world.guid, world.x, world.r_N, world.v_N, world.mean_motion
    ts = TimeSeries(n, steps + 1)
    phi_rec = np.ones(n)
    phi_src = law.phi_src
    est = ports.estimate; ws = ports.wheel_state; tlm = ports.controller_tlm
    tc = ports.torque_cmd; ta = ports.torque_applied
    prog = Progress(label or sc.file.name, sc.file.duration_s, enabled=(False if quiet else progress))
    t0 = time.perf_counter()
    interrupted = None
    for k in range(steps + 1):
        if _interrupt.requested() is not None:      # SIGINT / SIGTERM: stop here, keep the rows so far
            interrupted = _interrupt.requested()
            break
        t = k * dt
        world.step(t)
        if on_board:        # sensors -> the flight's attitude task -> ports.estimate
            feed.update(t, x, r_N)
            feed.write(ports.sensors, t, guid, r_N, v_N, mean_motion)
            att_task.step(t)
            att_err[k] = feed.attitude_error_deg(est, x)
        else:
            _truth_into_estimate(est, k + 1, t, x, guid, r_N, mean_motion)     # link-equivalent
        ws.speed_rad_s[:] = x[6:]
        ws.t_sample_s[:] = t; ws.t_publish_s = t
        law.step(t)
        if phi_src is not None:
            phi_rec[:] = phi_src
        else:
            _phi_from_ratio(tc.u_Nm, ta.u_Nm, ta.enabled, phi_rec)
        ts.record(t, float(guid.mode), x, tlm.sigma_BR, guid.sigma_RN, tc.u_Nm, world.u_body, tlm.theta_hat,
                  phi_rec, tlm.lambda_min, 1.0 if tlm.icl_active else 0.0, tlm.residual_Nm)
        if k == steps:
            break
        # wheel model -> motor torque on the body, held over the period; the truth over it
        world.plant.motor_torque_from(ports.drive_cmd)
        world.propagate()
        if (k & 255) == 0:
            prog.update(t)
    wall = time.perf_counter() - t0
    prog.done()
    law.close()
    extra = _on_board_estimation(sc, ts, att_err, ports) if on_board else {}
    return MilResult(ts=ts, wall_time_s=wall, realtime_ratio=sc.file.duration_s / wall,
                     switch_times_s=guid.switch_times_s, prop=world.prop, phi_exposed=phi_src is not None,
                     interrupted=interrupted, **extra)


def _truth_into_estimate(est, seq: int, t: float, x, guid, r_N, mean_motion: float) -> None:
    """The link-equivalent: the true state and the guidance's reference into the estimate."""
    est.t_sample_s = t; est.t_publish_s = t; est.seq[0] = seq; est.mode = guid.mode
    est.omega_BN_B[:] = x[0:3]
    est.sigma_BN[:] = x[3:6]
    est.sigma_RN[:] = guid.sigma_RN
    est.omega_RN_R[:] = guid.omega_RN_R
    est.domega_RN_R[:] = guid.domega_RN_R
    np.multiply(r_N, 1.0 / math.sqrt(r_N[0] * r_N[0] + r_N[1] * r_N[1] + r_N[2] * r_N[2]),
                out=est.r_hat_N)                  # the orbit, for the gravity-gradient term
    est.mean_motion_rad_s = mean_motion


def _on_board_estimation(sc, ts, att_err, ports) -> dict:
    """The on-board estimator's attitude error against the truth (deg) and its counters."""
    from ground.report.sil import _in_eclipse
    ecl = _in_eclipse(sc, ts.col("time_s"))
    e = {"attitude_rms_deg": float(np.sqrt(np.nanmean(att_err ** 2))),
         "attitude_max_deg": float(np.nanmax(att_err))}
    if ecl is not None and ecl.any():
        e["attitude_rms_eclipse_deg"] = float(np.sqrt(np.nanmean(att_err[ecl] ** 2)))
    at = ports.attitude_tlm
    return {"estimator": "flight", "estimation_error": e,
            "estimator_health": {"mag_used": int(at.mag_used), "mag_rejected": int(at.mag_rejected),
                                 "sun_used": int(at.sun_used), "sun_rejected": int(at.sun_rejected),
                                 "starved_entries": int(at.starved_entries),
                                 "diverged_entries": int(at.diverged_entries),
                                 "safe_entries": int(ports.system.safe_entries)}}


def _phi_from_ratio(u_cmd, u_app, enabled, phi):
    """Fallback truth health: applied / commanded torque where the command is not ~0."""
    for i in range(u_cmd.shape[0]):
        c = float(u_cmd[i])
        if not enabled[i]:
            phi[i] = 0.0
        elif abs(c) > 1e-12:
            phi[i] = float(u_app[i]) / c
