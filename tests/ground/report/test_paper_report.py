"""`groundsim report journal` in CI size (every case shortened to 800 s): the table's shape,
the journal's numbers taken from the scenario files (not invented: null with a reason where the
journal's value is not available), the per-wheel torque metric, and every figure written."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[3]
CASES = [f"journal-case{i}" for i in range(1, 6)]
FIGURES = ["error_mrp.png", "body_rates.png", "wheel_speeds.png", "lambda.png", "theta_hat.png", "torques.png"]
TABLE3 = ["lambda_cross_time_s", "mean_error_degraded_pct", "mean_error_healthy_pct"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("journal")
    r = subprocess.run([sys.executable, "-m", "ground.cli", "report", "journal", "--out", str(out),
                        "--duration", "800"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr + r.stdout
    return out, json.loads((out / "table.json").read_text())


def test_table_shape_and_journal_numbers_from_the_scenarios(report):
    out, table = report
    assert list(table) == CASES
    for case in CASES:
        ref = yaml.safe_load((ROOT / f"ground/scenarios/{case}.yaml").read_text()).get("reference", {})
        t = table[case]
        for k in TABLE3 + ["peak_error_after_switch", "settle_after_switch_s", "theta_hat_final"]:
            assert k in t, (case, k)
        for k, e in t.items():
            assert {"ours", "journal", "window_s"} <= set(e), (case, k)
            if e["window_s"] is None:                # the metric window starts after the run's end
                assert e["ours"] is None, (case, k)
            else:
                a, b = e["window_s"]
                assert 0.0 <= a <= b <= 800.0 + 1e-9
            if e["journal"] is None:
                assert e["note"], (case, k)          # why the journal's value is missing
                assert e["within_tolerance"] is None
        for k in TABLE3:
            assert t[k]["journal"] == ref.get(k)     # the journal's number is the scenario's reference
    assert table["journal-case1"]["mean_error_degraded_pct"]["journal"] == 1.38
    assert table["journal-case1"]["max_torque_degraded_pct_wheel3"]["journal"] == 6.46
    assert table["journal-case1"]["lambda_cross_time_s"]["ours"] == pytest.approx(720.0, abs=150.0)
    # 800 s: the window (lambda crossing + 730 s) is past the end, so there is no error number
    assert table["journal-case1"]["mean_error_degraded_pct"]["ours"] is None


def test_torque_metric_per_degraded_wheel(report):
    _, table = report
    per = {c: sorted(k for k in table[c] if k.startswith("max_torque_degraded_pct_wheel")) for c in CASES}
    assert per["journal-case1"] == ["max_torque_degraded_pct_wheel3"]
    assert per["journal-case3"] == ["max_torque_degraded_pct_wheel2", "max_torque_degraded_pct_wheel5"]
    assert per["journal-case4"] == ["max_torque_degraded_pct_wheel1", "max_torque_degraded_pct_wheel4"]
    assert "failed" in table["journal-case3"]["max_torque_degraded_pct_wheel2"]["note"]
    assert "partly degraded" in table["journal-case3"]["max_torque_degraded_pct_wheel5"]["note"]


def test_every_figure_is_written_and_not_blank(report):
    import matplotlib.image as mpimg
    out, _ = report
    for case in CASES:
        for f in FIGURES:
            p = out / case / f
            assert p.stat().st_size > 0, p
            img = mpimg.imread(p)
            assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
            assert float(np.std(img[..., :3])) > 0.01, p     # something is drawn


def test_markdown_states_window_faults_and_case2(report):
    out, _ = report
    md = (out / "table.md").read_text()
    for case in CASES:
        assert f"## {case}" in md
    assert md.count("Metric window:") == 5
    assert md.count("journal's exact fault values were not available") == 3      # cases 3, 4, 5
    assert "does not converge" in md and "proportional to the tracking error r" in md


def test_case5_during_the_decay_figure_and_windows(report):
    """Case 5's tracking figure is drawn and its per-window |theta_hat_3 - phi_3| are the run's own,
    recomputed here from timeseries.csv (800 s: the window 500-1000 s is cut at the run's end)."""
    import csv
    import matplotlib.image as mpimg
    out, _ = report
    img = mpimg.imread(out / "journal-case5" / "case5_tracking.png")
    assert img.shape[0] > 100 and float(np.std(img[..., :3])) > 0.01
    s5 = json.loads((out / "journal-case5" / "case5.json").read_text())
    rows = list(csv.DictReader((out / "journal-case5" / "timeseries.csv").open()))
    t = np.array([float(r["time_s"]) for r in rows])
    e = np.abs(np.array([float(r["theta_hat3"]) - float(r["phi3"]) for r in rows]))
    w = t >= 500.0
    this = s5["tracking_windows"]["this law"]
    assert [x["window_s"] for x in this] == [[500.0, 1000.0]]
    assert this[0]["max"] == pytest.approx(e[w].max(), rel=1e-6) and this[0]["mean"] == pytest.approx(e[w].mean(), rel=1e-6)
    assert len(s5["tracking_windows"]) == 3                  # this law, the fixed-memory law, no excitation
    md = (out / "table.md").read_text()
    assert "During the decay" in md and "Cost of the excitation per window" in md


def test_seed_report_short(tmp_path):
    """`groundsim report seed` in CI size: 30 s lockstep runs, a 4 s real-time profiled run. The
    timing table comes from flightsw-profile against the running service: the controller count is
    the real-time run's control steps (4 s at 10 Hz), CPU rows are this machine's cores."""
    import psutil
    out = tmp_path / "seed"
    r = subprocess.run([sys.executable, "-m", "ground.cli", "report", "seed", "--out", str(out), "--duration", "30",
                        "--profile-seconds", "4", "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr + r.stdout
    t2 = json.loads((out / "table2.json").read_text())
    ours, seed = t2["ours"], t2["seed"]
    assert seed["controller_execution_time_ms"] == {"mean": 3.86, "max": 6.62, "std": 0.20}
    c = ours["controller_execution_time_ms"]
    # 4 s of real time at the 10 Hz control rate: never more than 40 (+2 at the window's edges);
    # fewer only if a loaded machine made the service miss ticks (missed ticks are not replayed)
    assert 0 < c["count"] <= 42, c
    assert 0.0 < c["mean"] <= c["max"] and c["std"] >= 0.0
    assert len(ours["cpu_percent"]) == psutil.cpu_count()
    assert all(0.0 <= v["mean"] <= 100.0 for v in ours["cpu_percent"].values())
    # (idle <= running is not asserted: on a shared machine other processes move system memory)
    for k in ("idle", "running"):
        assert 0.0 < ours["memory_percent"][k]["mean"] <= ours["memory_percent"][k]["max"] <= 100.0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"paper-hil", "paper-hil-seed-gains", "hil-a", "hil-b-commanded", "hil-b-measured-speed",
                            "hil-b-measured-current", "current-mode-hil-a"}
    assert all(s["status"] in ("ok", "failed") for s in summary.values())
    assert summary["paper-hil"]["status"] == "ok" and summary["paper-hil"]["duration_s"] == pytest.approx(30.0)
    import matplotlib.image as mpimg
    for f in ("health.png", "lambda.png", "hil_a_wheel_speeds.png", "hil_b_methods.png", "deadband.png"):
        img = mpimg.imread(out / f)
        assert img.shape[0] > 100 and float(np.std(img[..., :3])) > 0.01, f
    md = (out / "seed.md").read_text()
    assert "3.86" in md and "controller execution time" in md
