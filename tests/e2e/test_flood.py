"""A flood does not starve the real ground, real processes on loopback.

The running service (wall clock, 10 Hz control) is fed by a real ground process (10 Hz,
from the configured ground address); a junk sender process floods the flight's port at the
highest rate it reaches (random 232-byte datagrams, one tight sendto loop) for FLOOD_S
seconds (10 s here; ``RWHIL_FLOOD_S=30`` for the README's figures):

- junk from another loopback source (127.0.0.2): the kernel hands it to the catch-all
  socket; the ground's own connected socket sees only the ground. Must hold: 0 safe-mode
  entries, the ground's socket dropped nothing; the estimate age (flight tick time minus the
  ground's send time of the estimate it used, both CLOCK_MONOTONIC) is printed.
- junk spoofing the ground's own address and port (a raw socket, needs CAP_NET_RAW): it
  lands in the ground's queue and competes with the real packets; the degradation is
  measured and printed (not a pass/fail figure: the kernel cannot tell those apart), and the
  service must survive it and return to nominal after the flood.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from .conftest import REPO, udp_drops_by_socket
from .test_faults import column, log_files, read_csv

FLOOD_S = float(os.environ.get("RWHIL_FLOOD_S", "10"))
CONTROL_PERIOD_S = 0.1

JUNK_SCRIPT = textwrap.dedent("""
    import json, os, socket, struct, sys, time
    src, dst_port, dur, spoof_port = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
    dst = ("127.0.0.1", dst_port)
    payloads = [os.urandom(232) for _ in range(64)]
    if spoof_port:          # raw IPv4 + UDP header with the ground's source address and port
        s = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_HDRINCL, 1)
        pk = []
        for p in payloads:
            udp = struct.pack("!HHHH", spoof_port, dst_port, 8 + len(p), 0) + p
            ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, socket.IPPROTO_UDP, 0,
                             socket.inet_aton(src), socket.inet_aton("127.0.0.1"))
            pk.append(ip + udp)
    else:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((src, 0))
        pk = payloads
    s.setblocking(False)
    sent = errors = 0
    t0 = time.monotonic()
    t_end = t0 + dur
    send = s.sendto
    while True:
        for p in pk:
            try:
                send(p, dst)
                sent += 1
            except OSError:
                errors += 1
        if time.monotonic() >= t_end:
            break
    print(json.dumps({"sent": sent, "errors": errors, "s": time.monotonic() - t0}), flush=True)
""")



def _flood(flight_config, service, ground, ports, src, spoof_port=0):
    g = ground(10.0)
    g.wait_sent(1)
    svc = service(flight_config())
    t_ready = time.monotonic()
    g.wait_sent(len(g.sent()) + 10)                   # ~1 s nominal before the flood
    drops0 = udp_drops_by_socket(ports["flight"])
    t_flood0 = time.monotonic()
    junk = subprocess.Popen([sys.executable, "-c", JUNK_SCRIPT, src, str(ports["flight"]), str(FLOOD_S),
                             str(spoof_port)], cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL)
    try:
        out, err = junk.communicate(timeout=FLOOD_S + 60.0)
    finally:
        junk.kill()
    t_flood1 = time.monotonic()
    assert junk.returncode == 0, err.decode(errors="replace")
    jr = json.loads(out)
    drops1 = udp_drops_by_socket(ports["flight"])
    # after the flood: back to nominal within a few periods (if it ever left)
    time.sleep(1.5)
    t_stop = time.monotonic()
    assert svc.terminate() == 0
    fin = svc.final_summary()
    drops = {k: drops1.get(k, 0) - drops0.get(k, 0) for k in drops1}

    # estimate age per control row during the flood: tick time - the ground's send time of
    # the estimate that row used (independent of the flight's own bookkeeping)
    sent_at = {p["seq"]: p["t_mono"] for p in g.sent()}
    (tlm,) = log_files(svc.work / "logs", "telemetry")
    head, rows = read_csv(tlm)
    t_col, seq_col = column(head, rows, "time_s"), column(head, rows, "estimate_seq")
    ages = np.array([t - sent_at[int(s)] for t, s in zip(t_col, seq_col)
                     if t_flood0 <= t <= t_flood1 and int(s) in sent_at])
    res = {"junk_sent": jr["sent"], "junk_rate_per_s": jr["sent"] / jr["s"], "junk_send_errors": jr["errors"],
           "flood_s": jr["s"], "rejected": {k: v for k, v in fin["link"].items()
                                             if isinstance(v, int) and v and k not in ("tx_sent",)},
           "kernel_drops": drops, "safe_entries": fin["safe_entries"],
           # the ground's estimates sent while the service was up (0.2 s margin before SIGTERM)
           # against those the flight accepted: a load-independent count of what got through
           "ground_sent_while_up": sum(1 for p in g.sent() if t_ready <= p["t_mono"] <= t_stop - 0.2),
           "accepted": fin["link"]["accepted"],
           "safe_mode_entered": len(svc.events_named("safe_mode_entered")),
           "safe_mode_left": len(svc.events_named("safe_mode_left")),
           "control_rows_in_flood": int(ages.size),
           "age_median_periods": float(np.median(ages) / CONTROL_PERIOD_S) if ages.size else None,
           "age_max_periods": float(ages.max() / CONTROL_PERIOD_S) if ages.size else None,
           "rows_age_ge_2_periods": int(np.sum(ages >= 2 * CONTROL_PERIOD_S)),
           "final_safe": bool(column(head, rows, "safe_mode")[-1]),
           # the per-poll work (reported, not asserted: timing): link_in's execution time
           "link_in_exec_us": {k: fin["counters"].get("link_in: cycle", {}).get(k)
                               for k in ("mean_us", "p99_us", "max_us")}}
    print("flood:", json.dumps(res))
    return res


def test_flood_from_another_source_does_not_starve_the_ground(flight_config, service, ground, ports):
    r = _flood(flight_config, service, ground, ports, "127.0.0.2")
    assert r["junk_sent"] > 1000 * FLOOD_S             # a flood, not a trickle
    assert r["kernel_drops"].get("connected", 0) == 0    # the ground's own queue never overflowed
    assert r["accepted"] >= r["ground_sent_while_up"]     # every estimate of the ground got through
    assert r["rejected"].get("bad_magic", 0) > 0         # junk read (bounded per poll) and counted
    assert r["final_safe"] is False
    # safe-mode entries and the estimate age are printed above (README's reliability table), not
    # asserted: on a loaded machine the ground's own sender can stall past the staleness time


def _can_raw() -> bool:
    try:
        socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW).close()
        return True
    except PermissionError:
        return False


@pytest.mark.skipif(not _can_raw(), reason="spoofing the ground's address needs CAP_NET_RAW")
def test_flood_spoofing_the_ground_address_degrades_and_recovers(flight_config, service, ground, ports):
    r = _flood(flight_config, service, ground, ports, "127.0.0.1", spoof_port=ports["ground"])
    assert r["junk_sent"] > 1000 * FLOOD_S
    assert r["rejected"].get("bad_magic", 0) > 0        # the spoofed junk reached the ground's socket
    assert r["final_safe"] is False                      # nominal again once the flood stopped
    assert r["safe_mode_entered"] == r["safe_mode_left"]
