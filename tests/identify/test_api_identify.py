"""rwhil.identify: the same result groundsim identify writes, the log as a DataFrame."""
import json

import pandas as pd
import pytest

import rwhil
from sc_gen import spacecraft_log, spacecraft_model_yaml


@pytest.mark.quick
def test_identify_returns_the_written_result_and_the_log(tmp_path):
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    spacecraft_log(log, [{"name": "constant_torque", "wheel": None, "parameters": {"torque_Nm": [2e-5, -1e-5, 5e-6]}}],
                   omega_noise=1e-6, seed=4)
    spacecraft_model_yaml(model)
    r = rwhil.identify(log, model, out=tmp_path / "out")
    assert r.result == json.loads((tmp_path / "out" / "identification.json").read_text())
    assert [e["name"] for e in r.effects] == ["constant_torque"]
    assert r.model.exists() and "constant_torque" in r.model.read_text()
    assert isinstance(r.log, pd.DataFrame) and r.log.index.name == "time_s"
    assert len(r.log) == sum(1 for _ in open(log)) - 1
