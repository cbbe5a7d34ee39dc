"""A wheel log longer than the fit's cap (``LONG_LOG_FIT_ROWS``, lowered here so that the test
log is short): fitted on its first LONG_LOG_FIT_ROWS rows, judged on the third as many after
them, and the later rows are read and checked but not fitted: the result is the result of the
log cut after those rows, even where the later rows hold a different wheel."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from identify_gen import wheel_log, wheel_model_yaml, write_csv  # noqa: E402

from ground.identify import cli  # noqa: E402
from ground.identify.logs import LogError  # noqa: E402

CAP = 3000


def test_a_long_log_is_fitted_on_its_first_rows_and_judged_on_the_next(tmp_path, monkeypatch):
    log, cut, model = tmp_path / "long.csv", tmp_path / "cut.csv", tmp_path / "model.yaml"
    wheel_model_yaml(model, "velocity")
    cols = wheel_log(log, "velocity", {2: [{"name": "coulomb_friction",
                                            "parameters": {"torque_Nm": 1e-3}}]},
                     n_wheels=2, duration_s=600.0)
    n_use = CAP + CAP // 3
    # after the rows the fit and the held-out errors use, wheel 1's current halves (with every
    # row fitted, that gave 3 unexplained entries on wheel 1 and a held-out current error of
    # 0.0070 A against 0.0050)
    later = {k: v.copy() for k, v in cols.items()}
    later["rw1_current_A"][n_use:] *= 0.5
    write_csv(log, later)
    write_csv(cut, {k: v[:n_use] for k, v in cols.items()})
    monkeypatch.setattr(cli, "LONG_LOG_FIT_ROWS", CAP)
    r_long = cli.identify(log, model)
    r_cut = cli.identify(cut, model)
    t = cols["time_s"]
    assert r_long["held_out"]["from_s"] == pytest.approx(t[CAP], abs=1e-6)
    assert r_long["held_out"]["to_s"] == pytest.approx(t[n_use - 1], abs=1e-6)
    assert r_long["held_out"]["fraction"] == pytest.approx((n_use - CAP) / t.size)
    assert "long log" in r_long["held_out"]["note"]
    assert [(e["name"], e["wheel"]) for e in r_long["effects"]] == [("coulomb_friction", 2)]
    assert abs(r_long["effects"][0]["parameters"]["torque_Nm"] - 1e-3) < 0.05e-3
    # what was fitted and judged is the cut log's, number for number
    assert r_long["effects"] == r_cut["effects"]
    assert r_long["error_after"] == r_cut["error_after"]
    assert r_long["noise"] == r_cut["noise"] and r_long["unexplained"] == r_cut["unexplained"]


def test_a_bad_cell_after_the_fitted_rows_is_still_refused(tmp_path, monkeypatch):
    log, model = tmp_path / "long.csv", tmp_path / "model.yaml"
    wheel_model_yaml(model, "velocity")
    cols = wheel_log(log, "velocity", {}, n_wheels=2, duration_s=600.0)
    cols["rw2_velocity_rad_s"][11000] = np.inf
    write_csv(log, cols)
    monkeypatch.setattr(cli, "LONG_LOG_FIT_ROWS", CAP)
    with pytest.raises(LogError) as e:
        cli.identify(log, model)
    assert e.value.line == 11002 and e.value.column == "rw2_velocity_rad_s"
