"""flightsw-profile against real processes: a stand-in service (a real subprocess that burns
CPU in timed cycles, holds a known amount of memory and sends flightsw.timing datagrams over a
real UDP socket), and the real `flightsw run` when it is available.

The stand-in measures its own cycles with perf_counter and keeps Welford counters exactly as
the service's telemetry defines them; the checks compare the profiler's figures with what the
stand-in was told to do (busy-wait durations, memory held, CPU pinning), not with numbers the
profiler printed before.
"""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from flightsw.netutil import free_udp_port  # noqa: E402
from flightsw.profile import parse_main_pid, window_counter, ProfileError  # noqa: E402

FAKE_SERVICE = r'''
import json, math, os, signal, socket, sys, time
args = json.loads(sys.argv[1])
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
durations = []
if args.get("cpu") is not None:
    os.sched_setaffinity(0, {args["cpu"]})
hold = bytearray(args.get("hold_MiB", 0) * 1024 * 1024)
for i in range(0, len(hold), 4096):
    hold[i] = 1                                   # touch every page: resident
class C:
    def __init__(s, kind): s.kind, s.n, s.mean, s.m2, s.min, s.max, s.last = kind, 0, 0.0, 0.0, math.inf, 0.0, 0.0
    def add(s, x):
        s.n += 1; d = x - s.mean; s.mean += d / s.n; s.m2 += d * (x - s.mean)
        s.min = min(s.min, x); s.max = max(s.max, x); s.last = x
    def out(s):
        if s.n == 0:
            return {"kind": s.kind, "count": 0, "mean_us": None, "std_us": None, "min_us": None,
                    "max_us": None, "p99_us": None, "overruns": 0, "last_us": None}
        std = math.sqrt(s.m2 / (s.n - 1)) if s.n > 1 else 0.0
        r = lambda v: round(v * 1e6, 3)
        return {"kind": s.kind, "count": s.n, "mean_us": r(s.mean), "std_us": r(std),
                "min_us": r(s.min), "max_us": r(s.max), "p99_us": r(s.max), "overruns": 0,
                "last_us": r(s.last)}
cyc, task, lat, itv = C("elapsed"), C("elapsed"), C("latency"), C("interval")
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
period, t0 = args["period_s"], time.monotonic()
k, next_emit, prev_start, ticks = 0, t0 + args["emit_s"], None, 0
print("started", flush=True)
phase2_said = False
while True:
    due = t0 + k * period
    now = time.monotonic()
    if now < due:
        time.sleep(due - now)
    start = time.perf_counter(); ms = time.monotonic()
    lat.add(max(ms - due, 0.0))
    if prev_start is not None:
        itv.add(start - prev_start)
    prev_start = start
    el = ms - t0
    busy = args["busy1_s"] if el < args.get("switch_s", 1e9) else args["busy2_s"]
    if el >= args.get("switch_s", 1e9) and not phase2_said:
        print("phase2", flush=True); phase2_said = True
    while time.perf_counter() - start < busy:
        pass
    d = time.perf_counter() - start
    cyc.add(d); task.add(d * 0.5); durations.append(d)
    ticks += 1; k += 1
    now = time.monotonic()
    if now >= next_emit:
        next_emit += args["emit_s"]
        msg = {"type": "flightsw.timing", "version": 1, "pid": args.get("pid_override") or os.getpid(),
               "t_wall": time.time(), "t_sim_s": ticks * period, "mode": "nominal", "ticks": ticks,
               "missed_ticks": 0, "safe_entries": 0, "task_exceptions": 0,
               "counters": {"control: cycle": cyc.out(), "controller: cycle": task.out(),
                            "control: latency": lat.out(), "tick: interval": itv.out()}}
        sock.sendto(json.dumps(msg).encode(), ("127.0.0.1", args["port"]))
    if stop or now - t0 > args.get("life_s", 1e9):
        break
if args.get("dump"):
    with open(args["dump"], "w") as f:
        json.dump(durations, f)
'''


class Fake:
    def __init__(self, **kw):
        self.args = {"period_s": 0.02, "emit_s": 0.25, "busy1_s": 0.004, "busy2_s": 0.004, **kw}
        self.p = subprocess.Popen([sys.executable, "-c", FAKE_SERVICE, json.dumps(self.args)],
                                  stdout=subprocess.PIPE, text=True)
        assert self.p.stdout.readline().strip() == "started"

    @property
    def pid(self):
        return self.p.pid

    def wait_line(self, want):
        assert self.p.stdout.readline().strip() == want

    def stop(self):
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
        self.p.wait(10)
        self.p.stdout.close()


@pytest.fixture
def fakes():
    made = []

    def make(**kw):
        f = Fake(**kw)
        made.append(f)
        return f
    yield make
    for f in made:
        f.stop()


def start_profile(*args):
    return subprocess.Popen([sys.executable, "-m", "flightsw.profile", *map(str, args)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_progress(proc, needle) -> str:
    """Read the profiler's stderr progress lines until one contains needle."""
    seen = ""
    while True:
        line = proc.stderr.readline()
        assert line, f"profiler ended before {needle!r}: {seen}"
        seen += line
        if needle in line:
            return seen


def finish(proc, timeout=60):
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return out, err


def profile(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "flightsw.profile", *map(str, args)],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


# ---- the window arithmetic, against numpy on the raw samples --------------------------------

def snapshot(x: np.ndarray) -> dict:
    """A datagram counter entry for samples x (seconds), as the service computes it."""
    return {"kind": "elapsed", "count": len(x), "mean_us": round(float(x.mean()) * 1e6, 3),
            "std_us": round(float(x.std(ddof=1)) * 1e6, 3) if len(x) > 1 else 0.0,
            "max_us": round(float(x.max()) * 1e6, 3)}


def window_rounding_bounds_us(a_us, b_us):
    """Bounds on a window's mean and sample std (µs) taken from two cumulative counter
    snapshots (prefix ``a``, then ``a`` + ``b``) whose mean and std the datagram rounds to 1 ns.
    Mean: ~n_total · 0.5 ns / n_window. Std: the window's sum of squares is a difference of two
    rounded prefixes; bound its error E from the 0.5 ns rounding of each mean and std, then
    |std − true| <= sqrt(E / (n − 1))."""
    tol_us = 1e-3 * (len(a_us) + len(b_us)) / len(b_us) + 1e-6
    d = 0.5e-3
    e_sq = 0.0
    for x in (a_us, np.concatenate([a_us, b_us])):
        if len(x) == 0:
            continue
        n, m, s = len(x), x.mean(), (x.std(ddof=1) if len(x) > 1 else 0.0)
        e_sq += 2 * n * m * d + 2 * (n - 1) * s * d + 2 * n * d * d
    e_sq += 2 * len(b_us) * b_us.mean() * tol_us + len(b_us) * tol_us ** 2
    return tol_us, math.sqrt(e_sq / (len(b_us) - 1)) + 1e-6


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(1e-4, 0.05), min_size=1, max_size=300),
       st.lists(st.floats(1e-4, 0.05), min_size=2, max_size=300))
def test_window_counter_matches_numpy_on_the_window_samples(before, during):
    a, b = np.array(before), np.array(during)
    w = window_counter(snapshot(a), snapshot(np.concatenate([a, b])))
    assert w["count"] == len(b)
    tol_mean_us, tol_std_us = window_rounding_bounds_us(a * 1e6, b * 1e6)
    assert abs(w["mean_us"] - b.mean() * 1e6) <= tol_mean_us
    assert abs(w["std_us"] - b.std(ddof=1) * 1e6) <= tol_std_us
    if round(b.max() * 1e6, 3) > round(a.max() * 1e6, 3):     # as the datagrams carry them
        assert abs(w["max_us"] - b.max() * 1e6) < 1e-2
    else:
        assert w["max_at_most_us"] >= b.max() * 1e6 - 1e-2


def test_window_counter_from_start_is_the_snapshot():
    x = np.array([0.001, 0.002, 0.004])
    w = window_counter(None, snapshot(x))
    assert w["count"] == 3 and abs(w["mean_us"] - 7000 / 3) < 1e-3
    assert abs(w["std_us"] - x.std(ddof=1) * 1e6) < 1e-2 and w["max_us"] == 4000.0


def test_parse_main_pid():
    assert parse_main_pid("1234\n") == 1234
    assert parse_main_pid("0\n") == 0
    with pytest.raises(ProfileError):
        parse_main_pid("n/a")


# ---- against a stand-in service process -----------------------------------------------------

def test_profile_of_a_running_service(fakes, tmp_path):
    import psutil
    ncpu = os.cpu_count() or 1
    pin = ncpu - 1 if ncpu > 1 else None
    port = free_udp_port()
    dump = tmp_path / "durations.json"
    # phase 1: 12 ms cycles for 1 s; phase 2: 4 ms cycles, while profiled; 20 ms period
    fake = fakes(port=port, busy1_s=0.012, busy2_s=0.004, switch_s=1.0, hold_MiB=200, cpu=pin,
                 dump=str(dump))
    fake.wait_line("phase2")
    out_json, out_png = tmp_path / "p.json", tmp_path / "p.png"
    # the test's own bracket of the stand-in's CPU time, independent of the profiler
    me = psutil.Process(fake.pid)
    c0, w0 = me.cpu_times(), time.monotonic()
    r = profile("--pid", fake.pid, "--duration", 2.5, "--interval", 0.25, "--telemetry-port", port,
                "--json", out_json, "--plot", out_png)
    c1, w1 = me.cpu_times(), time.monotonic()
    fake.stop()
    assert r.returncode == 0, r.stderr + r.stdout
    rep = json.loads(out_json.read_text())
    assert rep["status"] == "ok" and rep["target"]["pid"] == fake.pid

    # the printed table has the paper's three sections and the profiler's own cost
    for needle in ("Execution time (ms)", "CPU usage (%)", "Memory (RAM %)", "Idle (baseline)",
                   "Running", "control: cycle", "profiler's own cost"):
        assert needle in r.stdout, needle
    for c in range(ncpu):
        assert f"CPU{c}" in r.stdout

    tim = rep["timing"]
    assert tim["counters"]["control: cycle"]["role"] == "group"
    assert tim["counters"]["controller: cycle"]["role"] == "task"
    since = tim["counters"]["control: cycle"]["since_start"]
    win = tim["counters"]["control: cycle"]["window"]
    # the window's cycles, from the stand-in's own record of every cycle it ran
    durations_us = np.array(json.loads(dump.read_text())) * 1e6
    lo, hi = tim["window_from"]["ticks"], tim["window_to"]["ticks"]
    cycles = durations_us[lo:hi]
    # how many cycles a 2.5 s window holds is the load's (the stand-in runs when it gets a CPU);
    # that they are the stand-in's own, counted and summed right, is not
    assert win["count"] == hi - lo == len(cycles) and win["count"] >= 2
    assert cycles.min() >= 4000.0                         # all phase-2 cycles (4 ms busy-waits)
    # (the datagram rounds each cumulative mean and std to 1 ns: the window's figures carry
    # that rounding, amplified by the prefix's length; a flat 2 µs was below it on quiet runs)
    tol_mean_us, tol_std_us = window_rounding_bounds_us(durations_us[:lo], cycles)
    assert abs(win["mean_us"] - cycles.mean()) < max(0.01, tol_mean_us)
    assert abs(win["std_us"] - cycles.std(ddof=1)) <= 0.05 * cycles.std(ddof=1) + tol_std_us
    # since start: the service's own cumulative figures, including the 12 ms phase
    allc = durations_us[:hi]
    assert abs(since["mean_us"] - allc.mean()) < 0.01 and abs(since["max_us"] - allc.max()) < 0.01
    assert since["max_us"] >= 12000.0
    if round(cycles.max(), 3) <= round(durations_us[:lo].max(), 3):
        assert "max_at_most_us" in win
    else:
        assert abs(win["max_us"] - cycles.max()) < 0.01
    assert tim["service_in_window"]["ticks"] == hi - lo
    # the table prints the since-start figures in ms
    row = next(line for line in r.stdout.splitlines() if line.strip().startswith("control: cycle"))
    avg_ms, max_ms, std_ms = (float(v) for v in row.split()[2:5])
    assert abs(avg_ms - allc.mean() / 1e3) < 0.001 and abs(max_ms - allc.max() / 1e3) < 0.001
    assert abs(std_ms - allc.std(ddof=1) / 1e3) < 0.001

    # CPU: compare with the test's own bracket (it spans the profiler's start-up too, hence
    # the tolerance); the stand-in busy-waits 4 of every 20 ms
    bracket = 100.0 * ((c1.user - c0.user) + (c1.system - c0.system)) / (w1 - w0)
    svc = rep["cpu"]["service_process_percent"]
    assert abs(svc["mean"] - bracket) <= 0.35 * bracket + 5.0, (svc, bracket)
    assert svc["mean"] > 1.0
    if pin is not None:
        core = rep["cpu"]["per_core"][pin]
        assert core["service_affinity"] and core["percent"]["mean"] >= 0.7 * svc["mean"]
        assert rep["self_cost"]["cpu_affinity"] is not None and pin not in rep["self_cost"]["cpu_affinity"]
    # memory: the stand-in holds 200 MiB resident
    assert rep["memory"]["service_rss_MiB"]["min"] >= 200.0
    assert rep["memory"]["idle_percent"] is None          # no baseline was asked for
    assert 0.0 < rep["memory"]["running_percent"]["mean"] <= 100.0
    # the profiler's own cost is stated, and it is small (it sleeps between samples)
    sc = rep["self_cost"]
    assert 0.0 <= sc["cpu_percent_of_one_core"] < 50.0 and sc["nice"] >= 10
    # the window is round(duration / interval) samples, each at its slot after the attach
    # (a late sample is late, not dropped), so the count is the arguments', not the load's
    t_samples = rep["samples"]["t_s"]
    assert len(t_samples) == round(2.5 / 0.25)
    assert all(t >= 0.25 * (k + 1) - 1e-6 for k, t in enumerate(t_samples))

    # the plot is a readable PNG
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = plt.imread(out_png)
    assert img.shape[0] > 300 and img.shape[1] > 300


def test_baseline_then_wait_for_the_service(fakes, tmp_path):
    port = free_udp_port()
    out_json = tmp_path / "b.json"
    prof = start_profile("--wait-for-pid", "--baseline-seconds", 1, "--interval", 0.25,
                         "--duration", 1.5, "--telemetry-port", port, "--json", out_json,
                         "--wait-timeout", 30)
    try:
        wait_progress(prof, "waiting up to")             # the baseline ran with no service
        fake = fakes(port=port, hold_MiB=100)
    finally:
        out, err = finish(prof)
    assert prof.returncode == 0, err + out
    rep = json.loads(out_json.read_text())
    assert rep["target"]["pid"] == fake.pid              # found through the datagram's pid
    assert rep["baseline_samples"] is not None and len(rep["baseline_samples"]["t_s"]) == 4
    assert all(t < 0 for t in rep["baseline_samples"]["t_s"])   # before the attach
    idle = rep["memory"]["idle_percent"]
    assert idle is not None and idle["n"] == 4
    assert "Idle (baseline)" in out and "not recorded" not in out
    assert rep["memory"]["service_rss_MiB"]["min"] >= 100.0
    assert rep["timing"]["status"] == "ok"


def test_baseline_refused_while_the_service_already_runs(fakes, tmp_path):
    fake = fakes(port=free_udp_port())
    out_json = tmp_path / "x.json"
    r = profile("--pid", fake.pid, "--baseline-seconds", 1, "--duration", 1, "--interval", 0.5,
                "--telemetry-port", free_udp_port(), "--json", out_json)
    assert r.returncode == 2 and "already running" in r.stderr and "--wait-for-pid" in r.stderr
    assert not out_json.exists()


def test_service_that_exits_during_the_profile(fakes, tmp_path):
    port = free_udp_port()
    fake = fakes(port=port)
    out_json = tmp_path / "e.json"
    prof = start_profile("--pid", fake.pid, "--duration", 30, "--interval", 0.25,
                         "--telemetry-port", port, "--json", out_json)
    try:
        wait_progress(prof, f"attached to pid {fake.pid}")
        time.sleep(0.8)
        fake.stop()                                       # the service goes away mid-profile
    finally:
        out, err = finish(prof)
    assert prof.returncode == 3, err + out
    assert f"pid {fake.pid}) exited" in out
    rep = json.loads(out_json.read_text())
    assert rep["status"] == "service_exited" and rep["window_s"] < 30.0
    assert rep["timing"]["status"] == "ok"                # what came before the exit is kept


def test_no_telemetry_is_stated_and_nonzero(tmp_path):
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        port = free_udp_port()
        r = profile("--pid", sleeper.pid, "--duration", 1, "--interval", 0.25,
                    "--telemetry-port", port, "--json", tmp_path / "n.json")
    finally:
        sleeper.kill()
        sleeper.wait()
    assert r.returncode == 4, r.stderr + r.stdout
    assert f"no timing telemetry from pid {sleeper.pid} received on 127.0.0.1:{port}" in r.stdout
    rep = json.loads((tmp_path / "n.json").read_text())
    assert rep["status"] == "no_telemetry" and rep["cpu"]["per_core"][0]["percent"]["n"] >= 3


def test_datagrams_of_another_pid_are_not_taken_for_the_target(fakes, tmp_path):
    port = free_udp_port()
    fakes(port=port, pid_override=1)          # sends timing datagrams claiming pid 1
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        r = profile("--pid", sleeper.pid, "--duration", 1, "--interval", 0.25,
                    "--telemetry-port", port)
    finally:
        sleeper.kill()
        sleeper.wait()
    assert r.returncode == 4 and "came from other pids [1]" in r.stdout


def test_telemetry_off_still_profiles_cpu_and_memory(tmp_path):
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        r = profile("--pid", sleeper.pid, "--duration", 0.6, "--interval", 0.2,
                    "--telemetry-port", 0)
    finally:
        sleeper.kill()
        sleeper.wait()
    assert r.returncode == 0 and "telemetry off" in r.stdout


# ---- bad input: a clear error, exit 2, nothing written -------------------------------------

def dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.mark.parametrize("args, message", [
    (["--pid", "DEAD"], "no process with pid"),
    ([], "name the service"),
    (["--pid", "1", "--unit", "x"], "mutually exclusive"),
    (["--pid", "1", "--interval", "0.01"], "--interval must be >= 0.1"),
    (["--pid", "1", "--duration", "0"], "--duration must be > 0"),
    (["--pid", "1", "--telemetry-port", "70000"], "--telemetry-port must be 0..65535"),
    (["--pid", "1", "--json", "/nonexistent-dir/p.json"], "does not exist"),
    (["--pid", "1", "--plot", "OUT/p.svg"], "name it *.png"),
])
def test_bad_arguments(args, message, tmp_path):
    args = [str(dead_pid()) if a == "DEAD" else a.replace("OUT", str(tmp_path)) for a in args]
    r = profile(*args, "--telemetry-port", free_udp_port()) if "--telemetry-port" not in args \
        else profile(*args)
    assert r.returncode == 2, r.stderr + r.stdout
    assert message in r.stderr and r.stdout == ""
    assert list(tmp_path.iterdir()) == []


def test_telemetry_port_in_use_is_a_clear_error(fakes):
    fake = fakes(port=free_udp_port())
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        r = profile("--pid", fake.pid, "--duration", 1, "--telemetry-port", s.getsockname()[1])
    finally:
        s.close()
    assert r.returncode == 2 and "cannot listen for telemetry on 127.0.0.1:" in r.stderr


def test_unit_without_systemctl_is_a_clear_error(tmp_path):
    env = {**os.environ, "PATH": str(tmp_path)}           # an empty directory: no systemctl
    r = subprocess.run([sys.executable, "-m", "flightsw.profile", "--unit", "flightsw",
                        "--duration", "1", "--telemetry-port", "0"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and "systemctl not found" in r.stderr and "--pid" in r.stderr


@pytest.mark.skipif(__import__("shutil").which("systemctl") is None, reason="no systemctl")
def test_unit_not_running_is_a_clear_error():
    unit = "rwhil-no-such-unit-for-tests.service"
    r = profile("--unit", unit, "--duration", 1, "--telemetry-port", 0)
    assert r.returncode == 2, r.stderr
    # either systemd answers (MainPID=0: not running) or systemctl cannot talk to it
    assert (f"unit {unit!r} is not running" in r.stderr
            or f"systemctl cannot resolve unit {unit!r}" in r.stderr), r.stderr


def test_console_script_is_installed():
    exe = Path(sys.executable).parent / "flightsw-profile"
    if not exe.exists():
        pytest.skip("project not installed in this interpreter's environment")
    r = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "--baseline-seconds" in r.stdout and "--wait-for-pid" in r.stdout


# ---- against the real service -----------------------------------------------------------------

def test_profile_of_the_real_flightsw_service(tmp_path):
    """Baseline first, then `flightsw run` starts; the profiler finds it by its datagrams."""
    import yaml
    cfg = yaml.safe_load((ROOT / "config" / "test-empty.yaml").read_text())
    port = free_udp_port()
    cfg["telemetry"].update(port=port, period_s=0.25)
    cfg["logging"]["dir"] = str(tmp_path / "logs")
    cfg_path = tmp_path / "flightsw.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    period_us = cfg["scheduler"]["base_period_s"] * 1e6
    out_json = tmp_path / "real.json"
    prof = start_profile("--wait-for-pid", "--baseline-seconds", 0.75, "--interval", 0.25,
                         "--duration", 2, "--telemetry-port", port, "--json", out_json,
                         "--wait-timeout", 30)
    svc = None
    try:
        wait_progress(prof, "waiting up to")
        svc = subprocess.Popen([sys.executable, "-m", "flightsw.cli", "run", "--config", str(cfg_path)],
                               cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        out, err = prof.communicate(timeout=60)
    finally:
        for p in (prof, svc):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        svc_rc = svc.wait(20) if svc is not None else None
        if prof.poll() is None:
            prof.kill()
        prof.wait()
    assert prof.returncode == 0, err + out
    assert svc_rc == 0, svc.stderr.read()
    rep = json.loads(out_json.read_text())
    assert rep["target"]["pid"] == svc.pid
    assert rep["baseline_samples"] is not None and rep["memory"]["idle_percent"]["n"] == 3
    tim = rep["timing"]
    assert tim["status"] == "ok" and tim["groups"] == ["fast"]
    cs = tim["counters"]
    assert cs["fast: cycle"]["role"] == "group" and cs["idle: cycle"]["role"] == "task"
    # a group's execution includes its task's
    assert cs["fast: cycle"]["since_start"]["mean_us"] >= cs["idle: cycle"]["since_start"]["mean_us"]
    # tick interval: the configured 10 ms period (a missed tick makes one interval two periods)
    itv = cs["tick: interval"]["since_start"]
    s = tim["service"]
    want = period_us * (itv["count"] + s["missed_ticks"]) / itv["count"]
    assert abs(itv["mean_us"] - want) < 0.05 * period_us, (itv, s)
    assert tim["service_in_window"]["ticks"] > 0
    assert s["mode"] == "nominal" and s["task_exceptions"] == 0
    assert rep["memory"]["service_rss_MiB"]["min"] > 5.0
    assert "fast: cycle" in out and "Idle (baseline)" in out
