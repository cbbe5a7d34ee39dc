"""The ground side of the link: send estimates to the flight service, receive its telemetry.

Uses the same wire format (:mod:`flightsw.link.wire`, struct codecs) and the stdlib
:mod:`hmac` for the tags - an implementation independent of the flight's numba HMAC, so
every SIL run cross-checks the two. Allocation does not matter here; correctness does:
every received packet is checked (size, magic, version, type, key id, MAC, replay window,
finite values) and rejections are counted by reason.

Sequence numbers start at the start time in microseconds since the Unix epoch, so a
restarted ground is not taken for a replay by a flight service that is still running.
"""
from __future__ import annotations

import hmac
import math
import select
import socket
import struct
import sys
import time
from hashlib import sha256
from pathlib import Path
from typing import Optional

import numpy as np

from flightsw.link import wire
from flightsw.link.auth import KeyRing, load_key_file


def _floats(v) -> tuple:
    """A vector as a tuple of Python floats (a float64 array's ``tolist``: no per-item numpy
    scalar; anything else through ``float``)."""
    if type(v) is np.ndarray and v.dtype == np.float64:
        return tuple(v.tolist())
    return tuple(map(float, v))


_BODY = wire.TELEMETRY_SIZE - wire.TAG_SIZE
# the per-wheel blocks whose first n values must be finite: speed, current, torque commanded,
# torque applied, theta_hat (the commands echoed back are not checked)
_CHECKED_BLOCKS = tuple(wire.TV_BLOCKS + wire.N_MAX * i for i in (0, 1, 2, 3, 6))


# SO_TIMESTAMPNS (= SCM_TIMESTAMPNS): Python's socket module does not name it; 35 on Linux
# (include/uapi/asm-generic/socket.h, x86_64 and aarch64 alike); elsewhere no stamps
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
_ANC_SIZE = socket.CMSG_SPACE(16)     # one struct timespec


def _arrival_s(ancdata) -> float:
    """The SCM_TIMESTAMPNS control message's time (s since the epoch), nan without one."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec + 1e-9 * nsec
    return math.nan


_TIMESPEC = struct.Struct("=qq")


class FlightLink:
    """UDP endpoint of the ground: ``send_estimate(...)``, ``receive(timeout_s)``."""

    def __init__(self, host: str, port: int, key: KeyRing | str | Path, *,
                 bind_host: str = "127.0.0.1", bind_port: int = 0, replay_window: int = 64,
                 wall=time.time):
        self.keys = key if isinstance(key, KeyRing) else load_key_file(key)
        self.flight_addr = (host, int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind_host, bind_port))
        self.port = self.sock.getsockname()[1]
        # the kernel's arrival time of each datagram (SO_TIMESTAMPNS, CLOCK_REALTIME): the
        # round trip a caller measures then does not include its own work before receive()
        self._stamped = False
        if _SO_TIMESTAMPNS is not None:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._stamped = True
            except OSError:
                pass
        self.received_at_s = math.nan   # wall time (time.time()) the last valid packet arrived
        self._wall = wall
        self.seq = time.time_ns() // 1000
        self._tx = bytearray(wire.ESTIMATE_SIZE)
        self._rx = bytearray(wire.MAX_DATAGRAM)
        self._highest = -1
        self._window: set[int] = set()
        self.replay_window = replay_window
        self.counts = {name: 0 for name in wire.REASON_NAMES}
        self.sent = 0
        self.last_sent_seq: Optional[int] = None
        self._tx_sensors = bytearray(wire.SENSORS_SIZE)
        self.last_attitude: Optional[wire.Attitude] = None   # the flight estimator's newest report
        self.attitude_received = 0

    def send_estimate(self, t_sim_s: float, omega_BN_B, sigma_BN, sigma_RN=(0.0, 0.0, 0.0),
                      omega_RN_R=(0.0, 0.0, 0.0), domega_RN_R=(0.0, 0.0, 0.0), mode: int = 0,
                      *, lockstep: bool = False, shutdown: bool = False,
                      r_hat_N=(0.0, 0.0, 0.0), mean_motion_rad_s: float = 0.0) -> int:
        """Send one ESTIMATE; returns its sequence number.

        r_hat_N (unit position in ECI) and mean_motion_rad_s feed the controller's
        gravity-gradient term; the defaults (zeros) say "not known" and leave it off."""
        flags = (wire.FLAG_LOCKSTEP if lockstep else 0) | (wire.FLAG_SHUTDOWN if shutdown else 0)
        est = wire.Estimate(float(t_sim_s), _floats(omega_BN_B), _floats(sigma_BN), _floats(sigma_RN),
                            _floats(omega_RN_R), _floats(domega_RN_R), int(mode), flags,
                            _floats(r_hat_N), float(mean_motion_rad_s))
        seq = self.seq
        self.seq += 1
        self.send_raw(self.encode(est, seq))
        self.last_sent_seq = seq
        return seq

    def send_sensors(self, s: wire.Sensors, *, lockstep: bool = False, shutdown: bool = False) -> int:
        """Send one SENSORS message (the on-board estimator's input); returns its sequence
        number (the same sequence as the estimates: one replay window at the flight)."""
        s.flags = (wire.FLAG_LOCKSTEP if lockstep else 0) | (wire.FLAG_SHUTDOWN if shutdown else 0)
        seq = self.seq
        self.seq += 1
        self.send_raw(self.encode_sensors(s, seq))
        self.last_sent_seq = seq
        return seq

    def encode_sensors(self, s: wire.Sensors, seq: int, timestamp_s: float | None = None,
                       key_id: int | None = None, secret: bytes | None = None) -> bytes:
        """The bytes of one SENSORS message (also used by tests to forge / replay packets)."""
        buf = self._tx_sensors
        wire.pack_sensors(buf, s, key_id=self.keys.current.key_id if key_id is None else key_id,
                          seq=seq, timestamp_s=self._wall() if timestamp_s is None else timestamp_s)
        body = memoryview(buf)[:wire.SENSORS_SIZE - wire.TAG_SIZE]
        tag = hmac.new(self.keys.current.secret if secret is None else secret, body, sha256).digest()
        return body.tobytes() + tag

    def _check_attitude(self, data: memoryview, now_s: float) -> int | wire.Attitude:
        """An ATTITUDE report: header, key, MAC, finite values, the replay window."""
        body = wire.ATTITUDE_SIZE - wire.TAG_SIZE
        h = wire.unpack_header(data)
        if h.magic != wire.MAGIC:
            return wire.R_BAD_MAGIC
        if h.version != wire.VERSION:
            return wire.R_BAD_VERSION
        secret = self.keys.verify_key(h.key_id, now_s)
        if secret is None:
            return wire.R_UNKNOWN_KEY
        if not hmac.compare_digest(hmac.new(secret, data[:body], sha256).digest(), data[body:]):
            return wire.R_BAD_MAC
        a = wire.unpack_attitude(data)
        if not all(map(math.isfinite, (a.t_sim_s, a.t_flight_s, *a.sigma_BN, *a.omega_BN_B))):
            return wire.R_NON_FINITE
        r = self._window_check(h.seq)
        return a if r == wire.OK else r

    def _window_check(self, seq: int) -> int:
        """The replay window over the flight's packets (telemetry and attitude reports share
        the sequence): OK (and the window moved), R_OLD or R_REPLAY."""
        if seq > self._highest:
            self._highest = seq
        elif seq <= self._highest - self.replay_window:
            return wire.R_OLD
        elif seq in self._window:
            return wire.R_REPLAY
        self._window.add(seq)
        if len(self._window) > 4 * self.replay_window:
            lo = self._highest - self.replay_window
            self._window = {s for s in self._window if s > lo}
        return wire.OK

    def encode(self, est: wire.Estimate, seq: int, timestamp_s: float | None = None,
               key_id: int | None = None, secret: bytes | None = None) -> bytes:
        """The bytes of one ESTIMATE (also used by tests to forge / replay packets)."""
        buf = self._tx
        wire.pack_estimate(buf, est, key_id=self.keys.current.key_id if key_id is None else key_id,
                           seq=seq, timestamp_s=self._wall() if timestamp_s is None else timestamp_s)
        body = memoryview(buf)[:wire.ESTIMATE_SIZE - wire.TAG_SIZE]
        tag = hmac.new(self.keys.current.secret if secret is None else secret, body, sha256).digest()
        return body.tobytes() + tag

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.flight_addr)
        self.sent += 1

    def _check(self, data: memoryview, now_s: float) -> int | wire.Telemetry:
        if len(data) != wire.TELEMETRY_SIZE:
            return wire.R_WRONG_SIZE
        v = wire.unpack_telemetry_values(data)          # header and payload, one unpack
        if v[0] != wire.MAGIC:
            return wire.R_BAD_MAGIC
        if v[1] != wire.VERSION:
            return wire.R_BAD_VERSION
        if v[2] != wire.TYPE_TELEMETRY:
            return wire.R_BAD_TYPE
        secret = self.keys.verify_key(v[3], now_s)
        if secret is None:
            return wire.R_UNKNOWN_KEY
        if not hmac.compare_digest(hmac.new(secret, data[:_BODY], sha256).digest(), data[_BODY:]):
            return wire.R_BAD_MAC
        # finite: the times, lambda_min, the residual and, for the packet's n wheels, speed,
        # current, commanded and applied torque, theta_hat
        n = min(int(v[wire.TV_N]), wire.N_MAX)
        isfinite = math.isfinite
        if not (isfinite(v[wire.TV_T_SIM]) and isfinite(v[wire.TV_T_FLIGHT])
                and all(map(isfinite, v[wire.TV_LAMBDA:wire.TV_RESIDUAL + 3]))):
            return wire.R_NON_FINITE
        for b in _CHECKED_BLOCKS:
            if not all(map(isfinite, v[b:b + n])):
                return wire.R_NON_FINITE
        t = wire.telemetry_from_values(v)
        r = self._window_check(t.header.seq)
        return t if r == wire.OK else r

    def receive(self, timeout_s: float = 1.0) -> Optional[wire.Telemetry]:
        """The next valid telemetry packet, or None after timeout_s (invalid ones counted)."""
        deadline = time.monotonic() + timeout_s
        while True:
            rem = deadline - time.monotonic()
            if rem < 0:
                return None
            r, _, _ = select.select([self.sock], [], [], rem)
            if not r:
                return None
            if self._stamped:
                n, anc, _flags, _addr = self.sock.recvmsg_into([self._rx], _ANC_SIZE)
                at = _arrival_s(anc)
            else:
                n, _addr = self.sock.recvfrom_into(self._rx)
                at = math.nan
            if n == wire.ATTITUDE_SIZE and n >= 8 and self._rx[6] == wire.TYPE_ATTITUDE and self._rx[7] == 0:
                a = self._check_attitude(memoryview(self._rx)[:n], self._wall())
                if isinstance(a, int):
                    self.counts[wire.REASON_NAMES[a]] += 1
                else:
                    self.attitude_received += 1
                    self.last_attitude = a
                continue
            out = self._check(memoryview(self._rx)[:n], self._wall())
            if isinstance(out, int):
                self.counts[wire.REASON_NAMES[out]] += 1
                continue
            self.counts["accepted"] += 1
            self.received_at_s = time.time() if math.isnan(at) else at
            return out

    def receive_for(self, t_sim_s: float, timeout_s: float = 1.0) -> Optional[wire.Telemetry]:
        """The first valid telemetry answering an estimate with simulation time >= t_sim_s."""
        deadline = time.monotonic() + timeout_s
        while True:
            rem = deadline - time.monotonic()
            if rem < 0:
                return None
            t = self.receive(rem)
            if t is None:
                return None
            if t.t_sim_s >= t_sim_s - 1e-9:
                return t

    def counters(self) -> dict:
        d = dict(self.counts)
        d["rejected_total"] = sum(v for k, v in self.counts.items() if k != "accepted")
        d["sent"] = self.sent
        return d

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
