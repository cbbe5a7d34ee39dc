"""Careless and hostile inputs to the command lines (identify, campaign, run, flightsw run):
each a one-line exit 2 naming the file / row / column / key / flag and the reason, no
traceback, or a correct result. Real subprocesses, real files (a sparse file, /dev/zero, a
YAML alias bomb, a binary file). See docs/reliability-inputs.md."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "ground" / "identify"))
import truth_models as tm  # noqa: E402

GROUNDSIM = [sys.executable, "-m", "ground.cli"]


def groundsim(*args, timeout=300):
    return subprocess.run(GROUNDSIM + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def refused(r, *words):
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    for w in words:
        assert w in r.stderr, (w, r.stderr[-2000:])


# ---- identify ------------------------------------------------------------------------------

@pytest.fixture
def wheel_files(tmp_path):
    log, model = tmp_path / "log.csv", tmp_path / "model.yaml"
    tm.wheel_log(log, "velocity", {}, n_wheels=2, duration_s=20.0)
    tm.wheel_model(model, "velocity")
    return tmp_path, log, model


def _edit_cell(src: Path, dst: Path, row: int, col: str, value: str) -> int:
    lines = src.read_text().splitlines()
    names = lines[0].split(",")
    f = lines[row].split(",")
    f[names.index(col)] = value
    lines[row] = ",".join(f)
    dst.write_text("\n".join(lines) + "\n")
    return row + 1                       # the 1-based line in the file


def test_identify_a_huge_cell_is_refused_with_its_line_and_column(wheel_files):
    tmp, log, model = wheel_files
    bad = tmp / "bad.csv"
    line = _edit_cell(log, bad, 57, "rw1_velocity_rad_s", "1e300")
    refused(groundsim("identify", bad, "--model", model, "--out", tmp / "o"), f"{line}", "rw1_velocity_rad_s")
    assert not (tmp / "o").exists()


@pytest.mark.parametrize("flag, value, words", [
    ("--bic-threshold", "nan", ["--bic-threshold", "finite"]),
    ("--window-s", "0", ["--window-s", "> 0"]),
    ("--window-s", "1e6", ["--window-s", "<= 3600"]),
    ("--window-s", "nan", ["--window-s", "finite"]),
    ("--screen-samples", "-5", ["--screen-samples", ">= 1"]),
])
def test_identify_flags_out_of_range_are_refused(wheel_files, flag, value, words):
    tmp, log, model = wheel_files
    refused(groundsim("identify", log, "--model", model, "--out", tmp / "o", flag, value), *words)


def test_identify_a_short_log_is_refused_with_the_minimum(wheel_files):
    tmp, log, model = wheel_files
    short = tmp / "short.csv"
    short.write_text("\n".join(log.read_text().splitlines()[:11]) + "\n")       # 10 rows
    refused(groundsim("identify", short, "--model", model, "--out", tmp / "o"), "only 10 rows", "at least 50")


def test_identify_a_log_with_a_bom_gives_the_same_result(wheel_files):
    tmp, log, model = wheel_files
    bom = tmp / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + log.read_bytes())
    a = groundsim("identify", log, "--model", model, "--out", tmp / "a")
    b = groundsim("identify", bom, "--model", model, "--out", tmp / "b")
    assert a.returncode == 0 and b.returncode == 0, (a.stderr, b.stderr)
    ja, jb = (json.loads((tmp / d / "identification.json").read_text()) for d in "ab")
    assert ja["effects"] == jb["effects"] and ja["error_after"] == jb["error_after"]


def test_identify_a_gap_in_time_is_refused_with_its_line(wheel_files):
    tmp, log, model = wheel_files
    lines = log.read_text().splitlines()
    names = lines[0].split(",")
    out = [lines[0]]
    for k, row in enumerate(lines[1:], start=1):
        f = row.split(",")
        if k > 100:
            f[0] = repr(float(f[0]) + 1e6)                  # a 1e6 s gap after row 100
        out.append(",".join(f))
    gap = tmp / "gap.csv"
    gap.write_text("\n".join(out) + "\n")
    assert names[0] == "time_s"
    refused(groundsim("identify", gap, "--model", model, "--out", tmp / "o"), "gap", "time_s", ":102")


def test_identify_big_sparse_log_dev_zero_and_out_a_file_are_refused_early(wheel_files):
    tmp, log, model = wheel_files
    big = tmp / "big.csv"
    with open(big, "wb") as f:
        f.write(log.read_bytes()[:200])
        f.truncate(2 * 2**30)                               # a sparse 2 GiB file: no disk used
    import resource
    r = groundsim("identify", big, "--model", model, "--out", tmp / "o")
    refused(r, "bytes", "larger than")
    # the refusal came before reading: the child's peak memory stayed far below the file
    assert resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024 < 2**30
    refused(groundsim("identify", "/dev/zero", "--model", model, "--out", tmp / "o"), "/dev/zero")
    refused(groundsim("identify", log, "--model", "/dev/zero", "--out", tmp / "o"), "/dev/zero")
    afile = tmp / "afile"
    afile.write_text("x")
    refused(groundsim("identify", log, "--model", model, "--out", afile), "--out", "not a folder")


def _zeroed(src: Path, dst: Path, cols) -> None:
    lines = src.read_text().splitlines()
    names = lines[0].split(",")
    idx = [names.index(c) for c in cols]
    out = [lines[0]]
    for row in lines[1:]:
        f = row.split(",")
        for i in idx:
            f[i] = "0"
        out.append(",".join(f))
    dst.write_text("\n".join(out) + "\n")


def test_identify_all_zero_signals_and_a_dead_wheel_are_refused(wheel_files):
    tmp, log, model = wheel_files
    names = log.read_text().splitlines()[0].split(",")
    _zeroed(log, tmp / "zero.csv", names[1:])
    refused(groundsim("identify", tmp / "zero.csv", "--model", model, "--out", tmp / "o"), "constant")
    _zeroed(log, tmp / "dead2.csv", [c for c in names if c.startswith("rw2_")])
    refused(groundsim("identify", tmp / "dead2.csv", "--model", model, "--out", tmp / "o"), "wheel 2", "rw2_velocity_rad_s")


# ---- campaign SPECs ------------------------------------------------------------------------

def _spec(tmp: Path, **change) -> Path:
    spec = {"name": "t", "scenario": "journal-case1", "runs": 4, "seed": 11, "time_limit_s": 120,
            "parameters": {"duration_s": {"dist": "fixed", "value": 50.0}},
            "criteria": {"small": "attitude_error_final < 1e-3"}}
    spec.update(change)
    p = tmp / "spec.yaml"
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    return p


def test_campaign_alias_bomb_binary_and_dev_zero_specs_are_refused(tmp_path):
    bomb = 'a: &a ["x","x","x","x","x","x","x","x","x"]\n'
    prev = "a"
    for c in "bcdefghij":
        bomb += f"{c}: &{c} [" + ",".join(["*" + prev] * 9) + "]\n"
        prev = c
    (tmp_path / "bomb.yaml").write_text(bomb)
    refused(groundsim("campaign", tmp_path / "bomb.yaml", "--out", tmp_path / "o"), "alias")
    (tmp_path / "bin.yaml").write_bytes(bytes(range(256)) * 4)
    refused(groundsim("campaign", tmp_path / "bin.yaml", "--out", tmp_path / "o"), "bin.yaml", "binary")
    refused(groundsim("campaign", "/dev/zero", "--out", tmp_path / "o"), "/dev/zero", "not a regular")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("criterion, words", [
    ("mean_error_healthy_pct < nan", ["criteria.c", "finite"]),
    ("theta_hat_final[9] > 0.5", ["criteria.c", "theta_hat_final[9]", "4 entries"]),
    ("theta_hat_final > 0.5", ["criteria.c", "list of 4"]),
    ("attitude_error_final[0] < 1", ["criteria.c", "is a number"]),
])
def test_campaign_criteria_a_run_cannot_meet_are_refused_before_any_run(tmp_path, criterion, words):
    spec = _spec(tmp_path, criteria={"c": criterion})
    refused(groundsim("campaign", spec, "--out", tmp_path / "o", "--workers", "1"), *words)
    assert not (tmp_path / "o" / "attempts.log").exists()


def test_campaign_a_first_run_that_cannot_be_built_is_refused_before_any_run(tmp_path):
    spec = _spec(tmp_path, parameters={"fault_injection[0].value": {"dist": "uniform", "low": 1.5, "high": 2.0}})
    refused(groundsim("campaign", spec, "--out", tmp_path / "o", "--workers", "1"), "run 0 cannot be built",
            "fault_injection[0].value")
    assert not (tmp_path / "o").exists()


def test_campaign_out_a_file_and_an_unreachable_scheduler_fail_at_once(tmp_path):
    spec = _spec(tmp_path)
    afile = tmp_path / "afile"
    afile.write_text("x")
    refused(groundsim("campaign", spec, "--out", afile), "--out", "not a folder")
    r = groundsim("campaign", spec, "--out", tmp_path / "o", "--scheduler", "tcp://127.0.0.1:1")
    refused(r, "--scheduler", "tcp://127.0.0.1:1", "refused")


def test_campaign_on_a_full_disk_one_line_exit_1_records_kept_and_resumed(tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("needs to mount a 2 MB tmpfs (root)")
    try:
        filler = mnt / "filler"
        filler.write_bytes(os.urandom(1_800_000))           # ~250 kB left: a few runs' records
        spec = _spec(tmp_path, runs=8, parameters={"duration_s": {"dist": "fixed", "value": 100.0}})
        out = mnt / "out"
        r = groundsim("campaign", spec, "--out", out, "--workers", "2", "--quiet")
        assert r.returncode == 1, r.stderr
        assert "Traceback" not in r.stderr and "No space left on device" in r.stderr and str(out) in r.stderr, r.stderr
        lines = [l for l in r.stderr.splitlines() if l.strip()]
        assert len(lines) == 1, lines
        kept = sorted((out / "runs").glob("run-*.json"))
        assert 0 < len(kept) < 8
        for p in kept:                                      # whole records, nothing half-written
            assert json.loads(p.read_text())["row"]["run"] == int(p.stem.split("-")[1])
        filler.unlink()
        r = groundsim("campaign", spec, "--out", out, "--workers", "2", "--quiet", "--no-plots")
        assert r.returncode == 0, r.stderr
        assert len(list((out / "runs").glob("run-*.json"))) == 8
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


# ---- groundsim run and flightsw run --------------------------------------------------------

@pytest.mark.parametrize("args, words", [
    (["--seed", "-1"], ["--seed", ">= 0"]),
    (["--flight", "127.0.0.1:notaport", "--key-file", "K"], ["--flight", "'notaport'"]),
    (["--flight", "127.0.0.1:47200"], ["--key-file", "--flight"]),
    (["--scenario", "/dev/zero"], ["--scenario", "/dev/zero"]),
    (["--emulator", "/dev/zero"], ["--emulator", "/dev/zero"]),
    (["--wheel-model", "/dev/zero"], ["--wheel-model", "/dev/zero"]),
    (["--takeover-s", "-5"], ["--takeover-s", ">= 0"]),
    (["--live-rate", "-1"], ["--live-rate", "> 0"]),
    (["--live", "nohost.invalid:99999"], ["--live", "1..65535"]),
    (["--live", "nohost.invalid:9999"], ["--live", "nohost.invalid"]),
    (["--speed-filter-s", "-1"], ["--speed-filter-s", ">= 0"]),
])
def test_run_careless_flags_are_exit_2_naming_the_flag(tmp_path, args, words):
    (tmp_path / "K").write_text("x")
    args = [str(tmp_path / "K") if a == "K" else a for a in args]
    refused(groundsim("run", "--duration", "5", "--out", tmp_path / "o", *args), *words)
    assert not (tmp_path / "o").exists()


def test_run_out_naming_a_file_and_flightsw_config_dev_zero(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    refused(groundsim("run", "--mode", "mil", "--duration", "5", "--out", afile), "--out", "not a folder")
    r = subprocess.run([sys.executable, "-m", "flightsw.cli", "run", "--config", "/dev/zero"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    refused(r, "/dev/zero", "not a regular")


def test_a_20_s_sil_run_says_effectiveness_not_available(tmp_path):
    """20 s: the commands are ~1e-4 N m against ~5e-3 N m of spin-up torque on the body; the
    ratios (3.82, -1.84, 3.30, -2.09 before) are noise: every wheel 'not available'."""
    out = tmp_path / "run"
    r = groundsim("run", "--duration", "20", "--out", out, "--no-plots", "--no-baseline", "--quiet", timeout=600)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["effectiveness_true"] == [None, None, None, None], m["effectiveness_true"]
    assert "effectiveness_true: [not available, not available, not available, not available]" in r.stdout


def test_identify_reads_a_big_log_in_at_most_twice_its_size(tmp_path):
    """A 2e6-row wheel log (~150 MB): the read's peak memory above the imports stays under
    twice the file's size (the text is checked a chunk or a line at a time, never held whole;
    it was 2.8x before)."""
    import numpy as np
    n = 2_000_000
    t = np.arange(n) * 0.01
    cols = [t] + [np.sin(t * (i + 1)) * 100 for i in range(6)]
    hdr = ("time_s,rw1_cmd_velocity_rad_s,rw1_velocity_rad_s,rw1_current_A,"
           "rw2_cmd_velocity_rad_s,rw2_velocity_rad_s,rw2_current_A")
    big = tmp_path / "big.csv"
    np.savetxt(big, np.column_stack(cols), delimiter=",", header=hdr, comments="", fmt="%.9g")
    # the peak from the kernel's VmHWM of this process (ru_maxrss would carry the parent's
    # peak across fork and exec)
    code = ("import sys\n"
            "def hwm():\n"
            "    for line in open('/proc/self/status'):\n"
            "        if line.startswith('VmHWM:'):\n"
            "            return int(line.split()[1]) * 1024\n"
            "from ground.identify.logs import read_wheel_log\n"
            "base = hwm()\n"
            "log = read_wheel_log(sys.argv[1], 'velocity')\n"
            "assert log.t_s.size == int(sys.argv[2]), log.t_s.size\n"
            "print(hwm() - base)\n")
    r = subprocess.run([sys.executable, "-c", code, str(big), str(n)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    grew = int(r.stdout.strip())
    size = big.stat().st_size
    print("ratio", grew / size)
    assert grew <= 2.0 * size, f"peak grew {grew / 1e6:.0f} MB reading a {size / 1e6:.0f} MB log"
