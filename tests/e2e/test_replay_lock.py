"""The replay window survives a change of ground lock, against a real ``flightsw run``.

The ground sends authenticated estimates from its configured port, the test keeps their bytes,
falls silent for longer than the link's staleness time (the lock may then change hands), and
re-sends every one of them from another source port. Each is a sequence number the flight has
already accepted: none may be accepted again, and the lock must stay on the real ground, whose
next packets are taken as before.
"""
from __future__ import annotations

import socket
import time

from flightsw.link import wire
from ground.link_client import FlightLink

N_GOOD = 20


def test_replay_after_silence_from_another_port_is_refused_and_the_lock_stays(flight_config, service,
                                                                               key_file, ports):
    # staleness 3 control periods of 0.1 s; stamps taken up to 5 s old, so every replay is
    # judged by its sequence number, not its age, even on a loaded machine
    cfg = flight_config(link={"max_age_s": 5.0})
    svc = service(cfg, tag="replay")
    gl = FlightLink("127.0.0.1", ports["flight"], key_file, bind_port=ports["ground"])
    captured = []
    for k in range(N_GOOD):
        est = wire.Estimate(k * 0.1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                            (0.0, 0.0, 0.0), 0, 0, (0.0, 0.0, 0.0), 0.0)
        seq = gl.seq
        gl.seq += 1
        raw = gl.encode(est, seq)
        captured.append(raw)
        gl.send_raw(raw)
        time.sleep(0.02)
    time.sleep(0.6)                           # silent for twice the staleness time (0.3 s)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))              # another source port (inside max_age_s of the stamps)
    for raw in captured:
        other.sendto(raw, ("127.0.0.1", ports["flight"]))
    other.close()
    time.sleep(0.3)
    for k in range(5):                        # the real ground again
        gl.send_estimate((N_GOOD + k) * 0.1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        time.sleep(0.02)
    time.sleep(0.5)
    assert svc.terminate() == 0
    gl.close()
    link = svc.final_summary()["link"]
    # every replayed datagram refused as a replay; the ground's 25 own packets all accepted
    assert link["replay"] == N_GOOD, link
    assert link["accepted"] == N_GOOD + 5, link
    assert link["other_ground"] == 0, link
    locks = svc.events_named("ground_locked")
    assert [e["ground"] for e in locks] == [f"127.0.0.1:{ports['ground']}"], locks
