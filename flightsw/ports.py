"""Ports: the preallocated payloads tasks exchange, and the task contract.

One place for every payload that crosses a task boundary. A payload is a small object with
``__slots__`` whose vectors are numpy float64 arrays allocated once; producers write into
them in place (``payload.u_Nm[:] = ...`` or element-wise), consumers read them. Scalars are
plain attributes (assigning a float does not allocate a heap block: CPython's float free
list serves it). Every payload carries the time its content was sampled and the time it was
published, so sensing-to-actuation latency can be computed later.

Task contract (the scheduler knows nothing else about a task)::

    class SomeTask:
        name: str                       # "<task>" in perf counters and logs
        def step(self, t_s: float) -> None: ...   # one cycle, no allocation, no logging
        def enter_safe(self) -> None: ...         # optional: drive outputs to their safe state

Tasks are built and wired only in :mod:`flightsw.topology`; they never look each other up.
Frames: ``_B`` body, ``_N`` inertial (ECI), ``_R`` reference (desired); ``sigma_BN`` is the
MRP of B relative to N.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np


class Task(Protocol):
    name: str

    def step(self, t_s: float) -> None: ...


class EstimatePayload:
    """Ground -> flight: estimated state and the attitude reference (link_in -> controller)."""
    __slots__ = ("t_sample_s", "t_publish_s", "seq", "valid", "mode",
                 "omega_BN_B", "sigma_BN", "sigma_RN", "omega_RN_R", "domega_RN_R",
                 "r_hat_N", "mean_motion_rad_s")

    def __init__(self):
        self.t_sample_s = 0.0
        self.t_publish_s = 0.0
        # wire sequence number of the estimate (link_in copies it in place: a Python int above
        # 256 assigned per cycle would be a heap allocation); 0: none yet
        self.seq = np.zeros(1, dtype=np.int64)
        self.valid = False
        self.mode = 0                     # guidance mode word (0 inertial, 1 nadir, ...)
        self.omega_BN_B = np.zeros(3)
        self.sigma_BN = np.zeros(3)
        self.sigma_RN = np.zeros(3)
        self.omega_RN_R = np.zeros(3)
        self.domega_RN_R = np.zeros(3)
        # orbit, for the controller's gravity-gradient term: unit position in ECI and the mean
        # motion; mean_motion_rad_s 0 (the default) = not known, the term is off
        self.r_hat_N = np.zeros(3)
        self.mean_motion_rad_s = 0.0


#: why a wheel became unavailable (the ``cause`` of a ``wheel_lost`` event; the code in
#: ``WheelStatePayload.loss_cause`` and in the telemetry): its heartbeat stopped, its TxPDOs
#: stopped answering the SYNCs, the bus itself failed, the drive faulted or left Operation enabled
LOSS_CAUSES = ("none", "heartbeat", "pdo_timeout", "bus_error", "drive_fault")
CAUSE_NONE, CAUSE_HEARTBEAT, CAUSE_PDO_TIMEOUT, CAUSE_BUS_ERROR, CAUSE_DRIVE_FAULT = range(5)


class WheelStatePayload:
    """Wheel task -> controller, command conversion, flight_log, link_out: measured wheel states
    in SI, spin-sign corrected; ``available`` False: node lost, faulted or not yet heard from
    (command conversion zeroes that wheel's command); ``loss_count``: how many times the wheel
    was lost so far (mod 256), ``loss_cause``: the cause of the last loss (LOSS_CAUSES)."""
    __slots__ = ("n", "t_sample_s", "t_publish_s", "speed_rad_s", "current_A", "statusword",
                 "available", "age_s", "loss_count", "loss_cause")

    def __init__(self, n: int):
        self.n = n
        self.t_sample_s = np.zeros(n)
        self.t_publish_s = 0.0
        self.speed_rad_s = np.zeros(n)
        self.current_A = np.zeros(n)
        self.statusword = np.zeros(n, dtype=np.uint16)
        self.available = np.zeros(n, dtype=np.bool_)
        self.age_s = np.full(n, np.inf)
        self.loss_count = np.zeros(n, dtype=np.uint8)
        self.loss_cause = np.zeros(n, dtype=np.uint8)


class TorquePayload:
    """Wheel torques u (the paper's u: torque of each wheel on the body), SI.

    Used twice: controller -> fault_injection (commanded) and fault_injection ->
    command_conversion (after health scaling; the controller never sees that one).
    """
    __slots__ = ("n", "t_sample_s", "t_publish_s", "u_Nm", "enabled")

    def __init__(self, n: int):
        self.n = n
        self.t_sample_s = 0.0
        self.t_publish_s = 0.0
        self.u_Nm = np.zeros(n)
        self.enabled = np.ones(n, dtype=np.bool_)   # False: drive to be disabled (power stage off)


class DriveCommandPayload:
    """Command conversion -> wheel task: what is sent to each drive, SI, before spin sign."""
    __slots__ = ("n", "t_sample_s", "t_publish_s", "mode", "velocity_rad_s", "current_A",
                 "torque_Nm", "enabled")

    MODE_VELOCITY = 0
    MODE_CURRENT = 1
    MODE_TORQUE = 2

    def __init__(self, n: int):
        self.n = n
        self.t_sample_s = 0.0
        self.t_publish_s = 0.0
        self.mode = DriveCommandPayload.MODE_VELOCITY
        self.velocity_rad_s = np.zeros(n)
        self.current_A = np.zeros(n)
        self.torque_Nm = np.zeros(n)
        self.enabled = np.ones(n, dtype=np.bool_)


class ControllerTelemetryPayload:
    """Controller -> link_out / logs: adaptation state."""
    __slots__ = ("n", "t_sample_s", "theta_hat", "lambda_min", "icl_active", "residual_Nm",
                 "sigma_BR", "u_d_Nm", "steps")

    def __init__(self, n: int):
        self.n = n
        self.t_sample_s = 0.0
        self.theta_hat = np.ones(n)
        self.lambda_min = 0.0
        self.icl_active = False
        self.residual_Nm = np.zeros(3)
        self.sigma_BR = np.zeros(3)
        self.u_d_Nm = np.zeros(3)
        self.steps = 0


class TimingPayload:
    """Scheduler -> link_out: the timing figures every telemetry packet carries.

    ``controller_cycle`` is the scheduler's perf counter of the controller task (the scheduler
    writes its ``last`` / ``max`` every control tick; None: no scheduler or no controller, the
    figures are 0); the service puts it here once the scheduler is built. The other fields are
    refreshed by the service once per flush period, outside the cycle (floats: no allocation).
    """
    __slots__ = ("controller_cycle", "attitude_cycle", "latency_p99_us", "missed_ticks", "overruns")

    def __init__(self):
        self.controller_cycle = None
        self.attitude_cycle = None        # the attitude task's perf counter (None: no such task)
        self.latency_p99_us = 0.0
        self.missed_ticks = 0.0
        self.overruns = 0.0


class SystemStatePayload:
    """Shared system flags: safe mode and its reason, counted entries."""
    __slots__ = ("safe_mode", "safe_reason", "safe_entries", "task_exceptions")

    REASON_NONE = 0
    REASON_STALE_ESTIMATE = 1
    REASON_TASK_EXCEPTION = 2
    REASON_SHUTDOWN = 3
    REASON_WHEEL_LOST = 4        # a wheel became unavailable and wheels.on_wheel_lost is safe_mode
    REASON_ESTIMATOR_STARVED = 5      # the attitude task: no gyro sample for too many periods
    REASON_ESTIMATOR_DIVERGED = 6     # the attitude task: every vector measurement rejected, or P too large

    def __init__(self):
        self.safe_mode = False
        self.safe_reason = 0
        self.safe_entries = 0
        self.task_exceptions = 0


class SensorsPayload:
    """link_in -> attitude: the newest SENSORS message (what the spacecraft's sensors and GPS
    receiver gave, flightsw/link/wire.py), and the guidance reference the ground uplinks with
    it. Sample times are the sensors' own (simulation / GPS time, s); ``*_valid`` False: that
    sensor gave no sample (the sun sensor in eclipse, a dead gyro). ``seq`` as in
    :class:`EstimatePayload`; ``count`` the SENSORS messages received (a float: counting never
    allocates)."""
    __slots__ = ("t_sample_s", "t_publish_s", "seq", "count", "gyro_t_s", "gyro_rad_s",
                 "gyro_valid", "mag_t_s", "mag_B", "mag_valid", "sun_t_s", "sun_B", "sun_valid",
                 "gps_t_s", "r_N_m", "v_N_m_s", "gps_valid", "mode", "sigma_RN", "omega_RN_R",
                 "domega_RN_R", "mean_motion_rad_s")

    def __init__(self):
        self.t_sample_s = 0.0
        self.t_publish_s = 0.0
        self.seq = np.zeros(1, dtype=np.int64)
        self.count = 0.0
        self.gyro_t_s = -1.0
        self.gyro_rad_s = np.zeros(3)
        self.gyro_valid = False
        self.mag_t_s = -1.0
        self.mag_B = np.zeros(3)          # unit vector, body frame
        self.mag_valid = False
        self.sun_t_s = -1.0
        self.sun_B = np.zeros(3)          # unit vector, body frame
        self.sun_valid = False
        self.gps_t_s = -1.0
        self.r_N_m = np.zeros(3)
        self.v_N_m_s = np.zeros(3)
        self.gps_valid = False
        self.mode = 0
        self.sigma_RN = np.zeros(3)
        self.omega_RN_R = np.zeros(3)
        self.domega_RN_R = np.zeros(3)
        self.mean_motion_rad_s = 0.0


class AttitudeTelemetryPayload:
    """attitude -> link_out: the on-board estimator's state and health (the ATTITUDE report).

    ``active`` False (no attitude task): link_out sends no report. Counters are floats (no
    allocation). ``state``: 0 waiting for its first TRIAD, 1 running, 2 starved (no gyro),
    3 diverged. ``nis_mag`` / ``nis_sun``: the last normalised innovation squared of each
    sensor (the gate compares it with ``attitude.gate_nis``)."""
    __slots__ = ("active", "t_sample_s", "state", "vectors", "sigma_BN", "omega_BN_B", "bias_rad_s",
                 "att_sigma_rad", "nis_mag", "nis_sun", "mag_used", "mag_rejected", "sun_used",
                 "sun_rejected", "gyro_used", "gyro_missing_periods", "starved_entries",
                 "diverged_entries", "initialisations")

    STATE_WAITING = 0
    STATE_RUNNING = 1
    STATE_STARVED = 2
    STATE_DIVERGED = 3

    def __init__(self):
        self.active = False
        self.t_sample_s = 0.0
        self.state = 0
        # the four vectors are rows of one block, so the attitude task fills them in one call
        self.vectors = np.zeros((4, 3))
        self.sigma_BN = self.vectors[0]
        self.omega_BN_B = self.vectors[1]
        self.bias_rad_s = self.vectors[2]
        self.att_sigma_rad = self.vectors[3]
        self.nis_mag = 0.0
        self.nis_sun = 0.0
        self.mag_used = 0.0
        self.mag_rejected = 0.0
        self.sun_used = 0.0
        self.sun_rejected = 0.0
        self.gyro_used = 0.0
        self.gyro_missing_periods = 0.0
        self.starved_entries = 0.0
        self.diverged_entries = 0.0
        self.initialisations = 0.0
