"""EPOS4 CANopen master on python-can: bring-up outside the cycle, allocation-lean cyclic path.

Two halves on one state (this module allocates it, and is what other code imports):

- :mod:`flightsw.drivers.epos4.bringup` (``bring_up()``, blocking but bounded, before the
  scheduler starts): NMT, the part check, SDO configuration, PDO remap, CiA 402 to Operation
  enabled; a failure raises :class:`BringUpError` naming the node, the object and the SDO
  abort code in words.
- :mod:`flightsw.drivers.epos4.cyclic` (``cycle(t_s)``, ``publish``, ``safe_stop``), never
  blocking and never issuing an SDO: drain and supervise, the per-SYNC numba kernel writing
  the preallocated RxPDOs, SYNC and master heartbeat, safe stop.

Unit conversion happens here only: rad/s <-> rpm, A <-> mA, N·m <-> per mille of 0x6076.

Allocations (the ``bench wheels --json`` command): our code allocates nothing per cycle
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

from typing import Callable, Optional, Sequence

import can
import numpy as np

from flightsw.drivers.epos4 import objects as od
from flightsw.drivers.epos4.bringup import BringUp, BringUpError
from flightsw.drivers.epos4.cia402 import State
from flightsw.drivers.epos4.cyclic import (REJECT_REASONS, RPM_PER_RAD_S, Cyclic, _MODE_CURRENT,
                                           _MODE_TORQUE, _MODE_VELOCITY, state_blocks)
from flightsw.drivers.epos4.cyclic import (B_AV_CHANGED, B_AVAIL, B_ENABLED, B_FAULTED, B_LOST,
                                           B_PDO_STALE, B_PULSE, B_RECOV,
                                           F_CMD, F_CURRENT, F_DIR, F_SPEED, F_SW_F, F_T_HB,
                                           F_T_RESET, F_T_SAMPLE, I_FAULT_N, I_LOST_N, I_RESETS)

__all__ = ["Epos4Driver", "BringUpError", "REJECT_REASONS", "RPM_PER_RAD_S"]


class Epos4Driver(BringUp, Cyclic):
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
        # the per-node state the cyclic kernels work on: three blocks, one row per quantity
        # (declared in flightsw.drivers.epos4.cyclic: STATE_F64, STATE_FLAGS, STATE_I64); the
        # named arrays below are views of their rows (written in place, never rebound)
        f, b, c = self._f64, self._flags, self._i64 = state_blocks(n)
        self.directions = f[F_DIR]
        self.directions[:] = np.array(directions if directions is not None else [1] * n, dtype=np.float64)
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
        self.cmd = f[F_CMD]
        self.enabled = b[B_ENABLED]
        self.enabled[:] = True
        # readouts (SI, spin sign applied)
        self.speed_rad_s = f[F_SPEED]
        self.current_A = f[F_CURRENT]
        self.statusword = np.zeros(n, dtype=np.uint16)
        self._sw_f = f[F_SW_F]                 # statusword as received (float: no int objects)
        self.state = np.full(n, int(State.UNKNOWN), dtype=np.uint8)   # State values
        self.t_sample_s = f[F_T_SAMPLE]
        self.t_sample_s[:] = -np.inf
        self.t_current_s = np.full(n, -np.inf)
        self.t_heartbeat_s = f[F_T_HB]
        self.t_heartbeat_s[:] = -np.inf
        self.nmt_state = np.zeros(n, dtype=np.int16)
        self.available = b[B_AVAIL]
        self.lost = b[B_LOST]
        self.pdo_stale = b[B_PDO_STALE]
        self._avail_changed = b[B_AV_CHANGED]
        self.faulted = b[B_FAULTED]
        self.fault_resets = c[I_RESETS]
        self.t_last_reset = f[F_T_RESET]
        self.t_last_reset[:] = -np.inf
        self.reset_pulse = b[B_PULSE]
        self._recovering = b[B_RECOV]
        self.last_emcy_code = np.zeros(n, dtype=np.int64)
        self.emcy_count = np.zeros(n, dtype=np.int64)
        self.lost_count = c[I_LOST_N]
        self.fault_count = c[I_FAULT_N]
        self._seen_lost = [0] * n
        self._seen_fault = [0] * n
        self._dir_f = [float(x) for x in self.directions]       # Python floats for the decode
        self._counters = np.zeros(4, dtype=np.int64)             # [0] cycles
        self.events: list[str] = []        # appended outside the steady cycle (state changes only)
        # availability as events (wheel_lost / wheel_recovered dicts, cyclic.Cyclic.wheel_event;
        # the wheel task logs and empties it) and, per wheel, the losses so far (mod 256) and
        # the cause of the last one (flightsw.ports.LOSS_CAUSES), which the telemetry carries
        self.avail_events: list[dict] = []
        self.loss_count = np.zeros(n, dtype=np.uint8)
        self.loss_cause = np.zeros(n, dtype=np.uint8)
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

        self._sdo_wait: Optional[tuple] = None
        self._sdo_reply = None
        self._init_cyclic()            # preallocated frames, their payload addresses, dispatch
