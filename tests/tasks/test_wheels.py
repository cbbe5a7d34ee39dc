import csv
import types

import numpy as np

from flightsw.config import FlightConfig, LoggingConfig, CanConfig
from flightsw.clock import ManualClock
from flightsw.ports import DriveCommandPayload, SystemStatePayload, WheelStatePayload
from flightsw.tasks import wheels



def _spin(task, emu, clk, ticks: int = 60, dt_s: float = 0.05) -> None:
    """The wheel task and its emulator, one step each per tick of the manual clock."""
    for k in range(1, ticks + 1):
        t = k * dt_s
        clk.t_s = t
        task.step(t)
        emu.step(t)

def test_build_run_and_log(tmp_path):
    import dataclasses, uuid
    cfg = FlightConfig(logging=LoggingConfig(dir=str(tmp_path)),
                       can=CanConfig(interface="rwhil-emulated", channel="task-" + uuid.uuid4().hex))
    ports = types.SimpleNamespace(drive_cmd=DriveCommandPayload(4), wheel_state=WheelStatePayload(4),
                                  system=SystemStatePayload())
    clk = ManualClock(0.0)
    ctx = types.SimpleNamespace(clock=clk, logger=None, recorders=[], closers=[], extra_tasks=[])
    task = wheels.build(cfg, ports, ctx)
    assert len(ctx.extra_tasks) == 1 and ctx.extra_tasks[0].name == "emulator"
    emu = ctx.extra_tasks[0]
    ports.drive_cmd.velocity_rad_s[:] = [100, -100, -100, 100]
    _spin(task, emu, clk)
    ws = ports.wheel_state
    assert ws.available.all()
    assert np.allclose(ws.speed_rad_s, [100, -100, -100, 100], atol=1.0)
    assert np.allclose(ws.age_s, 0.05)
    task.enter_safe()
    for k in range(61, 81):
        t = k * 0.05; clk.t_s = t; task.step(t); emu.step(t)
    assert not ws.available.any()
    assert all(abs(emu.speed_rad_s(n)) < 1.0 for n in (1, 2, 3, 4))   # quick stop ran in the drives
    for r in ctx.recorders:
        r.flush()
    rows = list(csv.reader(open(ctx.recorders[0].path)))
    assert rows[0] == wheels.log_columns(4, "velocity")
    assert rows[0][:4] == ["time_s", "rw1_cmd_velocity_rad_s", "rw1_velocity_rad_s", "rw1_current_A"]
    assert len(rows) == 1 + 79
    last_run = [r for r in rows[1:] if abs(float(r[0]) - 2.95) < 1e-9][0]
    assert abs(float(last_run[1]) - 100) < 1e-9 and abs(float(last_run[2]) - 100) < 1.0
    for c in ctx.closers:
        c()


def test_per_node_calibration_applied_both_ways(tmp_path):
    """Node 2 with speed_scale 2: its reported speed is doubled, so a commanded 100 rad/s makes
    the (emulated) drive spin at 50 rad/s and the port read 100; node 3 with a current offset
    reads the drive's current plus the offset. The other nodes are untouched."""
    import uuid
    from flightsw.config import WheelCalibrationConfig, WheelsConfig
    cal = (WheelCalibrationConfig(node_id=2, speed_scale=2.0),
           WheelCalibrationConfig(node_id=3, current_offset_A=0.25))
    cfg = FlightConfig(logging=LoggingConfig(dir=str(tmp_path)),
                       can=CanConfig(interface="rwhil-emulated", channel="cal-" + uuid.uuid4().hex),
                       wheels=WheelsConfig(calibration=cal))
    ports = types.SimpleNamespace(drive_cmd=DriveCommandPayload(4), wheel_state=WheelStatePayload(4),
                                  system=SystemStatePayload())
    clk = ManualClock(0.0)
    ctx = types.SimpleNamespace(clock=clk, logger=None, recorders=[], closers=[], extra_tasks=[])
    task = wheels.build(cfg, ports, ctx)
    emu = ctx.extra_tasks[0]
    ports.drive_cmd.velocity_rad_s[:] = [100, 100, 100, 100]
    _spin(task, emu, clk)
    ws = ports.wheel_state
    assert abs(emu.speed_rad_s(1) - 100) < 1.0 and abs(emu.speed_rad_s(2) - 50) < 1.0
    assert np.allclose(ws.speed_rad_s, 100, atol=2.0)
    raw_current_3 = task.driver.current_A[2]
    assert abs(ws.current_A[2] - (raw_current_3 + 0.25)) < 1e-12
    assert abs(ws.current_A[0] - task.driver.current_A[0]) < 1e-12
    for c in ctx.closers:
        c()


def test_calibration_for_unknown_node_rejected():
    import pytest
    from flightsw.config import ConfigError, WheelsConfig, build
    with pytest.raises(ConfigError) as e:
        build(WheelsConfig, {"calibration": [{"node_id": 9, "speed_scale": 1.1}]}, "x.yaml", "wheels")
    assert "calibration[0]" in str(e.value) and "node 9" in str(e.value)


def test_driver_arrays_are_rows_of_the_kernels_state_blocks():
    """The wheel task writes driver.cmd and reads driver.speed_rad_s / current_A; the cycle
    kernel gets the blocks: every field of the state layouts is the driver array of that name,
    a view of its row (so the two see the same memory)."""
    from flightsw.drivers.epos4 import cyclic
    from flightsw.drivers.epos4.driver import Epos4Driver

    class _Bus:
        def send(self, msg, timeout=None):
            return None

        def recv(self, timeout=None):
            return None

    d = Epos4Driver(_Bus(), [1, 2, 3], ManualClock(), directions=[1, -1, 1])
    for layout, block in ((cyclic.STATE_F64, d._f64), (cyclic.STATE_FLAGS, d._flags),
                          (cyclic.STATE_I64, d._i64)):
        assert block.shape == (len(layout), 3) and block.flags.c_contiguous
        for k, (name, _, dt) in enumerate(layout.fields):
            a = getattr(d, name)
            assert a.dtype == dt and a.shape == (3,)
            assert a.ctypes.data == block[k].ctypes.data, name
    assert list(d.directions) == [1.0, -1.0, 1.0] and d.enabled.all() and not d.available.any()
    assert np.isneginf(d.t_sample_s).all() and np.isneginf(d.t_heartbeat_s).all()
