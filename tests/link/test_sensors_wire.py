"""The SENSORS uplink and the ATTITUDE report (flightsw/link/wire.py): a real flight endpoint
and ground client on loopback; packets forged with struct and stdlib hmac (independent of the
flight's numba code and of wire.pack_sensors).

- a good SENSORS packet is accepted and staged field for field, and counts as a fresh
  SENSORS packet (not as an estimate);
- malformed, forged, replayed and out-of-range packets are rejected by reason, as ESTIMATE's
  are, and do not poison the endpoint;
- SENSORS and ESTIMATE share one replay window (one sequence per sender);
- the ground refuses a forged ATTITUDE report and takes a good one.
"""
from __future__ import annotations

import hmac
import os
import struct
import time
from hashlib import sha256

import pytest

from flightsw.link import wire

# header, t_sim, gyro_t, gyro[3], mag_t, mag[3], sun_t, sun[3], gps_t, r[3], v[3], sigma_RN[3],
# omega_RN_R[3], domega_RN_R[3], mean motion, valid, mode: the layout of the wire docs
SENS_FMT = struct.Struct("<IHHIIQd" + "d" * 30 + "II")
R_LEO = (6.878e6, 0.0, 0.0)
V_LEO = (0.0, 7.6e3, 0.0)


def forge_sensors(secret: bytes, *, magic=wire.MAGIC, version=wire.VERSION, ptype=wire.TYPE_SENSORS,
                  key_id=1, flags=0, seq=1, ts=None, t_sim=10.0, gyro_t=10.0, gyro=(1e-3, -2e-3, 3e-3),
                  mag_t=10.0, mag=(0.6, 0.0, 0.8), sun_t=10.0, sun=(0.0, 1.0, 0.0), gps_t=10.0,
                  r=R_LEO, v=V_LEO, sigma_r=(0.0, 0.0, 0.1), omega_r=(0.0, 1e-3, 0.0),
                  domega_r=(0.0, 0.0, 0.0), mean_motion=1.1e-3, valid=0xF, mode=1, tag_secret=None) -> bytes:
    body = SENS_FMT.pack(magic, version, ptype, key_id, flags, seq, time.time() if ts is None else ts,
                         t_sim, gyro_t, *gyro, mag_t, *mag, sun_t, *sun, gps_t, *r, *v, *sigma_r,
                         *omega_r, *domega_r, mean_motion, valid, mode)
    assert len(body) == wire.SENSORS_SIZE - wire.TAG_SIZE == 280
    return body + hmac.new(secret if tag_secret is None else tag_secret, body, sha256).digest()


def _reasons(pair, packets):
    for p in packets:
        pair.send(p)
    return pair.settle(len(packets))


def test_sensors_accepted_and_staged_field_for_field(pair):
    s = pair.secret
    pkt = forge_sensors(s, seq=50, t_sim=12.5, gyro_t=12.5, gyro=(0.01, -0.02, 0.03), mag_t=12.0,
                        mag=(0.0, 0.6, -0.8), sun_t=12.0, sun=(1.0, 0.0, 0.0), gps_t=12.5,
                        r=(1e6, 2e6, 6.5e6), v=(-7e3, 1e3, 5e2), valid=wire.SV_GYRO | wire.SV_MAG | wire.SV_GPS,
                        mode=3)
    c = _reasons(pair, [pkt])
    assert c["accepted"] == 1 and c["rejected_total"] == 0, c
    ep = pair.ep
    st = ep.sensors_staging
    expect = [12.5, 12.5, 0.01, -0.02, 0.03, 12.0, 0.0, 0.6, -0.8, 12.0, 1.0, 0.0, 0.0, 12.5,
              1e6, 2e6, 6.5e6, -7e3, 1e3, 5e2, 0.0, 0.0, 0.1, 0.0, 1e-3, 0.0, 0.0, 0.0, 0.0, 1.1e-3]
    assert list(st) == expect
    from flightsw.link.udp import SM_MODE, SM_SEQ, SM_VALID
    assert int(ep.smeta[SM_SEQ]) == 50 and int(ep.smeta[SM_MODE]) == 3
    assert int(ep.smeta[SM_VALID]) == wire.SV_GYRO | wire.SV_MAG | wire.SV_GPS
    assert ep.take_fresh_sensors() == 1.0 and ep.take_fresh() == 0.0     # not an estimate
    assert ep.sim_time_s == 12.5


def test_ground_client_encoding_is_what_the_flight_reads(pair):
    """FlightLink.send_sensors (wire.pack_sensors) against the flight's staging."""
    m = wire.Sensors(3.0, 2.9, (1e-3, 2e-3, 3e-3), 2.5, (0.0, 0.0, 1.0), 2.5, (0.0, 1.0, 0.0), 3.0,
                     R_LEO, V_LEO, valid=wire.SV_ALL, mode=1)
    pair.gl.send_sensors(m)
    c = pair.settle(1)
    assert c["accepted"] == 1, c
    st = pair.ep.sensors_staging
    assert (st[0], st[1], st[5], st[9], st[13]) == (3.0, 2.9, 2.5, 2.5, 3.0)
    assert list(st[6:9]) == [0.0, 0.0, 1.0] and list(st[14:17]) == list(R_LEO)


def _bad(**kw):
    return lambda s, q: forge_sensors(s, seq=q, **kw)


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize("name, make", [
    ("wrong_size", lambda s, q: forge_sensors(s, seq=q)[:-1]),
    ("wrong_size", lambda s, q: forge_sensors(s, seq=q) + b"\0"),
    ("bad_magic", _bad(magic=0x12345678)),
    ("bad_version", _bad(version=1)),
    ("wrong_size", _bad(ptype=wire.TYPE_ESTIMATE)),      # SENSORS' size with ESTIMATE's type
    ("wrong_size", _bad(ptype=wire.TYPE_TELEMETRY)),
    ("unknown_key", _bad(key_id=99)),
    ("bad_mac", _bad(tag_secret=os.urandom(32))),
    ("bad_mac", lambda s, q: forge_sensors(s, seq=q)[:-1] + bytes([forge_sensors(s, seq=q)[-1] ^ 1])),
    ("non_finite", _bad(gyro=(NAN, 0.0, 0.0))),
    ("non_finite", _bad(mag=(0.0, INF, 0.0))),
    ("non_finite", _bad(r=(NAN, 0.0, 0.0))),
    ("non_finite", _bad(sun_t=NAN, valid=wire.SV_GYRO)),  # finite even when not valid
    ("non_finite", _bad(ts=NAN)),
    ("out_of_range", _bad(gyro=(0.0, 11.0, 0.0))),
    ("out_of_range", _bad(mag=(0.6, 0.0, 0.81))),          # not a unit vector
    ("out_of_range", _bad(sun=(0.0, 0.0, 0.0))),
    ("out_of_range", _bad(t_sim=-1.0)),
    ("out_of_range", _bad(gyro_t=-0.5)),
    ("out_of_range", _bad(mag_t=2e9)),
    ("out_of_range", _bad(r=(1e6, 0.0, 0.0))),             # inside the Earth
    ("out_of_range", _bad(v=(0.0, 3e4, 0.0))),
    ("out_of_range", _bad(sigma_r=(1.0, 1.0, 0.0))),
    ("out_of_range", _bad(omega_r=(0.0, 0.0, -20.0))),
    ("out_of_range", _bad(mean_motion=0.2)),
    ("out_of_range", _bad(valid=0x10)),
    ("out_of_range", _bad(mode=1000)),
    ("stale", _bad(ts=time.time() - 10.0)),
])
def test_each_rejection_reason_is_counted(pair, name, make):
    pkt = make(pair.secret, 10)
    c = _reasons(pair, [pkt])
    assert c[name] == 1, c
    assert c["accepted"] == 0 and c["rejected_total"] == 1
    assert pair.ep.take_fresh_sensors() == 0.0
    c = _reasons(pair, [forge_sensors(pair.secret, seq=11)])     # not poisoned
    assert c["accepted"] == 1


def test_eclipse_sample_accepted(pair):
    """A sensor with its valid bit clear (the sun sensor in eclipse) is not range-checked."""
    c = _reasons(pair, [forge_sensors(pair.secret, seq=20, sun=(0.0, 0.0, 0.0), sun_t=0.0,
                                      valid=wire.SV_GYRO | wire.SV_MAG | wire.SV_GPS)])
    assert c["accepted"] == 1 and c["rejected_total"] == 0, c


def test_replay_shared_with_estimates(pair):
    from tests.link.linkkit import forge
    s = pair.secret
    c = _reasons(pair, [forge_sensors(s, seq=1000), forge_sensors(s, seq=1000)])
    assert c["accepted"] == 1 and c["replay"] == 1
    c = _reasons(pair, [forge(s, seq=1000)])                      # an ESTIMATE with that sequence
    assert c["replay"] == 2
    W = pair.ep.cfg.replay_window
    c = _reasons(pair, [forge_sensors(s, seq=1000 - W)])
    assert c["old"] == 1
    c = _reasons(pair, [forge_sensors(s, seq=10 ** 12, tag_secret=b"x" * 32), forge_sensors(s, seq=1001)])
    assert c["bad_mac"] == 1 and c["accepted"] == 2


def test_ground_takes_a_good_attitude_report_and_refuses_a_forged_one(pair):
    a = wire.Attitude(wire.Header(0, 0, 0, 0, 0, 0, 0.0), 5.0, 5.0, (0.1, 0.2, 0.3), (1e-3, 0.0, 0.0),
                      (1e-4, 0.0, 0.0), (1e-4, 1e-4, 1e-4), 1.5, 2.5, 10, 1, 9, 0, 50, 0, 0, 0, 1, 30.0, 45.0, 1)
    buf = bytearray(wire.ATTITUDE_SIZE)
    wire.pack_attitude(buf, a, key_id=1, seq=7, timestamp_s=time.time())
    body = bytes(buf[:wire.ATTITUDE_SIZE - wire.TAG_SIZE])
    gl = pair.gl
    sock = __import__("socket").socket(__import__("socket").AF_INET, __import__("socket").SOCK_DGRAM)
    try:
        sock.sendto(body + hmac.new(b"y" * 32, body, sha256).digest(), ("127.0.0.1", gl.port))
        sock.sendto(body + hmac.new(pair.secret, body, sha256).digest(), ("127.0.0.1", gl.port))
        sock.sendto(body + hmac.new(pair.secret, body, sha256).digest(), ("127.0.0.1", gl.port))  # replay
        assert gl.receive(0.5) is None            # no telemetry; the reports were read on the way
    finally:
        sock.close()
    assert gl.counts["bad_mac"] == 1 and gl.counts["replay"] == 1
    assert gl.attitude_received == 1
    got = gl.last_attitude
    assert got.sigma_BN == (0.1, 0.2, 0.3) and got.mag_rejected == 1 and got.exec_max_us == 45.0
    assert got.state == 1
