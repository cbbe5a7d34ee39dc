"""Orphans and dead flights, with real processes on loopback.

- ``groundsim run --mode sil`` SIGKILLed mid-run: its ``flightsw`` child stops by itself
  (``--parent-pid``: PR_SET_PDEATHSIG + a parent-pid watch), in the orderly way (safe state,
  logs flushed, ``stopped`` with signal "parent exited").
- the ``flightsw`` child SIGKILLed mid-run: the ground notices, writes the report of what it
  has with ``"status": "flight_exited"`` and the exit code, and exits non-zero with a clear
  message.
- a run that never hears from the flight (HIL against nothing) ends with a SilError naming
  the addresses (it used to raise NameError in that error path).

Seconds measured are printed (the README's reliability table), not asserted: the waits below
are bounds on the test's own run time.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 15.0          # bound of every wait (the test's run time), far above the figures measured


def _groundsim(out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "ground.cli", "run", "--mode", "sil", "--scenario", "paper-hil",
                             "--duration", "4000", "--out", str(out), "--quiet", "--no-plots"],
                            cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, env=dict(os.environ, PYTHONUNBUFFERED="1"))


def _events(path: Path) -> list[dict]:
    out = []
    if path.exists():
        for line in path.read_text(errors="replace").splitlines():
            if line.startswith("{"):
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError:
                    pass
    return out


def _wait_exited(p: psutil.Process, timeout_s: float) -> float:
    """time.monotonic() once p has exited (a zombie waiting for init to reap it counts)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if p.status() == psutil.STATUS_ZOMBIE:
                return time.monotonic()
        except psutil.NoSuchProcess:
            return time.monotonic()
        time.sleep(0.01)
    return time.monotonic() + timeout_s


def _wait_running(g: subprocess.Popen, out: Path) -> psutil.Process:
    """The flight child once it runs the loop (lockstep started), and a few seconds of it."""
    log = out / "flight" / "flightsw.stdout.jsonl"
    deadline = time.monotonic() + 120.0          # first start: numba warm-up
    while time.monotonic() < deadline:
        assert g.poll() is None, g.stderr.read().decode(errors="replace")[-2000:]
        if any(e.get("event") == "lockstep_started" for e in _events(log)):
            kids = psutil.Process(g.pid).children()
            assert len(kids) == 1
            time.sleep(1.0)                      # mid-run
            return kids[0]
        time.sleep(0.1)
    raise AssertionError("the SIL run did not start within 120 s")


def test_flight_child_stops_when_the_ground_is_killed(tmp_path):
    out = tmp_path / "run"
    g = _groundsim(out)
    try:
        child = _wait_running(g, out)
        g.send_signal(signal.SIGKILL)
        g.wait()
        t_kill = time.monotonic()
        t_kill_wall = time.time()
        t_stop = _wait_exited(child, WAIT_S) - t_kill
        assert t_stop < WAIT_S, f"the flight child {child.pid} outlived its dead parent by {WAIT_S} s"
    finally:
        for p in psutil.Process().children(recursive=True):
            p.kill()
        g.kill()
    from datetime import datetime
    ev = _events(out / "flight" / "flightsw.stdout.jsonl")
    t_stopped = [datetime.fromisoformat(e["timestamp"].replace("Z", "+00:00")).timestamp()
                 for e in ev if e.get("event") == "stopped"]
    print(f"orphan: flight child in its safe state, logs flushed ('stopped' event) "
          f"{t_stopped[0] - t_kill_wall:.2f} s after the ground's SIGKILL; process gone after {t_stop:.2f} s")
    # (not our child: its exit code went to init) the orderly stop, as on SIGTERM:
    ev = _events(out / "flight" / "flightsw.stdout.jsonl")
    names = [e.get("event") for e in ev]
    assert "safe_state" in names
    stopped = [e for e in ev if e.get("event") == "stopped"]
    # the orderly stop: by the parent watch ("parent exited") or by PR_SET_PDEATHSIG's SIGTERM
    # when that signal wins the race with the reparenting the watch looks at (seen once under load)
    assert len(stopped) == 1 and stopped[0]["signal"] in ("parent exited", "SIGTERM")
    # its logs flushed: the control log ends with a complete row
    (tlm,) = sorted((out / "flight" / "logs").glob("telemetry-*.csv"))
    text = tlm.read_text()
    assert text.endswith("\n") and len(text.splitlines()) > 10


def test_ground_reports_a_dead_flight(tmp_path):
    out = tmp_path / "run"
    g = _groundsim(out)
    try:
        child = _wait_running(g, out)
        lines = []                                   # (time.monotonic(), stderr line)

        def read():
            for raw in g.stderr:
                lines.append((time.monotonic(), raw.decode(errors="replace")))
        th = threading.Thread(target=read, daemon=True)
        th.start()
        child.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        try:
            rc = g.wait(WAIT_S)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"groundsim did not exit within {WAIT_S} s of its flight's death") from None
        t_exit = time.monotonic() - t_kill
        th.join(5.0)
        err = "".join(ln for _, ln in lines)
    finally:
        g.kill()
    noticed = [t for t, ln in lines if "flight service exited with code" in ln]
    assert noticed, err[-2000:]
    print(f"dead flight: groundsim noticed {noticed[0] - t_kill:.2f} s after the flight's SIGKILL, exited "
          f"{t_exit:.2f} s after it (report written), rc {rc}")
    assert rc == 1
    assert "exited with code -9" in err and "flight_exited" in err, err[-2000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "flight_exited"
    assert m["flight_exit_code"] == -9
    assert 0 < m["time_reached_s"] < 4000.0
    assert m["periods_answered"] >= 2


def test_no_telemetry_at_all_is_a_clear_error(tmp_path):
    from flightsw.link.auth import write_key_file
    from ground.scenario import load_scenario
    from flightsw.netutil import free_udp_port
    from ground.sil import SilError, SilOptions, run_sil
    key = tmp_path / "link.key"
    write_key_file(key)
    port = free_udp_port()                        # nobody listens there
    opts = SilOptions(flight=f"127.0.0.1:{port}", key_file=str(key), duration_s=0.5, pacing="realtime",
                      listen=f"127.0.0.1:{free_udp_port()}", quiet=True)
    with pytest.raises(SilError, match=f"no telemetry from the flight service at 127.0.0.1:{port}"):
        run_sil(load_scenario("paper-hil"), tmp_path / "out", opts)
