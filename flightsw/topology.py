"""The topology: THE ONLY place that builds tasks and wires ports (after F Prime's topology).

``build(cfg, clock, log)`` creates one :class:`Ports` (one instance of every payload of
:mod:`flightsw.ports`, sized for the N wheels of the config), one :class:`BuildContext`, then
every task named in ``cfg.scheduler.rate_groups`` through its builder, in declared order.

A builder is ``build(cfg: FlightConfig, ports: Ports, ctx: BuildContext) -> Task`` found by
name in :data:`TASK_BUILDERS` (``"module:function"``, imported lazily, so a config that
only lists existing tasks runs even while other task modules are still being written) or
registered at run time with :func:`register_task` (tests). Tasks never look each other up;
they receive the ports they read and write from their builder.

The context carries what builders share: the config, the clock, the logger, the system
state, ``recorders`` (objects with ``flush()``, flushed by the service once per second
outside the cycle), ``closers`` (zero-argument callables run at shutdown, last built first),
and free slots that builders fill (``can_bus``, ``link``: a link endpoint with
``wait_for_time`` becomes the lockstep clock's time source).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable

from flightsw.modes import ModeManager
from flightsw.ports import (ControllerTelemetryPayload, DriveCommandPayload, EstimatePayload,
                            SystemStatePayload, TorquePayload, WheelStatePayload)

TASK_BUILDERS: dict[str, str] = {
    "link_in": "flightsw.tasks.link:build_link_in",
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


class Ports:
    """One instance of every payload, wired between the tasks by the builders."""

    def __init__(self, n_wheels: int):
        self.n = n_wheels
        self.estimate = EstimatePayload()                  # link_in -> controller
        self.wheel_state = WheelStatePayload(n_wheels)     # wheels -> controller, link_out
        self.torque_cmd = TorquePayload(n_wheels)          # controller -> fault_injection
        self.torque_applied = TorquePayload(n_wheels)      # fault_injection -> command_conversion
        self.drive_cmd = DriveCommandPayload(n_wheels)     # command_conversion -> wheels
        self.controller_tlm = ControllerTelemetryPayload(n_wheels)   # controller -> link_out
        self.system = SystemStatePayload()                 # everyone reads; the mode manager writes


@dataclass
class BuildContext:
    config: Any
    clock: Any
    log: Any
    system: SystemStatePayload
    modes: Any = None                 # the ModeManager of `system` (made here if not given)
    recorders: list = field(default_factory=list)
    closers: list = field(default_factory=list)
    can_bus: Any = None
    link: Any = None
    extras: dict = field(default_factory=dict)
    # tasks a builder brings along (e.g. the in-process EPOS4 emulator after the wheel task):
    # the topology runs them right after the task whose builder appended them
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


def build(cfg, clock, log=None, ports: Ports | None = None) -> Topology:
    """Build every task the config's rate groups list; wire them through one Ports."""
    n = len(cfg.controller.spin_axes)
    ports = ports if ports is not None else Ports(n)
    ctx = BuildContext(config=cfg, clock=clock, log=log, system=ports.system,
                       modes=ModeManager(ports.system, log))
    tasks: dict = {}
    members: dict = {}
    try:
        for g in cfg.scheduler.rate_groups:
            members[g.name] = group = []
            for name in g.tasks:
                builder = _resolve(name)
                task = builder(cfg, ports, ctx)
                if not callable(getattr(task, "step", None)):
                    raise TopologyError(f"task {name!r}: builder returned {type(task).__name__} without step(t_s)")
                if getattr(task, "name", None) != name:
                    try:
                        task.name = name
                    except AttributeError:
                        raise TopologyError(f"task {name!r}: task.name is {getattr(task, 'name', None)!r}") from None
                tasks[name] = task
                group.append(task)
                while ctx.extra_tasks:
                    extra = ctx.extra_tasks.pop(0)
                    ename = getattr(extra, "name", None) or f"{name}_extra"
                    if ename in tasks:
                        raise TopologyError(f"task {name!r} brought a task named {ename!r}, which exists already")
                    tasks[ename] = extra
                    group.append(extra)
    except BaseException:
        ctx.close_all()
        raise
    return Topology(ports=ports, ctx=ctx, tasks=tasks, members=members)
