"""The fixed-rate scheduler: one thread, one base tick, rate groups, absolute deadlines.

Three small pieces, after F Prime's ``Svc/RateGroupDriver`` and ``Svc/ActiveRateGroup``, plus
the mode manager they report to:

- the *driver* (:class:`RateGroupDriver`) owns the schedule: tick ``k`` is due at
  ``t0 + k*T`` (absolute: there is no accumulated ``t += T``, so no drift over any run
  length); :meth:`RateGroupDriver.run_tick` counts missed ticks and hands the tick to every
  rate group whose ``divisor`` / ``offset`` it hits;
- a *rate group* (:class:`RateGroup`) runs every ``divisor`` base ticks at tick ``offset``,
  calls its members' ``step(t_s)`` in the declared order and keeps its perf counters and
  slips; members are tasks (``flightsw.ports.Task``): nothing else about them is the
  scheduler's business;
- the *mode manager* (:class:`flightsw.modes.ModeManager`) owns ``SystemStatePayload``: a task
  that raises is reported to it and it decides the rest (safe mode, counting, every task's
  ``enter_safe()``).

:class:`Scheduler` is the driver run by the one thread: it waits on the clock for each due
time, stops at a tick boundary on request, manages the garbage collector around the loop and
calls the service's slack hook between ticks.

Late ticks: when the clock is already past tick ``k+1`` on arrival, the ticks in between are
counted in ``missed_ticks`` and only the newest tick is run (once, never a burst of replays);
a rate group whose own tick fell in the gap runs once at the new tick and its start latency
is measured from its own (missed) due time. In a run of a set duration the newest tick is the
run's last one: ticks run plus ticks missed is the number of due times in the run.

Overruns (F Prime's slip flag): a group sets ``active`` at start and clears it at end; finding
it still set at the next start (the previous run never finished, e.g. interrupted) counts a
slip. Execution over ``budget_s`` (the group's from the config; a task's own ``budget_s``
attribute) counts an overrun in that perf counter.

Task exceptions never leave the wheels on a stale command: the exception is counted (the
scheduler's ``task_exceptions`` and, through the mode manager,
``SystemStatePayload.task_exceptions``), the mode manager enters safe mode
(``REASON_TASK_EXCEPTION``, ``safe_entries`` once per entry) and calls every task's
``enter_safe()`` once per entry, and the traceback is logged once per task (later exceptions
of the same task are only counted). The remaining tasks of the tick still run.

Hot path: no allocation per tick (asserted in tests with the benchmarks' allocation counter).
Loops over members are ``while`` loops over small-int indices (a ``for`` loop allocates an
iterator object), counters are floats, times are floats from ``time.monotonic`` /
``time.perf_counter``. Nothing is logged per tick. The one per-tick hook, ``on_tick(late_s)``
(start latency of the tick; ``None`` in flight), is where a benchmark installs its trace
(the scheduler benchmark's ``LatencyTrace``).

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

from flightsw.configschema import ConfigError
from flightsw.modes import ModeManager
from flightsw.perf import PerfCounter, PerfSet
from flightsw.ports import SystemStatePayload


class RateGroup:
    """Runs its members every ``divisor`` base ticks, at tick ``offset``, in declared order."""

    __slots__ = ("name", "divisor", "offset", "budget_s", "tasks", "task_perf", "cycle", "latency",
                 "next_k", "active", "slips", "runs", "on_task_failed", "_n")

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
        self.next_k = self.offset     # the base tick of this group's next run (float)
        self.active = False
        self.slips = 0.0
        self.runs = 0.0
        self.on_task_failed = None    # (task, exc) -> None, set by the driver; None: the exception propagates
        self._n = len(self.tasks)

    def run(self, t_s: float, latency_s: float) -> None:
        """One run of the members at tick time ``t_s``, started ``latency_s`` after this group's due time."""
        if self.active:
            self.slips += 1.0
        self.active = True
        self.runs += 1.0
        self.latency.record(latency_s)
        self.cycle.begin()
        tasks = self.tasks
        perfs = self.task_perf
        j = 0
        n = self._n
        while j < n:
            p = perfs[j]
            p.begin()
            try:
                tasks[j].step(t_s)
            except Exception as exc:       # noqa: BLE001 - any task failure -> the driver's handler
                if self.on_task_failed is None:
                    raise
                self.on_task_failed(tasks[j], exc)
            p.end()
            j += 1
        self.cycle.end()
        self.active = False


class RateGroupDriver:
    """The schedule: tick ``k`` due at ``t0 + k*T``, divided among rate groups by divisor/offset.

    :meth:`run_tick` runs the current tick once the clock is at or past its due time; it does
    not wait (the :class:`Scheduler` does). ``on_tick(late_s)``, when set, is called once per
    tick with the tick's start latency (a benchmark's trace; not used in flight).
    """

    def __init__(self, clock, base_period_s: float, groups: list[RateGroup] | None = None,
                 perf: PerfSet | None = None, on_tick=None):
        if not base_period_s > 0.0:
            raise ValueError(f"base period must be > 0, got {base_period_s}")
        self.clock = clock
        self.T = float(base_period_s)
        self.perf = perf if perf is not None else PerfSet()
        self.tick_interval: PerfCounter = self.perf.add("tick: interval", "interval")
        self.on_tick = on_tick
        self.groups: tuple[RateGroup, ...] = ()
        self._ng = 0
        self.t0 = 0.0
        self.k = 0.0                 # index of the next tick to run (float: exact to 2**53)
        self.t_s = 0.0               # time of the last tick run
        self.ticks = 0.0
        self.missed_ticks = 0.0
        self.t_end = float("inf")    # a run's end: no tick due at or after it is run or missed
        self.started = False
        for g in groups or ():
            self.add_group(g)

    # ---- construction -------------------------------------------------------------------
    def add_group(self, group: RateGroup) -> RateGroup:
        if any(g.name == group.name for g in self.groups):
            raise ValueError(f"duplicate rate group {group.name!r}")
        group.on_task_failed = self._task_failed
        self.groups = self.groups + (group,)
        self._ng = len(self.groups)
        return group

    def group(self, name: str, tasks, divisor: int = 1, offset: int = 0, budget_s: float = 0.0) -> RateGroup:
        """Create and add a rate group sharing this driver's perf set."""
        return self.add_group(RateGroup(name, tasks, divisor, offset, budget_s, self.perf))

    @property
    def tasks(self) -> list:
        return [t for g in self.groups for t in g.tasks]

    def start(self, t0_s: float | None = None) -> None:
        """Fix t0 (tick 0 is due at t0)."""
        self.t0 = float(self.clock.now() if t0_s is None else t0_s)
        self.k = 0.0
        self.started = True

    # ---- the tick (no allocation) ----------------------------------------------------------
    def run_tick(self) -> None:
        """Run tick ``k`` now (the clock must be at or past its due time), then advance ``k``."""
        T = self.T
        k = self.k
        due = self.t0 + k * T
        late = self.clock.now() - due
        if late >= T:
            m = late // T
            if self.t0 + (k + m) * T >= self.t_end:     # the run's last tick, not one past its end
                m = max(0.0, (self.t_end - self.t0) // T - k)
                while m > 0.0 and self.t0 + (k + m) * T >= self.t_end:
                    m -= 1.0
            k += m
            self.missed_ticks += m
            due = self.t0 + k * T
            late -= m * T
        self.tick_interval.tick()
        if self.on_tick is not None:
            self.on_tick(late)
        self.ticks += 1.0
        self.t_s = due
        groups = self.groups
        i = 0
        n = self._ng
        while i < n:
            g = groups[i]
            if k >= g.next_k:
                g.run(due, self.clock.now() - (self.t0 + g.next_k * T))
                nk = g.next_k + g.divisor
                while nk <= k:
                    nk += g.divisor
                g.next_k = nk
            i += 1
        self.k = k + 1.0

    def _task_failed(self, task, exc: BaseException) -> None:
        raise exc


class Scheduler(RateGroupDriver):
    """The rate-group driver run by the one thread, reporting to a mode manager. See the module docstring.

    ``modes``: the :class:`~flightsw.modes.ModeManager` of the task graph (the topology's
    ``ctx.modes``); without one a manager is made for ``system`` (or a new payload). Every
    rate group's members are registered with it as the group is added.
    """

    def __init__(self, clock, base_period_s: float, groups: list[RateGroup] | None = None,
                 system: SystemStatePayload | None = None, log=None, perf: PerfSet | None = None,
                 on_slack=None, gc_gen0_in_slack: bool = False, on_tick=None,
                 modes: ModeManager | None = None):
        if modes is None:
            modes = ModeManager(system, log)
        elif system is not None and system is not modes.system:
            raise ValueError("Scheduler: system is not the mode manager's system")
        self.modes = modes           # before the groups are added: they register with it
        self.log = log
        self.on_slack = on_slack
        self.gc_gen0_in_slack = bool(gc_gen0_in_slack)
        self.task_exceptions = 0
        self.waiting = False         # True while a lockstep wait timed out (simulation stalled)
        self._stop = False
        super().__init__(clock, base_period_s, groups, perf, on_tick)

    def add_group(self, group: RateGroup) -> RateGroup:
        super().add_group(group)
        self.modes.register(group.tasks)
        return group

    @property
    def system(self) -> SystemStatePayload:
        return self.modes.system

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
        return self.modes.mode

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

    # ---- failures (outside the steady state) ---------------------------------------------
    def _task_failed(self, task, exc: BaseException) -> None:
        self.task_exceptions += 1
        self.modes.task_failed(task, exc, self.t_s)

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
        self.t_end = t_end
        try:
            self._loop(kmax, t_end)
        finally:
            self.t_end = float("inf")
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
        # a lockstep clock: after a stop request the ticks its simulation time already granted
        # still run, so the last logged tick does not depend on when the stop arrived
        granted = getattr(clock, "granted", None)
        while True:
            due = self.t0 + self.k * T
            if self._stop and (granted is None or not granted(due)):
                break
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
                    members: dict | None = None, modes: ModeManager | None = None,
                    on_tick=None) -> Scheduler:
    """A scheduler from a SchedulerConfig and the built tasks (by name).

    ``members`` (rate group name -> tasks in run order, from the topology) includes the extra
    tasks builders brought along; without it each group runs the tasks its config lists.
    ``modes``: the topology's mode manager (``ctx.modes``), shared with the tasks that ask it.
    """
    s = Scheduler(clock, cfg.base_period_s, system=system, log=log, on_slack=on_slack,
                  gc_gen0_in_slack=cfg.gc_gen0_in_slack, on_tick=on_tick, modes=modes)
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


__all__ = ["RateGroup", "RateGroupDriver", "Scheduler", "build_scheduler", "setup_realtime", "current_policy", "time"]
