"""`flightsw wheels scan` as the first bench check: a CAN interface that is missing, not CAN, or
down is an operator error (exit 2) with a message naming the interface and the command that
brings it up; an emulated bus is announced as such. The real console script, as a subprocess."""
from __future__ import annotations

import json
import subprocess
import sys
import uuid
from pathlib import Path

import yaml

FLIGHTSW = str(Path(sys.executable).parent / "flightsw")


def scan(tmp_path, can: dict, *extra) -> subprocess.CompletedProcess:
    cfg = tmp_path / f"flightsw-{uuid.uuid4().hex[:6]}.yaml"
    cfg.write_text(yaml.safe_dump({"can": can, "logging": {"dir": str(tmp_path)}}))
    return subprocess.run([FLIGHTSW, "wheels", "scan", "--config", str(cfg), *extra], capture_output=True,
                          text=True, timeout=60)


def test_scan_missing_interface_exits_2_naming_it_and_the_bring_up_command(tmp_path):
    name = "rwcan" + uuid.uuid4().hex[:6]          # <= 15 characters, no such interface
    assert not Path("/sys/class/net", name).exists()
    r = scan(tmp_path, {"interface": "socketcan", "channel": name})
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert f"CAN interface {name!r} does not exist" in r.stderr
    assert f"systemctl start rwhil-can@{name}.service" in r.stderr
    assert f"ip link set {name} type can bitrate 1000000 restart-ms 100" in r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""


def test_scan_on_a_network_interface_that_is_not_can_exits_2(tmp_path):
    r = scan(tmp_path, {"interface": "socketcan", "channel": "lo"})
    assert r.returncode == 2 and "'lo' is not a CAN interface" in r.stderr, r.stderr


def test_scan_bring_up_command_uses_the_configured_bitrate(tmp_path):
    name = "rwcan" + uuid.uuid4().hex[:6]
    r = scan(tmp_path, {"interface": "socketcan", "channel": name, "bitrate": 500000})
    assert r.returncode == 2 and "bitrate 500000" in r.stderr


def test_scan_says_emulated_on_the_emulated_bus(tmp_path):
    r = scan(tmp_path, {"interface": "rwhil-emulated", "channel": "scan-" + uuid.uuid4().hex, "options": {"truth": "builtin"}})
    assert r.returncode == 0, r.stderr
    first = r.stdout.splitlines()[0]
    assert first.startswith("bus: emulated (built-in emulator") and "no real drives" in first
    # --json keeps stdout one JSON document; the bus line goes to stderr
    r = scan(tmp_path, {"interface": "rwhil-emulated", "channel": "scan-" + uuid.uuid4().hex, "options": {"truth": "builtin"}},
             "--json")
    assert r.returncode == 0 and "bus: emulated" in r.stderr
    assert [row["node"] for row in json.loads(r.stdout)] == [1, 2, 3, 4]


def test_scan_interface_and_channel_options_mean_real_drives():
    """`flightsw wheels scan --interface socketcan --channel X` (no config): the issue's first check."""
    name = "rwcan" + uuid.uuid4().hex[:6]
    r = subprocess.run([FLIGHTSW, "wheels", "scan", "--interface", "socketcan", "--channel", name],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and f"CAN interface {name!r} does not exist" in r.stderr, r.stderr
