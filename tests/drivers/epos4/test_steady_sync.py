"""The steady SYNC pass (ground/drives/epos4/steady_sync.py) against the per-node path.

The same traffic runs twice, with ``steady_sync`` on and off: the EPOS4 master's bring-up and
cycles; SDO requests from another master (a read, a TxPDO's transmission type set to every
third SYNC, to every SYNC while its counter runs and back, an RxPDO remapped onto another
COB-ID and fed there); an EMCY fault and its reset; a current-limit event; commands that drive the
current limit in and out; then the master falling silent until the drives' heartbeat consumers
time out. Every frame on the bus, in order, every dictionary and every physics state must be
the same, and the pass must have handled the steady SYNCs. The readouts' conversions are
checked against Python's own rounding.
"""
import math
import uuid

import can
import numpy as np
import pytest

from flightsw.clock import ManualClock
from flightsw.drivers.epos4 import objects as od, sdo
from flightsw.drivers.epos4.driver import Epos4Driver
from ground.drives.epos4.emulator import Epos4Emulator
from ground.drives.epos4.physics import (S_I, S_ILIM_ACTIVE, S_OMEGA_H, S_OMEGA_R, WheelPhysics,
                                            WheelTruth)
from ground.drives.epos4.readouts import (C_KT, C_RATED, R_CURRENT, R_LIMIT, R_TORQUE, R_VEL,
                                             R_VEL_AVG, ReadoutTable)
from ground.drives.epos4.truth import FaultEventConfig

IDS = [1, 2, 3, 4]
DT = 0.05


def _sdo_write(bus, node, index, sub, value, size):
    bus.send(can.Message(arbitration_id=sdo.SDO_RX_BASE + node, is_extended_id=False,
                         data=sdo.download_request(index, sub, int(value).to_bytes(size, "little"))))


def _remap_rpdo2(node, cob, mapped):
    """A third-party master's remap of RxPDO2 in the usual order (CiA 301), as frames."""
    def w(index, sub, value, size):
        return can.Message(arbitration_id=sdo.SDO_RX_BASE + node, is_extended_id=False,
                           data=sdo.download_request(index, sub, int(value).to_bytes(size, "little")))
    return [can.Message(arbitration_id=0, is_extended_id=False, data=bytes([0x80, node])),   # pre-op
            w(od.RPDO_COMM + 1, 1, 0x80000000 | cob, 4), w(od.RPDO_MAP + 1, 0, 0, 1),
            w(od.RPDO_MAP + 1, 1, mapped, 4), w(od.RPDO_MAP + 1, 0, 1, 1),
            w(od.RPDO_COMM + 1, 2, 1, 1), w(od.RPDO_COMM + 1, 1, cob, 4),
            can.Message(arbitration_id=0, is_extended_id=False, data=bytes([0x01, node]))]   # start


def _node_state(node):
    """What a node keeps besides its dictionary and physics (SYNC counters, buffered RxPDOs,
    timers' marks)."""
    return (list(node.sync_count), list(node.rpdo_pending), node.prev_cw, node.next_hb,
            node.master_hb_last, list(node.tpdo_last_s), list(node.tpdo_held))


def _traffic(steady: bool, mode: str):
    ch = "steady-" + uuid.uuid4().hex
    eb = can.Bus(interface="rwhil_inproc", channel=ch)
    mb = can.Bus(interface="rwhil_inproc", channel=ch)
    sniffer = can.Bus(interface="rwhil_inproc", channel=ch)      # sees every frame of the others
    clk = ManualClock(0.0)
    emu = Epos4Emulator.builtin(eb, IDS, clk, steady_sync=steady)
    emu.events = [FaultEventConfig(at_s=9.0, node_id=4, kind="current_limit", limit_A=1.5)]
    drv = Epos4Driver(mb, IDS, clk, directions=(1, -1, -1, 1), mode=mode, pump=emu.poll)
    frames = []
    try:
        drv.bring_up()
        for k in range(400):
            clk.advance(DT)
            big = 1.0 if (k // 25) % 2 == 0 else -1.0          # square waves: the current limit engages
            if mode == "velocity":
                drv.cmd[:] = [big * 250.0 + 20.0 * math.sin(0.1 * k + j) for j in range(4)]
            else:
                drv.cmd[:] = [big * 0.2 + 0.02 * math.sin(0.1 * k + j) for j in range(4)]
            if k == 100:                                        # another master reads 0x606C of node 1
                sniffer.send(can.Message(arbitration_id=sdo.SDO_RX_BASE + 1, is_extended_id=False,
                                         data=sdo.upload_request(od.VELOCITY_ACTUAL, 0)))
            if k == 160:
                emu.inject_fault(2, 0x4210)                     # the driver resets it
            if k == 250:                                        # node 3's TxPDO2 on every 3rd SYNC
                _sdo_write(sniffer, 3, od.TPDO_COMM + 1, 2, 3, 1)
            if k == 301:                                        # a request: this SYNC per node,
                sniffer.send(can.Message(arbitration_id=sdo.SDO_RX_BASE + 1, is_extended_id=False,
                                         data=sdo.upload_request(od.STATUSWORD, 0)))
            if k == 302:                                        # the pass rebuilt on a type-1 TxPDO
                _sdo_write(sniffer, 3, od.TPDO_COMM + 1, 2, 1, 1)     # whose counter was running
            if k == 320:
                _sdo_write(sniffer, 3, od.TPDO_COMM + 1, 2, 3, 1)
            if k == 200:          # node 1's RxPDO2 on COB-ID 0x311 (default 0x301), mapping the
                #                   target the driver's RxPDO1 does not write (0x6071 in CSV, 0x60FF in CST)
                for m in _remap_rpdo2(1, 0x311, 0x60710010 if mode == "velocity" else 0x60FF0020):
                    sniffer.send(m)
            drv.cycle(clk.t_s)
            if 210 <= k < 260:    # after the driver's RxPDO1: on the configured ID, and the default one
                target = (-300 + k).to_bytes(2 if mode == "velocity" else 4, "little", signed=True)
                sniffer.send(can.Message(arbitration_id=0x311 if k % 5 else 0x301, is_extended_id=False,
                                         data=target))
            emu.step(clk.t_s)
            m = sniffer.recv(timeout=0)
            while m is not None:
                frames.append((m.arbitration_id, bytes(m.data)))
                m = sniffer.recv(timeout=0)
        for _ in range(40):             # then the master dies: the drives time out (0x8130)
            clk.advance(DT)
            emu.step(clk.t_s)
            m = sniffer.recv(timeout=0)
            while m is not None:
                frames.append((m.arbitration_id, bytes(m.data)))
                m = sniffer.recv(timeout=0)
        state = {n: (dict(emu.node(n).od), emu.node(n).physics._s.copy(), emu.node(n).state,
                     emu.node(n).limit_active, emu.node(n).position_inc, _node_state(emu.node(n)))
                 for n in IDS}
        return frames, state, emu.steady_syncs, dict(emu.counters)
    finally:
        for b in (eb, mb, sniffer):
            b.shutdown()


@pytest.mark.parametrize("mode", ["velocity", "torque"])
def test_steady_pass_sends_and_leaves_what_the_per_node_path_does(mode):
    f_ref, s_ref, n_ref, c_ref = _traffic(False, mode)
    f, s, n_steady, c = _traffic(True, mode)
    assert n_ref == 0
    syncs = sum(1 for cob, _ in f_ref if cob == 0x080)
    assert syncs >= 400
    # the pass handled the steady SYNCs: those at which every node last said Operation enabled
    # (statusword & 0x6F == 0x27 in its TxPDO1), but the few after a change (the SDO request,
    # the fault reset's controlwords)
    last_sw, all_enabled = {}, 0
    for cob, d in f_ref:
        if 0x181 <= cob <= 0x184:
            last_sw[cob - 0x180] = int.from_bytes(d[:2], "little")
        elif cob == 0x080:
            all_enabled += all(last_sw.get(n, 0) & 0x6F == 0x27 for n in IDS)
    assert all_enabled >= 300
    assert all_enabled - 8 <= n_steady <= all_enabled, (n_steady, all_enabled, syncs)
    # what was on the bus: the same frames in the same order
    assert len(f) == len(f_ref)
    first = next((i for i, (a, b) in enumerate(zip(f, f_ref)) if a != b), None)
    assert first is None, (first, f[first], f_ref[first])
    # the limit bit went on and off (the statusword event path inside the pass), and the fault came
    sw = [int.from_bytes(d[:2], "little") for cob, d in f_ref if 0x181 <= cob <= 0x184]
    assert any(w & 0x0800 for w in sw) and any(not w & 0x0800 for w in sw)
    assert any(cob == 0x082 for cob, _ in f_ref)             # node 2's EMCY
    k3 = [i for i, (cob, _) in enumerate(f_ref) if cob == 0x283]             # node 3's TxPDO2
    syncs_between = [sum(1 for cob, _ in f_ref[a:b] if cob == 0x080) for a, b in zip(k3[-20:], k3[-19:])]
    assert set(syncs_between) == {3}, syncs_between                          # the type-3 path ran
    for node in IDS:                                          # the consumer heartbeat timed out
        assert (0x080 + node, bytes([0x30, 0x81, 0x11, 0, 0, 0, 0, 0])) in f_ref[-200:]
    assert c == c_ref
    for node in IDS:
        od_ref, phys_ref, st_ref, la_ref, pos_ref, more_ref = s_ref[node]
        od_, phys, st, la, pos, more = s[node]
        assert od_ == od_ref
        np.testing.assert_array_equal(phys, phys_ref)
        assert (st, la, pos, more) == (st_ref, la_ref, pos_ref, more_ref)
    # the remapped RxPDO2 was received on its configured COB-ID: node 1's dictionary holds the
    # last value sent there (the frames on the default ID 0x301 are not its any more)
    key = (0x6071, 0) if mode == "velocity" else (0x60FF, 0)
    assert s_ref[1][0][key] == -300 + 259
    assert c_ref["ignored"] >= 10


def _python_readouts(s, i_A, kt, rated):
    """The conversions as the drive states them, in plain Python (the per-node code before the steady pass)."""
    def i32(v):
        return max(-2 ** 31, min(2 ** 31 - 1, v))
    rpm = 60.0 / (2.0 * math.pi)
    v_avg = i32(round(s[S_OMEGA_R] * rpm))
    v = i32(round(s[S_OMEGA_H] * rpm))
    i_mA = i32(round(i_A * 1000.0))
    torque = max(-32768, min(32767, round(i_mA * 1e-3 * kt / rated * 1000.0)))
    return v_avg, v, i_mA, torque, s[S_ILIM_ACTIVE] != 0.0


def test_readouts_round_ties_to_even_and_clip_like_python():
    rng = np.random.default_rng(3)
    wheels = [WheelPhysics(WheelTruth()) for _ in range(3)]       # no current noise: S_I is read
    table = ReadoutTable(wheels)
    rpm = 60.0 / (2.0 * math.pi)
    cases = [(2.5 / rpm, 0.0025), (-2.5 / rpm, -0.0005), (3.5 / rpm, 0.0015), (1e9, 80.0), (-1e9, -80.0),
             (0.49999999999999994 / rpm, 2.5e-3)]
    cases += [(float(w), float(i)) for w, i in zip(rng.normal(0, 600, 200), rng.normal(0, 3, 200))]
    kt, rated = 0.0525, 0.0525 * 5.0
    table.const[:, C_KT] = kt
    table.const[:, C_RATED] = rated
    checked = 0
    for k in range(0, len(cases) - 2, 3):
        for j, w in enumerate(wheels):
            omega, i = cases[k + j]
            w._s[S_OMEGA_R] = omega
            w._s[S_OMEGA_H] = -omega
            w._s[S_I] = i
            w._s[S_ILIM_ACTIVE] = float(k % 2)
        rows = table.read()
        for j, w in enumerate(wheels):
            r = rows[6 * j:6 * j + 6]
            want = _python_readouts(w._s, w._s[S_I], kt, rated)
            assert (r[R_VEL_AVG], r[R_VEL], r[R_CURRENT], r[R_TORQUE], r[R_LIMIT] != 0) == want, (w._s, r, want)
            checked += 1
    assert checked >= 200
