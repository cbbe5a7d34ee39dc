"""The mode manager (flightsw/modes.py): the one writer of SystemStatePayload.

Entries counted once per fault episode, a shutdown not counted, every task's enter_safe()
called once per entry (and not at all for a held, stale-estimate safe mode), a raising
enter_safe() logged once without stopping the others, and safe mode left through the link's
recovery path (a real link_in on a real socket, sharing the manager with the scheduler).
"""
from __future__ import annotations

import re
import select
import subprocess
from pathlib import Path

import pytest

from flightsw.clock import LockstepClock
from flightsw.modes import ModeManager
from flightsw.ports import SystemStatePayload as S
from flightsw.scheduler import Scheduler
from flightsw.tasks.testing import IdleTask, RaiseTask

ROOT = Path(__file__).resolve().parents[1]


class ListLog:
    def __init__(self):
        self.events = []

    def error(self, event, **kw):
        self.events.append(("error", event, kw))

    def warning(self, event, **kw):
        self.events.append(("warning", event, kw))

    def info(self, event, **kw):
        self.events.append(("info", event, kw))

    def named(self, name):
        return [kw for _, e, kw in self.events if e == name]


class BadSafe:
    """A task whose enter_safe() raises."""
    name = "bad_safe"

    def __init__(self):
        self.safe_calls = 0

    def step(self, t_s):
        pass

    def enter_safe(self):
        self.safe_calls += 1
        raise RuntimeError("cannot go safe")


def _manager(*tasks, log=None):
    m = ModeManager(S(), log)
    m.register(tasks)
    return m


def test_one_entry_per_fault_episode():
    a, b = IdleTask("a"), IdleTask("b")
    m = _manager(a, b)
    for _ in range(5):
        m.task_failed(a, ValueError("x"), 1.0)
    s = m.system
    assert s.safe_mode and s.safe_reason == S.REASON_TASK_EXCEPTION and m.mode == "safe"
    assert s.safe_entries == 1 and s.task_exceptions == 5
    # held episodes: enter, leave, enter again -> two entries; repeated requests inside one are not counted
    m = _manager(a)
    for _ in range(3):
        m.request_safe(S.REASON_STALE_ESTIMATE)
    assert m.request_nominal(S.REASON_STALE_ESTIMATE) and m.mode == "nominal"
    assert m.request_safe(S.REASON_STALE_ESTIMATE)
    assert not m.request_safe(S.REASON_STALE_ESTIMATE)
    assert m.system.safe_entries == 2


def test_scheduler_counts_one_entry_and_calls_each_enter_safe_once():
    """A task raising on every tick for 15 ticks: one entry, every task's enter_safe() exactly once."""
    log = ListLog()
    fast = [IdleTask("a"), RaiseTask(at_s=0.5), IdleTask("b")]
    slow = [IdleTask("c")]
    s = Scheduler(LockstepClock.manual(auto=True), 0.1, log=log)
    s.group("fast", fast, 1, 0)
    s.group("slow", slow, 2, 1)
    s.run(max_ticks=20)
    assert fast[1].raised == 15
    assert s.system.task_exceptions == 15 and s.task_exceptions == 15
    assert s.system.safe_entries == 1
    assert [t.safe_calls for t in fast + slow] == [1, 1, 1, 1]
    assert len(log.named("task_exception")) == 1
    assert log.named("task_exception")[0]["safe_entries"] == 1


def test_shutdown_is_not_an_entry_and_puts_every_task_safe():
    a, b = IdleTask("a"), IdleTask("b")
    m = _manager(a, b)
    m.shutdown()
    s = m.system
    assert s.safe_mode and s.safe_reason == S.REASON_SHUTDOWN and s.safe_entries == 0
    assert (a.safe_calls, b.safe_calls) == (1, 1)
    assert not m.request_nominal(S.REASON_STALE_ESTIMATE) and s.safe_mode     # a stop is not left
    # after a fault: the reason stays the fault's, still one entry, and the stop calls every task again
    m = _manager(a, b)
    m.task_failed(a, ValueError("x"), 0.0)
    m.shutdown()
    assert m.system.safe_reason == S.REASON_TASK_EXCEPTION and m.system.safe_entries == 1
    assert (a.safe_calls, b.safe_calls) == (3, 3)


def test_raising_enter_safe_logged_once_and_the_others_still_called():
    log = ListLog()
    a, bad, b = IdleTask("a"), BadSafe(), IdleTask("b")
    m = _manager(a, bad, b, log=log)
    m.task_failed(a, ValueError("x"), 0.0)
    m.shutdown()
    m.shutdown()
    assert bad.safe_calls == 3 and a.safe_calls == 3 and b.safe_calls == 3
    failed = log.named("enter_safe_failed")
    assert len(failed) == 1
    assert failed[0]["task"] == "bad_safe" and "cannot go safe" in failed[0]["traceback"]


def test_register_is_once_per_task_in_order():
    a, b = IdleTask("a"), IdleTask("b")
    m = ModeManager()
    m.register([a, b])
    m.register([b, a])
    assert m.tasks == (a, b)
    m.shutdown()
    assert (a.safe_calls, b.safe_calls) == (1, 1)


def test_scheduler_rejects_a_system_that_is_not_its_managers():
    with pytest.raises(ValueError, match="mode manager"):
        Scheduler(LockstepClock.manual(), 0.1, system=S(), modes=ModeManager(S()))


# ---- the link's recovery path, with the scheduler sharing the manager --------------------
@pytest.fixture
def link_rig(tmp_path):
    from flightsw.config import FlightConfig, LinkConfig
    from flightsw.link.auth import write_key_file
    from flightsw.tasks.link import build_link_in
    from flightsw.topology import BuildContext, Ports
    from ground.link_client import FlightLink

    path = tmp_path / "link.key"
    ring = write_key_file(path, key_id=1)
    gl = FlightLink("127.0.0.1", 1, ring)
    cfg = FlightConfig(link=LinkConfig(enabled=True, bind_port=0, ground_port=gl.port, key_file=str(path),
                                       stale_after_periods=3.0, recover_after_packets=4))
    ports = Ports(4)
    log = ListLog()
    modes = ModeManager(ports.system, log)
    ctx = BuildContext(config=cfg, clock=None, log=log, system=ports.system, modes=modes)
    li = build_link_in(cfg, ports, ctx)
    gl.flight_addr = ("127.0.0.1", ctx.link.port)
    T = cfg.scheduler.control_period_s
    sent = {"on": True}

    class Ground:                      # runs first in the tick: the estimate for this tick is on the wire
        name = "ground"

        def step(self, t_s):
            if sent["on"]:
                gl.send_estimate(t_s, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
                assert select.select(ctx.link.sockets, [], [], 2.0)[0]

    boom = RaiseTask(at_s=float("inf"))
    idle = IdleTask("idle")
    sched = Scheduler(LockstepClock.manual(auto=True), T, system=ports.system, log=log, modes=modes)
    sched.group("control", [Ground(), li, boom, idle], 1, 0)
    yield sched, ports, li, boom, idle, sent, log
    ctx.close_all()
    gl.close()


def test_link_stale_is_a_held_safe_mode_left_by_recovery(link_rig):
    sched, ports, li, boom, idle, sent, log = link_rig
    s = ports.system
    sched.run(max_ticks=10, manage_gc=False)
    assert sched.mode == "nominal" and ports.estimate.valid
    sent["on"] = False                                  # the ground goes quiet
    sched.run(max_ticks=10, manage_gc=False)
    assert s.safe_mode and s.safe_reason == S.REASON_STALE_ESTIMATE and s.safe_entries == 1
    assert idle.safe_calls == 0 and boom.safe_calls == 0      # held: the tasks hold on the flag, no enter_safe()
    sent["on"] = True                                   # the ground returns: recover_after_packets = 4
    sched.run(max_ticks=3, manage_gc=False)
    assert s.safe_mode
    sched.run(max_ticks=1, manage_gc=False)
    assert sched.mode == "nominal" and s.safe_reason == S.REASON_NONE and ports.estimate.valid
    assert li.recoveries == 1 and len(log.named("safe_mode_left")) == 1
    # a second outage is a second entry
    sent["on"] = False
    sched.run(max_ticks=10, manage_gc=False)
    assert s.safe_mode and s.safe_entries == 2


def test_task_exception_during_a_stale_safe_mode_latches_it(link_rig):
    sched, ports, li, boom, idle, sent, log = link_rig
    s = ports.system
    sent["on"] = False
    sched.run(max_ticks=10, manage_gc=False)
    assert s.safe_reason == S.REASON_STALE_ESTIMATE and s.safe_entries == 1
    boom.at_s = 0.0                                     # now it raises on every tick
    sched.run(max_ticks=3, manage_gc=False)
    assert s.safe_reason == S.REASON_TASK_EXCEPTION
    assert s.safe_entries == 1                          # not a new entry: the system was already safe
    assert idle.safe_calls == 1 and boom.safe_calls == 1      # but now every task is put in its safe state
    sent["on"] = True
    sched.run(max_ticks=10, manage_gc=False)
    assert li.recoveries == 1 and s.safe_mode and s.safe_reason == S.REASON_TASK_EXCEPTION   # never left


def test_topology_and_service_share_one_manager():
    from flightsw import topology
    from flightsw.config import load_flight_config
    from flightsw.sdnotify import Notifier
    from flightsw.service import Service

    cfg = load_flight_config(ROOT / "config" / "test-empty.yaml")
    clock = LockstepClock.manual()
    topo = topology.build(cfg, clock, None)
    assert isinstance(topo.ctx.modes, ModeManager) and topo.ctx.modes.system is topo.ports.system
    svc = Service(cfg, clock, topo, None, Notifier(environ={}))
    assert svc.sched.modes is topo.ctx.modes and svc.sched.system is topo.ports.system
    assert set(map(id, topo.ctx.modes.tasks)) == set(map(id, topo.tasks.values()))
    topo.ctx.close_all()


def test_modes_is_the_only_writer_of_the_system_state():
    """The plain fact, outside the payload's own constructor."""
    out = subprocess.run(["grep", "-rn", "--include=*.py", r"safe_mode = \|safe_reason = \|safe_entries +=",
                          "flightsw"], cwd=ROOT, capture_output=True, text=True).stdout
    writers = {ln.split(":", 1)[0] for ln in out.splitlines()}
    assert writers <= {"flightsw/modes.py", "flightsw/ports.py"}, out
    ports_lines = [ln for ln in out.splitlines() if ln.startswith("flightsw/ports.py")]
    assert all(re.search(r"self\.safe_(mode|reason) = (False|0)$", ln.split(":", 2)[2].strip())
               for ln in ports_lines), ports_lines
