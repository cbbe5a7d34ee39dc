"""Logging conventions are fitted before effects (ground/identify/conventions.py), and the
catch-all entry's dominant frequency is each series' own."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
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


def _wheel_map(path, n_wheels, extra=""):
    wheels = "".join(f"    - {{command: rw{i}_cmd_velocity_rad_s, velocity: rw{i}_velocity_rad_s, "
                     f"current: rw{i}_current_A}}\n" for i in range(1, n_wheels + 1))
    path.write_text("columns:\n  time: {column: time_s, unit: s}\n  wheels:\n" + wheels
                    + "  command: {unit: rad/s}\n" + extra)


def _effects(r):
    return {(e["name"], e["wheel"]): e["parameters"] for e in r["effects"]}


def test_a_stated_convention_gives_the_same_effects_and_says_who_stated_it(tmp_path):
    # a log whose rows hold the measurement a period later, with a Coulomb on wheel 2:
    # identified with the conventions fitted, fixed by the model file (the reported names),
    # and fixed by a column map (the short names)
    log, model, cmap = tmp_path / "log.csv", tmp_path / "model.yaml", tmp_path / "map.yaml"
    tm.wheel_log(log, "velocity", {2: {"coulomb": 1e-3}}, n_wheels=2, duration_s=120.0, seed=7,
                 alignment="own_row")
    tm.wheel_model(model, "velocity")
    fitted = identify(log, model)
    model.write_text(model.read_text() + "  conventions: {speed_alignment_periods: 1.0, "
                     "current_alignment_periods: 1.0, speed_sample: sample}\n")
    by_model = identify(log, model)
    tm.wheel_model(model, "velocity")
    _wheel_map(cmap, 2, "conventions: {alignment_periods: 1, speed: sample, current: sampled}\n")
    by_map = identify(log, model, columns=cmap)
    want = _effects(fitted)
    assert list(want) == [("coulomb_friction", 2)]
    assert want[("coulomb_friction", 2)]["torque_Nm"] == pytest.approx(1e-3, rel=0.05)
    for r, who in ((by_model, "the model file"), (by_map, "the columns map")):
        got = _effects(r)
        assert list(got) == list(want)
        assert got[("coulomb_friction", 2)]["torque_Nm"] == pytest.approx(
            want[("coulomb_friction", 2)]["torque_Nm"], rel=0.05)
        c = r["conventions"]
        assert c["speed_alignment_periods"]["value"] == 1.0
        assert c["current_alignment_periods"]["value"] == 1.0
        ev = c["speed_alignment_periods"]["evidence"]
        assert ev["fixed_by"] == who and "not fitted" in ev["note"]
        assert ev["contradicted_by_data"] is False and r["conventions_contradicted"] == []


def test_a_wrong_stated_convention_is_reported_not_silently_accepted(tmp_path):
    log, model, cmap = tmp_path / "log.csv", tmp_path / "model.yaml", tmp_path / "map.yaml"
    tm.wheel_log(log, "velocity", {}, n_wheels=2, duration_s=60.0, seed=6, alignment="own_row")
    tm.wheel_model(model, "velocity")
    # the rows are a period late; the map says they are not
    _wheel_map(cmap, 2, "conventions: {alignment_periods: 0}\n")
    r = identify(log, model, columns=cmap)
    ev = r["conventions"]["speed_alignment_periods"]["evidence"]
    assert r["conventions"]["speed_alignment_periods"]["value"] == 0.0     # used as stated ...
    assert ev["contradicted_by_data"] is True                               # ... and reported
    assert ev["fitted_value"] == pytest.approx(1.0, abs=0.02)
    assert ev["objective_gain_if_fitted"] > 1000.0
    assert "speed_alignment_periods" in r["conventions_contradicted"]
    assert "the data disagree" in ev["note"]


@pytest.mark.parametrize("text,key", [
    ("conventions: {speed: averaged}\n", "conventions.speed"),
    ("conventions: {alignment: 1}\n", "conventions.alignment"),
    ("conventions: {alignment_periods: late}\n", "conventions.alignment_periods"),
])
def test_a_stated_convention_is_checked(tmp_path, text, key):
    from flightsw.configschema import ConfigError
    from ground.identify.columns import load_column_map
    cmap = tmp_path / "map.yaml"
    _wheel_map(cmap, 1, text)
    with pytest.raises(ConfigError) as e:
        load_column_map(cmap)
    assert e.value.key == key
