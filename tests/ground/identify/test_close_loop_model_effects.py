"""`groundsim close-loop` on the issue-9 scenarios: the identified misalignment goes into the
controller's G, the identified inertia error into its J; the health-estimate errors after
closing the loop are within 0.1 percentage points of a run with the truth model in the
controller (full 4000 s MIL runs)."""
import json

import numpy as np
import pytest

from ground.close_loop import main


def _run(tmp_path, name):
    out = tmp_path / name
    assert main(["--scenario", name, "--out", str(out), "--no-plots"]) == 0
    return json.loads((out / "close_loop.json").read_text())


def _report(r, capsys):
    print(f"\n  {r['scenario']}: healthy {r['mean_error_healthy_pct_before']:.3f} -> "
          f"{r['mean_error_healthy_pct_after']:.3f} % (truth model "
          f"{r['mean_error_healthy_pct_truth_model']:.3f}), degraded "
          f"{r['mean_error_degraded_pct_before']:.3f} -> {r['mean_error_degraded_pct_after']:.3f} %"
          f" (truth model {r['mean_error_degraded_pct_truth_model']:.3f})")
    # identified again with the updated model (the effect declared): nothing left to add
    assert r["identification_after_closing"]["effects"] == []
    for k in ("healthy", "degraded"):
        assert abs(r[f"mean_error_{k}_pct_after"] - r[f"mean_error_{k}_pct_truth_model"]) <= 0.1


@pytest.mark.slow
def test_misalignment_loop_closes(tmp_path, capsys):
    r = _run(tmp_path, "journal-case1-misalignment")
    assert [(e["name"], e["wheel"]) for e in r["effects"]] == [("axis_misalignment", 1)]
    truth = np.array([0.562751, 0.562751, 0.605494])
    got = np.array(r["controller_spin_axes_after"][0])
    assert np.degrees(np.arccos(np.clip(got @ truth / np.linalg.norm(truth), -1, 1))) < 0.4
    _report(r, capsys)


@pytest.mark.slow
def test_inertia_error_loop_closes(tmp_path, capsys):
    r = _run(tmp_path, "journal-case1-inertia-error")
    assert [(e["name"], e["wheel"]) for e in r["effects"]] == [("inertia_error", None)]
    J = np.array(r["controller_inertia_kg_m2_after"])
    assert abs(J[0, 0] - 0.47663) <= 0.2 * 0.04333
    _report(r, capsys)
