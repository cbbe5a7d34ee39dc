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

Fault injection: :meth:`set_silent`, :meth:`send_emcy`, :meth:`inject_fault`,
:meth:`set_overcurrent_trip` / :meth:`trip_overcurrent`, :meth:`bus_off`.
"""
from __future__ import annotations

import dataclasses
import math
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import can
import numpy as np

from flightsw.configschema import ConfigError, build, read_yaml, rng
from flightsw.drivers.epos4 import cia402, emcy, nmt, objects as od, sdo
from flightsw.drivers.epos4.cia402 import State
from flightsw.drivers.epos4.sdo_server import SdoServer
from flightsw.drivers.epos4.physics import WheelPhysics, WheelTruth, P_QSD

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


class ManualClock:
    """A clock the caller sets (simulation time / tests)."""

    def __init__(self, t_s: float = 0.0):
        self.t_s = t_s

    def now(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s


class WallClock:
    def now(self) -> float:
        return time.monotonic()


class SyncClock:
    """The drives' time in a process of their own under a lockstep flight: the SYNC period
    times the SYNCs seen (the first SYNC is t = 0). Simulation time moves as fast as the
    flight's lockstep ticks, and stops when the master stops sending SYNC (as the flight's
    lockstep clock does): every timer of the drives (heartbeats, consumer timeouts,
    scheduled faults) runs on the same time base as the in-process emulator's."""

    kind = "sync"

    def __init__(self, period_s: float):
        self.period_s = float(period_s)
        self.syncs = 0

    def now(self) -> float:
        return (self.syncs - 1) * self.period_s if self.syncs else 0.0

    def on_sync(self) -> None:
        self.syncs += 1


# ---- truth file --------------------------------------------------------------------------

@dataclass(frozen=True)
class EffectSpec:
    """An effect of the table (flightsw/effects.py, layer ``emulator``): its name and keys are
    checked by ``WheelTruth.from_effects``; a key left out keeps the preset's value."""
    name: str
    parameters: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class NodeTruthConfig:
    node_id: int = field(metadata=rng(ge=1, le=127))
    preset: Optional[Literal["ec60_flat", "ec60_flat_faithful", "ideal"]] = None     # None: the file's preset
    effects: tuple[EffectSpec, ...] = ()
    parameters: dict[str, float] = field(default_factory=dict)   # WheelTruth fields by name
    initial_speed_rad_s: float = 0.0


@dataclass(frozen=True)
class FaultEventConfig:
    """A fault the emulator injects by itself when its clock reaches ``at_s`` (scenario tests).

    kinds: ``silent`` (the node neither receives nor sends: a cut cable), ``fault`` (EMCY
    ``code`` and Fault state; ``persistent`` refuses fault reset), ``overcurrent`` (trip,
    EMCY 0x2310), ``bus_off`` (for ``duration_s``), ``recover`` (silent off, persistent cause
    cleared).

    Physically induced wheel failures (issue 10; they act on the wheel and drive, never on the
    command, and send no EMCY unless a real EPOS4 would):
    ``torque_constant_loss`` (winding / magnet fault: the motor makes ``fraction`` of the
    nominal torque per ampere; the drive does not know), ``current_limit`` (the output current
    limit becomes ``limit_A``, as a write of 0x3001:02 would set it; the drive shows
    statusword bit 11 "internal limit active" while it clips), ``drag`` (a brake: Coulomb
    ``torque_Nm`` plus ``coefficient_Nm_s_per_rad`` · Ω against the motion, on top of the
    friction), ``power_stage_off`` (the power stage is disabled, as by the STO input: state
    Switch on disabled without the voltage bit, no EMCY, the wheel coasts; it refuses to
    switch on until ``recover``).
    """
    at_s: float = field(metadata=rng(ge=0))
    node_id: int = field(metadata=rng(ge=1, le=127))
    kind: Literal["silent", "fault", "overcurrent", "bus_off", "recover",
                  "torque_constant_loss", "current_limit", "drag", "power_stage_off"]
    code: int = field(default=0x1000, metadata=rng(ge=0, le=0xFFFF))
    persistent: bool = False
    duration_s: float = field(default=1.0, metadata=rng(gt=0))
    fraction: float = field(default=1.0, metadata=rng(ge=0, le=10))        # torque_constant_loss
    limit_A: float = field(default=5.0, metadata=rng(ge=0))                 # current_limit
    torque_Nm: float = field(default=0.0, metadata=rng(ge=0))               # drag
    coefficient_Nm_s_per_rad: float = field(default=0.0, metadata=rng(ge=0))   # drag


@dataclass(frozen=True)
class EmulatorTruthConfig:
    """The emulator's own truth (never given to the flight software).

    ``truth_log``: a CSV the emulator writes (relative paths: to the working directory), one
    row per SYNC: ``t_s`` and per node ``tau_body_N`` (mean torque the wheel put on the body,
    −J Ω̇, over the SYNC period, N·m), ``tau_motor_N`` (mean motor-torque reaction −s K_t i),
    ``omega_N`` (true rotor speed, rad/s), ``scale_N`` (torque per ampere relative to nominal),
    ``ilim_N`` (output current limit, A), ``state_N`` (CiA 402 state number).
    """
    preset: Literal["ec60_flat", "ec60_flat_faithful", "ideal"] = "ec60_flat"
    effects: tuple[EffectSpec, ...] = ()          # for every node
    parameters: dict[str, float] = field(default_factory=dict)
    nodes: tuple[NodeTruthConfig, ...] = ()
    events: tuple[FaultEventConfig, ...] = ()     # faults injected at given times
    seed: int = 0
    dt_s: float = field(default=1e-3, metadata=rng(gt=0, le=1e-3))
    truth_log: Optional[str] = None


def _truth_from(preset, effects, params, file, path) -> WheelTruth:
    base = {"ec60_flat": WheelTruth.ec60_flat, "ec60_flat_faithful": WheelTruth.ec60_flat_faithful}.get(
        preset, WheelTruth)()
    known = {f.name for f in dataclasses.fields(WheelTruth)}
    for k in params:
        if k not in known:
            raise ConfigError(file, f"{path}parameters.{k}", f"unknown wheel parameter (known: {', '.join(sorted(known))})")
    try:
        base = dataclasses.replace(base, **params)
        return WheelTruth.from_effects(base, [{"name": e.name, "parameters": e.parameters} for e in effects])
    except ValueError as e:
        raise ConfigError(file, path.rstrip(".") or "effects", str(e)) from None


def load_truth(path, node_ids) -> tuple[dict[int, WheelTruth], dict[int, float], EmulatorTruthConfig]:
    """Read an emulator truth YAML: (truth per node, initial speed per node, config)."""
    cfg = build(EmulatorTruthConfig, read_yaml(path), path)
    return truth_from_config(cfg, node_ids, path)


def truth_from_config(cfg: EmulatorTruthConfig, node_ids, file=None):
    by_node = {}
    for i, n in enumerate(cfg.nodes):
        if n.node_id in by_node:
            raise ConfigError(file, f"nodes[{i}].node_id", f"duplicate node id {n.node_id}")
        if n.node_id not in node_ids:
            raise ConfigError(file, f"nodes[{i}].node_id", f"node {n.node_id} is not on the bus {list(node_ids)}")
        by_node[n.node_id] = (i, n)
    truths, speeds = {}, {}
    for nid in node_ids:
        if nid in by_node:
            i, n = by_node[nid]
            truths[nid] = _truth_from(n.preset or cfg.preset, cfg.effects + n.effects,
                                      {**cfg.parameters, **n.parameters}, file, f"nodes[{i}].")
            speeds[nid] = n.initial_speed_rad_s
        else:
            truths[nid] = _truth_from(cfg.preset, cfg.effects, cfg.parameters, file, "")
            speeds[nid] = 0.0
    return truths, speeds, cfg


# ---- one node ----------------------------------------------------------------------------

class _Node:
    def __init__(self, emu: "Epos4Emulator", node_id: int, truth: WheelTruth, dt_s: float, seed: int,
                 initial_speed: float):
        self.emu = emu
        self.id = node_id
        self.truth = truth
        self.physics = WheelPhysics(truth, dt_s=dt_s, seed=seed, initial_speed_rad_s=initial_speed)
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
        self.position_inc = 0.0                    # 0x6064 before rounding (no absolute encoder)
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
        self.emu._sync_dirty = True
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
                w0 = self.physics.speed_rad_s
                self.physics.advance(dt)
                self._integrate_position(w0, dt)
            self.t_phys = now
        if self.state == State.FAULT_REACTION_ACTIVE and abs(self.physics.speed_rad_s) < 0.5:
            self.state = State.FAULT
            self.physics.set_command("disabled", 0.0)
            self._update_statusword()
        if self.overcurrent_A is not None and abs(self.physics.true_current_A) > self.overcurrent_A \
                and self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            self.fault(0x2310, immediate=True)

    def _integrate_position(self, w0_rad_s: float, dt: float):
        """0x6064: Hall increments, 6 x pole pairs per revolution (trapezoid of the rotor speed)."""
        inc_per_rad = od.HALL_INCREMENTS_PER_POLE_PAIR * self.od[(od.MOTOR_DATA, 3)] / (2.0 * math.pi)
        self.position_inc += 0.5 * (w0_rad_s + self.physics.speed_rad_s) * dt * inc_per_rad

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
            w0 = ph.speed_rad_s
            ph.advance(step)
            self._integrate_position(w0, step)
            left -= step

    def update_position(self):
        """0x6064 from the integrated increments (wraps like the drive's i32 counter). Computed
        only when read or sent: its integer arithmetic is the emulator's largest per-SYNC cost."""
        self.od[(od.POSITION_ACTUAL, 0)] = ((math.floor(self.position_inc) + 2 ** 31) % 2 ** 32) - 2 ** 31

    def update_readouts(self):
        p = self.physics
        o = self.od
        # float() first: round() of a numpy scalar is several times slower than of a float
        o[_K_VEL_AVG] = _clip_i32(round(float(p.measured_speed_rad_s) * RPM_PER_RAD_S))
        o[_K_VEL] = _clip_i32(round(float(p.hall_speed_rad_s) * RPM_PER_RAD_S))
        i_mA = _clip_i32(round(float(p.current_A) * 1000.0))
        o[_K_CUR_AVG] = i_mA
        o[_K_CUR] = i_mA
        rated = o[_K_RATED] * 1e-6
        kt = o[_K_KT] * 1e-6
        o[_K_TORQUE] = max(-32768, min(32767, round(i_mA * 1e-3 * kt / rated * 1000.0)))
        la = p.current_limit_active and self.state == State.OPERATION_ENABLED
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
        if self.state == State.FAULT and cw & 0x80 and not prev & 0x80:
            if self.persistent_fault is not None:
                self.emcy(self.persistent_fault)     # the cause is still there
                return
            self.od[(od.ERROR_CODE, 0)] = 0
            self.od[(od.ERROR_REGISTER, 0)] = 0
            self.emcy(0x0000, 0)
        new = cia402.next_state(self.state, cw, prev)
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
        if st == State.OPERATION_ENABLED:
            mode = self.od[(od.MODES_OF_OPERATION, 0)]
            if mode != od.MODE_PV:
                self.pv_active = False
            if mode == od.MODE_CSV:
                vmax = self.od[(od.MAX_MOTOR_SPEED, 0)]
                rpm = max(-vmax, min(vmax, self.od[(od.TARGET_VELOCITY, 0)]))
                self.physics.set_command("velocity", rpm / RPM_PER_RAD_S)
            elif mode == od.MODE_PV:
                # CiA 402 profile velocity: the target through the profile ramp; halt
                # (controlword bit 8) ramps to 0 at the profile deceleration
                vmax = self.od[(od.MAX_MOTOR_SPEED, 0)]
                rpm = 0 if self.prev_cw & 0x0100 else max(-vmax, min(vmax, self.od[(od.TARGET_VELOCITY, 0)]))
                self.pv_target_rad_s = rpm / RPM_PER_RAD_S
                if not self.pv_active:               # the profile starts from the speed the drive measures
                    self.pv_active = True
                    self.pv_ref_rad_s = self.physics.measured_speed_rad_s
                    self.physics.set_command("velocity", self.pv_ref_rad_s)
            elif mode == od.MODE_CST:
                rated = self.od[(od.MOTOR_RATED_TORQUE, 0)] * 1e-6
                kt = self.od[(od.MOTOR_DATA, 5)] * 1e-6
                ilim = self.od[(od.MOTOR_DATA, 2)] * 1e-3
                i = self.od[(od.TARGET_TORQUE, 0)] * 1e-3 * rated / kt
                self.physics.set_command("current", max(-ilim, min(ilim, i)))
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
        elif o.index == od.COB_ID_SYNC:
            self.emu._sync_dirty = True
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
        c = self._compiled_map(od.RPDO_MAP + n)
        need = c[2] if c is not None else self._map_length(od.RPDO_MAP + n)
        if len(data) < need:
            self.emu.counters["rpdo_short"] += 1
            return
        ttype = self.od[(od.RPDO_COMM + n, 2)]
        if ttype <= 240:
            self.rpdo_pending[n] = bytes(data)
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
            c = (tuple(keys), st, self._map_length(map_index), pos) if ok else False
            self._pdo_maps[map_index] = c
        return c or None

    def _apply_rpdo(self, n: int, data: bytes):
        c = self._compiled_map(od.RPDO_MAP + n)
        if c is not None:
            keys, st, length, _ = c
            cw = None
            odict = self.od
            for key, v in zip(keys, st.unpack_from(data)):
                i = key[0]
                if i == od.CONTROLWORD:
                    cw = v
                elif i == od.MODES_OF_OPERATION:
                    if v in od.VALID_MODES:
                        odict[key] = v
                        odict[(od.MODES_DISPLAY, 0)] = v
                else:
                    odict[key] = v
            if cw is not None:
                odict[(od.CONTROLWORD, 0)] = cw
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
        for n in range(4):
            d = self.rpdo_pending[n]
            if d is not None and not self.od[(od.RPDO_COMM + n, 1)] & 0x80000000:
                self.rpdo_pending[n] = None
                self._apply_rpdo(n, d)
        self.update_readouts()
        self._send_tpdos(event=False)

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
            keys, st, _, pos = c
            if pos:
                self.update_position()
            odict = self.od
            self.send(cob & 0x7FF, st.pack(*[odict[k] for k in keys]))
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
        period = self.od[(od.PRODUCER_HEARTBEAT, 0)] * 1e-3
        if period > 0 and self.booted:
            if self.next_hb is None:
                self.next_hb = now + period
            elif now >= self.next_hb - 1e-9:
                self.send(nmt.HEARTBEAT_BASE + self.id, nmt.heartbeat(self.nmt))
                self.next_hb += period * max(1, math.floor((now - self.next_hb) / period) + 1)
        cfg = self.od[(od.CONSUMER_HEARTBEAT, 1)]
        if cfg and self.master_hb_last is not None and now - self.master_hb_last > (cfg & 0xFFFF) * 1e-3:
            self.master_hb_last = None      # report once; re-armed by the next heartbeat
            if self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                self.fault(0x8130)


_K_VEL_AVG, _K_VEL = (od.VELOCITY_ACTUAL_AVG, 1), (od.VELOCITY_ACTUAL, 0)
_K_CUR_AVG, _K_CUR = (od.CURRENT_ACTUAL, 1), (od.CURRENT_ACTUAL, 2)
_K_RATED, _K_KT, _K_TORQUE = (od.MOTOR_RATED_TORQUE, 0), (od.MOTOR_DATA, 5), (od.TORQUE_ACTUAL, 0)


def _clip_i32(v: int) -> int:
    return max(-2 ** 31, min(2 ** 31 - 1, v))


# ---- the truth log -----------------------------------------------------------------------

class TruthLog:
    """What each wheel really did, one row per SYNC (see EmulatorTruthConfig.truth_log).

    Rows go to a preallocated block, written to the CSV when it is full and at close()."""

    FIELDS = ("tau_body", "tau_motor", "omega", "scale", "ilim", "state")
    BLOCK = 1024

    def __init__(self, path, node_ids):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.node_ids = list(node_ids)
        n = len(self.node_ids)
        self.columns = ["t_s"] + [f"{f}_{nid}" for f in self.FIELDS for nid in self.node_ids]
        self._buf = np.zeros((self.BLOCK, 1 + len(self.FIELDS) * n))
        self._rows = 0
        self._d = np.zeros(3)
        self._fh = open(self.path, "w")
        self._fh.write(",".join(self.columns) + "\n")

    def record(self, t_s: float, nodes) -> None:
        row = self._buf[self._rows]
        row[0] = t_s
        n = len(self.node_ids)
        for j, nid in enumerate(self.node_ids):
            nd = nodes[nid]
            ph = nd.physics
            ph.take_delivered(self._d)
            row[1 + j] = self._d[0]
            row[1 + n + j] = self._d[1]
            row[1 + 2 * n + j] = ph.speed_rad_s
            row[1 + 3 * n + j] = ph.torque_scale
            row[1 + 4 * n + j] = ph.current_limit_A
            row[1 + 5 * n + j] = float(int(nd.state))
        self._rows += 1
        if self._rows == self.BLOCK:
            self.flush()

    def flush(self) -> None:
        if self._rows and not self._fh.closed:
            np.savetxt(self._fh, self._buf[:self._rows], delimiter=",", fmt="%.9g")
            self._fh.flush()
        self._rows = 0

    def close(self) -> None:
        if not self._fh.closed:
            self.flush()
            self._fh.close()


def read_truth_log(path) -> dict:
    """The truth log as {column: array}."""
    with open(path) as fh:
        cols = fh.readline().strip().split(",")
        body = fh.read()
    if not body.strip():                     # header only (e.g. the process was killed before a flush)
        return {c: np.zeros(0) for c in cols}
    import io
    data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2)
    return {c: data[:, k] for k, c in enumerate(cols)}


_HISTORY_LEN = max(s for i, s in od.BY_KEY if i == od.ERROR_HISTORY)      # entries of 0x1003
# what 0x1010 "save" keeps: every writable parameter, not the commands (controlword, targets)
# nor the error history
_STORABLE = tuple(k for k, o in od.BY_KEY.items()
                  if o.access == "rw"
                  and o.index not in (od.ERROR_HISTORY, od.STORE_PARAMETERS, od.RESTORE_DEFAULTS,
                                      od.CONTROLWORD, od.TARGET_VELOCITY, od.TARGET_TORQUE))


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
                 seed: int = 0, initial_speeds: Optional[dict] = None):
        self.bus = bus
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
        self._rx = {}
        self.events: list = []            # FaultEventConfig, sorted by time, consumed as due
        self.events_applied: list = []
        self.truth_log: Optional[TruthLog] = None     # set_truth_log(path): one row per SYNC
        for nid in node_ids:
            self._rx[sdo.SDO_RX_BASE + nid] = (nid, "sdo", 0)
            for n in range(4):
                self._rx[0x200 + 0x100 * n + nid] = (nid, "rpdo", n)
        self._sync_clock = clock if isinstance(clock, SyncClock) else None
        self._sync_dirty = True           # recompute the SYNC COB-IDs (0x1005) before the next frame
        self._sync_cobs: frozenset = frozenset((0x080,))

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
        try:
            self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        except can.CanError:
            self.counters["send_errors"] += 1

    # -- the loop
    def poll(self) -> None:
        now = self.clock.now()
        self._advance(now)
        while True:
            msg = self.bus.recv(timeout=0)
            if msg is None:
                break
            self.handle(msg, now)
        for n in self.nodes.values():
            n.timers(now)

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
        if self._sync_dirty:
            self._sync_dirty = False
            for n in self.nodes.values():
                n.sync_cob = n.od[(od.COB_ID_SYNC, 0)] & 0x7FF
            self._sync_cobs = frozenset(n.sync_cob for n in self.nodes.values())
        if cob in self._sync_cobs:
            if len(data) == 0:
                if self._sync_clock is not None:       # SYNC-driven time (own process, lockstep)
                    self._sync_clock.on_sync()
                    self._advance(self._sync_clock.now())
                for n in self.nodes.values():
                    if n.on_bus and n.sync_cob == cob:
                        n.on_sync()
                if self.truth_log is not None:
                    self.truth_log.record(now, self.nodes)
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
        nid, kind, k = target
        node = self.nodes[nid]
        if not node.on_bus:
            return
        if kind == "sdo":
            node.on_sdo(data)
        else:
            if node.od[(od.RPDO_COMM + k, 1)] & 0x80000000:
                self.counters["ignored"] += 1
                return
            node.on_rpdo(k, data)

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


# ---- its own process ---------------------------------------------------------------------

class _MonotonicClock:
    kind = "wall"

    @staticmethod
    def now() -> float:
        return time.monotonic()


def _stop_with_parent(parent_pid: int, stop: threading.Event, period_s: float = 0.5) -> None:
    """Set ``stop`` once ``parent_pid`` is no longer our parent (it died; we were re-parented)."""
    import os

    def watch():
        while not stop.wait(period_s):
            if os.getppid() != parent_pid:
                stop.set()
    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv=None) -> int:
    """``python -m flightsw.drivers.epos4.emulator --interface socketcan --channel vcan0``.

    Serves emulated EPOS4 drives on a bus shared between processes (SocketCAN/vcan, a USB
    adapter in loopback, python-can-remote's ``remote`` interface to a
    :mod:`flightsw.drivers.epos4.bushub` on loopback: ``--interface remote --channel
    ws://127.0.0.1:PORT/``), until SIGINT / SIGTERM; on the wall clock, or with ``--clock sync``
    on the master's SYNCs (a lockstep flight service). The flight service then runs with
    ``can.emulator: null`` and the same interface.
    """
    import argparse
    import signal
    import sys

    ap = argparse.ArgumentParser(prog="python -m flightsw.drivers.epos4.emulator")
    ap.add_argument("--interface", default="socketcan", help="python-can interface (default socketcan)")
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--bitrate", type=int, default=None)
    ap.add_argument("--nodes", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--truth", default=None, help="emulator truth YAML (default: EC 60 flat, builtin effects)")
    ap.add_argument("--clock", default="wall", choices=["wall", "sync"],
                    help="wall: real time; sync: time moves one --sync-period-s per SYNC (a lockstep "
                         "flight service: the drives follow its simulation time)")
    ap.add_argument("--sync-period-s", type=float, default=0.05,
                    help="with --clock sync: the master's SYNC period (the wheel task's period)")
    ap.add_argument("--parent-pid", type=int, default=None,
                    help="stop when this process is gone (the SIL runner that started us)")
    ap.add_argument("--serve", default=None, metavar="HOST:PORT",
                    help="be the bus too: a python-can-remote server on HOST:PORT (port 0: a free one) in "
                         "front of an in-process channel the drives sit on; the flight service then uses "
                         "can.interface: remote, can.channel: ws://HOST:PORT/ (printed on stdout)")
    args = ap.parse_args(argv)
    if args.sync_period_s <= 0:
        print(f"error: --sync-period-s: must be > 0, got {args.sync_period_s}", file=sys.stderr)
        return 2
    kw = {"channel": args.channel}
    if args.bitrate:
        kw["bitrate"] = args.bitrate
    server = None
    if args.serve is not None:
        from can_remote.server import RemoteServer
        host, _, port = args.serve.rpartition(":")
        try:
            port_n = int(port)
        except ValueError:
            print(f"error: --serve: expected HOST:PORT, got {args.serve!r}", file=sys.stderr)
            return 2
        local = f"rwhil-emulator-{id(ap)}"
        try:
            server = RemoteServer(host or "127.0.0.1", port_n, interface="rwhil_inproc", channel=local)
        except OSError as e:
            print(f"error: --serve {args.serve}: {e.strerror}", file=sys.stderr)
            return 2
        threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.2}, daemon=True).start()
        args.interface, kw = "rwhil_inproc", {"channel": local}
        print(f"ws://{host or '127.0.0.1'}:{server.server_port}/", flush=True)
    try:
        bus = can.Bus(interface=args.interface, **kw)
    except Exception as exc:          # noqa: BLE001 - any backend error: say which bus failed
        print(f"error: cannot open CAN bus {args.interface}:{args.channel}: {exc}", file=sys.stderr)
        return 2
    clock = _MonotonicClock() if args.clock == "wall" else SyncClock(args.sync_period_s)
    try:
        emu = (Epos4Emulator.from_file(bus, args.nodes, clock, args.truth) if args.truth
               else Epos4Emulator.builtin(bus, args.nodes, clock))
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        bus.shutdown()
        return 2
    stop = lambda *_: emu._stop.set()   # noqa: E731
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    if args.parent_pid is not None:
        _stop_with_parent(args.parent_pid, emu._stop)
    print(f"emulating EPOS4 nodes {args.nodes} on {args.interface}:{args.channel} ({args.clock} clock)",
          file=sys.stderr, flush=True)
    try:
        if args.clock == "sync":
            emu.run_on_sync()
        else:
            emu.run_forever()
    finally:
        emu.close()
        if server is not None:
            server.shutdown()
            server.server_close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
