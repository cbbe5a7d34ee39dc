"""The emulated drives' SYNC in their steady state, every node in one pass.

At every SYNC of a cyclic run each node applies its buffered RxPDOs, samples its readouts and
sends its synchronous TxPDOs (``_Node.on_sync``). Once the nodes are running (NMT operational,
Operation enabled in CSV or CST, the mappings compiled) and the SYNC's RxPDOs keep them there
(the controlword and the mode they carry are the ones in force), a SYNC does the same thing
every time; :class:`SteadySync` does it for all the nodes at once:

1. checks every node's buffered RxPDOs before it changes anything: a controlword or a mode
   that would move a node hands the whole SYNC back to the per-node path (``on_sync`` returns
   False), which then does everything, so the frames keep their order;
2. writes each RxPDO's values into the node's dictionary and sets the command from it as
   ``apply_drive`` does (the physics is already in the command's mode);
3. samples every node's readouts in one compiled call (:func:`readouts.readouts_at`, the
   conversions' one home) and stores them in each dictionary (``_Node.store_readouts``: a
   change of statusword bit 11 sends its event TxPDOs as before);
4. sends each node's synchronous TxPDOs from the dictionary (as ``_Node._send_sync_tpdos``; on
   the in-process bus by ID and payload, as ``Epos4Emulator._send``).

The object dictionary stays the home of every value: what the pass reads it reads from the
dictionary (but K_t and the rated torque for the readouts, taken when the pass is built; their
only writers are SDO requests and reset node, both of which end the pass) and what it changes it
writes there, so an SDO read, an event TxPDO or the per-node path next SYNC sees what the
per-node path would have left. The pass is rebuilt lazily: it ends (and the emulator falls back
to the per-node path) as soon as a node leaves the steady state, its dictionary is replaced
(reset node), or an SDO request or reset communication replaces its compiled mappings.
``tests/drivers/epos4/test_steady_sync.py`` runs the same traffic with and without the pass and
compares every frame, dictionary and physics state.
"""
from __future__ import annotations

import math

import can

from flightsw.drivers.epos4 import cia402, nmt, objects as od
from flightsw.drivers.epos4.cia402 import State
from ground.drives.epos4.physics import K_ANGLE_SCALE, S_CMD, S_MODE, WheelAdvance
from ground.drives.epos4.readouts import C_KT, C_RATED, N_READOUTS, ReadoutTable

_OE = State.OPERATION_ENABLED
_OPERATIONAL = nmt.OPERATIONAL
_K_MODE, _K_MODE_DISPLAY, _K_CONTROLWORD = (od.MODES_OF_OPERATION, 0), (od.MODES_DISPLAY, 0), (od.CONTROLWORD, 0)
_K_KT, _K_RATED = (od.MOTOR_DATA, 5), (od.MOTOR_RATED_TORQUE, 0)
_K_PRODUCER_HB, _K_CONSUMER_HB = (od.PRODUCER_HEARTBEAT, 0), (od.CONSUMER_HEARTBEAT, 1)


class _Row:
    """One node of the pass: what it was built on and its buffered RxPDOs' compiled mappings."""

    __slots__ = ("node", "od", "maps", "cw", "mode", "physics_mode", "state_arr", "rpdos", "pending", "command",
                 "tpdos", "counts")

    def __init__(self, node, rpdos, cyclic):
        self.node = node
        self.od = node.od
        self.maps = node._pdo_maps
        self.cw = node.prev_cw
        self.mode = node.od[_K_MODE]
        self.physics_mode, self.command = cyclic   # (physics mode, od -> command rad/s or A): apply_drive's
        self.state_arr = node.physics._s
        self.rpdos = rpdos            # ((n, struct, keys, index of the controlword or -1, of the mode or -1), ...)
        self.pending = node.rpdo_pending
        # the synchronous TxPDOs (_Node._sync_tpdo_plan): (n, 11-bit COB-ID, transmission type,
        # struct, maps 0x6064, od -> values), and the SYNC counters they count on
        self.tpdos = tuple((n, cob & 0x7FF, tt, c[1], c[3], c[4]) for n, cob, tt, c in node._sync_tpdo_plan())
        self.counts = node.sync_count
        for n, _, tt, _, _, _ in self.tpdos:
            if tt == 1:
                self.counts[n] = 0    # as _send_sync_tpdos leaves it; the pass does not count type 1


class SteadySync:
    """The steady SYNC pass over ``nodes`` (see the module docstring). ``build`` gives None
    where the nodes are not in the steady state."""

    def __init__(self, rows, cob: int, rx: dict):
        self.rows = tuple(rows)
        self.cob = cob
        self.rx = rx              # COB-ID -> (pending list, PDO number, length): the buffered RxPDOs
        self.readouts = ReadoutTable([r.node.physics for r in self.rows])
        for j, r in enumerate(self.rows):
            self.readouts.const[j, C_KT] = r.od[_K_KT] * 1e-6
            self.readouts.const[j, C_RATED] = r.od[_K_RATED] * 1e-6
        self._vals = [None] * (4 * len(self.rows))     # the RxPDOs' values, checked before applied
        self.timers_due_s = -math.inf                  # next_timer_s() after the last timers run
        emu = self.rows[0].node.emu
        self._send_frame, self._send, self._counters = emu._send_frame, emu._send, emu.counters
        self._advance = WheelAdvance([r.node.physics for r in self.rows], [r.node._position for r in self.rows])
        for j, r in enumerate(self.rows):
            self._advance.const[j, K_ANGLE_SCALE] = r.node.increments_per_rad()

    @classmethod
    def build(cls, nodes, cob: int, commands) -> "SteadySync | None":
        """The pass for ``nodes`` (all on the SYNC COB-ID ``cob``) if every one is steady;
        ``commands``: {mode of operation: (physics mode, od -> physics command)}, the table the
        emulator's apply_drive reads (``emulator.CYCLIC_COMMANDS``)."""
        rows = []
        for node in nodes:
            if not _steady(node, cob):
                return None
            o = node.od
            mode = o[_K_MODE]
            if mode not in commands or node.physics._s.item(S_MODE) != commands[mode][0]:
                return None
            if cia402.NEXT_STATE_OF[(_OE, node.prev_cw & 0x8F, node.prev_cw & 0x80)] != _OE:
                return None
            rpdos = []
            rx = []
            for n in range(4):
                if o[(od.RPDO_COMM + n, 1)] & 0x80000000:
                    if node.rpdo_pending[n] is not None:
                        return None               # buffered, then invalidated: the per-node path
                    continue
                c = node._compiled_map(od.RPDO_MAP + n)
                if c is None:
                    return None
                keys, st = c[0], c[1]
                if len(set(keys)) != len(keys):
                    return None                   # an object mapped twice: the per-node path's order
                rpdos.append((n, st, keys, keys.index(_K_CONTROLWORD) if _K_CONTROLWORD in keys else -1,
                              keys.index(_K_MODE) if _K_MODE in keys else -1))
                if o[(od.RPDO_COMM + n, 2)] <= 240:        # buffered until SYNC: the steady poll's
                    rx.append((n, c[2]))
            if any(c is None for _, _, _, c in node._sync_tpdo_plan()):
                return None
            for n in range(4):            # no TxPDO waits for its inhibit time, none can (timers)
                if node.tpdo_held[n] or (o[(od.TPDO_COMM + n, 2)] >= 254 and o[(od.TPDO_COMM + n, 3)]
                                         and not o[(od.TPDO_COMM + n, 1)] & 0x80000000):
                    return None
            rows.append((_Row(node, tuple(rpdos), commands[mode]), rx))
        if not rows:
            return None
        # the buffered RxPDOs on the COB-IDs the emulator routes them by (Epos4Emulator._route,
        # the one home of routing): COB-ID -> (pending list, PDO number, length)
        emu = rows[0][0].node.emu
        if emu._routes_dirty:
            emu._route()
        buffered = {(r.node.id, n): (r.pending, n, length) for r, rx in rows for n, length in rx}
        routes = {c: buffered[(node.id, n)] for c, (node, kind, n) in emu._rx.items()
                  if kind == "rpdo" and (node.id, n) in buffered}
        if any(c == cob or c == 0 or 0x701 <= c <= 0x77F for c in routes):
            return None       # handle() takes SYNC, NMT and heartbeats before any RxPDO
        return cls([r for r, _ in rows], cob, routes)

    def valid(self) -> bool:
        """Every node still where the pass was built. The compiled mappings' identity stands for
        what only an SDO request, reset communication or reset node changes (the dictionary
        itself, the mappings, the PDO and SYNC COB-IDs); in Operation enabled with the mode
        unchanged the profile generator is off and the power stage on."""
        for r in self.rows:
            n = r.node
            if not (n._pdo_maps is r.maps and n.state is _OE and n.prev_cw == r.cw and n.nmt == _OPERATIONAL
                    and not n.silent and n.bus_off_until is None and r.od[_K_MODE] == r.mode
                    and r.state_arr.item(S_MODE) == r.physics_mode):
                return False
        return True

    def next_timer_s(self) -> float:
        """A time before which no node's timers (``_Node.timers``) can act, given what they
        know now: the producer heartbeats due and the consumer heartbeat deadlines, less a
        microsecond (timers that run early decide for themselves; skipped ones must not be due).
        A frame handled, or a node no longer steady, makes the steady poll run them anyway."""
        due = math.inf
        for r in self.rows:
            n = r.node
            if r.od[_K_PRODUCER_HB] > 0 and n.booted:
                if n.next_hb is None:
                    return -math.inf
                due = min(due, n.next_hb - 1e-6)
            cfg = r.od[_K_CONSUMER_HB]
            if cfg and n.master_hb_last is not None:
                due = min(due, n.master_hb_last + (cfg & 0xFFFF) * 1e-3 - 1e-6)
        return due

    def advance(self, now: float, prevalidated: bool = False) -> bool:
        """Every node's physics to ``now`` in one call, or False (nothing done) where a node is
        not steady (``prevalidated``: :meth:`valid` was just called), or its clock or an overcurrent
        trip asks for the per-node path."""
        if not prevalidated and not self.valid():
            return False
        t0 = self.rows[0].node.t_phys
        if t0 is None:
            return False
        for r in self.rows:
            if r.node.t_phys != t0 or r.node.overcurrent_A is not None:
                return False
        dt = now - t0
        if dt > 0:
            self._advance.run(dt)
            for r in self.rows:
                r.node.t_phys = now
        return True

    def on_sync(self, prevalidated: bool = False) -> bool:
        """The SYNC for every node, or False (nothing done) where it is not a steady one
        (``prevalidated``: :meth:`valid` was called since anything but RxPDOs was handled)."""
        if not prevalidated and not self.valid():
            return False
        vals = self._vals
        k = 0
        for r in self.rows:                       # 1. the buffered RxPDOs keep every node steady?
            pend = r.pending
            for n, st, _, icw, imode in r.rpdos:
                d = pend[n]
                if d is None:
                    vals[k] = None
                else:
                    v = st.unpack_from(d)
                    if (icw >= 0 and v[icw] != r.cw) or (imode >= 0 and v[imode] != r.mode):
                        return False
                    vals[k] = v
                k += 1
        k = 0
        for r in self.rows:                       # 2. apply them (_Node._apply_rpdo, apply_drive)
            o = r.od
            applied = False
            for n, _, keys, _, _ in r.rpdos:
                v = vals[k]
                k += 1
                if v is None:
                    continue
                r.pending[n] = None
                applied = True
                for key, x in zip(keys, v):
                    o[key] = x
                    if key == _K_MODE:
                        o[_K_MODE_DISPLAY] = x
            if applied:
                r.state_arr[S_CMD] = r.command(o)
        readings = self.readouts.read()           # 3. readouts, all nodes in one call
        b = 0
        send_frame, send = self._send_frame, self._send
        for r in self.rows:
            node = r.node
            node.store_readouts(readings, b)
            b += N_READOUTS
            o = r.od
            counts = r.counts
            for n, cob, tt, st, pos, get in r.tpdos:  # 4. the synchronous TxPDOs (_send_sync_tpdos)
                if tt != 1:                       # (type 1: every SYNC, the counter stays 0)
                    k = counts[n] + 1
                    if k < tt:
                        counts[n] = k
                        continue
                    counts[n] = 0
                if pos:
                    node.update_position()
                if send_frame is None:
                    send(cob, st.pack(*get(o)))
                else:
                    try:
                        send_frame(cob, st.pack(*get(o)))
                    except can.CanError:          # as Epos4Emulator._send counts it
                        self._counters["send_errors"] += 1
        return True


def _steady(node, cob: int) -> bool:
    return (node.state is _OE and node.nmt == _OPERATIONAL and not node.silent and node.bus_off_until is None
            and not node.pv_active and not node.power_stage_off and node.sync_cob == cob)
