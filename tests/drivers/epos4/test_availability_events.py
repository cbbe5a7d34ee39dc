"""Wheel availability as an event stream: ``wheel_lost`` (with its cause) / ``wheel_recovered``
from the EPOS4 master, the per-wheel loss count and cause it publishes, and the wheel task's
policy (``wheels.on_wheel_lost``) and its bus-error path.

Real parts: the driver against the emulator on python-can's virtual bus; the PDO timeout is
made with a real python-can receive filter that drops one node's TxPDOs (its heartbeat still
comes); the bus error is a bus whose ``recv`` raises, as the remote interface does when its hub
is gone.
"""
import types
import uuid

import can
import numpy as np
import pytest

from flightsw.clock import ManualClock
from flightsw.drivers.epos4.driver import Epos4Driver
from ground.drives.epos4.emulator import Epos4Emulator
from flightsw.modes import ModeManager
from flightsw.ports import (CAUSE_BUS_ERROR, CAUSE_DRIVE_FAULT, CAUSE_HEARTBEAT, CAUSE_PDO_TIMEOUT,
                            DriveCommandPayload, SystemStatePayload, WheelStatePayload)
from flightsw.tasks.wheels import WheelTask

IDS = [1, 2, 3, 4]
DT = 0.05


@pytest.fixture
def rig():
    buses = []

    def make():
        ch = "av-" + uuid.uuid4().hex
        eb = can.Bus(interface="virtual", channel=ch)
        mb = can.Bus(interface="virtual", channel=ch)
        buses.extend([eb, mb])
        clk = ManualClock(0.0)
        emu = Epos4Emulator.builtin(eb, IDS, clk)
        drv = Epos4Driver(mb, IDS, clk, pump=emu.poll)
        drv.bring_up()
        return clk, emu, drv, mb

    yield make
    for b in buses:
        b.shutdown()


def run(clk, emu, step, seconds):
    for _ in range(int(round(seconds / DT))):
        clk.advance(DT)
        step(clk.t_s)
        emu.step(clk.t_s)


def named(drv, name):
    return [e for e in drv.avail_events if e["event"] == name]


def test_silent_node_heartbeat_loss_and_recovery_events(rig):
    clk, emu, drv, _ = rig()
    run(clk, emu, drv.cycle, 1.0)
    assert drv.avail_events == []                  # up since bring-up: nothing to report
    emu.set_silent(3)
    t_silent = clk.t_s
    run(clk, emu, drv.cycle, 1.0)
    lost = named(drv, "wheel_lost")
    assert [(e["wheel"], e["node"], e["cause"]) for e in lost] == [(3, 3, "heartbeat")]
    # 2 heartbeat periods (0.2 s) after the last beat, which came at most 0.1 s before silence
    assert t_silent + 0.1 <= lost[0]["t_s"] <= t_silent + 0.2 + DT + 1e-9
    assert drv.loss_count.tolist() == [0, 0, 1, 0] and drv.loss_cause[2] == CAUSE_HEARTBEAT
    emu.set_silent(3, False)
    t_back = clk.t_s
    run(clk, emu, drv.cycle, 1.0)
    rec = named(drv, "wheel_recovered")
    assert [e["wheel"] for e in rec] == [3] and t_back < rec[0]["t_s"] <= t_back + 0.5
    assert drv.available.all() and len(drv.avail_events) == 2


def test_drive_fault_cause_and_recovery_after_reset(rig):
    clk, emu, drv, _ = rig()
    run(clk, emu, drv.cycle, 0.2)
    emu.inject_fault(2, 0x4210)
    run(clk, emu, drv.cycle, 2.0)
    ev = [(e["event"], e["wheel"], e.get("cause")) for e in drv.avail_events]
    assert ev == [("wheel_lost", 2, "drive_fault"), ("wheel_recovered", 2, None)]
    assert drv.loss_cause[1] == CAUSE_DRIVE_FAULT and drv.avail_events[0]["t_s"] < drv.avail_events[1]["t_s"]


def test_tpdos_filtered_out_is_a_pdo_timeout(rig):
    clk, emu, drv, mb = rig()
    run(clk, emu, drv.cycle, 0.5)
    # accept everything but node 4's TxPDOs (0x184, 0x284): heartbeats, EMCY, SDO, other nodes
    keep = [{"can_id": c, "can_mask": 0x7FF} for c in (0x181, 0x182, 0x183, 0x281, 0x282, 0x283)]
    keep += [{"can_id": f, "can_mask": 0x780} for f in (0x700, 0x080, 0x580)]
    mb.set_filters(keep)
    t_cut = clk.t_s
    run(clk, emu, drv.cycle, 1.0)
    lost = named(drv, "wheel_lost")
    assert [(e["wheel"], e["cause"]) for e in lost] == [(4, "pdo_timeout")]
    assert not drv.lost[3]                        # its heartbeat kept coming
    assert lost[0]["t_s"] - t_cut > 0.2 - 1e-9 and lost[0]["t_s"] - t_cut <= 0.2 + 3 * DT + 1e-9
    assert drv.loss_cause[3] == CAUSE_PDO_TIMEOUT
    mb.set_filters(None)
    run(clk, emu, drv.cycle, 0.5)
    assert [e["wheel"] for e in named(drv, "wheel_recovered")] == [4] and drv.available.all()


def test_safe_stop_is_not_a_loss(rig):
    clk, emu, drv, _ = rig()
    run(clk, emu, drv.cycle, 0.5)
    drv.safe_stopping = True
    run(clk, emu, drv.cycle, 1.0)
    assert not drv.available.any() and drv.avail_events == []


class _Log:
    def __init__(self):
        self.records = []

    def warning(self, event, **kw):
        self.records.append(("warning", event, kw))

    def info(self, event, **kw):
        self.records.append(("info", event, kw))


def _task(drv, policy, modes):
    cmd, ws = DriveCommandPayload(4), WheelStatePayload(4)
    log = _Log()
    return WheelTask(drv, cmd, ws, None, "velocity", 0.0525, log=log, modes=modes,
                     on_wheel_lost=policy), ws, log


@pytest.mark.parametrize("policy", ["continue", "safe_mode"])
def test_wheel_task_logs_events_and_applies_the_policy(rig, policy):
    clk, emu, drv, _ = rig()
    system = SystemStatePayload()
    modes = ModeManager(system)
    task, ws, log = _task(drv, policy, modes)
    run(clk, emu, task.step, 0.5)
    emu.set_silent(1)
    run(clk, emu, task.step, 1.0)
    assert [(lv, ev, kw["wheel"], kw["cause"]) for lv, ev, kw in log.records] == [("warning", "wheel_lost", 1, "heartbeat")]
    assert ws.loss_count.tolist() == [1, 0, 0, 0] and ws.loss_cause[0] == CAUSE_HEARTBEAT
    assert not ws.available[0] and ws.available[1:].all()
    if policy == "safe_mode":
        assert system.safe_mode and system.safe_reason == SystemStatePayload.REASON_WHEEL_LOST
        assert system.safe_entries == 1
    else:
        assert not system.safe_mode and system.safe_entries == 0
    emu.set_silent(1, False)
    run(clk, emu, task.step, 1.0)
    assert [ev for _, ev, _ in log.records] == ["wheel_lost", "wheel_recovered"]
    assert not system.safe_mode and ws.available.all()
    assert system.safe_entries == (1 if policy == "safe_mode" else 0)


def test_bus_that_raises_clears_every_wheel_as_bus_error(rig):
    clk, emu, drv, mb = rig()
    task, ws, log = _task(drv, "continue", None)
    run(clk, emu, task.step, 0.5)
    assert ws.available.all()

    def recv(timeout=None):
        raise can.CanOperationError("the hub closed the connection")
    mb.recv = recv
    clk.advance(DT)
    with pytest.raises(can.CanOperationError):
        task.step(clk.t_s)
    assert not ws.available.any()
    assert [(kw["wheel"], kw["cause"]) for _, _, kw in log.records] == [(i, "bus_error") for i in (1, 2, 3, 4)]
    assert np.all(ws.loss_cause == CAUSE_BUS_ERROR)
    clk.advance(DT)
    with pytest.raises(can.CanOperationError):     # still failing: no second event per wheel
        task.step(clk.t_s)
    assert len(log.records) == 4
