"""Closed loop in one process over the real flight tasks (journal case 1, case 2, 6 wheels,
paper-hil). Skipped until flightsw.tasks.{controller,fault_injection,command_conversion} exist."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

for _m in ("flightsw.tasks.controller", "flightsw.tasks.fault_injection", "flightsw.tasks.command_conversion"):
    pytest.importorskip(_m, reason=f"{_m} not written yet")

from ground.mil import run_mil           # noqa: E402
from ground.report import compute_metrics   # noqa: E402
from ground.scenario import load_scenario   # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _metrics(name, **kw):
    sc = load_scenario(name)
    r = run_mil(sc, quiet=True)
    m = compute_metrics(r.ts, sc.controller.lambda_bar, sc.file.metrics.settle_s, r.switch_times_s,
                        sc.file.duration_s, max_torque_Nm=sc.satellite.wheels.max_torque_Nm)
    return sc, r, m


@pytest.fixture(scope="module")
def case1():
    """(scenario, run, metrics) of journal case 1: one MIL run shared by this module's tests."""
    return _metrics("journal-case1")


def test_case1_lambda_switch_near_720_s(case1):
    _, _, m = case1
    assert m["lambda_cross_time_s"] is not None and abs(m["lambda_cross_time_s"] - 720.0) <= 150.0


def test_case1_identifies_failed_wheel_by_1600_s(case1):
    _, r, _ = case1
    t = r.ts.col("time_s")
    th3 = r.ts.col("theta_hat3")
    assert th3[t >= 1600.0].max() < 0.05


def test_case1_table3_metrics_beat_the_journal(case1):
    """The journal's table 3 for case 1 (docs/design.md §3): degraded 1.38 %, max torque on the
    degraded wheel 6.46 % of the non-adaptive controller's; with theta_hat bounded to [0, 1]."""
    sc, r, _ = case1                     # the module's one case-1 run; the baseline is its own
    from ground.scenario import with_controller
    base = run_mil(with_controller(sc, gamma=0.0, k_icl=0.0), quiet=True)
    m = compute_metrics(r.ts, sc.controller.lambda_bar, sc.file.metrics.settle_s, r.switch_times_s,
                        sc.file.duration_s, baseline=base.ts, max_torque_Nm=sc.satellite.wheels.max_torque_Nm)
    assert m["mean_error_degraded_pct"] < 1.38
    assert m["max_torque_degraded_pct"] < 6.46


def test_case1_attitude_back_within_300_s_of_each_switch(case1):
    _, _, m = case1
    assert m["switch_times_s"] == [720.0, 1440.0, 2000.0]
    assert all(s is not None and s <= 300.0 for s in m["settle_after_switch_s"])
    assert all(p > 0.1 for p in m["peak_error_after_switch"])     # the switches really happened


def test_case1_healthy_estimation_error_below_2_pct_and_torques_in_limit(case1):
    sc, _, m = case1
    assert m["mean_error_healthy_pct"] < 2.0
    assert m["max_abs_torque_Nm"] <= sc.satellite.wheels.max_torque_Nm * (1 + 1e-12)


def test_case1_truth_momentum_consistent_with_delivered_torques(case1):
    # no external torque in case 1: inertial momentum of the truth is conserved through the loop
    sc, r, _ = case1
    from ground.dynamics import Propagator
    p0 = Propagator(sc.satellite.J(), sc.satellite.G(), sc.satellite.wheels.inertia_kg_m2,
                    sc.satellite.initial_state())
    H0 = p0.momentum_N()
    assert np.linalg.norm(r.prop.momentum_N() - H0) / np.linalg.norm(H0) < 1e-9


@pytest.fixture(scope="module")
def case5():
    """(scenario, run, metrics) of journal case 5, shared by this module's case-5 tests."""
    return _metrics("journal-case5")


def test_case5_tracks_the_health_while_it_decays(case5):
    """Wheel 3's health decays from 1 at 500 s to 0.2 at 2000 s: theta_hat_3 within 0.05 of phi_3(t)
    from 1000 s to the end, during the decay too (the truth read from the run's own phi column and
    recomputed here from the profile's closed form)."""
    from flightsw.tasks.fault_injection import phi_closed_form
    sc, r, _ = case5
    t = r.ts.col("time_s")
    th3, phi3 = r.ts.col("theta_hat3"), r.ts.col("phi3")
    f = sc.file.fault_injection[0]
    truth = np.array([phi_closed_form(f.kind, f.value, f.start_s, f.duration_s, f.period_s, x)[0] for x in t])
    np.testing.assert_allclose(phi3, truth, atol=1e-12)
    w = t >= 1000.0
    decaying = w & (t < f.start_s + f.duration_s)
    assert np.ptp(truth[decaying]) > 0.3                    # the health really changes in the window
    assert np.max(np.abs(th3[w] - truth[w])) <= 0.05


@pytest.mark.slow
def test_case5_tracks_the_changing_health_with_forgetting_and_null_motion_excitation(case1, case5):
    """Issue 17: wheel 3's health decays from 1 (500 s) to 0.2 (2000 s). Goal: theta_hat_3 within
    0.05 of phi_3(t) over the last 1000 s, the attitude no worse than case 1 after the switches,
    and the journal's variant (truncate + reset every 1000 s) on the same case does not track."""
    from ground.scenario import with_controller
    sc, r, m = case5
    assert sc.controller.icl_forgetting_s > 0 and sc.controller.null_excitation_rad_s > 0
    t = r.ts.col("time_s")
    last = t >= t[-1] - 1000.0
    th3, phi3 = r.ts.col("theta_hat3"), r.ts.col("phi3")
    assert phi3[-1] == pytest.approx(0.2, abs=1e-6) and phi3[t <= 500.0].min() == 1.0    # the health did change
    assert np.max(np.abs(th3[last] - phi3[last])) < 0.05
    _, _, m1 = case1
    assert m["settle_after_switch_s"] and all(s is not None and s < 300.0 for s in m["settle_after_switch_s"])
    for p5, p1 in zip(m["peak_error_after_switch"], m1["peak_error_after_switch"]):
        assert p5 <= 1.01 * p1
    s_br = np.linalg.norm(np.column_stack([r.ts.col(f"sigma_BR{j}") for j in (1, 2, 3)]), axis=1)
    assert s_br[last].max() < 0.01                      # the excitation keeps the final hold settled
    if sc.controller.null_excitation_residual_ref_Nm > 0:     # gated: off once the model explains the data
        from ground.paper_report import excitation_cost
        swing = excitation_cost(r.ts, r.ts, sc.controller.null_excitation_period_s)["with"]["wheel_speed_swing_rad_s"]
        assert swing < 0.01 * sc.controller.null_excitation_rad_s
    jv = with_controller(sc, icl_mode="truncate", reset_period_s=1000.0, icl_forgetting_s=0.0,
                         null_excitation_rad_s=0.0, icl_forgetting_min_s=0.0, icl_convergence_s=0.0)
    rj = run_mil(jv, quiet=True)
    assert np.max(np.abs(rj.ts.col("theta_hat3")[last] - rj.ts.col("phi3")[last])) > 0.05


@pytest.mark.slow
def test_case5_final_hold_attitude_no_worse_than_case1(case1, case5):
    """Max |sigma_BR| over the last 1000 s (the final nadir hold) of case 5 at most case 1's: with the
    residual-tied memory and the normalised gain theta_hat has converged before the hold, the gate
    has closed and the excitation moves no body (before them: 13x case 1's level)."""
    _, r5, _ = case5
    _, r1, _ = case1

    def final_hold_max(r):
        t = r.ts.col("time_s")
        s_br = np.linalg.norm(np.column_stack([r.ts.col(f"sigma_BR{j}") for j in (1, 2, 3)]), axis=1)
        return s_br[t >= t[-1] - 1000.0].max()
    assert final_hold_max(r5) <= final_hold_max(r1)


@pytest.mark.slow
def test_case2_without_icl_does_not_converge():
    _, _, m = _metrics("journal-case2")
    assert abs(m["theta_hat_final"][2] - 0.0) > 0.1


@pytest.mark.slow
def test_case3_six_wheels_identifies_both_degraded_wheels():
    _, _, m = _metrics("journal-case3")
    assert len(m["degraded_wheels"]) == 2
    for w in m["degraded_wheels"]:
        assert abs(m["theta_hat_final"][w - 1] - m["phi_final"][w - 1]) < 0.05


@pytest.mark.slow
def test_paper_hil_converges_and_seed_gains_slower():
    sc, _, m = _metrics("paper-hil")
    assert abs(m["theta_hat_final"][2] - 0.5) < 0.05
    assert m["max_abs_torque_Nm"] <= 0.05 * (1 + 1e-12)
    _, _, m1 = _metrics("paper-hil-seed-gains")
    assert abs(m1["theta_hat_final"][2] - 0.5) > abs(m["theta_hat_final"][2] - 0.5)


@pytest.mark.slow
def test_groundsim_run_writes_report(tmp_path):
    out = tmp_path / "rep"
    r = subprocess.run([sys.executable, "-m", "ground.cli", "run", "--scenario", "journal-case1", "--mode", "mil",
                        "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    for k in ("lambda_cross_time_s", "theta_hat_final", "mean_error_degraded_pct", "mean_error_healthy_pct",
              "max_torque_degraded_pct", "attitude_error_final", "wall_time_s", "realtime_ratio"):
        assert k in m
    assert m["max_torque_degraded_pct"] is not None and m["max_torque_degraded_pct"] < 100.0
    for f in ("timeseries.csv", "summary.md", "error_mrp.png", "lambda.png", "theta_hat.png", "torques.png"):
        assert (out / f).stat().st_size > 0
    assert r.stderr == ""          # not a TTY: no progress line
