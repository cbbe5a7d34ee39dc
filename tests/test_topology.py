"""The topology is the whole truth of what flows between tasks (flightsw/topology.py, PORT_MAP).

- PORT_MAP declares every port of Ports and every payload class of flightsw.ports;
- the full flight cycle (the bench rig: link, control law, flight log, EPOS4 wheels with the
  in-process emulator), built by topology.build on ports that record who touches them: each
  task touches exactly the ports PORT_MAP declares for it (reader or writer), at build time
  or in its step, and what a task's step changes is among the ports it is declared to write;
- ``tasks=`` builds a subset in the rate groups' order, and refuses a task no group lists;
- BuildContext has declared fields only.
"""
from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest

from flightsw import ports as ports_mod
from flightsw import topology
from flightsw.config import FlightConfig
from flightsw.topology import PORT_MAP

NON_TASK_WRITERS = {"scheduler", "modes"}   # the service writes timing for the scheduler; the mode manager writes system


def test_port_map_declares_every_port_and_payload():
    p = topology.Ports(4)
    assert set(vars(p)) == {"n", *PORT_MAP}
    for name, port in PORT_MAP.items():
        assert isinstance(getattr(p, name), port.payload)
    payloads = {c for _, c in inspect.getmembers(ports_mod, inspect.isclass)
                if c.__module__ == ports_mod.__name__ and c is not ports_mod.Task}
    assert payloads == {port.payload for port in PORT_MAP.values()}
    known = topology.known_task_names()
    for name, port in PORT_MAP.items():
        assert port.writers and port.readers, name
        for t in port.writers + port.readers:
            assert t in known or t in NON_TASK_WRITERS, (name, t)


class SpyPorts(topology.Ports):
    """Ports that note which port each task reaches for (``current`` names the task)."""

    def __init__(self, n):
        super().__init__(n)
        object.__setattr__(self, "current", None)
        object.__setattr__(self, "touched", {})

    def __getattribute__(self, name):
        if name in PORT_MAP:
            cur = object.__getattribute__(self, "current")
            if cur is not None:
                object.__getattribute__(self, "touched").setdefault(cur, set()).add(name)
        return object.__getattribute__(self, name)


def _snapshot(p):
    out = {}
    for name in PORT_MAP:
        pl = object.__getattribute__(p, name)
        out[name] = [(v.copy() if isinstance(v, np.ndarray) else v)
                     for v in (getattr(pl, s) for s in type(pl).__slots__)]
    return out


def _same(a, b) -> bool:
    for x, y in zip(a, b):
        if isinstance(x, np.ndarray):
            if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                return False
        elif not (x is y or x == y):
            return False
    return True


def declared(task: str) -> set[str]:
    return {name for name, port in PORT_MAP.items() if task in port.writers + port.readers}


def declared_writes(task: str) -> set[str]:
    return {name for name, port in PORT_MAP.items() if task in port.writers}


@pytest.mark.parametrize("on_board", [False, True], ids=["ground_estimate", "on_board_attitude"])
def test_every_task_touches_exactly_its_declared_ports(monkeypatch, on_board):
    """The bench rig's cycle with the ground's ESTIMATE, and with the on-board attitude task fed
    SENSORS: link_in writes the estimate in the first, the sensors in the second."""
    from flightsw.bench import cycle
    order = cycle.TASK_ORDER[:1] + (("attitude",) if on_board else ()) + cycle.TASK_ORDER[1:]
    unused = {"link_in": {"estimate"} if on_board else {"sensors"}}

    spy_holder = {}

    def make_spy(n):
        spy_holder["p"] = SpyPorts(n)
        return spy_holder["p"]
    monkeypatch.setattr(topology, "Ports", make_spy)
    for name in order:
        real = topology._resolve(name)

        def spying(cfg, ports, ctx, _real=real, _name=name):
            object.__setattr__(ports, "current", _name)
            try:
                return _real(cfg, ports, ctx)
            finally:
                object.__setattr__(ports, "current", None)
        monkeypatch.setitem(topology._RUNTIME_BUILDERS, name, spying)

    rig = cycle.Rig(on_board=on_board)
    try:
        p = spy_holder["p"]
        assert rig.topo.ports is p
        changed: dict[str, set] = {n: set() for n in rig.topo.tasks}
        for _ in range(30):
            object.__setattr__(p, "current", "emulator")
            rig.send()                                   # ground packet; the emulator's step
            object.__setattr__(p, "current", None)
            for name, task in rig.topo.tasks.items():
                if name == "emulator":
                    continue
                before = _snapshot(p)
                object.__setattr__(p, "current", name)
                task.step(rig.t)
                object.__setattr__(p, "current", None)
                after = _snapshot(p)
                changed[name] |= {port for port in PORT_MAP if not _same(before[port], after[port])}
        touched = p.touched
    finally:
        rig.close()
    assert set(rig.topo.tasks) == set(order) | {"emulator"}
    assert touched.get("emulator", set()) == set()          # test equipment: no port
    for name in order:
        assert touched.get(name, set()) == declared(name), name
        assert changed[name] <= declared_writes(name), name
        # every declared write really happens (safe-mode entry aside: the link stays fresh here;
        # link_in writes the estimate or the sensors, whichever the ground sends)
        assert changed[name] >= declared_writes(name) - {"system"} - unused.get(name, set()), name


def test_tasks_subset_in_rate_group_order():
    cfg = FlightConfig()
    topo = topology.build(cfg, None, None, tasks=("command_conversion", "controller"))
    assert list(topo.tasks) == ["controller", "command_conversion"]
    assert [t.name for t in topo.members["control"]] == ["controller", "command_conversion"]
    assert topo.members["io"] == []
    with pytest.raises(topology.TopologyError, match="flight_log"):
        topology.build(cfg, None, None, tasks=("controller", "flight_log"))


def test_control_law_tasks_share_one_control_period():
    cfg = FlightConfig()
    topo = topology.build(cfg, None, None, tasks=topology.CONTROL_LAW_TASKS)
    T = cfg.scheduler.control_period_s
    assert T == cfg.scheduler.base_period_s * cfg.scheduler.rate_groups[0].divisor
    assert topo.tasks["controller"].ctl.dt_s == T
    assert topo.tasks["command_conversion"].law.par[1] == T


def test_build_context_has_declared_fields_only():
    ctx = topology.BuildContext(config=None, clock=None, log=None, system=None)
    with pytest.raises(AttributeError):
        ctx.extras = {}                                  # noqa: B018 - no free slots
    names = {f.name for f in dataclasses.fields(ctx)}
    assert {"link", "can_bus", "wheel_driver", "emulator", "recorders", "closers", "extra_tasks"} <= names


def test_a_builders_extra_task_runs_at_the_end_of_its_rate_group():
    """The in-process emulator stands for the drives on the bus: it answers the wheel task's
    SYNC after the group's own tasks (link_out sends the tick's telemetry without waiting for
    it); what it sends is read at the next tick either way."""
    import types

    from flightsw.config import RateGroupConfig

    def device_owner(cfg, ports, ctx):
        ctx.extra_tasks.append(types.SimpleNamespace(name="device", step=lambda t: None))
        return types.SimpleNamespace(name="owner", step=lambda t: None)

    def plain(name):
        return lambda cfg, ports, ctx: types.SimpleNamespace(name=name, step=lambda t: None)

    for name, b in (("owner", device_owner), ("after_1", plain("after_1")), ("after_2", plain("after_2"))):
        topology.register_task(name, b)
    try:
        cfg = FlightConfig()
        cfg = dataclasses.replace(cfg, scheduler=dataclasses.replace(
            cfg.scheduler, rate_groups=(RateGroupConfig("io", tasks=("owner", "after_1", "after_2")),)))
        topo = topology.build(cfg, None, None)
        assert [t.name for t in topo.members["io"]] == ["owner", "after_1", "after_2", "device"]
        assert list(topo.tasks) == ["owner", "device", "after_1", "after_2"]
    finally:
        for name in ("owner", "after_1", "after_2"):
            topology.unregister_task(name)
