"""The topology: THE ONLY place that builds tasks and wires ports (after F Prime's topology).

``build(cfg, clock, log)`` creates one :class:`Ports` (one instance of every payload of
:mod:`flightsw.ports`, sized for the N wheels of the config), one :class:`BuildContext`, then
every task named in ``cfg.scheduler.rate_groups`` through its builder, in declared order.
Every task graph is built here: the service (all configured tasks), the MIL loop and the
ground's copy of the controller in SIL (``tasks=CONTROL_LAW_TASKS``), the bench cycle rig, the
bench's allocation factories (one task each) and the warm-up
(``link=`` an endpoint that sends nothing). ``tasks=`` builds a subset of the configured
tasks, still in the rate groups' order.

A builder is ``build(cfg: FlightConfig, ports: Ports, ctx: BuildContext) -> Task`` found by
name in :data:`TASK_BUILDERS` (``"module:function"``, imported lazily, so a config that
only lists existing tasks runs even while other task modules are still being written) or
registered at run time with :func:`register_task` (tests). Tasks never look each other up;
they receive the ports they read and write from their builder.

:data:`PORT_MAP` is the whole truth of what flows between tasks: for each port (attribute of
:class:`Ports`), its payload class, the tasks that write it and the tasks that read it
(``tests/test_topology.py`` checks every task against it). The control period every task
uses is ``cfg.scheduler.control_period_s`` (:mod:`flightsw.config`).

The context carries what builders share, as declared fields only (see :class:`BuildContext`).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from flightsw.modes import ModeManager
from flightsw.ports import (AttitudeTelemetryPayload, ControllerTelemetryPayload, DriveCommandPayload,
                            EstimatePayload, SensorsPayload, SystemStatePayload, TimingPayload,
                            TorquePayload, WheelStatePayload)

TASK_BUILDERS: dict[str, str] = {
    "link_in": "flightsw.tasks.link:build_link_in",
    "attitude": "flightsw.tasks.attitude:build",
    "controller": "flightsw.tasks.controller:build",
    "fault_injection": "flightsw.tasks.fault_injection:build",
    "command_conversion": "flightsw.tasks.command_conversion:build",
    "wheels": "flightsw.tasks.wheels:build",
    "link_out": "flightsw.tasks.link:build_link_out",
    "flight_log": "flightsw.tasks.flight_log:build",
    # test and bench tasks (flightsw.tasks.testing; parameters in scheduler.testing)
    "idle": "flightsw.tasks.testing:build_idle",
    "sleep": "flightsw.tasks.testing:build_sleep",
    "raise": "flightsw.tasks.testing:build_raise",
    "record": "flightsw.tasks.testing:build_record",
}

_RUNTIME_BUILDERS: dict[str, Callable] = {}


class TopologyError(RuntimeError):
    """A task cannot be built (unknown name, module not written yet, builder failed)."""


def register_task(name: str, builder: Callable | str) -> None:
    """Register a builder (callable or "module:function") under a task name, e.g. in tests."""
    _RUNTIME_BUILDERS[name] = builder


def unregister_task(name: str) -> None:
    _RUNTIME_BUILDERS.pop(name, None)


def known_task_names() -> set[str]:
    return set(TASK_BUILDERS) | set(_RUNTIME_BUILDERS)


# the tasks that run the control law, in the service's order: what the MIL loop steps and the
# ground's copy of the controller in SIL (ground/mil.py, ground/sil.py)
CONTROL_LAW_TASKS = ("controller", "fault_injection", "command_conversion")


@dataclass(frozen=True)
class Port:
    """One payload between tasks: who writes it, who reads it (task names)."""
    payload: type
    sized: bool                      # constructed with the number of wheels
    writers: tuple[str, ...]
    readers: tuple[str, ...]
    note: str = ""


# Port name -> declaration: THE port map. Nothing else flows between tasks. In MIL (and the
# ground's controller copy in SIL) the ground loop writes ``estimate`` and ``wheel_state`` in
# place of link_in and wheels.
PORT_MAP: dict[str, Port] = {
    "estimate": Port(EstimatePayload, False, writers=("link_in", "attitude"),
                     readers=("controller", "flight_log", "link_out"),
                     note="the newest valid estimate, its time and wire sequence (seq): from an "
                          "ESTIMATE (link_in) or the on-board MEKF (attitude)"),
    "sensors": Port(SensorsPayload, False, writers=("link_in",), readers=("attitude",),
                    note="the newest SENSORS message: gyro, magnetometer, sun sensor, GPS, reference"),
    "attitude_tlm": Port(AttitudeTelemetryPayload, False, writers=("attitude",), readers=("link_out",),
                         note="the on-board estimator's state and health (link_out's ATTITUDE report)"),
    "wheel_state": Port(WheelStatePayload, True, writers=("wheels",),
                        readers=("controller", "command_conversion", "flight_log", "link_out"),
                        note="speeds (controller; command conversion's friction model), availability "
                             "(command conversion zeroes an unavailable wheel's command)"),
    "torque_cmd": Port(TorquePayload, True, writers=("controller",),
                       readers=("fault_injection", "flight_log", "link_out")),
    "torque_applied": Port(TorquePayload, True, writers=("fault_injection",),
                           readers=("command_conversion", "flight_log", "link_out")),
    "drive_cmd": Port(DriveCommandPayload, True, writers=("command_conversion",),
                      readers=("wheels", "flight_log", "link_out")),
    "controller_tlm": Port(ControllerTelemetryPayload, True, writers=("controller",),
                           readers=("flight_log", "link_out")),
    "timing": Port(TimingPayload, False, writers=("scheduler",),
                   readers=("link_out",),
                   note="the controller's perf counter and the service's once-per-flush figures"),
    "system": Port(SystemStatePayload, False, writers=("modes",),
                   readers=("controller", "flight_log", "link_out"),
                   note="safe mode, written only by the mode manager (flightsw.modes, ctx.modes): "
                        "link_in asks it on a stale estimate, the scheduler on a task exception "
                        "and at shutdown"),
}


class Ports:
    """One instance of every payload of :data:`PORT_MAP`, wired between the tasks by the builders."""

    estimate: EstimatePayload
    sensors: SensorsPayload
    attitude_tlm: AttitudeTelemetryPayload
    wheel_state: WheelStatePayload
    torque_cmd: TorquePayload
    torque_applied: TorquePayload
    drive_cmd: DriveCommandPayload
    controller_tlm: ControllerTelemetryPayload
    timing: TimingPayload
    system: SystemStatePayload

    def __init__(self, n_wheels: int):
        self.n = n_wheels
        for name, port in PORT_MAP.items():
            setattr(self, name, port.payload(n_wheels) if port.sized else port.payload())


@dataclass(slots=True)
class BuildContext:
    """What the builders share: declared fields only (a builder that needs another one adds it here)."""
    config: Any                      # the FlightConfig being built
    clock: Any                       # the scheduler's clock (None: the warm-up and the factories)
    log: Any                         # structlog logger; None: tasks log nothing
    system: SystemStatePayload       # = ports.system
    modes: Any = None                # the ModeManager of `system` (the one writer; made here if not given)
    # objects with flush(), flushed by the service once per flush period, outside the cycle
    # (flight_log's and the wheel task's Recorder, link_out's rejection report)
    recorders: list = field(default_factory=list)
    # zero-argument callables run at shutdown, last built first (close_all)
    closers: list = field(default_factory=list)
    # the flight UDP endpoint (flightsw.link.udp.FlightEndpoint), made by whichever link builder
    # runs first (or given to build(link=...)); its wait_for_time makes it the lockstep clock's
    # time source
    link: Any = None
    # set by the wheel task's builder: its python-can bus, its EPOS4 master (Epos4Driver) and
    # the in-process emulator (Epos4Emulator; None: real or out-of-process drives)
    can_bus: Any = None
    wheel_driver: Any = None
    emulator: Any = None
    # tasks a builder brings along (the in-process EPOS4 emulator, from the wheel task's
    # builder): the topology runs them at the end of that task's rate group, after the group's
    # own tasks. They stand for devices on the bus, which answer the master's SYNC while its
    # cycle goes on: the group's telemetry (link_out) does not wait for them, and what they
    # send is read at the next tick, as before (in lockstep SIL the emulator's work
    # then overlaps the ground's step instead of adding to the round trip)
    extra_tasks: list = field(default_factory=list)

    def __post_init__(self):
        if self.modes is None:
            self.modes = ModeManager(self.system, self.log)

    def close_all(self) -> list[str]:
        """Run the closers, last built first; returns the errors (a close never stops the others)."""
        errors = []
        while self.closers:
            fn = self.closers.pop()
            try:
                fn()
            except Exception as exc:        # noqa: BLE001
                errors.append(f"{getattr(fn, '__qualname__', fn)}: {exc!r}")
        return errors

    def flush_recorders(self) -> list[str]:
        errors = []
        for r in self.recorders:
            try:
                r.flush()
            except Exception as exc:        # noqa: BLE001
                errors.append(f"{type(r).__name__}: {exc!r}")
        return errors


def _resolve(name: str) -> Callable:
    target = _RUNTIME_BUILDERS.get(name, TASK_BUILDERS.get(name))
    if target is None:
        raise TopologyError(f"unknown task {name!r} (known: {', '.join(sorted(known_task_names()))})")
    if callable(target):
        return target
    mod_name, func_name = target.split(":")
    try:
        mod = importlib.import_module(mod_name)
    except ModuleNotFoundError as exc:
        if exc.name and (mod_name == exc.name or mod_name.startswith(exc.name + ".")):
            raise TopologyError(f"task {name!r}: module {mod_name} does not exist yet "
                                f"(builder {target}); remove {name!r} from scheduler.rate_groups "
                                f"or install that part") from None
        raise
    fn = getattr(mod, func_name, None)
    if fn is None:
        raise TopologyError(f"task {name!r}: {mod_name} has no builder {func_name}()")
    return fn


@dataclass
class Topology:
    ports: Ports
    ctx: BuildContext
    tasks: dict                       # name -> task, in declared order (extra tasks included)
    members: dict = field(default_factory=dict)   # rate group name -> its tasks, in run order


def build(cfg, clock, log=None, ports: Ports | None = None, tasks: Sequence[str] | None = None,
          link=None) -> Topology:
    """Build the tasks the config's rate groups list (``tasks``: only these, a subset of the
    configured ones, still in the groups' order) and wire them through one Ports. ``link``: a
    flight endpoint the link builders use instead of opening their own (the warm-up's)."""
    n = len(cfg.controller.spin_axes)
    configured = [name for g in cfg.scheduler.rate_groups for name in g.tasks]
    if tasks is not None:
        missing = [name for name in tasks if name not in configured]
        if missing:
            raise TopologyError(f"task(s) {', '.join(map(repr, missing))} not in scheduler.rate_groups "
                                f"(configured: {', '.join(configured) or 'none'})")
        wanted = set(tasks)
    ports = ports if ports is not None else Ports(n)
    ctx = BuildContext(config=cfg, clock=clock, log=log, system=ports.system, link=link,
                       modes=ModeManager(ports.system, log))
    built: dict = {}
    members: dict = {}
    try:
        for g in cfg.scheduler.rate_groups:
            members[g.name] = group = []
            devices = []                  # the builders' extra tasks: at the group's end
            for name in g.tasks:
                if tasks is not None and name not in wanted:
                    continue
                builder = _resolve(name)
                task = builder(cfg, ports, ctx)
                if not callable(getattr(task, "step", None)):
                    raise TopologyError(f"task {name!r}: builder returned {type(task).__name__} without step(t_s)")
                if getattr(task, "name", None) != name:
                    try:
                        task.name = name
                    except AttributeError:
                        raise TopologyError(f"task {name!r}: task.name is {getattr(task, 'name', None)!r}") from None
                built[name] = task
                group.append(task)
                while ctx.extra_tasks:
                    extra = ctx.extra_tasks.pop(0)
                    ename = getattr(extra, "name", None) or f"{name}_extra"
                    if ename in built:
                        raise TopologyError(f"task {name!r} brought a task named {ename!r}, which exists already")
                    built[ename] = extra
                    devices.append(extra)
            group.extend(devices)
    except BaseException:
        ctx.close_all()
        raise
    return Topology(ports=ports, ctx=ctx, tasks=built, members=members)
