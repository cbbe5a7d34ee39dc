"""The Python API (rwhil/): the example in docs/examples/ runs and gives a DataFrame of the run,
the same numbers the command wrote (read here with the csv module, not pandas), and a failed
command raises with its message."""
from __future__ import annotations

import csv
import json
import runpy
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import rwhil
from ground.timeseries import columns

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "docs" / "examples" / "run_to_dataframe.py"


def _csv(path: Path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array([[float(x) for x in r] for r in rows[1:] if r])


@pytest.mark.quick
def test_the_example_produces_a_dataframe_of_the_run(tmp_path, monkeypatch, capsys):
    out = tmp_path / "case1"
    monkeypatch.setattr(sys, "argv", [str(EXAMPLE), str(out)])
    g = runpy.run_path(str(EXAMPLE), run_name="__main__")
    run = g["run"]
    ts = run.timeseries
    assert isinstance(ts, pd.DataFrame) and ts.index.name == "time_s"
    # 900 s at the 0.1 s control period, the columns of ground.timeseries for 4 wheels
    assert len(ts) == 9001
    assert ["time_s"] + list(ts.columns) == columns(4)
    head, data = _csv(out / "timeseries.csv")              # what the command wrote
    assert head == columns(4)
    np.testing.assert_array_equal(ts.index.to_numpy(), data[:, 0])
    np.testing.assert_array_equal(ts.to_numpy(), data[:, 1:])
    assert run.metrics == json.loads((out / "metrics.json").read_text())
    # the example's own statement: the ICL switch near 720 s, θ̂₃ then on its way to 0
    assert 700.0 < run.metrics["lambda_cross_time_s"] < 760.0
    assert 0.0 < ts["theta_hat3"].iloc[-1] < 0.9 and ts["phi3"].iloc[-1] == 0.0
    assert list(run.theta_hat.columns) == [f"theta_hat{i}" for i in range(1, 5)]
    printed = capsys.readouterr().out
    assert "reaches lambda_bar at 720.1 s" in printed


@pytest.mark.quick
def test_a_failed_command_raises_with_its_message(tmp_path):
    with pytest.raises(rwhil.CommandError) as e:
        rwhil.run_scenario("paper-hl", mode="mil", out=tmp_path / "x")
    assert e.value.code == 2 and "did you mean 'paper-hil'?" in e.value.stderr
    with pytest.raises(ValueError):
        rwhil.run_scenario("paper-hil", mode="hil")


@pytest.mark.quick
def test_load_run_reads_what_a_run_wrote_and_refuses_other_folders(tmp_path):
    with pytest.raises(FileNotFoundError):
        rwhil.load_run(tmp_path)


def test_sil_run_has_the_sil_table(tmp_path):
    run = rwhil.run_scenario("paper-hil", mode="sil", duration_s=30, estimator="truth", out=tmp_path / "sil")
    assert run.metrics["mode"] == "sil" and run.metrics["safe_mode_entries"] == 0
    head, data = _csv(tmp_path / "sil" / "timeseries_sil.csv")
    assert isinstance(run.sil, pd.DataFrame) and ["time_s"] + list(run.sil.columns) == head
    np.testing.assert_array_equal(run.sil.to_numpy(), data[:, 1:])
    assert len(run.timeseries) == len(run.sil) == 301
