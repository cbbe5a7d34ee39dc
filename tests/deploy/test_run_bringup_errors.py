"""`flightsw run` whose hardware refuses to start: a CAN interface that does not exist, drives
that do not come up. Each is an operator error: exit 2 with a message naming the config, the
interface and what to do, one ``startup_failed`` event, no traceback, nothing started (it used
to be a traceback and exit 1). The real console script, as a subprocess."""
from __future__ import annotations

import json
import subprocess
import sys
import uuid
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
FLIGHTSW = str(Path(sys.executable).parent / "flightsw")


def run(tmp_path, can: dict, **wheels) -> tuple[subprocess.CompletedProcess, Path]:
    d = yaml.safe_load((ROOT / "config" / "flightsw.yaml").read_text())
    d["scheduler"].update({"cpu_affinity": [], "policy": "other", "mlockall": False, "warm_up": False,
                           "rate_groups": [{"name": "io", "divisor": 1, "offset": 0, "tasks": ["wheels"],
                                            "budget_s": 0.01}]})
    d["link"]["enabled"] = False
    d["logging"]["dir"] = str(tmp_path / "logs")
    d["can"].update(can)
    d["wheels"].update(wheels)
    cfg = tmp_path / f"flightsw-{uuid.uuid4().hex[:6]}.yaml"
    cfg.write_text(yaml.safe_dump(d, sort_keys=False))
    r = subprocess.run([FLIGHTSW, "run", "--config", str(cfg), "--duration", "1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    return r, cfg


def events(r) -> list[dict]:
    return [json.loads(ln) for ln in r.stdout.splitlines() if ln.strip()]


def test_missing_can_interface_is_exit_2_naming_it_and_the_bring_up_command(tmp_path):
    name = "rwcan" + uuid.uuid4().hex[:6]          # <= 15 characters, no such interface
    assert not Path("/sys/class/net", name).exists()
    r, cfg = run(tmp_path, {"interface": "socketcan", "channel": name})
    assert r.returncode == 2, (r.returncode, r.stderr[-3000:])
    assert "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith(f"error: {cfg}: can: CAN interface {name!r} does not exist"), r.stderr
    assert f"systemctl start rwhil-can@{name}.service" in r.stderr
    ev = events(r)
    assert [e["event"] for e in ev] == ["startup_failed"] and name in ev[0]["error"]


def test_drives_that_do_not_come_up_are_exit_2_naming_the_node(tmp_path):
    """A bus with nothing on it (virtual, no emulator): the first node's boot-up never comes."""
    r, cfg = run(tmp_path, {"interface": "virtual", "channel": "rwh7-" + uuid.uuid4().hex},
                 bringup_timeout_s=0.3)
    assert r.returncode == 2, (r.returncode, r.stderr[-3000:])
    assert "Traceback" not in r.stderr, r.stderr
    first = r.stderr.splitlines()[0]
    assert first.startswith(f"error: {cfg}: wheels: the drives did not come up (can.interface virtual"), first
    assert "node 1: no boot-up message (0x701) within 0.3 s" in first
    assert "not properly shut down" not in r.stderr, r.stderr      # the bus it opened is closed
    assert [e["event"] for e in events(r)] == ["startup_failed"]
