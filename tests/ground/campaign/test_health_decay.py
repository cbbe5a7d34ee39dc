"""The health-decay study: the grid distribution of campaign SPECs, the tracking metrics of a run
against values computed here, and the shipped SPEC's summary (lag table, lag-against-decay-rate plot)
from a short real campaign."""
from __future__ import annotations

import csv
import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from flightsw.configschema import ConfigError

ROOT = Path(__file__).resolve().parents[3]


def _spec(tmp: Path, runs: int, **params) -> Path:
    spec = {"name": "g", "scenario": "journal-case1", "runs": runs, "seed": 3, "parameters": params}
    p = tmp / "g.yaml"
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    return p


def test_grid_is_a_full_factorial_in_spec_order(tmp_path):
    from ground.campaign.spec import draw_run, load_campaign
    camp = load_campaign(_spec(tmp_path, 12,
                               **{"fault_injection[0].wheel": {"dist": "grid", "values": [1, 2, 3]},
                                  "fault_injection[0].value": {"dist": "grid", "values": [0.1, 0.6]},
                                  "controller.K": {"dist": "uniform", "low": 0.4, "high": 0.6}}))
    combos = []
    for k in range(12):
        scen, _, _, cols = draw_run(camp, k)
        f = scen["fault_injection"][0]
        assert (f["wheel"], f["value"]) == ([1, 2, 3][k % 3], [0.1, 0.6][(k // 3) % 2])   # first key fastest
        assert cols["fault_injection[0].wheel"] == f["wheel"]
        combos.append((f["wheel"], f["value"]))
    assert sorted(combos[:6]) == sorted(itertools.product([1, 2, 3], [0.1, 0.6]))      # every one once
    assert combos[6:] == combos[:6]                                                      # then again
    with pytest.raises(ConfigError, match="low"):
        load_campaign(_spec(tmp_path, 2, **{"controller.K": {"dist": "grid", "values": [0.4], "low": 0.1}}))


def test_tracking_metrics_against_a_hand_made_series():
    """A ramp of wheel 2 from 1 to 0.4 over 100 s from t = 50 s, theta_hat lagging it by 20 s, lambda
    crossing at 30 s, one guidance switch at 60 s: rate 0.006 1/s, lag 0.12, and the hold attitude error
    the largest |sigma_BR| outside [60 s, 360 s)."""
    from ground.report.run import HOLD_AFTER_SWITCH_S, compute_metrics
    from ground.timeseries import TimeSeries
    n, dt = 4, 0.5
    t = np.arange(0.0, 500.0 + dt / 2, dt)
    ts = TimeSeries(n, t.size)
    ramp = lambda x: np.clip(1.0 - 0.6 * (x - 50.0) / 100.0, 0.4, 1.0)           # noqa: E731
    sig_norm = np.where((t >= 60.0) & (t < 60.0 + HOLD_AFTER_SWITCH_S), 0.5, 1e-4 * (1 + np.sin(t / 7.0)))
    for k, x in enumerate(t):
        phi = np.ones(n); phi[1] = ramp(x)
        th = np.ones(n); th[1] = ramp(x - 20.0)
        lam = 1.0 if x >= 30.0 else 0.0
        s = np.array([sig_norm[k], 0.0, 0.0])
        ts.record(float(x), 0.0, np.zeros(3 + 3 + n), s, np.zeros(3), np.zeros(n), np.zeros(n), th, phi,
                  lam, lam, np.zeros(3))
    m = compute_metrics(ts, 0.5, 0.0, [60.0], float(t[-1]))
    assert m["degraded_decay_rate_max_per_s"] == pytest.approx(0.006, rel=1e-9)
    assert m["degraded_max_error_after_lambda"] == pytest.approx(0.12, rel=1e-9)
    hold = (t >= 30.0) & ~((t >= 60.0) & (t < 60.0 + HOLD_AFTER_SWITCH_S))
    assert m["attitude_error_max_in_holds_after_lambda"] == pytest.approx(sig_norm[hold].max(), rel=1e-12)
    assert m["attitude_error_max_in_holds_after_lambda"] < 3e-4           # the slew's 0.5 left out


def test_shipped_spec_covers_every_decay_once():
    from ground.campaign.spec import draw_run, load_campaign
    camp = load_campaign(ROOT / "campaigns/health-decay.yaml")
    seen = set()
    for k in range(camp.file.runs):
        scen, _, _, _ = draw_run(camp, k)
        f = scen["fault_injection"][0]
        assert (f["kind"], f["wheel"], scen["duration_s"]) == ("ramp", 3, 5000)
        assert f["start_s"] + f["duration_s"] <= scen["duration_s"]      # the decay ends inside the run
        seen.add((f["value"], f["start_s"], f["duration_s"]))
    assert len(seen) == camp.file.runs == 36


@pytest.mark.slow
def test_short_study_summary_has_the_lag_table_and_plot(tmp_path):
    """Two short runs of the study (fast and slow decay from 1000 s, 1600 s runs) through the CLI: the
    summary's lag column is the runs' own metric, the faster decay lags more, and the plot exists."""
    spec = yaml.safe_load((ROOT / "campaigns/health-decay.yaml").read_text())
    spec["runs"] = 2
    spec["parameters"]["duration_s"] = {"dist": "fixed", "value": 1600}
    spec["parameters"]["fault_injection[0].start_s"] = {"dist": "fixed", "value": 1000}
    spec["parameters"]["fault_injection[0].value"] = {"dist": "fixed", "value": 0.5}
    spec["parameters"]["fault_injection[0].duration_s"] = {"dist": "grid", "values": [100, 500]}
    spec["scenario"] = str(ROOT / "ground/scenarios/journal-case5.yaml")
    p = tmp_path / "hd.yaml"
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "ground.cli", "campaign", str(p), "--out", str(out), "--workers", "1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    rows = {int(x["run"]): x for x in csv.DictReader((out / "results.csv").open())}
    lag = {k: float(rows[k]["degraded_max_error_after_lambda"]) for k in rows}
    rate = {k: float(rows[k]["degraded_decay_rate_max_per_s"]) for k in rows}
    assert rate[0] == pytest.approx(0.5 / 100, rel=1e-6) and rate[1] == pytest.approx(0.5 / 500, rel=1e-6)
    assert lag[0] > lag[1] > 0.0
    text = (out / "summary.md").read_text()
    assert "## Tracking a changing health" in text
    for k in rows:
        assert f"| {rate[k]:.3g} | {lag[k]:.4f} |" in text
    assert (out / "plots/lag_vs_decay_rate.png").stat().st_size > 10_000
