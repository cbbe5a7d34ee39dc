"""Spacecraft level, discovery: an effect outside the vocabulary modelled, added and measured
(ground/identify/discovery.py), on independent truth models (truth_models.py, plain numpy):

- a residual magnetic dipole of 0.05 A·m² (its torque about 1.5× the noise floor): found as
  ``discovered_magnetic_dipole`` with m within 25 %, the held-out residual after it within
  1.3× its floor, nothing left unexplained, no vocabulary effect;
- a back-EMF-like droop of wheel 2's torque, φ u (1 − |Ω|/400 rad/s): found as
  ``discovered_torque_speed_droop`` on wheel 2 with its speed scale within 25 %;
- each reports its physical parameters, units and the held-out error before and after.
(Clean logs stay clean: test_sc_wheel_rows.py, test_truth_identify.py.)
"""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import truth_models as tm  # noqa: E402

from ground.identify import discovery  # noqa: E402
from ground.identify.cli import identify  # noqa: E402


def _sc(tmp_path, **kw):
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    tm.spacecraft_log(log, duration_s=1000.0, seed=2, **kw)
    tm.spacecraft_model(model)
    return identify(log, model, tmp_path / "out")


def _discovered(r):
    return [e for e in r["effects"] if e.get("discovered")]


@pytest.mark.parametrize("m", [[0.04, -0.02, 0.0224], [0.5, 0.2, -0.3]],
                         ids=["0.05Am2", "0.62Am2"])
def test_residual_dipole_discovered(tmp_path, m, capsys):
    m = np.asarray(m, float)
    r = _sc(tmp_path, dipole=m)
    d = _discovered(r)
    assert [(e["name"], e["wheel"]) for e in r["effects"]] == [("discovered_magnetic_dipole", None)]
    e = d[0]
    est = np.array(e["parameters"]["dipole_Am2"])
    assert np.linalg.norm(est - m) <= 0.25 * np.linalg.norm(m), est
    assert e["units"]["dipole_Am2"] == "A·m²"
    ev = e["evidence"]
    assert ev["held_out_after_over_floor"] <= discovery.FLOOR_MAX
    assert ev["held_out_before_over_floor"] > ev["held_out_after_over_floor"]
    assert r["unexplained"] == [] and e["explains_all"] is True
    print(f"\n  dipole {m} A·m²: found {np.round(est, 4)}, held-out "
          f"{ev['held_out_before_over_floor']:.3g} -> {ev['held_out_after_over_floor']:.3g}× floor")


def test_speed_droop_discovered_on_its_wheel(tmp_path, capsys):
    r = _sc(tmp_path, torque_droop=[np.inf, 400.0, np.inf, np.inf])
    assert [(e["name"], e["wheel"]) for e in r["effects"]] == [("discovered_torque_speed_droop", 2)]
    e = r["effects"][0]
    s = e["parameters"]["speed_rad_s"]
    assert abs(s - 400.0) <= 0.25 * 400.0, s
    assert e["units"]["speed_rad_s"] == "rad/s"
    ev = e["evidence"]
    assert ev["held_out_after_over_floor"] <= discovery.FLOOR_MAX < ev["held_out_before_over_floor"]
    assert r["unexplained"] == []
    np.testing.assert_allclose(r["health"], [1, 1, 0.5, 1], atol=0.01)
    print(f"\n  droop wheel 2 (400 rad/s): found {s:.4g} rad/s, held-out "
          f"{ev['held_out_before_over_floor']:.3g} -> {ev['held_out_after_over_floor']:.3g}× floor")


def test_second_order_response_of_a_held_step():
    """The filter candidate's response to a held step against scipy's continuous step
    response of ω_n²/(s² + 2ζω_n s + ω_n²) (an independent computation)."""
    from scipy import signal
    t = np.arange(0.0, 40.0, 0.1)
    u = np.where(t[:-1] >= 5.0, 1.0, 0.0)            # held per interval from t = 5 s on
    y = discovery._second_order_response(t, u, 0.15)
    wn, z = 2 * np.pi * 0.15, discovery.FILTER_ZETA
    ts, ys = signal.step(signal.lti([wn * wn], [1.0, 2 * z * wn, wn * wn]), T=t[t >= 5.0] - 5.0)
    np.testing.assert_allclose(y[t >= 5.0], ys, atol=1e-9)
    assert np.all(y[t < 5.0] == 0.0)
