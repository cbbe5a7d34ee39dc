"""Careless input to groundsim (the identify parts are elsewhere): each is
exit 2 with file, line/key and reason, no traceback, nothing half-written; outputs share one
file-mode policy."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
SAT = REPO / "ground" / "scenarios" / "satellite-paper-hil.yaml"


def groundsim(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ground.cli", *map(str, args)], cwd=str(REPO),
                          capture_output=True, text=True, timeout=timeout)


def _clean(r):
    assert "Traceback" not in r.stderr, r.stderr
    assert "unclosed" not in r.stderr.lower(), r.stderr


def test_negative_duration_is_exit_2_before_anything(tmp_path):
    out = tmp_path / "out"
    for mode in ("sil", "mil"):
        r = groundsim("run", "--mode", mode, "--duration", "-5", "--out", out, "--quiet")
        assert r.returncode == 2 and "--duration" in r.stderr and "> 0" in r.stderr, r.stderr
        _clean(r)
        assert not out.exists()


def test_mil_honours_duration(tmp_path):
    out = tmp_path / "out"
    r = groundsim("run", "--mode", "mil", "--duration", "7", "--out", out, "--quiet", "--no-plots", "--no-baseline")
    assert r.returncode == 0, r.stderr
    t = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1, usecols=0)
    assert t[-1] == 7.0 and t[0] == 0.0


def test_bad_emulator_file_found_before_the_flight_starts(tmp_path):
    bad = tmp_path / "truth.yaml"
    bad.write_text("preset: ec60_flat\nnodes:\n  - {node_id: 9}\n")      # no such node on the bus
    out = tmp_path / "out"
    r = groundsim("run", "--mode", "sil", "--emulator", bad, "--out", out, "--duration", "2", "--quiet", timeout=120)
    assert r.returncode == 2, r.stderr
    assert str(bad) in r.stderr and "nodes[0].node_id" in r.stderr and "not on the bus" in r.stderr
    _clean(r)
    assert not out.exists()                       # no partial output folder
    r = groundsim("run", "--mode", "sil", "--emulator", tmp_path / "missing.yaml", "--out", out, "--quiet")
    assert r.returncode == 2 and "file not found" in r.stderr and not out.exists()


def test_output_files_share_one_mode(tmp_path):
    out = tmp_path / "out"
    r = groundsim("run", "--mode", "sil", "--duration", "3", "--out", out, "--quiet", "--no-plots")
    assert r.returncode == 0, r.stderr
    mask = os.umask(0o022)
    os.umask(mask)
    want = 0o644 & ~mask
    modes = {str(p.relative_to(out)): stat.S_IMODE(p.stat().st_mode) for p in out.rglob("*") if p.is_file()}
    assert modes.pop("flight/link.key") == 0o600           # the key: owner only
    assert len(modes) > 5
    assert {m for m in modes.values()} == {want}, {k: oct(v) for k, v in modes.items()}


def _torques(path: Path, rows) -> Path:
    path.write_bytes(b"time_s,u1_Nm,u2_Nm,u3_Nm,u4_Nm\n" + b"".join(rows))
    return path


def test_replay_non_utf8_names_file_and_line(tmp_path):
    src = _torques(tmp_path / "in.csv", [b"0,0,0,0,0\n", b"0.1,0,0,0,0\n", b"0.2,\xff\xfe,0,0,0\n"])
    out = tmp_path / "out.csv"
    r = groundsim("replay", "--satellite", SAT, "--torques", src, "--out", out)
    assert r.returncode == 2, r.stderr
    assert f"{src}:4:" in r.stderr and "not UTF-8" in r.stderr
    _clean(r)
    assert not out.exists()


def test_replay_torque_out_of_float_range_is_exit_2_without_output(tmp_path):
    rows = [f"{0.1 * k:.1f},0,0,0,0\n".encode() for k in range(5)]
    rows.append(b"0.5,1e300,0,0,0\n")               # line 7
    rows += [f"{0.1 * k:.1f},0,0,0,0\n".encode() for k in range(6, 700)]
    src = _torques(tmp_path / "in.csv", rows)
    out = tmp_path / "out.csv"
    r = groundsim("replay", "--satellite", SAT, "--torques", src, "--out", out)
    assert r.returncode == 2, r.stderr
    assert f"{src}:7:" in r.stderr and "floating-point range" in r.stderr, r.stderr
    _clean(r)
    assert not out.exists()
