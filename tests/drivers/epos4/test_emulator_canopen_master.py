"""The emulated EPOS4 as a third-party CANopen master sees it.

The master is the `canopen` package with ITS OWN object dictionary, written here from the
EPOS4 / CiA 301 / CiA 402 object lists (not from flightsw.drivers.epos4.objects), on a real
python-can virtual bus; the emulator serves node 3 from its own thread on the wall clock.
Where a behaviour needs exact times (TxPDO inhibit time) the emulator runs on a manual clock
and raw frames are checked instead.
"""
import gc
import math
import struct
import time
import uuid

import can
import numpy as np
import pytest

canopen = pytest.importorskip("canopen")
from canopen.objectdictionary import ODRecord, ODVariable, ObjectDictionary  # noqa: E402
from canopen.profiles.p402 import BaseNode402  # noqa: E402

from flightsw.clock import ManualClock  # noqa: E402
from flightsw.drivers.epos4.cia402 import State  # noqa: E402
from ground.drives.epos4.emulator import Epos4Emulator  # noqa: E402

NODE = 3
U8, U16, U32, I8, I16, I32, VS = 0x05, 0x06, 0x07, 0x02, 0x03, 0x04, 0x09
SAVE = 0x65766173      # "save" (CiA 301 0x1010)
LOAD = 0x64616F6C      # "load" (CiA 301 0x1011)


def _var(name, index, sub, dtype, access):
    v = ODVariable(name, index, sub)
    v.data_type = dtype
    v.access_type = access
    return v


def master_od() -> ObjectDictionary:
    """The dictionary a master would type from the drive's documentation."""
    d = ObjectDictionary()

    def var(index, name, dtype, access):
        d.add_object(_var(name, index, 0, dtype, access))

    def rec(index, name, subs):
        r = ODRecord(name, index)
        for sub, (sname, dtype, access) in subs.items():
            r.add_member(_var(sname, index, sub, dtype, access))
        d.add_object(r)

    var(0x1000, "Device type", U32, "ro")
    var(0x1001, "Error register", U8, "ro")
    rec(0x1003, "Pre-defined error field", {0: ("Number of errors", U8, "rw"),
                                            **{k: (f"Standard error field {k}", U32, "ro") for k in range(1, 6)}})
    var(0x1005, "COB-ID SYNC", U32, "rw")
    var(0x1008, "Manufacturer device name", VS, "const")
    var(0x1009, "Manufacturer hardware version", VS, "const")
    var(0x100A, "Manufacturer software version", VS, "const")
    rec(0x1010, "Store parameters", {0: ("Highest sub-index", U8, "const"), 1: ("Save all parameters", U32, "rw")})
    rec(0x1011, "Restore default parameters", {0: ("Highest sub-index", U8, "const"),
                                               1: ("Restore all default parameters", U32, "rw")})
    var(0x1014, "COB-ID EMCY", U32, "rw")
    rec(0x1016, "Consumer heartbeat time", {0: ("Highest sub-index", U8, "const"),
                                            1: ("Consumer heartbeat time 1", U32, "rw")})
    var(0x1017, "Producer heartbeat time", U16, "rw")
    rec(0x1018, "Identity object", {0: ("Highest sub-index", U8, "const"), 1: ("Vendor-ID", U32, "ro"),
                                    2: ("Product code", U32, "ro"), 3: ("Revision number", U32, "ro"),
                                    4: ("Serial number", U32, "ro")})
    for n in range(4):
        rec(0x1400 + n, f"RxPDO {n + 1} parameter", {0: ("Highest sub-index", U8, "const"),
                                                     1: ("COB-ID", U32, "rw"), 2: ("Transmission type", U8, "rw")})
        rec(0x1800 + n, f"TxPDO {n + 1} parameter", {0: ("Highest sub-index", U8, "const"),
                                                     1: ("COB-ID", U32, "rw"), 2: ("Transmission type", U8, "rw"),
                                                     3: ("Inhibit time", U16, "rw")})
        for base, what in ((0x1600, "RxPDO"), (0x1A00, "TxPDO")):
            rec(base + n, f"{what} {n + 1} mapping", {0: ("Number of mapped objects", U8, "rw"),
                                                      **{k: (f"Mapped object {k}", U32, "rw") for k in range(1, 9)}})
    var(0x2000, "Node-ID", U8, "rw")
    rec(0x3001, "Motor data", {0: ("Highest sub-index", U8, "const"), 1: ("Nominal current", U32, "rw"),
                               2: ("Output current limit", U32, "rw"), 3: ("Number of pole pairs", U8, "rw"),
                               5: ("Torque constant", U32, "rw")})
    rec(0x30D3, "Velocity actual values", {1: ("Velocity actual value averaged", I32, "ro")})
    var(0x603F, "Error code", U16, "ro")
    var(0x6040, "Controlword", U16, "rw")
    var(0x6041, "Statusword", U16, "ro")
    var(0x6060, "Modes of operation", I8, "rw")
    var(0x6061, "Modes of operation display", I8, "ro")
    var(0x6064, "Position actual value", I32, "ro")
    var(0x606C, "Velocity actual value", I32, "ro")
    var(0x6080, "Max motor speed", U32, "rw")
    var(0x6083, "Profile acceleration", U32, "rw")
    var(0x6084, "Profile deceleration", U32, "rw")
    var(0x6085, "Quick stop deceleration", U32, "rw")
    var(0x60FF, "Target velocity", I32, "rw")
    var(0x6502, "Supported drive modes", U32, "ro")
    return d


class SteerableClock:
    """The wall clock (monotonic) until :meth:`freeze`; then only :meth:`advance` moves it, so a
    test can measure rates against exact emulator time whatever the machine's load;
    :meth:`release` goes back to wall time without a jump."""

    def __init__(self):
        self._offset = -time.monotonic()
        self._frozen = None

    def now(self) -> float:
        f = self._frozen
        return f if f is not None else time.monotonic() + self._offset

    def freeze(self) -> None:
        self._frozen = self.now()

    def advance(self, dt_s: float) -> None:
        self._frozen += dt_s

    def release(self) -> None:
        self._offset = self._frozen - time.monotonic()
        self._frozen = None


@pytest.fixture
def master():
    ch = "t-" + uuid.uuid4().hex
    eb = can.Bus(interface="virtual", channel=ch)
    emu = Epos4Emulator.builtin(eb, [NODE], SteerableClock())
    emu.poll()
    emu.start_thread()
    net = canopen.Network()
    net.connect(interface="virtual", channel=ch)
    node = BaseNode402(NODE, master_od())
    net.add_node(node)
    try:
        yield net, node, emu
    finally:
        try:
            net.sync.stop()
        except Exception:          # noqa: BLE001 - SYNC may never have been started
            pass
        emu.stop()
        net.disconnect()
        eb.shutdown()


def _abort_code(fn, *args, **kw) -> int:
    with pytest.raises(canopen.SdoAbortedError) as e:
        fn(*args, **kw)
    _disarm_half_built_streams(e.tb)
    return e.value.code


def _disarm_half_built_streams(tb) -> None:
    """Keep canopen's finaliser of an aborted segmented download off the bus.

    canopen 2.4.1's ``WritableStream.__init__`` raises when the server aborts the initiate, and
    the half-built stream's finaliser (``io.IOBase.__del__`` -> ``close()``) then sends a closing
    segment through ``Network.send_message``. The traceback keeps the stream in a reference
    cycle, so the garbage collector runs that finaliser at whatever allocation comes next; when
    that is inside ``send_message`` itself (it holds ``send_lock``, a plain Lock, while the
    virtual bus deep-copies the frame) the thread waits on its own lock for ever. Seen: the
    suite hung in test_segmented_download (py-spy: ``send_message`` -> ``VirtualBus.send`` ->
    ``deepcopy`` -> ``WritableStream.close`` -> ``send_message``). The library's own
    BlockDownloadStream guards its close() with ``_initialized``; WritableStream does not, so
    the test marks such a stream finished (nothing left to send) before it is dropped."""
    while tb is not None:
        obj = tb.tb_frame.f_locals.get("self")
        if isinstance(obj, canopen.sdo.client.WritableStream):
            obj._done = True
        tb = tb.tb_next


def _wait(cond, timeout_s=2.0):
    t_end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > t_end:
            return False
        time.sleep(0.005)
    return True


def _emcy_codes(node):
    return [e.code for e in node.emcy.log]


# ---- SDO ------------------------------------------------------------------------------------

def test_segmented_upload_of_identity_strings(master):
    net, node, emu = master
    assert node.sdo.upload(0x1008, 0) == b"EPOS4"           # 5 bytes: one segment
    assert node.sdo[0x1008].raw == "EPOS4"
    for index in (0x1009, 0x100A):                          # 15 bytes: three segments, toggled
        text = node.sdo[index].raw
        assert len(text) > 7 and text.isprintable()
    assert node.sdo[0x1018][1].raw == 0xFB                   # expedited still works
    # block transfer is not offered: answered "command specifier not valid"
    assert _abort_code(lambda: node.sdo.open(0x1008, 0, "rb", block_transfer=True).read()) == 0x05040001


def test_segmented_download(master):
    net, node, emu = master
    # a 4-byte value sent as a segmented transfer (the master's choice) lands like an expedited one
    node.sdo.download(0x1017, 0, struct.pack("<H", 123), force_segment=True)
    assert node.sdo[0x1017].raw == 123
    node.sdo.download(0x1010, 1, struct.pack("<I", SAVE), force_segment=True)
    # 5 bytes (segmented, size indicated) to a 2-byte object: too long, and the server stays usable
    assert _abort_code(node.sdo.download, 0x1017, 0, b"\x01\x02\x03\x04\x05") == 0x06070012
    assert _abort_code(node.sdo.download, 0x1008, 0, b"EPOS2!") == 0x06010002
    half_built = [o for o in gc.get_objects()
                  if type(o) is canopen.sdo.client.WritableStream and not o._done]
    assert half_built == []             # else a finaliser could send under send_lock (above)
    gc.collect()
    assert node.sdo[0x1017].raw == 123


def test_sdo_abort_codes_unchanged(master):
    net, node, emu = master
    assert _abort_code(node.sdo.upload, 0x5FFF, 0) == 0x06020000           # no such object
    assert _abort_code(node.sdo.upload, 0x1800, 7) == 0x06090011           # no such subindex
    assert _abort_code(node.sdo.download, 0x6041, 0, b"\x00\x00") == 0x06010002   # read-only
    assert _abort_code(node.sdo.download, 0x6502, 0, b"\x00\x00\x00\x00") == 0x06010002
    assert _abort_code(node.sdo.download, 0x6060, 0, b"\x07") == 0x06090030      # no mode 7
    assert _abort_code(node.sdo.download, 0x1003, 0, b"\x03") == 0x06090030      # only 0 clears
    assert _abort_code(node.sdo.download, 0x1005, 0, struct.pack("<I", 0x40000080)) == 0x06090030
    assert _abort_code(node.sdo.download, 0x2000, 0, b"\x00") == 0x06090032      # node id 1..127


def test_objects_a_real_drive_has(master):
    net, node, emu = master
    assert node.sdo[0x1005].raw == 0x80
    assert node.sdo[0x1014].raw == 0x80 + NODE
    assert node.sdo[0x2000].raw == NODE
    assert node.sdo[0x1800][3].raw == 0
    modes = node.sdo[0x6502].raw
    # the modes the driver and this test use, as BaseNode402 decodes 0x6502 (CiA 402 bits)
    assert node.is_op_mode_supported("PROFILED VELOCITY")
    assert node.is_op_mode_supported("CYCLIC SYNCHRONOUS VELOCITY")
    assert node.is_op_mode_supported("CYCLIC SYNCHRONOUS TORQUE")
    assert not node.is_op_mode_supported("PROFILED POSITION")     # not run by the emulator
    assert modes & 0x304 == 0x304
    assert node.sdo[0x6083].raw >= 1 and node.sdo[0x6084].raw >= 1


def test_error_history_counts_emcy_newest_first_and_clears(master):
    net, node, emu = master
    assert node.sdo[0x1003][0].raw == 0
    # heartbeat consumer on master id 0x7E, 100 ms: one heartbeat, then silence -> EMCY 0x8130
    node.sdo[0x1016][1].raw = (0x7E << 16) | 100
    net.send_message(0x700 + 0x7E, b"\x05")
    assert _wait(lambda: _emcy_codes(node) == [0x8130])        # canopen's EMCY consumer log
    assert node.sdo[0x1003][0].raw == 1
    assert node.sdo[0x1003][1].raw & 0xFFFF == 0x8130
    assert node.sdo[0x1001].raw & 0x10                      # communication error bit
    # a second, different EMCY: count 2, the newest first
    emu.send_emcy(NODE, 0x4210)
    assert _wait(lambda: _emcy_codes(node) == [0x8130, 0x4210])
    assert node.sdo[0x1003][0].raw == 2
    assert node.sdo[0x1003][1].raw & 0xFFFF == 0x4210
    assert node.sdo[0x1003][2].raw & 0xFFFF == 0x8130
    # fault reset sends EMCY 0x0000 ("no error"): not an entry
    node.sdo[0x6040].raw = 0x0000
    node.sdo[0x6040].raw = 0x0080
    assert _wait(lambda: _emcy_codes(node) == [0x8130, 0x4210, 0x0000])
    assert node.emcy.active == []                           # canopen: the reset clears its list
    assert node.sdo[0x1003][0].raw == 2
    node.sdo[0x1003][0].raw = 0                             # clear
    assert node.sdo[0x1003][0].raw == 0
    assert node.sdo[0x1003][1].raw == 0 and node.sdo[0x1003][2].raw == 0


def test_store_and_restore_signatures(master):
    net, node, emu = master
    assert node.sdo[0x1010][1].raw == 1 and node.sdo[0x1011][1].raw == 1   # "on command"
    for wrong in (0x00000000, 0x65766174, LOAD):
        assert _abort_code(node.sdo.download, 0x1010, 1, struct.pack("<I", wrong)) == 0x08000020
    for wrong in (0x00000000, SAVE):
        assert _abort_code(node.sdo.download, 0x1011, 1, struct.pack("<I", wrong)) == 0x08000020
    node.sdo[0x1017].raw = 250
    node.sdo[0x6083].raw = 1234
    node.sdo[0x1010][1].raw = SAVE
    node.sdo[0x1017].raw = 70                               # changed after the save
    node.sdo[0x6083].raw = 77
    node.nmt.state = "RESET"                                # reset node: back to the saved values
    assert _wait(lambda: emu.node(NODE).booted and emu.node(NODE).od[(0x1017, 0)] == 250)
    assert node.sdo[0x1017].raw == 250 and node.sdo[0x6083].raw == 1234
    node.sdo[0x1011][1].raw = LOAD                           # factory values from the next reset
    assert node.sdo[0x1017].raw == 250                      # (not at once: CiA 301)
    node.nmt.state = "RESET"
    assert _wait(lambda: emu.node(NODE).od[(0x1017, 0)] == 0)
    assert node.sdo[0x1017].raw == 0 and node.sdo[0x6083].raw == 10000


# ---- PDOs and CiA 402 with BaseNode402 -------------------------------------------------------

def _map(pdo_map, *names):
    pdo_map.clear()
    for name in names:
        pdo_map.add_variable(*name) if isinstance(name, tuple) else pdo_map.add_variable(name)


def test_pdo_read_save_every_pdo_then_402_enable_pv_ramp_and_back(master):
    net, node, emu = master
    node.nmt.state = "PRE-OPERATIONAL"
    node.tpdo.read()
    node.rpdo.read()
    assert len(node.tpdo) == 4 and len(node.rpdo) == 4
    assert node.tpdo[1].cob_id == 0x180 + NODE and node.tpdo[1].enabled
    assert [v.index for v in node.tpdo[1]] == [0x6041] and [v.index for v in node.rpdo[1]] == [0x6040]
    assert not node.tpdo[2].enabled and node.tpdo[2].inhibit_time == 0
    # new maps on every PDO, saved with PdoMap.save()
    _map(node.rpdo[1], 0x6040, 0x60FF); node.rpdo[1].trans_type = 255; node.rpdo[1].enabled = True
    _map(node.rpdo[2], 0x6060); node.rpdo[2].trans_type = 255; node.rpdo[2].enabled = True
    _map(node.rpdo[3], 0x6083); node.rpdo[3].trans_type = 255; node.rpdo[3].enabled = False
    _map(node.rpdo[4], 0x6084); node.rpdo[4].trans_type = 255; node.rpdo[4].enabled = False
    _map(node.tpdo[1], 0x6041, 0x6061, 0x606C); node.tpdo[1].trans_type = 1; node.tpdo[1].enabled = True
    _map(node.tpdo[2], 0x6064, (0x30D3, 1)); node.tpdo[2].trans_type = 1; node.tpdo[2].enabled = True
    node.tpdo[2].cob_id = 0x280 + NODE
    _map(node.tpdo[3], 0x6041); node.tpdo[3].trans_type = 255; node.tpdo[3].inhibit_time = 20
    node.tpdo[3].enabled = False
    _map(node.tpdo[4], 0x603F, 0x1001); node.tpdo[4].trans_type = 254; node.tpdo[4].enabled = False
    for n in range(1, 5):
        node.rpdo[n].save()
        node.tpdo[n].save()
    # the drive holds them (raw SDO reads, independent of canopen's PdoMap)
    assert node.sdo[0x1A00][0].raw == 3 and node.sdo[0x1A00][3].raw == 0x606C0020
    assert node.sdo[0x1A01][1].raw == 0x60640020 and node.sdo[0x1A01][2].raw == 0x30D30120
    assert node.sdo[0x1802][3].raw == 20 and node.sdo[0x1802][1].raw & 0x80000000
    assert node.sdo[0x1803][2].raw == 254
    assert node.sdo[0x1600][2].raw == 0x60FF0020 and node.sdo[0x1401][2].raw == 255
    # and read() gives back what save() wrote
    node.tpdo.read()
    node.rpdo.read()
    assert [v.index for v in node.tpdo[1]] == [0x6041, 0x6061, 0x606C] and node.tpdo[1].trans_type == 1
    assert [v.index for v in node.tpdo[2]] == [0x6064, 0x30D3] and node.tpdo[2].enabled
    assert node.tpdo[3].inhibit_time == 20 and not node.tpdo[3].enabled
    assert [v.index for v in node.rpdo[1]] == [0x6040, 0x60FF]

    # CiA 402 with BaseNode402's own helpers (statusword by TPDO1 on SYNC, controlword by RPDO1)
    node.setup_402_state_machine(read_pdos=False)
    node.nmt.state = "OPERATIONAL"
    samples = []
    node.tpdo[1].add_callback(lambda m: samples.append((emu.clock.now(), m[0x606C].raw)))
    net.sync.start(0.01)
    node.op_mode = "PROFILED VELOCITY"                      # checks 0x6502, writes 0x6060 by RPDO2
    assert node.op_mode == "PROFILED VELOCITY"
    accel_rpm_s, decel_rpm_s = 2000, 4000
    node.sdo[0x6083].raw = accel_rpm_s
    node.sdo[0x6084].raw = decel_rpm_s
    node.state = "OPERATION ENABLED"
    assert node.state == "OPERATION ENABLED" and emu.state(NODE) == State.OPERATION_ENABLED

    # PV: the velocity ramps at 0x6083 up and 0x6084 down. Rates are measured against exact
    # emulator time: the clock is frozen and advanced by this thread, which sends each SYNC and
    # lets the emulator serve it (its own thread stopped), so load cannot stretch the time base.
    clk = emu.clock
    net.sync.stop()
    emu.stop()
    clk.freeze()
    pos = []
    node.tpdo[2].add_callback(lambda m: pos.append((clk.now(), m[0x6064].raw)))

    def run_syncs(n, dt_s=0.01):
        for _ in range(n):
            clk.advance(dt_s)
            k1, k2 = len(samples), len(pos)
            net.sync.transmit()
            emu.poll()
            assert _wait(lambda: len(samples) > k1 and len(pos) > k2, 2.0), "no TPDO after SYNC"
        return np.array(samples, dtype=float)

    target = 3000
    samples.clear()
    node.rpdo[1][0x60FF].raw = target
    node.rpdo[1].transmit()
    up = run_syncs(200)                                           # 2 s: the ramp takes 1.5 s
    assert up[-1, 1] > target - 30
    # position actual at constant speed: Hall increments, 6 x pole pairs per revolution
    pp = emu.node(NODE).od[(0x3001, 3)]
    pos.clear()
    run_syncs(50)
    (t0, p0), (t1, p1) = pos[0], pos[-1]
    samples.clear()
    node.rpdo[1][0x60FF].raw = 0
    node.rpdo[1].transmit()
    down = run_syncs(150)                                         # 1.5 s: the ramp takes 0.75 s
    assert abs(down[-1, 1]) < 30
    clk.release()
    emu.start_thread()
    net.sync.start(0.01)

    def slope(a, lo, hi):
        sel = (a[:, 1] > lo) & (a[:, 1] < hi)
        assert sel.sum() >= 20, f"only {sel.sum()} samples on the ramp"
        return np.polyfit(a[sel, 0], a[sel, 1], 1)[0]

    s_up = slope(up, 0.2 * target, 0.85 * target)
    s_down = slope(down, 0.15 * target, 0.8 * target)
    print(f"PV ramp: up {s_up:.0f} rpm/s (0x6083 {accel_rpm_s}), down {s_down:.0f} rpm/s (0x6084 {decel_rpm_s})")
    assert s_up == pytest.approx(accel_rpm_s, rel=0.05)
    assert s_down == pytest.approx(-decel_rpm_s, rel=0.05)
    inc_per_s = target / 60.0 * 6 * pp
    print(f"position: {(p1 - p0) / (t1 - t0):.0f} inc/s, expected {inc_per_s:.0f}")
    assert (p1 - p0) / (t1 - t0) == pytest.approx(inc_per_s, rel=0.02)

    # and back, again with BaseNode402's helpers
    node.state = "SWITCHED ON"
    assert emu.state(NODE) == State.SWITCHED_ON
    node.state = "SWITCH ON DISABLED"
    assert node.state == "SWITCH ON DISABLED" and emu.state(NODE) == State.SWITCH_ON_DISABLED


# ---- exact times: manual clock, raw frames ---------------------------------------------------

@pytest.fixture
def manual():
    """The emulator serving NODE on a manual clock (first poll done) and a raw master bus:
    ``(master_bus, emulator, clock)``."""
    ch = "t-" + uuid.uuid4().hex
    eb, mb = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    clk = ManualClock(0.0)
    emu = Epos4Emulator.builtin(eb, [NODE], clk)
    try:
        emu.poll()
        yield mb, emu, clk
    finally:
        eb.shutdown(); mb.shutdown()


def _raw_sdo(bus, emu, data: bytes, others=None) -> bytes:
    """One SDO request, its reply; frames seen before the reply go to ``others``."""
    bus.send(can.Message(arbitration_id=0x600 + NODE, data=data, is_extended_id=False))
    emu.poll()
    while True:
        m = bus.recv(timeout=0.5)
        assert m is not None, "no SDO reply"
        if m.arbitration_id == 0x580 + NODE:
            return bytes(m.data)
        if others is not None:
            others.append(m)


def test_tpdo_inhibit_time_holds_events_then_sends_the_latest(manual):
    mb, emu, clk = manual
    seen = []
    w = lambda i, s, fmt, v: _raw_sdo(mb, emu, bytes([{1: 0x2F, 2: 0x2B, 4: 0x23}[struct.calcsize(fmt)]])  # noqa: E731
                                      + struct.pack("<HB", i, s) + struct.pack(fmt, v).ljust(4, b"\0"), seen)
    assert w(0x1800, 3, "<H", 500)[0] == 0x80               # PDO valid: inhibit time refused
    assert w(0x1800, 1, "<I", 0x80000180 + NODE)[0] == 0x60
    assert w(0x1800, 3, "<H", 500)[0] == 0x60               # 50 ms
    assert w(0x1800, 1, "<I", 0x180 + NODE)[0] == 0x60
    mb.send(can.Message(arbitration_id=0, data=[1, NODE], is_extended_id=False))   # NMT start
    emu.poll()
    frames = []

    def drain():
        while (m := mb.recv(timeout=0)) is not None:
            seen.append(m)
        for m in seen:
            if m.arbitration_id == 0x180 + NODE:
                frames.append((clk.t_s, int.from_bytes(m.data[:2], "little")))
        seen.clear()

    drain()
    assert len(frames) == 1                                  # on entering OPERATIONAL
    frames.clear()
    clk.advance(0.1)
    for cw in (0x06, 0x07, 0x0F):                           # three statusword changes, 2 ms apart
        w(0x6040, 0, "<H", cw)
        clk.advance(0.002)
        emu.poll()
    drain()
    assert len(frames) == 1 and frames[0][1] & 0x6F == 0x21     # the first: ready to switch on
    for _ in range(40):                                      # 40 ms later: still held
        clk.advance(0.001)
        emu.poll()
        drain()
    assert len(frames) == 1
    for _ in range(20):
        clk.advance(0.001)
        emu.poll()
        drain()
    assert len(frames) == 2
    assert frames[1][0] - 0.1 == pytest.approx(0.05, abs=0.0015)   # at the inhibit time
    assert frames[1][1] & 0x6F == 0x27                       # the latest: operation enabled


def test_pv_ramp_manual_clock_matches_0x6083_and_halt_uses_0x6084(manual):
    mb, emu, clk = manual
    w = lambda i, s, fmt, v: _raw_sdo(mb, emu, bytes([{1: 0x2F, 2: 0x2B, 4: 0x23}[struct.calcsize(fmt)]])  # noqa: E731
                                      + struct.pack("<HB", i, s) + struct.pack(fmt, v).ljust(4, b"\0"))
    assert w(0x6060, 0, "<b", 3)[0] == 0x60
    assert w(0x6083, 0, "<I", 1500)[0] == 0x60
    assert w(0x6084, 0, "<I", 6000)[0] == 0x60
    for cw in (0x06, 0x07, 0x0F):
        assert w(0x6040, 0, "<H", cw)[0] == 0x60
    assert emu.state(NODE) == State.OPERATION_ENABLED
    assert w(0x60FF, 0, "<i", 2000)[0] == 0x60
    t, v = [], []
    for _ in range(120):                                     # 50 ms steps: the ramp is sub-stepped
        clk.advance(0.05)
        emu.poll()
        t.append(clk.t_s)
        v.append(emu.speed_rad_s(NODE) * 60 / (2 * math.pi))
    t, v = np.array(t), np.array(v)
    sel = (v > 300) & (v < 1700)
    s_up = np.polyfit(t[sel], v[sel], 1)[0]
    assert s_up == pytest.approx(1500, rel=0.02)
    assert v[-1] == pytest.approx(2000, abs=20)
    # CSV for comparison would jump: the first 50 ms of the ramp moved at most 1500 * 0.05 rpm
    assert v[0] < 1500 * 0.05 + 5
    # halt (controlword bit 8): down to 0 at the profile deceleration
    assert w(0x6040, 0, "<H", 0x010F)[0] == 0x60
    t, v = [], []
    for _ in range(20):
        clk.advance(0.05)
        emu.poll()
        t.append(clk.t_s)
        v.append(emu.speed_rad_s(NODE) * 60 / (2 * math.pi))
    t, v = np.array(t), np.array(v)
    sel = (v > 300) & (v < 1700)
    assert np.polyfit(t[sel], v[sel], 1)[0] == pytest.approx(-6000, rel=0.03)
    assert abs(v[-1]) < 20


def test_sdo_segment_protocol_errors_and_cob_ids_of_sync_and_emcy(manual):
    mb, emu, _ = manual
    seen = []
    req = lambda *b: _raw_sdo(mb, emu, bytes(b).ljust(8, b"\0"), seen)    # noqa: E731
    code = lambda r: (r[0], struct.unpack_from("<I", r, 4)[0])             # noqa: E731
    # upload 0x1009 (15 bytes): initiate says the size, segments toggle 0, 1, 0
    r = req(0x40, 0x09, 0x10, 0x00)
    assert r[0] == 0x41 and struct.unpack_from("<I", r, 4)[0] == 15
    r0, r1 = req(0x60), req(0x70)
    assert r0[0] == 0x00 and r1[0] == 0x10                  # 7 bytes each, not the last
    assert code(req(0x70)) == (0x80, 0x05030000)             # the toggle did not alternate
    assert code(req(0x60)) == (0x80, 0x05040001)             # no transfer any more
    # download: a segment without an initiate; a client abort ends a transfer
    assert code(req(0x00, 1, 2, 3)) == (0x80, 0x05040001)
    assert req(0x21, 0x17, 0x10, 0x00, 2, 0, 0, 0)[0] == 0x60       # 0x1017, 2 bytes announced
    assert code(req(0x10, 0x2C, 0x01)) == (0x80, 0x05030000)         # first segment must be t = 0
    assert req(0x21, 0x17, 0x10, 0x00, 2, 0, 0, 0)[0] == 0x60
    assert req(0x0B, 0x2C, 0x01)[0] == 0x20                          # n = 5, last: 300 ms
    assert emu.node(NODE).od[(0x1017, 0)] == 300
    assert req(0x21, 0x17, 0x10, 0x00, 2, 0, 0, 0)[0] == 0x60
    mb.send(can.Message(arbitration_id=0x600 + NODE, data=b"\x80" + bytes(7),
                        is_extended_id=False))                       # client abort: no reply
    emu.poll()
    assert code(req(0x0B, 0x2C, 0x01)) == (0x80, 0x05040001)
    assert code(req(0xC6, 0x17, 0x10, 0x00, 2, 0, 0, 0)) == (0x80, 0x05040001)   # block download
    assert code(req(0xA4, 0x08, 0x10, 0x00, 127, 0, 0, 0)) == (0x80, 0x05040001)  # block upload
    # 0x1005: the node takes SYNC on the COB-ID it holds
    assert code(req(0x23, 0x00, 0x18, 0x02, 1, 0, 0, 0)) == (0x80, 0x06070012)   # 4 bytes to a u8
    assert code(req(0x2B, 0x00, 0x18, 0x01, 0, 0)) == (0x80, 0x06070013)         # 2 bytes to a u32
    assert req(0x2F, 0x00, 0x18, 0x02, 1)[0] == 0x60                 # TxPDO1 every SYNC
    mb.send(can.Message(arbitration_id=0, data=[1, NODE], is_extended_id=False))
    emu.poll()
    assert req(0x23, 0x05, 0x10, 0x00, 0x90, 0, 0, 0)[0] == 0x60
    seen.clear()

    def tpdo1_after_sync(cob):
        mb.send(can.Message(arbitration_id=cob, data=b"", is_extended_id=False))
        emu.poll()
        while (m := mb.recv(timeout=0)) is not None:
            seen.append(m)
        n = sum(m.arbitration_id == 0x180 + NODE for m in seen)
        seen.clear()
        return n

    assert tpdo1_after_sync(0x080) == 0 and tpdo1_after_sync(0x090) == 1
    # 0x1014: EMCY on the COB-ID it holds; not while bit 31 is set; no change while valid
    assert code(req(0x23, 0x14, 0x10, 0x00, 0x95, 0, 0, 0)) == (0x80, 0x06090030)
    assert req(0x23, 0x14, 0x10, 0x00, 0x95, 0, 0, 0x80)[0] == 0x60
    emu.send_emcy(NODE, 0x1000)
    assert req(0x23, 0x14, 0x10, 0x00, 0x95, 0, 0, 0)[0] == 0x60
    emu.send_emcy(NODE, 0x1000)
    while (m := mb.recv(timeout=0)) is not None:
        seen.append(m)
    emcys = [m.arbitration_id for m in seen if len(m.data) == 8 and m.data[:2] == b"\x00\x10"]
    assert emcys == [0x95]
    assert req(0x40, 0x03, 0x10, 0x00)[4] == 2                       # both EMCYs in the history
