"""tools/install-target into a temporary prefix on this machine (x86_64, the same script as on the
Jetson), then the installed service started on a copy of the installed config.

The Python it picks here is this machine's python3 (3.11): the uv route the script takes on
JetPack 4/5 (`uv python install 3.12`, a python-build-standalone download from GitHub) cannot
run here, GitHub being unreachable from this machine; it is documented in deploy/README.md and
the message when it fails is checked below with a PATH that has neither a new Python nor uv.

The install creates a new venv with the runtime dependencies from pip's local cache and
compiles the numba cache once (about 45-60 s here; printed with -s). Everything it writes is
under the test's temporary directory (--etc, --cache-dir, --state-dir point there).
"""
from __future__ import annotations

import json
import os
import re
import shutil
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / "tools" / "install-target"
RUN_S = 10.0
pytestmark = pytest.mark.slow           # one install (~1-2 min here) shared by the module


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("target")
    d = {"prefix": base / "opt" / "rwhil", "etc": base / "etc" / "flightsw",
         "cache": base / "var" / "cache" / "flightsw", "state": base / "var" / "lib" / "flightsw"}
    t0 = time.monotonic()
    r = subprocess.run(["bash", str(INSTALL), str(d["prefix"]), "--etc", str(d["etc"]), "--cache-dir",
                        str(d["cache"]), "--state-dir", str(d["state"]), "--user", ""],
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    d["seconds"] = time.monotonic() - t0
    d["rc"], d["out"], d["err"] = r.returncode, r.stdout, r.stderr
    print(f"\ninstall-target took {d['seconds']:.0f} s, exit {r.returncode}")
    assert r.returncode in (0, 3), f"install failed (exit {r.returncode}):\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}"
    return d


def venv_python(d) -> str:
    return str(d["prefix"] / ".venv" / "bin" / "python")


def test_install_says_which_python_and_it_is_the_venvs(installed):
    m = re.search(r"^python: (\S+) — Python (\d+\.\d+\.\d+) \((.+?)\)", installed["out"], re.M)
    assert m, installed["out"]
    exe, version = m.group(1), m.group(2)
    got = subprocess.run([venv_python(installed), "-c", "import sys, platform; print(platform.python_version()); "
                          "print(sys.base_prefix)"], capture_output=True, text=True, timeout=60).stdout.split()
    assert got[0] == version and tuple(map(int, version.split(".")[:2])) >= (3, 10)
    assert Path(exe).resolve().is_relative_to(Path(got[1]).resolve()), (exe, got)


def test_target_venv_is_runtime_only_and_imports_the_installed_code(installed):
    code = ("import importlib.util as u, flightsw, sys; "
            "print([m for m in ('pytest', 'hypothesis', 'canopen', 'scipy') if u.find_spec(m)]); "
            "print(flightsw.__file__)")
    r = subprocess.run([venv_python(installed), "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=installed["prefix"])
    extras, where = r.stdout.splitlines()
    assert extras == "[]", extras                            # no test extras on the target
    assert Path(where).is_relative_to(installed["prefix"] / ".venv"), where   # not an editable link to the checkout


def test_installed_files_and_modes(installed):
    cfg, key = installed["etc"] / "flightsw.yaml", installed["etc"] / "link.key"
    assert stat.S_IMODE(cfg.stat().st_mode) == 0o644 and stat.S_IMODE(key.stat().st_mode) == 0o600
    data = yaml.safe_load(cfg.read_text())
    assert data["link"]["key_file"] == str(key)
    assert data["logging"]["dir"] == str(installed["state"] / "logs")
    unit = (installed["prefix"] / "deploy" / "flightsw.service").read_text()
    exe = installed["prefix"] / ".venv" / "bin" / "flightsw"
    assert f"ExecStart={exe} run --config {cfg}\n" in unit
    assert (installed["prefix"] / "deploy" / "rwhil-can@.service").exists()
    out = installed["out"]
    assert f"{cfg}: ok" in out                               # check-config ran on the installed file


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_rendered_unit_verifies_clean(installed):
    """The rendered unit's ExecStart= exists (this install): verified as is, no substitution."""
    r = subprocess.run(["systemd-analyze", "verify", str(installed["prefix"] / "deploy" / "flightsw.service")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and (r.stdout + r.stderr).strip() == "", (r.stdout, r.stderr)


def test_install_compiled_the_cache_and_a_fresh_process_hit_it(installed):
    m = re.search(r"numba cache: compiled (\d+) kernel\(s\) in [\d.]+ s; a fresh process then loaded (\d+) "
                  r"from the cache and compiled (\d+)", installed["out"])
    assert m, installed["out"]
    first, hits, second = map(int, m.groups())
    assert first > 0 and hits > 0 and second == 0       # an empty cache compiles: the counter can see it
    assert any((installed["cache"] / "numba").rglob("*.nbi"))


def test_bench_check_names_the_missing_can_interface(installed):
    out = installed["out"]
    if Path("/sys/class/net/can0").exists():
        pytest.skip("this machine has a can0")
    assert installed["rc"] == 3
    assert "FAILED  CAN: CAN interface 'can0' does not exist" in out and "rwhil-can@can0.service" in out
    assert re.search(r"^(ok|FAILED)\s+real-time: ", out, re.M)


def unit_environment(d) -> dict:
    """The Environment= of the rendered unit (the service runs with these under systemd)."""
    env = {}
    for line in (d["prefix"] / "deploy" / "flightsw.service").read_text().splitlines():
        if line.startswith("Environment="):
            k, _, v = line[len("Environment="):].partition("=")
            env[k] = v
    return env


def emulated_copy(d, tmp_path) -> tuple[Path, socket.socket]:
    """A copy of the installed config with the emulated bus; loopback and free ports (shared
    machine) instead of the installed 0.0.0.0:47200 / 47201 / 47300. Returns (file, ground socket)."""
    data = yaml.safe_load((d["etc"] / "flightsw.yaml").read_text())
    data["can"].update({"interface": "rwhil-emulated", "channel": f"deploy-{os.getpid()}-{time.monotonic_ns()}",
                        "options": {"truth": "builtin"}})
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    data["link"].update({"bind_host": "127.0.0.1", "bind_port": 0, "ground_port": ground.getsockname()[1]})
    data["telemetry"]["port"] = 0
    data["logging"]["dir"] = str(tmp_path / "logs")
    cfg = tmp_path / "flightsw-emulated.yaml"
    cfg.write_text(yaml.safe_dump(data))
    return cfg, ground


def service_env(d) -> dict:
    # as the unit sets them, with the cache of this install
    env = dict(os.environ)
    env.update(unit_environment(d))
    env["NUMBA_CACHE_DIR"] = str(d["cache"] / "numba")
    return env


def _files(root: Path) -> dict:
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*") if p.is_file()}


def test_installed_service_starts_from_the_cache(installed, tmp_path):
    """The installed service, for 10 s, on a copy of the installed config that selects the
    emulated bus: the started event reports no compilation (all kernels from the install-time
    cache), nothing is compiled in the loop either, and the cache is not rewritten."""
    cfg, ground = emulated_copy(installed, tmp_path)
    cache = installed["cache"] / "numba"
    before = _files(cache)
    env = service_env(installed)
    exe = installed["prefix"] / ".venv" / "bin" / "flightsw"
    try:
        r = subprocess.run([str(exe), "run", "--config", str(cfg), "--duration", str(RUN_S)], capture_output=True,
                           text=True, timeout=120, env=env, cwd=installed["prefix"])
    finally:
        ground.close()
    assert r.returncode == 0, r.stderr[-3000:]
    events = {}
    for line in r.stdout.splitlines():
        if line.startswith("{"):
            e = json.loads(line)
            events.setdefault(e["event"], e)
    started, stopped = events["started"], events["stopped"]
    print(f"\nstarted: warm_up_s {started['warm_up_s']}, numba {started['numba']}")
    assert started["numba"]["cache_dir"] == str(cache)
    assert started["numba"]["compiled"] == 0, started["numba"]["compiled_functions"]
    assert started["numba"]["cache_hits"] > 0
    assert stopped["numba"]["compiled"] == 0 and stopped["ticks"] > 0
    assert _files(cache) == before                      # nothing recompiled and written back


def test_wrong_python_is_refused_with_the_version(tmp_path):
    fake = tmp_path / "python3.6"
    fake.write_text("#!/bin/sh\necho 3.6.9\n")
    fake.chmod(0o755)
    r = subprocess.run(["bash", str(INSTALL), str(tmp_path / "prefix"), "--python", str(fake)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert f"wrong Python: --python {fake} is 3.6.9; flightsw needs >= 3.10" in r.stderr
    assert not (tmp_path / "prefix").exists()                # nothing written


def test_no_new_python_and_no_uv_says_how_to_get_one(tmp_path):
    """JetPack 4 as far as this script can see: python3 is 3.6 and there is no uv on PATH."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for tool in ("dirname", "realpath", "id", "awk", "mkdir", "sed", "cat", "cut"):
        (bin_dir / tool).symlink_to(shutil.which(tool))
    (bin_dir / "python3").write_text("#!/bin/sh\necho 3.6.9\n")
    (bin_dir / "python3").chmod(0o755)
    r = subprocess.run([shutil.which("bash"), str(INSTALL), str(tmp_path / "prefix")], capture_output=True,
                       text=True, timeout=60, env={"PATH": str(bin_dir), "HOME": str(tmp_path)})
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "no Python >= 3.10 on PATH (python3 is 3.6.9" in r.stderr and "no uv" in r.stderr
    assert "install.sh" in r.stderr and "--python" in r.stderr


def refused_syscalls(unit_text: str, used: set[str]) -> set[str]:
    """Those of ``used`` the unit's SystemCallFilter= lines refuse, with systemd's rules: the
    first line decides the mode (allow list, or deny list when it starts with "~"), later lines
    of the other kind take their calls out of the set, of the same kind add them. Groups are
    expanded with `systemd-analyze syscall-filter` (this systemd's own definitions)."""
    cache: dict[str, set[str]] = {}

    def expand(item: str) -> set[str]:
        if not item.startswith("@"):
            return {item}
        if item not in cache:
            out = subprocess.run(["systemd-analyze", "syscall-filter", item], capture_output=True, text=True,
                                 timeout=60).stdout
            names: set[str] = set()
            for line in out.splitlines()[1:]:
                t = line.strip()
                if t and not t.startswith("#"):
                    names |= expand(t)
            cache[item] = names
        return cache[item]

    deny_mode = None
    listed: set[str] = set()
    for line in unit_text.splitlines():
        if line.startswith("SystemCallFilter="):
            value = line[len("SystemCallFilter="):]
            deny = value.startswith("~")
            if deny_mode is None:
                deny_mode = deny
            names = set().union(*(expand(x) for x in value.lstrip("~").split()))
            listed = listed | names if deny == deny_mode else listed - names
    if deny_mode is None:
        return set()
    return used & listed if deny_mode else used - listed


@pytest.mark.skipif(shutil.which("strace") is None or shutil.which("systemd-analyze") is None,
                    reason="needs strace and systemd-analyze (apt-get install strace systemd)")
def test_every_system_call_of_a_run_is_allowed_by_the_unit(installed, tmp_path):
    """A filtered call fails with EPERM under the unit: trace a run (warm-up from the cache,
    real-time set-up, the loop, the safe stop) and check every call it made against the filter."""
    unit = (installed["prefix"] / "deploy" / "flightsw.service").read_text()
    probe = {"sched_setscheduler", "sched_setaffinity", "read", "reboot", "mount", "ptrace", "setrlimit"}
    assert refused_syscalls(unit, probe) == {"reboot", "mount", "ptrace", "setrlimit"}
    cfg, ground = emulated_copy(installed, tmp_path)
    trace = tmp_path / "strace.txt"
    exe = installed["prefix"] / ".venv" / "bin" / "flightsw"
    try:
        r = subprocess.run(["strace", "-f", "-c", "-o", str(trace), str(exe), "run", "--config", str(cfg),
                            "--duration", "3"], capture_output=True, text=True, timeout=180,
                           env=service_env(installed), cwd=installed["prefix"])
    finally:
        ground.close()
    assert r.returncode == 0, r.stderr[-2000:]
    used = set()
    for line in trace.read_text().splitlines():
        parts = line.split()
        if parts and parts[0][0].isdigit() and parts[-1] != "total":
            used.add(parts[-1])
    assert len(used) > 30, used                      # the table was read
    refused = refused_syscalls(unit, used)
    assert not refused, f"system calls the unit's filter refuses: {sorted(refused)}"


def test_uv_route_runs_to_the_download_and_says_how_to_mirror_it(tmp_path):
    """The JetPack 4/5 branch (--uv): uv finds no managed Python in PREFIX/python and
    `uv python install` is pointed at an empty local mirror (no download anywhere: the build
    machine cannot reach GitHub), so it fails, and the message says how to bring the build."""
    uv = Path(sys.executable).parent / "uv"               # the test venv's (uv is a test extra)
    if not uv.exists():
        pytest.skip("uv not installed in the test venv (tools/bootstrap installs the test extras)")
    env = dict(os.environ, PATH=f"{uv.parent}:{os.environ['PATH']}",
               UV_PYTHON_INSTALL_MIRROR=(tmp_path / "empty-mirror").as_uri())
    r = subprocess.run(["bash", str(INSTALL), str(tmp_path / "prefix"), "--uv"], capture_output=True,
                       text=True, timeout=300, env=env)
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "--uv given: using a uv-managed standalone Python 3.12" in r.stdout
    assert f"uv-managed Pythons in {tmp_path / 'prefix' / 'python'}" in r.stdout
    assert "uv python install 3.12 failed" in r.stderr and "UV_PYTHON_INSTALL_MIRROR=file://DIR" in r.stderr
    assert not (tmp_path / "prefix" / ".venv").exists()


def test_second_install_keeps_config_key_and_cache(installed):
    """Re-running the installer (an update) keeps the lab's config and key, re-installs the code,
    and finds the numba cache still valid: nothing compiled when no source changed."""
    cfg = installed["etc"] / "flightsw.yaml"
    cfg.write_text(cfg.read_text() + "# edited by the lab\n")
    key_before = (installed["etc"] / "link.key").read_bytes()
    r = subprocess.run(["bash", str(INSTALL), str(installed["prefix"]), "--etc", str(installed["etc"]),
                        "--cache-dir", str(installed["cache"]), "--state-dir", str(installed["state"]),
                        "--user", ""], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode in (0, 3), r.stderr[-3000:]
    assert f"config: {cfg} exists, kept" in r.stdout and cfg.read_text().endswith("# edited by the lab\n")
    assert (installed["etc"] / "link.key").read_bytes() == key_before
    m = re.search(r"numba cache: compiled (\d+) kernel\(s\).*compiled (\d+) \(", r.stdout)
    assert m and m.groups() == ("0", "0"), r.stdout


def test_a_named_service_user_that_does_not_exist_is_refused(tmp_path):
    """A typo in --user must not silently leave the key, cache and state to root (the unit's
    User= could then not read its key): exit 2 naming the option, before anything is made."""
    prefix = tmp_path / "prefix"
    r = subprocess.run(["bash", str(ROOT / "tools" / "install-target"), str(prefix), "--user", "nosuchuser-rwhil"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "--user nosuchuser-rwhil: no such user" in r.stderr
    assert not prefix.exists()
