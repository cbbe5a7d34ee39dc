"""Nothing fails quietly: a ``groundsim run`` that is interrupted keeps its results, and a run
whose drives die, stall or lose their bus says so.

Real processes and real signals: ``groundsim run`` (``python -m ground.cli run``) as a
subprocess, SIL (the real ``flightsw run`` child, lockstep over UDP); with
``--emulator-process`` the drives and the CAN bus hub in processes of their own, whose pids
the run writes (``flight/drives.pid``, ``flight/hub.pid``; the hub is also found as the run's
child in /proc).

1. SIGTERM / SIGINT to ``groundsim run`` once its periods run (and at least 10 s of wall time
   after its start): exit 143 / 130 with one line on stderr, no traceback; metrics.json
   parses with ``status: interrupted``; timeseries.csv parses and holds every period the
   metrics say ran; summary.md says interrupted; the flight child got the orderly stop
   (its log's ``stopped`` event: SIGTERM, exit code 0), not SIGKILL.
2. The drives SIGKILLed: ``status: degraded``, ``wheel_outages`` names wheels 1-4 from the
   loss to the end (not recovered), the flight's log has a ``wheel_lost`` (heartbeat) per wheel.
3. The drives SIGSTOPped for 3 s then SIGCONT: each wheel's outage has a from and a to time
   (recovered), the flight's log has ``wheel_lost`` then ``wheel_recovered`` per wheel.
4. The CAN bus hub SIGKILLed: the telemetry's availability mask goes to 0 and stays there,
   the flight's ``wheel_lost`` events say ``bus_error``.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

N = 4
LONG_RUN_S = 4000.0           # the scenario's length: a longer --duration is cut to it


def _start(out: Path, *extra: str, duration: float = 3000.0) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "ground.cli", "run", "--duration", repr(duration), "--estimator", "truth",
           "--out", str(out), "--no-plots", "--quiet", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _wait_running(p: subprocess.Popen, out: Path, rows_bytes: int = 20000, timeout_s: float = 600.0) -> None:
    """Until the flight's telemetry log shows the periods running (rows flushed)."""
    deadline = time.monotonic() + timeout_s
    logs = out / "flight" / "logs"
    while time.monotonic() < deadline:
        assert p.poll() is None, p.communicate()
        files = list(logs.glob("telemetry-*.csv")) if logs.exists() else []
        if files and files[0].stat().st_size > rows_bytes:
            return
        time.sleep(0.1)
    p.kill()
    pytest.fail("the run's periods did not start")


def _finish(p: subprocess.Popen, timeout_s: float = 900.0) -> tuple[int, str, str]:
    try:
        o, e = p.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        p.kill()
        o, e = p.communicate()
        pytest.fail(f"groundsim run did not end; stderr: {e.decode(errors='replace')[-2000:]}")
    return p.returncode, o.decode(errors="replace"), e.decode(errors="replace")


def _flight_events(out: Path, name: str) -> list[dict]:
    evs = []
    for line in (out / "flight" / "flightsw.stdout.jsonl").read_text().splitlines():
        if line.startswith("{"):
            ev = json.loads(line)
            if ev.get("event") == name:
                evs.append(ev)
    return evs


def _child_pid(parent: int, needle: str) -> int:
    """The pid of ``parent``'s child whose command line contains ``needle`` (/proc)."""
    kids = []
    for task in Path(f"/proc/{parent}/task").iterdir():
        kids += (task / "children").read_text().split()
    for k in kids:
        if needle in Path(f"/proc/{k}/cmdline").read_bytes().replace(b"\0", b" ").decode():
            return int(k)
    raise AssertionError(f"no child of {parent} runs {needle}")


def _sil_table(out: Path) -> dict:
    path = out / "timeseries_sil.csv"
    names = path.read_text().splitlines()[0].split(",")
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {k: a[:, i] for i, k in enumerate(names)}


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_into_a_sil_run_keeps_its_results(tmp_path, sig):
    out = tmp_path / "run"
    t_start = time.monotonic()
    # paced in real time, so the run is still going 10 s in on any machine (in lockstep the
    # whole scenario, 4000 s at most, ran in 6-8 s in a fresh clone and ended before the signal)
    p = _start(out, "--pacing", "realtime", duration=LONG_RUN_S)
    _wait_running(p, out)
    while time.monotonic() - t_start < 10.0:        # (at least 10 s into the run, as a user would)
        time.sleep(0.1)
    p.send_signal(sig)
    rc, stdout, stderr = _finish(p)
    assert rc == 128 + sig, (rc, stderr)
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"interrupted by {signal.Signals(sig).name}" in lines[0], stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["interrupted_by"] == signal.Signals(sig).name
    assert 0.0 < m["time_reached_s"] < m["planned_duration_s"] == LONG_RUN_S
    # the time series parses and holds the periods run, up to the time reached
    ts = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1, ndmin=2)
    assert ts.shape[0] == m["periods_answered"] >= 2
    assert np.all(np.isfinite(ts))
    assert ts[-1, 0] == pytest.approx(m["time_reached_s"], abs=1e-9)
    assert np.allclose(np.diff(ts[:, 0]), 0.1, atol=1e-6)           # every period, none missing
    assert "interrupted" in (out / "summary.md").read_text()
    # the flight got the orderly stop: SIGTERM from the ground (SIGKILL would leave no "stopped")
    stopped = _flight_events(out, "stopped")
    assert len(stopped) == 1 and stopped[0]["signal"] == "SIGTERM", stopped
    assert m["flight_exit_code"] == 0


@pytest.mark.slow
def test_drives_killed_degraded_with_outages_and_flight_events(tmp_path):
    out = tmp_path / "kill"
    p = _start(out, "--emulator-process", duration=400.0)
    _wait_running(p, out, rows_bytes=60000)
    os.kill(int((out / "flight" / "drives.pid").read_text()), signal.SIGKILL)
    rc, stdout, stderr = _finish(p)
    assert rc == 0, stderr
    assert "status: degraded" in stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "degraded"
    outs = m["wheel_outages"]
    assert sorted(o["wheel"] for o in outs) == [1, 2, 3, 4]
    t_end = m["duration_s"]
    # a killed process stops its heartbeat and its TxPDOs at once: both supervisions have the
    # same limit (2 producer periods), and which fires first depends on where the kill falls
    # between the last heartbeat and the last answered SYNC (seen: pdo_timeout on a machine
    # at load 10). Either is a true cause; a drive fault or a bus error would not be.
    dead = {"heartbeat", "pdo_timeout"}
    for o in outs:
        assert o["cause"] in dead and o["recovered"] is False
        assert 0.0 < o["from_s"] < o["to_s"] == pytest.approx(t_end)
    lost = _flight_events(out, "wheel_lost")
    assert sorted(e["wheel"] for e in lost) == [1, 2, 3, 4] and {e["cause"] for e in lost} <= dead
    assert _flight_events(out, "wheel_recovered") == []
    # the flight lost each wheel no later than the ground saw it go (one control period, 0.1 s)
    for o in outs:
        e = [x for x in lost if x["wheel"] == o["wheel"]][0]
        assert o["from_s"] - 0.1 - 1e-6 <= e["t_s"] <= o["from_s"] + 1e-6
    # the telemetry said so: no wheel available from the first outage to the end
    tab = _sil_table(out)
    gone = tab["time_s"] >= max(o["from_s"] for o in outs) - 1e-9
    assert gone.sum() > 10 and np.all(tab["available_mask"][gone] == 0)
    # the health metrics leave the outage out: no wheel is "degraded" by being gone
    assert m["degraded_wheels"] == [3]                 # paper-hil's phi_3 = 0.5, not [1, 2, 3, 4]
    assert "Status: degraded" in (out / "summary.md").read_text()


@pytest.mark.slow
def test_drives_stopped_then_continued_outage_from_to(tmp_path):
    out = tmp_path / "stop"
    # 3000 s: the drives must be back before the end, however far into the run the stop falls
    # (600 s ended with the wheels still out in a fresh clone on a quiet machine)
    p = _start(out, "--emulator-process", duration=3000.0)
    _wait_running(p, out, rows_bytes=60000)
    pid = int((out / "flight" / "drives.pid").read_text())
    os.kill(pid, signal.SIGSTOP)
    time.sleep(3.0)
    os.kill(pid, signal.SIGCONT)
    rc, stdout, stderr = _finish(p)
    assert rc == 0, stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "degraded"
    outs = m["wheel_outages"]
    assert sorted(o["wheel"] for o in outs) == [1, 2, 3, 4]
    for o in outs:
        assert o["recovered"] is True and 0.0 < o["from_s"] < o["to_s"] < m["duration_s"]
    lost, back = _flight_events(out, "wheel_lost"), _flight_events(out, "wheel_recovered")
    assert sorted(e["wheel"] for e in lost) == [1, 2, 3, 4] == sorted(e["wheel"] for e in back)
    for o in outs:
        lo = [e for e in lost if e["wheel"] == o["wheel"]][0]
        bk = [e for e in back if e["wheel"] == o["wheel"]][0]
        assert lo["t_s"] < bk["t_s"]
        assert o["from_s"] - 0.1 - 1e-6 <= lo["t_s"] <= o["from_s"] + 1e-6
        assert o["to_s"] - 0.1 - 1e-6 <= bk["t_s"] <= o["to_s"] + 1e-6
    tab = _sil_table(out)
    o = outs[0]
    inside = (tab["time_s"] >= o["from_s"] - 1e-9) & (tab["time_s"] < o["to_s"] - 1e-9)
    after = tab["time_s"] >= max(x["to_s"] for x in outs) - 1e-9
    assert np.all(tab["available_mask"][inside].astype(int) & 1 == 0)
    assert np.all(tab["available_mask"][after] == 15)


@pytest.mark.slow
def test_bus_hub_killed_clears_the_availability_mask(tmp_path):
    out = tmp_path / "hub"
    p = _start(out, "--emulator-process", duration=400.0)
    _wait_running(p, out, rows_bytes=60000)
    hub = _child_pid(p.pid, "ground.drives.epos4.bushub")
    assert (out / "flight" / "hub.pid").read_text().strip() == str(hub)
    os.kill(hub, signal.SIGKILL)
    rc, stdout, stderr = _finish(p)
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] != "completed"
    lost = _flight_events(out, "wheel_lost")
    assert sorted(e["wheel"] for e in lost) == [1, 2, 3, 4] and {e["cause"] for e in lost} == {"bus_error"}
    tab = _sil_table(out)
    t_lost = max(e["t_s"] for e in lost)
    after = tab["time_s"] >= t_lost + 0.1 - 1e-9
    assert after.sum() > 10 and np.all(tab["available_mask"][after] == 0)      # was 15 to the end
    assert tab["available_mask"][0] == 15 or tab["time_s"][0] == 0.0
    assert sorted(o["wheel"] for o in m["wheel_outages"]) == [1, 2, 3, 4]


def _wait_progress(p: subprocess.Popen, timeout_s: float = 600.0) -> None:
    """Until the run prints its second progress line (``--progress-every``; the first comes
    at t = 0): its periods run."""
    deadline = time.monotonic() + timeout_s
    seen = 0
    while time.monotonic() < deadline:
        line = p.stdout.readline().decode(errors="replace")
        if line.startswith("progress:"):
            seen += 1
            if seen == 2:
                return
        if not line and p.poll() is not None:
            pytest.fail(f"the run ended before any progress: {p.stderr.read().decode(errors='replace')[-2000:]}")
    p.kill()
    pytest.fail("no progress line")


def _check_interrupted(p, out: Path, sig, mode: str) -> dict:
    rc = p.wait(600)
    err = p.stderr.read().decode(errors="replace")
    assert rc == 128 + sig, (rc, err)
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"interrupted by {signal.Signals(sig).name}" in lines[0], err
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["mode"] == mode
    ts = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1, ndmin=2)
    assert ts.shape[0] == m["periods_answered"] >= 2 and np.all(np.isfinite(ts))
    assert ts[-1, 0] == pytest.approx(m["time_reached_s"], abs=1e-9) and m["time_reached_s"] < m["planned_duration_s"]
    assert "interrupted" in (out / "summary.md").read_text()
    return m


@pytest.mark.slow
def test_sigterm_into_a_mil_run_keeps_its_results(tmp_path):
    """MIL: the same contract (a paper-hil made 200 000 s long, so the signal comes mid-run)."""
    import yaml
    scen = yaml.safe_load((Path(__file__).resolve().parents[2] / "ground" / "scenarios" / "paper-hil.yaml").read_text())
    scen["duration_s"] = 200000.0
    scen["satellite"] = str(Path(__file__).resolve().parents[2] / "ground" / "scenarios" / scen["satellite"])
    scen_path = tmp_path / "long.yaml"
    scen_path.write_text(yaml.safe_dump(scen))
    out = tmp_path / "mil"
    p = subprocess.Popen([sys.executable, "-m", "ground.cli", "run", "--mode", "mil", "--scenario", str(scen_path),
                          "--out", str(out), "--no-plots", "--progress-every", "0.5"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
    _wait_progress(p)
    p.send_signal(signal.SIGTERM)
    m = _check_interrupted(p, out, signal.SIGTERM, "mil")
    assert m["planned_duration_s"] == 200000.0


@pytest.mark.slow
def test_sigint_into_a_hil_run_keeps_its_results_and_the_service(flight_config, service, key_file, ports,
                                                                  tmp_path):
    """HIL against a service started on its own (the bench set-up, real-time pacing): the
    report of the periods run, and the service, not ours to stop, keeps running."""
    svc = service(flight_config(), tag="bench")
    out = tmp_path / "hil"
    p = subprocess.Popen([sys.executable, "-m", "ground.cli", "run", "--mode", "hil", "--pacing", "realtime",
                          "--flight", f"127.0.0.1:{ports['flight']}", "--key-file", str(key_file),
                          "--listen", f"127.0.0.1:{ports['ground']}", "--duration", "600", "--estimator", "truth",
                          "--no-plots", "--progress-every", "0.5", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
    _wait_progress(p)
    time.sleep(2.0)                           # a few more periods (not a bound: any number >= 2 will do)
    p.send_signal(signal.SIGINT)
    m = _check_interrupted(p, out, signal.SIGINT, "hil")
    assert m["flight_exit_code"] is None
    assert svc.alive()
    assert svc.terminate() == 0
