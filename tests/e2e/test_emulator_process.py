"""The emulated drives in a process of their own (``groundsim run --emulator-process``).

Three processes talk on loopback: the flight service (``can.interface: remote``, no emulator in
it), the CAN bus hub (python-can-remote's server, :mod:`ground.drives.epos4.bushub`) and the
drives (``python -m ground.drives.epos4.emulator_cli --interface remote --clock sync``). The
run must check what the in-process run checks:

1. SIL against MIL (paper-hil shortened to 1200 s, truth estimator, as
   tests/e2e/test_sil.py::test_sil_theta_hat_tracks_mil): theta_hat within the bound derived
   there (3 eps, at most 0.01); the drives reached Operation enabled through the real interface
   (the driver calls a wheel available only on a statusword 0x6041 in Operation enabled
   received in TxPDO 1 over the bus, and not lost); the link clean; the flight logs contiguous;
   the flight process really had no emulator in it.
2. The drives process killed mid-run (SIGKILL): the bus hub stays up (the cable), the drives
   fall silent, and the driver reports every node lost (heartbeat) within 2 heartbeat
   periods + one control period of simulated time after the last instant the drives answered;
   the loop goes on to the end and the service exits cleanly.
"""
from __future__ import annotations

import math
import os
import signal
import threading
import time

import numpy as np
import pytest
import yaml

from tests.e2e.test_sil import one_file, read_csv, shortened


@pytest.mark.slow
def test_emulator_process_theta_hat_tracks_mil_and_drives_enable(tmp_path):
    from ground.mil import run_mil
    from ground.sil import SilOptions, run_sil
    sc = shortened("paper-hil", 1200.0)
    n = sc.satellite.n_wheels
    dt = sc.file.control_period_s
    mil = run_mil(sc, quiet=True)
    sil = run_sil(sc, tmp_path / "sil", SilOptions(estimator="truth", quiet=True, emulator_process=True))
    assert sil.flight_exit_code == 0
    work = tmp_path / "sil" / "flight"
    cfg = yaml.safe_load((work / "flightsw.yaml").read_text())
    assert cfg["can"]["interface"] == "remote" and cfg["can"]["options"] == {}
    assert cfg["can"]["channel"].startswith("ws://127.0.0.1:")
    assert "(sync clock)" in (work / "emulator.stderr.txt").read_text()

    t_m, t_s = mil.ts.col("time_s"), sil.ts.col("time_s")
    assert len(t_m) == len(t_s) == 12001
    assert np.allclose(t_m, t_s, atol=1e-9)
    # Operation enabled through the bus: every wheel available from the first answered SYNC on
    names = sil.extra_names
    mask = sil.extra[:, names.index("available_mask")].astype(int)
    assert np.all(mask[t_s >= dt - 1e-9] == (1 << n) - 1), np.unique(mask)
    # the link: nothing rejected, telemetry sequence contiguous (2 per control period)
    assert sil.link_counters["rejected_total"] == 0
    seqs = np.array(sorted(sil.telemetry_seqs))
    assert np.all(np.diff(seqs) == 1)
    # flight logs contiguous
    logs = work / "logs"
    tel = read_csv(one_file(logs, "telemetry-*.csv"), ["record", "time_s"])
    assert np.array_equal(tel["record"], np.arange(len(t_s), dtype=float))
    wl = read_csv(one_file(logs, "wheels-*.csv"), ["time_s"])["time_s"]
    assert np.allclose(np.diff(wl), dt / 2.0, atol=1e-6)

    th_m, th_s = mil.ts.cols("theta_hat"), sil.ts.cols("theta_hat")
    assert th_m[-1, 2] < 0.9 and th_s[-1, 2] < 0.9
    # the bound of test_sil.py::test_sil_theta_hat_tracks_mil (derivation in its docstring)
    jrw = sc.satellite.wheels.inertia_kg_m2
    omega = np.column_stack([mil.ts.col(f"omega_BN_B_{a}") for a in "xyz"])
    u = mil.ts.cols("u_cmd", "_Nm")
    meas = sil.extra[:, [names.index(f"Omega_meas{i + 1}") for i in range(n)]]
    w = t_s >= 10.0
    d_om = math.sqrt(float(np.mean((meas[w] - sil.ts.cols("Omega", "_rad_s")[w]) ** 2)))
    act = t_m >= 720.0
    om_rms = math.sqrt(float(np.mean(np.sum(omega[act] ** 2, axis=1))))
    u_rms = math.sqrt(float(np.mean(np.sum(u[act] ** 2, axis=1))))
    eps = om_rms * jrw * d_om / u_rms
    assert 0.0 < d_om < 2.0, d_om                      # the drives in the other process follow
    tol = min(3.0 * eps, 0.01)
    diff = np.max(np.abs(th_s - th_m), axis=0)
    assert np.all(diff <= tol), (diff, tol, eps, d_om, om_rms, u_rms)


@pytest.mark.slow
def test_emulator_process_killed_nodes_lost(tmp_path):
    from ground.sil import SilOptions, run_sil
    sc = shortened("paper-hil", 400.0)
    n = sc.satellite.n_wheels
    dt = sc.file.control_period_s
    out = tmp_path / "kill"
    work = out / "flight"
    result: dict = {}

    def run():
        try:
            result["r"] = run_sil(sc, out, SilOptions(estimator="truth", quiet=True, emulator_process=True))
        except BaseException as e:      # noqa: BLE001 - reported by the assertion below
            result["error"] = e

    th = threading.Thread(target=run)
    th.start()
    # kill the drives once the flight's telemetry log shows the loop running (rows flushed)
    killed_pid = None
    deadline = time.monotonic() + 300.0
    while th.is_alive() and time.monotonic() < deadline:
        logs = list((work / "logs").glob("telemetry-*.csv")) if (work / "logs").exists() else []
        if logs and logs[0].stat().st_size > 60000 and (work / "drives.pid").exists():
            killed_pid = int((work / "drives.pid").read_text())
            os.kill(killed_pid, signal.SIGKILL)
            break
        time.sleep(0.05)
    th.join(600.0)
    assert killed_pid is not None, "the run ended before the drives could be killed"
    assert "error" not in result, result.get("error")
    r = result["r"]
    assert r.flight_exit_code == 0
    cfg = yaml.safe_load((work / "flightsw.yaml").read_text())
    t_hb = cfg["wheels"]["heartbeat_producer_ms"] * 1e-3
    t = r.ts.col("time_s")
    assert t[-1] == pytest.approx(400.0, abs=1e-6)    # the loop goes on to the end
    names = r.extra_names
    mask = r.extra[:, names.index("available_mask")].astype(int)
    all_bits = (1 << n) - 1
    up = mask == all_bits
    down = mask == 0
    assert down.any(), np.unique(mask)
    i_down = int(np.argmax(down))
    assert np.all(down[i_down:])                       # lost for good (the process is gone)
    # the last sample the drives answered: the last row whose measured speed changed
    meas = r.extra[:, [names.index(f"Omega_meas{i + 1}") for i in range(n)]]
    changed = np.any(np.diff(meas, axis=0) != 0.0, axis=1)
    t_last_answer = float(t[1:][changed][-1])
    assert 5.0 < t_last_answer < 390.0, t_last_answer    # killed mid-run
    assert up[(t >= dt - 1e-9) & (t <= t_last_answer)].all()   # up until the kill
    assert t_last_answer < t[i_down] <= t_last_answer + 2 * t_hb + dt + 1e-6, (t_last_answer, t[i_down])
