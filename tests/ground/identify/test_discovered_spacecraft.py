"""Discovered spacecraft-level terms on logs of the independent truth models
(tests/ground/identify/truth_models.py: plain numpy, nothing imported from ground/)."""
import numpy as np

from ground.identify.cli import identify
from tests.ground.identify import truth_models as tm


def _sc(tmp_path, **kw):
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    tm.spacecraft_log(log, duration_s=1000.0, seed=2, **kw)
    tm.spacecraft_model(model)
    return identify(log, model, tmp_path / "out")


def test_inertially_fixed_torque_is_discovered_modelled_and_measured(tmp_path, capsys):
    tN = np.array([2e-5, -1e-5, 1e-5])
    r = _sc(tmp_path, inertial=tN.tolist())
    assert [(e["name"], e["wheel"]) for e in r["effects"]] == [("discovered_inertial_torque", None)]
    e = r["effects"][0]
    assert e["discovered"] is True and e["units"] == {"torque_N_Nm": "N·m"}
    est = np.array(e["parameters"]["torque_N_Nm"])
    sd = np.array(e["uncertainty"]["torque_N_Nm"])
    assert np.all(np.abs(est - tN) < 0.05 * np.abs(tN).max()), est
    assert np.all(np.abs(est - tN) < 5 * sd + 1e-12)      # within its own uncertainty
    ev = e["evidence"]
    assert ev["held_out_after_over_floor"] <= 1.3 < ev["held_out_before_over_floor"]
    assert r["unexplained"] == [] and e["explains_all"] is True
    np.testing.assert_allclose(r["health"], [1, 1, 0.5, 1], atol=0.01)
    assert r["health_reliable"] is True
    # nothing of it is written into the model file (no name in the effect table)
    assert "discovered" not in (tmp_path / "out" / "model.yaml").read_text()
    with capsys.disabled():
        print(f"\n  inertial torque {tN.tolist()} N·m: discovered {np.round(est, 9).tolist()}, "
              f"held-out {ev['held_out_before_over_floor']:.3g} -> "
              f"{ev['held_out_after_over_floor']:.3g} × floor")


def test_a_dipole_is_not_taken_for_an_inertial_torque(tmp_path):
    """A field-linked torque (a residual dipole) partly resembles an inertially fixed one over
    a short arc: the discovered inertial term is not offered for it."""
    r = _sc(tmp_path, dipole=[0.5, 0.2, -0.3])
    assert "discovered_inertial_torque" not in [e["name"] for e in r["effects"]]
