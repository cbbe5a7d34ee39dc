"""MIL with the flight's attitude task in process (``groundsim run --mode mil --estimator
flight``): the control law runs on the on-board estimate from the ground's sensor samples
instead of the truth, over paper-hil's 4000 s.

- the estimate's attitude error against the truth: RMS below 0.12 deg (the SIL run's is
  0.0946 deg), every magnetometer sample but a handful used, no safe-mode entry;
- theta_hat within 0.05 of the truth [1, 1, 0.5, 1], and within 0.01 of the MIL run on the
  truth (the estimate's error barely reaches the health estimates).
"""
from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def runs():
    from ground.mil import run_mil
    from ground.scenario import load_scenario
    sc = load_scenario("paper-hil")
    return run_mil(sc, quiet=True, estimator="flight", seed=0), run_mil(sc, quiet=True)


def _theta_end(res):
    return np.array([res.ts.col(f"theta_hat{i + 1}")[-1] for i in range(4)])


def test_mil_on_board_estimate_against_the_truth(runs):
    flight, _ = runs
    e = flight.estimation_error
    assert e["attitude_rms_deg"] < 0.12 and e["attitude_rms_eclipse_deg"] < 0.16, e
    h = flight.estimator_health
    assert h["mag_used"] + h["mag_rejected"] == 8000 and h["mag_rejected"] <= 20, h
    assert h["safe_entries"] == 0 and h["starved_entries"] == 0 and h["diverged_entries"] == 0


def test_mil_theta_hat_on_the_estimate_is_the_truths(runs):
    flight, truth = runs
    th_f, th_t = _theta_end(flight), _theta_end(truth)
    assert np.abs(th_f - np.array([1.0, 1.0, 0.5, 1.0])).max() < 0.05, th_f
    assert np.abs(th_f - th_t).max() < 0.01, (th_f, th_t)


def test_mil_rejects_an_unknown_estimator():
    from ground.mil import run_mil
    from ground.scenario import load_scenario
    with pytest.raises(ValueError, match="truth or flight"):
        run_mil(load_scenario("paper-hil"), quiet=True, estimator="mekf")
