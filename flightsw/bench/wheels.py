"""`flightsw bench wheels --json`: one 4-node wheel cycle (4 RxPDO + SYNC out, 8 TxPDO in).

Timing: the driver's ``cycle()`` against the emulated drives, opened through their python-can
interface ``rwhil-emulated`` on python-can's virtual bus (``transport="virtual"``); the
emulator is processed between timed cycles (not timed). Allocations (flightsw.bench.alloc):
- ``allocations_per_cycle``: the driver's cycle on the virtual bus, emulator included in the
  step but its own share subtracted (measured separately on the same traffic);
- ``allocations_per_cycle_own_code``: the driver's cycle + publish on a replay bus whose recv()
  hands out pre-built Messages and whose send() is a no-op: what OUR code allocates (0);
  ``allocations_per_cycle_wheel_task_own_code``: the same for WheelTask.step (log row included);
- ``allocations_per_received_frame``: one frame delivered through python-can's virtual bus
  (send from another bus + recv); the virtual bus builds the receiver's Message in send()
  (a deepcopy), so ``allocations_recv_call_only_virtual`` (recv minus a direct queue get) is
  ~0; a real backend builds the Message in recv(): ``allocations_per_message_python_can`` is
  one ``can.Message`` constructed (the floor for any python-can receive).
"""
from __future__ import annotations

import argparse
import itertools
import json
import time

import can
import numpy as np
from flightsw.cli import HelpFormatter

IDS = (1, 2, 3, 4)


def _setup(channel="bench-wheels"):
    from flightsw.drivers.epos4.driver import Epos4Driver
    from flightsw.clock import ManualClock
    clk = ManualClock(0.0)
    # the emulated drives through their python-can interface (the simulation side's plugin), on
    # python-can's virtual bus: its per-receiver copy stands for a real backend's Message
    mb = can.Bus(interface="rwhil-emulated", channel=channel, transport="virtual")
    emu = mb.start_devices(clk, IDS)
    drv = Epos4Driver(mb, IDS, clk, pump=emu.poll, directions=(1, -1, -1, 1))
    drv.bring_up()
    drv.cmd[:] = (100.0, -100.0, -100.0, 100.0)
    return clk, emu, drv


def factory_cycle_with_emulator():
    clk, emu, drv = _setup("alloc-full")
    it = itertools.count()

    def step():
        clk.t_s += 0.05
        drv.cycle(clk.t_s)
        emu.poll()
    return step


def factory_emulator_only():
    """The same traffic as factory_cycle_with_emulator, but the driver's frames are pre-built."""
    clk, emu, drv = _setup("alloc-emu")
    msgs = list(drv._rpdo_msgs) + [drv._sync_msg]
    send = drv.bus.send

    def step():
        clk.t_s += 0.05
        while drv.bus.recv(timeout=0) is not None:
            pass
        for m in msgs:
            send(m)
        emu.poll()
    return step


class ReplayBus(can.BusABC):
    """recv() returns pre-built frames in turn (one cycle's worth per cycle); send() drops."""

    def __init__(self, frames_per_cycle, **kw):
        self._frames = list(frames_per_cycle)
        self._k = 0
        self._n = len(self._frames)
        self.channel_info = "replay"
        super().__init__(channel="replay", **kw)

    def send(self, msg, timeout=None):
        return None

    def recv(self, timeout=None):
        if self._k < self._n:
            m = self._frames[self._k]
            self._k += 1
            return m
        self._k = 0
        return None

    def _recv_internal(self, timeout):
        return None, False


def _replay_driver():
    """A driver on a ReplayBus fed with one cycle of real emulator answers (+ a heartbeat)."""
    from flightsw.drivers.epos4.driver import Epos4Driver
    clk, emu, drv = _setup("alloc-replay-" + str(id(object())))
    drv.cycle(0.05)
    clk.t_s = 0.05
    emu.poll()
    frames = []
    m = drv.bus.recv(timeout=0.1)
    while m is not None:
        frames.append(m)
        m = drv.bus.recv(timeout=0)
    frames += [can.Message(arbitration_id=0x701 + k, data=b"\x05", is_extended_id=False, dlc=1)
               for k in range(len(IDS))]
    rb = ReplayBus(frames)
    d2 = Epos4Driver(rb, IDS, clk, directions=(1, -1, -1, 1))
    d2.state[:] = drv.state
    d2.t_heartbeat_s[:] = clk.t_s
    d2.cmd[:] = (100.0, -100.0, -100.0, 100.0)
    drv.bus.shutdown()
    emu.bus.shutdown()
    return clk, d2, len(frames)


def factory_driver_replay():
    """Our code only: the driver's cycle + publish on pre-built received frames."""
    from flightsw.ports import WheelStatePayload
    clk, d2, _ = _replay_driver()
    out = WheelStatePayload(len(IDS))

    def step():
        clk.t_s += 0.05
        d2.cycle(clk.t_s)
        d2.publish(out, clk.t_s)
    return step


def factory_wheel_task_replay():
    """Our code only: WheelTask.step (command copy, cycle, publish, log row) on the replay bus."""
    import tempfile
    from flightsw.ports import DriveCommandPayload, WheelStatePayload
    from flightsw.recorder import Recorder
    from flightsw.tasks.wheels import WheelTask, log_columns
    clk, d2, _ = _replay_driver()
    cmd = DriveCommandPayload(len(IDS))
    cmd.velocity_rad_s[:] = (100.0, -100.0, -100.0, 100.0)
    rec = Recorder(tempfile.mkdtemp(prefix="bench-wheels-"), "wheels", log_columns(len(IDS), "velocity"),
                   capacity=64)
    task = WheelTask(d2, cmd, WheelStatePayload(len(IDS)), rec, "velocity", 0.0525)

    def step():
        clk.t_s += 0.05
        task.step(clk.t_s)
    return step


def factory_virtual_recv():
    """python-can's receive path alone: one frame sent and received on the virtual bus per step."""
    a = can.Bus(interface="virtual", channel="alloc-recv")
    b = can.Bus(interface="virtual", channel="alloc-recv")
    m = can.Message(arbitration_id=0x181, data=bytearray(b"\x27\x06\x10\x0e\x00\x00"),
                    is_extended_id=False)
    a.send(m)
    b.recv(0)

    def step():
        a.send(m)
        b.recv(0)
    return step


def factory_virtual_send():
    """python-can's send side alone: the same frame sent, the receiver's queue emptied directly."""
    a = can.Bus(interface="virtual", channel="alloc-send")
    b = can.Bus(interface="virtual", channel="alloc-send")
    m = can.Message(arbitration_id=0x181, data=bytearray(6), is_extended_id=False)
    q = b.queue
    keep = (a, b)                   # a collected bus leaves the channel

    def step():
        keep[0].send(m)
        q.get_nowait()
    return step


def factory_message():
    data = b"\x27\x06\x10\x0e\x00\x00"

    def step():
        can.Message(arbitration_id=0x181, data=data, is_extended_id=False)
    return step


def main(argv: list[str]) -> int:
    from flightsw.bench.alloc import allocations_per_cycle
    ap = argparse.ArgumentParser(prog="flightsw bench wheels", formatter_class=HelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--cycles", type=int, default=3000, help="SYNC cycles timed (after 200 warm-up cycles)")
    args = ap.parse_args(argv)
    clk, emu, drv = _setup()
    for _ in range(200):
        clk.t_s += 0.05
        drv.cycle(clk.t_s)
        emu.poll()
    times = np.empty(args.cycles)
    for k in range(args.cycles):
        clk.t_s += 0.05
        t0 = time.perf_counter_ns()
        drv.cycle(clk.t_s)
        times[k] = (time.perf_counter_ns() - t0) * 1e-3
        emu.poll()
    full = allocations_per_cycle("flightsw.bench.wheels:factory_cycle_with_emulator")
    emu_only = allocations_per_cycle("flightsw.bench.wheels:factory_emulator_only")
    own = allocations_per_cycle("flightsw.bench.wheels:factory_driver_replay")
    task = allocations_per_cycle("flightsw.bench.wheels:factory_wheel_task_replay")
    recv = allocations_per_cycle("flightsw.bench.wheels:factory_virtual_recv")
    send = allocations_per_cycle("flightsw.bench.wheels:factory_virtual_send")
    msg = allocations_per_cycle("flightsw.bench.wheels:factory_message")
    a_full, a_emu = full.get("allocations_per_cycle"), emu_only.get("allocations_per_cycle")
    a_recv, a_send = recv.get("allocations_per_cycle"), send.get("allocations_per_cycle")
    out = {
        "bench": "wheels",
        "nodes": len(IDS),
        "frames_per_cycle": {"out": len(IDS) + 1, "in": 2 * len(IDS)},
        "cycles": args.cycles,
        "median_us": round(float(np.median(times)), 2),
        "p99_us": round(float(np.percentile(times, 99)), 2),
        "max_us": round(float(times.max()), 2),
        # the driver's cycle on the virtual bus (python-can included), the emulator's share removed
        "allocations_per_cycle": (round(a_full - a_emu, 2) if a_full is not None and a_emu is not None else None),
        # our code only: cycle + publish on pre-built received frames (ReplayBus)
        "allocations_per_cycle_own_code": own.get("allocations_per_cycle"),
        "allocations_per_cycle_wheel_task_own_code": task.get("allocations_per_cycle"),
        # python-can: one frame delivered to the driver on the virtual bus (the sender's
        # VirtualBus.send deep-copies a Message per receiver; recv() itself then hands it over)
        "allocations_per_received_frame": a_recv,
        "allocations_recv_call_only_virtual": (round(a_recv - a_send, 2) if a_recv is not None and a_send is not None else None),
        "allocations_per_message_python_can": msg.get("allocations_per_cycle"),
        "allocations_driver_plus_emulator": a_full,
        "allocations_emulator_share": a_emu,
        "allocations_method": full.get("allocations_method"),
        "rejects": drv.rejects,
        "available": [bool(x) for x in drv.available],
    }
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0
