"""EPOS4 master, the bring-up: blocking but bounded, before the scheduler starts.

Per node: NMT reset communication and wait for the boot-up frame; the part check (0x1008
device name read by segmented upload starts with "EPOS4", 0x6502 supported drive modes has the
bit of the mode of operation; a failure says which object held what); SDO configuration (motor
data, current limit, max speed, rated torque, quick-stop deceleration, mode of operation,
interpolation period, producer heartbeat, consumer heartbeat on the master's id); PDO remap
(RxPDO1 = controlword + target velocity (CSV/PV) or target torque (CST); TxPDO1 = statusword +
velocity actual averaged; TxPDO2 = current actual averaged; transmission type 1; the other
PDOs disabled); NMT start; CiA 402 to Operation enabled. Every wait is bounded; a failure
raises :class:`BringUpError` naming the node, the object and the SDO abort code in words.
"""
from __future__ import annotations

import struct
import time
from typing import Callable

import can
import numpy as np

from flightsw.drivers.epos4 import cia402, emcy, nmt, objects as od, pdo, sdo
from flightsw.drivers.epos4.cia402 import State
from flightsw.drivers.epos4.cyclic import RPM_PER_RAD_S


class BringUpError(RuntimeError):
    pass


class BringUp:
    """The blocking half of :class:`flightsw.drivers.epos4.driver.Epos4Driver` (a mixin on the
    driver's state; frames go out and come in through the cyclic half's ``_send`` and
    ``_dispatch``, which also catches the SDO replies)."""

    def _wait(self, until: Callable[[], bool], timeout_s: float) -> bool:
        t_end = time.monotonic() + timeout_s
        while True:
            if self.pump is not None:
                self.pump()
            m = self.bus.recv(timeout=0 if self.pump is not None else 0.002)
            while m is not None:
                self._dispatch(m, self.clock.now())
                m = self.bus.recv(timeout=0)
            self._master_heartbeat(self.clock.now())
            if until():
                return True
            if time.monotonic() > t_end:
                return False
            if self.pump is not None:
                time.sleep(0.0005)

    def _sdo_exchange(self, i: int, request: bytes, index: int, sub: int, what: str) -> bytes:
        """Send one SDO request frame, return the reply frame (bounded wait)."""
        nid = self.node_ids[i]
        self._sdo_wait = (i, index, sub)
        self._sdo_reply = None
        self._send(can.Message(arbitration_id=sdo.SDO_RX_BASE + nid, data=request, is_extended_id=False))
        ok = self._wait(lambda: self._sdo_reply is not None, self.sdo_timeout_s)
        self._sdo_wait = None
        if not ok:
            raise BringUpError(f"node {nid}: SDO {what} {od.describe(index, sub)}: no reply within "
                               f"{self.sdo_timeout_s:g} s (0x05040000 {sdo.abort_name(0x05040000)})")
        return self._sdo_reply

    def _sdo(self, i: int, request: bytes, index: int, sub: int, what: str):
        nid = self.node_ids[i]
        self._sdo_exchange(i, request, index, sub, what)
        kind, ri, rs, val = sdo.parse_reply(self._sdo_reply)
        if kind == "abort":
            raise BringUpError(f"node {nid}: SDO {what} {od.describe(index, sub)} aborted: "
                               f"0x{val:08X} {sdo.abort_name(val)}")
        if (ri, rs) != (index, sub) or kind == "invalid":
            raise BringUpError(f"node {nid}: SDO {what} {od.describe(index, sub)}: unexpected reply {self._sdo_reply.hex()}")
        return val

    def sdo_write(self, i: int, index: int, sub: int, value: int) -> None:
        o = od.lookup(index, sub)
        self._sdo(i, sdo.download_request(index, sub, o.encode(value)), index, sub, "write")

    def sdo_read(self, i: int, index: int, sub: int) -> int:
        o = od.lookup(index, sub)
        payload = self._sdo(i, sdo.upload_request(index, sub), index, sub, "read")
        return o.decode(payload[:o.size].ljust(o.size, b"\0"))

    def sdo_read_bytes(self, i: int, index: int, sub: int, max_bytes: int = 256) -> bytes:
        """Upload any object (expedited or segmented, CiA 301), e.g. the 0x1008 device name."""
        nid = self.node_ids[i]
        where = f"node {nid}: SDO read {od.describe(index, sub)}"
        reply = self._sdo_exchange(i, sdo.upload_request(index, sub), index, sub, "read")
        if reply[0] != sdo.INITIATE_UPLOAD_SEGMENTED:
            kind, ri, rs, val = sdo.parse_reply(reply)
            if kind == "abort":
                raise BringUpError(f"{where} aborted: 0x{val:08X} {sdo.abort_name(val)}")
            if kind != "upload" or (ri, rs) != (index, sub):
                raise BringUpError(f"{where}: unexpected reply {reply.hex()}")
            return val                                  # expedited: 1..4 bytes
        size = struct.unpack_from("<I", reply, 4)[0]
        if size > max_bytes:
            raise BringUpError(f"{where}: {size} bytes, more than the {max_bytes} expected")
        data = bytearray()
        toggle = 0
        while True:
            reply = self._sdo_exchange(i, sdo.upload_segment_request(toggle), index, sub, "read")
            if reply[0] == sdo.CS_ABORT:
                code = struct.unpack_from("<I", reply, 4)[0]
                raise BringUpError(f"{where} aborted: 0x{code:08X} {sdo.abort_name(code)}")
            t, chunk, last = sdo.segment_payload(reply)
            if reply[0] >> 5 != 0 or t != toggle:
                raise BringUpError(f"{where}: unexpected segment {reply.hex()}")
            data += chunk
            if last:
                if len(data) != size:
                    raise BringUpError(f"{where}: {len(data)} bytes received, {size} announced")
                return bytes(data)
            if len(data) >= size:
                raise BringUpError(f"{where}: more than the {size} bytes announced")
            toggle ^= 1

    def check_part(self, i: int) -> None:
        """An EPOS4 that runs our mode of operation: 0x1008 names an EPOS4, 0x6502 has the mode."""
        nid = self.node_ids[i]
        name = self.sdo_read_bytes(i, od.DEVICE_NAME, 0)
        if not name.startswith(od.DEVICE_NAME_EPOS4):
            raise BringUpError(f"node {nid}: {od.describe(od.DEVICE_NAME, 0)} = {name!r}: not an EPOS4 "
                               f"(the driver speaks the EPOS4 object dictionary)")
        modes = self.sdo_read(i, od.SUPPORTED_DRIVE_MODES, 0)
        bit = od.DRIVE_MODE_BITS[self.op_mode]
        if not modes & bit:
            raise BringUpError(f"node {nid}: {od.describe(od.SUPPORTED_DRIVE_MODES, 0)} = 0x{modes:08X}: "
                               f"mode of operation {self.op_mode} ({self.mode}, bit 0x{bit:X}) not supported")

    def nmt(self, cs: int, node_id: int) -> None:
        self._send(can.Message(arbitration_id=nmt.NMT_COB_ID, data=nmt.command(cs, node_id), is_extended_id=False))

    def _remap(self, i: int, comm: int, mapidx: int, cob: int, mapping) -> None:
        self.sdo_write(i, comm, 1, cob | pdo.COB_ID_INVALID)
        self.sdo_write(i, mapidx, 0, 0)
        for k, (idx, sub) in enumerate(mapping, start=1):
            self.sdo_write(i, mapidx, k, od.mapping_entry(idx, sub))
        self.sdo_write(i, mapidx, 0, len(mapping))
        self.sdo_write(i, comm, 2, pdo.TRANSMISSION_SYNC)
        self.sdo_write(i, comm, 1, cob)

    def bring_up_node(self, i: int) -> None:
        nid = self.node_ids[i]
        self.t_heartbeat_s[i] = -np.inf
        self.nmt_state[i] = -1
        self.nmt(nmt.CS_RESET_COMMUNICATION, nid)
        if not self._wait(lambda: self.nmt_state[i] == nmt.BOOTUP, self.bringup_timeout_s):
            raise BringUpError(f"node {nid}: no boot-up message (0x{nmt.HEARTBEAT_BASE + nid:03X}) within "
                               f"{self.bringup_timeout_s:g} s after NMT reset communication")
        self.nmt(nmt.CS_PRE_OPERATIONAL, nid)
        self.check_part(i)
        w = self.sdo_write
        w(i, od.MOTOR_DATA, 2, int(round(self.max_current_A * 1000)))
        w(i, od.MOTOR_DATA, 5, int(round(self.kt * 1e6)))
        w(i, od.MAX_MOTOR_SPEED, 0, int(round(self.max_speed_rad_s * RPM_PER_RAD_S)))
        w(i, od.MOTOR_RATED_TORQUE, 0, int(round(self.rated_torque_Nm * 1e6)))
        w(i, od.QUICK_STOP_DECEL, 0, int(round(self.qs_decel * RPM_PER_RAD_S)))
        w(i, od.MODES_OF_OPERATION, 0, self.op_mode)
        period_ms = int(round(self.cycle_period_s * 1000))
        if 1 <= period_ms <= 255:
            w(i, od.INTERPOLATION_PERIOD, 1, period_ms)
        w(i, od.PRODUCER_HEARTBEAT, 0, self.hb_producer_ms)
        w(i, od.CONSUMER_HEARTBEAT, 1, (self.master_id << 16) | self.consumer_ms)
        rmap = pdo.RPDO1_CST if self._rpdo_torque else pdo.RPDO1_CSV
        self._remap(i, od.RPDO_COMM, od.RPDO_MAP, pdo.RPDO_BASE[0] + nid, rmap)
        self._remap(i, od.TPDO_COMM, od.TPDO_MAP, pdo.TPDO_BASE[0] + nid, pdo.TPDO1)
        self._remap(i, od.TPDO_COMM + 1, od.TPDO_MAP + 1, pdo.TPDO_BASE[1] + nid, pdo.TPDO2)
        for k in (1, 2, 3):
            w(i, od.RPDO_COMM + k, 1, (pdo.RPDO_BASE[k] + nid) | pdo.COB_ID_INVALID)
        for k in (2, 3):
            w(i, od.TPDO_COMM + k, 1, (pdo.TPDO_BASE[k] + nid) | pdo.COB_ID_INVALID)
        # CiA 402 to Operation enabled (SDO, outside the cycle), fault reset first if needed
        t_end = time.monotonic() + self.bringup_timeout_s
        cw_prev = -1
        while True:
            sw = self.sdo_read(i, od.STATUSWORD, 0)
            st = cia402.decode(sw)
            if st == State.OPERATION_ENABLED:
                break
            if time.monotonic() > t_end:
                raise BringUpError(f"node {nid}: {od.describe(od.STATUSWORD, 0)} = 0x{sw:04X} ({st.name}): "
                                   f"not Operation enabled within {self.bringup_timeout_s:g} s")
            if st == State.FAULT:
                code = self.sdo_read(i, od.ERROR_CODE, 0)
                self.events.append(f"node {nid}: fault 0x{code:04X} {emcy.error_name(code)} at bring-up, resetting")
                w(i, od.CONTROLWORD, 0, cia402.CW_DISABLE_VOLTAGE)
                cw = cia402.CW_FAULT_RESET
            else:
                nxt = cia402.PATH_TO_ENABLED.get(st)
                cw = cia402.TRANSITIONS[(st, nxt)] if nxt is not None else cia402.CW_SHUTDOWN
            if cw == cw_prev and st == State.FAULT:
                time.sleep(0.01)
            w(i, od.CONTROLWORD, 0, cw)
            cw_prev = cw
        self.state[i] = State.OPERATION_ENABLED
        self.statusword[i] = sw
        self._sw_f[i] = float(sw)
        self.nmt(nmt.CS_START, nid)

    def bring_up(self) -> None:
        """Bring every node to Operation enabled (raises BringUpError naming node/object/abort)."""
        self._master_heartbeat(self.clock.now(), force=True)
        for i in range(self.n):
            self.bring_up_node(i)
        t = self.clock.now()
        self.t_heartbeat_s[:] = t
        self.t_sample_s[:] = t
        self.available[:] = True
        self.up = True

