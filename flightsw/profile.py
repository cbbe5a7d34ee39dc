"""`flightsw-profile`: CPU, memory and loop timing of a running flight service (paper table 2).

Attach to the service by ``--pid N``, by ``--unit NAME`` (systemd: ``systemctl show -p MainPID
--value NAME``), or wait for it to start (``--wait-for-pid``: with ``--unit``, until the unit has
a MainPID; with ``--pid``, until that process exists; alone, until the first timing datagram
arrives on the telemetry port, whose ``pid`` field names the process). ``--baseline-seconds S``
first samples the system with no service running (the paper's "memory % idle"), which only
makes sense when the profiler is started before the service.

What is sampled, every ``--interval`` seconds (1 s by default, 0.1 s at least) for
``--duration`` seconds:

- per-CPU load, ``psutil.cpu_percent(percpu=True)`` (since the previous sample);
- the service process's CPU % (of one core; threads add up) and RSS;
- system memory %, ``psutil.virtual_memory().percent``.

Loop timing comes from the service itself: once per second it sends one UDP datagram of JSON
(``type: flightsw.timing``, version 1) to ``telemetry.host:telemetry.port``; the profiler binds
that port (``--telemetry-port``, default 47300; 0 turns timing off). Counters in the datagram
are cumulative since the service started, so the table reports them "since service start"
(exact: the service's own count, mean, max, sample std), and the JSON also holds the profile
window's figures, derived by differencing the first and last datagram of the window
(count, mean and sample std exactly up to the datagram's 1 ns rounding; the window maximum is
known only when it exceeds the earlier maximum, otherwise an upper bound is given).

The profiler keeps out of the way: it samples at a low rate, lowers its own priority (nice
+10), moves itself off the service's CPUs when the service is pinned to a subset, imports
matplotlib only after sampling, and reports its own CPU cost (``psutil`` on itself) in the
table and the JSON.

Exit codes: 0 profile complete; 2 bad arguments or cannot attach (no such pid, unit not
running, no systemctl, telemetry port in use, baseline asked while the service already runs);
3 the service exited during the profile (what was measured is still printed); 4 no timing
telemetry was received (CPU and memory are still printed).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import select
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_SERVICE_EXITED = 3
EXIT_NO_TELEMETRY = 4

TIMING_TYPE = "flightsw.timing"
TIMING_VERSION = 1
MIN_INTERVAL_S = 0.1
MiB = 1024.0 * 1024.0


def progress(msg: str) -> None:
    """One line on stderr per phase (never per sample): operators and tests can follow along."""
    print(f"flightsw-profile: {msg}", file=sys.stderr, flush=True)


class ProfileError(Exception):
    """A reason the profile cannot start; printed as ``flightsw-profile: error: ...``."""

    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


# ---------------------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------------------

def series_stats(values) -> dict | None:
    """mean / max / min / population std of a list of floats (None if empty)."""
    vals = [float(v) for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return None
    n = len(vals)
    mean = sum(vals) / n
    var = sum((v - mean) ** 2 for v in vals) / n
    return {"mean": mean, "max": max(vals), "min": min(vals), "std": math.sqrt(var), "n": n}


def window_counter(c1: dict | None, c2: dict) -> dict | None:
    """Statistics of the cycles recorded between two cumulative counter snapshots.

    ``c1`` / ``c2`` are datagram counter entries (count, mean_us, std_us sample std, max_us);
    ``c1`` None means "since the start". Returns count, mean_us, std_us (sample std), and
    max_us when the maximum grew in the window, else ``max_at_most_us``.
    """
    n2 = int(c2.get("count") or 0)
    if c2.get("mean_us") is None or n2 <= 0:
        return None
    if c1 is None or c1.get("mean_us") is None or int(c1.get("count") or 0) <= 0:
        n1, m1, s1, max1 = 0, 0.0, 0.0, None
    else:
        n1, m1, s1, max1 = int(c1["count"]), float(c1["mean_us"]), float(c1["std_us"] or 0.0), float(c1["max_us"])
    n = n2 - n1
    if n <= 0:
        return None
    m2, s2 = float(c2["mean_us"]), float(c2["std_us"] or 0.0)
    # sums and sums of squares of the two prefixes (sample std: M2 = s^2 (n - 1))
    q1 = s1 * s1 * max(n1 - 1, 0) + n1 * m1 * m1
    q2 = s2 * s2 * max(n2 - 1, 0) + n2 * m2 * m2
    mean = (n2 * m2 - n1 * m1) / n
    m2_w = max((q2 - q1) - n * mean * mean, 0.0)
    std = math.sqrt(m2_w / (n - 1)) if n > 1 else 0.0
    out = {"count": n, "mean_us": mean, "std_us": std}
    cmax = float(c2["max_us"])
    if max1 is None or cmax > max1:
        out["max_us"] = cmax
    else:
        out["max_at_most_us"] = cmax
    return out


# ---------------------------------------------------------------------------------------
# attaching
# ---------------------------------------------------------------------------------------

def parse_main_pid(text: str) -> int:
    """`systemctl show -p MainPID --value` output -> pid (0: not running)."""
    s = text.strip()
    if not s.isdigit():
        raise ProfileError(f"systemctl printed {s!r} for MainPID, expected a number")
    return int(s)


def unit_main_pid(unit: str) -> int:
    exe = shutil.which("systemctl")
    if exe is None:
        raise ProfileError("systemctl not found: --unit needs systemd; attach with --pid N instead")
    try:
        r = subprocess.run([exe, "show", "-p", "MainPID", "--value", unit],
                           capture_output=True, text=True, timeout=10)
    except subprocess.TimeoutExpired:
        raise ProfileError(f"systemctl show {unit} did not answer within 10 s") from None
    if r.returncode != 0:
        why = (r.stderr.strip() or r.stdout.strip() or f"exit code {r.returncode}").splitlines()
        raise ProfileError(f"systemctl cannot resolve unit {unit!r}: {' / '.join(why)}")
    return parse_main_pid(r.stdout)


def open_process(pid: int) -> psutil.Process:
    try:
        p = psutil.Process(pid)
        if p.status() == psutil.STATUS_ZOMBIE:
            raise ProfileError(f"process {pid} has exited (zombie)")
        return p
    except psutil.NoSuchProcess:
        raise ProfileError(f"no process with pid {pid}") from None
    except psutil.AccessDenied:
        raise ProfileError(f"not permitted to inspect process {pid} (run as its user or root)") from None


def describe_process(p: psutil.Process) -> dict:
    info = {"pid": p.pid}
    try:
        info["name"] = p.name()
        info["cmdline"] = p.cmdline()
        info["cpu_affinity"] = p.cpu_affinity()
    except (psutil.Error, AttributeError):
        pass
    try:
        pol = os.sched_getscheduler(p.pid)
        names = {getattr(os, k): k[6:].lower() for k in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR",
                                                          "SCHED_BATCH", "SCHED_IDLE") if hasattr(os, k)}
        info["sched_policy"] = names.get(pol, str(pol))
        info["sched_priority"] = os.sched_getparam(p.pid).sched_priority
    except (OSError, AttributeError):
        pass
    return info


# ---------------------------------------------------------------------------------------
# telemetry
# ---------------------------------------------------------------------------------------

class TelemetryListener:
    """Binds the service's telemetry port and keeps the valid timing datagrams."""

    def __init__(self, host: str, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as e:
            self.sock.close()
            raise ProfileError(f"cannot listen for telemetry on {host}:{port}: {e.strerror} "
                               "(another profiler or ground tool bound to it?)") from None
        self.sock.setblocking(False)
        self.address = f"{host}:{port}"
        self.received = []          # (t_monotonic, datagram dict) of every valid timing datagram
        self.malformed = 0
        self.foreign = 0            # valid datagrams of some other pid (counted after attach)
        self.foreign_pids = set()

    def wait(self, timeout: float) -> None:
        """Receive for up to ``timeout`` seconds (returns early only at the deadline)."""
        deadline = time.monotonic() + max(timeout, 0.0)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            r, _, _ = select.select([self.sock], [], [], left)
            if r:
                self.drain()

    def drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return
            self._accept(data)

    def _accept(self, data: bytes) -> None:
        try:
            d = json.loads(data.decode("utf-8"))
            ok = (isinstance(d, dict) and d.get("type") == TIMING_TYPE
                  and d.get("version") == TIMING_VERSION and isinstance(d.get("pid"), int)
                  and isinstance(d.get("counters"), dict))
        except (UnicodeDecodeError, ValueError):
            ok = False
        if not ok:
            self.malformed += 1
            return
        self.received.append((time.monotonic(), d))

    def for_pid(self, pid: int, since: float) -> list:
        out = []
        for t, d in self.received:
            if t < since:
                continue
            if d["pid"] == pid:
                out.append((t, d))
            else:
                self.foreign_pids.add(d["pid"])
        self.foreign = sum(1 for t, d in self.received if t >= since and d["pid"] != pid)
        return out

    def close(self) -> None:
        self.sock.close()


# ---------------------------------------------------------------------------------------
# sampling
# ---------------------------------------------------------------------------------------

def mem_percent() -> float:
    """System memory in use, % of total, as psutil's ``percent`` but unrounded."""
    vm = psutil.virtual_memory()
    return 100.0 * (vm.total - vm.available) / vm.total


class Samples:
    def __init__(self):
        self.t = []             # s, relative to the attach time (baseline samples are negative)
        self.percpu = []        # [% per core]
        self.mem_percent = []   # system memory %
        self.service_cpu = []   # % of one core
        self.rss_MiB = []

    def as_dict(self) -> dict:
        d = {"t_s": self.t, "percpu": self.percpu, "mem_percent": self.mem_percent}
        if self.service_cpu:
            d["service_cpu_percent"] = self.service_cpu
            d["service_rss_MiB"] = self.rss_MiB
        return d


def parse_args(argv):
    ap = argparse.ArgumentParser(
        prog="flightsw-profile",
        description="Profile a running flightsw service: CPU per core, memory, loop timing "
                    "(the paper's table 2), with JSON and plot output.")
    who = ap.add_argument_group("target (one of --pid / --unit, or --wait-for-pid)")
    who.add_argument("--pid", type=int, help="process id of the running service")
    who.add_argument("--unit", help="systemd unit name (MainPID via systemctl)")
    who.add_argument("--wait-for-pid", action="store_true",
                     help="wait for the service to start (unit MainPID, the pid, or the first "
                          "telemetry datagram's pid)")
    who.add_argument("--wait-timeout", type=float, default=60.0, metavar="S",
                     help="give up waiting after S seconds (default 60)")
    ap.add_argument("--baseline-seconds", type=float, default=0.0, metavar="S",
                    help="first sample the idle system for S seconds (service not running; default 0: no baseline)")
    ap.add_argument("--duration", type=float, default=30.0, metavar="S",
                    help="profile length in seconds (default 30)")
    ap.add_argument("--interval", type=float, default=1.0, metavar="S",
                    help=f"sampling interval in seconds (default 1, at least {MIN_INTERVAL_S})")
    ap.add_argument("--telemetry-host", default="127.0.0.1",
                    help="address to bind for timing telemetry (default 127.0.0.1)")
    ap.add_argument("--telemetry-port", type=int, default=47300,
                    help="UDP port of the service's timing telemetry (default 47300; 0: off)")
    ap.add_argument("--json", type=Path, metavar="FILE", help="write the full profile as JSON")
    ap.add_argument("--plot", type=Path, metavar="FILE",
                    help="write a PNG: CPU per core, memory and execution time over time")
    ap.add_argument("--no-nice", action="store_true",
                    help="do not lower the profiler's own priority")
    args = ap.parse_args(argv)

    def bad(msg):
        raise ProfileError(msg)
    if args.pid is None and args.unit is None and not args.wait_for_pid:
        bad("name the service: --pid N, --unit NAME, or --wait-for-pid")
    if args.pid is not None and args.unit is not None:
        bad("--pid and --unit are mutually exclusive")
    if args.pid is not None and args.pid <= 0:
        bad(f"--pid must be a positive process id, got {args.pid}")
    if not (math.isfinite(args.duration) and args.duration > 0):
        bad(f"--duration must be > 0 seconds, got {args.duration}")
    if not (math.isfinite(args.interval) and args.interval >= MIN_INTERVAL_S):
        bad(f"--interval must be >= {MIN_INTERVAL_S} s (sample at a low rate), got {args.interval}")
    if args.interval > args.duration:
        bad(f"--interval ({args.interval} s) is longer than --duration ({args.duration} s)")
    if not (math.isfinite(args.baseline_seconds) and args.baseline_seconds >= 0):
        bad(f"--baseline-seconds must be >= 0, got {args.baseline_seconds}")
    if 0 < args.baseline_seconds < args.interval:
        bad(f"--baseline-seconds ({args.baseline_seconds}) is shorter than one --interval")
    if not (math.isfinite(args.wait_timeout) and args.wait_timeout > 0):
        bad(f"--wait-timeout must be > 0, got {args.wait_timeout}")
    if not 0 <= args.telemetry_port <= 65535:
        bad(f"--telemetry-port must be 0..65535, got {args.telemetry_port}")
    if args.wait_for_pid and args.pid is None and args.unit is None and args.telemetry_port == 0:
        bad("--wait-for-pid alone waits for a telemetry datagram: it needs a --telemetry-port")
    for opt, path in (("--json", args.json), ("--plot", args.plot)):
        if path is None:
            continue
        parent = path.resolve().parent
        if not parent.is_dir():
            bad(f"{opt} {path}: directory {parent} does not exist")
        if not os.access(parent, os.W_OK):
            bad(f"{opt} {path}: directory {parent} is not writable")
        if path.is_dir():
            bad(f"{opt} {path}: is a directory")
    if args.plot is not None and args.plot.suffix.lower() != ".png":
        bad(f"--plot {args.plot}: the plot is a PNG, name it *.png")
    return args


class Profiler:
    def __init__(self, args):
        self.args = args
        self.me = psutil.Process()
        self.statements = []
        self.baseline = Samples()
        self.window = Samples()
        self.baseline_s = 0.0
        self.baseline_cut_short = False
        self.service_exit_t = None
        self.proc = None
        self.target = {}
        self.listener = None
        self.t_attach = None
        self.t_end = None
        self.self_nice = None
        self.self_affinity = None

    # ---- phases ------------------------------------------------------------------------
    def run(self) -> dict:
        a = self.args
        t_start = time.monotonic()
        cpu0 = self.me.cpu_times()
        if a.telemetry_port:
            self.listener = TelemetryListener(a.telemetry_host, a.telemetry_port)
        try:
            if not a.no_nice:
                try:
                    self.me.nice(10)
                except psutil.Error:
                    pass
            self.self_nice = self.me.nice()
            pid = self._initial_pid()
            if a.baseline_seconds > 0:
                if pid:
                    raise ProfileError(
                        f"the service (pid {pid}) is already running: a baseline is the system "
                        "without it. Start the profiler with --wait-for-pid --baseline-seconds S, "
                        "then start the service (e.g. systemctl start flightsw)")
                self._baseline()
            if not pid:
                pid = self._wait_for_pid(t_start)
            self._attach(pid)
            self._sample_window()
        finally:
            if self.listener is not None:
                self.listener.drain()
        cpu1 = self.me.cpu_times()
        wall = time.monotonic() - t_start
        used = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
        self.self_cost = {
            "cpu_s": used, "wall_s": wall, "cpu_percent_of_one_core": 100.0 * used / wall,
            "cpu_s_since_process_start": cpu1.user + cpu1.system,
            "rss_MiB": self.me.memory_info().rss / MiB, "nice": self.self_nice,
            "cpu_affinity": self.self_affinity,
        }
        return self.report()

    def _initial_pid(self) -> int:
        a = self.args
        if a.pid is not None:
            if psutil.pid_exists(a.pid):
                open_process(a.pid)
                return a.pid
            if not a.wait_for_pid:
                raise ProfileError(f"no process with pid {a.pid}")
            return 0
        if a.unit is not None:
            pid = unit_main_pid(a.unit)
            if pid == 0 and not a.wait_for_pid:
                raise ProfileError(f"unit {a.unit!r} is not running (MainPID=0); start it, or use "
                                   "--wait-for-pid to wait for it")
            return pid
        return 0

    def _appeared(self) -> int:
        """Pid of the service if it has started (for --wait-for-pid), else 0."""
        a = self.args
        if a.pid is not None:
            return a.pid if psutil.pid_exists(a.pid) else 0
        if a.unit is not None:
            return unit_main_pid(a.unit)
        self.listener.drain()
        return self.listener.received[0][1]["pid"] if self.listener.received else 0

    def _pause(self, seconds: float) -> None:
        if self.listener is not None:
            self.listener.wait(seconds)
        else:
            time.sleep(max(seconds, 0.0))

    def _baseline(self) -> None:
        a = self.args
        progress(f"recording a {a.baseline_seconds:g} s baseline (the service must not be running)")
        psutil.cpu_percent(percpu=True)   # primes the per-CPU counters
        t0 = time.monotonic()
        k = 0
        while True:
            k += 1
            self._pause(t0 + k * a.interval - time.monotonic())
            if self._appeared():
                self.baseline_cut_short = True
                break
            self.baseline.t.append(time.monotonic())
            self.baseline.percpu.append(psutil.cpu_percent(percpu=True))
            self.baseline.mem_percent.append(mem_percent())
            if k * a.interval >= a.baseline_seconds - 1e-9:
                break
        self.baseline_s = time.monotonic() - t0
        if self.baseline_cut_short:
            self.statements.append(
                f"the service started {self.baseline_s:.1f} s into the {a.baseline_seconds:g} s "
                f"baseline: the baseline holds {len(self.baseline.t)} samples")
        if not self.baseline.t:
            self.statements.append("no baseline sample was taken before the service started")

    def _wait_for_pid(self, t_start: float) -> int:
        a = self.args
        deadline = time.monotonic() + a.wait_timeout
        what = (f"unit {a.unit!r} to get a MainPID" if a.unit else f"pid {a.pid} to exist"
                if a.pid else f"a timing datagram on {self.listener.address}")
        progress(f"waiting up to {a.wait_timeout:g} s for {what}")
        while True:
            pid = self._appeared()
            if pid:
                return pid
            if time.monotonic() >= deadline:
                raise ProfileError(f"waited {a.wait_timeout:g} s for {what}; none came")
            self._pause(min(a.interval, 0.5))

    def _attach(self, pid: int) -> None:
        self.proc = open_process(pid)
        self.target = describe_process(self.proc)
        if self.args.unit:
            self.target["unit"] = self.args.unit
        # keep off the service's CPUs when it is pinned to a subset of them
        try:
            svc = set(self.target.get("cpu_affinity") or ())
            all_cpus = set(range(psutil.cpu_count() or 1))
            others = sorted(all_cpus - svc)
            if svc and others:
                self.me.cpu_affinity(others)
            self.self_affinity = self.me.cpu_affinity()
        except (psutil.Error, AttributeError, OSError):
            self.self_affinity = None
        self.proc.cpu_percent(None)
        psutil.cpu_percent(percpu=True)
        self.t_attach = time.monotonic()
        self.t_attach_unix = time.time()
        progress(f"attached to pid {pid}; sampling every {self.args.interval:g} s "
                 f"for {self.args.duration:g} s")

    def _sample_window(self) -> None:
        a = self.args
        n = max(1, int(round(a.duration / a.interval)))
        for k in range(1, n + 1):
            self._pause(self.t_attach + k * a.interval - time.monotonic())
            try:
                with self.proc.oneshot():
                    cpu = self.proc.cpu_percent(None)
                    rss = self.proc.memory_info().rss / MiB
                    status = self.proc.status()
                if status == psutil.STATUS_ZOMBIE:
                    raise psutil.NoSuchProcess(self.proc.pid)
            except psutil.NoSuchProcess:
                self.service_exit_t = time.monotonic() - self.t_attach
                break
            self.window.t.append(time.monotonic() - self.t_attach)
            self.window.percpu.append(psutil.cpu_percent(percpu=True))
            self.window.mem_percent.append(mem_percent())
            self.window.service_cpu.append(cpu)
            self.window.rss_MiB.append(rss)
        self.t_end = time.monotonic()

    # ---- the report ------------------------------------------------------------------
    def report(self) -> dict:
        a = self.args
        ncpu = psutil.cpu_count() or 1
        svc_cpus = set(self.target.get("cpu_affinity") or range(ncpu))
        per_core = []
        for c in range(ncpu):
            st = series_stats([s[c] for s in self.window.percpu if c < len(s)])
            per_core.append({"cpu": c, "service_affinity": c in svc_cpus, "percent": st})
        self.baseline.t = [t - self.t_attach for t in self.baseline.t]   # negative: before attach
        base_cores = [series_stats([s[c] for s in self.baseline.percpu]) for c in range(ncpu)]
        rep = {
            "tool": "flightsw-profile", "version": 1,
            "attached_unix": self.t_attach_unix,
            "target": self.target,
            "settings": {"interval_s": a.interval, "duration_s": a.duration,
                         "baseline_seconds": a.baseline_seconds,
                         "telemetry": self.listener.address if self.listener else None},
            "window_s": (self.t_end - self.t_attach) if self.t_end else 0.0,
            "cpu": {"per_core": per_core,
                    "service_process_percent": series_stats(self.window.service_cpu),
                    "baseline_per_core": base_cores if self.baseline.t else None},
            "memory": {"total_MiB": psutil.virtual_memory().total / MiB,
                       "idle_percent": series_stats(self.baseline.mem_percent),
                       "running_percent": series_stats(self.window.mem_percent),
                       "service_rss_MiB": series_stats(self.window.rss_MiB),
                       "baseline_s": self.baseline_s},
            "self_cost": self.self_cost,
            "samples": self.window.as_dict(),
            "baseline_samples": self.baseline.as_dict() if self.baseline.t else None,
        }
        status = "ok"
        if self.service_exit_t is not None:
            status = "service_exited"
            self.statements.append(f"the service (pid {self.proc.pid}) exited "
                                   f"{self.service_exit_t:.1f} s into the {a.duration:g} s profile")
        rep["timing"] = self._timing()
        if rep["timing"]["status"] == "none" and status == "ok":
            status = "no_telemetry"
        rep["status"] = status
        rep["statements"] = self.statements
        return rep

    def _timing(self) -> dict:
        if self.listener is None:
            self.statements.append("timing telemetry not read (--telemetry-port 0)")
            return {"status": "off"}
        pid = self.proc.pid
        got = self.listener.for_pid(pid, self.t_attach - 1e9)
        in_window = [(t, d) for t, d in got if t >= self.t_attach]
        info = {"address": self.listener.address, "datagrams": len(got),
                "datagrams_in_window": len(in_window), "malformed": self.listener.malformed,
                "other_pid_datagrams": self.listener.foreign,
                "other_pids": sorted(self.listener.foreign_pids)}
        if not got:
            msg = f"no timing telemetry from pid {pid} received on {self.listener.address}"
            if self.listener.foreign:
                msg += (f" ({self.listener.foreign} datagrams came from other pids "
                        f"{sorted(self.listener.foreign_pids)})")
            if self.listener.malformed:
                msg += f" ({self.listener.malformed} malformed datagrams)"
            msg += "; check the service's telemetry.host/telemetry.port"
            self.statements.append(msg)
            info["status"] = "none"
            return info
        info["status"] = "ok"
        last = got[-1][1]
        before = [d for t, d in got if t < self.t_attach]
        first = before[-1] if before else (in_window[0][1] if len(in_window) > 1 else None)
        info["service"] = {k: last.get(k) for k in ("mode", "ticks", "missed_ticks", "safe_entries",
                                                   "task_exceptions", "t_sim_s")}
        info["window_to"] = {k: last.get(k) for k in ("ticks", "missed_ticks", "t_wall", "t_sim_s")}
        if first is not None:
            info["window_from"] = {k: first.get(k) for k in ("ticks", "missed_ticks", "t_wall", "t_sim_s")}
            info["service_in_window"] = {
                k: (last.get(k) or 0) - (first.get(k) or 0)
                for k in ("ticks", "missed_ticks", "safe_entries", "task_exceptions")}
        groups = sorted(n[:-len(": latency")] for n, c in last["counters"].items()
                        if n.endswith(": latency"))
        counters = {}
        for name, c in last["counters"].items():
            if not isinstance(c, dict):
                continue
            base = name.rsplit(": ", 1)[0]
            role = ("group" if base in groups and c.get("kind") == "elapsed" else
                    "task" if c.get("kind") == "elapsed" else c.get("kind"))
            entry = {"kind": c.get("kind"), "role": role, "since_start": c}
            if first is not None and isinstance(first["counters"].get(name), dict):
                entry["window"] = window_counter(first["counters"][name], c)
            series = {"t_s": [], "mean_us": [], "last_us": [], "max_us": []}
            prev = None
            for t, d in got:
                cur = d["counters"].get(name)
                if not isinstance(cur, dict):
                    continue
                w = window_counter(prev, cur) if prev is not None else None
                series["t_s"].append(t - self.t_attach)
                series["mean_us"].append(w["mean_us"] if w else None)
                series["last_us"].append(cur.get("last_us"))
                series["max_us"].append(cur.get("max_us"))
                prev = cur
            entry["series"] = series
            counters[name] = entry
        info["counters"] = counters
        info["groups"] = groups
        return info


# ---------------------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------------------

def _fmt(x, nd=2):
    return "-" if x is None else f"{x:.{nd}f}"


def _row(label, mean, mx, std, nd=2):
    return f"  {label:<34}{_fmt(mean, nd):>10}{_fmt(mx, nd):>10}{_fmt(std, nd):>10}"


def format_table(rep: dict) -> str:
    L = []
    tgt = rep["target"]
    who = f"pid {tgt.get('pid')}" + (f" (unit {tgt['unit']})" if tgt.get("unit") else "")
    pol = tgt.get("sched_policy")
    extra = []
    if pol:
        extra.append(f"{pol} {tgt.get('sched_priority')}")
    if tgt.get("cpu_affinity") is not None:
        extra.append("CPUs " + ",".join(map(str, tgt["cpu_affinity"])))
    L.append(f"flightsw-profile: {who} {tgt.get('name', '')} [{'; '.join(extra)}], "
             f"{rep['window_s']:.1f} s window, {rep['settings']['interval_s']:g} s interval")
    L.append(f"  {'Metric':<34}{'Average':>10}{'Maximum':>10}{'Std.Dev.':>10}")
    tim = rep["timing"]
    L.append("  Execution time (ms), since service start")
    if tim["status"] == "ok":
        cs = tim["counters"]
        order = ([n for n, c in cs.items() if c["role"] == "group"]
                 + [n for n, c in cs.items() if c["role"] == "task"])
        for name in order:
            c = cs[name]["since_start"]
            if c.get("mean_us") is None:
                L.append(_row(f"  {name} (no cycles yet)", None, None, None))
                continue
            label = f"  {name}" if cs[name]["role"] == "group" else f"    {name}"
            L.append(_row(label, c["mean_us"] / 1e3, c["max_us"] / 1e3, c["std_us"] / 1e3, 3))
        lat = [n for n, c in cs.items() if c["kind"] in ("latency", "interval")]
        if lat:
            L.append("  Start latency / tick interval (ms)")
            for name in lat:
                c = cs[name]["since_start"]
                if c.get("mean_us") is not None:
                    L.append(_row(f"  {name}", c["mean_us"] / 1e3, c["max_us"] / 1e3,
                                  c["std_us"] / 1e3, 3))
    else:
        L.append("    not measured: " + ("telemetry off" if tim["status"] == "off"
                                         else "no timing telemetry received"))
    L.append("  CPU usage (%)")
    for pc in rep["cpu"]["per_core"]:
        st = pc["percent"] or {}
        tag = " (flightsw)" if pc["service_affinity"] and not all(
            p["service_affinity"] for p in rep["cpu"]["per_core"]) else ""
        L.append(_row(f"  CPU{pc['cpu']}{tag}", st.get("mean"), st.get("max"), st.get("std"), 1))
    sp = rep["cpu"]["service_process_percent"] or {}
    L.append(_row("  flightsw process (% of one core)", sp.get("mean"), sp.get("max"), sp.get("std"), 1))
    L.append("  Memory (RAM %)")
    idle = rep["memory"]["idle_percent"]
    if idle:
        L.append(_row("  Idle (baseline)", idle["mean"], idle["max"], idle["std"], 2))
    else:
        L.append("    Idle (baseline)                 not recorded (use --wait-for-pid --baseline-seconds S)")
    run = rep["memory"]["running_percent"] or {}
    L.append(_row("  Running", run.get("mean"), run.get("max"), run.get("std"), 2))
    rss = rep["memory"]["service_rss_MiB"] or {}
    L.append(_row("  flightsw RSS (MiB)", rss.get("mean"), rss.get("max"), rss.get("std"), 1))
    if tim["status"] == "ok":
        s = tim["service"]
        L.append(f"  service: mode {s.get('mode')}, {s.get('ticks')} ticks, {s.get('missed_ticks')} "
                 f"missed, {s.get('safe_entries')} safe-mode entries, "
                 f"{s.get('task_exceptions')} task exceptions; {tim['datagrams']} datagrams")
    sc = rep["self_cost"]
    L.append(f"  profiler's own cost: {sc['cpu_percent_of_one_core']:.2f} % of one core "
             f"({sc['cpu_s']:.3f} s CPU in {sc['wall_s']:.1f} s), RSS {sc['rss_MiB']:.0f} MiB, "
             f"nice {sc['nice']}, CPUs {sc['cpu_affinity']}")
    for s in rep["statements"]:
        L.append(f"  NOTE: {s}")
    return "\n".join(L)


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_plot(rep: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    ax = axes[0]
    for src, style in ((rep["samples"], "-"), (rep.get("baseline_samples") or {}, ":")):
        t = src.get("t_s") or []
        pc = src.get("percpu") or []
        for c in range(len(pc[0]) if pc else 0):
            ax.plot(t, [s[c] for s in pc], style, color=f"C{c}",
                    label=f"CPU{c}" if style == "-" else None)
    if rep["samples"].get("service_cpu_percent"):
        ax.plot(rep["samples"]["t_s"], rep["samples"]["service_cpu_percent"], "k--",
                label="flightsw process")
    ax.set_ylabel("CPU [%]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("CPU per core (dotted: baseline, before the service)")
    ax = axes[1]
    for src, style in ((rep.get("baseline_samples") or {}, ":"), (rep["samples"], "-")):
        if src.get("t_s"):
            ax.plot(src["t_s"], src["mem_percent"], style, color="C0")
    ax.set_ylabel("memory [%]")
    ax = axes[2]
    tim = rep["timing"]
    if tim["status"] == "ok":
        k = 0
        for name, c in tim["counters"].items():
            if c["kind"] != "elapsed" or c["role"] != "group":
                continue
            s = c["series"]
            pts = [(t, m / 1e3) for t, m in zip(s["t_s"], s["mean_us"]) if m is not None]
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "-", color=f"C{k}",
                        label=f"{name}: mean per datagram")
            ax.plot(s["t_s"], [None if v is None else v / 1e3 for v in s["max_us"]], ":",
                    color=f"C{k}", label=f"{name}: max since start")
            k += 1
        ax.legend(loc="upper right", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no timing telemetry", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel("execution time [ms]")
    ax.set_xlabel("t since attach [s]")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parse_args(argv)
        rep = Profiler(args).run()
    except ProfileError as e:
        print(f"flightsw-profile: error: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        print("flightsw-profile: interrupted, nothing written", file=sys.stderr)
        return 130
    print(format_table(rep), flush=True)
    if args.json is not None:
        _write_atomic(args.json, (json.dumps(rep, indent=1) + "\n").encode())
    if args.plot is not None:
        write_plot(rep, args.plot)
    if rep["status"] == "service_exited":
        return EXIT_SERVICE_EXITED
    if rep["status"] == "no_telemetry":
        return EXIT_NO_TELEMETRY
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
