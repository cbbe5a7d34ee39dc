"""deploy/flightsw.service: `systemd-analyze verify` must print nothing, and the unit must carry
the directives the flight service relies on, each with a comment.

Why a copy is verified: `systemd-analyze verify` checks that ExecStart's binary exists and is
executable. The unit points at the Jetson's install path (/opt/rwhil/.venv/bin/flightsw), which
does not exist on a development machine. The test therefore verifies a copy in which that one
path is replaced by this checkout's own installed console script (which exists when the
project is installed), and asserts that the copy differs from the shipped file in that single
path and nowhere else. Every other directive is verified exactly as shipped, and any output at
all (warnings go to stderr with exit code 0) fails the test.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "deploy" / "flightsw.service"
CAN_UNIT = ROOT / "deploy" / "rwhil-can@.service"
CONFIG = ROOT / "config" / "flightsw.yaml"
MAX_EXPOSURE = 3.0          # `systemd-analyze security` exposure at most 3.0
INSTALL_EXEC = "/opt/rwhil/.venv/bin/flightsw"

REQUIRED = {
    ("Service", "Type"): "notify",
    ("Service", "Restart"): "on-failure",
    ("Service", "CPUSchedulingPolicy"): "fifo",
    ("Service", "LimitMEMLOCK"): "infinity",
}
PRESENT = [("Service", k) for k in ("ExecStart", "WatchdogSec", "CPUAffinity",
                                    "CPUSchedulingPriority", "LimitRTPRIO")]


def parse_unit(text: str) -> tuple[dict, list[tuple[int, str, str]]]:
    """(section, key) -> value, plus (line number, key, preceding line) for every directive."""
    section = None
    values: dict = {}
    directives = []
    lines = text.splitlines()
    for i, line in enumerate(lines):
        s = line.strip()
        if not s or s.startswith(("#", ";")):
            continue
        m = re.fullmatch(r"\[(\w+)\]", s)
        if m:
            section = m.group(1)
            continue
        key, sep, value = s.partition("=")
        assert sep, f"line {i + 1}: not a key=value line: {s!r}"
        values[(section, key.strip())] = value.strip()
        directives.append((i + 1, key.strip(), lines[i - 1].strip() if i else ""))
    return values, directives


def installed_flightsw() -> str | None:
    exe = Path(sys.executable).parent / "flightsw"
    if exe.is_file() and os.access(exe, os.X_OK):
        return str(exe)
    return shutil.which("flightsw")


def verify(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["systemd-analyze", "verify", str(path)], capture_output=True,
                          text=True, timeout=60)


def verifiable_copy(tmp_path: Path, text: str) -> Path:
    exe = installed_flightsw()
    if exe is None:
        pytest.skip("the flightsw console script is not installed (run tools/bootstrap)")
    assert text.count(INSTALL_EXEC) == 1
    copy = tmp_path / "flightsw.service"
    copy.write_text(text.replace(INSTALL_EXEC, exe))
    shutil.copy(CAN_UNIT, tmp_path / CAN_UNIT.name)      # the unit flightsw.service Requires=
    return copy


def test_unit_has_required_directives():
    values, _ = parse_unit(UNIT.read_text())
    for key, want in REQUIRED.items():
        assert values.get(key) == want, f"{key}: expected {want!r}, got {values.get(key)!r}"
    for key in PRESENT:
        assert values.get(key), f"{key} missing"
    exec_start = values[("Service", "ExecStart")].split()
    assert exec_start[0] == INSTALL_EXEC and exec_start[1:3] == ["run", "--config"]
    assert exec_start[3].startswith("/etc/flightsw/")
    prio = int(values[("Service", "CPUSchedulingPriority")])
    assert 1 <= prio <= 99
    assert int(values[("Service", "LimitRTPRIO")]) >= prio, "LimitRTPRIO below the priority asked"
    cpus = [int(c) for c in values[("Service", "CPUAffinity")].split()]
    assert cpus and all(c >= 0 for c in cpus)
    assert ("Install", "WantedBy") in values


def test_every_directive_has_a_comment():
    _, directives = parse_unit(UNIT.read_text())
    uncommented = [(n, k) for n, k, prev in directives if not prev.startswith("#")]
    assert not uncommented, f"directives without a comment line above them: {uncommented}"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_prints_nothing(tmp_path):
    text = UNIT.read_text()
    copy = verifiable_copy(tmp_path, text)
    # the copy differs from the shipped unit in the ExecStart binary only
    diff = [(a, b) for a, b in zip(text.splitlines(), copy.read_text().splitlines()) if a != b]
    assert len(diff) == 1 and diff[0][0].startswith("ExecStart=" + INSTALL_EXEC + " ")
    r = verify(copy)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "" and r.stderr.strip() == "", (r.stdout, r.stderr)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_verify_check_catches_a_warning_that_exits_zero(tmp_path):
    """The check above must look at the output: an unknown key is only a warning (exit 0)."""
    text = UNIT.read_text().replace("Restart=on-failure", "Restart=on-failure\nRestartEvery=3s")
    r = verify(verifiable_copy(tmp_path, text))
    assert "RestartEvery" in r.stderr + r.stdout


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_verify_rejects_the_missing_install_binary(tmp_path):
    """Why the copy exists: the shipped path is checked by systemd-analyze and absent here."""
    if Path(INSTALL_EXEC).exists():
        pytest.skip(f"{INSTALL_EXEC} exists on this machine (a real install)")
    copy = tmp_path / "flightsw.service"
    copy.write_text(UNIT.read_text())
    shutil.copy(CAN_UNIT, tmp_path / CAN_UNIT.name)
    r = verify(copy)
    assert r.returncode != 0 and INSTALL_EXEC in r.stderr + r.stdout


def test_readme_covers_the_install():
    text = (ROOT / "deploy" / "README.md").read_text()
    for needle in ("useradd", "/etc/flightsw", "chmod 0600", "systemctl enable",
                   "journalctl -u flightsw", "flightsw-profile", "check-config",
                   "tools/install-target", "uv python install", "rwhil-can@can0", "wheels scan",
                   "wheels test", "node id", "quick stop", "consumer_heartbeat_ms", "max_speed_rad_s"):
        assert needle in text, f"deploy/README.md does not mention {needle!r}"


def exposure(path: Path) -> tuple[float, str]:
    """`systemd-analyze security --offline=true` on a unit file: (overall exposure, full output)."""
    r = subprocess.run(["systemd-analyze", "security", "--offline=true", str(path)], capture_output=True,
                       text=True, timeout=60)
    out = r.stdout + r.stderr
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", out)
    assert m, f"no exposure figure in the output (rc {r.returncode}):\n{out}"
    return float(m.group(1)), out


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_security_exposure_at_most_3(tmp_path):
    score, out = exposure(verifiable_copy(tmp_path, UNIT.read_text()))
    print(f"systemd-analyze security: exposure {score} (limit {MAX_EXPOSURE})")
    assert score <= MAX_EXPOSURE, out


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_exposure_check_sees_the_sandbox(tmp_path):
    """The figure above comes from the sandbox directives: without them the same unit is far worse."""
    text = UNIT.read_text()
    sandbox = text[text.index("# ---- sandbox"):text.index("[Install]")]
    bare = text.replace(sandbox, "\n")
    hardened, _ = exposure(verifiable_copy(tmp_path, text))
    (tmp_path / "bare").mkdir()
    unhardened, _ = exposure(verifiable_copy(tmp_path / "bare", bare))
    print(f"exposure: {unhardened} without the sandbox section, {hardened} with it")
    assert unhardened > 8.0 and hardened <= MAX_EXPOSURE < unhardened


def test_unit_sandbox_keeps_what_the_service_needs():
    """The sandbox must not take away what the loop needs: real-time scheduling, executable JIT
    memory, the CAN and UDP sockets, a writable log and numba cache directory."""
    values, _ = parse_unit(UNIT.read_text())
    svc = {k: v for (sec, k), v in values.items() if sec == "Service"}
    assert svc.get("RestrictRealtime", "no") == "no"
    assert svc.get("MemoryDenyWriteExecute", "no") == "no"
    assert svc.get("ProcSubset", "all") == "all"
    families = svc["RestrictAddressFamilies"].split()
    assert {"AF_CAN", "AF_INET", "AF_UNIX"} <= set(families)
    assert svc["ProtectSystem"] == "strict" and svc["NoNewPrivileges"] == "yes"
    assert svc["CapabilityBoundingSet"] == "" and svc.get("AmbientCapabilities", "") == ""
    # with no capability, SCHED_FIFO and mlockall come from the limits alone
    assert svc["LimitMEMLOCK"] == "infinity" and int(svc["LimitRTPRIO"]) >= int(svc["CPUSchedulingPriority"])
    # numba's cache lives in the writable CacheDirectory= (the venv is read-only to the service)
    assert "Environment=NUMBA_CACHE_DIR=/var/cache/" + svc["CacheDirectory"] + "/numba" in UNIT.read_text()
    import yaml
    log_dir = yaml.safe_load(CONFIG.read_text())["logging"]["dir"]
    assert log_dir.startswith("/var/lib/" + svc["StateDirectory"] + "/"), log_dir


def test_unit_and_config_agree_on_cpu_and_priority():
    import yaml
    values, _ = parse_unit(UNIT.read_text())
    sched = yaml.safe_load(CONFIG.read_text())["scheduler"]
    unit_cpus = {int(c) for c in values[("Service", "CPUAffinity")].split()}
    assert set(sched["cpu_affinity"]) <= unit_cpus, (sched["cpu_affinity"], unit_cpus)
    assert set(sched["cpu_affinity"]) == unit_cpus, "the unit gives the process CPUs the loop does not use"
    assert int(values[("Service", "CPUSchedulingPriority")]) == sched["priority"]


def test_can_unit_brings_can0_up_before_flightsw():
    values, directives = parse_unit(CAN_UNIT.read_text())
    starts = [line for line in CAN_UNIT.read_text().splitlines() if line.startswith("ExecStart=")]
    assert any("type can bitrate 1000000" in s and "restart-ms" in s for s in starts), starts
    assert starts[-1].endswith("link set %I up")
    assert values[("Unit", "Before")] == "flightsw.service"
    assert not [(n, k) for n, k, prev in directives if not prev.startswith("#")]
    unit, _ = parse_unit(UNIT.read_text())
    assert unit[("Unit", "Requires")] == "rwhil-can@can0.service"
    import yaml
    can = yaml.safe_load(CONFIG.read_text())["can"]
    assert can["channel"] == "can0" and can["bitrate"] == 1_000_000


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_can_unit_verifies_clean(tmp_path):
    ip = re.search(r"ExecStart=(\S+)", CAN_UNIT.read_text()).group(1)
    if not Path(ip).exists():
        pytest.skip(f"{ip} not on this machine (apt-get install iproute2)")
    shutil.copy(CAN_UNIT, tmp_path / CAN_UNIT.name)
    r = verify(tmp_path / "rwhil-can@can0.service")
    assert r.returncode == 0 and (r.stdout + r.stderr).strip() == "", (r.stdout, r.stderr)


MDWE_PROBE = """
import ctypes, sys
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl(65, 1, 0, 0, 0) != 0:             # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN (Linux >= 6.3)
    sys.exit(77)
from flightsw.bench.cycle import rig_config
from flightsw.warmup import warm_up
warm_up(rig_config("/nonexistent/link.key", 1, 2, "/nonexistent/logs"))
"""


def test_memory_deny_write_execute_would_stop_the_service(tmp_path):
    """Why the unit leaves MemoryDenyWriteExecute= off: under the kernel's equivalent (W^X, no
    gaining PROT_EXEC) the service's own warm-up cannot even allocate executable memory."""
    r = subprocess.run([sys.executable, "-c", MDWE_PROBE], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba")))
    if r.returncode == 77:
        pytest.skip("this kernel has no PR_SET_MDWE (Linux < 6.3)")
    assert r.returncode != 0 and "cannot allocate executable memory" in r.stderr, r.stderr[-2000:]
    values, _ = parse_unit(UNIT.read_text())
    assert values.get(("Service", "MemoryDenyWriteExecute"), "no") == "no"
