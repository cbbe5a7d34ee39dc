"""Logging conventions are fitted before effects (ground/identify/conventions.py), and the
catch-all entry's dominant frequency is each series' own."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "ground" / "identify"))
import truth_models as tm  # noqa: E402

from ground.identify.cli import identify  # noqa: E402
from ground.identify.diagnose import dominant_frequency  # noqa: E402


def test_dominant_frequency_is_per_series_not_of_the_flattened_rows():
    t = np.arange(3000.0)
    f = 0.05
    rows = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), 0 * t]).ravel()
    assert dominant_frequency(rows, 1.0, series=3) == pytest.approx(f, abs=1 / 3000)


@pytest.mark.parametrize("mode", ["velocity", "current"])
@pytest.mark.parametrize("alignment,want", [("previous_row", 0.0), ("own_row", 1.0)])
def test_wheel_log_conventions_reported(tmp_path, mode, alignment, want):
    log, model = tmp_path / "log.csv", tmp_path / "model.yaml"
    tm.wheel_log(log, mode, {}, n_wheels=3, duration_s=120.0, seed=5, alignment=alignment)
    tm.wheel_model(model, mode)
    r = identify(log, model)
    c = r["conventions"]
    print(f"\n  {mode}/{alignment}: " + ", ".join(f"{k}={v['value']}" for k, v in c.items()))
    assert c["speed_alignment_periods"]["value"] == pytest.approx(want, abs=0.01)
    # both columns of a row are taken at the same time in these logs
    assert c["current_alignment_periods"]["value"] == pytest.approx(want, abs=0.03)
    assert c["speed_sample"]["value"] == "sample"
    assert r["effects"] == [] and r["unexplained"] == []


def test_model_file_fixes_a_convention(tmp_path):
    log, model = tmp_path / "log.csv", tmp_path / "model.yaml"
    tm.wheel_log(log, "velocity", {}, n_wheels=2, duration_s=60.0, seed=6, alignment="own_row")
    tm.wheel_model(model, "velocity")
    model.write_text(model.read_text() + "  conventions: {speed_alignment_periods: 1.0}\n")
    r = identify(log, model)
    c = r["conventions"]["speed_alignment_periods"]
    assert c["value"] == 1.0 and c["evidence"]["fixed_by_model"] is True
