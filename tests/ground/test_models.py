"""Orbit, guidance, satellite/scenario validation, report (replay: tests/ground/test_replay.py)."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flightsw.configschema import ConfigError
from ground.guidance import Guidance, ScheduleSegment, nadir_reference
from ground.orbit import MU_EARTH_M3_S2, OrbitConfig, orbit_rv
from ground.satellite import load_satellite
from ground.scenario import available, load_scenario

ROOT = Path(__file__).resolve().parents[2]
SAT = ROOT / "ground" / "scenarios" / "satellite-journal.yaml"


def test_orbit_circular_radius_rate_and_two_body_acceleration():
    el = OrbitConfig().elements()
    r = np.zeros(3); v = np.zeros(3)
    n = math.sqrt(MU_EARTH_M3_S2 / 6878e3 ** 3)
    assert n == pytest.approx(1.1068e-3, rel=1e-4)
    orbit_rv(0.0, el, r, v)
    assert np.linalg.norm(r) == pytest.approx(6878e3, rel=1e-12)
    assert abs(r @ v) < 1e-6 * np.linalg.norm(r) * np.linalg.norm(v)
    # finite-difference acceleration equals -mu r / r^3 (independent check of the motion)
    h = 1.0
    rp = np.zeros(3); rm = np.zeros(3); tmp = np.zeros(3)
    orbit_rv(100.0 + h, el, rp, tmp); orbit_rv(100.0 - h, el, rm, tmp); orbit_rv(100.0, el, r, v)
    acc = (rp - 2 * r + rm) / h ** 2
    assert np.allclose(acc, -MU_EARTH_M3_S2 * r / np.linalg.norm(r) ** 3, rtol=1e-5)
    # inclination of the angular momentum
    hv = np.cross(r, v)
    assert math.acos(hv[2] / np.linalg.norm(hv)) == pytest.approx(0.8901, abs=1e-9)


def test_orbit_elliptic_matches_numerical_two_body():
    oc = OrbitConfig(e=0.1, a_m=7500e3, nu0_rad=2.0)
    el = oc.elements()
    r0 = np.zeros(3); v0 = np.zeros(3)
    orbit_rv(0.0, el, r0, v0)
    sol = solve_ivp(lambda t, y: np.concatenate([y[3:], -MU_EARTH_M3_S2 * y[:3] / np.linalg.norm(y[:3]) ** 3]),
                    (0, 3000.0), np.concatenate([r0, v0]), rtol=1e-12, atol=1e-6)
    r = np.zeros(3); v = np.zeros(3)
    orbit_rv(3000.0, el, r, v)
    assert np.linalg.norm(r - sol.y[:3, -1]) < 1e-2       # metres, after 3000 s


def _dcm(s):
    ss = s @ s
    S = np.array([[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]])
    return np.eye(3) + (8 * S @ S - 4 * (1 - ss) * S) / (1 + ss) ** 2


def test_nadir_frame_axes_rates_and_mrp():
    el = OrbitConfig().elements()
    r = np.zeros(3); v = np.zeros(3)
    orbit_rv(500.0, el, r, v)
    C = np.zeros((3, 3)); s = np.zeros(3); w = np.zeros(3); dw = np.zeros(3)
    nadir_reference(r, v, C, s, w, dw)
    assert np.allclose(C[2], r / np.linalg.norm(r))
    assert np.allclose(C[1], np.cross(r, v) / np.linalg.norm(np.cross(r, v)))
    assert np.allclose(C @ C.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(C) == pytest.approx(1.0)
    assert np.allclose(_dcm(s), C, atol=1e-12)          # the MRP encodes [RN]
    assert s @ s <= 1.0
    assert w[1] == pytest.approx(math.sqrt(MU_EARTH_M3_S2 / 6878e3 ** 3), rel=1e-9)
    assert abs(dw[1]) < 1e-15
    # omega_RN_R agrees with a finite difference of [RN]: dC/dt = -[w x] C
    r2 = np.zeros(3); v2 = np.zeros(3); C2 = np.zeros((3, 3))
    orbit_rv(500.01, el, r2, v2)
    nadir_reference(r2, v2, C2, np.zeros(3), np.zeros(3), np.zeros(3))
    W = -(C2 - C) / 0.01 @ C.T
    assert np.allclose([W[2, 1], W[0, 2], W[1, 0]], w, atol=1e-8)


def test_schedule_switches_at_the_data_times():
    g = Guidance((ScheduleSegment(0.0, "inertial"), ScheduleSegment(720.0, "nadir"),
                  ScheduleSegment(1440.0, "inertial"), ScheduleSegment(2000.0, "nadir")))
    r = np.zeros(3); v = np.zeros(3)
    seen = []
    for t in (0.0, 719.9, 720.0, 1439.9, 1440.0, 1999.9, 2000.0, 3999.9):
        orbit_rv(t, OrbitConfig().elements(), r, v)
        g.update(t, r, v)
        seen.append(g.mode)
        if g.mode == 0:
            assert not np.any(g.sigma_RN) and not np.any(g.omega_RN_R)
    assert seen == [0, 0, 1, 1, 0, 0, 1, 1]
    assert g.switch_times_s == [720.0, 1440.0, 2000.0]


def _sat_text(inertia="[[0.4333, 0, 0], [0, 0.7042, 0], [0, 0, 0.7042]]",
              axes="[[0.5774, 0.5774, 0.5774], [-0.5774, 0.5774, 0.5774], [0.5774, -0.5774, 0.5774], [-0.5774, -0.5774, 0.5774]]"):
    return f"""inertia_kg_m2: {inertia}
wheels:
  spin_axes: {axes}
  inertia_kg_m2: 5.7296e-5
  max_torque_Nm: 0.02
  max_speed_rad_s: 1047.2
initial:
  mrp: [0, 0, 0]
  omega_rad_s: [0.0017, 0.0087, 0.0017]
  wheel_speed_rad_s: [0, 0, 0, 0]
"""


@pytest.mark.parametrize("kw, key, line, words", [
    (dict(inertia="[[0.4333, 0, 0], [0, 0.7042, 0], [0, 0, 0]]"), "inertia_kg_m2", 1, "singular"),
    (dict(axes="[[1, 0, 0], [0, 1, 0], [0.7071, 0.7071, 0], [-1, 0, 0]]"), "wheels.spin_axes", 3, "span"),
    (dict(axes="[[1, 0, 0], [0, 2, 0], [0, 0, 1], [0.5774, 0.5774, 0.5774]]"), "wheels.spin_axes[1]", 3, "unit"),
])
def test_bad_satellite_file_names_file_key_and_line(tmp_path, kw, key, line, words):
    p = tmp_path / "sat.yaml"
    p.write_text(_sat_text(**kw))
    with pytest.raises(ConfigError) as ei:
        load_satellite(p)
    e = ei.value
    assert e.file == str(p) and e.key == key and e.line == line and words in e.reason


def test_shipped_scenarios_load_and_match_design():
    names = available()
    for want in ["journal-case1", "journal-case2", "journal-case3", "journal-case4", "journal-case5",
                 "paper-hil", "paper-hil-seed-gains"]:
        assert want in names
    c1 = load_scenario("journal-case1")
    assert c1.controller.K == 0.5 and c1.controller.k_icl == 10.0 and c1.n_wheels == 4
    assert [s.start_s for s in c1.file.schedule] == [0, 720, 1440, 2000] and c1.file.duration_s == 4000
    assert c1.controller.wheel_inertia_kg_m2 == pytest.approx(5.7296e-5)
    hil = load_scenario("paper-hil")
    assert np.allclose(hil.satellite.J(), np.diag([0.30, 0.42, 0.42]))
    assert hil.controller.K == 0.01 and hil.controller.k_icl == 10.0 and hil.flight.command.mode == "velocity"
    assert hil.controller.max_torque_Nm == 0.05
    assert list(hil.satellite.initial.wheel_speed_rad_s) == [100, -100, -100, 100]
    assert load_scenario("paper-hil-seed-gains").controller.k_icl == 1.0
    assert load_scenario("journal-case3").n_wheels == 6


def test_bad_scenario_key_names_line(tmp_path):
    text = (ROOT / "ground/scenarios/journal-case1.yaml").read_text().replace("K: 0.5", "K: -0.5")
    p = tmp_path / "bad.yaml"
    (tmp_path / "satellite-journal.yaml").write_text(SAT.read_text())
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_scenario(str(p))
    assert ei.value.key == "controller.K" and ei.value.line == text.splitlines().index("  K: -0.5") + 1


def test_report_metrics_from_synthetic_series(tmp_path):
    from ground.report.run import compute_metrics
    from ground.timeseries import TimeSeries
    n = 4
    dt = 0.1
    t = np.arange(0, 4000 + dt / 2, dt)
    ts = TimeSeries(n, t.size)
    phi = np.array([1.0, 1.0, 0.0, 1.0])
    for k, tk in enumerate(t):
        lam = 1e-6 if tk >= 700.0 else 1e-9
        th = phi + np.array([0.02, -0.02, 0.01, 0.0]) if tk >= 1000 else np.ones(n)
        s = np.array([0.5 * math.exp(-(tk - 720) / 20.0), 0, 0]) if tk >= 720 else np.zeros(3)
        u = np.array([1e-3, 1e-3, 2e-3 if tk < 1000 else 1e-4, 1e-3])
        ts.record(tk, 0.0, np.zeros(6 + n), s, np.zeros(3), u, u, th, phi, lam, float(lam >= 1e-7), np.zeros(3))
    base = TimeSeries(n, t.size)
    for k, tk in enumerate(t):
        base.record(tk, 0.0, np.zeros(6 + n), np.zeros(3), np.zeros(3), np.full(n, 2e-3), np.zeros(n),
                    np.ones(n), phi, 0.0, 0.0, np.zeros(3))
    m = compute_metrics(ts, 1e-7, 730.0, [720.0], 4000.0, baseline=base, max_torque_Nm=0.02)
    assert m["lambda_cross_time_s"] == pytest.approx(700.0)
    assert m["window_start_s"] == pytest.approx(1430.0)
    assert m["mean_error_degraded_pct"] == pytest.approx(1.0)
    assert m["mean_error_healthy_pct"] == pytest.approx((2 + 2 + 0) / 3)
    assert m["max_torque_degraded_pct"] == pytest.approx(5.0)
    assert m["degraded_wheels"] == [3]
    assert m["peak_error_after_switch"][0] == pytest.approx(0.5)
    assert m["settle_after_switch_s"][0] == pytest.approx(20 * math.log(50), abs=0.11)


def test_run_hil_mode_needs_a_flight_address(tmp_path):
    """--mode hil talks to a service already running elsewhere: without --flight it refuses."""
    r = subprocess.run([sys.executable, "-m", "ground.cli", "run", "--scenario", "journal-case1", "--mode", "hil",
                        "--out", str(tmp_path / "x")], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "--flight HOST:PORT" in r.stderr
    assert not (tmp_path / "x" / "metrics.json").exists()
