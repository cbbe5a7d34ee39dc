"""End-to-end SIL tests: real ``flightsw run`` subprocesses in
lockstep with the ground simulator over the authenticated UDP link, EPOS4 drives emulated
on the service's virtual CAN bus.

1. ``groundsim run --out DIR`` as a user runs it (the CLI, the full 4000 s ``paper-hil``):
   convergence, a clean link, no data lost in the flight logs.
2. SIL against MIL on a shortened ``paper-hil`` (truth estimator): theta_hat trajectories
   within a tolerance derived in the test's docstring.
3. A wheel node lost mid-run (emulator truth file ``data/node3-silent-300s.yaml``): reported
   within 2 heartbeat periods + one control period, no safe mode, theta_hat_3 heads to 0.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).resolve().parent / "data"


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------

def groundsim(*args: str, timeout_s: float = 600.0) -> subprocess.CompletedProcess:
    """Run the ``groundsim`` console script of this venv (falls back to ``-m ground.cli``)."""
    exe = Path(sys.executable).with_name("groundsim")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "ground.cli"]
    env = dict(os.environ)
    env.setdefault("MPLBACKEND", "Agg")
    return subprocess.run(cmd + list(args), cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout_s)


def read_csv(path: Path, usecols: list[str] | None = None) -> dict[str, np.ndarray]:
    """A CSV with one header line as {column: float array}."""
    with open(path) as fh:
        names = fh.readline().strip().split(",")
    idx = list(range(len(names))) if usecols is None else [names.index(c) for c in usecols]
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, usecols=idx)
    return {names[j]: data[:, k] for k, j in enumerate(idx)}


def one_file(d: Path, pattern: str) -> Path:
    files = sorted(d.glob(pattern))
    assert len(files) == 1, f"expected one {pattern} in {d}, found {[f.name for f in files]}"
    return files[0]


def sigma_norm(ts: dict[str, np.ndarray]) -> np.ndarray:
    return np.sqrt(ts["sigma_BR1"] ** 2 + ts["sigma_BR2"] ** 2 + ts["sigma_BR3"] ** 2)


def shortened(name: str, duration_s: float):
    from ground.scenario import load_scenario
    sc = load_scenario(name)
    return dataclasses.replace(sc, file=dataclasses.replace(sc.file, duration_s=duration_s))


# --------------------------------------------------------------------------------------------
# 1. the default run, as a user runs it
# --------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_default_run_converges_with_a_clean_link_and_complete_logs(tmp_path):
    """``groundsim run --out DIR`` (defaults: --mode sil --scenario paper-hil, 4000 s, MEKF)."""
    from ground.scenario import load_scenario
    out = tmp_path / "run"
    r = groundsim("run", "--out", str(out), "--quiet", "--no-plots")
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    sc = load_scenario("paper-hil")
    dt = sc.file.control_period_s
    duration = sc.file.duration_s
    phi = np.ones(sc.satellite.n_wheels)
    for f in sc.file.fault_injection:               # the scenario's truth: phi_3 = 0.5
        phi[f.wheel - 1] = f.value
    assert phi[2] == 0.5

    # theta_hat at the end: from the time series, and the metrics agree with it
    ts = read_csv(out / "timeseries.csv")
    th_end = np.array([ts[f"theta_hat{i + 1}"][-1] for i in range(len(phi))])
    assert np.allclose(th_end, m["theta_hat_final"], atol=1e-6)
    assert abs(th_end[2] - 0.5) < 0.05, th_end
    healthy = phi == 1.0
    assert np.all(np.abs(th_end[healthy] - 1.0) < 0.05), th_end
    assert ts["time_s"][-1] == pytest.approx(duration, abs=1e-6)

    # attitude error over the final nadir hold (last 500 s, inside the last nadir segment)
    last_nadir_start = max(s.start_s for s in sc.file.schedule if s.mode == "nadir")
    assert last_nadir_start <= duration - 500.0
    w = ts["time_s"] >= duration - 500.0
    assert np.all(ts["mode"][w] == 1.0)            # 1 = nadir (EstimatePayload.mode)
    assert float(np.max(sigma_norm(ts)[w])) < 0.01

    # the link: no safe mode, nothing rejected, sequence numbers contiguous both ways
    sil = read_csv(out / "timeseries_sil.csv", ["time_s", "safe_mode"])
    assert np.all(sil["safe_mode"] == 0.0)
    assert m["safe_mode_entries"] == 0
    assert m["rejected_packets"]["flight"] == 0 and m["rejected_packets"]["ground"] == 0
    n_ticks = int(round(duration / dt)) + 1
    g2f, f2g = m["sequence"]["ground_to_flight"], m["sequence"]["flight_to_ground"]
    assert g2f["contiguous"] and f2g["contiguous"]
    assert g2f["gaps"] == 0 and f2g["gaps"] == 0 and g2f["reordered"] == 0 and f2g["reordered"] == 0
    assert g2f["count"] == n_ticks                 # one estimate per control period
    assert m["rejected_packets"]["flight_by_reason"]["accepted"] == n_ticks
    assert m["flight_exit_code"] == 0

    # no data lost: one telemetry row per control tick, records 0..N-1 without a gap
    logs = out / "flight" / "logs"
    tel = read_csv(one_file(logs, "telemetry-*.csv"), ["record", "time_s", "safe_mode"])
    assert len(tel["record"]) == n_ticks
    assert np.array_equal(tel["record"], np.arange(n_ticks, dtype=float))
    assert np.allclose(tel["time_s"], np.arange(n_ticks) * dt, atol=1e-6)
    assert np.all(tel["safe_mode"] == 0.0)
    # the wheel log: time contiguous at the wheel period (half the control period here)
    cfg = yaml.safe_load((out / "flight" / "flightsw.yaml").read_text())
    dt_w = cfg["scheduler"]["base_period_s"]
    assert dt_w == pytest.approx(0.05)
    wl = read_csv(one_file(logs, "wheels-*.csv"), ["time_s"])["time_s"]
    assert wl[0] == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(np.diff(wl), dt_w, atol=1e-6)
    # each row is the previous SYNC's sample: the last row is at duration - dt_w, plus the wheel
    # ticks the lockstep lead lets run past the last estimate (scheduler.lockstep_lead_s: one
    # wheel period in SIL, so the tick at duration + dt_w logs the SYNC at duration)
    lead_ticks = math.floor(cfg["scheduler"].get("lockstep_lead_s", 0.0) / dt_w + 1e-9)
    assert wl[-1] == pytest.approx(duration - dt_w + lead_ticks * dt_w, abs=1e-6)


# --------------------------------------------------------------------------------------------
# 2. SIL against MIL
# --------------------------------------------------------------------------------------------

def test_sil_theta_hat_tracks_mil(tmp_path):
    """paper-hil shortened to 1200 s (inertial to 720 s, then nadir: the ICL switch happens
    at ~745 s and theta_hat moves from 1 towards the truth), estimator ``truth`` in SIL so
    that the MEKF's noise is not part of the difference, wheel feedback ``commanded`` (the
    paper's choice: the body torque in SIL is computed from the commands, exactly as in MIL).

    What differs: in MIL the controller sees the truth wheel speeds Omega at t_k. In SIL it
    sees the emulated EPOS4's measured speed: the drive's velocity loop does not follow the
    command instantly (lag), the speed comes from Hall counts (quantisation, noise, current
    deadband), and the sample is one wheel tick (0.05 s) old. Call the difference dOmega
    (RMS, measured below from the SIL run, spin-up excluded: ~0.2 rad/s here). Omega enters
    the controller through the gyroscopic momentum J_RW G Omega only: in u_d (omega x h) and
    in the ICL regression b_i = J d(omega) + int omega x (J omega + J_RW G Omega) dt against
    Y_i = G diag(u) dt. A wrong Omega therefore looks to the ICL like an unexplained torque
    of size |omega| J_RW dOmega, against a regressor torque of size |u|; the least-squares
    theta it converges to is off by about that ratio:

        eps = rms|omega| * J_RW * dOmega_rms / rms|u|      (6.4e-4 here: 0.032 rad/s, 8.1e-5 kg m^2,
                                                            0.20 rad/s, 8.2e-4 N m)

    The gradient term and the small divergence of the two closed-loop trajectories it causes
    are of the same order, so we assert max_t |theta_hat_SIL - theta_hat_MIL| <= 3 eps per
    wheel, and in any case below 0.01 (a fifth of the 0.05 convergence band of test 1).
    Measured at writing: max difference 7.7e-4 (wheel 3), i.e. 1.2 eps.
    The check can fail: a one-control-period (not one-wheel-tick) age, a wrong sign or unit
    at the driver boundary, or a packet lost or reordered moves theta_hat by much more.
    """
    from ground.mil import run_mil
    from ground.sil import SilOptions, run_sil
    sc = shortened("paper-hil", 1200.0)
    n = sc.satellite.n_wheels
    mil = run_mil(sc, quiet=True)
    sil = run_sil(sc, tmp_path / "sil", SilOptions(estimator="truth", quiet=True))
    assert sil.flight_exit_code == 0
    t_m, t_s = mil.ts.col("time_s"), sil.ts.col("time_s")
    assert len(t_m) == len(t_s) == 12001
    assert np.allclose(t_m, t_s, atol=1e-9)
    th_m, th_s = mil.ts.cols("theta_hat"), sil.ts.cols("theta_hat")
    # the comparison is not vacuous: theta_hat has left its initial value in both
    assert th_m[-1, 2] < 0.9 and th_s[-1, 2] < 0.9

    # the bound, from the runs' own physics (MIL for the torques and rates, SIL for dOmega)
    jrw = sc.satellite.wheels.inertia_kg_m2
    omega = np.column_stack([mil.ts.col(f"omega_BN_B_{a}") for a in "xyz"])
    u = mil.ts.cols("u_cmd", "_Nm")
    names = sil.extra_names
    meas = sil.extra[:, [names.index(f"Omega_meas{i + 1}") for i in range(n)]]
    w = t_s >= 10.0                                    # after the spin-up to the bias speeds
    d_om = math.sqrt(float(np.mean((meas[w] - sil.ts.cols("Omega", "_rad_s")[w]) ** 2)))
    act = t_m >= 720.0                                 # where theta_hat moves
    om_rms = math.sqrt(float(np.mean(np.sum(omega[act] ** 2, axis=1))))
    u_rms = math.sqrt(float(np.mean(np.sum(u[act] ** 2, axis=1))))
    eps = om_rms * jrw * d_om / u_rms
    assert 0.0 < d_om < 2.0, d_om                      # the emulated drive tracks its command
    tol = min(3.0 * eps, 0.01)
    diff = np.max(np.abs(th_s - th_m), axis=0)
    assert np.all(diff <= tol), (diff, tol, eps, d_om, om_rms, u_rms)


# --------------------------------------------------------------------------------------------
# 3. a wheel node lost mid-run
# --------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_wheel_node_lost_mid_run(tmp_path):
    """Node 3 silent from 300 s (a cut cable) on paper-hil shortened to 1800 s.

    The driver calls a node lost 2 heartbeat periods after its last heartbeat; the flag is
    published by the next wheel tick and reaches the telemetry of the next control tick, so
    the ground must see wheel 3 unavailable by 300 s + 2 T_hb + T_control. After the loss
    wheel 3 delivers no torque (truth phi_3 = 0). theta_hat_3 cannot move before the ICL
    switch (~745 s, the nadir manoeuvre at 720 s is the first excitation); from there it
    falls towards 0. The scratch run gave theta_hat_3 ~0.51 at 1200 s, ~0.35 at 1440 s,
    ~0.20 at 1800 s, ~0.08 at 2400 s. Asserted: it ends below 0.3 (it started at 1 and the
    truth before the loss was 0.5: only the lost wheel's zero torque brings it there), it is
    still falling over the last 200 s, and the healthy wheels stay within 0.2 of 1.
    """
    from ground.scenario import load_scenario
    emu = DATA / "node3-silent-300s.yaml"
    ev = yaml.safe_load(emu.read_text())["events"][0]
    t_event, node = float(ev["at_s"]), int(ev["node_id"])
    assert ev["kind"] == "silent" and node == 3
    out = tmp_path / "lost"
    r = groundsim("run", "--out", str(out), "--duration", "1800", "--emulator", str(emu),
                  "--quiet", "--no-plots")
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    sc = load_scenario("paper-hil")
    dt = sc.file.control_period_s
    cfg = yaml.safe_load((out / "flight" / "flightsw.yaml").read_text())
    i_w = list(cfg["wheels"]["node_ids"]).index(node)          # wheel index of node 3
    t_hb = cfg["wheels"]["heartbeat_producer_ms"] * 1e-3
    bit = 1 << i_w
    all_bits = (1 << sc.satellite.n_wheels) - 1

    sil = read_csv(out / "timeseries_sil.csv", ["time_s", "available_mask", "safe_mode"])
    t = sil["time_s"]
    mask = sil["available_mask"].astype(int)
    before = t < t_event
    assert np.all(mask[before] == all_bits)                   # all four up before the event
    lost = (mask & bit) == 0
    assert lost.any(), "wheel 3 never reported unavailable"
    t_detect = float(t[np.argmax(lost)])
    assert t_event < t_detect <= t_event + 2 * t_hb + dt + 1e-6, t_detect
    after = t >= t_detect
    assert np.all(lost[after])                                # it stays lost (never recovers)
    assert np.all(mask[after] == all_bits & ~bit)             # the other three stay up
    # the loop goes on to the end, without safe mode
    assert t[-1] == pytest.approx(1800.0, abs=1e-6)
    assert np.all(sil["safe_mode"] == 0.0) and m["safe_mode_entries"] == 0
    assert m["flight_exit_code"] == 0
    # the flight's own log says the same
    tel = read_csv(one_file(out / "flight" / "logs", "telemetry-*.csv"),
                   ["record", "time_s", f"available{i_w + 1}", "safe_mode"])
    assert np.array_equal(tel["record"], np.arange(len(tel["record"]), dtype=float))
    tl = tel[f"available{i_w + 1}"]
    # (record 0 is written before the first wheel tick has published any wheel state)
    assert np.all(tl[(tel["time_s"] >= dt - 1e-9) & (tel["time_s"] < t_event)] == 1.0)
    assert np.all(tl[tel["time_s"] > t_event + 2 * t_hb + dt + 1e-6] == 0.0)

    # theta_hat_3 heads to 0
    ts = read_csv(out / "timeseries.csv")
    th = np.column_stack([ts[f"theta_hat{i + 1}"] for i in range(sc.satellite.n_wheels)])
    tt = ts["time_s"]
    k_end = len(tt) - 1
    k_200 = int(np.searchsorted(tt, tt[-1] - 200.0))
    assert th[k_end, i_w] < 0.3, th[k_end]
    assert th[k_end, i_w] < th[k_200, i_w] - 0.02, (th[k_200, i_w], th[k_end, i_w])
    healthy = [i for i in range(th.shape[1]) if i != i_w]
    assert np.all(np.abs(th[k_end, healthy] - 1.0) < 0.2), th[k_end]


# --------------------------------------------------------------------------------------------
# 4. the run's error paths (ground.sil.SilLoop and run_sil): a SilError that says what
#    happened, never a NameError; the run against nothing is
#    tests/e2e/test_process_exits.py::test_no_telemetry_at_all_is_a_clear_error
# --------------------------------------------------------------------------------------------

def test_flight_that_fails_to_start_is_a_sil_error_with_its_reason(tmp_path, monkeypatch):
    """The service child exits at start-up (its CAN interface does not exist: exit 2): the
    ground says so with the child's own message, leaves no child behind and writes no report."""
    import psutil
    import uuid

    import ground.sil as sil
    name = "rwcan" + uuid.uuid4().hex[:6]
    real = sil.flight_config

    def broken(*a, **kw):
        d = real(*a, **kw)
        d["can"].update({"interface": "socketcan", "channel": name, "options": {}})
        d["scheduler"]["warm_up"] = False
        return d
    monkeypatch.setattr(sil, "flight_config", broken)
    with pytest.raises(sil.SilError) as ei:
        sil.run_sil(shortened("paper-hil", 5.0), tmp_path / "out", sil.SilOptions(quiet=True, estimator="truth"))
    msg = str(ei.value)
    assert msg.startswith("flightsw exited with code 2 before READY=1"), msg
    assert f"CAN interface {name!r} does not exist" in msg
    assert psutil.Process().children(recursive=True) == []
    assert not (tmp_path / "out" / "metrics.json").exists()
