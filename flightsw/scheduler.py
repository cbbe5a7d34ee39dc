"""The fixed-rate scheduler: one thread, one base tick, rate groups, absolute deadlines.

Three small pieces, after F Prime's ``Svc/RateGroupDriver`` and ``Svc/ActiveRateGroup``:

- the *driver* (:class:`Scheduler`) waits for tick ``k`` due at ``t0 + k*T`` (absolute: there
  is no accumulated ``t += T``, so no drift over any run length) and hands the tick to every
  rate group whose schedule it hits;
- a *rate group* (:class:`RateGroup`) runs every ``divisor`` base ticks at tick ``offset`` and
  calls its members' ``step(t_s)`` in the declared order;
- members are tasks (``flightsw.ports.Task``): nothing else about them is the scheduler's business.

Late ticks: when the clock is already past tick ``k+1`` on arrival, the ticks in between are
counted in ``missed_ticks`` and only the newest tick is run (once, never a burst of replays);
a rate group whose own tick fell in the gap runs once at the new tick and its start latency
is measured from its own (missed) due time.

Overruns (F Prime's slip flag): a group sets ``active`` at start and clears it at end; finding
it still set at the next start (the previous run never finished, e.g. interrupted) counts a
slip. Execution over ``budget_s`` (the group's from the config; a task's own ``budget_s``
attribute) counts an overrun in that perf counter.

Task exceptions never leave the wheels on a stale command: the exception is counted
(``SystemStatePayload.task_exceptions``), the system enters safe mode (``safe_mode``,
``safe_reason = REASON_TASK_EXCEPTION``, ``safe_entries`` once per entry), every task's
``enter_safe()`` is called, and the traceback is logged once per task (later exceptions of
the same task are only counted). The remaining tasks of the tick still run.

Hot path: no allocation per tick (asserted in tests with the benchmarks' allocation counter).
Loops over members are ``while`` loops over small-int indices (a ``for`` loop allocates an
iterator object), counters are floats, times are floats from ``time.monotonic`` /
``time.perf_counter``. Nothing is logged per tick.

Perf counters: ``"tick: interval"``, per group ``"<group>: latency"`` (actual start -
scheduled start, in the clock's time: real seconds on the wall clock, simulation seconds in
lockstep) and ``"<group>: cycle"``, per task ``"<task>: cycle"``.

Real-time set-up (:func:`setup_realtime`): CPU affinity, SCHED_FIFO + priority when
permitted (else SCHED_OTHER and one warning saying why), ``mlockall`` when permitted (else a
warning). :meth:`Scheduler.run` does ``gc.collect(); gc.freeze(); gc.disable()`` around the
loop and optionally collects generation 0 in slack time.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import os
import resource
import time
import traceback
from array import array

from flightsw.configschema import ConfigError
from flightsw.perf import PerfCounter, PerfSet
from flightsw.ports import SystemStatePayload


class RateGroup:
    """Runs its members every ``divisor`` base ticks, at tick ``offset``, in declared order."""

    __slots__ = ("name", "divisor", "offset", "budget_s", "tasks", "task_perf", "cycle", "latency",
                 "next_k", "active", "slips", "runs", "_n")

    def __init__(self, name: str, tasks, divisor: int = 1, offset: int = 0, budget_s: float = 0.0,
                 perf: PerfSet | None = None):
        if int(divisor) < 1:
            raise ValueError(f"rate group {name!r}: divisor must be >= 1, got {divisor}")
        if not 0 <= int(offset) < int(divisor):
            raise ValueError(f"rate group {name!r}: offset must be in 0..{int(divisor) - 1}, got {offset}")
        perf = perf if perf is not None else PerfSet()
        self.name = name
        self.divisor = float(int(divisor))
        self.offset = float(int(offset))
        self.budget_s = float(budget_s)
        self.tasks = tuple(tasks)
        for t in self.tasks:
            if not callable(getattr(t, "step", None)):
                raise TypeError(f"rate group {name!r}: task {t!r} has no step(t_s)")
        self.latency = perf.add(f"{name}: latency", "latency")
        self.cycle = perf.add(f"{name}: cycle", "elapsed", budget_s)
        self.task_perf = tuple(perf.add(f"{t.name}: cycle", "elapsed", float(getattr(t, "budget_s", 0.0) or 0.0))
                               for t in self.tasks)
        self.next_k = self.offset
        self.active = False
        self.slips = 0.0
        self.runs = 0.0
        self._n = len(self.tasks)


class Scheduler:
    """The rate-group driver and the tick loop. See the module docstring."""

    def __init__(self, clock, base_period_s: float, groups: list[RateGroup] | None = None,
                 system: SystemStatePayload | None = None, log=None, perf: PerfSet | None = None,
                 on_slack=None, gc_gen0_in_slack: bool = False, trace_capacity: int = 0):
        if not base_period_s > 0.0:
            raise ValueError(f"base period must be > 0, got {base_period_s}")
        self.clock = clock
        self.T = float(base_period_s)
        self.perf = perf if perf is not None else PerfSet()
        self.tick_interval = self.perf.add("tick: interval", "interval")
        self.groups: tuple[RateGroup, ...] = ()
        self._ng = 0
        for g in groups or ():
            self.add_group(g)
        self.system = system if system is not None else SystemStatePayload()
        self.log = log
        self.on_slack = on_slack
        self.gc_gen0_in_slack = bool(gc_gen0_in_slack)
        self.t0 = 0.0
        self.k = 0.0                 # index of the next tick to run (float: exact to 2**53)
        self.t_s = 0.0               # time of the last tick run
        self.ticks = 0.0
        self.missed_ticks = 0.0
        self.task_exceptions = 0
        self.waiting = False         # True while a lockstep wait timed out (simulation stalled)
        self.started = False
        self._stop = False
        self._logged_failures: set[str] = set()
        self._trace_on = trace_capacity > 0
        self.trace = array("d", bytes(8 * trace_capacity))      # bench: start latency per tick
        self._trace_idx = list(range(trace_capacity))           # preallocated ints: next() allocates nothing
        self._trace_it = iter(self._trace_idx)
        self.trace_len = 0.0          # float: an int above 256 would allocate per tick

    # ---- construction -------------------------------------------------------------------
    def add_group(self, group: RateGroup) -> RateGroup:
        if any(g.name == group.name for g in self.groups):
            raise ValueError(f"duplicate rate group {group.name!r}")
        self.groups = self.groups + (group,)
        self._ng = len(self.groups)
        return group

    def group(self, name: str, tasks, divisor: int = 1, offset: int = 0, budget_s: float = 0.0) -> RateGroup:
        """Create and add a rate group sharing this scheduler's perf set."""
        return self.add_group(RateGroup(name, tasks, divisor, offset, budget_s, self.perf))

    @property
    def tasks(self) -> list:
        return [t for g in self.groups for t in g.tasks]

    # ---- control ------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Stop at the next tick boundary (safe to call from a signal handler)."""
        self._stop = True
        rs = getattr(self.clock, "request_stop", None)
        if rs is not None:
            rs()

    @property
    def stop_requested(self) -> bool:
        return self._stop

    @property
    def mode(self) -> str:
        return "safe" if self.system.safe_mode else "nominal"

    def start(self, t0_s: float | None = None) -> None:
        """Fix t0 (tick 0 is due at t0); called by run() unless done before."""
        self.t0 = float(self.clock.now() if t0_s is None else t0_s)
        self.k = 0.0
        self.started = True

    # ---- the cycle (no allocation) -------------------------------------------------------
    def step(self) -> bool:
        """Wait for the next tick and run it. False if the wait timed out or a stop was requested."""
        due = self.t0 + self.k * self.T
        if not self.clock.wait_until(due):
            self.waiting = True
            return False
        self.waiting = False
        self.run_tick()
        return True

    def run_tick(self) -> None:
        """Run tick ``k`` now (the clock must be at or past its due time), then advance ``k``."""
        T = self.T
        k = self.k
        due = self.t0 + k * T
        late = self.clock.now() - due
        if late >= T:
            m = late // T
            k += m
            self.missed_ticks += m
            due = self.t0 + k * T
            late -= m * T
        self.tick_interval.tick()
        if self._trace_on:
            try:
                self.trace[next(self._trace_it)] = late
                self.trace_len += 1.0
            except StopIteration:
                self._trace_on = False
        self.ticks += 1.0
        self.t_s = due
        groups = self.groups
        i = 0
        n = self._ng
        while i < n:
            g = groups[i]
            if k >= g.next_k:
                self._run_group(g, due)
                nk = g.next_k + g.divisor
                while nk <= k:
                    nk += g.divisor
                g.next_k = nk
            i += 1
        self.k = k + 1.0

    def _run_group(self, g: RateGroup, t_s: float) -> None:
        if g.active:
            g.slips += 1.0
        g.active = True
        g.runs += 1.0
        g.latency.record(self.clock.now() - (self.t0 + g.next_k * self.T))
        g.cycle.begin()
        tasks = g.tasks
        perfs = g.task_perf
        j = 0
        n = g._n
        while j < n:
            p = perfs[j]
            p.begin()
            try:
                tasks[j].step(t_s)
            except Exception as exc:       # noqa: BLE001 - any task failure -> safe mode
                self._task_failed(tasks[j], exc)
            p.end()
            j += 1
        g.cycle.end()
        g.active = False

    # ---- failures (outside the steady state) ---------------------------------------------
    def _task_failed(self, task, exc: BaseException) -> None:
        sysst = self.system
        self.task_exceptions += 1
        sysst.task_exceptions += 1
        entered = not sysst.safe_mode
        sysst.safe_mode = True
        sysst.safe_reason = SystemStatePayload.REASON_TASK_EXCEPTION
        if entered:
            sysst.safe_entries += 1
        name = getattr(task, "name", repr(task))
        if name not in self._logged_failures:
            self._logged_failures.add(name)
            if self.log is not None:
                self.log.error("task_exception", task=name, t_s=self.t_s, error=repr(exc),
                               traceback="".join(traceback.format_exception(exc)),
                               safe_entries=sysst.safe_entries,
                               note="logged once per task; later exceptions are only counted")
        self.enter_safe_all(reason=SystemStatePayload.REASON_TASK_EXCEPTION)

    def enter_safe_all(self, reason: int = SystemStatePayload.REASON_SHUTDOWN) -> None:
        """Put every task in its safe state (idempotent). Sets the system's safe mode.

        ``safe_entries`` counts entries caused by faults; a shutdown (REASON_SHUTDOWN) is not one.
        """
        sysst = self.system
        if not sysst.safe_mode:
            sysst.safe_mode = True
            sysst.safe_reason = reason
            if reason != SystemStatePayload.REASON_SHUTDOWN:
                sysst.safe_entries += 1
        for t in self.tasks:
            fn = getattr(t, "enter_safe", None)
            if fn is None:
                continue
            try:
                fn()
            except Exception as exc:       # noqa: BLE001
                key = f"{getattr(t, 'name', t)}.enter_safe"
                if key not in self._logged_failures:
                    self._logged_failures.add(key)
                    if self.log is not None:
                        self.log.error("enter_safe_failed", task=getattr(t, "name", repr(t)), error=repr(exc),
                                       traceback="".join(traceback.format_exception(exc)))

    # ---- the loop -----------------------------------------------------------------------
    def run(self, max_ticks: float | None = None, duration_s: float | None = None, manage_gc: bool = True) -> None:
        """Tick until a stop request, ``max_ticks`` ticks run, or ``duration_s`` of clock time.

        gc: full collection, freeze, collector off for the loop; restored on return.
        """
        kmax = float("inf") if max_ticks is None else float(max_ticks)
        gc_was_enabled = gc.isenabled()
        if manage_gc:
            gc.collect()
            gc.freeze()
            gc.disable()
        if not self.started:
            self.start()          # after the collection: tick 0 is not made late by it
        t_end = float("inf") if duration_s is None else self.t0 + float(duration_s)
        try:
            self._loop(kmax, t_end)
        finally:
            if manage_gc:
                gc.unfreeze()
                if gc_was_enabled:
                    gc.enable()

    def _loop(self, kmax: float, t_end: float) -> None:
        clock = self.clock
        T = self.T
        on_slack = self.on_slack
        gen0 = self.gc_gen0_in_slack
        ticks0 = self.ticks
        while not self._stop:
            due = self.t0 + self.k * T
            if due >= t_end:
                break
            if not clock.wait_until(due):
                if self._stop:
                    break
                self.waiting = True
                if on_slack is not None:
                    on_slack(due)
                continue
            self.waiting = False
            self.run_tick()
            if self.ticks - ticks0 >= kmax:
                break
            nxt = self.t0 + self.k * T
            if on_slack is not None:
                on_slack(nxt)
            if gen0 and nxt - clock.now() > 0.5 * T:
                gc.collect(0)

    # ---- telemetry (outside the cycle) ---------------------------------------------------
    def timing_summary(self) -> dict:
        """The scheduler part of the flightsw.timing datagram (see flightsw.telemetry)."""
        s = self.system
        return {"t_sim_s": self.t_s, "mode": self.mode, "ticks": int(self.ticks),
                "missed_ticks": int(self.missed_ticks), "safe_entries": int(s.safe_entries),
                "task_exceptions": int(s.task_exceptions),
                "slips": {g.name: int(g.slips) for g in self.groups},
                "counters": self.perf.summary()}

    def lines(self) -> list[str]:
        return self.perf.lines()


def build_scheduler(cfg, tasks_by_name: dict, clock, system=None, log=None, on_slack=None,
                    trace_capacity: int = 0, members: dict | None = None) -> Scheduler:
    """A scheduler from a SchedulerConfig and the built tasks (by name).

    ``members`` (rate group name -> tasks in run order, from the topology) includes the extra
    tasks builders brought along; without it each group runs the tasks its config lists.
    """
    s = Scheduler(clock, cfg.base_period_s, system=system, log=log, on_slack=on_slack,
                  gc_gen0_in_slack=cfg.gc_gen0_in_slack, trace_capacity=trace_capacity)
    for g in cfg.rate_groups:
        tasks = members[g.name] if members and g.name in members else [tasks_by_name[n] for n in g.tasks]
        s.group(g.name, tasks, g.divisor, g.offset, g.budget_s)
    return s


# ---- real-time set-up -------------------------------------------------------------------
MCL_CURRENT = 1
MCL_FUTURE = 2


def _rtprio_reason(exc: OSError) -> str:
    soft, hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return (f"sched_setscheduler(SCHED_FIFO) failed: {os.strerror(exc.errno or errno.EPERM)} "
            f"(RLIMIT_RTPRIO soft={soft} hard={hard}; needs CAP_SYS_NICE or LimitRTPRIO)")


def setup_realtime(cfg, log=None, config_file: str | None = None) -> dict:
    """Apply CPU affinity, scheduling policy and mlockall from a SchedulerConfig.

    Returns what was actually applied. A CPU outside this process's allowed set raises
    ConfigError (nothing else is changed then); a refused policy or mlockall is a warning.
    """
    applied: dict = {}
    if cfg.cpu_affinity:
        allowed = os.sched_getaffinity(0)
        bad = sorted(set(cfg.cpu_affinity) - allowed)
        if bad:
            raise ConfigError(config_file, "scheduler.cpu_affinity",
                              f"CPU {bad} not available to this process (allowed: {sorted(allowed)})")
        os.sched_setaffinity(0, set(cfg.cpu_affinity))
    applied["cpu_affinity"] = sorted(os.sched_getaffinity(0))

    applied["policy"] = "SCHED_OTHER"
    applied["priority"] = 0
    if cfg.policy == "fifo":
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.priority))
            applied["policy"] = "SCHED_FIFO"
            applied["priority"] = cfg.priority
        except OSError as exc:
            applied["policy_reason"] = _rtprio_reason(exc)
            if log is not None:
                log.warning("realtime_policy_unavailable", wanted="SCHED_FIFO", priority=cfg.priority,
                            used="SCHED_OTHER", reason=applied["policy_reason"])

    applied["mlockall"] = False
    if cfg.mlockall:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            applied["mlockall"] = True
        else:
            e = ctypes.get_errno()
            soft, hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
            applied["mlockall_reason"] = (f"mlockall failed: {os.strerror(e)} (RLIMIT_MEMLOCK soft={soft} "
                                          f"hard={hard}; needs CAP_IPC_LOCK or LimitMEMLOCK=infinity)")
            if log is not None:
                log.warning("mlockall_unavailable", reason=applied["mlockall_reason"])
    return applied


def current_policy() -> str:
    p = os.sched_getscheduler(0)
    return {os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR", os.SCHED_OTHER: "SCHED_OTHER"}.get(p, str(p))


__all__ = ["RateGroup", "Scheduler", "build_scheduler", "setup_realtime", "current_policy", "time"]
