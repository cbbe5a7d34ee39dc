"""EPOS4 + EC 60 flat emulator: one CANopen device per node id on a python-can bus.

Each node has its own object dictionary (built from :data:`objects.OBJECTS`, which states the
source of every value), an SDO server (:mod:`sdo_server`: expedited and segmented, both ways;
block transfer answered 0x05040001; aborts for a missing object 0x06020000, a missing subindex
0x06090011, read-only 0x06010002, write-only 0x06010001, length 0x06070010/12/13, value
0x06090030/31/32, state 0x08000022, store/restore signature 0x08000020), the error history
0x1003 (count, newest first, cleared by writing 0), store / restore 0x1010 / 0x1011 ("save" /
"load": the saved parameters are what reset node and reset communication come back to),
COB-ID SYNC 0x1005 and EMCY 0x1014, position actual 0x6064 (integrated from the rotor speed in
Hall increments), the profile velocity ramp (mode 3: 0x6083 up, 0x6084 down and on halt,
controlword bit 8), TxPDO inhibit times (0x180n:03), an NMT slave (boot-up, heartbeat
producer 0x1017, start/stop/pre-op/resets), the
CiA 402 state machine (:mod:`cia402`) including fault reaction, fault and fault reset, RxPDOs
buffered and applied on SYNC (transmission type 0..240; 254/255 applied at once), TxPDOs sent
on SYNC, EMCY on faults, and a heartbeat consumer (0x1016): when the configured master's
heartbeat stops for longer than the consumer time, the node sends EMCY 0x8130 and quick-stops
(fault reaction -> fault), so a wheel never keeps spinning after the flight software died.

The wheel and drive physics is :class:`physics.WheelPhysics` (one per node, its own truth).
Time comes from the caller's clock (anything with ``now()`` in seconds): ``poll()`` first
advances every wheel to ``clock.now()``, then handles every pending frame without blocking,
then runs its timers (heartbeats, consumer timeouts). In-process the flight service runs the
emulator as a task right after the wheel task (``name = "emulator"``, ``step(t_s)``);
``run_forever()`` serves it from its own thread or process.

Once every node is running (NMT operational, Operation enabled in CSV or CST), a tick does the
same work each time: the steady pass (:mod:`steady_sync`) then advances, applies the SYNC's
RxPDOs and answers the SYNC for all nodes at once, and hands anything else back to the
per-node path here (``steady_sync=False`` keeps every tick on it). The readouts' conversions
live in :mod:`readouts`, used by both.

Fault injection: :meth:`set_silent`, :meth:`send_emcy`, :meth:`inject_fault`,
:meth:`set_overcurrent_trip` / :meth:`trip_overcurrent`, :meth:`bus_off`.

Elsewhere: the truth file and the truth log (:mod:`truth`, re-exported here), the clocks
(:mod:`flightsw.clock`), the command line (``python -m ground.drives.epos4.emulator_cli``,
which imports this module and not the other way round), the python-can interface the flight
opens it through (:mod:`emulated_bus`).
"""
from __future__ import annotations

import math
import struct
import threading
from operator import itemgetter
from typing import Optional

import can
import numpy as np

from flightsw.clock import ManualClock, SyncClock, WallClock  # noqa: F401 (also imported from here)
from flightsw.configschema import ConfigError
from flightsw.drivers.epos4 import cia402, emcy, nmt, objects as od, sdo
from flightsw.drivers.epos4.cia402 import State
from ground.drives.epos4.sdo_server import SdoServer
from ground.drives.epos4.steady_sync import SteadySync
from ground.drives.epos4.physics import (K_ANGLE_SCALE, MODE_CURRENT, MODE_VELOCITY, P_QSD, WheelAdvance,
                                            WheelPhysics, WheelTruth)
from ground.drives.epos4.readouts import (C_KT, C_RATED, R_CURRENT, R_LIMIT, R_NOT_FINITE, R_TORQUE,
                                             R_VEL, R_VEL_AVG, RPM_PER_RAD_S, ReadoutTable, raise_not_finite)
from ground.drives.epos4.truth import (EffectSpec, EmulatorTruthConfig, FaultEventConfig,  # noqa: F401
                                          NodeTruthConfig, TruthLog, load_truth, read_truth_log,
                                          truth_from_config)

_Message = can.Message
_new_message = can.Message.__new__


# ---- one node ----------------------------------------------------------------------------

class _Node:
    def __init__(self, emu: "Epos4Emulator", node_id: int, truth: WheelTruth, dt_s: float, seed: int,
                 initial_speed: float):
        self.emu = emu
        self.id = node_id
        self.truth = truth
        self.physics = WheelPhysics(truth, dt_s=dt_s, seed=seed, initial_speed_rad_s=initial_speed)
        self._readouts = ReadoutTable([self.physics])
        self._position = np.zeros(1)      # 0x6064 before rounding, in increments (position_inc)
        self._advance = WheelAdvance([self.physics], [self._position])   # physics + 0x6064's increments
        self.t_phys: Optional[float] = None
        self.silent = False
        self.bus_off_until: Optional[float] = None
        self.persistent_fault: Optional[int] = None
        self.overcurrent_A: Optional[float] = None
        self.power_stage_off = False          # event power_stage_off (STO-like), until recover
        self.limit_active = False             # statusword bit 11 (internal limit active)
        self.booted = False
        self.stored: Optional[dict] = None         # parameters saved by 0x1010 ("non-volatile")
        self.sdo_server = SdoServer(self)
        self.pv_active = False                     # profile velocity generator running
        self.pv_ref_rad_s = 0.0                    # its output (the velocity loop's reference)
        self.pv_target_rad_s = 0.0
        self.reset_node()

    # -- dictionary
    def reset_node(self):
        self.od = {k: od.default_for(o, self.id) for k, o in od.BY_KEY.items()}
        self.od[(od.IDENTITY, 4)] = 0x1000 + self.id
        if self.stored:
            self.od.update(self.stored)
        self._position[0] = 0.0                    # 0x6064 starts at 0 (no absolute encoder)
        self.reset_communication()
        self.state = State.SWITCH_ON_DISABLED     # transition 1 happens at once on an EPOS4
        self.prev_cw = 0
        self.pv_active = False
        self.physics.set_command("disabled", 0.0)
        self._update_statusword()

    def reset_communication(self):
        for (i, s), o in od.BY_KEY.items():
            if 0x1000 <= i < 0x2000 and i not in (od.ERROR_HISTORY, od.IDENTITY):
                self.od[(i, s)] = od.default_for(o, self.id)   # COB-IDs: base + node id
                if self.stored and (i, s) in self.stored:
                    self.od[(i, s)] = self.stored[(i, s)]
        self.nmt = nmt.PRE_OPERATIONAL
        self.rpdo_pending = [None, None, None, None]
        self.sync_count = [0, 0, 0, 0]
        self.tpdo_last_s = [-math.inf] * 4      # last event-driven send (inhibit time)
        self.tpdo_held = [False, False, False, False]   # an event waits for its inhibit time
        self.master_hb_last: Optional[float] = None
        self.next_hb: Optional[float] = None
        self.sdo_server.reset()
        self.emu._routes_dirty = True
        self._pdo_maps = {}                        # compiled PDO mappings (see _compiled_map)

    @property
    def on_bus(self) -> bool:
        return not self.silent and self.bus_off_until is None

    def send(self, cob_id: int, data: bytes):
        if self.on_bus:
            self.emu._send(cob_id, data)

    # -- physics and readouts
    def advance_to(self, now: float):
        if self.t_phys is None:
            self.t_phys = now
            return
        dt = now - self.t_phys
        if dt > 0:
            if self.pv_active and self.pv_ref_rad_s != self.pv_target_rad_s:
                self._advance_profile(dt)
            else:
                self._advance_by(dt)
            self.t_phys = now
        if self.state == _FAULT_REACTION_ACTIVE and abs(self.physics.speed_rad_s) < 0.5:
            self.state = State.FAULT
            self.physics.set_command("disabled", 0.0)
            self._update_statusword()
        if self.overcurrent_A is not None and abs(self.physics.true_current_A) > self.overcurrent_A \
                and self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            self.fault(0x2310, immediate=True)

    def _advance_by(self, dt: float):
        """The physics by dt, and 0x6064's Hall increments (6 x pole pairs per revolution) by the
        trapezoid of the rotor speed (physics.WheelAdvance: the steady pass's advance too)."""
        adv = self._advance
        adv.const[0, K_ANGLE_SCALE] = self.increments_per_rad()
        adv.run(dt)

    def increments_per_rad(self) -> float:
        return od.HALL_INCREMENTS_PER_POLE_PAIR * self.od[_K_POLE_PAIRS] / (2.0 * math.pi)

    @property
    def position_inc(self) -> float:
        """0x6064 before rounding: the rotor's integrated angle in Hall increments."""
        return self._position.item(0)

    def _advance_profile(self, dt: float):
        """Profile velocity mode: the reference ramps at 0x6083 (away from 0) / 0x6084 (towards
        0, and through 0 on a sign change), updated every physics step until it reaches the target."""
        ph = self.physics
        acc = self.od[(od.PROFILE_ACCEL, 0)] / RPM_PER_RAD_S
        dec = self.od[(od.PROFILE_DECEL, 0)] / RPM_PER_RAD_S
        h = ph.dt_s
        left = dt
        while left > 1e-12:
            if self.pv_ref_rad_s == self.pv_target_rad_s:
                step = left                                  # reached: the rest in one go
            else:
                step = h if left > h else left
                self.pv_ref_rad_s = _ramp(self.pv_ref_rad_s, self.pv_target_rad_s, acc, dec, step)
                ph.set_command("velocity", self.pv_ref_rad_s)
            self._advance_by(step)
            left -= step

    def update_position(self):
        """0x6064 from the integrated increments (wraps like the drive's i32 counter). Computed
        only when read or sent: its integer arithmetic is the emulator's largest per-SYNC cost."""
        self.od[(od.POSITION_ACTUAL, 0)] = ((math.floor(self._position.item(0)) + 2 ** 31) % 2 ** 32) - 2 ** 31

    def update_readouts(self):
        """The readouts from the physics as the drive reports them (:mod:`readouts`)."""
        r = self._readouts
        c = r.const
        c[0, C_KT] = self.od[_K_KT] * 1e-6
        c[0, C_RATED] = self.od[_K_RATED] * 1e-6
        self.store_readouts(r.read(), 0)

    def store_readouts(self, rows: list, b: int):
        """The readouts of :func:`readouts.readouts_at` (``rows[b : b + N_READOUTS]``) into the
        dictionary; statusword bit 11 follows the current limit in Operation enabled."""
        if rows[b + R_NOT_FINITE]:
            raise_not_finite(self.physics)
        o = self.od
        o[_K_VEL_AVG] = rows[b + R_VEL_AVG]
        o[_K_VEL] = rows[b + R_VEL]
        o[_K_CUR_AVG] = o[_K_CUR] = rows[b + R_CURRENT]
        o[_K_TORQUE] = rows[b + R_TORQUE]
        la = rows[b + R_LIMIT] != 0 and self.state == _OPERATION_ENABLED
        if la != self.limit_active:
            self.limit_active = la
            self._update_statusword()

    # -- physically induced failures (events; see FaultEventConfig)
    def set_current_limit(self, limit_A: float):
        """What a write of 0x3001:02 does: the drive's output current limit."""
        self.od[(od.MOTOR_DATA, 2)] = int(round(limit_A * 1000.0))
        self.physics.set_current_limit(max(limit_A, 1e-6))
        if self.state == State.OPERATION_ENABLED:
            self.apply_drive()

    def set_power_stage(self, on: bool):
        self.power_stage_off = not on
        if not on:
            if self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                self.state = State.SWITCH_ON_DISABLED
            self.physics.set_command("disabled", 0.0)
        self._update_statusword()

    # -- CiA 402
    def _update_statusword(self):
        sw = cia402.statusword_of(self.state, voltage=not self.power_stage_off)
        if self.limit_active:
            sw |= 0x0800
        changed = sw != self.od[(od.STATUSWORD, 0)]
        self.od[(od.STATUSWORD, 0)] = sw
        if changed and getattr(self, "nmt", None) == nmt.OPERATIONAL:
            self._send_tpdos(event=True)     # transmission type 254/255: on change

    def controlword(self, cw: int):
        prev = self.prev_cw
        self.prev_cw = cw
        if self.state == _FAULT and cw & 0x80 and not prev & 0x80:
            if self.persistent_fault is not None:
                self.emcy(self.persistent_fault)     # the cause is still there
                return
            self.od[(od.ERROR_CODE, 0)] = 0
            self.od[(od.ERROR_REGISTER, 0)] = 0
            self.emcy(0x0000, 0)
        new = _NEXT_STATE_OF[(self.state, cw & 0x8F, prev & 0x80)]     # cia402.next_state
        if self.power_stage_off and new in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED):
            new = State.SWITCH_ON_DISABLED            # no power stage: it cannot switch on
        if new != self.state:
            self.state = new
            self._update_statusword()
            if new == State.QUICK_STOP_ACTIVE:
                self._quick_stop()
        self.apply_drive()

    def _quick_stop(self):
        self.pv_active = False
        self.physics._p[P_QSD] = self.od[(od.QUICK_STOP_DECEL, 0)] / RPM_PER_RAD_S
        self.physics.set_command("quick_stop", 0.0)

    def apply_drive(self):
        st = self.state
        if st == _OPERATION_ENABLED:
            o = self.od
            mode = o[_K_MODE]
            if mode != _MODE_PV:
                self.pv_active = False
            cyclic = CYCLIC_COMMANDS.get(mode)
            if cyclic is not None:
                self.physics.set_command(cyclic[0], cyclic[1](o))
            elif mode == _MODE_PV:
                # CiA 402 profile velocity: the target through the profile ramp; halt
                # (controlword bit 8) ramps to 0 at the profile deceleration
                vmax = self.od[(od.MAX_MOTOR_SPEED, 0)]
                rpm = 0 if self.prev_cw & 0x0100 else max(-vmax, min(vmax, self.od[(od.TARGET_VELOCITY, 0)]))
                self.pv_target_rad_s = rpm / RPM_PER_RAD_S
                if not self.pv_active:               # the profile starts from the speed the drive measures
                    self.pv_active = True
                    self.pv_ref_rad_s = self.physics.measured_speed_rad_s
                    self.physics.set_command("velocity", self.pv_ref_rad_s)
            else:
                self.physics.set_command("disabled", 0.0)
        elif st in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            self.pv_active = False
        else:
            self.pv_active = False
            self.physics.set_command("disabled", 0.0)

    def emcy(self, code: int, register: Optional[int] = None):
        reg = emcy.register_for(code) if register is None else register
        self.od[(od.ERROR_REGISTER, 0)] = reg
        if code:
            self.od[(od.ERROR_CODE, 0)] = code
            for k in range(_HISTORY_LEN, 1, -1):          # newest first: shift the older ones down
                self.od[(od.ERROR_HISTORY, k)] = self.od[(od.ERROR_HISTORY, k - 1)]
            self.od[(od.ERROR_HISTORY, 1)] = code
            self.od[(od.ERROR_HISTORY, 0)] = min(self.od[(od.ERROR_HISTORY, 0)] + 1, _HISTORY_LEN)
        cob = self.od[(od.COB_ID_EMCY, 0)]
        if not cob & 0x80000000:                          # bit 31: EMCY not valid
            self.send(cob & 0x7FF, emcy.encode(code, reg))

    def fault(self, code: int, immediate: bool = False):
        self.emcy(code)
        if immediate or self.state not in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
            self.state = State.FAULT
            self.physics.set_command("disabled", 0.0)
        else:
            self.state = State.FAULT_REACTION_ACTIVE          # 13: quick-stop ramp, then 14
            self._quick_stop()
        self._update_statusword()

    # -- frames
    def on_nmt(self, cs: int):
        if cs == nmt.CS_START:
            was = self.nmt
            self.nmt = nmt.OPERATIONAL
            if was != nmt.OPERATIONAL:
                self.update_readouts()
                self._send_tpdos(event=True)     # event-driven TPDOs go out on entering OPERATIONAL
        elif cs == nmt.CS_STOP:
            self.nmt = nmt.STOPPED
        elif cs == nmt.CS_PRE_OPERATIONAL:
            self.nmt = nmt.PRE_OPERATIONAL
        elif cs == nmt.CS_RESET_NODE:
            self.reset_node()
            self.boot()
        elif cs == nmt.CS_RESET_COMMUNICATION:
            self.reset_communication()
            self.boot()

    def boot(self):
        self.nmt = nmt.PRE_OPERATIONAL
        self.booted = True
        self.send(nmt.HEARTBEAT_BASE + self.id, nmt.heartbeat(nmt.BOOTUP))
        self.next_hb = None

    def on_sdo(self, data: bytes):
        if self.nmt == nmt.STOPPED:
            return
        if len(data) != 8:
            self.emu.counters["sdo_bad_length"] += 1
            return
        reply = self.sdo_server.request(data)
        self._pdo_maps = {}                        # an SDO may have changed a mapping
        if reply is not None:
            self.send(sdo.SDO_TX_BASE + self.id, reply)

    # -- the SDO server's view of the dictionary (sdo_server.SdoServer)
    def sdo_lookup(self, index: int, sub: int):
        o = od.BY_KEY.get((index, sub))
        if o is None:
            return None, (0x06090011 if index in od.INDICES else 0x06020000)
        return o, 0

    def sdo_read(self, o: od.Obj):
        self.update_readouts()
        if o.index == od.POSITION_ACTUAL:
            self.update_position()
        return self.od[(o.index, o.sub)]

    def sdo_write(self, o: od.Obj, value) -> int:
        code = self._check_write(o, value)
        if code:
            return code
        self.write(o, value)
        return 0

    def _check_write(self, o: od.Obj, value: int) -> int:
        if o.min is not None and value < o.min:
            return 0x06090032
        if o.max is not None and value > o.max:
            return 0x06090031
        i = o.index
        if i == od.MODES_OF_OPERATION and value not in od.VALID_MODES:
            return 0x06090030
        if i == od.ERROR_HISTORY and value != 0:
            return 0x06090030                  # CiA 301: only 0 may be written (clears the history)
        if i == od.STORE_PARAMETERS and value != od.SIGNATURE_SAVE:
            return 0x08000020                  # CiA 301: wrong signature, nothing stored
        if i == od.RESTORE_DEFAULTS and value != od.SIGNATURE_LOAD:
            return 0x08000020
        if i == od.COB_ID_SYNC and value & 0x60000000:
            return 0x06090030                  # a SYNC consumer only, 11-bit identifiers
        if i == od.COB_ID_EMCY:
            cur = self.od[(i, 0)]
            if value & 0x20000000:
                return 0x06090030
            if not cur & 0x80000000 and not value & 0x80000000 and (cur ^ value) & 0x1FFFFFFF:
                return 0x06090030              # CiA 301: the id may not change while EMCY is valid
        if od.TPDO_COMM <= i < od.TPDO_COMM + 4 and o.sub == 3 and not self.od[(i, 1)] & 0x80000000:
            return 0x08000022                  # CiA 301: inhibit time fixed while the PDO exists
        if (od.RPDO_MAP <= i < od.RPDO_MAP + 4) or (od.TPDO_MAP <= i < od.TPDO_MAP + 4):
            comm = od.RPDO_COMM + (i - od.RPDO_MAP) if i < od.TPDO_MAP else od.TPDO_COMM + (i - od.TPDO_MAP)
            if self.nmt == nmt.OPERATIONAL:
                return 0x08000022
            if not self.od[(comm, 1)] & 0x80000000 and o.sub != 0:
                return 0x08000022          # PDO must be disabled (COB-ID bit 31) while remapping
            if o.sub == 0:
                total = 0
                for k in range(1, value + 1):
                    e = self.od[(i, k)]
                    target = od.BY_KEY.get((e >> 16, (e >> 8) & 0xFF))
                    if target is None or not target.pdo or target.bits != (e & 0xFF):
                        return 0x06040041
                    total += target.bits
                if total > 64:
                    return 0x06040042
            elif value:
                target = od.BY_KEY.get((value >> 16, (value >> 8) & 0xFF))
                if target is None or not target.pdo or target.bits != (value & 0xFF):
                    return 0x06040041
        if i == od.CONSUMER_HEARTBEAT and value and ((value >> 16) & 0xFF) in (0, self.id):
            return 0x06040043
        return 0

    def write(self, o: od.Obj, value: int):
        key = (o.index, o.sub)
        if o.index == od.STORE_PARAMETERS:           # "save": the dictionary's parameters as they are
            self.stored = {k: self.od[k] for k in _STORABLE}
            return
        if o.index == od.RESTORE_DEFAULTS:           # "load": factory values from the next reset on
            self.stored = None
            return
        self.od[key] = value
        if o.index == od.ERROR_HISTORY:
            for k in range(1, _HISTORY_LEN + 1):
                self.od[(od.ERROR_HISTORY, k)] = 0
        elif o.index == od.COB_ID_SYNC or (od.RPDO_COMM <= o.index < od.RPDO_COMM + 4 and key[1] == 1):
            self.emu._routes_dirty = True       # the node receives on other COB-IDs: route again
        elif o.index == od.CONTROLWORD:
            self.controlword(value)
        elif o.index == od.MODES_OF_OPERATION:
            self.od[(od.MODES_DISPLAY, 0)] = value
            self.apply_drive()
        elif o.index in (od.TARGET_VELOCITY, od.TARGET_TORQUE):
            if self.state == State.OPERATION_ENABLED:
                self.apply_drive()
        elif o.index == od.CONSUMER_HEARTBEAT:
            self.master_hb_last = None
        elif o.index == od.PRODUCER_HEARTBEAT:
            self.next_hb = None
        elif key == (od.MOTOR_DATA, 2):               # output current limit: the physics' too
            self.set_current_limit(value * 1e-3)

    def on_rpdo(self, n: int, data: bytes):
        if self.nmt != nmt.OPERATIONAL:
            return
        c = self._pdo_maps.get(_RPDO_MAP_INDEX[n]) or self._compiled_map(_RPDO_MAP_INDEX[n])
        need = c[2] if c is not None else self._map_length(_RPDO_MAP_INDEX[n])
        if len(data) < need:
            self.emu.counters["rpdo_short"] += 1
            return
        if self.od[_K_RPDO_TTYPE[n]] <= 240:
            self.rpdo_pending[n] = bytes(data)     # (the same object when data is bytes)
        else:
            self._apply_rpdo(n, data)

    def _map_length(self, map_index: int) -> int:
        return sum((self.od[(map_index, k)] & 0xFF) // 8 for k in range(1, self.od[(map_index, 0)] + 1))

    def _compiled_map(self, map_index: int):
        """(keys, struct.Struct, length, maps 0x6064) of a PDO mapping, or None where a mapped
        object is a string. Compiled once per mapping: the cache is dropped by every SDO request
        and by reset communication / reset node (the only ways a mapping changes)."""
        c = self._pdo_maps.get(map_index)
        if c is None:
            keys, fmt, ok, pos = [], "<", True, False
            for k in range(1, self.od[(map_index, 0)] + 1):
                e = self.od[(map_index, k)]
                o = od.BY_KEY[(e >> 16, (e >> 8) & 0xFF)]
                if o.is_string:
                    ok = False
                keys.append((o.index, o.sub))
                fmt += o.fmt.lstrip("<")
                pos = pos or o.index == od.POSITION_ACTUAL
            st = struct.Struct(fmt) if ok else None
            get = _values_getter(keys)
            c = (tuple(keys), st, self._map_length(map_index), pos, get) if ok else False
            self._pdo_maps[map_index] = c
        return c or None

    def _apply_rpdo(self, n: int, data: bytes):
        c = self._compiled_map(od.RPDO_MAP + n)
        if c is not None:
            keys, st, length, _, _ = c
            cw = None
            odict = self.od
            for key, v in zip(keys, st.unpack_from(data)):
                if key == _K_CONTROLWORD:
                    cw = v
                elif key == _K_MODE:
                    if v in _VALID_MODES:
                        odict[key] = v
                        odict[_K_MODE_DISPLAY] = v
                else:
                    odict[key] = v
            if cw is not None:
                odict[_K_CONTROLWORD] = cw
                self.controlword(cw)
            else:
                self.apply_drive()
            return
        off = 0
        mi = od.RPDO_MAP + n
        cw = None
        for k in range(1, self.od[(mi, 0)] + 1):
            e = self.od[(mi, k)]
            o = od.BY_KEY[(e >> 16, (e >> 8) & 0xFF)]
            v = o.decode(data[off:off + o.size])
            off += o.size
            if o.index == od.CONTROLWORD:
                cw = v
            elif o.index == od.MODES_OF_OPERATION:
                if v in od.VALID_MODES:              # as by SDO: the display follows
                    self.od[(o.index, o.sub)] = v
                    self.od[(od.MODES_DISPLAY, 0)] = v
            else:
                self.od[(o.index, o.sub)] = v
        if cw is not None:
            self.od[(od.CONTROLWORD, 0)] = cw
            self.controlword(cw)
        else:
            self.apply_drive()

    def on_sync(self):
        if self.nmt != nmt.OPERATIONAL:
            return
        pend = self.rpdo_pending
        if pend[0] is not None or pend[1] is not None or pend[2] is not None or pend[3] is not None:
            for n in range(4):
                d = pend[n]
                if d is not None and not self.od[_K_RPDO_COB[n]] & 0x80000000:
                    pend[n] = None
                    self._apply_rpdo(n, d)
        self.update_readouts()
        self._send_sync_tpdos()

    def _sync_tpdo_plan(self) -> tuple:
        """The TxPDOs a SYNC may send: (n, COB-ID, transmission type, compiled map or None), for
        the valid ones of type 1..240. Kept with the compiled mappings (``_pdo_maps``, dropped by
        every SDO request and by reset communication / reset node: the only ways the
        communication parameters or the mappings change)."""
        plan = self._pdo_maps.get(_SYNC_PLAN)
        if plan is None:
            rows = []
            for n in range(4):
                cob = self.od[(od.TPDO_COMM + n, 1)]
                tt = self.od[(od.TPDO_COMM + n, 2)]
                if cob & 0x80000000 or not 1 <= tt <= 240:
                    continue
                rows.append((n, cob, tt, self._compiled_map(od.TPDO_MAP + n)))
            plan = tuple(rows)
            self._pdo_maps[_SYNC_PLAN] = plan
        return plan

    def _send_sync_tpdos(self):
        """``_send_tpdos(event=False)`` on the cached plan (the same frames in the same order)."""
        counts = self.sync_count
        odict = self.od
        for n, cob, tt, c in self._sync_tpdo_plan():
            k = counts[n] + 1
            if k < tt:
                counts[n] = k
                continue
            counts[n] = 0
            if c is None:
                self._send_tpdo(n, cob)
                continue
            if c[3]:                                   # maps 0x6064
                self.update_position()
            if self.on_bus:
                self.emu._send(cob & 0x7FF, c[1].pack(*c[4](odict)))

    def _send_tpdos(self, event: bool):
        for n in range(4):
            cob = self.od[(od.TPDO_COMM + n, 1)]
            tt = self.od[(od.TPDO_COMM + n, 2)]
            if cob & 0x80000000:
                continue
            if event:
                if tt < 254:
                    continue
                inhibit_s = self.od[(od.TPDO_COMM + n, 3)] * 1e-4
                now = self.t_phys if self.t_phys is not None else 0.0
                if inhibit_s > 0.0 and now - self.tpdo_last_s[n] < inhibit_s:
                    self.tpdo_held[n] = True           # sent once the inhibit time is over
                    continue
                self.tpdo_last_s[n] = now
                self.tpdo_held[n] = False
            else:
                if not 1 <= tt <= 240:
                    continue
                self.sync_count[n] += 1
                if self.sync_count[n] < tt:
                    continue
                self.sync_count[n] = 0
            self._send_tpdo(n, cob)

    def _send_tpdo(self, n: int, cob: int):
        mi = od.TPDO_MAP + n
        c = self._compiled_map(mi)
        if c is not None:
            _, st, _, pos, get = c
            if pos:
                self.update_position()
            self.send(cob & 0x7FF, st.pack(*get(self.od)))
            return
        out = bytearray()
        for k in range(1, self.od[(mi, 0)] + 1):
            e = self.od[(mi, k)]
            o = od.BY_KEY[(e >> 16, (e >> 8) & 0xFF)]
            if o.index == od.POSITION_ACTUAL:
                self.update_position()
            out += o.encode(self.od[(o.index, o.sub)])
        self.send(cob & 0x7FF, bytes(out))

    def _send_held_tpdos(self, now: float):
        for n in range(4):
            if not self.tpdo_held[n]:
                continue
            cob = self.od[(od.TPDO_COMM + n, 1)]
            if self.nmt != nmt.OPERATIONAL or cob & 0x80000000 or self.od[(od.TPDO_COMM + n, 2)] < 254:
                self.tpdo_held[n] = False
            elif now - self.tpdo_last_s[n] >= self.od[(od.TPDO_COMM + n, 3)] * 1e-4 - 1e-12:
                self.tpdo_held[n] = False
                self.tpdo_last_s[n] = now
                self.update_readouts()
                self._send_tpdo(n, cob)

    def on_master_heartbeat(self, master_id: int, now: float):
        cfg = self.od[(od.CONSUMER_HEARTBEAT, 1)]
        if cfg and ((cfg >> 16) & 0xFF) == master_id:
            self.master_hb_last = now

    def timers(self, now: float):
        if self.tpdo_held[0] or self.tpdo_held[1] or self.tpdo_held[2] or self.tpdo_held[3]:
            self._send_held_tpdos(now)
        if self.bus_off_until is not None and now >= self.bus_off_until:
            self.bus_off_until = None
            self.fault(0x81FD)              # reported once the controller is back on the bus
        period = self.od[_K_PRODUCER_HB] * 1e-3
        if period > 0 and self.booted:
            if self.next_hb is None:
                self.next_hb = now + period
            elif now >= self.next_hb - 1e-9:
                self.send(nmt.HEARTBEAT_BASE + self.id, nmt.heartbeat(self.nmt))
                self.next_hb += period * max(1, math.floor((now - self.next_hb) / period) + 1)
        cfg = self.od[_K_CONSUMER_HB]
        if cfg and self.master_hb_last is not None and now - self.master_hb_last > (cfg & 0xFFFF) * 1e-3:
            self.master_hb_last = None      # report once; re-armed by the next heartbeat
            if self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                self.fault(0x8130)


_K_VEL_AVG, _K_VEL = (od.VELOCITY_ACTUAL_AVG, 1), (od.VELOCITY_ACTUAL, 0)
_K_CUR_AVG, _K_CUR = (od.CURRENT_ACTUAL, 1), (od.CURRENT_ACTUAL, 2)
_K_RATED, _K_KT, _K_TORQUE = (od.MOTOR_RATED_TORQUE, 0), (od.MOTOR_DATA, 5), (od.TORQUE_ACTUAL, 0)
_K_RPDO_COB = tuple((od.RPDO_COMM + n, 1) for n in range(4))
_K_RPDO_TTYPE = tuple((od.RPDO_COMM + n, 2) for n in range(4))
_RPDO_MAP_INDEX = tuple(od.RPDO_MAP + n for n in range(4))
_K_CONTROLWORD, _K_MODE, _K_MODE_DISPLAY = (od.CONTROLWORD, 0), (od.MODES_OF_OPERATION, 0), (od.MODES_DISPLAY, 0)
_K_VMAX, _K_TARGET_VEL = (od.MAX_MOTOR_SPEED, 0), (od.TARGET_VELOCITY, 0)
_K_ILIM, _K_TARGET_TORQUE = (od.MOTOR_DATA, 2), (od.TARGET_TORQUE, 0)
_MODE_PV, _MODE_CSV, _VALID_MODES = od.MODE_PV, od.MODE_CSV, od.VALID_MODES
_FAULT, _OPERATION_ENABLED, _FAULT_REACTION_ACTIVE = State.FAULT, State.OPERATION_ENABLED, State.FAULT_REACTION_ACTIVE
_K_POLE_PAIRS = (od.MOTOR_DATA, 3)
_K_PRODUCER_HB, _K_CONSUMER_HB = (od.PRODUCER_HEARTBEAT, 0), (od.CONSUMER_HEARTBEAT, 1)
_NEXT_STATE_OF = cia402.NEXT_STATE_OF
_SYNC_PLAN = "sync TxPDO plan"            # its key in _Node._pdo_maps (the map indices are ints)


def _values_getter(keys):
    """od -> the values of ``keys`` in order, as a tuple (one C call for two keys or more)."""
    if len(keys) > 1:
        return itemgetter(*keys)
    if keys:
        one = itemgetter(keys[0])
        return lambda od_: (one(od_),)
    return lambda od_: ()


_HISTORY_LEN = max(s for i, s in od.BY_KEY if i == od.ERROR_HISTORY)      # entries of 0x1003
# what 0x1010 "save" keeps: every writable parameter, not the commands (controlword, targets)
# nor the error history
_STORABLE = tuple(k for k, o in od.BY_KEY.items()
                  if o.access == "rw"
                  and o.index not in (od.ERROR_HISTORY, od.STORE_PARAMETERS, od.RESTORE_DEFAULTS,
                                      od.CONTROLWORD, od.TARGET_VELOCITY, od.TARGET_TORQUE))


def csv_velocity_rad_s(o: dict) -> float:
    """Cyclic synchronous velocity: the velocity loop's reference, 0x60FF clipped to 0x6080."""
    vmax = o[_K_VMAX]
    return max(-vmax, min(vmax, o[_K_TARGET_VEL])) / RPM_PER_RAD_S


def cst_current_A(o: dict) -> float:
    """Cyclic synchronous torque: the current loop's reference, 0x6071 (per mille of 0x6076)
    through K_t (0x3001:05), clipped to the output current limit 0x3001:02."""
    rated = o[_K_RATED] * 1e-6
    kt = o[_K_KT] * 1e-6
    ilim = o[_K_ILIM] * 1e-3
    i = o[_K_TARGET_TORQUE] * 1e-3 * rated / kt
    return max(-ilim, min(ilim, i))


# a cyclic mode of operation: (the physics mode, its command from the dictionary); the one
# table apply_drive and SteadySync both read
CYCLIC_COMMANDS = {od.MODE_CSV: (MODE_VELOCITY, csv_velocity_rad_s), od.MODE_CST: (MODE_CURRENT, cst_current_A)}


def _ramp(ref: float, target: float, accel: float, decel: float, h: float) -> float:
    """One step h of a CiA 402 velocity profile from ``ref`` towards ``target``: at ``decel``
    while |speed| falls (a lower target, or towards 0 before a sign change), else at ``accel``."""
    if ref * target < 0.0 or abs(target) < abs(ref):
        goal = 0.0 if ref * target < 0.0 else target
        step = decel * h
    else:
        goal = target
        step = accel * h
    if abs(goal - ref) <= step:
        return goal
    return ref + step if goal > ref else ref - step


# ---- the emulator ------------------------------------------------------------------------

class Epos4Emulator:
    """Emulated EPOS4 drives on ``bus`` (one per node id). See the module docstring."""

    name = "emulator"

    def __init__(self, bus: can.BusABC, node_ids, truth_per_node, clock, dt_s: float = 1e-3,
                 seed: int = 0, initial_speeds: Optional[dict] = None, steady_sync: bool = True):
        self.bus = bus
        self._send_frame = getattr(bus, "send_frame", None)    # rwhil_inproc's, looked up once
        self.clock = clock
        if not isinstance(truth_per_node, dict):
            truth_per_node = {nid: truth_per_node for nid in node_ids}
        initial_speeds = initial_speeds or {}
        self.nodes = {nid: _Node(self, nid, truth_per_node[nid], dt_s, seed + nid,
                                 initial_speeds.get(nid, 0.0)) for nid in node_ids}
        self.counters = {"frames": 0, "sdo_bad_length": 0, "rpdo_short": 0, "nmt_bad": 0,
                         "send_errors": 0, "ignored": 0}
        self._started = False
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._rx = {}                     # COB-ID -> (node, kind, PDO number): _route()
        self.events: list = []            # FaultEventConfig, sorted by time, consumed as due
        self.events_applied: list = []
        self.truth_log: Optional[TruthLog] = None     # set_truth_log(path): one row per SYNC
        self._sync_clock = clock if isinstance(clock, SyncClock) else None
        self._routes_dirty = True           # route again (0x1005, 0x1400-0x1403:01) before the next frame
        self._sync_cobs: frozenset = frozenset((0x080,))
        # the steady SYNC pass (steady_sync.SteadySync): built when every node is steady, ended
        # when one is not; steady_sync=False keeps every SYNC on the per-node path
        self.steady_sync = steady_sync
        self._steady: Optional[SteadySync] = None
        self.steady_syncs = 0             # SYNCs the steady pass handled

    @classmethod
    def builtin(cls, bus, node_ids, clock, **kw) -> "Epos4Emulator":
        """EC 60 flat defaults with the mild realistic effects (WheelTruth.ec60_flat)."""
        return cls(bus, node_ids, {nid: WheelTruth.ec60_flat() for nid in node_ids}, clock, **kw)

    @classmethod
    def from_file(cls, bus, node_ids, clock, path) -> "Epos4Emulator":
        truths, speeds, cfg = load_truth(path, node_ids)
        for i, ev in enumerate(cfg.events):
            if ev.node_id not in node_ids:
                raise ConfigError(path, f"events[{i}].node_id", f"node {ev.node_id} is not on the bus {list(node_ids)}")
        emu = cls(bus, node_ids, truths, clock, dt_s=cfg.dt_s, seed=cfg.seed, initial_speeds=speeds)
        emu.events = sorted(cfg.events, key=lambda e: e.at_s)
        if cfg.truth_log:
            emu.set_truth_log(cfg.truth_log)
        return emu

    def set_truth_log(self, path) -> None:
        """Record the torque each wheel delivered, one row per SYNC, to the CSV ``path``."""
        self.truth_log = TruthLog(path, list(self.nodes))

    def close(self) -> None:
        """Flush the truth log and release the bus."""
        if self.truth_log is not None:
            self.truth_log.close()
        self.bus.shutdown()

    def _apply_due_events(self, now: float) -> None:
        while self.events and self.events[0].at_s <= now:
            ev = self.events.pop(0)
            if ev.kind == "silent":
                self.set_silent(ev.node_id, True)
            elif ev.kind == "fault":
                self.inject_fault(ev.node_id, ev.code, ev.persistent)
            elif ev.kind == "overcurrent":
                self.trip_overcurrent(ev.node_id)
            elif ev.kind == "bus_off":
                self.bus_off(ev.node_id, ev.duration_s)
            elif ev.kind == "recover":
                self.set_silent(ev.node_id, False)
                self.clear_fault_cause(ev.node_id)
                if self.nodes[ev.node_id].power_stage_off:
                    self.nodes[ev.node_id].set_power_stage(True)
            elif ev.kind == "torque_constant_loss":
                self.nodes[ev.node_id].physics.set_torque_scale(ev.fraction)
            elif ev.kind == "current_limit":
                self.nodes[ev.node_id].set_current_limit(ev.limit_A)
            elif ev.kind == "drag":
                self.nodes[ev.node_id].physics.set_drag(ev.torque_Nm, ev.coefficient_Nm_s_per_rad)
            elif ev.kind == "power_stage_off":
                self.nodes[ev.node_id].set_power_stage(False)
            self.events_applied.append((now, ev.node_id, ev.kind))

    def _send(self, cob_id: int, data: bytes):
        # on the in-process bus: the frame by ID and payload (no Message of ours to copy)
        send_frame = self._send_frame
        if send_frame is not None:
            try:
                send_frame(cob_id, data)
            except can.CanError:
                self.counters["send_errors"] += 1
            return
        # a Message filled through its slots: can.Message()'s argument checks were a third of
        # the cost of a TxPDO (a fresh one per frame: fault injection may send from another
        # thread than the emulator's loop)
        m = _new_message(_Message)
        m.timestamp = 0.0
        m.arbitration_id = cob_id
        m.is_extended_id = False
        m.is_remote_frame = False
        m.is_error_frame = False
        m.channel = None
        m.dlc = len(data)
        m.data = bytearray(data)
        m.is_fd = False
        m.is_rx = True
        m.bitrate_switch = False
        m.error_state_indicator = False
        try:
            self.bus.send(m)
        except can.CanError:
            self.counters["send_errors"] += 1

    # -- the loop
    def poll(self) -> None:
        now = self.clock.now()
        steady = self._steady
        if steady is not None and self._poll_steady(steady, now):
            return
        self._advance(now)
        while True:
            msg = self.bus.recv(timeout=0)
            if msg is None:
                break
            self.handle(msg, now)
        for n in self.nodes.values():
            n.timers(now)

    def _poll_steady(self, steady: SteadySync, now: float) -> bool:
        """poll() with the steady pass: the nodes checked once, the physics advanced in one call,
        the buffered RxPDOs stored and the SYNC run without the per-frame dispatch (what
        handle() does with them, counters included); any other frame goes through handle(), and
        so does every frame after it. False (nothing done) where the tick is not a steady one."""
        if self._sync_clock is not None or (self.events and self.events[0].at_s <= now) \
                or not steady.valid() or not steady.advance(now, prevalidated=True):
            return False
        bus = self.bus
        counters = self.counters
        rx = steady.rx
        prevalidated = True             # nothing but RxPDOs handled since valid()
        while True:
            msg = bus.recv(timeout=0)
            if msg is None:
                break
            if prevalidated and not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame):
                cob = msg.arbitration_id
                target = rx.get(cob)
                if target is not None:
                    counters["frames"] += 1
                    data = bytes(msg.data)
                    if len(data) < target[2]:
                        counters["rpdo_short"] += 1
                    else:
                        target[0][target[1]] = data       # (on_rpdo: buffered until SYNC)
                    continue
                if cob == steady.cob and not msg.data:
                    counters["frames"] += 1
                    self._on_sync_frame(cob, now, prevalidated=True)
                    continue
            self.handle(msg, now)
            prevalidated = False
        if prevalidated and now < steady.timers_due_s:
            return True                 # no heartbeat due, no deadline passed (next_timer_s)
        for n in self.nodes.values():
            n.timers(now)
        steady.timers_due_s = steady.next_timer_s()
        return True

    def step(self, t_s: float) -> None:
        self.poll()

    def _advance(self, now: float) -> None:
        """Physics and scheduled faults to ``now`` (SYNC-driven time: before the SYNC's
        readouts are sampled, as poll() does before it handles the tick's frames)."""
        if not self._started:
            self._started = True
            for n in self.nodes.values():
                n.t_phys = now
                n.boot()
        steady = self._steady
        if steady is None or not steady.advance(now):
            for n in self.nodes.values():
                n.advance_to(now)
        if self.events:
            self._apply_due_events(now)

    def run_on_sync(self) -> None:
        """Serve the bus until :meth:`stop` on a :class:`SyncClock`: time moves at each SYNC,
        every other frame is handled at once at the current time; timers run after each frame."""
        clock = self.clock
        self._advance(clock.now())
        bus = self.bus
        while not self._stop.is_set():
            msg = bus.recv(timeout=0.2)
            if msg is None:
                continue
            self.handle(msg, clock.now())
            now = clock.now()
            for n in self.nodes.values():
                n.timers(now)

    def handle(self, msg: can.Message, now: float) -> None:
        self.counters["frames"] += 1
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.counters["ignored"] += 1
            return
        cob = msg.arbitration_id
        data = bytes(msg.data)
        if cob == nmt.NMT_COB_ID:
            if len(data) != 2:
                self.counters["nmt_bad"] += 1
                return
            for n in self.nodes.values():
                if n.on_bus and data[1] in (0, n.id):
                    n.on_nmt(data[0])
            return
        if self._routes_dirty:
            self._route()
        if cob in self._sync_cobs:
            if len(data) == 0:
                self._on_sync_frame(cob, now)
            else:
                self.counters["ignored"] += 1
            return
        if 0x701 <= cob <= 0x77F:
            if len(data) == 1:
                for n in self.nodes.values():
                    if n.on_bus:
                        n.on_master_heartbeat(cob - 0x700, now)
            return
        target = self._rx.get(cob)
        if target is None:
            self.counters["ignored"] += 1
            return
        node, kind, k = target
        if not node.on_bus:
            return
        if kind == "sdo":
            node.on_sdo(data)
        else:
            if node.od[_K_RPDO_COB[k]] & 0x80000000:
                self.counters["ignored"] += 1
                return
            node.on_rpdo(k, data)

    def _route(self) -> None:
        """The COB-IDs the nodes receive on, from their dictionaries: SYNC (0x1005), SDO
        (0x600 + id) and each RxPDO's configured COB-ID (0x1400-0x1403:01; its valid bit is
        checked per frame). Two RxPDOs configured on one COB-ID: the lower node id's gets it."""
        self._routes_dirty = False
        rx = {}
        for nid in sorted(self.nodes):
            node = self.nodes[nid]
            node.sync_cob = node.od[(od.COB_ID_SYNC, 0)] & 0x7FF
            for n in range(4):
                rx.setdefault(node.od[_K_RPDO_COB[n]] & 0x7FF, (node, "rpdo", n))
        for nid, node in self.nodes.items():
            rx[sdo.SDO_RX_BASE + nid] = (node, "sdo", 0)
        self._rx = rx
        self._sync_cobs = frozenset(n.sync_cob for n in self.nodes.values())

    def _on_sync_frame(self, cob: int, now: float, prevalidated: bool = False) -> None:
        """A SYNC on ``cob``: the steady pass where the nodes are steady (``prevalidated``: just
        validated by the steady poll), else every node on it in turn; then the truth log."""
        if self._sync_clock is not None:       # SYNC-driven time (own process, lockstep)
            self._sync_clock.on_sync()
            self._advance(self._sync_clock.now())
        steady = self._steady
        if steady is None and self.steady_sync:
            steady = self._steady = SteadySync.build(self.nodes.values(), cob, CYCLIC_COMMANDS)
        if steady is not None and steady.cob == cob and steady.on_sync(prevalidated):
            self.steady_syncs += 1
        else:
            self._steady = None
            for n in self.nodes.values():
                if n.on_bus and n.sync_cob == cob:
                    n.on_sync()
        if self.truth_log is not None:
            self.truth_log.record(now, self.nodes)

    def run_forever(self, period_s: float = 0.0005) -> None:
        """Serve the bus until :meth:`stop` (own thread or process; use a wall clock)."""
        while not self._stop.is_set():
            self.poll()
            msg = self.bus.recv(timeout=period_s)
            if msg is not None:
                self.handle(msg, self.clock.now())

    def start_thread(self) -> threading.Thread:
        self._stop.clear()
        self._thread = threading.Thread(target=self.run_forever, name="epos4-emulator", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    # -- fault injection and inspection
    def node(self, node_id: int) -> _Node:
        return self.nodes[node_id]

    def set_silent(self, node_id: int, silent: bool = True) -> None:
        """The node neither receives nor sends (a cut cable / powered-off drive)."""
        self.nodes[node_id].silent = silent

    def send_emcy(self, node_id: int, code: int, fault: bool = False) -> None:
        n = self.nodes[node_id]
        n.fault(code) if fault else n.emcy(code)

    def inject_fault(self, node_id: int, code: int = 0x1000, persistent: bool = False) -> None:
        """Fault with EMCY ``code``; a persistent fault refuses fault reset until cleared."""
        n = self.nodes[node_id]
        n.persistent_fault = code if persistent else None
        n.fault(code)

    def clear_fault_cause(self, node_id: int) -> None:
        self.nodes[node_id].persistent_fault = None

    def set_overcurrent_trip(self, node_id: int, threshold_A: Optional[float]) -> None:
        self.nodes[node_id].overcurrent_A = threshold_A

    def trip_overcurrent(self, node_id: int) -> None:
        self.nodes[node_id].fault(0x2310, immediate=True)

    def bus_off(self, node_id: int, duration_s: float) -> None:
        """The node's CAN controller goes bus-off for duration_s, then reports EMCY 0x81FD."""
        self.nodes[node_id].bus_off_until = self.clock.now() + duration_s

    def speed_rad_s(self, node_id: int) -> float:
        return self.nodes[node_id].physics.speed_rad_s

    def state(self, node_id: int) -> State:
        return self.nodes[node_id].state
