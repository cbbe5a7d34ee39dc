"""Factories for flightsw.bench.alloc.allocations_per_cycle (each returns a zero-arg step)."""
from __future__ import annotations

import os
import secrets
import socket
import tempfile
import time

import numpy as np

from flightsw.config import FlightConfig, LinkConfig
from flightsw.link import wire
from flightsw.link.auth import Key, KeyRing, write_key_file
from flightsw.nbptr import carray

from flightsw.kernels import extern, kernel

from flightsw.link.udp import ARENA, A_KEYS, A_MID, A_REPLAY, A_RX, A_SLOTS, M_SIZE, M_TX_SEQ, FlightEndpoint, _seal_send


class _Sender:
    """An allocation-free ESTIMATE sender (numba seal + libc send), standing in for the ground."""

    def __init__(self, secret: bytes, key_id: int, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(("127.0.0.1", port))
        self.fd = self.sock.fileno()
        self.b = np.zeros(wire.ESTIMATE_SIZE, np.uint8)
        self.f = self.b.view(np.float64)
        self.f[wire.E_T_SIM] = 1.0
        self.f[wire.E_OMEGA:wire.E_OMEGA + 3] = (0.001, 0.002, 0.003)
        self.f[wire.E_SIGMA:wire.E_SIGMA + 3] = (0.1, 0.2, 0.3)
        # the sealing kernel reads midstates, MAC scratch and sequence from an endpoint arena
        self.arena = ARENA.allocate(W=1)
        ARENA.view(self.arena, "mid", W=1)[0] = wire.key_midstates(secret)
        self.key_id = key_id
        self.mac = wire.MacScratch(ARENA.view(self.arena, "mac", W=1))
        ARENA.view(self.arena, "meta", W=1)[M_TX_SEQ] = 1000
        self.p, self.pb = self.arena.ctypes.data, self.b.ctypes.data

    def send(self):
        _seal_send(self.fd, self.p, self.pb, wire.ESTIMATE_SIZE, wire.TYPE_ESTIMATE, self.key_id,
                   0, time.time())


def _ring():
    return KeyRing(Key(7, secrets.token_bytes(32)))


def _endpoint(ring, allow=()):
    sink = _Sink()
    lc = LinkConfig(enabled=True, bind_port=0, ground_port=sink.port,
                    allow_sources=tuple(allow))
    ep = FlightEndpoint(lc, ring)
    ep._sink = sink
    return ep


def decode_factory():
    """One ESTIMATE validated in place: header, HMAC, finite/range, age, replay window.

    The step seals a fresh packet (new sequence number) into the endpoint's receive buffer
    with the numba sealer, then validates it; both are allocation-free.
    """
    ring = _ring()
    ep = _endpoint(ring)
    mac = wire.MacScratch()
    p_rx = ep._p + A_RX
    p_keys, p_mid, p_replay, p_slots = ep._p + A_KEYS, ep._p + A_MID, ep._p + A_REPLAY, ep._p + A_SLOTS
    nslots = ep._nslots
    p_mac = ep._mac.addr
    ep._rx[:wire.ESTIMATE_SIZE] = 0
    ep._rx.view(np.float64)[wire.E_T_SIM] = 1.0
    seq = np.zeros(1, np.int64)
    seq[0] = 1000
    p_seq = seq.ctypes.data

    def step():
        _reseal(p_rx, p_seq, time.time(), p_mid, mac.addr)
        r = wire.check_estimate_at(p_rx, wire.ESTIMATE_SIZE, p_keys, p_mid, p_replay, p_slots, nslots,
                                   time.time(), 1.0, p_mac)
        if r != wire.OK:
            raise RuntimeError(f"rejected: {wire.REASON_NAMES[r]}")
    # compile both kernels first: on a cold numba cache the first check would otherwise run
    # seconds after the seal and find the packet (honestly) stale
    _reseal(p_rx, p_seq, time.time(), p_mid, mac.addr)
    wire.check_estimate_at(p_rx, wire.ESTIMATE_SIZE, p_keys, p_mid, p_replay, p_slots, nslots,
                           time.time(), 1.0, p_mac)
    step.keep_alive = (ep, mac, seq)      # the addresses above point into these
    return step


_c_recv = extern("recv", "intp", "int32", "uintp", "uintp", "int32")


@kernel
def _sink_recv(fd, p, n, expect):
    return _c_recv(fd, p, n, 0) == expect


class _Sink:
    """The ground's receiving socket, drained without allocation."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.fd = self.sock.fileno()
        self.buf = np.zeros(4096, np.uint8)
        self.p = self.buf.ctypes.data

    def recv(self):
        return _sink_recv(self.fd, self.p, 4096, wire.TELEMETRY_SIZE)


@kernel
def _reseal(p_rx, p_seq, ts, p_mid, p_mac):
    """The sender's side of decode_factory: next sequence number, sealed with key id 7 (the
    wire constants are compiled in: numba's cache follows this file's mtime, not wire.py's)."""
    a = carray(wire.p_i64(p_seq), 1)
    a[0] += 1
    wire.seal_at(p_rx, wire.ESTIMATE_SIZE, wire.TYPE_ESTIMATE, 7, 0, a[0], ts, p_mid, p_mac)


def poll_factory():
    """A real datagram over loopback, received with recvfrom into the preallocated buffer."""
    ring = _ring()
    ep = _endpoint(ring, allow=("127.0.0.1",))
    snd = _Sender(ring.current.secret, ring.current.key_id, ep.port)

    def step():
        snd.send()
        if ep.poll() != 1:
            raise RuntimeError(f"not accepted: {ep.counters()}")
    step.keep_alive = (ep, snd)
    return step


def seal_factory():
    """The flight's telemetry packet sealed (HMAC) and sent."""
    ring = _ring()
    ep = _endpoint(ring)

    def step():
        ep.send_telemetry(0)
        if not ep._sink.recv():
            raise RuntimeError('telemetry not received')
    return step


def tasks_factory():
    """link_in.step + link_out.step with the topology's Ports, a real socket pair."""
    from flightsw.tasks.link import build_link_in, build_link_out
    from flightsw.topology import BuildContext, Ports
    d = tempfile.mkdtemp()
    kf = os.path.join(d, "key")
    ring = write_key_file(kf)
    sink = _Sink()
    cfg = FlightConfig(link=LinkConfig(enabled=True, bind_port=0, ground_port=sink.port,
                                       key_file=kf))
    ports = Ports(4)
    ctx = BuildContext(config=cfg, clock=None, log=None, system=ports.system)
    li = build_link_in(cfg, ports, ctx)
    lo = build_link_out(cfg, ports, ctx)
    snd = _Sender(ring.current.secret, ring.current.key_id, ctx.link.port)
    clock = [0.0]

    def step():
        snd.send()
        clock[0] += 0.1
        li.step(clock[0])
        lo.step(clock[0])
        if not sink.recv():
            raise RuntimeError('telemetry not received')
        if not ports.estimate.valid:
            raise RuntimeError("estimate not valid")
    return step


def hashlib_copy_factory():
    """For comparison: the stdlib route, HMAC from precomputed inner/outer sha256 objects."""
    import hashlib
    import hmac as _hmac
    key = secrets.token_bytes(32)
    kp = key.ljust(64, b"\0")
    inner = hashlib.sha256(bytes(b ^ 0x36 for b in kp))
    outer = hashlib.sha256(bytes(b ^ 0x5C for b in kp))
    pkt = bytearray(wire.ESTIMATE_SIZE)
    mv = memoryview(pkt)
    body, tag = mv[:wire.ESTIMATE_SIZE - 32], mv[wire.ESTIMATE_SIZE - 32:]
    tag[:] = _hmac.new(key, body, hashlib.sha256).digest()

    def step():
        i = inner.copy()
        i.update(body)
        o = outer.copy()
        o.update(i.digest())
        if not _hmac.compare_digest(o.digest(), tag):
            raise RuntimeError("mismatch")
    return step


def hmac_new_factory():
    """For comparison: hmac.new per packet."""
    import hashlib
    import hmac as _hmac
    key = secrets.token_bytes(32)
    pkt = bytearray(wire.ESTIMATE_SIZE)
    mv = memoryview(pkt)
    body, tag = mv[:wire.ESTIMATE_SIZE - 32], mv[wire.ESTIMATE_SIZE - 32:]
    tag[:] = _hmac.new(key, body, hashlib.sha256).digest()

    def step():
        if not _hmac.compare_digest(_hmac.new(key, body, hashlib.sha256).digest(), tag):
            raise RuntimeError("mismatch")
    return step
