"""The other ways a user runs the loop: real-time pacing, a service started separately
(`--mode hil --flight HOST:PORT`, the real bench set-up), the live JSON stream, HIL-a.

All real processes and sockets on loopback. Short runs: these check that each path works and
keeps its contract (pacing, link health, the datagram format), not convergence (the default
run's test does that).
"""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _groundsim(*args, timeout_s=300):
    return subprocess.run([sys.executable, "-m", "ground.cli", "run", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout_s)


def test_hil_mode_against_a_separately_started_service_realtime(flight_config, service, key_file, ports,
                                                                tmp_path):
    """The bench set-up: the service runs on its own (wall clock, its own emulated drives), the
    ground attaches with --mode hil --flight --key-file --listen and real-time pacing. 8 simulated
    s take at least 8 wall s (the pacing; load can only add to it), the link stays clean, the
    start-up safe mode is left once the ground's estimates arrive, the service keeps running."""
    cfg = flight_config()
    svc = service(cfg, tag="bench")
    out = tmp_path / "hil"
    t0 = time.monotonic()
    r = _groundsim("--mode", "hil", "--pacing", "realtime", "--flight", f"127.0.0.1:{ports['flight']}",
                   "--key-file", str(key_file), "--listen", f"127.0.0.1:{ports['ground']}", "--duration", "8", "--estimator", "truth", "--no-plots",
                   "--quiet", "--out", str(out))
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["mode"] == "hil" and m["flight_exit_code"] is None      # not ours to stop
    assert m["rejected_packets"]["ground"] == 0 and m["rejected_packets"]["flight"] == 0
    assert m["sequence"]["ground_to_flight"]["contiguous"]
    # started alone, the service went to safe mode (no estimates yet), and left it after
    # link.recover_after_packets valid packets of this ground (how soon, and whether a loaded
    # machine delays a packet past the staleness limit later, is the wall clock's: not checked)
    assert m["safe_mode_entries"] >= 1
    safe = np.genfromtxt(out / "timeseries_sil.csv", delimiter=",", names=True)["safe_mode"]
    assert safe[0] == 1 and np.any(safe == 0)
    # paced by the wall clock, not lockstep (which runs ~100x real time here): never faster
    # than real time, whatever the load
    assert m["realtime_ratio"] <= 1.05
    assert wall >= 8.0
    assert svc.alive()
    assert svc.terminate() == 0


def test_live_stream_datagrams_have_timestamp_and_si_keys(tmp_path):
    """--live HOST:PORT: JSON datagrams with a `timestamp` (simulation s) and SI-suffixed flat
    keys at --live-rate per simulated second, while a lockstep SIL run goes on."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    port = rx.getsockname()[1]
    out = tmp_path / "live"
    proc = subprocess.Popen([sys.executable, "-m", "ground.cli", "run", "--duration", "20", "--estimator",
                             "truth", "--no-plots", "--quiet", "--live", f"127.0.0.1:{port}", "--live-rate", "5",
                             "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    got = []
    try:
        deadline = time.monotonic() + 240
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                got.append(json.loads(rx.recv(65536)))
            except socket.timeout:
                pass
        while True:                                   # what was still queued
            try:
                got.append(json.loads(rx.recv(65536)))
            except socket.timeout:
                break
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        rx.close()
    assert proc.returncode == 0, err[-2000:]
    assert got, "no live datagram received"
    ts = np.array([d["timestamp"] for d in got])
    assert np.all(np.diff(ts) > 0)
    assert len(got) == pytest.approx(20 * 5 + 1, abs=2)       # 5 per simulated second over 20 s
    d = got[-1]
    for key in ("omega_x_rad_s", "wheel1_speed_rad_s", "wheel4_cmd_speed_rad_s", "wheel2_torque_cmd_Nm",
                "wheel3_current_A", "residual_z_Nm", "theta_hat1", "lambda_min", "sigma_BR1"):
        assert key in d and isinstance(d[key], float)
    assert abs(d["wheel1_speed_rad_s"] - d["wheel1_cmd_speed_rad_s"]) < 5.0   # the drive tracks its command
    # truth beside the estimate, the error norm, and states as JSON booleans / the mode number
    assert [d[f"phi{i}"] for i in range(1, 5)] == [1.0, 1.0, 0.5, 1.0]          # paper-hil's truth
    assert d["sigma_BR_norm"] == pytest.approx(np.linalg.norm([d[f"sigma_BR{j}"] for j in (1, 2, 3)]), rel=1e-12)
    assert d["safe_mode"] is False and d["wheel3_available"] is True
    assert d["icl_active"] is False                      # λ crosses λ̄ near 745 s, not in 20 s
    assert all(x["guidance_mode"] == 0 for x in got)     # inertial until the switch at 720 s


@pytest.mark.slow
def test_hil_step_a_compares_simulated_and_measured_wheels(tmp_path):
    """HIL-a: the loop closes on simulated wheels driven by the ground's copy of the flight
    tasks, the flight's commands go to the emulated drives; the report compares both speeds.
    The ground's copy and the flight controller see the same estimate; their wheel-speed
    inputs differ (simulated vs measured), so u agrees only to the drives' tracking error."""
    out = tmp_path / "a"
    r = _groundsim("--hil-step", "a", "--duration", "200", "--estimator", "truth", "--no-plots", "--quiet",
                   "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["hil_step"] == "a" and m["safe_mode_entries"] == 0
    track = m["wheel_speed_tracking_rms_rad_s"]
    assert len(track) == 4 and all(0.0 < x < 2.0 for x in track)      # measured follows commanded
    data = np.genfromtxt(out / "timeseries_sil.csv", delimiter=",", names=True)
    sim = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    # simulated (truth) vs measured (drive) wheel 1 speed after the spin-up: close, not equal
    d = np.abs(sim["Omega1_rad_s"][20:] - data["Omega_meas1"][20:])
    assert np.median(d) < 2.0 and np.max(d) > 0.0
