"""EPOS4 driver vs emulator on python-can's virtual bus; emulator vs the canopen package."""
import math
import struct
import time
import uuid

import can
import numpy as np
import pytest

from flightsw.clock import ManualClock, WallClock
from flightsw.drivers.epos4 import cia402, emcy, nmt, objects as od, sdo
from flightsw.drivers.epos4.cia402 import State
from flightsw.drivers.epos4.driver import BringUpError, Epos4Driver
from ground.drives.epos4.emulator import Epos4Emulator
from ground.drives.epos4.physics import WheelPhysics, WheelTruth, simulate_log

IDS = [1, 2, 3, 4]


@pytest.fixture
def rig(request):
    buses = []

    def make(mode="velocity", truth=None, directions=(1, -1, 1, -1), **kw):
        ch = "t-" + uuid.uuid4().hex
        eb = can.Bus(interface="virtual", channel=ch)
        mb = can.Bus(interface="virtual", channel=ch)
        buses.extend([eb, mb])
        clk = ManualClock(0.0)
        emu = (Epos4Emulator(eb, IDS, truth, clk) if truth is not None
               else Epos4Emulator.builtin(eb, IDS, clk))
        drv = Epos4Driver(mb, IDS, clk, directions=directions, mode=mode, pump=emu.poll, **kw)
        return clk, emu, drv, mb

    yield make
    for b in buses:
        b.shutdown()


def run(clk, emu, drv, seconds, dt=0.05):
    for _ in range(int(round(seconds / dt))):
        clk.advance(dt)
        drv.cycle(clk.t_s)
        emu.step(clk.t_s)


def test_bringup_four_nodes_csv_and_profile_tracked(rig):
    clk, emu, drv, _ = rig("velocity")
    drv.bring_up()
    assert all(emu.state(n) == State.OPERATION_ENABLED for n in IDS)
    for n in IDS:   # remap and configuration really landed in each drive
        o = emu.node(n).od
        assert o[(od.MODES_OF_OPERATION, 0)] == od.MODE_CSV
        assert o[(od.RPDO_MAP, 2)] == od.mapping_entry(od.TARGET_VELOCITY, 0)
        assert o[(od.TPDO_COMM, 2)] == 1 and o[(od.TPDO_COMM + 1, 2)] == 1
        assert o[(od.CONSUMER_HEARTBEAT, 1)] == (0x7F << 16) | 300
    # a velocity ramp 0 -> 150 rad/s over 3 s, then hold: tracked within the first-order lag
    errs = []
    for k in range(1, 121):
        t = k * 0.05
        ref = min(150.0, 50.0 * t)
        drv.cmd[:] = ref
        clk.t_s = t
        drv.cycle(t)
        emu.step(t)
        if t > 4.0:
            errs.append(np.max(np.abs(drv.speed_rad_s - 150.0)))
    assert drv.available.all()
    assert max(errs) < 1.0          # rpm quantisation 0.1 rad/s, friction offset ~0.1 rad/s
    # spin sign: nodes 2 and 4 are mounted reversed, so their motors turn the other way
    assert emu.speed_rad_s(2) < -140 and emu.speed_rad_s(1) > 140


def test_cst_current_inside_deadband_no_motion_and_outside_accelerates(rig):
    clk, emu, drv, _ = rig("current")
    drv.bring_up()
    assert emu.node(1).od[(od.MODES_OF_OPERATION, 0)] == od.MODE_CST
    drv.cmd[:] = 0.2                      # below the 0.3 A deadband
    run(clk, emu, drv, 2.0)
    assert all(abs(emu.speed_rad_s(n)) < 1e-9 for n in IDS)
    drv.cmd[:] = 0.5
    run(clk, emu, drv, 0.5)
    # independent: (K_t (0.5 - 0.3) - T_c) / J * 0.5 s, within 20 % (current lag, sampling)
    expect = (0.0525 * 0.2 - 2e-4) / 8.1e-5 * 0.5
    assert abs(abs(emu.speed_rad_s(1)) - expect) < 0.2 * expect


def test_unit_conversions_round_trip(rig):
    clk, emu, drv, _ = rig("torque", directions=(1, 1, 1, 1))
    drv.bring_up()
    drv.cmd[:] = [0.01, -0.02, 0.0, 0.005]
    drv.cycle(0.0)
    emu.poll()
    pm = [emu.node(n).od[(od.TARGET_TORQUE, 0)] for n in IDS]
    assert pm == [100, -200, 0, 50]          # per mille of 0.1 N·m
    d2 = rig("velocity", directions=(1, -1, 1, 1))[2]
    d2.bring_up()
    d2.cmd[:] = [10.0, 10.0, -1.0, 0.0]
    d2.cycle(0.0)
    e2 = d2.pump.__self__
    e2.poll()
    rpm = [e2.node(n).od[(od.TARGET_VELOCITY, 0)] for n in IDS]
    assert rpm == [round(10 * 60 / (2 * math.pi)), -round(10 * 60 / (2 * math.pi)), -10, 0]


def test_frame_bytes():
    assert nmt.command(nmt.CS_START, 3) == b"\x01\x03"
    assert nmt.command(nmt.CS_RESET_COMMUNICATION, 0) == b"\x82\x00"
    assert sdo.download_request(0x6060, 0, b"\x09") == bytes([0x2F, 0x60, 0x60, 0, 9, 0, 0, 0])
    assert sdo.download_request(0x1017, 0, struct.pack("<H", 100)) == bytes([0x2B, 0x17, 0x10, 0, 100, 0, 0, 0])
    assert sdo.upload_request(0x6041, 0) == bytes([0x40, 0x41, 0x60, 0, 0, 0, 0, 0])
    assert sdo.abort(0x2000, 0, 0x06020000) == bytes([0x80, 0, 0x20, 0, 0, 0, 2, 6])
    assert emcy.encode(0x2310, 0x03) == bytes([0x10, 0x23, 0x03, 0, 0, 0, 0, 0])
    assert od.mapping_entry(od.TARGET_VELOCITY, 0) == 0x60FF0020


def test_frame_bytes_on_the_bus(rig):
    clk, emu, drv, mb = rig("velocity", directions=(1, 1, 1, 1))
    drv.bring_up()
    spy = can.Bus(interface="virtual", channel=mb.channel_id)
    try:
        drv.cmd[:] = [10.0, 0, 0, 0]
        drv.cycle(0.05)
        frames = []
        m = spy.recv(0.1)
        while m is not None:
            frames.append(m)
            m = spy.recv(0)
        ids = [f.arbitration_id for f in frames]
        assert ids[:5] == [0x201, 0x202, 0x203, 0x204, 0x080]
        assert bytes(frames[0].data) == struct.pack("<Hi", 0x0F, 95)   # 10 rad/s = 95.49 rpm
        assert len(frames[4].data) == 0
        emu.poll()
        tx = []
        m = spy.recv(0.1)
        while m is not None:
            tx.append(m)
            m = spy.recv(0)
        t1 = [f for f in tx if f.arbitration_id == 0x181][0]
        sw, rpm = struct.unpack("<Hi", bytes(t1.data))
        assert cia402.decode(sw) == State.OPERATION_ENABLED and len(t1.data) == 6
        assert [f for f in tx if f.arbitration_id == 0x281][0].dlc == 4
    finally:
        spy.shutdown()


def test_silent_node_lost_within_two_periods_others_keep_running(rig):
    clk, emu, drv, _ = rig("velocity")
    drv.bring_up()
    drv.cmd[:] = 50.0
    run(clk, emu, drv, 1.0)
    emu.set_silent(3)
    t_silent = clk.t_s
    while drv.available[2]:
        run(clk, emu, drv, 0.05)
        assert clk.t_s - t_silent < 0.5
    assert clk.t_s - t_silent <= 2 * 0.1 + 0.1 + 1e-9        # 2 periods + one cycle + last beat
    assert drv.lost_count[2] == 1 and drv.available[[0, 1, 3]].all()
    run(clk, emu, drv, 0.5)
    assert abs(drv.speed_rad_s[0] - 50.0) < 1.0


def test_emcy_fault_detected_named_and_reset(rig):
    clk, emu, drv, _ = rig("velocity")
    drv.bring_up()
    run(clk, emu, drv, 0.2)
    emu.inject_fault(2, 0x4210)
    run(clk, emu, drv, 0.1)
    assert not drv.available[1] and drv.fault_count[1] == 1
    assert drv.last_emcy_code[1] == 0x4210
    assert any("thermal" in e for e in drv.events)
    assert emu.node(2).od[(od.TARGET_VELOCITY, 0)] == 0 or drv._rpdo_msgs[1].data[2:6] == b"\0\0\0\0"
    run(clk, emu, drv, 1.0)
    assert drv.available[1] and emu.state(2) == State.OPERATION_ENABLED


def test_persistent_fault_bounded_retries(rig):
    clk, emu, drv, _ = rig("velocity", max_fault_resets=3)
    drv.bring_up()
    emu.inject_fault(1, 0x2310, persistent=True)
    run(clk, emu, drv, 3.0)
    assert drv.fault_resets[0] == 3 and not drv.available[0] and drv.available[1:].all()


def test_overcurrent_trip(rig):
    clk, emu, drv, _ = rig("current")
    drv.bring_up()
    emu.set_overcurrent_trip(4, 1.0)
    drv.cmd[:] = [0.5, 0.5, 0.5, 2.0]
    run(clk, emu, drv, 0.2)
    assert drv.fault_count[3] >= 1 and drv.last_emcy_code[3] == 0x2310
    assert emu.node(4).od[(od.ERROR_HISTORY, 1)] == 0x2310
    assert drv.available[:3].all() and drv.fault_count[:3].sum() == 0


def test_bus_off_node_reports_and_recovers(rig):
    clk, emu, drv, _ = rig("velocity")
    drv.bring_up()
    run(clk, emu, drv, 0.2)
    emu.bus_off(2, 0.5)
    run(clk, emu, drv, 0.5)
    assert not drv.available[1]
    run(clk, emu, drv, 0.2)
    assert drv.last_emcy_code[1] == 0x81FD and "CAN bus off" in " ".join(drv.events)
    run(clk, emu, drv, 1.0)
    assert drv.available[1]


def test_master_send_error_backs_off(rig):
    clk, emu, drv, mb = rig("velocity")
    drv.bring_up()
    real = mb.send
    fail = {"on": True}

    def send(msg, timeout=None):
        if fail["on"]:
            raise can.CanOperationError("bus-off")
        return real(msg, timeout)
    mb.send = send
    run(clk, emu, drv, 0.3)
    errs = drv.bus_errors
    assert errs >= 1 and errs < 6         # backed off, not one error per frame per cycle
    fail["on"] = False
    run(clk, emu, drv, 1.0)
    assert drv.available.all()


def test_bad_frames_rejected_and_counted(rig):
    clk, emu, drv, mb = rig("velocity")
    drv.bring_up()
    inj = can.Bus(interface="virtual", channel=mb.channel_id)
    try:
        inj.send(can.Message(arbitration_id=0x181, data=b"\x27\x06", is_extended_id=False))       # short
        inj.send(can.Message(arbitration_id=0x123, data=b"\x00", is_extended_id=False))           # unknown
        inj.send(can.Message(arbitration_id=0x189, data=bytes(6), is_extended_id=False))          # node 9
        inj.send(can.Message(arbitration_id=0x182, data=struct.pack("<Hi", 0x0004, 0), is_extended_id=False))
        run(clk, emu, drv, 0.05)
        r = drv.rejects
        assert r["wrong_length"] == 1 and r["unknown_cob_id"] == 1 and r["unconfigured_node"] == 1
        assert r["garbage_statusword"] == 1
        assert drv.available.all()
    finally:
        inj.shutdown()


def test_bringup_error_names_node_object_and_abort(rig):
    clk, emu, drv, _ = rig("velocity", max_current_A=40.0)   # 40000 mA > the 30000 mA limit
    with pytest.raises(BringUpError) as e:
        drv.bring_up()
    msg = str(e.value)
    assert "node 1" in msg and "0x3001:02" in msg and "0x06090031" in msg and "too high" in msg


def test_bringup_checks_the_part_0x1008_and_0x6502(rig):
    clk, emu, drv, _ = rig("velocity")
    emu.node(2).od[(od.SUPPORTED_DRIVE_MODES, 0)] = 0x0004        # a drive with PV only, no CSV
    with pytest.raises(BringUpError) as e:
        drv.bring_up()
    msg = str(e.value)
    assert "node 2" in msg and "0x6502" in msg and "0x00000004" in msg and "mode of operation 9" in msg
    clk, emu, drv, _ = rig("velocity")
    real = emu.node(3).sdo_read
    emu.node(3).sdo_read = lambda o: b"EPOS2" if o.index == od.DEVICE_NAME else real(o)   # another part
    with pytest.raises(BringUpError, match=r"node 3: 0x1008:00 \(Manufacturer device name\) = b'EPOS2': not an EPOS4"):
        drv.bring_up()
    assert drv.sdo_read_bytes(0, od.DEVICE_NAME, 0) == b"EPOS4"     # segmented upload, node 1


def test_bringup_silent_node_times_out(rig):
    clk, emu, drv, _ = rig("velocity", bringup_timeout_s=0.2)
    emu.set_silent(1)
    with pytest.raises(BringUpError, match="node 1: no boot-up"):
        drv.bring_up()


def test_kill_the_master_drive_quick_stops(rig):
    clk, emu, drv, _ = rig("velocity")
    drv.bring_up()
    drv.cmd[:] = 100.0
    run(clk, emu, drv, 1.5)
    assert abs(emu.speed_rad_s(1)) > 95
    # the master dies: nothing more is sent; the emulator keeps running on its own
    for _ in range(40):
        clk.advance(0.05)
        emu.step(clk.t_s)
    for n in IDS:
        assert emu.state(n) == State.FAULT
        assert abs(emu.speed_rad_s(n)) < 1.0
        assert emu.node(n).od[(od.ERROR_CODE, 0)] == 0x8130


def test_safe_stop_wall_clock():
    ch = "t-" + uuid.uuid4().hex
    eb, mb = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    clk = WallClock()
    emu = Epos4Emulator.builtin(eb, IDS, clk)
    drv = Epos4Driver(mb, IDS, clk, pump=emu.poll, cycle_period_s=0.01)
    try:
        drv.bring_up()
        drv.cmd[:] = 50.0
        for _ in range(40):
            drv.cycle(clk.now()); emu.poll(); time.sleep(0.01)
        assert drv.safe_stop(timeout_s=3.0, step=lambda t: (emu.poll(), time.sleep(0.005)))
        assert all(emu.state(n) == State.SWITCH_ON_DISABLED for n in IDS)
        assert all(abs(emu.speed_rad_s(n)) < 2.0 for n in IDS)
    finally:
        eb.shutdown(); mb.shutdown()


# ---- emulator against the independent canopen implementation ------------------------------

def _canopen_od():
    import canopen
    from canopen.objectdictionary import ODRecord, ODVariable, ObjectDictionary
    d = ObjectDictionary()
    by_index = {}
    for o in od.OBJECTS:
        by_index.setdefault(o.index, []).append(o)
    for index, objs in by_index.items():
        if len(objs) == 1 and objs[0].sub == 0:
            o = objs[0]
            v = ODVariable(o.name, index, 0)
            v.data_type = od.TYPES[o.type][2]
            v.access_type = o.access
            d.add_object(v)
        else:
            r = ODRecord(objs[0].name, index)
            for o in objs:
                v = ODVariable(o.name, index, o.sub)
                v.data_type = od.TYPES[o.type][2]
                v.access_type = o.access
                r.add_member(v)
            d.add_object(r)
    return d


def test_emulator_vs_canopen_sdo_and_cia402():
    import canopen
    from canopen.profiles.p402 import BaseNode402
    ch = "t-" + uuid.uuid4().hex
    eb = can.Bus(interface="virtual", channel=ch)
    emu = Epos4Emulator.builtin(eb, [5], WallClock())
    emu.poll(); emu.poll()
    emu.start_thread()
    net = canopen.Network()
    net.connect(interface="virtual", channel=ch)
    try:
        node = BaseNode402(5, _canopen_od())
        net.add_node(node)
        assert node.sdo[0x1018][1].raw == 0xFB
        node.sdo[0x6060].raw = 9
        assert node.sdo[0x6061].raw == 9
        node.sdo[0x1017].raw = 50
        assert node.sdo[0x1017].raw == 50
        with pytest.raises(canopen.SdoAbortedError) as e:
            node.sdo.upload(0x5FFF, 0)        # (0x2000 is the node id: it exists on an EPOS4)
        assert e.value.code == 0x06020000
        with pytest.raises(canopen.SdoAbortedError) as e:
            node.sdo.upload(0x6041, 7)
        assert e.value.code == 0x06090011
        with pytest.raises(canopen.SdoAbortedError) as e:
            node.sdo.download(0x6041, 0, b"\x00\x00")
        assert e.value.code == 0x06010002
        with pytest.raises(canopen.SdoAbortedError) as e:
            node.sdo.download(0x6060, 0, b"\x07")     # mode 7 does not exist
        assert e.value.code == 0x06090030
        # CiA 402 helper to Operation enabled (statusword via TPDO1 on SYNC)
        node.nmt.state = "PRE-OPERATIONAL"
        node.setup_402_state_machine()
        node.nmt.state = "OPERATIONAL"
        net.sync.start(0.01)
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED"
        assert emu.state(5) == State.OPERATION_ENABLED
    finally:
        try:
            net.sync.stop()
        except Exception:
            pass
        emu.stop()
        net.disconnect()
        eb.shutdown()


# ---- physics against closed forms ---------------------------------------------------------

def test_physics_velocity_loop_first_order():
    t = np.arange(0, 0.5, 0.001)
    v, _ = simulate_log(WheelTruth(current_loop_time_constant_s=0.0), "velocity", t, np.full(t.size, 100.0))
    # row k is sampled before command k acts: the response lags one 1 ms step
    expect = 100.0 * (1 - np.exp(-np.maximum(t - 0.001, 0.0) / 0.05))
    # the discrete Euler loop vs the continuous first order: within 1 % of the step
    assert np.max(np.abs(v - expect)) < 1.0


def test_physics_coulomb_viscous_deceleration_closed_form():
    tr = WheelTruth(coulomb_friction_Nm=2e-4, viscous_friction_Nm_s_per_rad=1e-6)
    ph = WheelPhysics(tr, dt_s=1e-4, initial_speed_rad_s=50.0)
    ph.set_command("disabled", 0.0)
    ph.advance(1.0)
    a, b, J = 2e-4, 1e-6, 8.1e-5      # J w' = -a - b w -> w(t) = (w0 + a/b) e^{-bt/J} - a/b
    expect = (50 + a / b) * math.exp(-b * 1.0 / J) - a / b
    assert abs(ph.speed_rad_s - expect) < 0.05
    ph.advance(30.0)
    assert ph.speed_rad_s == 0.0             # stops and sticks, never reverses


def test_from_effects_names_and_errors():
    tr = WheelTruth.from_effects(WheelTruth(), [{"name": "current_deadband", "parameters": {"width_A": 0.3}},
                                                {"name": "speed_filter", "parameters": {"time_constant_s": 0.02}}])
    assert tr.current_deadband_A == 0.3 and tr.speed_filter_time_constant_s == 0.02
    with pytest.raises(ValueError, match="unknown effect"):
        WheelTruth.from_effects(WheelTruth(), [{"name": "magic", "parameters": {}}])
    with pytest.raises(ValueError, match="width"):
        WheelTruth.from_effects(WheelTruth(), [{"name": "current_deadband", "parameters": {"widht_A": 1}}])


def test_transport_delay_shifts_response():
    t = np.arange(0, 0.3, 0.001)
    cmd = np.full(t.size, 1.0)
    v0, _ = simulate_log(WheelTruth(current_loop_time_constant_s=0.0), "current", t, cmd)
    v1, _ = simulate_log(WheelTruth(current_loop_time_constant_s=0.0, transport_delay_s=0.02), "current", t, cmd)
    assert np.allclose(v1[20:], v0[:-20], atol=1e-9)
