"""Helpers of the link tests (tests/flightsw/link: flightsw/link; tests/flightsw/tasks/link: the link tasks): a
raw packet forger (struct + stdlib hmac, independent of the flight's numba code), a flight
endpoint / ground client pair on real loopback sockets, and the fixtures ``keyring`` and
``pair`` (each directory's conftest.py imports them)."""
from __future__ import annotations

import hmac
import struct
import time
from hashlib import sha256

import pytest

from flightsw.config import LinkConfig
from flightsw.link.auth import write_key_file
from flightsw.link import wire
from flightsw.link.udp import FlightEndpoint
from ground.link_client import FlightLink

EST_FMT = struct.Struct("<IHHIIQd" + "d" * 20 + "II")


def forge(secret: bytes, *, magic=wire.MAGIC, version=wire.VERSION, ptype=wire.TYPE_ESTIMATE,
          key_id=1, flags=0, seq=1, ts=None, t_sim=1.0, omega=(0.001, -0.002, 0.003),
          sigma=(0.1, 0.2, -0.3), sigma_r=(0.0, 0.0, 0.0), omega_r=(0.0, 0.0, 0.0),
          domega_r=(0.0, 0.0, 0.0), r_hat=(0.0, 0.0, 0.0), mean_motion=0.0, mode=0,
          tag_secret=None) -> bytes:
    """An ESTIMATE with every field chosen by the caller, tagged with stdlib hmac."""
    body = EST_FMT.pack(magic, version, ptype, key_id, flags, seq, time.time() if ts is None else ts,
                        t_sim, *omega, *sigma, *sigma_r, *omega_r, *domega_r, *r_hat, mean_motion,
                        mode, 0)
    assert len(body) == wire.ESTIMATE_SIZE - wire.TAG_SIZE
    return body + hmac.new(secret if tag_secret is None else tag_secret, body, sha256).digest()


class Pair:
    def __init__(self, ep: FlightEndpoint, gl: FlightLink, ring):
        self.ep, self.gl, self.ring = ep, gl, ring
        self.secret = ring.current.secret

    def send(self, data: bytes):
        self.gl.send_raw(data)

    def settle(self, expected_total: int, timeout_s: float = 5.0) -> dict:
        """Poll until the endpoint has counted expected_total datagrams (any reason)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.ep.poll()
            if int(self.ep.counts.sum()) >= expected_total:
                break
            time.sleep(0.001)
        return self.ep.counters()


def make_pair(ring, **link_kw) -> Pair:
    gl = FlightLink("127.0.0.1", 1, ring)      # flight port filled in below
    lc = LinkConfig(enabled=True, bind_port=0, ground_port=gl.port, **link_kw)
    ep = FlightEndpoint(lc, ring)
    gl.flight_addr = ("127.0.0.1", ep.port)
    return Pair(ep, gl, ring)


@pytest.fixture
def keyring(tmp_path):
    path = tmp_path / "link.key"
    ring = write_key_file(path, key_id=1)
    return path, ring


@pytest.fixture
def pair(keyring):
    p = make_pair(keyring[1])
    yield p
    p.ep.close()
    p.gl.close()


def link_tasks_rig(keyring):
    """link_in and link_out as the topology builds them, on a real endpoint, and a ground
    client pointed at it: (ground, ports, ctx, link_in, link_out). ``ctx.close_all()`` and
    ``ground.close()`` are the caller's."""
    from flightsw.config import FlightConfig
    from flightsw.tasks.link import build_link_in, build_link_out
    from flightsw.topology import BuildContext, Ports
    path, ring = keyring
    gl = FlightLink("127.0.0.1", 1, ring)
    cfg = FlightConfig(link=LinkConfig(enabled=True, bind_port=0, ground_port=gl.port, key_file=str(path)))
    ports = Ports(4)
    ctx = BuildContext(config=cfg, clock=None, log=None, system=ports.system)
    li, lo = build_link_in(cfg, ports, ctx), build_link_out(cfg, ports, ctx)
    gl.flight_addr = ("127.0.0.1", ctx.link.port)
    return gl, ports, ctx, li, lo
