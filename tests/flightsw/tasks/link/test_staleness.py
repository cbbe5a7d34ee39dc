"""Staleness: link_in with a real socket puts the system in safe mode when estimates stop, and
leaves it after the configured number of valid packets."""
from __future__ import annotations

import select

import pytest

from flightsw.config import FlightConfig, LinkConfig
from flightsw.ports import SystemStatePayload
from flightsw.tasks.link import build_link_in, build_link_out
from flightsw.topology import BuildContext, Ports
from ground.link_client import FlightLink


class EventLog:
    def __init__(self):
        self.events = []

    def warning(self, event, **kw):
        self.events.append(("warning", event, kw))

    def info(self, event, **kw):
        self.events.append(("info", event, kw))

    def count(self, name):
        return sum(1 for _, e, _ in self.events if e == name)


@pytest.fixture
def rig(keyring):
    path, ring = keyring
    gl = FlightLink("127.0.0.1", 1, ring)
    cfg = FlightConfig(link=LinkConfig(enabled=True, bind_port=0, ground_port=gl.port, key_file=str(path),
                                       stale_after_periods=3.0, recover_after_packets=4))
    ports = Ports(4)
    log = EventLog()
    ctx = BuildContext(config=cfg, clock=None, log=log, system=ports.system)
    li = build_link_in(cfg, ports, ctx)
    build_link_out(cfg, ports, ctx)
    gl.flight_addr = ("127.0.0.1", ctx.link.port)

    def send(t):
        gl.send_estimate(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        assert select.select(ctx.link.sockets, [], [], 2.0)[0]
    yield cfg, ports, li, send, log
    ctx.close_all()
    gl.close()


def test_stale_estimate_enters_safe_mode_once_and_recovers(rig):
    cfg, ports, li, send, log = rig
    T = cfg.scheduler.control_period_s
    assert T == pytest.approx(cfg.scheduler.base_period_s * 2)      # the default control group
    stale_s = cfg.link.stale_after_periods * T
    sysst = ports.system
    k = 0
    for k in range(10):                      # healthy: one estimate per control period
        send(k * T)
        li.step(k * T)
        assert ports.estimate.valid and not sysst.safe_mode
    t_last = k * T
    entered_at = None
    for j in range(1, 30):                   # the ground goes quiet
        t = t_last + j * T
        li.step(t)
        if sysst.safe_mode and entered_at is None:
            entered_at = t
    assert entered_at is not None
    assert stale_s - 1e-9 <= entered_at - t_last <= stale_s + T + 1e-9   # within the configured time
    assert sysst.safe_reason == SystemStatePayload.REASON_STALE_ESTIMATE
    assert sysst.safe_entries == 1
    assert not ports.estimate.valid
    assert log.count("safe_mode_entered") == 1                # logged once, not per cycle
    # the ground returns: safe mode ends after recover_after_packets valid packets
    t0 = t_last + 30 * T
    for j in range(cfg.link.recover_after_packets):
        assert sysst.safe_mode, j
        send(t0 + j * T)
        li.step(t0 + j * T)
    assert not sysst.safe_mode and sysst.safe_reason == SystemStatePayload.REASON_NONE
    assert ports.estimate.valid
    assert log.count("safe_mode_left") == 1
    assert sysst.safe_entries == 1


def test_no_estimate_at_all_is_stale(rig):
    cfg, ports, li, send, log = rig
    T = cfg.scheduler.control_period_s
    for j in range(6):
        li.step(100.0 + j * T)
    assert ports.system.safe_mode and ports.system.safe_entries == 1


def test_other_safe_mode_reasons_are_not_cleared(rig):
    cfg, ports, li, send, log = rig
    T = cfg.scheduler.control_period_s
    ports.system.safe_mode = True
    ports.system.safe_reason = SystemStatePayload.REASON_TASK_EXCEPTION
    for j in range(10):
        send(j * T)
        li.step(j * T)
    assert ports.system.safe_mode
    assert ports.system.safe_reason == SystemStatePayload.REASON_TASK_EXCEPTION
    assert ports.system.safe_entries == 0


def test_invalid_packets_do_not_keep_the_link_alive(rig, keyring):
    """Forged estimates arriving on time are not 'valid estimates': safe mode still comes."""
    import os
    from linkkit import forge
    cfg, ports, li, send, log = rig
    T = cfg.scheduler.control_period_s
    ep = li.ep
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for j in range(10):
        s.sendto(forge(os.urandom(32), seq=j + 1), ("127.0.0.1", ep.port))
        select.select(ep.sockets, [], [], 2.0)
        li.step(j * T)
    s.close()
    assert ports.system.safe_mode
    assert ep.counters()["bad_mac"] == 10


def test_missing_key_file_is_a_config_error(tmp_path):
    from flightsw.configschema import ConfigError
    cfg = FlightConfig(link=LinkConfig(enabled=True, key_file=None))
    ports = Ports(4)
    ctx = BuildContext(config=cfg, clock=None, log=None, system=ports.system)
    with pytest.raises(ConfigError, match="link.key_file"):
        build_link_in(cfg, ports, ctx)
    cfg = FlightConfig(link=LinkConfig(enabled=True, key_file=str(tmp_path / "nope")))
    with pytest.raises(ConfigError, match="not found"):
        build_link_in(cfg, ports, ctx)


def test_rejections_reported_by_flush_and_counters_at_close(keyring):
    import os
    import socket
    from linkkit import forge
    path, ring = keyring
    cfg = FlightConfig(link=LinkConfig(enabled=True, bind_port=0, ground_port=9, key_file=str(path)))
    ports = Ports(4)
    log = EventLog()
    ctx = BuildContext(config=cfg, clock=None, log=log, system=ports.system)
    li, lo = build_link_in(cfg, ports, ctx), build_link_out(cfg, ports, ctx)
    assert lo in ctx.recorders
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for j in range(3):
        s.sendto(forge(os.urandom(32), seq=j + 1), ("127.0.0.1", ctx.link.port))
    s.close()
    for j in range(50):
        select.select(ctx.link.sockets, [], [], 0.2)
        li.step(0.1 * j)
        if ctx.link.rejected_total() == 3:
            break
    ctx.flush_recorders()
    ctx.flush_recorders()                       # nothing new: not reported again
    ev = [kw for lvl, e, kw in log.events if e == "link_rejected"]
    assert len(ev) == 1 and ev[0]["bad_mac"] == 3 and ev[0]["rejected_total"] == 3
    assert ctx.close_all() == []
    fin = [kw for lvl, e, kw in log.events if e == "link_counters"]
    assert len(fin) == 1 and fin[0]["bad_mac"] == 3
