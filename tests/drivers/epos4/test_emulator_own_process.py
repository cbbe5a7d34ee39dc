"""The drives in a process of their own, reached through python-can-remote's
``remote`` interface as the flight service reaches them (``can.interface: remote``):

- ``python -m ground.drives.epos4.emulator_cli --serve 127.0.0.1:0`` (the emulator is the bus
  server too): the driver brings every node up to Operation enabled and reads back the speed
  it commanded.
- the bus hub (``python -m ground.drives.epos4.bushub``) with the emulator as a client
  (``--interface remote``, the SIL topology): killing the drives process leaves the bus up and
  the driver reports the node lost (heartbeat silent for more than 2 periods).
"""
from __future__ import annotations

import subprocess
import sys
import time

import can
import numpy as np

from flightsw.clock import WallClock
from flightsw.drivers.epos4.cia402 import State
from flightsw.drivers.epos4.driver import Epos4Driver

HB_MS = 50


def _wait_for_line(stream, text, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = stream.readline().decode()
        if not line:
            return False
        if text in line:
            return True
    return False


def _run_enabled(bus, nodes, clock, target=50.0, cycles=150, give_up_s=120.0):
    """Bring the drives up, command ``target`` rad/s and cycle until every drive is enabled and
    measured at the target (at least ``cycles`` cycles; a loaded machine only takes longer:
    ``give_up_s`` bounds a hang, it is not the check)."""
    drv = Epos4Driver(bus, nodes, clock, cycle_period_s=0.02, heartbeat_producer_ms=HB_MS, bringup_timeout_s=10.0)
    drv.bring_up()
    drv.cmd[:] = target
    give_up = time.monotonic() + give_up_s
    k = 0
    while time.monotonic() < give_up:
        drv.cycle(clock.now())
        time.sleep(0.02)
        k += 1
        if k >= cycles and np.all(np.abs(drv.speed_rad_s - target) < 5.0) and np.all(drv.available):
            break
    assert all(drv.state[i] == int(State.OPERATION_ENABLED) for i in range(len(nodes))), drv.state
    assert np.all(drv.available)
    assert np.all(np.abs(drv.speed_rad_s - target) < 5.0), drv.speed_rad_s     # measured over the bus
    return drv


def _stop(*procs):
    for p in procs:
        if p is not None:
            if p.poll() is None:
                p.kill()
                p.wait()
            for f in (p.stdout, p.stderr):
                if f is not None:
                    f.close()


def test_emulator_serve_driver_reaches_operation_enabled():
    p = subprocess.Popen([sys.executable, "-m", "ground.drives.epos4.emulator_cli", "--serve", "127.0.0.1:0",
                          "--nodes", "1", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    bus = None
    try:
        url = p.stdout.readline().decode().strip()
        assert url.startswith("ws://127.0.0.1:"), url
        assert _wait_for_line(p.stderr, "emulating EPOS4")
        bus = can.Bus(interface="remote", channel=url)
        _run_enabled(bus, [1, 2], WallClock())
    finally:
        if bus is not None:
            bus.shutdown()
        _stop(p)


def test_drives_process_killed_on_the_hub_nodes_lost():
    hub = subprocess.Popen([sys.executable, "-m", "ground.drives.epos4.bushub"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    emu = None
    bus = None
    try:
        url = hub.stdout.readline().decode().strip()
        assert url.startswith("ws://127.0.0.1:"), url
        emu = subprocess.Popen([sys.executable, "-m", "ground.drives.epos4.emulator_cli", "--interface", "remote",
                                "--channel", url, "--nodes", "3"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        assert _wait_for_line(emu.stderr, "emulating EPOS4")
        bus = can.Bus(interface="remote", channel=url)
        clock = WallClock()
        drv = _run_enabled(bus, [3], clock)
        emu.kill()
        emu.wait(10.0)
        t_kill = clock.now()
        t_hb_last = float(drv.t_heartbeat_s[0])
        assert t_hb_last > t_kill - 1.0                            # heartbeats were coming in
        while clock.now() < t_kill + 10.0 and not drv.lost.all():
            drv.cycle(clock.now())
            time.sleep(0.02)
        assert drv.lost.all() and not drv.available.any()
        assert clock.now() - float(drv.t_heartbeat_s[0]) > 2 * HB_MS * 1e-3   # lost for heartbeat silence
        assert hub.poll() is None                                 # the bus (the cable) is still up
    finally:
        if bus is not None:
            bus.shutdown()
        _stop(emu, hub)
