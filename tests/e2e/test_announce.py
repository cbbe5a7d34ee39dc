"""An emulated bus is announced: the service's ``started`` event and its sd_notify STATUS say
EMULATED when the wheels run on the emulated drives (the CAN interface rwhil-emulated, the
built-in truth)."""
from __future__ import annotations

from .conftest import wait_for


def test_started_event_and_status_announce_emulated_hardware(flight_config, service, ground):
    g = ground(10.0)
    g.wait_sent(1)
    svc = service(flight_config())
    (started,) = svc.events_named("started")
    assert started["hardware"] == "EMULATED: emulated drives (builtin)"
    ready = [m for m in svc.notifications if "READY=1" in m]
    assert ready and "hardware=EMULATED" in ready[0]
    wait_for(lambda: [m for m in svc.notifications if "STATUS=" in m and "READY=1" not in m], 5.0,
             what="a STATUS update")
    assert all("hardware=EMULATED" in m for m in svc.notifications if "STATUS=" in m)
    assert svc.terminate() == 0
