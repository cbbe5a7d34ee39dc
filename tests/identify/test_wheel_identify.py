"""Wheel level: data from the EPOS4 emulator physics with one undeclared effect per test."""
import json

import numpy as np
import pytest

from ground.identify.cli import identify, main
from identify_gen import wheel_log, wheel_model_yaml

# (mode, effect, key, truth, wheel); magnitudes well above the paper-like noise
CASES = [
    ("velocity", "coulomb_friction", "torque_Nm", 1e-3, 2),
    ("velocity", "viscous_friction", "coefficient_Nm_s_per_rad", 2e-5, 1),
    ("velocity", "transport_delay", "delay_s", 0.06, 3),
    ("velocity", "speed_filter", "time_constant_s", 0.03, 2),
    # the halving rule does not fit a quantisation: the rounding model cannot predict the
    # sub-step dither of the emulator's 1 ms loop (RMS 0.158 -> 0.143). It counts as found when
    # the step is within 5 % and the velocity residual after is within 1.5x the floor
    # sqrt(q^2/12 + sigma^2); asserted below, strictly.
    ("velocity", "speed_quantization", "step_rad_s", 0.5, 1),
    ("current", "torque_scale", "scale", 0.85, 2),
    ("current", "current_deadband", "width_A", 0.3, 1),
    ("current", "coulomb_friction", "torque_Nm", 1e-3, 1),
]


@pytest.mark.parametrize("mode,effect,key,truth,wheel", CASES)
def test_one_undeclared_effect(tmp_path, mode, effect, key, truth, wheel, capsys):
    log, model = tmp_path / "log.csv", tmp_path / "model.yaml"
    wheel_log(log, mode, {wheel: [{"name": effect, "parameters": {key: truth}}]}, n_wheels=3,
              duration_s=300.0, seed=3)
    wheel_model_yaml(model, mode)
    r = identify(log, model, tmp_path / "out")
    found = [(e["name"], e["wheel"]) for e in r["effects"]]
    e = next(e for e in r["effects"] if (e["name"], e["wheel"]) == (effect, wheel))
    est = e["parameters"][key]
    ch = max(e["evidence"]["rms_before"], key=lambda c: e["evidence"]["rms_before"][c]
             / max(e["evidence"]["rms_after"][c], 1e-300))
    b, a = e["evidence"]["rms_before"][ch], e["evidence"]["rms_after"][ch]
    print(f"\n  {mode} {effect} wheel {wheel}: truth {truth:g}, found {est:.4g} "
          f"({100 * (est - truth) / truth:+.1f} %), RMS {ch} {b:.3g} -> {a:.3g} "
          f"({a / b:.2f}); all found: {found}")
    if effect == "speed_quantization":
        from identify_gen import SPEED_NOISE_RAD_S
        floor = np.sqrt(truth ** 2 / 12 + SPEED_NOISE_RAD_S ** 2)
        a_vel = e["evidence"]["rms_after"]["velocity_rad_s"]
        print(f"  quantization: step {est:.5g} (truth {truth}), velocity RMS after {a_vel:.4g}"
              f" = {a_vel / floor:.3f} x floor {floor:.4g}")
        assert abs(est - truth) <= 0.05 * truth
        assert a_vel <= 1.5 * floor
    else:
        assert abs(est - truth) <= 0.2 * abs(truth)
        assert a <= 0.5 * b
    # nothing reported on the wheels without an effect
    assert all(w == wheel for _, w in found)
    out = json.loads((tmp_path / "out" / "identification.json").read_text())
    assert out["level"] == "wheel" and out["effects"]
    assert effect in (tmp_path / "out" / "model.yaml").read_text()


@pytest.mark.parametrize("mode", ["velocity", "current"])
def test_clean_data_reports_nothing(tmp_path, mode):
    log, model = tmp_path / "log.csv", tmp_path / "model.yaml"
    declared = [{"name": "speed_filter", "wheel": 1, "parameters": {"time_constant_s": 0.02}}]
    wheel_log(log, mode, {1: [{"name": "speed_filter", "parameters": {"time_constant_s": 0.02}}]},
              n_wheels=2, duration_s=300.0, seed=5)
    wheel_model_yaml(model, mode, declared)
    assert main([str(log), "--model", str(model), "--out", str(tmp_path / "o")]) == 0
    out = json.loads((tmp_path / "o" / "identification.json").read_text())
    assert out["effects"] == []


def test_two_undeclared_effects_both_found(tmp_path):
    log, model = tmp_path / "log.csv", tmp_path / "model.yaml"
    wheel_log(log, "velocity", {2: [{"name": "coulomb_friction", "parameters": {"torque_Nm": 1e-3}},
                                    {"name": "speed_filter", "parameters": {"time_constant_s": 0.03}}]},
              n_wheels=2, duration_s=300.0, seed=7)
    wheel_model_yaml(model, "velocity")
    r = identify(log, model, None)
    found = {(e["name"], e["wheel"]): e["parameters"] for e in r["effects"]}
    assert ("coulomb_friction", 2) in found and ("speed_filter", 2) in found
    assert abs(found[("coulomb_friction", 2)]["torque_Nm"] - 1e-3) < 2e-4
    assert abs(found[("speed_filter", 2)]["time_constant_s"] - 0.03) < 0.006
