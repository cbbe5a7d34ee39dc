"""The ground's receive path (ground/link_client.py: FlightLink.receive / _check) on a real
loopback socket: every TELEMETRY the flight could send is accepted and decoded to the values
sent, and every bad one is rejected and counted under its reason.

The packets come from a forger of this file (its own struct layout and stdlib hmac, written
from the wire format's table, not from flightsw/link/wire.py's codecs).
"""
from __future__ import annotations

import hmac
import math
import socket
import struct
import time
from hashlib import sha256

import numpy as np
import pytest

from flightsw.link import wire
from flightsw.link.auth import write_key_file
from ground.link_client import FlightLink

NAN, INF = float("nan"), float("inf")
# header; t_sim, t_flight, n, available mask, safe mode, safe reason; 7 blocks of 6 per-wheel
# values (speed, current, torque cmd, torque applied, velocity cmd, current cmd, theta_hat);
# lambda_min, residual (3), sigma_BR (3), exec last/max, latency p99; 5 counters; per wheel
# (6) the loss count and the last loss's cause (u8), a reserved u32
TLM = struct.Struct("<IHHIIQd" + "ddHHHH" + "d" * 42 + "d" + "ddd" + "ddd" + "ddd" + "IIQII" + "B" * 12 + "I")
BLOCKS = ("speed", "current", "torque_cmd", "torque_applied", "velocity_cmd", "current_cmd", "theta_hat")


def telemetry(secret: bytes, *, seq: int, magic=0x4B4C5752, version=None, ptype=None, key_id=1,
              n=4, t_sim=2.5, t_flight=2.5, lam=1e-3, residual=(1e-4, -2e-4, 3e-4),
              set_block=None, tag_secret=None, size=None) -> tuple[bytes, dict]:
    """One TELEMETRY packet and the per-wheel blocks it carries. set_block=(name, i, value)."""
    rng = np.random.default_rng(seq % 1000)
    blocks = {b: rng.normal(size=6) for b in BLOCKS}
    if set_block is not None:
        name, i, value = set_block
        blocks[name][i] = value
    vals = [magic, wire.VERSION if version is None else version,
            wire.TYPE_TELEMETRY if ptype is None else ptype, key_id, 0, seq, time.time(),
            t_sim, t_flight, n, (1 << n) - 1, 0, 0]
    for b in BLOCKS:
        vals += list(blocks[b])
    vals += [lam, *residual, 0.01, 0.02, 0.03, 12.0, 30.0, 50.0, 0, 0, seq - 1, 0, 0]
    vals += [0, 2, 0, 0, 0, 0] + [0, 1, 0, 0, 0, 0] + [0]     # wheel 2 lost twice, last by heartbeat
    body = TLM.pack(*vals)
    data = body + hmac.new(secret if tag_secret is None else tag_secret, body, sha256).digest()
    if size is not None:
        data = (data + bytes(size))[:size]
    return data, blocks


@pytest.fixture
def link(tmp_path):
    ring = write_key_file(tmp_path / "link.key")
    gl = FlightLink("127.0.0.1", 9, ring)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield gl, ring.current.secret, lambda data: tx.sendto(data, ("127.0.0.1", gl.port))
    tx.close()
    gl.close()


def test_magic_matches_the_wire_module():
    assert wire.MAGIC == 0x4B4C5752 and TLM.size == wire.TELEMETRY_SIZE - wire.TAG_SIZE


def test_a_good_packet_is_decoded_to_the_values_sent(link):
    gl, secret, send = link
    data, blocks = telemetry(secret, seq=1000, n=3, t_sim=7.5, t_flight=7.5, lam=0.25)
    send(data)
    t = gl.receive(2.0)
    assert t is not None and gl.counts["accepted"] == 1
    assert (t.header.seq, t.t_sim_s, t.t_flight_s, t.n, t.lambda_min) == (1000, 7.5, 7.5, 3, 0.25)
    assert t.available == (True, True, True)
    for got, name in ((t.speed_rad_s, "speed"), (t.current_A, "current"), (t.torque_cmd_Nm, "torque_cmd"),
                      (t.torque_applied_Nm, "torque_applied"), (t.velocity_cmd_rad_s, "velocity_cmd"),
                      (t.current_cmd_A, "current_cmd"), (t.theta_hat, "theta_hat")):
        assert isinstance(got, np.ndarray) and got.tolist() == blocks[name][:3].tolist(), name
    assert t.residual_Nm.tolist() == [1e-4, -2e-4, 3e-4]
    assert t.sigma_BR.tolist() == [0.01, 0.02, 0.03]
    assert (t.ctrl_exec_last_us, t.ctrl_exec_max_us, t.latency_p99_us, t.estimate_seq) == (12.0, 30.0, 50.0, 999)
    assert t.wheel_loss_count == (0, 2, 0) and t.wheel_loss_cause == (0, 1, 0)


BAD = [
    ("wrong_size", dict(size=wire.TELEMETRY_SIZE - 1)),
    ("wrong_size", dict(size=wire.TELEMETRY_SIZE + 8)),
    ("bad_magic", dict(magic=0x4B4C5753)),
    ("bad_version", dict(version=wire.VERSION + 1)),
    ("bad_type", dict(ptype=wire.TYPE_ESTIMATE)),
    ("unknown_key", dict(key_id=7)),
    ("bad_mac", dict(tag_secret=b"x" * 32)),
    ("non_finite", dict(t_sim=NAN)),
    ("non_finite", dict(t_flight=INF)),
    ("non_finite", dict(lam=NAN)),
    ("non_finite", dict(residual=(0.0, 0.0, -INF))),
] + [("non_finite", dict(set_block=(b, i, NAN), n=4)) for b in ("speed", "current", "torque_cmd",
                                                               "torque_applied", "theta_hat") for i in (0, 3)]


@pytest.mark.parametrize("reason,kw", BAD, ids=[f"{r}-{i}" for i, (r, _) in enumerate(BAD)])
def test_a_bad_packet_is_rejected_and_counted_under_its_reason(link, reason, kw):
    gl, secret, send = link
    data, _ = telemetry(secret, seq=2000, **kw)
    good, _ = telemetry(secret, seq=2001)
    send(data)
    send(good)
    t = gl.receive(2.0)
    assert t is not None and t.header.seq == 2001      # the bad one was skipped, the good one taken
    assert gl.counts[reason] == 1
    assert sum(gl.counts.values()) - gl.counts["accepted"] == 1


@pytest.mark.parametrize("block,i,n", [("speed", 4, 4), ("theta_hat", 5, 4), ("velocity_cmd", 0, 4),
                                       ("current_cmd", 2, 4)])
def test_values_the_ground_does_not_use_are_not_checked(link, block, i, n):
    """Beyond the packet's n wheels, and in the echoed commands, a NaN is not a reason."""
    gl, secret, send = link
    data, _ = telemetry(secret, seq=3000, n=n, set_block=(block, i, NAN))
    send(data)
    t = gl.receive(2.0)
    assert t is not None and gl.counts["accepted"] == 1
    if block in ("velocity_cmd", "current_cmd"):
        got = t.velocity_cmd_rad_s if block == "velocity_cmd" else t.current_cmd_A
        assert math.isnan(got[i])


def test_replayed_and_old_packets_are_counted(link):
    gl, secret, send = link
    for seq in (5000, 5001):
        send(telemetry(secret, seq=seq)[0])
        assert gl.receive(2.0).header.seq == seq
    send(telemetry(secret, seq=5001)[0])                       # the same again
    send(telemetry(secret, seq=5001 - gl.replay_window - 1)[0])  # below the window
    send(telemetry(secret, seq=5002)[0])
    assert gl.receive(2.0).header.seq == 5002
    assert gl.counts["replay"] == 1 and gl.counts["old"] == 1 and gl.counts["accepted"] == 3


def test_arrival_time_is_when_the_packet_came_not_when_it_was_read(link):
    """received_at_s is the kernel's arrival stamp: a packet read 0.2 s after it came still
    says when it came (the SIL round trip does not count the ground's work before receive)."""
    gl, secret, send = link
    data, _ = telemetry(secret, seq=2000)
    t_before = time.time()
    send(data)
    t_after = time.time()
    time.sleep(0.2)                              # the ground busy with its records
    assert gl.receive(2.0) is not None
    t_read = time.time()
    assert t_before - 1e-3 <= gl.received_at_s <= t_after + 1e-3
    assert t_read - gl.received_at_s >= 0.19
