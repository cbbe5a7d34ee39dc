"""Scenario files: everything one closed-loop run needs, as data.

A scenario is YAML, shipped ones live in ``ground/scenarios/`` and are selected by name
(``journal-case1``), any other by path. Keys::

    name: journal-case1
    description: ...
    satellite: {...}                 # the satellite file's content, or a path to one
                                     # (relative to the scenario file)
    controller: {...}                # a flightsw.config.ControllerConfig mapping; the model
                                     # keys it leaves out (inertia_kg_m2, spin_axes,
                                     # wheel_inertia_kg_m2, max_torque_Nm, bias_speeds_rad_s)
                                     # are taken from the satellite (perfect knowledge)
    fault_injection: [...]           # flightsw.config.FaultProfileConfig mappings (truth phi)
    command: {mode: velocity | current, deadband_compensation_A: 0}
    truth_effects: [...]             # ground.effects.TruthEffectConfig (off when empty)
    orbit: {a_m, e, i_rad, argp_rad, raan_rad, nu0_rad}
    schedule: [{start_s: 0, mode: inertial}, {start_s: 720, mode: nadir}, ...]
    duration_s: 4000
    control_period_s: 0.1
    max_step_s: 0.05                 # largest RK4 sub-step of the truth
    baseline: true                   # also run a non-adaptive controller (theta_hat held at
                                     # its initial value) for the torque comparison
    reference: {...}                 # the paper's own numbers, shown next to ours
    metrics: {settle_s: 730}         # see ground.report.run
    emulator: FILE                   # SIL/HIL-b: the emulator truth file (relative to the
                                     # scenario file) the run uses unless --emulator is given
    wheel_model: FILE                # HIL-b observer: the identified wheel model file (relative
                                     # to the scenario file) unless --wheel-model is given

Errors are ``ConfigError`` naming the file, the key path and the line.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from flightsw.config import (CanConfig, CommandConfig, ControllerConfig, FaultProfileConfig,
                             FlightConfig, LinkConfig, LoggingConfig, RateGroupConfig,
                             SchedulerConfig, TelemetryConfig, WheelsConfig)
from flightsw.configschema import ConfigError, build, read_yaml, rng
from ground.effects import TruthEffectConfig
from ground.guidance import ScheduleSegment
from ground.orbit import OrbitConfig
from ground.satellite import SatelliteConfig, build_satellite, line_of, load_satellite

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


@dataclass(frozen=True)
class MetricsConfig:
    settle_s: float = field(default=730.0, metadata=rng(ge=0))


@dataclass(frozen=True)
class ScenarioFile:
    name: str
    satellite: Any
    controller: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    fault_injection: tuple[FaultProfileConfig, ...] = ()
    command: CommandConfig = CommandConfig()
    truth_effects: tuple[TruthEffectConfig, ...] = ()
    orbit: OrbitConfig = OrbitConfig()
    schedule: tuple[ScheduleSegment, ...] = (ScheduleSegment(start_s=0.0, mode="inertial"),)
    duration_s: float = field(default=4000.0, metadata=rng(gt=0))
    control_period_s: float = field(default=0.1, metadata=rng(gt=0, le=10.0))
    max_step_s: float = field(default=0.05, metadata=rng(gt=0))
    baseline: bool = True
    torque_constant_Nm_per_A: float = field(default=0.0525, metadata=rng(gt=0))
    rated_torque_Nm: float = field(default=0.1, metadata=rng(gt=0))   # 0x6076: the CST command's per-mille base
    reference: dict[str, Any] = field(default_factory=dict)
    metrics: MetricsConfig = MetricsConfig()
    emulator: Optional[str] = None
    wheel_model: Optional[str] = None
    emulator_path: Optional[str] = None     # set by build_scenario: emulator resolved against the file
    wheel_model_path: Optional[str] = None  # set by build_scenario: wheel_model resolved likewise


@dataclass(frozen=True)
class Scenario:
    file: ScenarioFile
    satellite: SatelliteConfig
    controller: ControllerConfig
    flight: FlightConfig
    source: str

    def __getattr__(self, item):       # scenario.duration_s etc.
        return getattr(self.file, item)

    @property
    def n_wheels(self) -> int:
        return self.satellite.n_wheels


_MODEL_KEYS = ("inertia_kg_m2", "spin_axes", "wheel_inertia_kg_m2", "max_torque_Nm", "bias_speeds_rad_s")


def _err_with_line(e: ConfigError, data) -> ConfigError:
    if e.line is None:
        ln = line_of(data, e.key)
        if ln is not None:
            return ConfigError(e.file, e.key, e.reason, ln)
    return e


def build_scenario(data, file: str | Path) -> Scenario:
    try:
        sf = build(ScenarioFile, data, file)
    except ConfigError as e:
        raise _err_with_line(e, data) from None
    # satellite: inline mapping or a path relative to the scenario file
    if isinstance(sf.satellite, str):
        p = Path(sf.satellite)
        if not p.is_absolute():
            p = Path(file).resolve().parent / p
        sat = load_satellite(p)
    else:
        sat = build_satellite(sf.satellite, file, "satellite")
    n = sat.n_wheels
    ctl_data = dict(sf.controller)
    defaults = {"inertia_kg_m2": [list(r) for r in sat.inertia_kg_m2],
                "spin_axes": [list(a) for a in sat.wheels.spin_axes],
                "wheel_inertia_kg_m2": sat.wheels.inertia_kg_m2,
                "max_torque_Nm": sat.wheels.max_torque_Nm,
                "bias_speeds_rad_s": list(sat.initial.wheel_speed_rad_s or [0.0] * n)}
    for k in _MODEL_KEYS:
        ctl_data.setdefault(k, defaults[k])

    class _D(dict):
        pass
    d = _D(ctl_data)
    d.lines = getattr(sf.controller, "lines", {})
    try:
        ctl = build(ControllerConfig, d, file, "controller")
    except ConfigError as e:
        raise _err_with_line(e, data) from None
    if len(ctl.spin_axes) != n:
        raise ConfigError(file, "controller.spin_axes", f"{len(ctl.spin_axes)} axes for a satellite with {n} wheels",
                          line_of(data, "controller.spin_axes"))
    for i, p in enumerate(sf.fault_injection):
        if p.wheel > n:
            raise ConfigError(file, f"fault_injection[{i}].wheel", f"wheel {p.wheel} does not exist (1..{n})",
                              line_of(data, "fault_injection"))
    for i, e in enumerate(sf.truth_effects):
        if e.wheel is not None and e.wheel > n:
            raise ConfigError(file, f"truth_effects[{i}].wheel", f"wheel {e.wheel} does not exist (1..{n})",
                              line_of(data, "truth_effects"))
    for key, what in (("emulator", "emulator truth file"), ("wheel_model", "wheel model file")):
        v = getattr(sf, key)
        if v is None:
            continue
        ep = Path(v)
        if not ep.is_absolute():
            ep = Path(file).resolve().parent / ep
        if not ep.is_file():
            raise ConfigError(file, key, f"no such {what}: {ep}", line_of(data, key))
        sf = dataclasses.replace(sf, **{f"{key}_path": str(ep)})
    if sf.max_step_s > sf.control_period_s:
        raise ConfigError(file, "max_step_s", "must not exceed control_period_s", line_of(data, "max_step_s"))
    wheels = WheelsConfig(node_ids=tuple(range(1, n + 1)), directions=(1,) * n,
                          command_mode=sf.command.mode,
                          torque_constant_Nm_per_A=sf.torque_constant_Nm_per_A,
                          rated_torque_Nm=sf.rated_torque_Nm,
                          rotor_inertia_kg_m2=sat.wheels.inertia_kg_m2,
                          max_torque_Nm=sat.wheels.max_torque_Nm,
                          max_speed_rad_s=sat.wheels.max_speed_rad_s)
    sched = SchedulerConfig(**schedule_for(sf.control_period_s), clock="lockstep", policy="other",
                            mlockall=False)
    flight = FlightConfig(scheduler=sched, telemetry=TelemetryConfig(port=0),
                          logging=LoggingConfig(dir="."), link=LinkConfig(enabled=False),
                          can=CanConfig(), wheels=wheels, controller=ctl,
                          fault_injection=sf.fault_injection, command=sf.command,
                          source=str(file))
    return Scenario(file=sf, satellite=sat, controller=ctl, flight=flight, source=str(file))


# the shipped flight config: the rate groups of the flight the ground starts (and of its copy)
SHIPPED_FLIGHT_CONFIG = Path(__file__).resolve().parents[1] / "config" / "flightsw.yaml"


def schedule_for(control_period_s: float) -> dict:
    """The shipped config's rate groups (:data:`SHIPPED_FLIGHT_CONFIG`: names, tasks, divisors,
    offsets) on a control period: the base period is the control period over the divisor of
    the group that runs the controller, the budgets scale with it. ``base_period_s`` and
    ``rate_groups`` (:class:`flightsw.config.RateGroupConfig`)."""
    shipped = read_yaml(SHIPPED_FLIGHT_CONFIG)["scheduler"]
    control = next(g for g in shipped["rate_groups"] if "controller" in g["tasks"])
    base_s = control_period_s / control["divisor"]
    scale = base_s / shipped["base_period_s"]
    groups = tuple(RateGroupConfig(**{**g, "tasks": tuple(g["tasks"]), "budget_s": g["budget_s"] * scale})
                   for g in shipped["rate_groups"])
    return {"base_period_s": base_s, "rate_groups": groups}


def flight_schedule(sc) -> dict:
    """:func:`schedule_for` the scenario's control period, as the flight YAML's mapping."""
    s = schedule_for(sc.file.control_period_s)
    return {"base_period_s": s["base_period_s"],
            "rate_groups": [{"name": g.name, "divisor": g.divisor, "offset": g.offset,
                             "tasks": list(g.tasks), "budget_s": g.budget_s} for g in s["rate_groups"]]}


def wheel_period_s(sc) -> float:
    """The wheel task's period (the SYNC period) in the scenario's flight schedule."""
    s = schedule_for(sc.file.control_period_s)
    return s["base_period_s"] * next(g.divisor for g in s["rate_groups"] if "wheels" in g.tasks)


def resolve(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists() or "/" in name_or_path:
        return p
    q = SCENARIO_DIR / f"{name_or_path}.yaml"
    if not q.exists():
        import difflib
        near = difflib.get_close_matches(name_or_path, available(), n=1)
        hint = f"did you mean {near[0]!r}? " if near else ""
        raise ConfigError(name_or_path, "scenario", f"no such scenario ({hint}shipped: "
                          + ", ".join(available()) + "; or give a path to a .yaml file)")
    return q


def available() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml") if not p.stem.startswith("satellite-"))


def load_scenario(name_or_path: str) -> Scenario:
    path = resolve(name_or_path)
    return build_scenario(read_yaml(path), path)


def with_controller(sc: Scenario, **changes) -> Scenario:
    """A copy with controller fields replaced (e.g. for the non-adaptive baseline)."""
    ctl = dataclasses.replace(sc.controller, **changes)
    flight = dataclasses.replace(sc.flight, controller=ctl)
    return dataclasses.replace(sc, controller=ctl, flight=flight)


def with_effects(sc: Scenario, effects: tuple[TruthEffectConfig, ...]) -> Scenario:
    return dataclasses.replace(sc, file=dataclasses.replace(sc.file, truth_effects=effects))
