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
    # the model file declares it under `discovered:` (not as an effect: no name in the
    # effect table), and the same log identified with that model leaves nothing
    import yaml
    m = yaml.safe_load((tmp_path / "out" / "model.yaml").read_text())
    assert m["effects"] == [] and [d["name"] for d in m["discovered"]] == ["discovered_inertial_torque"]
    again = identify(tmp_path / "sc.csv", tmp_path / "out" / "model.yaml", tmp_path / "again")
    assert again["effects"] == [] and again["unexplained"] == []
    with capsys.disabled():
        print(f"\n  inertial torque {tN.tolist()} N·m: discovered {np.round(est, 9).tolist()}, "
              f"held-out {ev['held_out_before_over_floor']:.3g} -> "
              f"{ev['held_out_after_over_floor']:.3g} × floor")


def test_a_dipole_is_not_taken_for_an_inertial_torque(tmp_path):
    """A field-linked torque (a residual dipole) partly resembles an inertially fixed one over
    a short arc: the discovered inertial term is not offered for it."""
    r = _sc(tmp_path, dipole=[0.5, 0.2, -0.3])
    assert "discovered_inertial_torque" not in [e["name"] for e in r["effects"]]


def test_a_model_file_names_a_bad_discovered_term(tmp_path):
    from flightsw.configschema import ConfigError
    from ground.identify.model import load_model
    import pytest
    tm.spacecraft_model(tmp_path / "m.yaml")
    text = (tmp_path / "m.yaml").read_text()
    for bad, key in (("{name: discovered_frobnication, parameters: {}}", "discovered[0].name"),
                     ("{name: discovered_inertial_torque, parameters: {torque_N_Nm: [1, 2]}}",
                      "discovered[0].parameters.torque_N_Nm")):
        (tmp_path / "bad.yaml").write_text(text + f"\ndiscovered:\n  - {bad}\n")
        with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
            load_model(tmp_path / "bad.yaml")
