"""One flight service per UDP port and per CAN bus (flightsw/instance.py), real processes.

- a second ``flightsw run`` on the same config exits 2 naming the port, and the first keeps
  running and keeps taking the ground's estimates (no ``stale_estimate`` safe mode);
- a port held by a socket that is not ours (``SO_REUSEPORT``, as a service of an older
  version or in another mount namespace would) is found by the bind probe: exit 2;
- two services on one CAN bus hub (``can.interface: remote``) with different link ports:
  the second exits 2 naming the bus.
"""
from __future__ import annotations

import socket
import subprocess
import sys
import time

from .conftest import REPO, wait_for, write_flight_config

FLIGHTSW = [sys.executable, "-m", "flightsw.cli", "run"]


def run_second(config):
    # (the timeout only bounds a hang; the service's warm-up comes after the claim)
    return subprocess.run(FLIGHTSW + ["--config", str(config)], cwd=REPO, capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)


def test_second_service_on_the_same_config_exits_2_naming_the_port_and_the_first_runs_on(
        flight_config, service, ground, ports):
    cfg = flight_config()
    first = service(cfg, tag="first")
    g = ground(rate_hz=20.0)
    g.wait_sent(20)

    def stale_entries():                     # (one at start, before the ground's first packet)
        return len([e for e in first.events_named("safe_mode_entered") if e.get("reason") == "stale_estimate"])
    stale_before = stale_entries()
    r = run_second(cfg)
    assert r.returncode == 2, r.stderr
    assert f"UDP port {ports['flight']}" in r.stderr and f"pid {first.pid}" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    n = len(g.sent())
    g.wait_sent(n + 20)                      # the ground goes on; the first service with it
    assert first.alive()
    assert first.terminate() == 0
    fin = first.final_summary()
    assert fin["link"]["accepted"] >= n + 10, fin["link"]
    assert stale_entries() == stale_before


def test_a_port_held_by_another_process_is_found_by_the_probe(flight_config, ports):
    cfg = flight_config()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    s.bind(("127.0.0.1", ports["flight"]))
    try:
        r = run_second(cfg)
    finally:
        s.close()
    assert r.returncode == 2, r.stderr
    assert f"UDP port {ports['flight']}" in r.stderr and "already in use" in r.stderr, r.stderr


def test_two_services_on_one_can_hub_the_second_exits_2_naming_the_bus(tmp_path, key_file, service, ports):
    from flightsw.netutil import free_udp_port
    hub = subprocess.Popen([sys.executable, "-m", "ground.drives.epos4.bushub", "--host", "127.0.0.1"],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    emu = None
    try:
        url = hub.stdout.readline().decode().strip()
        assert url.startswith("ws://"), url
        emu_err = tmp_path / "emulator.stderr.txt"
        with open(emu_err, "wb") as fe:
            emu = subprocess.Popen([sys.executable, "-m", "ground.drives.epos4.emulator_cli", "--interface", "remote",
                                    "--channel", url, "--nodes", "1", "2", "3", "4", "--clock", "wall"],
                                   cwd=REPO, stdout=subprocess.DEVNULL, stderr=fe, stdin=subprocess.DEVNULL)
        wait_for(lambda: "emulating EPOS4" in emu_err.read_text(errors="replace"), 120, what="the emulated drives")
        a = write_flight_config(tmp_path / "a.yaml", key_file, ports["flight"], ports["ground"], tmp_path / "la")
        b = write_flight_config(tmp_path / "b.yaml", key_file, free_udp_port(), free_udp_port(), tmp_path / "lb")
        for p in (a, b):                     # both on the hub's bus, no in-process emulator
            import yaml
            d = yaml.safe_load(p.read_text())
            d["can"] = {"interface": "remote", "channel": url, "options": {}}
            p.write_text(yaml.safe_dump(d, sort_keys=False))
        first = service(a, tag="first")
        r = run_second(b)
        assert r.returncode == 2, r.stderr
        assert "CAN bus remote" in r.stderr and url in r.stderr and f"pid {first.pid}" in r.stderr, r.stderr
        time.sleep(0.5)
        assert first.alive()
        assert first.terminate() == 0
    finally:
        for p in (emu, hub):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
