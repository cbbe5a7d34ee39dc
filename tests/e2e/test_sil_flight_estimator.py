"""``groundsim run --estimator flight``: the attitude determined on the flight computer, end to
end (a real ``flightsw run`` subprocess in lockstep, the ground sending SENSORS over the
authenticated link, the flight's estimate logged from its ATTITUDE reports).

1. paper-hil, 4000 s, beside ``--estimator mekf`` with the same sensor seed: the attitude
   estimation error (RMS, and RMS in eclipse) within 10 % of the ground MEKF's, theta_hat
   within 0.05 of the truth, no safe-mode entry, every report of its own period.
2. The gyro stream stops for 2 s (``--sensor-fault gyro-outage``): safe mode with the
   estimator_starved reason, in the flight's telemetry and its event log, and back when the
   samples resume.
3. The magnetometer stuck at one vector (``--sensor-fault mag-stuck``): its updates rejected
   by the measurement gate (frozen-value check) and counted in the report, the estimate
   within bound, no safe mode.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.e2e.test_sil import groundsim, read_csv

THETA_TRUE = np.array([1.0, 1.0, 0.5, 1.0])       # paper-hil: wheel 3 at half effectiveness


def _events(out: Path) -> list[dict]:
    """The flight service's structlog events (its stdout, as groundsim keeps it)."""
    return [json.loads(line) for line in (out / "flight" / "flightsw.stdout.jsonl").read_text().splitlines()
            if line.startswith("{")]


@pytest.mark.slow
def test_paper_hil_on_board_estimate_is_as_good_as_the_ground_mekf(tmp_path):
    runs = {}
    for est in ("mekf", "flight"):
        out = tmp_path / est
        r = groundsim("run", "--estimator", est, "--seed", "0", "--out", str(out), "--quiet", "--no-plots",
                      timeout_s=1500.0)
        assert r.returncode == 0, r.stderr[-3000:]
        runs[est] = json.loads((out / "metrics.json").read_text())
    m, f = runs["mekf"]["estimation_error"], runs["flight"]["estimation_error"]
    for key in ("attitude_rms_deg", "attitude_rms_eclipse_deg"):
        assert abs(f[key] - m[key]) <= 0.10 * m[key], (key, f[key], m[key])
    assert f["eclipse_fraction"] > 0.3                  # the run has a real eclipse
    fl = runs["flight"]
    assert fl["estimator"] == "flight"
    assert np.abs(np.array(fl["theta_hat_final"]) - THETA_TRUE).max() < 0.05, fl["theta_hat_final"]
    assert fl["safe_mode_entries"] == 0 and fl["safe_mode_samples"] == 0
    h = fl["estimator_health"]
    assert h["periods_by_safe_reason"] == {"nominal": 40001}
    assert h["starved_entries"] == 0 and h["diverged_entries"] == 0 and h["initialisations"] == 1
    assert h["reports_not_of_their_period"] == 0 and h["reports"] == 40001
    # 4000 s of 2 Hz: 8001 magnetometer samples, the first one the TRIAD's, each other one
    # used or rejected, and counted
    assert h["mag_used"] + h["mag_rejected"] == 8000
    assert fl["rejected_packets"]["flight"] == 0 and fl["rejected_packets"]["ground"] == 0
    # the ground's copy of the control law, run on the estimate the ground logged (the flight's,
    # from its ATTITUDE report), gives the flight controller's torques and theta_hat exactly: the
    # logged estimate is the one the flight's controller used
    assert fl["parallel_check"] == {"max_abs_du_Nm": 0.0, "max_abs_dtheta": 0.0}
    # the on-board task's timing is in the flight's timing summary like every task's
    assert fl["flight_timing"]["counters"]["attitude: cycle"]["count"] >= 40001


def test_gyro_outage_is_safe_mode_with_its_reason_and_back(tmp_path):
    out = tmp_path / "run"
    r = groundsim("run", "--estimator", "flight", "--duration", "90", "--sensor-fault", "gyro-outage:60:62",
                  "--out", str(out), "--quiet", "--no-plots")
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    h = m["estimator_health"]
    assert h["ground"]["gyro_samples_withheld"] == 20
    assert h["starved_entries"] == 1 and h["diverged_entries"] == 0
    # starved from the 5th period without a sample (60.4 s) to 5 periods after they resume (62.4 s)
    starved = h["periods_by_safe_reason"].get("estimator_starved", 0)
    assert 18 <= starved <= 22, h["periods_by_safe_reason"]
    assert m["safe_mode_entries"] == 1
    ts = read_csv(out / "timeseries_sil.csv", ["time_s", "safe_mode"])
    safe_t = ts["time_s"][ts["safe_mode"] > 0]
    assert 60.3 <= safe_t.min() and safe_t.max() <= 62.7, (safe_t.min(), safe_t.max())
    assert ts["safe_mode"][ts["time_s"] > 63.0].max() == 0.0        # back
    ev = [e for e in _events(out) if e.get("event") in ("safe_mode_entered", "safe_mode_left")]
    assert [(e["event"], e["reason"]) for e in ev] == [("safe_mode_entered", "estimator_starved"),
                                                      ("safe_mode_left", "estimator_gyro_back")], ev
    assert "estimator_starved" in (out / "summary.md").read_text()


def test_stuck_magnetometer_rejected_counted_and_estimate_within_bound(tmp_path):
    out = tmp_path / "run"
    r = groundsim("run", "--estimator", "flight", "--duration", "200", "--sensor-fault", "mag-stuck:40",
                  "--out", str(out), "--quiet", "--no-plots")
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    h = m["estimator_health"]
    stuck = h["ground"]["mag_stuck_samples"]
    assert stuck == 2 * (200 - 40) + 1
    assert h["mag_rejected"] >= stuck, (h["mag_rejected"], stuck)     # every stuck sample
    assert h["mag_used"] + h["mag_rejected"] == 400          # 401 samples, the first one the TRIAD's
    assert m["safe_mode_entries"] == 0 and h["diverged_entries"] == 0
    ts = read_csv(out / "timeseries_sil.csv", ["time_s", "att_est_err_deg"])
    after = ts["time_s"] > 40.0
    assert ts["att_est_err_deg"][after].max() < 0.25, ts["att_est_err_deg"][after].max()


@pytest.mark.parametrize("args, says", [
    (["--estimator", "flight", "--sensor-fault", "gyro-outage:5"], "expected gyro-outage:FROM:TO"),
    (["--estimator", "flight", "--sensor-fault", "gyro-outage:9:3"], "expected gyro-outage:FROM:TO"),
    (["--estimator", "flight", "--sensor-fault", "mag-stuck:x"], "numbers expected"),
    (["--sensor-fault", "mag-stuck:3"], "only with --estimator flight"),
])
def test_bad_estimator_options_are_exit_2_with_the_reason(tmp_path, args, says):
    r = groundsim("run", *args, "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 2, (r.returncode, r.stderr[-500:])
    assert says in r.stderr
    assert not (tmp_path / "run").exists()
