"""The flight side UDP endpoint: allocation-free receive, validate, store; seal and send.

Three sockets. Two receive estimates on ``link.bind_host:bind_port`` (``SO_REUSEPORT``):
``ground_sock`` is connected to the ground the flight is locked onto (at start the
configured ``link.ground_host:ground_port``, where the ground's link client sends from), so
the kernel hands it that ground's datagrams only, in a queue of its own; ``rx_sock`` (the
catch-all) gets everything else. ``tx`` is connected to ``link.ground_host:ground_port``
(telemetry to the ground). Each poll reads the ground's socket first (at most MAX_PER_POLL
datagrams and ``link.poll_budget_s`` of time), then at most MAX_OTHER_PER_POLL from the
catch-all: a flood from any other source fills the catch-all's queue (the kernel drops the
excess) and costs a bounded time per poll; it cannot delay the ground's packets. A flood
spoofing the ground's own address and port lands in the ground's queue; the time budget
bounds its cost, and the README's reliability table gives the degradation measured.

One ground at a time: the first authenticated, valid estimate locks the endpoint onto its
source address and port (``ground_locked`` event, ``ground_sock`` connected to it). While
that ground is live, valid estimates from anywhere else are rejected as ``other_ground``
(before the replay window, which they cannot move); once it has been silent for the link's
staleness time (wall clock), the next valid sender takes the lock (a restarted ground gets
back in; the event names the previous one) -- but only with a sequence number above every one
the endpoint has accepted since it started, under any key and from any sender: the replay
window survives a change of lock, so a captured datagram re-sent from another port after a
silence is ``replay`` or ``old`` and never moves the lock (senders start their sequence at
their start time in microseconds, so a restarted ground is above its predecessor). Sequence
numbers ahead of the receiver's clock in microseconds are rejected as ``ahead``. The socket calls are
the C library's ``recvfrom`` (``MSG_DONTWAIT | MSG_TRUNC``, so an oversized datagram reports its
real length), ``poll`` and ``send``, called from numba kernels through ctypes with preallocated
buffers: Python's ``recvfrom_into`` would build an address tuple and strings per datagram,
``select``/``poll`` a list per call. Everything a valid packet touches is preallocated, so
``poll()`` allocates nothing (``tests/flightsw/link/test_wire.py::test_zero_allocations_per_packet`` proves it with
the benchmarks' allocation counter).

Rejections are counted by reason (``counters()`` -> dict, read outside the cycle). The
source allow-list (``link.allow_sources``: ``"host"`` or ``"host:port"``, IPv4 literals or names
resolved once at start) is checked first; then size, magic, version, type, key id, MAC, NaN/Inf,
ranges, timestamp age (:func:`flightsw.link.wire.check_estimate_body`), the ground lock, and
the sequence: ahead, replay window (:func:`flightsw.link.wire.check_sequence`).

SENSORS packets (the on-board estimator's input, :func:`flightsw.link.wire.check_sensors_body`)
arrive on the same sockets and pass the same source check, ground lock and replay window (one
sequence per sender); the newest is kept in ``sensors_staging`` / ``smeta`` and counted in
``fresh_sensors``, and its simulation time moves the clock as an estimate's does.
``send_attitude`` sends the ATTITUDE report from its own buffer with the telemetry's sequence.

``wait_for_time(t_s, timeout_s)`` is the lockstep clock's time source: it blocks in ``poll``
until a valid estimate with simulation time >= t_s has arrived (or the timeout) and returns
the newest simulation time known. ``poll()`` is the non-blocking drain used by ``link_in`` on
the wall clock. Not thread-safe: one scheduler thread owns it.
"""
from __future__ import annotations

import socket
import time

import numpy as np
from flightsw.nbptr import carray

from flightsw.kernels import Layout, extern, kernel
from flightsw.link import wire
from flightsw.link.auth import KeyRing

# libc calls by symbol name (resolved in-process; pointer arguments passed as uintp addresses,
# the same register class on x86_64 and aarch64). flightsw.kernels.extern keeps the kernels
# cacheable (and gives the ctypes function under NUMBA_DISABLE_JIT=1).
_c_recvfrom = extern("recvfrom", "intp", "int32", "uintp", "uintp", "int32", "uintp", "uintp")
_c_poll = extern("poll", "int32", "uintp", "uintp", "int32")
_c_send = extern("send", "intp", "int32", "uintp", "uintp", "int32")
_c_clock_gettime = extern("clock_gettime", "int32", "int32", "uintp")
CLOCK_MONOTONIC = 1

MSG_DONTWAIT = 0x40
MSG_TRUNC = 0x20
POLLIN = 0x1
MAX_PER_POLL = 4096      # bound on the datagrams read from the ground's socket in one poll() ...
TIME_CHECK_EVERY = 16    # ... which also stops once link.poll_budget_s is spent (checked this often)

# meta (int64) slots of the newest valid estimate and link state
M_SEQ = 0          # wire sequence number of the newest estimate
M_FLAGS = 1        # its header flags
M_MODE = 2         # its mode word
M_KEY_ID = 3
M_VALID = 4        # valid estimates accepted since start
M_TX_SEQ = 5       # next telemetry sequence number
M_TX_SENT = 6
M_TX_ERRORS = 7
M_SIZE = 8


MAX_ALLOW = 16
MAX_OTHER_PER_POLL = 64  # bound on the datagrams read from the catch-all socket in one poll()

# lock (int64) slots: the one ground the flight takes estimates from (see FlightEndpoint)
L_LOCKED = 0       # 1 once a ground is locked onto
L_IP = 1           # its IPv4 address (network order packed into an int)
L_PORT = 2         # its UDP source port
L_CHANGES = 3      # times the lock was taken (first ground, or a takeover after its silence)
L_OTHER = 4        # authenticated packets rejected as another ground's (== counts[R_OTHER_GROUND])
L_SIZE = 8

# smeta (int64) slots of the newest valid SENSORS packet
SM_SEQ = 0         # its wire sequence number
SM_VALID = 1       # its valid bits (wire.SV_*)
SM_MODE = 2        # its mode word
SM_COUNT = 3       # valid SENSORS packets accepted since start
SM_FLAGS = 4       # its header flags

# The endpoint's arena: one uint8 array, the C calls' buffers and the link state, declared once
# (flightsw.kernels.Layout: fields 8-byte aligned; each A_* is the field's byte offset, the
# kernels reach it at p + A_*; FlightEndpoint views it through ARENA.view).
N_STAGING = 24                        # >= wire.E_N_STAGED (20: t_sim, 15 state floats, r_hat_N, mean motion)
assert N_STAGING >= wire.E_N_STAGED
ARENA = Layout("udp arena", kind="bytes", align=8)
A_RX = ARENA.field("rx", wire.MAX_DATAGRAM, np.uint8)      # receive buffer
A_ADDR = ARENA.field("addr", 16, np.uint8)                 # struct sockaddr_in of the sender
A_ALEN = ARENA.field("alen", 1, np.int64)                  # socklen_t in the low bytes (little-endian)
A_PFD = ARENA.field("pfd", 16, np.uint8)                   # struct pollfd[2] {int fd; short events, revents}
A_KEYS = ARENA.field("keys", 3, np.int64)                  # current id, previous id, previous accepted
A_MID = ARENA.field("mid", (2, 16), np.int64)              # key midstates
A_REPLAY = ARENA.field("replay", 1, np.int64)              # highest accepted sequence
A_MAC = ARENA.field("mac", wire.MAC_SIZE, np.uint8)        # MAC scratch (wire.MacScratch)
A_COUNTS = ARENA.field("counts", wire.N_REASONS, np.int64)  # rejections by reason (OK first)
A_STAGING = ARENA.field("staging", N_STAGING, np.float64)  # newest estimate
A_META = ARENA.field("meta", M_SIZE, np.int64)             # M_* slots
A_ALLOW_IP = ARENA.field("allow_ip", (MAX_ALLOW, 4), np.uint8)
A_ALLOW_PORT = ARENA.field("allow_port", MAX_ALLOW, np.int64)   # 0: any port
A_LOCK = ARENA.field("lock", L_SIZE, np.int64)             # L_* slots: the ground locked onto
A_LOCKF = ARENA.field("lockf", 2, np.float64)              # wall time of its last valid packet, release after
A_TS = ARENA.field("ts", 2, np.int64)                      # struct timespec (the per-poll time budget)
# outgoing telemetry (its first wire.TELEMETRY_SIZE bytes). Sized by MAX_DATAGRAM, not by the
# packet: the kernels freeze the A_* offsets at compile time and numba's cache is keyed on
# this file only, so a telemetry layout change in wire.py must not move A_SLOTS under a
# cached kernel (it did: replays accepted until the cache was cleared)
A_TX = ARENA.field("tx", wire.MAX_DATAGRAM, np.uint8)
# the on-board estimator's link: the newest SENSORS packet (floats t_sim .. mean motion, wire
# S_* - 4), its SM_* slots, and the outgoing ATTITUDE report
A_SENS = ARENA.field("sens", wire.S_N_STAGED, np.float64)
A_SMETA = ARENA.field("smeta", 8, np.int64)
A_TXA = ARENA.field("txa", wire.MAX_DATAGRAM, np.uint8)   # sized as A_TX, for the same reason
A_SLOTS = ARENA.field("slots", "W", np.int64)              # replay window (W = link.replay_window)


@kernel
def _mono_ns(p):
    ts = carray(wire.p_i64(p + A_TS), 2)
    _c_clock_gettime(CLOCK_MONOTONIC, p + A_TS)
    return ts[0] * 1000000000 + ts[1]


@kernel
def _drain(fd, p, nslots, n_allow, now_s, max_age_s, max_n, budget_ns):
    """Read at most max_n datagrams from fd, and (budget_ns > 0) for at most about budget_ns.
    Returns the valid ESTIMATE packets read (valid SENSORS packets are counted in smeta)."""
    rx = carray(wire.p_u8(p + A_RX), wire.MAX_DATAGRAM)
    rxf = carray(wire.p_f64(p + A_RX), wire.MAX_DATAGRAM // 8)
    addr = carray(wire.p_u8(p + A_ADDR), 16)
    alen = carray(wire.p_i64(p + A_ALEN), 1)
    allow_ip = carray(wire.p_u8(p + A_ALLOW_IP), (MAX_ALLOW, 4))
    allow_port = carray(wire.p_i64(p + A_ALLOW_PORT), MAX_ALLOW)
    keys = carray(wire.p_i64(p + A_KEYS), 3)
    mid = carray(wire.p_i64(p + A_MID), (2, 16))
    replay = carray(wire.p_i64(p + A_REPLAY), 1)
    slots = carray(wire.p_i64(p + A_SLOTS), nslots)
    counters = carray(wire.p_i64(p + A_COUNTS), wire.N_REASONS)
    staging = carray(wire.p_f64(p + A_STAGING), N_STAGING)
    meta = carray(wire.p_i64(p + A_META), M_SIZE)
    lock = carray(wire.p_i64(p + A_LOCK), L_SIZE)
    lockf = carray(wire.p_f64(p + A_LOCKF), 2)
    sens = carray(wire.p_f64(p + A_SENS), wire.S_N_STAGED)
    smeta = carray(wire.p_i64(p + A_SMETA), 8)
    st, w, blk, dig, tag, k = wire._mac_views(p + A_MAC)
    got = 0
    t_end = _mono_ns(p) + budget_ns if budget_ns > 0 else 0
    for i_read in range(max_n):
        if budget_ns > 0 and i_read % TIME_CHECK_EVERY == TIME_CHECK_EVERY - 1 and _mono_ns(p) >= t_end:
            break
        alen[0] = 16
        n = _c_recvfrom(fd, p + A_RX, wire.MAX_DATAGRAM, MSG_DONTWAIT | MSG_TRUNC,
                        p + A_ADDR, p + A_ALEN)
        if n < 0:
            break
        port = (np.int64(addr[2]) << 8) | np.int64(addr[3])
        ip = ((np.int64(addr[4]) << 24) | (np.int64(addr[5]) << 16) |
              (np.int64(addr[6]) << 8) | np.int64(addr[7]))
        if n_allow > 0:
            ok = False
            for j in range(n_allow):
                if (addr[4] == allow_ip[j, 0] and addr[5] == allow_ip[j, 1] and
                        addr[6] == allow_ip[j, 2] and addr[7] == allow_ip[j, 3] and
                        (allow_port[j] == 0 or allow_port[j] == port)):
                    ok = True
                    break
            if not ok:
                counters[wire.R_SOURCE] += 1
                continue
        r = wire.check_uplink_body(rx, rxf, n, keys, mid, now_s, max_age_s,
                                   st, w, blk, dig, tag, k)
        if r != wire.OK:
            counters[r] += 1
            continue
        # authenticated and valid: the one ground we are locked onto, or (after that ground was
        # silent for lockf[1] s of wall time, or before any) a new lock
        if lock[L_LOCKED] == 0 or lock[L_IP] != ip or lock[L_PORT] != port:
            if lock[L_LOCKED] != 0 and now_s - lockf[0] <= lockf[1]:
                counters[wire.R_OTHER_GROUND] += 1
                lock[L_OTHER] += 1
                continue
            # a new ground only with a sequence above every one accepted so far (under any
            # key, from any sender): the window is the endpoint's, not the sender's, so a
            # packet once accepted, re-sent from another port after a silence, is a replay
            seq = wire._rd_u64(rx, 16)
            if seq <= replay[0]:
                r = wire.R_REPLAY if seq > replay[0] - nslots and slots[seq % nslots] == seq else wire.R_OLD
            else:
                r = wire.check_sequence(seq, replay, slots, now_s, max_age_s)
            if r != wire.OK:
                counters[r] += 1
                continue
            lock[L_LOCKED] = 1
            lock[L_IP] = ip
            lock[L_PORT] = port
            lock[L_CHANGES] += 1
        else:
            r = wire.check_sequence(wire._rd_u64(rx, 16), replay, slots, now_s, max_age_s)
            if r != wire.OK:
                counters[r] += 1
                continue
        counters[wire.OK] += 1
        lockf[0] = now_s
        if n == wire.SENSORS_SIZE:            # (checked: a SENSORS packet)
            smeta[SM_COUNT] += 1
            t_sim = rxf[wire.S_T_SIM]
            if smeta[SM_COUNT] == 1 or t_sim >= sens[0]:      # keep the newest by simulation time
                for i in range(wire.S_N_STAGED):
                    sens[i] = rxf[wire.S_T_SIM + i]
                smeta[SM_SEQ] = wire._rd_u64(rx, 16)
                smeta[SM_VALID] = wire._rd_u32(rx, wire.SB_VALID)
                smeta[SM_MODE] = wire._rd_u32(rx, wire.SB_MODE)
                smeta[SM_FLAGS] = wire._rd_u32(rx, 12)
            continue
        got += 1
        meta[M_VALID] += 1
        t_sim = rxf[wire.E_T_SIM]
        if meta[M_VALID] == 1 or t_sim >= staging[0]:      # keep the newest by simulation time
            for i in range(wire.E_N_STAGED):
                staging[i] = rxf[wire.E_T_SIM + i]
            meta[M_SEQ] = wire._rd_u64(rx, 16)
            meta[M_FLAGS] = wire._rd_u32(rx, 12)
            meta[M_KEY_ID] = wire._rd_u32(rx, 8)
            meta[M_MODE] = wire._rd_u32(rx, wire.EB_MODE)
    return got


@kernel(nogil=True)        # releases the GIL while blocked in poll()
def _wait_readable(p, timeout_s):
    ms = int(timeout_s * 1000.0) + 1
    if ms < 0:
        ms = 0
    return _c_poll(p + A_PFD, 2, ms)


@kernel
def _seal_send(fd, p, pbuf, n, ptype, key_id, flags, ts):
    """Seal the packet at pbuf (sequence from the arena p's meta[M_TX_SEQ], then incremented;
    its midstates and MAC scratch) and send it. Eight arguments, not ten (docs/hotpath.md)."""
    meta = carray(wire.p_i64(p + A_META), M_SIZE)
    wire.seal_at(pbuf, n, ptype, key_id, flags, meta[M_TX_SEQ], ts, p + A_MID, p + A_MAC)
    meta[M_TX_SEQ] += 1
    r = _c_send(fd, pbuf, n, MSG_DONTWAIT)
    if r == n:
        meta[M_TX_SENT] += 1
        return True
    meta[M_TX_ERRORS] += 1
    return False


@kernel
def getf(p, i):
    """float64 at address p, index i (a Python float: no allocation)."""
    return carray(wire.p_f64(p), i + 1)[i]


@kernel
def getif(p, i):
    """int64 at address p, index i, as a float (no allocation, whatever its size)."""
    return float(carray(wire.p_i64(p), i + 1)[i])


@kernel
def geti(p, i):
    return carray(wire.p_i64(p), i + 1)[i]


def _parse_sources(entries) -> tuple[np.ndarray, np.ndarray]:
    ips = np.zeros((len(entries), 4), np.uint8)
    ports = np.zeros(len(entries), np.int64)
    for j, e in enumerate(entries):
        host, sep, port = e.rpartition(":")
        if not sep:
            host, port = e, "0"
        try:
            addr = socket.gethostbyname(host)
            ports[j] = int(port)
        except (OSError, ValueError):
            raise ValueError(f"allow_sources[{j}]: cannot resolve {e!r} (use 'host' or 'host:port')") from None
        if not 0 <= ports[j] <= 65535:
            raise ValueError(f"allow_sources[{j}]: port out of range in {e!r}")
        ips[j, :] = np.frombuffer(socket.inet_aton(addr), np.uint8)
    return ips, ports


class FlightEndpoint:
    """The flight side of the link (see the module docstring)."""

    def __init__(self, link_cfg, keys: KeyRing, wall=time.time):
        self.cfg = link_cfg
        self.keys = keys
        self._wall = wall
        if len(link_cfg.allow_sources) > MAX_ALLOW:
            raise ValueError(f"allow_sources: at most {MAX_ALLOW} entries")
        ips, ports = _parse_sources(link_cfg.allow_sources)
        self.rx_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ground_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.tx_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.log = None              # a structlog logger for the lock events (set by the link task)
        self.ground_address = ""     # "host:port" of the ground locked onto ("" before any)
        try:
            for s in (self.rx_sock, self.ground_sock):
                # room for bursts (fuzzing, a ground catching up): ~1000 datagrams; capped by rmem_max
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            self.rx_sock.bind((link_cfg.bind_host, link_cfg.bind_port))
            self.port = self.rx_sock.getsockname()[1]
            self.ground_sock.bind((link_cfg.bind_host, self.port))
            # the kernel hands this socket only the expected ground's datagrams (its own queue):
            # a flood from anywhere else fills the catch-all socket's queue, never this one
            self._ground_peer = (socket.gethostbyname(link_cfg.ground_host), int(link_cfg.ground_port))
            self.ground_sock.connect(self._ground_peer)
            self.tx_sock.connect((link_cfg.ground_host, link_cfg.ground_port))
        except OSError:
            self.close()
            raise
        self._fd = self.rx_sock.fileno()
        self._ground_fd = self.ground_sock.fileno()
        self._tx_fd = self.tx_sock.fileno()
        W = int(link_cfg.replay_window)
        self._nslots = W
        self._arena = ARENA.allocate(W=W)
        ar = self._arena
        self._p = ar.ctypes.data

        def view(name):
            return ARENA.view(ar, name, W=W)
        self._rx = view("rx")
        view("allow_ip")[:len(ips)] = ips
        view("allow_port")[:len(ports)] = ports
        self._n_allow = len(link_cfg.allow_sources)
        self._keys = view("keys")
        self._mid = view("mid")
        self._mid[0] = wire.key_midstates(keys.current.secret)
        self._keys[0] = keys.current.key_id
        if keys.previous is not None:
            self._mid[1] = wire.key_midstates(keys.previous.secret)
            self._keys[1] = keys.previous.key_id
        self._keys[2] = 1 if keys.previous_valid() else 0
        self._prev_until = (keys.previous.until_s if keys.previous is not None and
                            keys.previous.until_s is not None else float("inf"))
        self._replay = view("replay")
        self._replay[0] = -1
        self._slots = view("slots")
        self._slots[:] = -1
        self._mac = wire.MacScratch(view("mac"))
        self._p_mid = self._p + A_MID
        self._p_mac = self._p + A_MAC
        self._p_meta = self._p + A_META
        self._p_tx = self._p + A_TX
        self._p_staging = self._p + A_STAGING
        self._p_sens = self._p + A_SENS
        self._p_smeta = self._p + A_SMETA
        self._p_txa = self._p + A_TXA
        # the newest SENSORS packet (t_sim, gyro ..., wire S_* - 4) and its SM_* slots
        self.sensors_staging = view("sens")
        self.smeta = view("smeta")
        self._txa = view("txa")
        self._txaf = self._txa.view(np.float64)
        self._sens_seen = 0.0          # SM_COUNT handled by poll (a float: no allocation)
        self.fresh_sensors = 0.0       # valid SENSORS packets since take_fresh_sensors()
        self.counts = view("counts")
        self.lock = view("lock")
        self._lockf = view("lockf")
        # a ground silent this long (wall s) may be replaced by another; the link task sets it to
        # its staleness time (an estimate that old sends the flight to safe mode anyway)
        self._lockf[1] = 0.3
        self._lock_changes = 0.0       # L_CHANGES handled (a float: comparing never allocates)
        self._p_lock = self._p + A_LOCK
        # t_sim, omega, sigma, sigma_R, omega_R, domega_R, r_hat_N, mean_motion (wire E_* - 4)
        self.staging = view("staging")
        self.meta = view("meta")
        self.meta[M_TX_SEQ] = time.time_ns() // 1000
        pfd = view("pfd")
        pfd[:4] = np.frombuffer(np.int32(self._ground_fd).tobytes(), np.uint8)
        pfd[4] = POLLIN
        pfd[8:12] = np.frombuffer(np.int32(self._fd).tobytes(), np.uint8)
        pfd[12] = POLLIN
        self._tx = view("tx")[:wire.TELEMETRY_SIZE]
        self._txf = self._tx.view(np.float64)
        self._key_id = keys.current.key_id
        self.sim_time_s = -1.0          # newest valid simulation time (-1: none yet)
        self.has_estimate = False
        self.fresh = 0.0             # valid estimates since take_fresh() (a float: counting never allocates)
        self.shutdown_requested = False
        self.stop_waiting = False        # set by the service on a stop signal: wait_for_time returns
        self.max_age_s = float(link_cfg.max_age_s)
        self._budget_ns = int(getattr(link_cfg, "poll_budget_s", 0.002) * 1e9)
        self.tx_flags = 0
        self._closed = False
        # compile / warm the kernels now, outside any cycle
        self.poll()

    # -- receive ------------------------------------------------------------------------
    def poll(self) -> int:
        """Drain pending datagrams without blocking; returns the number of valid estimates."""
        now = self._wall()
        if now >= self._prev_until:
            self._keys[2] = 0
        # the expected ground's own socket first, then a bounded number from everywhere else:
        # the work per poll is bounded (MAX_PER_POLL + MAX_OTHER_PER_POLL datagrams) and a flood
        # on the catch-all socket cannot delay the ground's packets
        got = _drain(self._ground_fd, self._p, self._nslots, self._n_allow, now, self.max_age_s, MAX_PER_POLL,
                     self._budget_ns)
        got += _drain(self._fd, self._p, self._nslots, self._n_allow, now, self.max_age_s, MAX_OTHER_PER_POLL,
                      self._budget_ns)
        if getif(self._p_lock, L_CHANGES) != self._lock_changes:      # rare: a ground (re)locked
            self._on_lock_change()
        ns = getif(self._p_smeta, SM_COUNT)
        if ns != self._sens_seen:                 # SENSORS packets: the on-board estimator's input
            self.fresh_sensors += ns - self._sens_seen
            self._sens_seen = ns
            self.has_estimate = True
            t = getf(self._p_sens, 0)
            if t > self.sim_time_s:
                self.sim_time_s = t
            if geti(self._p_smeta, SM_FLAGS) & wire.FLAG_SHUTDOWN:
                self.shutdown_requested = True
        if got:
            self.has_estimate = True
            # estimates not yet handed to link_in: in lockstep the clock's wait_for_time drains
            # the socket before link_in's own poll, so link_in counts these, not poll()'s result
            self.fresh += got
            t = getf(self._p_staging, 0)
            if t > self.sim_time_s:
                self.sim_time_s = t
            if geti(self._p_meta, M_FLAGS) & wire.FLAG_SHUTDOWN:
                self.shutdown_requested = True
        return got

    def set_release_after(self, seconds: float) -> None:
        """Wall time a locked ground must be silent before another may take its place."""
        self._lockf[1] = float(seconds)

    def _on_lock_change(self) -> None:
        """Rare event (outside the steady cycle): connect the ground socket to the new ground."""
        lk = self.lock
        self._lock_changes = float(lk[L_CHANGES])
        ip = socket.inet_ntoa(int(lk[L_IP]).to_bytes(4, "big"))
        peer = (ip, int(lk[L_PORT]))
        previous = self.ground_address
        self.ground_address = f"{ip}:{peer[1]}"
        if peer != self._ground_peer:
            try:
                self.ground_sock.connect(peer)
                self._ground_peer = peer
            except OSError:
                pass
        if self.log is not None:
            self.log.warning("ground_locked", ground=self.ground_address, previous=previous or None,
                             locks=int(lk[L_CHANGES]))

    def take_fresh_sensors(self) -> float:
        """Valid SENSORS packets received (by poll or wait_for_time) since the last call."""
        n = self.fresh_sensors
        self.fresh_sensors = 0.0
        return n

    def take_fresh(self) -> float:
        """Valid estimates received (by poll or wait_for_time) since the last call."""
        n = self.fresh
        self.fresh = 0.0
        return n

    def wait_for_time(self, t_s: float, timeout_s: float) -> float:
        """Block until a valid estimate with simulation time >= t_s arrived or timeout_s passed."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.poll()
            if self.sim_time_s >= t_s or self.shutdown_requested or self.stop_waiting:
                return self.sim_time_s
            rem = deadline - time.monotonic()
            if rem <= 0.0:
                return self.sim_time_s
            _wait_readable(self._p, rem)

    @property
    def sockets(self) -> tuple:
        """The receiving sockets (the ground's, the catch-all), e.g. for select() in tests."""
        return (self.ground_sock, self.rx_sock)

    # -- send ---------------------------------------------------------------------------
    @property
    def tx_buffer(self) -> tuple[np.ndarray, np.ndarray]:
        """(uint8, float64) views of the outgoing telemetry packet, to fill in place."""
        return self._tx, self._txf

    @property
    def tx_address(self) -> int:
        """Address of the outgoing telemetry packet (for pointer-taking kernels)."""
        return self._p_tx

    @property
    def attitude_buffer(self) -> tuple[np.ndarray, np.ndarray]:
        """(uint8, float64) views of the outgoing ATTITUDE report, to fill in place."""
        return self._txa, self._txaf

    def send_attitude(self, flags: int = 0) -> bool:
        """Seal and send the ATTITUDE report (the telemetry's sequence counter); True if sent."""
        return _seal_send(self._tx_fd, self._p, self._p_txa, wire.ATTITUDE_SIZE, wire.TYPE_ATTITUDE,
                          self._key_id, flags, self._wall())

    def send_telemetry(self, flags: int = 0) -> bool:
        """Seal (header, sequence, timestamp, tag) and send the telemetry buffer; True if sent."""
        return _seal_send(self._tx_fd, self._p, self._p_tx, wire.TELEMETRY_SIZE, wire.TYPE_TELEMETRY,
                          self._key_id, flags, self._wall())

    # -- reporting (outside the cycle) ---------------------------------------------------
    def counters(self) -> dict:
        d = {name: int(self.counts[i]) for i, name in enumerate(wire.REASON_NAMES)}
        d["rejected_total"] = int(self.counts[1:].sum())
        d["ground"] = self.ground_address
        d["tx_sent"] = int(self.meta[M_TX_SENT])
        d["tx_errors"] = int(self.meta[M_TX_ERRORS])
        return d

    def rejected_total(self) -> int:
        return int(self.counts[1:].sum())

    def discard_sends(self) -> None:
        """From now on every send fails (counted in ``tx_errors``) and nothing leaves: the
        warm-up's endpoint (:mod:`flightsw.warmup`)."""
        self._tx_fd = -1

    def warm(self) -> None:
        """Compile (or load) the receive-side kernels a quiet endpoint never reaches: the
        staging and meta reads of an arrived estimate, the lockstep wait (not blocking)."""
        getf(self._p_staging, 0)
        geti(self._p_meta, M_MODE)
        _wait_readable(self._p, 0.0)

    def close(self) -> None:
        if getattr(self, "_closed", False):
            return
        self._closed = True
        for s in (self.rx_sock, getattr(self, "ground_sock", None), self.tx_sock):
            if s is None:
                continue
            try:
                s.close()
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
