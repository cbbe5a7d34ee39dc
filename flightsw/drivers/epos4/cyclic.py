"""EPOS4 master, the cyclic path: the per-SYNC kernel, PDO I/O, supervision and safe stop.

Never blocking and never issuing an SDO (bring-up is :mod:`flightsw.drivers.epos4.bringup`).
``cycle(t_s)``:

1. drain received frames with ``bus.recv(timeout=0)``: TxPDOs, heartbeats, EMCY; anything
   else is rejected and counted by reason (``rejects``);
2. supervise: heartbeat lost after 2 producer periods, TxPDOs not answering the SYNCs for as
   long (PDO timeout), statusword fault / garbage, EMCY; a lost or faulted wheel is
   unavailable and its command is zeroed; fault reset is a rising
   edge of controlword bit 7 sent at most ``max_fault_resets`` times, ``fault_reset_interval_s``
   apart; after a reset the controlword walks the CiA 402 path back to Operation enabled;
3. write each node's RxPDO into its PREALLOCATED ``can.Message`` (the kernel writes the
   message's own bytearray), send the RxPDOs, then SYNC (so commands apply at this SYNC and
   the TxPDOs answering it carry the state sampled at it), and the master heartbeat when due;
   a send error (bus error / bus-off) is counted and sending backs off (doubling, capped);
4. publish SI values (spin sign applied) into a :class:`flightsw.ports.WheelStatePayload`.

Availability is also an event stream: when a wheel that was available stops being so (not
in a safe stop) the driver records a ``wheel_lost`` event with its cause
(:data:`flightsw.ports.LOSS_CAUSES`: ``heartbeat``, ``pdo_timeout``, ``drive_fault``;
``bus_error`` is the wheel task's, when the bus itself raises), and ``wheel_recovered`` when
it is back. The events go to ``avail_events`` (dicts, built outside the kernel, on the change
only); ``loss_count`` / ``loss_cause`` count them per wheel for the telemetry.

Every CiA 402 value the kernel uses (states, controlwords) comes from :mod:`cia402`; numba
freezes the module-level ints below as compile-time constants, so naming them costs nothing.
"""
from __future__ import annotations

import ctypes
import math
import struct
import time
from typing import Callable, Optional

import can
import numpy as np

from flightsw.drivers.epos4 import cia402, emcy, nmt, objects as od, pdo, sdo
from flightsw.drivers.epos4.cia402 import State
from flightsw.drivers.epos4.sync import SYNC_COB_ID
from flightsw.kernels import Layout, kernel
from flightsw.nbptr import carray, p_u8 as _p_u8
from flightsw.ports import (CAUSE_BUS_ERROR, CAUSE_DRIVE_FAULT, CAUSE_HEARTBEAT, CAUSE_PDO_TIMEOUT,
                            LOSS_CAUSES)

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
_S_U16 = struct.Struct("<H")

REJECT_REASONS = ("wrong_length", "unknown_cob_id", "unconfigured_node", "garbage_statusword",
                  "error_frame", "remote_or_extended", "sdo_unexpected")



# ---- allocation-free cyclic kernels ---------------------------------------------------------
# The per-node state the kernels read and write lives in three preallocated blocks, one row per
# quantity, declared once here (the Layouts below: every field is n long, so field k is row k
# of the block ``state_blocks`` makes); the driver's named arrays (``driver.cmd``,
# ``driver.lost`` ...) are views of these rows, so Python code and the kernels share the
# memory. The kernels take the blocks and the other state arrays as plain numpy arguments:
# with the project's kernel options (numba's runtime off) an array argument costs nothing.
# Blocks rather than one argument per array because a call with 20 or more arguments
# allocates, whatever their types (measured: 2 mallocs per call; docs/hotpath.md). The one raw
# address table left is ``_msg_addr``: the RxPDO frames' payloads are python-can bytearrays,
# not numpy arrays (``carray(_p_u8(addr), 6)``, flightsw.nbptr).
STATE_F64 = Layout("EPOS4 driver float64 state")
F_CMD = STATE_F64.field("cmd", "n")                   # commands (SI, before the spin sign)
F_DIR = STATE_F64.field("directions", "n")            # spin signs
F_SPEED = STATE_F64.field("speed_rad_s", "n")         # readouts (SI, spin sign applied)
F_CURRENT = STATE_F64.field("current_A", "n")
F_T_SAMPLE = STATE_F64.field("t_sample_s", "n")       # SYNC time the speed answers
F_T_HB = STATE_F64.field("t_heartbeat_s", "n")        # last heartbeat received
F_T_RESET = STATE_F64.field("t_last_reset", "n")      # last fault reset sent
F_SW_F = STATE_F64.field("_sw_f", "n")                # statusword as received (float: no int objects)
STATE_FLAGS = Layout("EPOS4 driver flags", dtype=np.bool_)
B_ENABLED = STATE_FLAGS.field("enabled", "n")         # command enable, written by the wheel task
B_AVAIL = STATE_FLAGS.field("available", "n")
B_LOST = STATE_FLAGS.field("lost", "n")
B_FAULTED = STATE_FLAGS.field("faulted", "n")
B_PULSE = STATE_FLAGS.field("reset_pulse", "n")       # a fault-reset edge is due
B_RECOV = STATE_FLAGS.field("_recovering", "n")       # faulted since the last Operation enabled
B_PDO_STALE = STATE_FLAGS.field("pdo_stale", "n")     # the last SYNCs went unanswered (PDO timeout)
B_AV_CHANGED = STATE_FLAGS.field("_avail_changed", "n")   # availability changed in this cycle
STATE_I64 = Layout("EPOS4 driver counters", dtype=np.int64)
I_RESETS = STATE_I64.field("fault_resets", "n")       # fault resets sent since Operation enabled
I_LOST_N = STATE_I64.field("lost_count", "n")
I_FAULT_N = STATE_I64.field("fault_count", "n")


def state_blocks(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zeroed (fields, n) blocks of STATE_F64, STATE_FLAGS, STATE_I64 (row k: field k)."""
    return tuple(L.allocate(n=n).reshape(len(L), n) for L in (STATE_F64, STATE_FLAGS, STATE_I64))


_F_LOST = 1
_F_FAULT = 2
_F_AVAIL = 4              # a wheel's availability changed (outside a safe stop)
_MODE_VELOCITY, _MODE_TORQUE, _MODE_CURRENT = 0, 1, 2
# CiA 402 states (cia402.State) and controlwords (cia402.CW_*) as plain ints for the kernel
_N_STATES = len(State)
_S_OE = int(State.OPERATION_ENABLED)
_S_FAULT = int(State.FAULT)
_S_FRA = int(State.FAULT_REACTION_ACTIVE)
_S_QSA = int(State.QUICK_STOP_ACTIVE)
_CW_QUICK_STOP = cia402.CW_QUICK_STOP
_CW_DISABLE_VOLTAGE = cia402.CW_DISABLE_VOLTAGE
_CW_ENABLE_OPERATION = cia402.CW_ENABLE_OPERATION
_CW_FAULT_RESET = cia402.CW_FAULT_RESET
# node function codes (CiA 301 predefined connection set) of the frames a master receives
_NODE_FUNCTIONS = pdo.TPDO_BASE + (nmt.HEARTBEAT_BASE, emcy.EMCY_BASE, sdo.SDO_TX_BASE)
_FUNCTION_MASK = 0x780          # COB-ID = function code | node id
_NODE_MASK = 0x7F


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
def _cycle_kernel(f64, flags, i64, state, sw, msgs, cwtab, counters, t, t_sync, hb_limit,
                  reset_interval, max_resets, safe, sending, mode, kt, rated, vmax):
    """Supervise every node and write its RxPDO payload (``msgs``: the frames' bytearray
    addresses); returns the _F_* flags of state changes. ``counters[0]`` counts the cycles.
    ``t_sync``: the last SYNC sent (its answers are in); a node whose last answered SYNC is
    more than ``hb_limit`` older has timed out (PDO timeout)."""
    n = f64.shape[1]
    cmd = f64[F_CMD]
    direc = f64[F_DIR]
    speed = f64[F_SPEED]
    t_hb = f64[F_T_HB]
    t_reset = f64[F_T_RESET]
    sw_f = f64[F_SW_F]
    enabled = flags[B_ENABLED]
    avail = flags[B_AVAIL]
    lost_a = flags[B_LOST]
    faulted_a = flags[B_FAULTED]
    pulse = flags[B_PULSE]
    recov = flags[B_RECOV]
    stale_a = flags[B_PDO_STALE]
    changed = flags[B_AV_CHANGED]
    t_sample = f64[F_T_SAMPLE]
    resets = i64[I_RESETS]
    lost_n = i64[I_LOST_N]
    fault_n = i64[I_FAULT_N]
    counters[0] += 1
    flags = 0
    for i in range(n):
        sw[i] = np.uint16(sw_f[i])
        lost = (t - t_hb[i]) > hb_limit
        if lost and lost_a[i] == 0:
            lost_n[i] += 1
            flags |= _F_LOST
        lost_a[i] = 1 if lost else 0
        st = state[i]
        faulted = st == _S_FAULT or st == _S_FRA
        if faulted and faulted_a[i] == 0:
            fault_n[i] += 1
            recov[i] = 1
            flags |= _F_FAULT
        faulted_a[i] = 1 if faulted else 0
        if recov[i] != 0 and st == _S_OE:
            recov[i] = 0
            resets[i] = 0                 # back in Operation enabled: the retry budget is restored
        # (a node never heard from, t_sample -inf, is not "timed out": bring-up decides it)
        stale = t_sample[i] != -np.inf and (t_sync - t_sample[i]) > hb_limit
        stale_a[i] = 1 if stale else 0
        ok = (not lost) and (not stale) and st == _S_OE and not safe
        ch = (avail[i] != 0) != ok and not safe
        changed[i] = 1 if ch else 0
        if ch:
            flags |= _F_AVAIL
        avail[i] = 1 if ok else 0
        if not sending:
            continue
        # controlword (CiA 402 path; fault reset = rising edge of bit 7)
        if safe:
            if st == _S_OE:
                cw = _CW_QUICK_STOP                             # quick stop (11)
            elif st == _S_QSA:                                  # standstill: disable voltage (12)
                cw = _CW_DISABLE_VOLTAGE if abs(speed[i]) < 1.0 else _CW_QUICK_STOP
            else:
                cw = _CW_DISABLE_VOLTAGE
        elif st == _S_FAULT:
            if pulse[i] != 0:
                pulse[i] = 0
                cw = _CW_FAULT_RESET
            else:
                if resets[i] < max_resets and t - t_reset[i] >= reset_interval:
                    resets[i] += 1
                    t_reset[i] = t
                    pulse[i] = 1
                cw = _CW_DISABLE_VOLTAGE                        # bit 7 low: the next pulse is an edge
        else:
            cw = np.int64(cwtab[st]) if st < _N_STATES else _CW_ENABLE_OPERATION
        v = direc[i] * cmd[i] if (ok and enabled[i] != 0) else 0.0
        b = carray(_p_u8(msgs[i]), 6)
        b[0] = cw & 0xFF
        b[1] = (cw >> 8) & 0xFF
        if mode == _MODE_VELOCITY:
            v = vmax if v > vmax else (-vmax if v < -vmax else v)
            r = np.int64(np.round(v * RPM_PER_RAD_S))               # rad/s -> rpm
            u = r & 0xFFFFFFFF
            b[2] = u & 0xFF
            b[3] = (u >> 8) & 0xFF
            b[4] = (u >> 16) & 0xFF
            b[5] = (u >> 24) & 0xFF
        else:
            tq = v * kt if mode == _MODE_CURRENT else v
            pm = tq / rated * 1000.0                                # N·m -> per mille of 0x6076
            pm = 32767.0 if pm > 32767.0 else (-32768.0 if pm < -32768.0 else pm)
            u = np.int64(np.round(pm)) & 0xFFFF
            b[2] = u & 0xFF
            b[3] = (u >> 8) & 0xFF
    return flags


@kernel
def _publish_kernel(f64, flags, sw, o_speed, o_cur, o_sw, o_av, o_ts, o_age, t, loss_n, loss_c,
                    o_loss_n, o_loss_c):
    """The readouts into a WheelStatePayload's arrays (``o_*``); ``o_age`` = t - sample time."""
    n = f64.shape[1]
    speed = f64[F_SPEED]
    cur = f64[F_CURRENT]
    avail = flags[B_AVAIL]
    ts = f64[F_T_SAMPLE]
    for i in range(n):
        o_speed[i] = speed[i]
        o_cur[i] = cur[i]
        o_sw[i] = sw[i]
        o_av[i] = avail[i]
        o_ts[i] = ts[i]
        o_age[i] = t - ts[i]
        o_loss_n[i] = loss_n[i]
        o_loss_c[i] = loss_c[i]


def _buffer_address(ba: bytearray):
    """Address of a bytearray's storage (the ctypes view pins it against resizing)."""
    view = (ctypes.c_char * len(ba)).from_buffer(ba)
    return ctypes.addressof(view), view


class Cyclic:
    """The cyclic half of :class:`flightsw.drivers.epos4.driver.Epos4Driver` (a mixin: the
    state arrays are the driver's, allocated in its ``__init__``, which calls
    :meth:`_init_cyclic` for the preallocated frames and their payload addresses). Frame
    I/O (``_send``, ``_dispatch``, ``_drain``) is shared with the bring-up."""

    def _init_cyclic(self) -> None:
        n = self.n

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
        self._sync_msg = msg(SYNC_COB_ID, 0)
        self._hb_msg = msg(nmt.HEARTBEAT_BASE + self.master_id, 1)
        self._hb_msg.data[0] = nmt.OPERATIONAL
        self._cw_tab = _cw_toward_enabled()
        # receive dispatch: COB-ID -> (kind, index); kinds: 1 TxPDO1, 2 TxPDO2, 3 heartbeat,
        # 4 EMCY, 5 SDO reply
        self._rx = {}
        for i, nid in enumerate(self.node_ids):
            self._rx[pdo.TPDO_BASE[0] + nid] = (1, i)
            self._rx[pdo.TPDO_BASE[1] + nid] = (2, i)
            self._rx[nmt.HEARTBEAT_BASE + nid] = (3, i)
            self._rx[emcy.EMCY_BASE + nid] = (4, i)
            self._rx[sdo.SDO_TX_BASE + nid] = (5, i)
        self._tpdo1_len = pdo.length(pdo.TPDO1)
        self._tpdo2_len = pdo.length(pdo.TPDO2)

    # ------------------------------------------------------------------ frames (shared with the bring-up)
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
            fn = cob & _FUNCTION_MASK
            if fn in _NODE_FUNCTIONS and cob & _NODE_MASK:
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
        RxPDO encoding are one numba kernel over the preallocated state arrays.
        """
        self._drain(t)
        if self.await_answers and self.t_last_sync > -math.inf:
            self._await_sync_answers(t)
        sending = t >= self.t_resume
        flags = _cycle_kernel(self._f64, self._flags, self._i64, self.state, self.statusword,
                              self._msg_addr, self._cw_tab, self._counters, t, self.t_last_sync,
                              self._hb_limit_s,
                              self.fault_reset_interval_s, self.max_fault_resets, self.safe_stopping,
                              sending, self._mode_code, self.kt, self.rated_torque_Nm,
                              self.max_speed_rad_s)
        if flags:
            self._report(flags, t)       # state changes only: strings are built here, not per cycle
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

    def _report(self, flags: int, t: float) -> None:
        hb_limit = self._hb_limit_s
        if flags & _F_AVAIL:
            for i in range(self.n):
                if self._avail_changed[i]:
                    if self.available[i]:
                        self.wheel_event("wheel_recovered", i, t, None)
                    else:
                        self.wheel_event("wheel_lost", i, t, self._loss_cause(i))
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

    def _loss_cause(self, i: int) -> int:
        """Why wheel ``i`` is unavailable (a LOSS_CAUSES code; heartbeat first: a silent node
        answers no SYNC either)."""
        if self.lost[i]:
            return CAUSE_HEARTBEAT
        if self.pdo_stale[i]:
            return CAUSE_PDO_TIMEOUT
        return CAUSE_DRIVE_FAULT          # faulted, or out of Operation enabled (statusword)

    def wheel_event(self, name: str, i: int, t: float, cause: int | None) -> None:
        """Record a ``wheel_lost`` (``cause``: a LOSS_CAUSES code) or ``wheel_recovered`` event
        of wheel ``i`` (rare: allocates)."""
        ev = {"event": name, "wheel": i + 1, "node": int(self.node_ids[i]), "t_s": float(t)}
        if cause is not None:
            ev["cause"] = LOSS_CAUSES[cause]
            ev["statusword"] = f"0x{int(self.statusword[i]):04X}"
            self.loss_count[i] = (int(self.loss_count[i]) + 1) & 0xFF
            self.loss_cause[i] = cause
        self.avail_events.append(ev)

    def bus_failed(self, t: float) -> None:
        """The bus itself raised in the cycle (interface gone, hub down): every wheel not
        already down is unavailable, cause ``bus_error`` (the wheel task calls this)."""
        self.bus_errors += 1
        for i in range(self.n):
            if self.available[i] and not self.safe_stopping:
                self.wheel_event("wheel_lost", i, t, CAUSE_BUS_ERROR)
            self.available[i] = False

    def publish(self, out, t: float) -> None:
        """Copy the readouts into a WheelStatePayload (allocation-free)."""
        _publish_kernel(self._f64, self._flags, self.statusword, out.speed_rad_s, out.current_A,
                        out.statusword, out.available, out.t_sample_s, out.age_s, t,
                        self.loss_count, self.loss_cause, out.loss_count, out.loss_cause)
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
