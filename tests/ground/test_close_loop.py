"""`groundsim close-loop` on the two shipped issue-6 scenarios (full 4000 s MIL runs)."""
import json

import numpy as np
import pytest

from ground.close_loop import main


def _run(tmp_path, name):
    out = tmp_path / name
    assert main(["--scenario", name, "--out", str(out), "--no-plots"]) == 0
    r = json.loads((out / "close_loop.json").read_text())
    for k in ("effects", "mean_error_healthy_pct_before", "mean_error_healthy_pct_after",
              "mean_error_degraded_pct_before", "mean_error_degraded_pct_after"):
        assert k in r
    assert (out / "report.md").exists() and (out / "model.yaml").exists()
    return out, r


@pytest.mark.slow
def test_wheel_friction_loop_closes(tmp_path):
    out, r = _run(tmp_path, "journal-case1-wheel-friction")
    # wheels 1, 2, 4 spin; wheel 3 has failed (phi = 0) and never spins, so its friction never acts
    assert sorted(e["wheel"] for e in r["effects"]) == [1, 2, 4]
    assert all(e["name"] == "coulomb_friction" for e in r["effects"])
    for e in r["effects"]:
        assert abs(e["parameters"]["torque_Nm"] - 2e-4) < 0.05 * 2e-4
    assert r["mean_error_healthy_pct_before"] > 15.0          # the bias the issue describes (~25 %)
    assert r["mean_error_healthy_pct_after"] < 1.0
    assert r["mean_error_degraded_pct_after"] < r["mean_error_degraded_pct_before"]
    assert r["identification_after_closing"]["effects"] == []
    assert r["matters_to_theta"] is True
    # the controller ran with the friction in its model, and the model file carries it
    assert sum(e["name"] == "coulomb_friction" for e in r["controller_effects_after"]) == 3
    import yaml
    m = yaml.safe_load((out / "model.yaml").read_text())
    assert sorted(e["wheel"] for e in m["effects"]) == [1, 2, 4]
    np.testing.assert_allclose(r["theta_hat_final_after"], r["phi_final"], atol=0.01)


@pytest.mark.slow
def test_gravity_gradient_found_barely_matters(tmp_path):
    out, r = _run(tmp_path, "journal-case1-gravity-gradient")
    assert [(e["name"], e["wheel"]) for e in r["effects"]] == [("gravity_gradient", None)]
    assert abs(r["effects"][0]["parameters"]["scale"] - 1.0) < 0.2
    assert abs(r["effect_impact_healthy_pct_points"]) < 0.3
    assert r["matters_to_theta"] is False
    assert "barely matters" in (out / "report.md").read_text()
    # once the effect is added, the after-run leaves nothing for the identification
    ib = r["identification_error_before"]["torque_residual_Nm"]
    assert r["identification_after_closing"]["effects"] == []
    assert r["identification_after_closing"]["error"]["torque_residual_Nm"] < 0.01 * ib
    # the controller's gravity-gradient term is live (the estimate carries the orbit): the
    # after-run differs from the before-run (with the term inert they were the same run) and
    # comes down to what the truth's own model in the controller gives
    assert r["mean_error_healthy_pct_after"] < r["mean_error_healthy_pct_before"]
    assert abs(r["mean_error_healthy_pct_after"] - r["mean_error_healthy_pct_truth_model"]) < 1e-3


def test_unknown_scenario_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["--scenario", "no-such-scenario", "--out", str(out)]) == 2
    assert not out.exists()
    assert "no such scenario" in capsys.readouterr().err


@pytest.mark.slow
def test_discovered_inertial_torque_loop_closes(tmp_path):
    """An effect outside identification's library (a torque fixed in the inertial frame) is
    discovered, taken into the controller's model as its inertial_torque, and the closed loop
    comes down to the run with the truth's own model in the controller."""
    out, r = _run(tmp_path, "journal-case1-inertial-torque")
    truth = np.array([3.0e-5, -2.0e-5, 2.5e-5])            # the scenario file's torque_N_Nm
    assert [(e["name"], e["wheel"], e["discovered"]) for e in r["effects"]] == \
        [("discovered_inertial_torque", None, True)]
    est = np.array(r["effects"][0]["parameters"]["torque_N_Nm"])
    assert np.all(np.abs(est - truth) <= 0.25 * np.abs(truth)), est
    assert r["controller_effects_after"] == [
        {"name": "inertial_torque", "wheel": None, "parameters": {"torque_N_Nm": est.tolist()}}]
    after, before = r["mean_error_healthy_pct_after"], r["mean_error_healthy_pct_before"]
    assert abs(after - r["mean_error_healthy_pct_truth_model"]) <= 0.1
    assert before > after
    # what the identification measured: the held-out error without and with the term
    ev = r["effects"][0]["evidence"]
    assert ev["held_out_after_over_floor"] <= 1.3 < ev["held_out_before_over_floor"]
    # the model file declares it (under discovered:): the after-run's log leaves nothing
    assert r["identification_after_closing"]["effects"] == []
    ib = r["identification_error_before"]["torque_residual_Nm"]
    assert r["identification_after_closing"]["error"]["torque_residual_Nm"] < 1e-3 * ib


@pytest.mark.slow
def test_clean_case_gains_no_discovered_effect(tmp_path):
    out, r = _run(tmp_path, "journal-case1")
    assert r["effects"] == [] and r["controller_effects_after"] == []
    assert r["identification_after_closing"]["effects"] == []
