"""`flightsw bench scheduler [--json] [--seconds S]`: start latency at 100 Hz vs cyclictest.

Runs the scheduler with an empty task set on the wall clock at 100 Hz for S seconds (60 by
default) with the configured real-time set-up (SCHED_FIFO priority 80 when permitted,
mlockall, gc frozen and off), and ``cyclictest`` (rt-tests) side by side for the same
duration at the same period, policy and priority (and CPU when ``--cpu`` is given). Prints
one JSON object:

- ``latency_median_us`` / ``latency_p99_us`` / ``latency_max_us``: start latency of every
  tick (actual start - ``t0 + k*T``), exact samples (a preallocated :class:`LatencyTrace`
  installed as the scheduler's ``on_tick`` hook, not the histogram);
- ``cyclictest_p99_us`` (+ median, max) from cyclictest's 1 µs histogram, or null and
  ``cyclictest_reason`` when it is not installed or failed; ``p99_ratio`` = ours / cyclictest's;
- ``allocations_per_cycle``: heap allocations per tick of the scheduler core with an empty
  task set (:func:`alloc_factory`, measured by :mod:`flightsw.bench.alloc`), plus the same
  with one idle task in two rate groups and the service's per-tick slack hook;
- ``drift_s``: median start latency over the last 10 % of ticks minus over the first 10 %
  (deadlines are absolute, so a cumulative drift would show as a growing latency), and
  ``missed_ticks``; ``policy``: what was actually applied.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time

from array import array

import numpy as np

from flightsw.bench.alloc import allocations_per_cycle
from flightsw.clock import LockstepClock, WallClock
from flightsw.scheduler import Scheduler, current_policy, setup_realtime
from flightsw.cli import HelpFormatter

PERIOD_S = 0.01


class LatencyTrace:
    """The scheduler's ``on_tick`` hook for the benchmark: every tick's start latency, exactly.

    Preallocated; ``record`` allocates nothing (the slot indices are preallocated ints, the
    count is a float: an int above 256 would allocate per tick); full: further ticks are dropped.
    """

    def __init__(self, capacity: int):
        self.samples = array("d", bytes(8 * capacity))
        self._idx = list(range(capacity))
        self._it = iter(self._idx)
        self._on = capacity > 0
        self.n = 0.0

    def record(self, late_s: float) -> None:
        if self._on:
            try:
                self.samples[next(self._it)] = late_s
                self.n += 1.0
            except StopIteration:
                self._on = False

    def values(self) -> np.ndarray:
        return np.asarray(self.samples[:int(self.n)])


# ---- allocation factories (zero-argument step callables) ---------------------------------
def _manual_stepper(sched: Scheduler, clock: LockstepClock):
    sched.start()

    def step():
        clock.advance_to(sched.t0 + sched.k * sched.T)
        sched.step()
    return step


def alloc_factory():
    """The scheduler core, empty task set, on a manual lockstep clock: one call = one tick."""
    clock = LockstepClock.manual()
    s = Scheduler(clock, PERIOD_S)
    s.group("empty", [], 1, 0, PERIOD_S)
    return _manual_stepper(s, clock)


def alloc_factory_trace():
    """The scheduler core with the benchmark's LatencyTrace installed as on_tick (what run_bench measures)."""
    clock = LockstepClock.manual()
    trace = LatencyTrace(1_000_000)
    s = Scheduler(clock, PERIOD_S, on_tick=trace.record)
    s.group("empty", [], 1, 0, PERIOD_S)
    return _manual_stepper(s, clock)


def alloc_factory_tasks():
    """Two rate groups (divisors 1 and 2) with idle tasks: member loops and counters per task."""
    from flightsw.tasks.testing import IdleTask
    clock = LockstepClock.manual()
    s = Scheduler(clock, PERIOD_S)
    s.group("fast", [IdleTask("a"), IdleTask("b")], 1, 0, PERIOD_S)
    s.group("slow", [IdleTask("c")], 2, 1, 2 * PERIOD_S)
    return _manual_stepper(s, clock)


def alloc_factory_service():
    """The service's scheduler with its per-tick slack hook (housekeeping pushed out of the window)."""
    from pathlib import Path

    from flightsw import topology
    from flightsw.config import load_flight_config
    from flightsw.sdnotify import Notifier
    from flightsw.service import Service

    cfg = load_flight_config(Path(__file__).resolve().parents[2] / "config" / "test-empty.yaml")
    clock = LockstepClock.manual()
    topo = topology.build(cfg, clock, None)
    svc = Service(cfg, clock, topo, None, Notifier(environ={}))
    svc._next_hk = float("inf")
    sched = svc.sched
    sched.start()
    slack = svc._slack

    def step():
        clock.advance_to(sched.t0 + sched.k * sched.T)
        sched.step()
        slack(0.0)
    return step


# ---- cyclictest ----------------------------------------------------------------------------
def _cyclictest_cmd(seconds: float, policy: str, priority: int, cpu: int | None) -> list[str]:
    cmd = ["cyclictest", "-q", "-t1", f"-i{int(PERIOD_S * 1e6)}", f"-D{int(round(seconds))}s", "-m", "-h20000"]
    if policy == "SCHED_FIFO":
        cmd += [f"-p{priority}", "--policy=fifo"]
    else:
        cmd += ["-p0", "--policy=other"]
    if cpu is not None:
        cmd += [f"-a{cpu}"]
    return cmd


def _parse_cyclictest(out: str) -> dict:
    """Histogram lines 'bucket_us count' -> median / p99 / max in µs."""
    counts = {}
    overflows = 0
    mx = None
    for ln in out.splitlines():
        ln = ln.strip()
        if not ln:
            continue
        if ln.startswith("#"):
            if ln.startswith("# Histogram Overflows:"):
                overflows = int(ln.split(":")[1].split()[0])
            elif ln.startswith("# Max Latencies:"):
                mx = int(ln.split(":")[1].split()[0])
            continue
        parts = ln.split()
        if len(parts) >= 2 and parts[0].isdigit() and parts[1].isdigit():
            counts[int(parts[0])] = counts.get(int(parts[0]), 0) + int(parts[1])
    total = sum(counts.values()) + overflows
    if total == 0:
        raise ValueError("cyclictest printed no histogram")

    def q(frac):
        target = frac * total
        acc = 0
        for b in sorted(counts):
            acc += counts[b]
            if acc >= target:
                return float(b)
        return float(mx if mx is not None else max(counts))
    return {"cyclictest_median_us": q(0.5), "cyclictest_p99_us": q(0.99),
            "cyclictest_max_us": float(mx) if mx is not None else None, "cyclictest_samples": total}


# ---- the benchmark -------------------------------------------------------------------------
class _Cfg:
    def __init__(self, policy, priority, cpu):
        self.policy = policy
        self.priority = priority
        self.cpu_affinity = (cpu,) if cpu is not None else ()
        self.mlockall = True


def run_bench(seconds: float, policy: str = "fifo", priority: int = 80, cpu: int | None = None,
              cyclictest: bool = True, alloc: bool = True) -> dict:
    applied = setup_realtime(_Cfg(policy, priority, cpu))
    used = current_policy()
    result: dict = {"benchmark": "scheduler", "period_s": PERIOD_S, "seconds": seconds, "policy": used,
                    "priority": applied.get("priority", 0), "cpu_affinity": applied["cpu_affinity"],
                    "mlockall": applied["mlockall"], "tasks": 0}
    if "policy_reason" in applied:
        result["policy_reason"] = applied["policy_reason"]

    proc = None
    ct_reason = None
    if not cyclictest:
        ct_reason = "disabled (--no-cyclictest)"
    elif shutil.which("cyclictest") is None:
        ct_reason = "cyclictest not installed (Debian package rt-tests)"
    else:
        cmd = _cyclictest_cmd(seconds, used, priority, cpu)
        result["cyclictest_cmd"] = " ".join(cmd)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    n = int(seconds / PERIOD_S) + 10
    clock = WallClock()
    trace = LatencyTrace(n)
    sched = Scheduler(clock, PERIOD_S, on_tick=trace.record)
    sched.group("empty", [], 1, 0, PERIOD_S)
    sched.run(duration_s=seconds)
    lat = trace.values() * 1e6
    m = max(1, len(lat) // 10)
    result.update({
        "ticks": int(sched.ticks), "missed_ticks": int(sched.missed_ticks),
        "latency_median_us": round(float(np.median(lat)), 2),
        "latency_p99_us": round(float(np.percentile(lat, 99)), 2),
        "latency_max_us": round(float(lat.max()), 2),
        "latency_mean_us": round(float(lat.mean()), 2),
        "drift_s": float(np.median(lat[-m:]) - np.median(lat[:m])) * 1e-6,
        "tick_interval_mean_us": round(sched.tick_interval.mean * 1e6, 3),
    })

    if proc is not None:
        try:
            out, err = proc.communicate(timeout=seconds + 30)
            if proc.returncode != 0:
                ct_reason = f"cyclictest exit {proc.returncode}: {err.strip()[-300:]}"
            else:
                result.update(_parse_cyclictest(out))
        except (subprocess.TimeoutExpired, ValueError) as exc:
            proc.kill()
            ct_reason = f"cyclictest failed: {exc}"
    if ct_reason is not None:
        result.update({"cyclictest_p99_us": None, "cyclictest_reason": ct_reason})
    ct = result.get("cyclictest_p99_us")
    result["p99_ratio"] = round(result["latency_p99_us"] / ct, 3) if ct else None

    if alloc:
        a = allocations_per_cycle("flightsw.bench.scheduler:alloc_factory")
        result.update(a)
        result["allocations_per_cycle_tasks"] = allocations_per_cycle(
            "flightsw.bench.scheduler:alloc_factory_tasks")["allocations_per_cycle"]
        result["allocations_per_cycle_service"] = allocations_per_cycle(
            "flightsw.bench.scheduler:alloc_factory_service")["allocations_per_cycle"]
    return result


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="flightsw bench scheduler", formatter_class=HelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object (the default output)")
    ap.add_argument("--seconds", type=float, default=60.0, help="how long each side runs, s")
    ap.add_argument("--policy", choices=("fifo", "other"), default="fifo",
                    help="scheduling policy of the timed thread (fifo: SCHED_FIFO, needs CAP_SYS_NICE)")
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority, 1..99")
    ap.add_argument("--cpu", type=int, default=None, help="pin both to this CPU")
    ap.add_argument("--no-cyclictest", action="store_true", help="skip the cyclictest (rt-tests) comparison")
    ap.add_argument("--no-alloc", action="store_true", help="skip the allocation count")
    args = ap.parse_args(argv)
    if not args.seconds > 0:
        print("error: --seconds: must be > 0", file=sys.stderr)
        return 2
    if not 1 <= args.priority <= 99:
        print(f"error: --priority: must be in 1..99, got {args.priority}", file=sys.stderr)
        return 2
    if args.cpu is not None and args.cpu not in os.sched_getaffinity(0):
        print(f"error: --cpu: CPU {args.cpu} not available (allowed: {sorted(os.sched_getaffinity(0))})",
              file=sys.stderr)
        return 2
    t = time.monotonic()
    r = run_bench(args.seconds, args.policy, args.priority, args.cpu, not args.no_cyclictest, not args.no_alloc)
    r["bench_wall_s"] = round(time.monotonic() - t, 2)
    print(json.dumps(r))
    return 0


class _AllocatingTask:
    """Negative control: builds a list each step (one allocation per cycle at least)."""
    name = "allocating"

    def step(self, t_s: float) -> None:
        self.last = [t_s, t_s]


def alloc_factory_negative_control():
    """Same as alloc_factory_tasks but with a task that allocates: the measurement must see it."""
    clock = LockstepClock.manual()
    s = Scheduler(clock, PERIOD_S)
    s.group("fast", [_AllocatingTask()], 1, 0, PERIOD_S)
    return _manual_stepper(s, clock)
