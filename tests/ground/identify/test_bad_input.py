"""Bad input: a clear error naming the file, line or key; nothing written to DIR."""
import numpy as np
import pytest

from ground.identify.cli import main
from identify_gen import wheel_log, wheel_model_yaml


@pytest.fixture
def files(tmp_path):
    log, model = tmp_path / "log.csv", tmp_path / "model.yaml"
    wheel_log(log, "velocity", {}, n_wheels=2, duration_s=20.0)
    wheel_model_yaml(model, "velocity")
    return tmp_path, log, model


def _run(tmp_path, log, model, capsys):
    out = tmp_path / "out"
    rc = main([str(log), "--model", str(model), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert not out.exists()
    return err


def test_missing_column(files, capsys):
    tmp_path, log, model = files
    lines = log.read_text().splitlines()
    hdr = lines[0].split(",")
    k = hdr.index("rw2_current_A")
    log.write_text("\n".join(",".join(c for j, c in enumerate(l.split(",")) if j != k)
                             for l in lines) + "\n")
    err = _run(tmp_path, log, model, capsys)
    assert "rw2_current_A" in err and str(log) in err


def test_mode_mismatch(files, capsys):
    tmp_path, log, model = files
    wheel_model_yaml(model, "current")
    err = _run(tmp_path, log, model, capsys)
    assert "command_mode" in err and "rw1_cmd_velocity_rad_s" in err


def test_nan_names_line(files, capsys):
    tmp_path, log, model = files
    lines = log.read_text().splitlines()
    f = lines[7].split(",")
    f[3] = "nan"
    lines[7] = ",".join(f)
    log.write_text("\n".join(lines) + "\n")
    err = _run(tmp_path, log, model, capsys)
    assert f"{log}:8" in err


def test_non_monotonic_time_names_line(files, capsys):
    tmp_path, log, model = files
    lines = log.read_text().splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    log.write_text("\n".join(lines) + "\n")
    err = _run(tmp_path, log, model, capsys)
    assert f"{log}:12" in err and "time_s" in err


def test_unknown_model_key(files, capsys):
    tmp_path, log, model = files
    model.write_text(model.read_text().replace("  effects: []", "  effects: []\n  frobnicate: 1"))
    err = _run(tmp_path, log, model, capsys)
    assert "wheel.frobnicate" in err and "unknown key" in err and str(model) in err


def test_unknown_effect_parameter(files, capsys):
    tmp_path, log, model = files
    wheel_model_yaml(model, "velocity", [{"name": "coulomb_friction", "wheel": 1,
                                          "parameters": {"torque": 1e-3}}])
    err = _run(tmp_path, log, model, capsys)
    assert "wheel.effects[0].parameters.torque" in err
