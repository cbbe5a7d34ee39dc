"""`flightsw run` as a real subprocess: signals, telemetry datagram, safe mode, start-up errors."""
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from flightsw import topology
from flightsw.telemetry import decode

ROOT = Path(__file__).resolve().parents[2]


def _cfg(tmp_path, port=0, tasks=("idle",), testing=None, **sched):
    cfg = yaml.safe_load((ROOT / "config" / "test-empty.yaml").read_text())
    cfg["scheduler"]["rate_groups"][0]["tasks"] = list(tasks)
    cfg["scheduler"].update(sched)
    if testing:
        cfg["scheduler"]["testing"] = testing
    cfg["telemetry"]["port"] = port
    cfg["telemetry"]["period_s"] = 0.3
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def _udp():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s, s.getsockname()[1]


def _start(cfg, *extra):
    return subprocess.Popen([sys.executable, "-m", "flightsw.cli", "run", "--config", str(cfg), *extra], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _events(out):
    return [json.loads(ln) for ln in out.splitlines() if ln.strip()]   # every stdout line is JSON


def _first_datagram(sock, timeout_s=30.0):
    sock.settimeout(timeout_s)
    return decode(sock.recv(65536))


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_at_tick_boundary_safe_state_final_summary(tmp_path, sig):
    sock, port = _udp()
    proc = _start(_cfg(tmp_path, port=port))
    try:
        msg = _first_datagram(sock)
        assert msg["pid"] == proc.pid and msg["mode"] == "nominal" and msg["ticks"] > 0
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    ev = _events(out)
    names = [e["event"] for e in ev]
    assert names[0] == "started"
    stopped = [e for e in ev if e["event"] == "stopped"]
    assert len(stopped) == 1 and stopped[0]["signal"] == sig.name
    safe = [e for e in ev if e["event"] == "safe_state"]
    assert safe and "idle" in safe[0]["tasks"]
    final = [e for e in ev if e["event"] == "timing_summary" and e.get("final")]
    assert len(final) == 1
    f = final[0]
    assert f["ticks"] == stopped[0]["ticks"] > 0
    assert f["counters"]["fast: cycle"]["count"] == f["ticks"]   # stopped after whole ticks
    assert f["counters"]["idle: cycle"]["count"] == f["ticks"]
    assert f["safe_entries"] == 0                        # shutdown is not a fault entry
    assert "fast: latency" in err                        # one-line summaries on stderr


def test_telemetry_datagram_schema_and_cumulative_counters(tmp_path):
    sock, port = _udp()
    proc = _start(_cfg(tmp_path, port=port), "--duration", "1.5")
    try:
        sock.settimeout(30)
        msgs = []
        while True:
            m = decode(sock.recv(65536))
            msgs.append(m)
            if m.get("final"):
                break
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert len(msgs) >= 3
    for m in msgs:
        for k in ("type", "version", "pid", "t_wall", "t_sim_s", "mode", "ticks", "missed_ticks",
                  "safe_entries", "task_exceptions", "counters"):
            assert k in m
        assert set(m["counters"]) == {"tick: interval", "fast: latency", "fast: cycle", "idle: cycle"}
        kinds = {n: c["kind"] for n, c in m["counters"].items()}
        assert kinds == {"tick: interval": "interval", "fast: latency": "latency", "fast: cycle": "elapsed",
                         "idle: cycle": "elapsed"}
        for c in m["counters"].values():
            assert c["min_us"] <= c["mean_us"] <= c["max_us"] and c["p99_us"] <= c["max_us"]
    ticks = [m["ticks"] for m in msgs]
    assert ticks == sorted(ticks) and ticks[-1] > ticks[0]
    # 1.5 s at 100 Hz: every due tick is either run or counted as missed
    assert 140 <= msgs[-1]["ticks"] + msgs[-1]["missed_ticks"] <= 152
    ev = _events(out)
    assert sum(e["event"] == "timing_summary" for e in ev) == len(msgs)


def test_raising_task_safe_mode_logged_once_and_counted(tmp_path):
    proc = _start(_cfg(tmp_path, tasks=("idle", "raise"), testing={"raise_at_s": 0.0}), "--duration", "1.0")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    ev = _events(out)
    exc = [e for e in ev if e["event"] == "task_exception"]
    assert len(exc) == 1 and exc[0]["task"] == "raise" and "injected failure" in exc[0]["traceback"]
    final = [e for e in ev if e["event"] == "timing_summary" and e.get("final")][0]
    assert final["mode"] == "safe" and final["safe_entries"] == 1
    assert final["task_exceptions"] == final["counters"]["raise: cycle"]["count"] > 1
    assert any(e["event"] == "mode_changed" and e["mode"] == "safe" for e in ev)


def test_lockstep_without_a_time_source_is_a_clear_error(tmp_path):
    proc = _start(_cfg(tmp_path), "--lockstep", "--duration", "1")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert "lockstep" in err and "scheduler.clock" in err
    assert not any(e["event"] == "started" for e in _events(out))


def test_missing_task_module_is_named(tmp_path):
    topology.register_task("ghost", "flightsw.tasks.ghost_module_that_does_not_exist:build")
    try:
        from flightsw.clock import WallClock
        from flightsw.config import load_flight_config
        cfg_path = _cfg(tmp_path, tasks=("idle", "ghost"))
        cfg = load_flight_config(cfg_path)
        with pytest.raises(topology.TopologyError) as ei:
            topology.build(cfg, WallClock())
        assert "ghost" in str(ei.value) and "flightsw.tasks.ghost_module_that_does_not_exist" in str(ei.value)
    finally:
        topology.unregister_task("ghost")


def test_topology_builds_one_port_set_and_tasks_in_declared_order(tmp_path):
    from flightsw.clock import LockstepClock
    from flightsw.config import load_flight_config
    cfg = load_flight_config(_cfg(tmp_path, tasks=("idle", "record")))
    topo = topology.build(cfg, LockstepClock.manual())
    assert list(topo.tasks) == ["idle", "record"]
    n = len(cfg.controller.spin_axes)
    assert topo.ports.wheel_state.speed_rad_s.shape == (n,) and topo.ports.torque_cmd.u_Nm.shape == (n,)
    assert topo.ctx.system is topo.ports.system
