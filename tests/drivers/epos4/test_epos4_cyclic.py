"""The driver's cyclic path: zero allocations in our code; lockstep-safe shutdown."""
import uuid

import can
import numpy as np
import pytest

from flightsw.bench.alloc import allocations_per_cycle
from flightsw.clock import LockstepClock, ManualClock
from flightsw.drivers.epos4.cia402 import State
from flightsw.drivers.epos4.driver import Epos4Driver
from ground.drives.epos4.emulator import Epos4Emulator

IDS = [1, 2, 3, 4]


@pytest.mark.parametrize("factory", ["factory_driver_replay", "factory_wheel_task_replay"])
def test_zero_allocations_per_cycle_own_code(factory):
    r = allocations_per_cycle(f"flightsw.bench.wheels:{factory}", n1=300, n2=1300, warm=100)
    if r["allocations_per_cycle"] is None:
        pytest.skip(r.get("allocations_error", "no allocation counter"))
    assert r["allocations_per_cycle"] == 0.0


def test_replay_factory_really_runs_the_cycle():
    """The zero above is for a driver that decodes frames and keeps every wheel available."""
    from flightsw.bench.wheels import _replay_driver
    clk, d, nframes = _replay_driver()
    assert nframes == 3 * len(IDS)
    d.statusword[:] = 0
    d._sw_f[:] = 0.0
    for _ in range(5):
        clk.t_s += 0.05
        d.cycle(clk.t_s)
    assert d.available.all() and d.cycles == 5
    f181 = [m for m in d.bus._frames if m.arbitration_id == 0x181][0]
    assert d.statusword[0] == int.from_bytes(bytes(f181.data[0:2]), "little")   # decoded from the replay
    assert all(v == 0 for v in d.rejects.values())
    # the RxPDO carries the command in rpm, spin sign applied (independent conversion)
    rpm = int.from_bytes(bytes(d._rpdo_msgs[1].data[2:6]), "little", signed=True)
    assert rpm == round(-1 * -100.0 * 60 / (2 * np.pi))


def _rig(clock):
    ch = "t-" + uuid.uuid4().hex
    eb, mb = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    emu = Epos4Emulator.builtin(eb, IDS, clock)
    drv = Epos4Driver(mb, IDS, clock, pump=emu.poll)
    return emu, drv, (eb, mb)


def test_safe_stop_lockstep_clock_does_not_wait():
    clk = LockstepClock.manual(0.0)
    emu, drv, buses = _rig(clk)
    try:
        drv.bring_up()
        drv.cmd[:] = 80.0
        for k in range(1, 31):
            clk.advance_to(k * 0.05); clk.wait_until(k * 0.05)
            drv.cycle(clk.now()); emu.step(clk.now())
        assert abs(emu.speed_rad_s(1)) > 70
        cycles = drv.cycles
        assert drv.safe_stop(timeout_s=30.0, step=emu.step)
        assert drv.cycles == cycles                     # no waiting loop ran on the frozen clock
        assert all(emu.state(n) == State.SWITCH_ON_DISABLED for n in IDS)
        assert not drv.available.any()
    finally:
        for b in buses:
            b.shutdown()


def test_safe_stop_frozen_clock_detected():
    """A clock that never moves (no 'kind'): the stall is seen, quick stop + disable still sent."""
    clk = ManualClock(1.0)
    emu, drv, buses = _rig(clk)
    try:
        drv.bring_up()
        drv.cmd[:] = 50.0
        for _ in range(30):
            clk.advance(0.05); drv.cycle(clk.t_s); emu.step(clk.t_s)
        assert drv.safe_stop(timeout_s=30.0, step=emu.step)
        assert all(emu.state(n) == State.SWITCH_ON_DISABLED for n in IDS)
    finally:
        for b in buses:
            b.shutdown()
