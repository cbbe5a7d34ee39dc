"""The flight service's configuration: one YAML file -> typed, frozen objects.

Validated once, at start (``load_flight_config``); a bad file fails with the file, the key
path and the reason before anything moves (see :mod:`flightsw.configschema`).

Each section class belongs to the part of the system named in its docstring; add fields to
your own section only. Units are SI unless the name says otherwise.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional, Union

from flightsw.configschema import ConfigError, build, load, read_yaml, rng
from flightsw.effects import effects as table_effects

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


@dataclass(frozen=True)
class RateGroupConfig:
    """One rate group: runs every ``divisor`` base ticks, at tick offset ``offset``."""
    name: str
    divisor: int = field(default=1, metadata=rng(ge=1))
    offset: int = field(default=0, metadata=rng(ge=0))
    tasks: tuple[str, ...] = ()
    budget_s: float = field(default=0.01, metadata=rng(gt=0))

    def validate(self):
        if self.offset >= self.divisor:
            raise ValueError(f"offset: must be < divisor ({self.divisor}), got {self.offset}")


# the control chain, in the order its period is looked up (SchedulerConfig.control_period_s)
CONTROL_CHAIN = ("controller", "link_in", "fault_injection", "command_conversion", "flight_log", "attitude")


@dataclass(frozen=True)
class SchedulerConfig:
    """Flight core: the fixed-rate scheduler and its real-time set-up."""
    base_period_s: float = field(default=0.05, metadata=rng(gt=0, le=10.0))
    clock: Literal["wall", "lockstep"] = "wall"
    cpu_affinity: tuple[int, ...] = ()          # empty: leave as inherited (outside the allowed set:
                                                # check-config warns, the service refuses to start)
    policy: Literal["fifo", "other"] = "fifo"
    priority: int = field(default=80, metadata=rng(ge=1, le=99))
    mlockall: bool = True
    gc_gen0_in_slack: bool = False
    warm_up: bool = True        # compile every flight kernel before READY=1 (flightsw.warmup.warm_up)
    lockstep_timeout_s: float = field(default=0.1, metadata=rng(gt=0, le=60.0))  # one wait on the sim clock
    # lockstep: a tick due at most this far past the simulation time runs without waiting (the
    # wheel ticks between two estimates run while the ground integrates; flightsw/clock.py)
    lockstep_lead_s: float = field(default=0.0, metadata=rng(ge=0, le=60.0))
    # parameters of the test/bench tasks of flightsw.tasks.testing (sleep_s, raise_at_s, ...)
    testing: dict[str, float] = field(default_factory=dict)
    rate_groups: tuple[RateGroupConfig, ...] = (
        RateGroupConfig(name="control", divisor=2, offset=0,
                        tasks=("link_in", "controller", "fault_injection", "command_conversion"),
                        budget_s=0.02),
        RateGroupConfig(name="io", divisor=1, offset=0, tasks=("wheels", "link_out"),
                        budget_s=0.01),
    )

    def period_of(self, task: str) -> float | None:
        """Period (s) of the rate group that runs ``task``; None when no rate group lists it."""
        for g in self.rate_groups:
            if task in g.tasks:
                return self.base_period_s * g.divisor
        return None

    @property
    def control_period_s(self) -> float:
        """THE control period (s), the one definition every task, the MIL loop and the warm-up use:
        the period of the rate group that runs ``controller``; without a controller, that of the
        first of the control chain's other tasks the rate groups list; else the base period."""
        for task in CONTROL_CHAIN:
            p = self.period_of(task)
            if p is not None:
                return p
        return self.base_period_s

    def validate(self):
        ncpu = os.cpu_count() or 1
        for i, c in enumerate(self.cpu_affinity):
            if c < 0 or c >= ncpu:
                raise ValueError(f"cpu_affinity[{i}]: CPU {c} does not exist (this machine has 0..{ncpu - 1})")
        if len(set(self.cpu_affinity)) != len(self.cpu_affinity):
            raise ValueError("cpu_affinity: duplicate CPU")
        from flightsw.topology import known_task_names   # lazy: topology imports no config
        known = known_task_names()
        for i, g in enumerate(self.rate_groups):
            for j, t in enumerate(g.tasks):
                if t not in known:
                    raise ValueError(f"rate_groups[{i}].tasks[{j}]: unknown task {t!r} "
                                     f"(known: {', '.join(sorted(known))})")
        names = [g.name for g in self.rate_groups]
        if len(set(names)) != len(names):
            raise ValueError("rate_groups: duplicate rate group names")
        for i, g in enumerate(self.rate_groups):
            if any(g.name in h.tasks for h in self.rate_groups):
                # perf counters are "<group>: cycle" and "<task>: cycle": the names must differ
                raise ValueError(f"rate_groups[{i}].name: {g.name!r} is also a task name")
        tasks = [t for g in self.rate_groups for t in g.tasks]
        if len(set(tasks)) != len(tasks):
            raise ValueError("rate_groups: a task is listed in more than one rate group")
        for i, g in enumerate(self.rate_groups):
            if "link_in" in g.tasks and self.lockstep_lead_s >= self.base_period_s * g.divisor - 1e-9:
                raise ValueError(f"lockstep_lead_s: {self.lockstep_lead_s:g} s must be shorter than the period "
                                 f"of rate_groups[{i}] ({g.name!r}, with link_in: "
                                 f"{self.base_period_s * g.divisor:g} s), or it would run before its estimate")


@dataclass(frozen=True)
class TelemetryConfig:
    """Flight core: the once-per-second timing summary datagram (see flightsw.telemetry)."""
    host: str = "127.0.0.1"
    port: int = field(default=47300, metadata=rng(ge=0, le=65535))   # 0: off
    period_s: float = field(default=1.0, metadata=rng(gt=0))

    def validate(self):
        if not self.host.strip():
            raise ValueError("host: must not be empty")


@dataclass(frozen=True)
class LoggingConfig:
    """Flight core: where the wheel log and per-cycle telemetry records go."""
    dir: str = "/var/lib/flightsw/logs"
    level: Literal["debug", "info", "warning", "error"] = "info"
    # 0.5 s: with the housekeeping granularity (one tick) and the row age (one control period)
    # a SIGKILL then loses well under the last second of records
    flush_period_s: float = field(default=0.5, metadata=rng(gt=0))
    record_capacity: int = field(default=256, metadata=rng(ge=16))


@dataclass(frozen=True)
class LinkConfig:
    """Link: authenticated UDP between groundsim and flightsw (flightsw/link/, tasks/link.py).

    Estimates arrive on bind_host:bind_port; telemetry goes to ground_host:ground_port.
    key_file: the pre-shared HMAC-SHA256 key file (mode 0600; format and key rotation in
    flightsw/link/auth.py). allow_sources: accepted senders, "host" or "host:port" (empty: any).
    replay_window: sequence numbers accepted out of order behind the newest.
    stale_after_periods: control periods without a valid estimate before safe mode.
    recover_after_packets: valid estimates needed to leave that safe mode.
    max_age_s: |receiver wall clock - packet timestamp| above this is "stale" (hosts synced).
    poll_budget_s: the time one poll may spend reading datagrams (bounded work per cycle).
    """
    enabled: bool = False
    bind_host: str = "127.0.0.1"
    bind_port: int = field(default=47200, metadata=rng(ge=0, le=65535))
    ground_host: str = "127.0.0.1"
    ground_port: int = field(default=47201, metadata=rng(ge=0, le=65535))
    key_file: Optional[str] = None
    allow_sources: tuple[str, ...] = ()
    replay_window: int = field(default=64, metadata=rng(ge=1, le=4096))
    stale_after_periods: float = field(default=3.0, metadata=rng(gt=0))
    recover_after_packets: int = field(default=3, metadata=rng(ge=1))
    max_age_s: float = field(default=1.0, metadata=rng(gt=0))
    # time one link_in poll may spend reading datagrams (per socket: the ground's, then at most
    # 64 from anywhere else); a flood of packets spoofing the ground's address costs this per poll
    poll_budget_s: float = field(default=0.002, metadata=rng(gt=0, le=0.1))

    def validate(self):
        if self.enabled and not self.key_file:
            raise ValueError("key_file: required when the link is enabled")
        if len(self.allow_sources) > 16:
            raise ValueError("allow_sources: at most 16 entries")
        for i, e in enumerate(self.allow_sources):
            host, sep, port = e.rpartition(":")
            if not sep:
                host, port = e, "0"
            if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
                raise ValueError(f"allow_sources[{i}]: expected 'host' or 'host:port', got {e!r}")


@dataclass(frozen=True)
class CanConfig:
    """Wheels: the CAN interface, by its python-can name (:mod:`flightsw.canbus` opens it).

    ``options`` are the interface's own keyword arguments. The emulated drives are the
    interface ``rwhil-emulated`` (a plugin of the simulation side, not of this package), with
    ``options: {truth: builtin}`` or an emulator truth YAML."""
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = field(default=1_000_000, metadata=rng(ge=10_000, le=1_000_000))
    options: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class WheelCalibrationConfig:
    """Per-node calibration applied at the wheel task (identity by default): the speed a drive
    reports is multiplied by ``speed_scale`` (and velocity commands divided by it); its current
    becomes ``current_scale * I + current_offset_A`` (current commands inverted accordingly)."""
    node_id: int = field(metadata=rng(ge=1, le=127))
    speed_scale: float = field(default=1.0, metadata=rng(gt=0))
    current_scale: float = field(default=1.0, metadata=rng(gt=0))
    current_offset_A: float = field(default=0.0, metadata=rng(ge=-1.0, le=1.0))


@dataclass(frozen=True)
class WheelsConfig:
    """Wheels: the drives, motor data and the wheel task."""
    node_ids: tuple[int, ...] = (1, 2, 3, 4)
    directions: tuple[int, ...] = (1, 1, 1, 1)
    command_mode: Literal["velocity", "current", "torque"] = "velocity"
    torque_constant_Nm_per_A: float = field(default=0.0525, metadata=rng(gt=0))
    rotor_inertia_kg_m2: float = field(default=8.1e-5, metadata=rng(gt=0))
    max_torque_Nm: float = field(default=0.05, metadata=rng(gt=0))
    max_speed_rad_s: float = field(default=366.0, metadata=rng(gt=0))
    max_current_A: float = field(default=5.0, metadata=rng(gt=0, le=15.0))
    heartbeat_producer_ms: int = field(default=100, metadata=rng(ge=10, le=65535))
    master_heartbeat_ms: int = field(default=100, metadata=rng(ge=10, le=65535))
    consumer_heartbeat_ms: int = field(default=300, metadata=rng(ge=10, le=65535))
    bringup_timeout_s: float = field(default=2.0, metadata=rng(gt=0))
    master_node_id: int = field(default=127, metadata=rng(ge=1, le=127))   # id of the master's heartbeat (0x700 + id)
    rated_torque_Nm: float = field(default=0.1, metadata=rng(gt=0))        # written to 0x6076: CST per-mille base
    quick_stop_decel_rad_s2: float = field(default=500.0, metadata=rng(gt=0))
    max_fault_resets: int = field(default=3, metadata=rng(ge=0))
    calibration: tuple[WheelCalibrationConfig, ...] = ()
    # what the flight does when a wheel becomes unavailable (wheel_lost event): continue on the
    # remaining wheels (the ICL law sees that wheel deliver nothing), or safe mode, held until
    # every wheel is back (flightsw.modes, REASON_WHEEL_LOST)
    on_wheel_lost: Literal["continue", "safe_mode"] = "continue"

    def validate(self):
        if len(self.directions) != len(self.node_ids):
            raise ValueError("directions: must have one entry per node id")
        for i, d in enumerate(self.directions):
            if d not in (1, -1):
                raise ValueError(f"directions[{i}]: must be 1 or -1, got {d}")
        for i, n in enumerate(self.node_ids):
            if not 1 <= n <= 127:
                raise ValueError(f"node_ids[{i}]: CANopen node ids are 1..127, got {n}")
        if len(set(self.node_ids)) != len(self.node_ids):
            raise ValueError("node_ids: duplicate node id")
        seen = set()
        for i, c in enumerate(self.calibration):
            if c.node_id not in self.node_ids:
                raise ValueError(f"calibration[{i}]: node {c.node_id} is not in node_ids {list(self.node_ids)}")
            if c.node_id in seen:
                raise ValueError(f"calibration[{i}]: node {c.node_id} calibrated twice")
            seen.add(c.node_id)
        if self.master_node_id in self.node_ids:
            raise ValueError(f"master_node_id: {self.master_node_id} is also a drive's node id")


@dataclass(frozen=True)
class EffectConfig:
    """A model effect known to the controller: a name and parameter keys of the effect table
    (flightsw/effects.py, layer ``controller``; checked by ControllerConfig.validate).

    Parameter values are numbers, or a list of numbers (``constant_torque`` {torque_Nm: [x, y, z]}).
    ``wheel`` null on a friction effect means every wheel.
    """
    name: str
    wheel: Optional[int] = None        # 1-based, or null for spacecraft-wide effects
    parameters: dict[str, Union[float, tuple[float, ...]]] = field(default_factory=dict)


@dataclass(frozen=True)
class ControllerConfig:
    """Controller: the adaptive ICL law (docs/design.md §2), gains and the spacecraft model."""
    inertia_kg_m2: Mat3 = ((0.30, 0.0, 0.0), (0.0, 0.42, 0.0), (0.0, 0.0, 0.42))
    spin_axes: tuple[Vec3, ...] = field(default=(
        (0.5774, 0.5774, 0.5774), (-0.5774, 0.5774, 0.5774),
        (0.5774, -0.5774, 0.5774), (-0.5774, -0.5774, 0.5774)), metadata=rng(unit_norm=True))
    wheel_inertia_kg_m2: float = field(default=8.1e-5, metadata=rng(gt=0))
    max_torque_Nm: float = field(default=0.05, metadata=rng(gt=0))
    K: float = field(default=0.01, metadata=rng(gt=0))
    alpha: float = field(default=0.03, metadata=rng(gt=0))
    beta: float = field(default=5e-3, metadata=rng(gt=0))
    gamma: float = field(default=100.0, metadata=rng(gt=0))
    k_icl: float = field(default=10.0, metadata=rng(ge=0))
    lambda_bar: float = field(default=1e-7, metadata=rng(gt=0))
    theta_min: float = field(default=0.0, metadata=rng(ge=0))
    theta_max: float = field(default=1.5, metadata=rng(gt=0))
    theta_init: float = field(default=1.0, metadata=rng(gt=0))
    icl_mode: Literal["accumulate", "truncate"] = "accumulate"
    reset_period_s: float = field(default=0.0, metadata=rng(ge=0))   # 0: never
    integrator: Literal["euler", "rk2"] = "euler"
    null_space_gain: float = field(default=0.0, metadata=rng(ge=0))
    bias_speeds_rad_s: tuple[float, ...] = (100.0, -100.0, -100.0, 100.0)
    effects: tuple[EffectConfig, ...] = ()
    # plausibility gate of the controller task (flightsw/tasks/controller.py): estimates whose
    # rate / attitude changed more than margin x what the wheels can do are rejected (0: off)
    plausibility_margin: float = field(default=10.0, metadata=rng(ge=0))
    plausibility_rate_floor_rad_s: float = field(default=0.01, metadata=rng(ge=0))
    plausibility_attitude_floor_rad: float = field(default=0.05, metadata=rng(ge=0))
    # journal case 5 (flightsw/control/icl.py): off by default
    icl_forgetting_s: float = field(default=0.0, metadata=rng(ge=0))        # 0: no forgetting
    null_excitation_rad_s: float = field(default=0.0, metadata=rng(ge=0))   # 0: no null-motion excitation
    null_excitation_period_s: float = field(default=60.0, metadata=rng(gt=0))
    # residual gate of the excitation: amplitude x r2 / (r2 + ref^2), r2 the low-pass (time constant: the
    # excitation period) of |residual_Nm|^2, the torque the model does not explain (0: full amplitude always)
    null_excitation_residual_ref_Nm: float = field(default=0.0, metadata=rng(ge=0))
    # tracking a health that changes (docs/health-tracking.md), off by default: the ICL memory
    # shortens from icl_forgetting_s towards icl_forgetting_min_s with the residual's misfit gain
    # r2 / (r2 + ref^2) (needs icl_forgetting_s and null_excitation_residual_ref_Nm), and the
    # normalised ICL gain (S_YY + lambda_bar I)^-1 (S_YU - S_YY theta_hat) / icl_convergence_s
    # replaces gamma k_icl (S_YU - S_YY theta_hat); gamma k_icl = 0 still means no ICL term
    icl_forgetting_min_s: float = field(default=0.0, metadata=rng(ge=0))    # 0: memory icl_forgetting_s always
    icl_convergence_s: float = field(default=0.0, metadata=rng(ge=0))       # 0: the gain gamma k_icl

    def validate(self):
        n = len(self.spin_axes)
        if self.icl_forgetting_min_s > 0:
            if not self.icl_forgetting_s > 0:
                raise ValueError("icl_forgetting_min_s: needs icl_forgetting_s > 0 (the memory it shortens)")
            if self.icl_forgetting_min_s > self.icl_forgetting_s:
                raise ValueError(f"icl_forgetting_min_s: must not exceed icl_forgetting_s "
                                 f"({self.icl_forgetting_s:g} s), got {self.icl_forgetting_min_s:g}")
            if not self.null_excitation_residual_ref_Nm > 0:
                raise ValueError("icl_forgetting_min_s: needs null_excitation_residual_ref_Nm > 0 "
                                 "(the residual level that sets the misfit gain)")
        if len(self.bias_speeds_rad_s) != n:
            raise ValueError(f"bias_speeds_rad_s: must have {n} entries (one per spin axis)")
        if self.theta_min >= self.theta_max:
            raise ValueError("theta_min: must be below theta_max")
        if not self.theta_min <= self.theta_init <= self.theta_max:
            raise ValueError("theta_init: must lie in [theta_min, theta_max]")
        # the effects the controller can model (flightsw/effects.py, layer "controller"): their
        # required and optional parameters, each with its size (1: a number, 3: a list)
        table = table_effects("controller")
        known = {n: {k: e.param(k).size for k in e.required("controller")} for n, e in table.items()}
        optional = {n: {k: e.param(k).size for k in e.optional("controller")} for n, e in table.items()}
        for i, e in enumerate(self.effects):
            if e.name not in known:
                raise ValueError(f"effects[{i}].name: the controller does not model {e.name!r} "
                                 f"(known: {', '.join(known)})")
            if e.wheel is not None and not 1 <= e.wheel <= n:
                raise ValueError(f"effects[{i}].wheel: {e.wheel} is not in 1..{n}")
            allowed = {**known[e.name], **optional.get(e.name, {})}
            for k, v in e.parameters.items():
                if k not in allowed:
                    raise ValueError(f"effects[{i}].parameters.{k}: unknown parameter for {e.name} "
                                     f"(known: {', '.join(allowed) or 'none'})")
                size = len(v) if isinstance(v, tuple) else 1
                if size != allowed[k] or (allowed[k] == 1 and isinstance(v, tuple)):
                    what = "a number" if allowed[k] == 1 else f"a list of {allowed[k]} numbers"
                    raise ValueError(f"effects[{i}].parameters.{k}: must be {what}")
            for k in known[e.name]:
                if k not in e.parameters:
                    raise ValueError(f"effects[{i}].parameters.{k}: missing (required by {e.name})")


@dataclass(frozen=True)
class FaultProfileConfig:
    """Fault injection: the health profile phi(t) of one wheel (1-based)."""
    wheel: int = field(metadata=rng(ge=1))
    kind: Literal["constant", "step", "ramp", "log_decay", "intermittent", "stuck", "disabled"]
    value: float = field(default=1.0, metadata=rng(ge=0, le=1.0))     # final / constant health
    start_s: float = field(default=0.0, metadata=rng(ge=0))
    duration_s: float = field(default=0.0, metadata=rng(ge=0))        # ramp length, intermittent on-time
    period_s: float = field(default=0.0, metadata=rng(ge=0))          # intermittent period


@dataclass(frozen=True)
class CommandConfig:
    """Command conversion: torque -> velocity or current commands for the drives."""
    mode: Literal["velocity", "current"] = "velocity"
    deadband_compensation_A: float = field(default=0.0, metadata=rng(ge=0))
    # current mode: "sign" adds sign(I) * deadband_compensation_A (the seed's law);
    # "model" inverts the identified drive model: motor current for -u plus the friction at the
    # measured speed, then the deadband inverse, linear within +-deadband_smoothing_A (continuous)
    deadband_inverse: Literal["sign", "model"] = "sign"
    deadband_smoothing_A: float = field(default=0.001, metadata=rng(gt=0))
    coulomb_friction_Nm: float = field(default=0.0, metadata=rng(ge=0))            # identified
    viscous_friction_Nm_s_per_rad: float = field(default=0.0, metadata=rng(ge=0))   # identified


@dataclass(frozen=True)
class AttitudeConfig:
    """Attitude task: the on-board MEKF (flightsw/tasks/attitude.py), its sensors' noise, its
    health rules and the epoch of its reference models (flightsw/estimation/refmodels.py).

    Noise as the ground's sensor models name it (gyro angle / rate random walk, magnetometer
    nT, sun sensor rad). gate_nis: a vector measurement whose normalised innovation squared is
    above this is rejected. 64 (8 sigma): in slews the filter is overconfident (most likely the
    gyro's zero-order hold under angular acceleration, which its process noise leaves out) and
    honest samples exceed the chi-square points (16.27, the 99.9 % point with 3 degrees of freedom, rejected 190 of 8000
    honest magnetometer samples in paper-hil; 64 rejects 4; docs/attitude-on-board.md).
    Starved: no new gyro sample for gyro_starved_after_periods control periods -> safe mode
    (REASON_ESTIMATOR_STARVED), left after gyro_recover_after_periods periods with samples.
    Diverged: reject_limit consecutive rejections of the magnetometer and of the sun sensor
    alike, or an attitude standard deviation above att_sigma_max_rad -> safe mode
    (REASON_ESTIMATOR_DIVERGED) and a new TRIAD; left after recover_after_updates accepted
    updates. gmst0_rad: Earth rotation angle at GPS time 0; sun_direction_N: the sun at GPS
    time 0 (the ephemeris upload), moved by the almanac's ecliptic motion from sun_epoch_jd
    when sun_motion."""
    gyro_arw: float = field(default=1e-5, metadata=rng(gt=0))
    gyro_rrw: float = field(default=1e-7, metadata=rng(gt=0))
    mag_noise_nT: float = field(default=20.0, metadata=rng(gt=0))
    sun_noise_rad: float = field(default=0.0017453292519943296, metadata=rng(gt=0))
    att_sigma0_rad: float = field(default=0.017453292519943295, metadata=rng(gt=0))
    bias_sigma0_rad_s: float = field(default=1e-3, metadata=rng(gt=0))
    gate_nis: float = field(default=64.0, metadata=rng(gt=0))
    gyro_starved_after_periods: int = field(default=5, metadata=rng(ge=1))
    gyro_recover_after_periods: int = field(default=5, metadata=rng(ge=1))
    reject_limit: int = field(default=8, metadata=rng(ge=1))
    att_sigma_max_rad: float = field(default=0.08726646259971647, metadata=rng(gt=0))
    recover_after_updates: int = field(default=4, metadata=rng(ge=1))
    gmst0_rad: float = 0.0
    sun_direction_N: Vec3 = (0.6, 0.7, 0.387298334620742)
    sun_epoch_jd: float = field(default=2451545.0, metadata=rng(gt=0))
    sun_motion: bool = True

    def validate(self):
        n2 = sum(v * v for v in self.sun_direction_N)
        if abs(n2 - 1.0) > 1e-6:
            raise ValueError(f"sun_direction_N: must be a unit vector, norm is {n2 ** 0.5:.6f}")


@dataclass(frozen=True)
class FlightConfig:
    scheduler: SchedulerConfig = SchedulerConfig()
    telemetry: TelemetryConfig = TelemetryConfig()
    logging: LoggingConfig = LoggingConfig()
    link: LinkConfig = LinkConfig()
    can: CanConfig = CanConfig()
    wheels: WheelsConfig = WheelsConfig()
    controller: ControllerConfig = ControllerConfig()
    fault_injection: tuple[FaultProfileConfig, ...] = ()
    command: CommandConfig = CommandConfig()
    attitude: AttitudeConfig = AttitudeConfig()
    source: str = ""      # the file it came from (filled by load_flight_config)

    def validate(self):
        n = len(self.controller.spin_axes)
        if len(self.wheels.node_ids) != n:
            raise ValueError(f"wheels: {len(self.wheels.node_ids)} node ids for {n} spin axes")
        for i, p in enumerate(self.fault_injection):
            if p.wheel > n:
                raise ValueError(f"fault_injection[{i}]: wheel {p.wheel} does not exist (1..{n})")


HARDWARE_KEYS = ("interface",)      # can.*: what drives the wheels, stated in the file
# the interfaces whose drives are emulated (announced as such; the flight imports none of them)
EMULATED_INTERFACES = ("rwhil-emulated",)


def load_flight_config(path: str | Path, require_hardware: bool = False) -> FlightConfig:
    """Read and validate the service's YAML file. Raises ConfigError.

    An empty file is an error. ``require_hardware`` (the service and ``check-config``): when
    the rate groups run the ``wheels`` task, ``can.interface`` must be stated in the file (no
    silent default between real drives and emulated ones)."""
    data = read_yaml(path)
    if data is None or data == {}:
        raise ConfigError(path, "", "empty config file (nothing to run: see config/flightsw.yaml)")
    if isinstance(data, dict) and "source" in data:
        raise ConfigError(path, "source", "reserved key")
    can_data = data.get("can") if isinstance(data, dict) else None
    if isinstance(can_data, dict) and "emulator" in can_data:
        raise ConfigError(path, "can.emulator", "no such key: the emulated drives are the CAN interface "
                          "rwhil-emulated (can.interface: rwhil-emulated, can.options.truth: builtin "
                          "or a truth YAML); real drives need nothing more than their interface")
    cfg = build(FlightConfig, data, path)
    if require_hardware and runs_wheels(cfg):
        can = data.get("can") if isinstance(data, dict) else None
        for key in HARDWARE_KEYS:
            if not isinstance(can, dict) or key not in can:
                raise ConfigError(path, f"can.{key}", "required (the hardware choice has no default): "
                                  "interface socketcan/... for real drives, or interface "
                                  "rwhil-emulated (options.truth: builtin or a truth YAML) for "
                                  "emulated ones")
    return FlightConfig(**{**{f: getattr(cfg, f) for f in cfg.__dataclass_fields__}, "source": str(path)})


def runs_wheels(cfg: FlightConfig) -> bool:
    return any("wheels" in g.tasks for g in cfg.scheduler.rate_groups)


def emulated_hardware(cfg: FlightConfig) -> str | None:
    """None for real drives on a real bus; else what is emulated, in words (for announcements)."""
    if not runs_wheels(cfg):
        return None
    c = cfg.can
    parts = []
    if c.interface == "virtual":
        parts.append(f"virtual CAN bus {c.channel!r}")
    if c.interface in EMULATED_INTERFACES:
        parts.append(f"emulated drives ({c.options.get('truth', 'builtin')})")
    return ", ".join(parts) if parts else None


__all__ = ["ConfigError", "FlightConfig", "load_flight_config", "build", "load", "emulated_hardware"]
