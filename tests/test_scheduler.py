"""Scheduler: absolute deadlines, rate groups, missed ticks, safe mode, stop, allocations."""
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from flightsw.bench.alloc import allocations_per_cycle
from flightsw.clock import LockstepClock, WallClock
from flightsw.ports import SystemStatePayload
from flightsw.scheduler import Scheduler, setup_realtime
from flightsw.tasks.testing import IdleTask, RaiseTask, RecordTask

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class ListLog:
    """A real (minimal) logger that keeps the events it receives."""

    def __init__(self):
        self.events = []

    def _add(self, level, event, **kw):
        self.events.append((level, event, kw))

    def error(self, event, **kw):
        self._add("error", event, **kw)

    def warning(self, event, **kw):
        self._add("warning", event, **kw)

    def info(self, event, **kw):
        self._add("info", event, **kw)


def test_lockstep_million_ticks_land_exactly_on_due_times():
    n = 1_000_000
    T = 0.05                          # not a binary fraction: accumulation would drift
    t0 = 1234.5
    clock = LockstepClock.manual(t0_s=t0, auto=True)
    rec = RecordTask(capacity=n)
    s = Scheduler(clock, T)
    s.group("g", [rec], 1, 0, T)
    s.run(max_ticks=n)
    assert rec.n == n and s.ticks == n and s.missed_ticks == 0
    expected = t0 + np.arange(n, dtype=np.float64) * T     # due time of tick k, computed independently
    assert np.array_equal(rec.t_s, expected)
    # the test is sensitive: naive accumulation t += T is off by much more than one ulp
    naive = np.cumsum(np.full(n, T)) - T + t0
    assert np.max(np.abs(naive - expected)) > 1e-9
    assert s.perf.counters["g: latency"].max == 0.0


class _StallingClock:
    """Wall-like clock on a number line: every wait lands exactly on its due time, except that
    the tick run at ``stall_at_s`` takes ``stall_s`` (now() jumps), as a preempted process would."""

    kind = "manual"

    def __init__(self, stall_at_s: float, stall_s: float):
        self.t = 0.0
        self.stall_at_s, self.stall_s = stall_at_s, stall_s

    def now(self) -> float:
        return self.t

    def wait_until(self, t_s: float) -> bool:
        self.t = max(self.t, t_s)
        return True

    def stall(self, t_s: float) -> None:
        if abs(t_s - self.stall_at_s) < 1e-9:
            self.t += self.stall_s

    def request_stop(self) -> None:
        pass

    def clear_stop(self) -> None:
        pass


@pytest.mark.parametrize("stall_periods", [3.5, 7.2, 12.0, 1e6])
def test_a_late_tick_near_the_end_of_a_run_neither_runs_nor_misses_ticks_past_it(stall_periods):
    """Ticks run + ticks missed = due times in the run, and no tick at or after its end is run,
    however late the last wake-up (seen under load: 296 run + 9 missed of 300 due, one run
    past the end)."""
    T, n = 0.01, 20
    clock = _StallingClock(stall_at_s=16 * T, stall_s=stall_periods * T)
    ran = []

    class Task:
        name = "stamp"

        def step(self, t_s):
            ran.append(t_s)
            clock.stall(t_s)

    s = Scheduler(clock, T)
    s.group("g", [Task()], 1, 0, T)
    s.run(duration_s=n * T, manage_gc=False)
    assert s.ticks + s.missed_ticks == n
    assert max(ran) < n * T - 1e-12
    assert ran[:17] == pytest.approx([k * T for k in range(17)], abs=1e-12)
    # after the stall the newest due tick inside the run is run, once
    late_k = min(16 + int(stall_periods), n - 1)
    assert ran[17] == pytest.approx(late_k * T, abs=1e-12)


def test_wall_clock_100hz_has_no_cumulative_drift():
    T = 0.01
    n = 300
    clock = WallClock()

    class Stamp:
        name = "stamp"

        def __init__(self):
            self.sched = np.zeros(n + 50)
            self.actual = np.zeros(n + 50)
            self.i = 0

        def step(self, t_s):
            self.sched[self.i] = t_s
            self.actual[self.i] = time.monotonic()
            self.i += 1

    st = Stamp()
    s = Scheduler(clock, T)
    s.group("g", [st], 1, 0, T)
    s.run(duration_s=n * T)
    m = st.i
    assert m + s.missed_ticks == n                     # every due time accounted for
    assert m >= n // 2
    lateness = st.actual[:m] - st.sched[:m]
    assert np.all(lateness >= 0)
    # the scheduled times are exactly t0 + k*T (k from the schedule, not accumulated)
    k = np.rint((st.sched[:m] - s.t0) / T)
    assert np.array_equal(st.sched[:m], s.t0 + k * T)
    # no cumulative drift: each run tick is a distinct due time of the schedule, in order, so a
    # late wake-up shifts no later tick (how late a wake-up is, is the load's: flightsw bench
    # scheduler measures it)
    assert np.all(np.diff(k) >= 1) and k[0] >= 0 and k[-1] <= n - 1


def test_rate_group_divisors_offsets_and_declared_order():
    order = []

    class Named:
        def __init__(self, name):
            self.name = name

        def step(self, t_s):
            order.append((round(t_s / 0.1), self.name))

    clock = LockstepClock.manual(auto=True)
    s = Scheduler(clock, 0.1)
    s.group("fast", [Named("a"), Named("b")], 1, 0)
    s.group("half", [Named("c")], 2, 1)
    s.group("third", [Named("d"), Named("e")], 3, 0)
    s.run(max_ticks=12)
    expected = []
    for k in range(12):
        expected += [(k, "a"), (k, "b")]
        if k % 2 == 1:
            expected.append((k, "c"))
        if k % 3 == 0:
            expected += [(k, "d"), (k, "e")]
    assert order == expected


def test_missed_ticks_counted_not_replayed_lockstep():
    """A task that makes the (simulated) tick take 3.5 periods: exactly 2 ticks missed, no burst."""
    T = 0.1
    clock = LockstepClock.manual(auto=True)
    seen = []

    class Slow:
        name = "slow"

        def step(self, t_s):
            seen.append(t_s)
            if len(seen) == 5:
                clock.advance_to(t_s + 3.5 * T)

    s = Scheduler(clock, T)
    s.group("g", [Slow()], 1, 0)
    s.run(max_ticks=10)
    assert s.missed_ticks == 2
    k = [round(t / T) for t in seen]
    assert k == [0, 1, 2, 3, 4, 7, 8, 9, 10, 11]
    # the group's start latency is measured from its own first missed due time (tick 5 at 0.5 s);
    # it started at 0.75 s
    assert s.perf.counters["g: latency"].max == pytest.approx(2.5 * T)


def test_missed_ticks_wall_clock_with_injected_slow_task():
    from flightsw.tasks.testing import SleepTask
    T = 0.01
    rec = RecordTask(capacity=1000)
    slow = SleepTask(sleep_s=0.045, every=20)         # ~4.5 periods of busy time every 20th call
    s = Scheduler(WallClock(), T)
    s.group("g", [rec, slow], 1, 0, T)
    s.run(duration_s=1.0)
    k = np.rint((rec.t_s[:rec.n] - s.t0) / T)
    gaps = np.diff(k) - 1                              # ticks skipped between runs, from the tick times
    assert s.missed_ticks == gaps.sum()                # the counter matches what really happened
    assert (gaps >= 3).sum() >= 3                      # each slow call skipped >= 3 ticks ...
    assert np.all(gaps[gaps > 0] <= 6)                 # ... run once afterwards, not replayed
    assert s.perf.counters["g: cycle"].overruns >= 3
    assert s.perf.counters["sleep: cycle"].max >= 0.045


def test_raising_task_enters_safe_mode_counted_and_logged_once():
    log = ListLog()
    before, after = IdleTask("before"), IdleTask("after")
    boom = RaiseTask(at_s=0.5)
    clock = LockstepClock.manual(auto=True)
    system = SystemStatePayload()
    s = Scheduler(clock, 0.1, system=system, log=log)
    s.group("g", [before, boom, after], 1, 0)
    calls = []
    after.step = lambda t_s: calls.append(t_s)        # the task after the failing one still runs
    s.run(max_ticks=20)
    assert boom.raised == 15                           # ticks 5..19
    assert system.task_exceptions == 15 and s.task_exceptions == 15
    assert system.safe_mode and system.safe_reason == SystemStatePayload.REASON_TASK_EXCEPTION
    assert system.safe_entries == 1
    assert before.safe_calls >= 1 and boom.safe_calls >= 1 and after.safe_calls >= 1
    assert len(calls) == 20
    errors = [e for e in log.events if e[1] == "task_exception"]
    assert len(errors) == 1
    assert errors[0][2]["task"] == "raise"
    assert "injected failure" in errors[0][2]["traceback"] and "Traceback" in errors[0][2]["traceback"]
    assert s.timing_summary()["mode"] == "safe"


def test_on_tick_hook_gets_every_tick_start_latency():
    """The bench's trace is a hook: one call per tick run, with that tick's start latency."""
    from flightsw.bench.scheduler import LatencyTrace
    T = 0.1
    clock = LockstepClock.manual(auto=True)
    trace = LatencyTrace(8)
    seen = []

    class Slow:
        name = "slow"

        def step(self, t_s):
            seen.append(t_s)
            if len(seen) == 5:
                clock.advance_to(t_s + 3.5 * T)     # the next tick starts at 0.75 s: ticks 5, 6 missed

    s = Scheduler(clock, T, on_tick=trace.record)
    s.group("g", [Slow()], 1, 0)
    s.run(max_ticks=10)
    assert s.ticks == 10 and trace.n == 8                        # full after 8 samples, no error
    assert trace.values() == pytest.approx([0, 0, 0, 0, 0, 0.5 * T, 0, 0], abs=1e-12)
    assert Scheduler(clock, T).on_tick is None                   # flight: no hook


def test_driver_and_group_without_handler_propagate_task_exceptions():
    """Only the Scheduler turns a task exception into safe mode; the bare pieces re-raise it."""
    from flightsw.scheduler import RateGroup, RateGroupDriver
    clock = LockstepClock.manual(auto=True)
    d = RateGroupDriver(clock, 0.1)
    d.group("g", [RaiseTask()])
    d.start()
    with pytest.raises(RuntimeError, match="injected failure"):
        d.run_tick()
    with pytest.raises(RuntimeError, match="injected failure"):
        RateGroup("solo", [RaiseTask()]).run(0.0, 0.0)


def test_stop_request_ends_at_tick_boundary():
    clock = LockstepClock.manual(auto=True)
    s = Scheduler(clock, 0.1)
    ran = []

    class Stopper:
        name = "stopper"

        def step(self, t_s):
            ran.append("stopper")
            if len(ran) == 3 * 2 - 1:
                s.request_stop()

    class Tail:
        name = "tail"

        def step(self, t_s):
            ran.append("tail")

    s.group("g", [Stopper(), Tail()], 1, 0)
    s.run(max_ticks=100)
    assert ran == ["stopper", "tail"] * 3              # the tick in progress completed, no more
    assert s.ticks == 3


@pytest.mark.parametrize("factory", ["alloc_factory", "alloc_factory_tasks", "alloc_factory_service",
                                     "alloc_factory_trace"])
def test_zero_allocations_per_tick(factory):
    r = allocations_per_cycle(f"flightsw.bench.scheduler:{factory}")
    assert r["allocations_per_cycle"] is not None, r
    assert r["allocations_per_cycle"] == 0.0, r


def test_allocation_measurement_sees_an_allocating_task():
    r = allocations_per_cycle("flightsw.bench.scheduler:alloc_factory_negative_control")
    assert r["allocations_per_cycle"] is not None and r["allocations_per_cycle"] >= 1.0, r


def test_setup_realtime_rejects_unavailable_cpu():
    from flightsw.configschema import ConfigError

    class Cfg:
        cpu_affinity = (max(os.sched_getaffinity(0)) + 64,)
        policy = "other"
        priority = 10
        mlockall = False
    before = os.sched_getaffinity(0)
    with pytest.raises(ConfigError) as ei:
        setup_realtime(Cfg(), None, "x.yaml")
    assert "scheduler.cpu_affinity" in str(ei.value) and "x.yaml" in str(ei.value)
    assert os.sched_getaffinity(0) == before


_CHILD = r"""
import json, os, resource, sys
resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))
from flightsw.scheduler import setup_realtime, current_policy   # import first: the venv may be unreadable after
if os.getuid() == 0:
    os.setgid(65534); os.setuid(65534)          # drop CAP_SYS_NICE / CAP_IPC_LOCK
class Cfg:
    cpu_affinity = (); policy = "fifo"; priority = 50; mlockall = True
events = []
class Log:
    def warning(self, event, **kw): events.append([event, kw])
applied = setup_realtime(Cfg(), Log())
print(json.dumps({"applied": applied, "events": events, "policy": current_policy()}))
"""


def test_unprivileged_fallback_to_sched_other_with_one_warning_each():
    import json
    r = subprocess.run([sys.executable, "-c", _CHILD], cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env={**os.environ, "PYTHONPATH": ROOT})
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout.strip().splitlines()[-1])
    assert d["policy"] == "SCHED_OTHER" and d["applied"]["policy"] == "SCHED_OTHER"
    names = [e[0] for e in d["events"]]
    assert names.count("realtime_policy_unavailable") == 1
    assert names.count("mlockall_unavailable") == 1
    assert "RLIMIT_RTPRIO" in d["applied"]["policy_reason"]
