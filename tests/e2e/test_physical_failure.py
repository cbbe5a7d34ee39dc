"""HIL-b with a physically induced wheel failure and observer feedback, short run.

The real ``flightsw run`` subprocess in lockstep with the ground, the emulated drives with the
faithful EPOS4 chain, wheel 3's torque constant halved at t = 10 s in the drive (the emulator
truth file written here; the flight software is not told). Checked against the emulator's
own truth log (read from disk, independent of the ground's bookkeeping):

- momentum consistency: the torque the ground's EoMs applied for each wheel, integrated over
  the run, equals the torque the emulated wheel really put on the body (truth log), within a
  few percent of its total; the commanded torque does not (wheel 3 delivers about half of it);
- the observer's Ω follows the true rotor speed;
- metrics.json carries feedback_method and effectiveness_true, wheel 3's well below the rest.
"""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import yaml

from tests.e2e.test_sil import ROOT, read_csv


def test_observer_feedback_is_consistent_with_the_wheels(tmp_path):
    from ground.drives.epos4.emulator import read_truth_log
    from ground.run import main as run_main
    truth = yaml.safe_load((ROOT / "ground/scenarios/emulator/paper-hil-physical-failure.yaml").read_text())
    truth["events"] = [{"at_s": 10.0, "node_id": 3, "kind": "torque_constant_loss", "fraction": 0.5}]
    tpath = tmp_path / "truth.yaml"
    tpath.write_text(yaml.safe_dump(truth))
    out = tmp_path / "run"
    rc = run_main(["--scenario", "paper-hil-physical-failure", "--hil-step", "b", "--wheel-feedback", "observer",
                   "--duration", "120", "--emulator", str(tpath), "--out", str(out), "--quiet", "--no-plots"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["feedback_method"] == "observer"
    ts = read_csv(out / "timeseries.csv")
    log = read_truth_log(out / "flight" / "emulator_truth.csv")
    assert np.all(log["scale_3"][log["t_s"] > 10.05] == 0.5) and np.all(log["scale_3"][log["t_s"] < 9.95] == 1.0)
    t_end = float(ts["time_s"][-1])
    dt = 0.1
    rows = (log["t_s"] > 0.05 + 1e-9) & (log["t_s"] <= t_end + 1e-9)
    dt_log = np.diff(np.concatenate([[0.0], log["t_s"]]))[rows]
    for i in range(1, 5):
        delivered = float(np.sum(log[f"tau_body_{i}"][rows] * dt_log))     # N m s from the truth
        applied = float(np.sum(ts[f"u_body{i}_Nm"][:-1]) * dt)             # what the EoMs got
        commanded = float(np.sum(ts[f"u_cmd{i}_Nm"][:-1]) * dt)
        scale = float(np.sum(np.abs(log[f"tau_body_{i}"][rows]) * dt_log))
        print(f"wheel {i}: delivered {delivered:.3e}, EoMs {applied:.3e}, commanded {commanded:.3e} N m s "
              f"(|tau| integral {scale:.3e})")
        assert abs(applied - delivered) < 0.05 * scale + 2e-6
        if i == 3:        # the check can fail: feeding the commands would miss most of wheel 3's loss
            assert abs(commanded - delivered) > 0.5 * abs(commanded)
        om_err = ts[f"Omega{i}_rad_s"][20:] - np.interp(ts["time_s"][20:], log["t_s"], log[f"omega_{i}"])
        assert float(np.sqrt(np.mean(om_err ** 2))) < 2.0
    eff = m["effectiveness_true"]
    print("effectiveness_true", eff, "after events", m.get("effectiveness_true_after_events"))
    assert len(eff) == 4
    after = m["effectiveness_true_after_events"]
    assert after[2] < 0.3 and min(after[0], after[1], after[3]) > 0.8     # wheel 3 lost, the rest healthy
