"""Spacecraft level: logs of the ground truth model (MIL, journal case 1 shortened to 1500 s)
with undeclared effects in the truth; θ (wheel health) estimated jointly."""
import json

import numpy as np
import pytest

from ground.identify.cli import identify, main
from sc_gen import PHI_TRUTH, spacecraft_log, spacecraft_model_yaml

# (effect, wheel, parameters, omega noise). The gravity-gradient torque of this orbit is
# ~1.5e-7 N·m: below the 1 s-window noise floor of a 1e-6 rad/s rate noise, so its case
# uses 5e-8 rad/s (detectability: a smaller noise hides the term).
CASES = [
    ("coulomb_friction", 2, {"torque_Nm": 2e-4}, 1e-6),
    ("viscous_friction", 1, {"coefficient_Nm_s_per_rad": 1e-6}, 1e-6),
    ("gravity_gradient", None, {"scale": 1.0}, 5e-8),
    ("constant_torque", None, {"torque_Nm": [2e-5, -1e-5, 5e-6]}, 1e-6),
]


def _truth_effect(name, wheel, params):
    p = {} if name == "gravity_gradient" else params
    return {"name": name, "wheel": wheel, "parameters": p}


@pytest.mark.parametrize("effect,wheel,params,noise", CASES, ids=[c[0] for c in CASES])
def test_one_undeclared_effect(tmp_path, effect, wheel, params, noise, capsys):
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    spacecraft_log(log, [_truth_effect(effect, wheel, params)], omega_noise=noise, seed=4)
    spacecraft_model_yaml(model)
    r = identify(log, model, tmp_path / "out")
    assert [(e["name"], e["wheel"]) for e in r["effects"]] == [(effect, wheel)]
    (key, truth), = params.items()
    est = r["effects"][0]["parameters"][key]
    # each component within 20 % of its own truth: a tolerance scaled by the largest component
    # (2e-5) let an estimate of 0 pass for the smallest (z of the constant torque, 5e-6)
    np.testing.assert_allclose(est, truth, rtol=0.2, atol=0.0)
    b = r["error_before"]["overall"]["torque_residual_Nm"]
    a = r["error_after"]["overall"]["torque_residual_Nm"]
    assert a <= 0.5 * b
    # health estimated jointly: at the truth once the effect is in the model
    np.testing.assert_allclose(r["health"], PHI_TRUTH, atol=0.01)
    print(f"\n  spacecraft {effect} wheel {wheel}: truth {truth}, found {est}, "
          f"RMS torque residual {b:.3g} -> {a:.3g} N·m ({a / b:.3f}), "
          f"health {np.round(r['health'], 4).tolist()} (without it "
          f"{np.round(r['health_before'], 4).tolist()})")
    out = json.loads((tmp_path / "out" / "identification.json").read_text())
    assert out["level"] == "spacecraft" and len(out["health"]) == 4
    assert (tmp_path / "out" / "model.yaml").exists() and (tmp_path / "out" / "report.md").exists()


def test_friction_biases_health_when_unmodelled(tmp_path):
    """Coulomb friction on every wheel: without it θ̂ is off by > 10 %; found on the three
    spinning wheels (wheel 3 is failed and never spins, so its friction never acts)."""
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    spacecraft_log(log, [{"name": "coulomb_friction", "wheel": None,
                          "parameters": {"torque_Nm": 2e-4}}], seed=5)
    spacecraft_model_yaml(model)
    r = identify(log, model, tmp_path / "out")
    assert np.max(np.abs(np.array(r["health_before"]) - PHI_TRUTH)) > 0.1
    found = sorted(e["wheel"] for e in r["effects"] if e["name"] == "coulomb_friction")
    assert found == [1, 2, 4] and len(r["effects"]) == 3
    for e in r["effects"]:
        assert abs(e["parameters"]["torque_Nm"] - 2e-4) < 0.2 * 2e-4
    np.testing.assert_allclose(r["health"], PHI_TRUTH, atol=0.01)


def test_two_undeclared_effects(tmp_path):
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    spacecraft_log(log, [{"name": "coulomb_friction", "wheel": 4, "parameters": {"torque_Nm": 2e-4}},
                         {"name": "constant_torque", "parameters": {"torque_Nm": [2e-5, 0, 0]}}],
                   seed=6)
    spacecraft_model_yaml(model)
    r = identify(log, model, tmp_path / "out")
    assert sorted((e["name"], e["wheel"] or 0) for e in r["effects"]) == \
        [("constant_torque", 0), ("coulomb_friction", 4)]
    ct = next(e for e in r["effects"] if e["name"] == "constant_torque")["parameters"]["torque_Nm"]
    assert abs(ct[0] - 2e-5) < 0.2 * 2e-5 and max(abs(ct[1]), abs(ct[2])) < 0.2 * 2e-5


def test_clean_data_nothing_missing(tmp_path, capsys):
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    spacecraft_log(log, [], seed=7)
    spacecraft_model_yaml(model)
    assert main([str(log), "--model", str(model), "--out", str(tmp_path / "out")]) == 0
    r = json.loads((tmp_path / "out" / "identification.json").read_text())
    assert r["effects"] == []
    np.testing.assert_allclose(r["health"], PHI_TRUTH, atol=0.01)


def test_declared_effect_is_not_found_again(tmp_path):
    """The effect in the truth and declared in the model: nothing missing."""
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    eff = {"name": "constant_torque", "wheel": None, "parameters": {"torque_Nm": [2e-5, -1e-5, 5e-6]}}
    spacecraft_log(log, [eff], seed=8)
    spacecraft_model_yaml(model, [eff])
    r = identify(log, model, None)
    assert r["effects"] == []
