"""EPOS4 CANopen master on python-can: bring-up outside the cycle, allocation-lean cyclic path.

Bring-up (``bring_up()``, blocking but bounded, before the scheduler starts), per node:
NMT reset communication and wait for the boot-up frame; the part check (0x1008 device name
read by segmented upload starts with "EPOS4", 0x6502 supported drive modes has the bit of the
mode of operation; a failure says which object held what); SDO configuration (motor data,
current limit, max speed, rated torque, quick-stop deceleration, mode of operation,
interpolation period, producer heartbeat, consumer heartbeat on the master's id); PDO remap
(RxPDO1 = controlword + target velocity (CSV/PV) or target torque (CST); TxPDO1 = statusword +
velocity actual averaged; TxPDO2 = current actual averaged; transmission type 1; the other
PDOs disabled); NMT start; CiA 402 to Operation enabled. Every wait is bounded; a failure
raises :class:`BringUpError` naming the node, the object and the SDO abort code in words.

Cyclic path (``cycle(t_s)``), never blocking and never issuing an SDO:
1. drain received frames with ``bus.recv(timeout=0)``: TxPDOs, heartbeats, EMCY; anything
   else is rejected and counted by reason (``rejects``);
2. supervise: heartbeat lost after 2 producer periods, statusword fault / garbage, EMCY;
   a lost or faulted wheel is unavailable and its command is zeroed; fault reset is a rising
   edge of controlword bit 7 sent at most ``max_fault_resets`` times, ``fault_reset_interval_s``
   apart; after a reset the controlword walks the CiA 402 path back to Operation enabled;
3. write each node's RxPDO into its PREALLOCATED ``can.Message`` (``struct.pack_into`` on the
   message's own bytearray), send the RxPDOs, then SYNC (so commands apply at this SYNC and
   the TxPDOs answering it carry the state sampled at it), and the master heartbeat when due;
   a send error (bus error / bus-off) is counted and sending backs off (doubling, capped);
4. publish SI values (spin sign applied) into a :class:`flightsw.ports.WheelStatePayload`.

Unit conversion happens here only: rad/s <-> rpm, A <-> mA, N·m <-> per mille of 0x6076.

Allocations (``flightsw bench wheels --json``): our code allocates nothing per cycle
(``allocations_per_cycle_own_code`` 0, measured on a replay bus of pre-built Messages; the
wheel task's step too). What remains is python-can's: a Message per received frame (at least
4 heap blocks for the constructor; the virtual bus deep-copies one per receiver in send(),
~52 blocks per delivered frame). A leaner receive (a raw SocketCAN socket, ``recv_into`` a
preallocated 16-byte can_frame buffer, decoded by a kernel) would remove that on the Jetson;
at 8 frames per 50 ms cycle it is ~700 small blocks/s, which CPython's allocator serves from
its pools without a system call, so it is worth doing only if the GC/latency tail shows it.
Not implemented (no SocketCAN on the build machines to test it against).
"""
from __future__ import annotations

import ctypes
import math
import struct
import time
from typing import Callable, Optional, Sequence

import can
import numpy as np
from flightsw.nbptr import carray
from flightsw.kernels import kernel

from flightsw.drivers.epos4 import cia402, emcy, nmt, objects as od, pdo, sdo
from flightsw.drivers.epos4.cia402 import State
from flightsw.nbptr import addresses as _addresses, p_f64 as _p_f64, p_i64 as _p_i64, p_u8 as _p_u8, p_u16 as _p_u16

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
_S_U16 = struct.Struct("<H")
_S_CW_I32 = struct.Struct("<Hi")
_S_CW_I16 = struct.Struct("<Hh")
_S_SW_I32 = struct.Struct("<Hi")
_S_I32 = struct.Struct("<i")

REJECT_REASONS = ("wrong_length", "unknown_cob_id", "unconfigured_node", "garbage_statusword",
                  "error_frame", "remote_or_extended", "sdo_unexpected")



# ---- allocation-free cyclic kernels ---------------------------------------------------------
# The driver's per-node state lives in preallocated numpy arrays; the kernels reach them through
# an int64 table of their data addresses (numba with array arguments and its runtime on costs
# one malloc per array per call; scalar arguments cost nothing).


# pointer casts and address tables: flightsw.nbptr

# address-table slots (T_*): float64 arrays, then uint8/bool, int64, uint16
T_CMD, T_DIR, T_SPEED, T_T_HB, T_T_RESET, T_STATE, T_ENABLED, T_AVAIL, T_LOST, T_FAULTED, \
    T_PULSE, T_RESETS, T_LOST_N, T_FAULT_N, T_SW_F, T_SW, T_MSG, T_CW_TAB, T_COUNTERS, T_RECOV, \
    T_CURRENT, T_T_SAMPLE = range(22)
N_TAB = 22
_F_LOST = 1
_F_FAULT = 2
_MODE_VELOCITY, _MODE_TORQUE, _MODE_CURRENT = 0, 1, 2
_S_OE = int(State.OPERATION_ENABLED)
_S_FAULT = int(State.FAULT)
_S_FRA = int(State.FAULT_REACTION_ACTIVE)
_S_QSA = int(State.QUICK_STOP_ACTIVE)


def _cw_toward_enabled() -> np.ndarray:
    """State -> the controlword of the next step towards Operation enabled (cia402 tables)."""
    tab = np.full(len(State), cia402.CW_ENABLE_OPERATION, dtype=np.uint16)
    for st in State:
        nxt = cia402.PATH_TO_ENABLED.get(st)
        if nxt is not None and st != State.FAULT:
            tab[int(st)] = cia402.TRANSITIONS[(st, nxt)]
    return tab


# statusword low byte -> State (every state's mask lies in the low byte)
_STATE_OF_LOW = tuple(int(cia402.decode(b)) for b in range(256))
_GARBAGE_STATES = (int(State.UNKNOWN), int(State.NOT_READY_TO_SWITCH_ON))


@kernel
def _cycle_kernel(p_tab, n, t, hb_limit, reset_interval, max_resets, safe, sending, mode,
                  kt, rated, vmax):
    tab = carray(_p_i64(p_tab), N_TAB)
    cmd = carray(_p_f64(tab[T_CMD]), n)
    direc = carray(_p_f64(tab[T_DIR]), n)
    speed = carray(_p_f64(tab[T_SPEED]), n)
    t_hb = carray(_p_f64(tab[T_T_HB]), n)
    t_reset = carray(_p_f64(tab[T_T_RESET]), n)
    state = carray(_p_u8(tab[T_STATE]), n)
    enabled = carray(_p_u8(tab[T_ENABLED]), n)
    avail = carray(_p_u8(tab[T_AVAIL]), n)
    lost_a = carray(_p_u8(tab[T_LOST]), n)
    faulted_a = carray(_p_u8(tab[T_FAULTED]), n)
    pulse = carray(_p_u8(tab[T_PULSE]), n)
    resets = carray(_p_i64(tab[T_RESETS]), n)
    lost_n = carray(_p_i64(tab[T_LOST_N]), n)
    fault_n = carray(_p_i64(tab[T_FAULT_N]), n)
    sw_f = carray(_p_f64(tab[T_SW_F]), n)
    sw = carray(_p_u16(tab[T_SW]), n)
    msgs = carray(_p_i64(tab[T_MSG]), n)
    cwtab = carray(_p_u16(tab[T_CW_TAB]), 9)
    counters = carray(_p_i64(tab[T_COUNTERS]), 4)
    recov = carray(_p_u8(tab[T_RECOV]), n)
    counters[0] += 1
    flags = 0
    for i in range(n):
        sw[i] = np.uint16(sw_f[i])
        lost = (t - t_hb[i]) > hb_limit
        if lost and lost_a[i] == 0:
            lost_n[i] += 1
            flags |= 1
        lost_a[i] = 1 if lost else 0
        st = state[i]
        faulted = st == 7 or st == 6
        if faulted and faulted_a[i] == 0:
            fault_n[i] += 1
            recov[i] = 1
            flags |= 2
        faulted_a[i] = 1 if faulted else 0
        if recov[i] != 0 and st == 4:
            recov[i] = 0
            resets[i] = 0                 # back in Operation enabled: the retry budget is restored
        ok = (not lost) and st == 4 and not safe
        avail[i] = 1 if ok else 0
        if not sending:
            continue
        # controlword (CiA 402 path; fault reset = rising edge of bit 7)
        if safe:
            if st == 4:
                cw = 0x0002                                     # quick stop (11)
            elif st == 5:
                cw = 0x0000 if abs(speed[i]) < 1.0 else 0x0002  # standstill: disable voltage (12)
            else:
                cw = 0x0000
        elif st == 7:
            if pulse[i] != 0:
                pulse[i] = 0
                cw = 0x0080
            else:
                if resets[i] < max_resets and t - t_reset[i] >= reset_interval:
                    resets[i] += 1
                    t_reset[i] = t
                    pulse[i] = 1
                cw = 0x0000                                     # bit 7 low: the next pulse is an edge
        else:
            cw = np.int64(cwtab[st]) if st < 9 else 0x000F
        v = direc[i] * cmd[i] if (ok and enabled[i] != 0) else 0.0
        b = carray(_p_u8(msgs[i]), 6)
        b[0] = cw & 0xFF
        b[1] = (cw >> 8) & 0xFF
        if mode == 0:
            v = vmax if v > vmax else (-vmax if v < -vmax else v)
            r = np.int64(np.round(v * 9.549296585513721))          # rad/s -> rpm
            u = r & 0xFFFFFFFF
            b[2] = u & 0xFF
            b[3] = (u >> 8) & 0xFF
            b[4] = (u >> 16) & 0xFF
            b[5] = (u >> 24) & 0xFF
        else:
            tq = v * kt if mode == 2 else v
            pm = tq / rated * 1000.0                                # N·m -> per mille of 0x6076
            pm = 32767.0 if pm > 32767.0 else (-32768.0 if pm < -32768.0 else pm)
            u = np.int64(np.round(pm)) & 0xFFFF
            b[2] = u & 0xFF
            b[3] = (u >> 8) & 0xFF
    return flags


@kernel
def _publish_kernel(p_tab, p_dst, n, t):
    tab = carray(_p_i64(p_tab), N_TAB)
    dst = carray(_p_i64(p_dst), 6)
    speed = carray(_p_f64(tab[T_SPEED]), n)
    cur = carray(_p_f64(tab[T_CURRENT]), n)
    sw = carray(_p_u16(tab[T_SW]), n)
    avail = carray(_p_u8(tab[T_AVAIL]), n)
    ts = carray(_p_f64(tab[T_T_SAMPLE]), n)
    o_speed = carray(_p_f64(dst[0]), n)
    o_cur = carray(_p_f64(dst[1]), n)
    o_sw = carray(_p_u16(dst[2]), n)
    o_av = carray(_p_u8(dst[3]), n)
    o_ts = carray(_p_f64(dst[4]), n)
    o_age = carray(_p_f64(dst[5]), n)
    for i in range(n):
        o_speed[i] = speed[i]
        o_cur[i] = cur[i]
        o_sw[i] = sw[i]
        o_av[i] = avail[i]
        o_ts[i] = ts[i]
        o_age[i] = t - ts[i]


def _buffer_address(ba: bytearray):
    """Address of a bytearray's storage (the ctypes view pins it against resizing)."""
    view = (ctypes.c_char * len(ba)).from_buffer(ba)
    return ctypes.addressof(view), view



class BringUpError(RuntimeError):
    pass


class Epos4Driver:
    """Master for N EPOS4 drives. Commands and readouts are SI, before/after the spin sign."""

    def __init__(self, bus: can.BusABC, node_ids: Sequence[int], clock, *, directions=None,
                 mode: str = "velocity", torque_constant_Nm_per_A: float = 0.0525,
                 max_current_A: float = 5.0, max_speed_rad_s: float = 366.0,
                 rated_torque_Nm: float = 0.1, quick_stop_decel_rad_s2: float = 500.0,
                 heartbeat_producer_ms: int = 100, master_heartbeat_ms: int = 100,
                 consumer_heartbeat_ms: int = 300, master_id: int = 0x7F,
                 cycle_period_s: float = 0.05, sdo_timeout_s: float = 0.2,
                 bringup_timeout_s: float = 2.0, max_fault_resets: int = 3,
                 fault_reset_interval_s: float = 0.2, pump: Optional[Callable[[], None]] = None):
        if mode not in ("velocity", "current", "torque", "profile_velocity"):
            raise ValueError(f"mode: unknown {mode!r}")
        self.bus = bus
        self.clock = clock
        self.node_ids = tuple(node_ids)
        n = self.n = len(self.node_ids)
        self.directions = np.array(directions if directions is not None else [1] * n, dtype=np.float64)
        self.mode = mode
        self.op_mode = {"velocity": od.MODE_CSV, "current": od.MODE_CST, "torque": od.MODE_CST,
                        "profile_velocity": od.MODE_PV}[mode]
        self.kt = torque_constant_Nm_per_A
        self.max_current_A = max_current_A
        self.max_speed_rad_s = max_speed_rad_s
        self.rated_torque_Nm = rated_torque_Nm
        self.qs_decel = quick_stop_decel_rad_s2
        self.hb_producer_ms = heartbeat_producer_ms
        self.master_hb_s = master_heartbeat_ms * 1e-3
        self.consumer_ms = consumer_heartbeat_ms
        self.master_id = master_id
        self.cycle_period_s = cycle_period_s
        self.sdo_timeout_s = sdo_timeout_s
        self.bringup_timeout_s = bringup_timeout_s
        self.max_fault_resets = max_fault_resets
        self.fault_reset_interval_s = fault_reset_interval_s
        self.pump = pump
        # Lockstep with drives in another process (no pump: nothing of ours serves the bus):
        # simulation time jumps as fast as the ground allows, so the drives' answers to the
        # previous SYNC may still be on their way when the next cycle starts. The cycle then
        # waits for them (TxPDO 1 and 2 of every node not lost), at most answer_wait_s of wall
        # time. In real time the answers come within a millisecond of a 50 ms cycle, and with
        # the in-process emulator they are always there: no wait.
        self.await_answers = pump is None and getattr(clock, "kind", None) == "lockstep"
        self.answer_wait_s = 0.1
        self.answer_waits = 0             # cycles that had to wait (reported, not per cycle)
        self.answer_timeouts = 0          # cycles whose wait ran out

        # commands (SI, before spin sign), written by the wheel task (np.copyto)
        self.cmd = np.zeros(n)
        self.enabled = np.ones(n, dtype=np.bool_)
        # readouts (SI, spin sign applied)
        self.speed_rad_s = np.zeros(n)
        self.current_A = np.zeros(n)
        self.statusword = np.zeros(n, dtype=np.uint16)
        self._sw_f = np.zeros(n)                  # statusword as received (float: no int objects)
        self.state = np.full(n, int(State.UNKNOWN), dtype=np.uint8)   # State values
        self.t_sample_s = np.full(n, -np.inf)
        self.t_current_s = np.full(n, -np.inf)
        self.t_heartbeat_s = np.full(n, -np.inf)
        self.nmt_state = np.zeros(n, dtype=np.int16)
        self.available = np.zeros(n, dtype=np.bool_)
        self.lost = np.zeros(n, dtype=np.bool_)
        self.faulted = np.zeros(n, dtype=np.bool_)
        self.fault_resets = np.zeros(n, dtype=np.int64)
        self.t_last_reset = np.full(n, -np.inf)
        self.reset_pulse = np.zeros(n, dtype=np.bool_)
        self._recovering = np.zeros(n, dtype=np.bool_)
        self.last_emcy_code = np.zeros(n, dtype=np.int64)
        self.emcy_count = np.zeros(n, dtype=np.int64)
        self.lost_count = np.zeros(n, dtype=np.int64)
        self.fault_count = np.zeros(n, dtype=np.int64)
        self._seen_lost = [0] * n
        self._seen_fault = [0] * n
        self._dir_f = [float(x) for x in self.directions]       # Python floats for the decode
        self._counters = np.zeros(4, dtype=np.int64)             # [0] cycles
        self.events: list[str] = []        # appended outside the steady cycle (state changes only)
        self.rejects = {r: 0 for r in REJECT_REASONS}
        self.bus_errors = 0
        self.backoff_s = 0.0
        self.t_resume = -np.inf
        self.t_last_sync = -np.inf
        self.t_next_master_hb = -np.inf
        self.safe_stopping = False
        self.up = False
        self._hb_limit_s = 2.0 * self.hb_producer_ms * 1e-3
        self._mode_code = (_MODE_VELOCITY if self.op_mode != od.MODE_CST
                           else (_MODE_CURRENT if mode == "current" else _MODE_TORQUE))

        # preallocated frames (their bytearrays are written in place by the kernel)
        def msg(cob, size):
            return can.Message(arbitration_id=cob, data=bytearray(size), is_extended_id=False, dlc=size)

        self._rpdo_torque = self.op_mode == od.MODE_CST
        rsize = pdo.length(pdo.RPDO1_CST if self._rpdo_torque else pdo.RPDO1_CSV)
        self._rpdo_msgs = [msg(pdo.RPDO_BASE[0] + nid, rsize) for nid in self.node_ids]
        self._msg_addr = np.zeros(n, dtype=np.int64)
        self._msg_views = []
        for i, m in enumerate(self._rpdo_msgs):
            self._msg_addr[i], view = _buffer_address(m.data)
            self._msg_views.append(view)
        self._sync_msg = msg(0x080, 0)
        self._hb_msg = msg(nmt.HEARTBEAT_BASE + master_id, 1)
        self._hb_msg.data[0] = nmt.OPERATIONAL
        self._cw_tab = _cw_toward_enabled()
        arrays = [None] * N_TAB
        arrays[T_CMD], arrays[T_DIR], arrays[T_SPEED] = self.cmd, self.directions, self.speed_rad_s
        arrays[T_T_HB], arrays[T_T_RESET], arrays[T_STATE] = self.t_heartbeat_s, self.t_last_reset, self.state
        arrays[T_ENABLED], arrays[T_AVAIL], arrays[T_LOST] = self.enabled, self.available, self.lost
        arrays[T_FAULTED], arrays[T_PULSE], arrays[T_RESETS] = self.faulted, self.reset_pulse, self.fault_resets
        arrays[T_LOST_N], arrays[T_FAULT_N], arrays[T_SW_F] = self.lost_count, self.fault_count, self._sw_f
        arrays[T_SW], arrays[T_MSG], arrays[T_CW_TAB] = self.statusword, self._msg_addr, self._cw_tab
        arrays[T_COUNTERS], arrays[T_RECOV], arrays[T_CURRENT] = self._counters, self._recovering, self.current_A
        arrays[T_T_SAMPLE] = self.t_sample_s
        self._tab, self._tab_keep = _addresses(*arrays)
        self._p_tab = self._tab.ctypes.data
        self._pub_out = None
        # receive dispatch: COB-ID -> (kind, index)
        self._rx = {}
        for i, nid in enumerate(self.node_ids):
            self._rx[pdo.TPDO_BASE[0] + nid] = (1, i)
            self._rx[pdo.TPDO_BASE[1] + nid] = (2, i)
            self._rx[nmt.HEARTBEAT_BASE + nid] = (3, i)
            self._rx[emcy.EMCY_BASE + nid] = (4, i)
            self._rx[sdo.SDO_TX_BASE + nid] = (5, i)
        self._tpdo1_len = pdo.length(pdo.TPDO1)
        self._tpdo2_len = pdo.length(pdo.TPDO2)
        self._sdo_wait: Optional[tuple] = None
        self._sdo_reply = None

    # ------------------------------------------------------------------ frames (shared)
    def _send(self, m: can.Message) -> bool:
        try:
            self.bus.send(m)
            return True
        except can.CanError:
            self.bus_errors += 1
            self.backoff_s = min(1.0, max(2 * self.backoff_s, self.cycle_period_s))
            self.t_resume = self.clock.now() + self.backoff_s
            return False

    def _dispatch(self, m: can.Message, t: float) -> None:
        if m.is_error_frame:
            self.rejects["error_frame"] += 1
            self.bus_errors += 1
            return
        if m.is_extended_id or m.is_remote_frame:
            self.rejects["remote_or_extended"] += 1
            return
        cob = m.arbitration_id
        entry = self._rx.get(cob)
        if entry is None:
            fn = cob & 0x780
            if fn in (0x180, 0x280, 0x380, 0x480, 0x700, 0x080, 0x580) and cob & 0x7F:
                self.rejects["unconfigured_node"] += 1
            else:
                self.rejects["unknown_cob_id"] += 1
            return
        kind, i = entry
        d = m.data
        if kind == 1:
            if m.dlc != self._tpdo1_len:
                self.rejects["wrong_length"] += 1
                return
            d0 = d[0]
            st = _STATE_OF_LOW[d0]
            if st == _GARBAGE_STATES[0] or st == _GARBAGE_STATES[1]:
                self.rejects["garbage_statusword"] += 1
                return
            # integer-free decode: bytes are cached small ints, the arithmetic is in floats
            self._sw_f[i] = d0 + 256.0 * d[1]
            self.state[i] = st
            rpm = d[2] + 256.0 * d[3] + 65536.0 * d[4] + 16777216.0 * d[5]
            if d[5] >= 128:
                rpm -= 4294967296.0
            self.speed_rad_s[i] = self._dir_f[i] * rpm / RPM_PER_RAD_S
            self.t_sample_s[i] = self.t_last_sync
        elif kind == 2:
            if m.dlc != self._tpdo2_len:
                self.rejects["wrong_length"] += 1
                return
            mA = d[0] + 256.0 * d[1] + 65536.0 * d[2] + 16777216.0 * d[3]
            if d[3] >= 128:
                mA -= 4294967296.0
            self.current_A[i] = self._dir_f[i] * 1e-3 * mA
            self.t_current_s[i] = self.t_last_sync
        elif kind == 3:
            if m.dlc != 1:
                self.rejects["wrong_length"] += 1
                return
            self.t_heartbeat_s[i] = t
            self.nmt_state[i] = d[0] & 0x7F
        elif kind == 4:
            if m.dlc != 8:
                self.rejects["wrong_length"] += 1
                return
            code = _S_U16.unpack_from(d, 0)[0]
            if code:                        # 0x0000 is "error reset": keep the last real error
                self.last_emcy_code[i] = code
            self.emcy_count[i] += 1
            self.events.append(f"node {self.node_ids[i]}: EMCY 0x{code:04X} {emcy.error_name(code)}")
        else:
            w = self._sdo_wait
            if w is not None and w[0] == i and m.dlc == 8:
                self._sdo_reply = bytes(d)
            else:
                self.rejects["sdo_unexpected"] += 1

    def _drain(self, t: float) -> None:
        bus = self.bus                  # (a bound-method local would be a new object per call)
        while True:
            m = bus.recv(0)
            if m is None:
                return
            self._dispatch(m, t)

    def _answered(self) -> bool:
        ts = self.t_last_sync
        for i in range(self.n):
            if not self.lost[i] and (self.t_sample_s[i] < ts or self.t_current_s[i] < ts):
                return False
        return True

    def _await_sync_answers(self, t: float) -> None:
        """Lockstep with drives in another process: the answers to the last SYNC (bounded)."""
        if self._answered():
            return
        self.answer_waits += 1
        deadline = time.monotonic() + self.answer_wait_s
        bus = self.bus
        while True:
            rem = deadline - time.monotonic()
            if rem <= 0.0:
                self.answer_timeouts += 1
                return
            m = bus.recv(rem)
            if m is not None:
                self._dispatch(m, t)
                self._drain(t)
                if self._answered():
                    return

    # ------------------------------------------------------------------ bring-up (outside the cycle)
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
            raise BringUpError(f"node {nid}: no boot-up message (0x{0x700 + nid:03X}) within "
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
                w(i, od.CONTROLWORD, 0, 0x0000)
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

    # ------------------------------------------------------------------ cyclic path
    def _master_heartbeat(self, t: float, force: bool = False) -> None:
        if force or t >= self.t_next_master_hb:
            self._send(self._hb_msg)
            self.t_next_master_hb = t + self.master_hb_s

    @property
    def cycles(self) -> int:
        return int(self._counters[0])

    def cycle(self, t: float) -> None:
        """One cycle: collect, supervise, send RxPDOs + SYNC (+ heartbeat). No SDO, no block.

        Allocation-free in the steady state (our code): the receive decode is integer-free
        Python (byte values are cached small ints, arithmetic in floats), supervision and the
        RxPDO encoding are one numba kernel over preallocated arrays reached by address.
        """
        self._drain(t)
        if self.await_answers and self.t_last_sync > -math.inf:
            self._await_sync_answers(t)
        sending = t >= self.t_resume
        flags = _cycle_kernel(self._p_tab, self.n, t, self._hb_limit_s, self.fault_reset_interval_s,
                              self.max_fault_resets, self.safe_stopping, sending, self._mode_code,
                              self.kt, self.rated_torque_Nm, self.max_speed_rad_s)
        if flags:
            self._report(flags)          # state changes only: strings are built here, not per cycle
        if not sending:
            return                      # bus error back-off
        if self.backoff_s and t >= self.t_resume + 1.0:
            self.backoff_s = 0.0
        msgs = self._rpdo_msgs
        n = self.n
        k = 0
        while k < n:                    # no range()/iterator objects
            if not self._send(msgs[k]):
                return
            k += 1
        self._send(self._sync_msg)
        self.t_last_sync = t
        self._master_heartbeat(t)

    def _report(self, flags: int) -> None:
        hb_limit = self._hb_limit_s
        for i in range(self.n):
            nid = self.node_ids[i]
            if flags & _F_LOST and self.lost_count[i] != self._seen_lost[i]:
                self._seen_lost[i] = int(self.lost_count[i])
                self.events.append(f"node {nid}: heartbeat lost (silent > {hb_limit:g} s)")
            if flags & _F_FAULT and self.fault_count[i] != self._seen_fault[i]:
                self._seen_fault[i] = int(self.fault_count[i])
                code = int(self.last_emcy_code[i])
                self.events.append(f"node {nid}: fault (statusword 0x{int(self.statusword[i]):04X}, "
                                   f"last EMCY 0x{code:04X} {emcy.error_name(code)})")

    def publish(self, out, t: float) -> None:
        """Copy the readouts into a WheelStatePayload (no allocation after the first call)."""
        if out is not self._pub_out:
            self._pub_out = out
            self._pub_dst, self._pub_keep = _addresses(out.speed_rad_s, out.current_A, out.statusword,
                                                       out.available, out.t_sample_s, out.age_s)
            self._p_pub_dst = self._pub_dst.ctypes.data
        _publish_kernel(self._p_tab, self._p_pub_dst, self.n, t)
        out.t_publish_s = t

    # ------------------------------------------------------------------ safe stop
    def safe_stop(self, timeout_s: float = 2.0, step: Optional[Callable[[float], None]] = None,
                  lockstep: Optional[bool] = None) -> bool:
        """Quick stop every drive, wait for standstill, then disable voltage (outside the cycle).

        Bounded by wall time (``timeout_s``). ``step(t)`` advances whatever serves the bus (an
        in-process emulator). With a clock that does not move by itself (lockstep: ``lockstep``
        True, a clock whose ``kind`` is "lockstep", or a clock seen not to advance for
        3 cycle periods of wall time) there is nothing to wait for: the driver sends quick stop
        then disable voltage (each with a SYNC, so cyclic RxPDOs apply) and returns; the drive
        coasts from there with its power stage off. Returns True when every reachable drive
        shows Switch-on disabled.
        """
        self.safe_stopping = True
        self.available[:] = False
        if lockstep is None:
            lockstep = getattr(self.clock, "kind", None) == "lockstep"
        w0 = time.monotonic()
        t_end = w0 + timeout_s
        t0 = self.clock.now()
        stall_s = max(3.0 * self.cycle_period_s, 0.05)
        while not lockstep and time.monotonic() < t_end:
            t = self.clock.now()
            self.cycle(t)
            if step is not None:
                step(t)
            else:
                time.sleep(self.cycle_period_s)
            if self._all_disabled():
                return True
            if self.clock.now() == t0 and time.monotonic() - w0 > stall_s:
                lockstep = True                 # the clock is not moving: do not wait on it
        if not lockstep:
            return False
        self._stop_now(step)
        return self._all_disabled()

    def _all_disabled(self) -> bool:
        return all(self.lost[i] or self.state[i] == State.SWITCH_ON_DISABLED for i in range(self.n))

    def _stop_now(self, step) -> None:
        """Quick stop, then disable voltage, each as RxPDOs + SYNC, without waiting on time."""
        t = self.clock.now()
        for cw in (cia402.CW_QUICK_STOP, cia402.CW_DISABLE_VOLTAGE):
            for m in self._rpdo_msgs:
                m.data[:] = bytes(len(m.data))
                struct.pack_into("<H", m.data, 0, cw)
                self._send(m)
            self._send(self._sync_msg)
            self._master_heartbeat(t, force=True)
            if step is not None:
                step(t)
            self._drain(t)
