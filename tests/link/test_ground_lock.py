"""One ground at a time, on real loopback sockets.

- an authenticated sender with sequence numbers ~1000 s ahead (of the clock in microseconds)
  must not lock out the real ground: rejected as ``ahead`` from the ground's own address (the
  replay window does not move) and as ``other_ground`` from anywhere else;
- a second ground with the same key (an operator mistake) does not take over silently: while
  the first one is live, every packet of the second is rejected as ``other_ground`` (its own
  counted reason) and the flight says so in its events;
- after the locked ground has been silent for the staleness time, another ground is taken
  (the recovery rule: a restarted ground gets back in), with a ``ground_locked`` event.
"""
from __future__ import annotations

import select
import time

import pytest

from flightsw.config import FlightConfig, LinkConfig
from flightsw.tasks.link import build_link_in, build_link_out
from flightsw.topology import BuildContext, Ports
from ground.link_client import FlightLink
from linkkit import forge


class EventLog:
    def __init__(self):
        self.events = []

    def warning(self, event, **kw):
        self.events.append((event, kw))

    info = warning

    def named(self, name):
        return [kw for e, kw in self.events if e == name]


@pytest.fixture
def rig(keyring):
    path, ring = keyring
    g1 = FlightLink("127.0.0.1", 1, ring)            # the ground the flight is configured for
    g2 = FlightLink("127.0.0.1", 1, ring)            # a second ground, same key, another port
    cfg = FlightConfig(link=LinkConfig(enabled=True, bind_port=0, ground_port=g1.port, key_file=str(path)))
    ports = Ports(4)
    log = EventLog()
    ctx = BuildContext(config=cfg, clock=None, log=log, system=ports.system)
    li = build_link_in(cfg, ports, ctx)
    build_link_out(cfg, ports, ctx)
    for g in (g1, g2):
        g.flight_addr = ("127.0.0.1", ctx.link.port)
    yield cfg, ports, li, ctx, g1, g2, log
    ctx.close_all()
    g1.close()
    g2.close()


def _drain(ep, li, t, expected_total):
    deadline = time.monotonic() + 2.0
    while int(ep.counts.sum()) < expected_total and time.monotonic() < deadline:
        select.select(ep.sockets, [], [], 0.05)
        li.step(t)
    li.step(t)


def test_sender_far_ahead_in_sequence_does_not_lock_out_the_ground(rig):
    cfg, ports, li, ctx, g1, g2, log = rig
    ep, T = ctx.link, cfg.scheduler.control_period_s
    secret = g1.keys.current.secret
    ahead = int((time.time() + 1000.0) * 1e6)        # ~1000 s of microseconds ahead
    total = 0
    for k in range(5):
        g1.send_estimate(k * T, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        g1.send_raw(forge(secret, seq=ahead + k, t_sim=k * T))       # from the ground's own address
        g2.send_raw(forge(secret, seq=ahead + 100 + k, t_sim=k * T))  # from another one
        total += 3
        _drain(ep, li, k * T, total)
    c = ep.counters()
    assert c["accepted"] == 5 and c["ahead"] == 5 and c["other_ground"] == 5, c
    # the real ground goes on being accepted: the window did not move
    for k in range(5, 10):
        g1.send_estimate(k * T, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        total += 1
        _drain(ep, li, k * T, total)
    c = ep.counters()
    assert c["accepted"] == 10 and c["old"] == 0 and c["replay"] == 0, c
    assert ports.estimate.valid and not ports.system.safe_mode


def test_second_ground_is_rejected_and_reported_then_takes_over_after_silence(rig):
    cfg, ports, li, ctx, g1, g2, log = rig
    ep, T = ctx.link, cfg.scheduler.control_period_s
    # while both grounds send, a descheduled test thread must not look like g1's silence
    ep.set_release_after(30.0)
    total = 0
    for k in range(10):
        g1.send_estimate(k * T, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        g2.send_estimate(100.0 + k * T, (0.1, 0.0, 0.0), (0.0, 0.0, 0.0))
        total += 2
        _drain(ep, li, k * T, total)
    c = ep.counters()
    assert c["accepted"] == 10 and c["other_ground"] == 10, c
    assert ep.ground_address == f"127.0.0.1:{g1.port}"
    assert ports.estimate.t_sample_s == pytest.approx(9 * T)          # g1's, never g2's
    assert list(ports.estimate.omega_BN_B) == [0.0, 0.0, 0.0]
    ctx.flush_recorders()                                              # once per second in the service
    (rep,) = log.named("other_ground_rejected")
    assert rep["other_ground"] == 10 and rep["locked_ground"] == f"127.0.0.1:{g1.port}"
    locks = log.named("ground_locked")
    assert len(locks) == 1 and locks[0]["ground"] == f"127.0.0.1:{g1.port}"

    # g1 falls silent for longer than the staleness time (wall clock): g2 may now take over
    release_s = cfg.link.stale_after_periods * T
    ep.set_release_after(release_s)
    time.sleep(release_s + 0.1)
    for k in range(3):
        g2.send_estimate(200.0 + k * T, (0.1, 0.0, 0.0), (0.0, 0.0, 0.0))
        total += 1
        _drain(ep, li, 10 * T + k * T, total)
    c = ep.counters()
    assert c["accepted"] == 13 and c["other_ground"] == 10, c
    assert ep.ground_address == f"127.0.0.1:{g2.port}"
    locks = log.named("ground_locked")
    assert len(locks) == 2 and locks[1]["previous"] == f"127.0.0.1:{g1.port}"
    # and now g1 is the other one
    g1.send_estimate(11 * T, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    total += 1
    _drain(ep, li, 11 * T, total)
    assert ep.counters()["other_ground"] == 11
