"""Spacecraft-level identification on a truth model with stick-slip friction
(truth_models.stickslip_spacecraft_log: plain numpy, nothing imported from ground/; Coulomb
friction with sticking, its own inertias and commands), no effect declared in the model.

- Wheels kept far from zero speed: Coulomb friction found on every wheel within 1 % of the
  truth's level, then nothing (the residual is the noise), the health within 0.1 %.
- No friction, every wheel's speed swinging through zero: nothing found, nothing unexplained
  (the stick-slip diagnostic is built for each wheel and must not fire on clean data).
- Two wheels that coast to rest and stick: Coulomb friction found on every wheel within 5 %, and
  what it leaves traced to those two wheels at rest or near zero speed (stick-slip), not to the
  others (without that diagnostic, 97 % of it "matched no diagnostic signal" and the first
  entry named the orbit position seen in body axes, a field-linked torque the truth does not
  have); the health flagged as not reliable.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import truth_models as tm  # noqa: E402

from ground.identify.cli import identify  # noqa: E402


def _run(tmp_path, coast, **kw):
    log, model = tmp_path / "log.csv", tmp_path / "model.yaml"
    truth = tm.stickslip_spacecraft_log(log, coast_wheels=coast, **kw)
    tm.stickslip_model(model)
    r = identify(log, model, tmp_path / "out")
    return truth, (r[0] if isinstance(r, tuple) else r)


def _coulomb(result):
    return {e["wheel"]: e["parameters"]["torque_Nm"] for e in result["effects"]
            if e["name"] == "coulomb_friction"}


@pytest.mark.slow
def test_friction_far_from_zero_speed_found_and_nothing_else(tmp_path):
    truth, r = _run(tmp_path, coast=())
    assert max(truth["at_rest_fraction"]) == 0.0 and min(truth["min_abs_speed"]) > 50.0
    found = _coulomb(r)
    assert [e["name"] for e in r["effects"]] == ["coulomb_friction"] * 4 and sorted(found) == [1, 2, 3, 4]
    for w, c in found.items():
        assert abs(c - tm.STICK_COULOMB_NM) < 0.01 * tm.STICK_COULOMB_NM, (w, c)
    assert r["unexplained"] == []
    assert r["stop_reason"].startswith("residual consistent with noise")
    np.testing.assert_allclose(r["health"], 1.0, atol=1e-3)


@pytest.mark.slow
def test_stick_slip_traced_to_the_wheels_that_stick(tmp_path):
    truth, r = _run(tmp_path, coast=(0, 1))
    rest = truth["at_rest_fraction"]
    assert rest[0] > 0.01 and rest[1] > 0.01 and rest[2] == rest[3] == 0.0     # wheels 1, 2 stick
    found = _coulomb(r)
    assert sorted(found) == [1, 2, 3, 4], r["effects"]
    for w, c in found.items():
        assert abs(c - tm.STICK_COULOMB_NM) < 0.05 * tm.STICK_COULOMB_NM, (w, c)
    low = [u for u in r["unexplained"] if u["evidence"]["signal"].startswith("low_speed")]
    assert low and r["unexplained"][0] is low[0]          # the largest part left is stick-slip
    assert {u["wheel"] for u in low} <= {1, 2} and 2 in {u["wheel"] for u in low}   # wheel 2 sticks most
    assert sum(u["evidence"]["fraction_of_structured_part"] for u in low) > 0.9
    assert r["health_reliable"] is False


@pytest.mark.slow
def test_wheels_through_zero_without_friction_nothing_missing(tmp_path):
    truth, r = _run(tmp_path, coast=(), bias=0.0, coulomb_Nm=0.0)
    assert all(m < 1.0 for m in truth["min_abs_speed"])            # every wheel comes through zero
    assert r["effects"] == [] and r["unexplained"] == []
    assert r["stop_reason"].startswith("residual consistent with noise")
    np.testing.assert_allclose(r["health"], 1.0, atol=1e-3)
