"""Wire format and authentication: round trips, every rejection reason, keys, allocations."""
from __future__ import annotations

import hmac
import os
import struct
import time
from hashlib import sha256

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from flightsw.configschema import ConfigError
from flightsw.link import wire
from flightsw.link.auth import Key, KeyRing, load_key_file, write_key_file
from flightsw.link.udp import M_MODE, M_SEQ

from linkkit import forge, make_pair


@settings(max_examples=200, deadline=None)
@given(key=st.binary(min_size=16, max_size=130), data=st.binary(max_size=600))
def test_numba_hmac_matches_stdlib(key, data):
    assert wire.hmac_sha256_numba(key, data) == hmac.new(key, data, sha256).digest()


def test_layout_sizes_fit_one_datagram():
    assert wire.ESTIMATE_SIZE == struct.calcsize("<IHHIIQd" + "d" * 20 + "II") + 32
    assert wire.TELEMETRY_SIZE <= 1472        # one Ethernet frame, no IP fragmentation
    assert wire.TELEMETRY_SIZE % 8 == 0 and wire.ESTIMATE_SIZE % 8 == 0


def test_estimate_round_trip(pair):
    seq = pair.gl.send_estimate(12.5, (0.01, -0.02, 0.03), (0.1, -0.2, 0.3), (0.4, 0.0, -0.1),
                                (0.0, 1.1e-3, 0.0), (1e-6, 0.0, -2e-6), mode=1, lockstep=True,
                                r_hat_N=(0.6, 0.0, -0.8), mean_motion_rad_s=1.1e-3)
    c = pair.settle(1)
    assert c["accepted"] == 1 and c["rejected_total"] == 0
    s = pair.ep.staging
    assert s[0] == 12.5
    np.testing.assert_array_equal(s[1:4], [0.01, -0.02, 0.03])
    np.testing.assert_array_equal(s[4:7], [0.1, -0.2, 0.3])
    np.testing.assert_array_equal(s[7:10], [0.4, 0.0, -0.1])
    np.testing.assert_array_equal(s[10:13], [0.0, 1.1e-3, 0.0])
    np.testing.assert_array_equal(s[13:16], [1e-6, 0.0, -2e-6])
    np.testing.assert_array_equal(s[16:19], [0.6, 0.0, -0.8])
    assert s[19] == 1.1e-3
    assert pair.ep.meta[M_MODE] == 1
    assert pair.ep.meta[M_SEQ] == seq
    assert pair.ep.sim_time_s == 12.5
    # the struct decoder (ground side) reads the same bytes the same way
    raw = pair.gl.encode(wire.Estimate(3.0, (1, 2, 3), (0.1, 0.2, 0.3), (0, 0, 0), (0, 0, 0), (0, 0, 0), 2,
                                       wire.FLAG_SHUTDOWN), seq=77)
    h, e = wire.unpack_estimate(raw)
    assert (h.magic, h.version, h.ptype, h.seq, h.flags) == (wire.MAGIC, wire.VERSION, wire.TYPE_ESTIMATE,
                                                           77, wire.FLAG_SHUTDOWN)
    assert e.omega_BN_B == (1.0, 2.0, 3.0) and e.mode == 2
    assert e.r_hat_N == (0.0, 0.0, 0.0) and e.mean_motion_rad_s == 0.0
    raw = pair.gl.encode(wire.Estimate(3.0, (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), 5, 0,
                                       (0.0, 1.0, 0.0), 2e-3), seq=78)
    h, e = wire.unpack_estimate(raw)
    assert e.r_hat_N == (0.0, 1.0, 0.0) and e.mean_motion_rad_s == 2e-3 and e.mode == 5
    # the layout of the docstring: r_hat_N at byte 160, mean motion at 184, mode at 192
    assert struct.unpack_from("<3dd", raw, 160) == (0.0, 1.0, 0.0, 2e-3)
    assert struct.unpack_from("<I", raw, 192) == (5,)


def test_shutdown_flag_is_seen(pair):
    pair.gl.send_estimate(1.0, (0, 0, 0), (0, 0, 0), shutdown=True)
    pair.settle(1)
    assert pair.ep.shutdown_requested


def _reasons(pair, packets):
    for p in packets:
        pair.send(p)
    return pair.settle(len(packets))


@pytest.mark.parametrize("name, make", [
    ("wrong_size", lambda s, q: forge(s, seq=q)[:-1]),
    ("wrong_size", lambda s, q: forge(s, seq=q) + b"\0"),
    ("wrong_size", lambda s, q: b""),
    ("bad_magic", lambda s, q: forge(s, seq=q, magic=0x12345678)),
    ("bad_version", lambda s, q: forge(s, seq=q, version=1)),     # the previous version
    ("bad_version", lambda s, q: forge(s, seq=q, version=3)),
    ("bad_type", lambda s, q: forge(s, seq=q, ptype=wire.TYPE_TELEMETRY)),
    ("unknown_key", lambda s, q: forge(s, seq=q, key_id=99)),
    ("bad_mac", lambda s, q: forge(s, seq=q, tag_secret=os.urandom(32))),
    ("bad_mac", lambda s, q: forge(s, seq=q)[:-1] + bytes([forge(s, seq=q)[-1] ^ 1])),
    ("non_finite", lambda s, q: forge(s, seq=q, omega=(float("nan"), 0, 0))),
    ("non_finite", lambda s, q: forge(s, seq=q, domega_r=(0, float("inf"), 0))),
    ("non_finite", lambda s, q: forge(s, seq=q, ts=float("nan"))),
    ("out_of_range", lambda s, q: forge(s, seq=q, omega=(0, 20.0, 0))),
    ("out_of_range", lambda s, q: forge(s, seq=q, sigma=(1.0, 1.0, 0))),
    ("out_of_range", lambda s, q: forge(s, seq=q, t_sim=-1.0)),
    ("out_of_range", lambda s, q: forge(s, seq=q, mode=1000)),
    ("non_finite", lambda s, q: forge(s, seq=q, r_hat=(float("nan"), 0, 0))),
    ("non_finite", lambda s, q: forge(s, seq=q, mean_motion=float("inf"))),
    ("out_of_range", lambda s, q: forge(s, seq=q, r_hat=(0.5, 0.0, 0.0))),
    ("out_of_range", lambda s, q: forge(s, seq=q, r_hat=(1.0, 1e-2, 0.0))),
    ("out_of_range", lambda s, q: forge(s, seq=q, r_hat=(0.6, 0.8, 0.0), mean_motion=-1e-3)),
    ("out_of_range", lambda s, q: forge(s, seq=q, r_hat=(0.6, 0.8, 0.0), mean_motion=0.2)),
    ("stale", lambda s, q: forge(s, seq=q, ts=time.time() - 10.0)),
    ("stale", lambda s, q: forge(s, seq=q, ts=time.time() + 10.0)),
])
def test_each_rejection_reason_is_counted(pair, name, make):
    pkt = make(pair.secret, 10)
    c = _reasons(pair, [pkt])
    assert c[name] == 1, c
    assert c["accepted"] == 0 and c["rejected_total"] == 1
    # and the endpoint still accepts a good packet afterwards (state not poisoned)
    c = _reasons(pair, [forge(pair.secret, seq=11)])
    assert c["accepted"] == 1


def test_replay_and_old_sequence(pair):
    s = pair.secret
    c = _reasons(pair, [forge(s, seq=1000), forge(s, seq=1000)])
    assert c["accepted"] == 1 and c["replay"] == 1
    # reordered inside the window: accepted once each, then replayed
    c = _reasons(pair, [forge(s, seq=990), forge(s, seq=995), forge(s, seq=990)])
    assert c["accepted"] == 3 and c["replay"] == 2
    W = pair.ep.cfg.replay_window
    c = _reasons(pair, [forge(s, seq=1000 - W), forge(s, seq=1)])
    assert c["old"] == 2
    # a replay rejected by MAC must not move the window: forged seq far ahead, then normal
    c = _reasons(pair, [forge(s, seq=10 ** 12, tag_secret=b"x" * 32), forge(s, seq=1001)])
    assert c["bad_mac"] == 1 and c["accepted"] == 4


def test_source_allow_list(keyring):
    ring = keyring[1]
    p = make_pair(ring, allow_sources=("127.0.0.2",))
    q = make_pair(ring, allow_sources=("127.0.0.1",))
    r = make_pair(ring, allow_sources=("127.0.0.1:1",))
    try:
        for x in (p, q, r):
            x.send(forge(ring.current.secret, seq=5))
        assert p.settle(1)["source"] == 1
        assert q.settle(1)["accepted"] == 1
        assert r.settle(1)["source"] == 1       # right host, wrong port
        s = make_pair(ring, allow_sources=(f"127.0.0.1:{p.gl.port}",))
        s.gl.close()
        s.gl = p.gl
        p.gl.flight_addr = ("127.0.0.1", s.ep.port)
        p.gl.send_raw(forge(ring.current.secret, seq=6))
        assert s.settle(1)["accepted"] == 1
        s.ep.close()
    finally:
        for x in (p, q, r):
            x.ep.close()
            x.gl.close()


def test_bad_allow_list_entry_is_a_clear_error(keyring):
    with pytest.raises(ValueError, match=r"allow_sources\[0\]"):
        make_pair(keyring[1], allow_sources=("no.such.host.invalid",))


def test_key_rotation_previous_key_accepted_until_window_end(tmp_path):
    old = Key(1, os.urandom(32))
    ring = write_key_file(tmp_path / "k", key_id=2, previous=Key(1, old.secret, time.time() + 3600))
    loaded = load_key_file(tmp_path / "k")
    assert loaded.current.key_id == 2 and loaded.previous.key_id == 1
    p = make_pair(loaded)
    try:
        c = _reasons(p, [forge(ring.current.secret, key_id=2, seq=1), forge(old.secret, key_id=1, seq=2),
                         forge(old.secret, key_id=2, seq=3)])
        assert c["accepted"] == 2 and c["bad_mac"] == 1
    finally:
        p.ep.close(); p.gl.close()
    expired = KeyRing(ring.current, Key(1, old.secret, time.time() - 1.0))
    p = make_pair(expired)
    try:
        c = _reasons(p, [forge(old.secret, key_id=1, seq=1)])
        assert c["unknown_key"] == 1
    finally:
        p.ep.close(); p.gl.close()


def test_key_file_permissions_refused(tmp_path):
    path = tmp_path / "k"
    write_key_file(path)
    assert (path.stat().st_mode & 0o777) == 0o600
    load_key_file(path)
    for mode in (0o640, 0o604, 0o660, 0o602):
        os.chmod(path, mode)
        with pytest.raises(ConfigError, match="group/others"):
            load_key_file(path)
    with pytest.raises(FileExistsError):
        write_key_file(path)            # never overwrites a key


@pytest.mark.parametrize("text, match", [
    ("", "no 'current' key"),
    ("current 1 abcd\n", "too short"),
    ("current x " + "00" * 32 + "\n", "integer"),
    ("current 1 zz" + "00" * 31 + "\n", "hexadecimal"),
    ("current 1 " + "00" * 32 + "\ncurrent 2 " + "11" * 32 + "\n", "duplicate"),
    ("nonsense 1 " + "00" * 32 + "\n", "expected 'current' or 'previous'"),
    ("current 1 " + "00" * 32 + "\nprevious 1 " + "11" * 32 + "\n", "different key id"),
])
def test_malformed_key_file_names_the_line(tmp_path, text, match):
    path = tmp_path / "k"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, text.encode())
    os.close(fd)
    with pytest.raises(ConfigError, match=match) as ei:
        load_key_file(path)
    assert str(path) in str(ei.value)


def test_ground_rejects_forged_telemetry(pair):
    """The ground checks flight packets too (MAC, size, replay)."""
    import socket
    gl = pair.gl
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pair.ep.send_telemetry(0)
    t = gl.receive(2.0)
    assert t is not None
    good_seq = t.header.seq
    raw = bytearray(pair.ep.tx_buffer[0].tobytes())
    s.sendto(bytes(raw), ("127.0.0.1", gl.port))           # replay
    raw[-1] ^= 1
    s.sendto(bytes(raw), ("127.0.0.1", gl.port))           # bad MAC
    s.sendto(b"x" * 10, ("127.0.0.1", gl.port))            # wrong size
    assert gl.receive(0.3) is None
    c = gl.counters()
    assert (c["replay"], c["bad_mac"], c["wrong_size"]) == (1, 1, 1)
    pair.ep.send_telemetry(0)
    assert gl.receive(2.0).header.seq == good_seq + 1
    s.close()


def test_wait_for_time_blocks_until_sim_time(pair):
    import threading
    ep = pair.ep

    def ground():
        for i in range(1, 11):
            pair.gl.send_estimate(0.1 * i, (0, 0, 0), (0, 0, 0))
            time.sleep(0.01)
    th = threading.Thread(target=ground)
    th.start()
    t = ep.wait_for_time(0.5, 5.0)
    assert t >= 0.5 - 1e-12
    th.join()
    assert ep.wait_for_time(1.0, 1.0) >= 1.0 - 1e-12
    # nothing more will come: returns the newest known time, below the request
    assert ep.wait_for_time(5.0, 0.05) == pytest.approx(1.0)


@pytest.mark.parametrize("factory", ["decode_factory", "poll_factory", "seal_factory"])
def test_zero_allocations_per_packet(factory):
    from flightsw.bench.alloc import allocations_per_cycle
    r = allocations_per_cycle(f"tests.flightsw.link.alloc_targets:{factory}", n1=1000, n2=3000, warm=200)
    assert r["allocations_per_cycle"] == 0, r
