"""Careless input to `groundsim identify`: exit 2 with file, line/key and
reason, nothing written; a number written 8e-5 is the number; a run's time series is read."""
import json
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import truth_models as tm  # noqa: E402

from ground.identify.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture
def files(tmp_path):
    log, model = tmp_path / "log.csv", tmp_path / "model.yaml"
    tm.wheel_log(log, "velocity", {}, n_wheels=2, duration_s=20.0)
    tm.wheel_model(model, "velocity")
    return tmp_path, log, model


def _run2(tmp_path, log, model, capsys):
    out = tmp_path / "out"
    rc = main([str(log), "--model", str(model), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert not out.exists()
    return err


def test_non_utf8_log_names_line(files, capsys):
    tmp_path, log, model = files
    lines = log.read_bytes().split(b"\n")
    lines[5] = lines[5].replace(b",", b",\xe9", 1)          # a Latin-1 byte on line 6
    log.write_bytes(b"\n".join(lines))
    err = _run2(tmp_path, log, model, capsys)
    assert f"{log}:6" in err and "UTF-8" in err and "Traceback" not in err


def test_non_utf8_model(files, capsys):
    tmp_path, log, model = files
    model.write_bytes(model.read_bytes() + b"# caf\xe9\n")
    err = _run2(tmp_path, log, model, capsys)
    assert str(model) in err and "UTF-8" in err


def test_truncated_row_named_on_its_own_line(files, capsys):
    tmp_path, log, model = files
    lines = log.read_text().splitlines()
    lines[9] = ",".join(lines[9].split(",")[:3])             # line 10 of the file
    log.write_text("\n".join(lines) + "\n")
    err = _run2(tmp_path, log, model, capsys)
    assert f"{log}:10:" in err and "fields" in err


def test_header_only_no_numpy_warning(files, capsys):
    tmp_path, log, model = files
    log.write_text(log.read_text().splitlines()[0] + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")                     # a leaked warning fails the test
        err = _run2(tmp_path, log, model, capsys)
    assert f"{log}:2" in err and "no data rows" in err


def test_exponent_without_dot_is_a_number(files, capsys):
    tmp_path, log, model = files
    model.write_text(model.read_text().replace(f"inertia_kg_m2: {tm.J_RW}", "inertia_kg_m2: 8.1e-5")
                     .replace("effects: []", "effects: [{name: viscous_friction, wheel: 1, "
                              "parameters: {coefficient_Nm_s_per_rad: 1e-9}}]"))
    assert "8.1e-5" in model.read_text()
    out = tmp_path / "out"
    assert main([str(log), "--model", str(model), "--out", str(out)]) == 0
    assert json.loads((out / "identification.json").read_text())["level"] == "wheel"


def test_run_timeseries_is_read(tmp_path):
    """The timeseries.csv a `groundsim run` writes is accepted as a spacecraft log."""
    out = tmp_path / "run"
    sc = tmp_path / "short.yaml"
    src = (ROOT / "ground" / "scenarios" / "journal-case1.yaml").read_text()
    sat = ROOT / "ground" / "scenarios" / "satellite-journal.yaml"
    sc.write_text(src.replace("duration_s: 4000", "duration_s: 300")
                  .replace("satellite: satellite-journal.yaml", f"satellite: {sat}"))
    p = subprocess.run([sys.executable, "-m", "ground.cli", "run", "--scenario", str(sc),
                        "--mode", "mil", "--out", str(out)], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    ts = out / "timeseries.csv"
    model = tmp_path / "model.yaml"
    tm.spacecraft_model(model)
    q = subprocess.run([sys.executable, "-m", "ground.cli", "identify", str(ts), "--model",
                        str(model), "--out", str(tmp_path / "id")], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert q.returncode == 0, q.stderr
    r = json.loads((tmp_path / "id" / "identification.json").read_text())
    assert r["level"] == "spacecraft" and len(r["health"]) == 4
    # journal case 1: wheel 3 fails; the health fit from the run's own data says so
    assert r["health"][2] < 0.2 and min(r["health"][i] for i in (0, 1, 3)) > 0.8


def test_non_number_named_by_line_and_column(files, capsys):
    tmp_path, log, model = files
    lines = log.read_text().splitlines()
    f = lines[6].split(",")
    f[2] = "abc"                                             # line 7, third column
    lines[6] = ",".join(f)
    log.write_text("\n".join(lines) + "\n")
    err = _run2(tmp_path, log, model, capsys)
    hdr = lines[0].split(",")
    assert f"{log}:7:" in err and "'abc' is not a number" in err and hdr[2] in err
