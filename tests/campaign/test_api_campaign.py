"""rwhil.run_campaign: one DataFrame row per run, as results.csv holds them."""
import csv

import pandas as pd

import rwhil
from test_campaign import write_spec


def test_run_campaign_returns_one_row_per_run(tmp_path):
    spec = write_spec(tmp_path, name="api", runs=2, duration_s=100.0)
    r = rwhil.run_campaign(spec, out=tmp_path / "out", workers=1)
    assert isinstance(r.runs, pd.DataFrame) and len(r.runs) == 2
    with open(tmp_path / "out" / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(r.runs.columns) == list(rows[0])
    assert sorted(r.runs["run"].tolist()) == sorted(int(x["run"]) for x in rows) == [0, 1]
    assert set(r.runs["status"]) == {x["status"] for x in rows}
    assert "## " in r.summary
