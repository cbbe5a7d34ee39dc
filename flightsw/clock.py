"""Every clock of the project, for two concepts: real time, and simulation time that
something other than the clock moves.

- Real time: :class:`WallClock` (``time.monotonic``).
- Simulation time: :class:`ManualClock` (its owner sets or advances it: tests, the MIL loop,
  the ground's controller copy in SIL, the benches, ``flightsw wheels test`` on emulated drives);
  :class:`SyncClock`, a manual clock the emulated drives advance one SYNC period per SYNC
  they see (drives in a process of their own under a lockstep flight);
  :class:`LockstepClock`, the flight scheduler's simulation time, announced by an external
  source (the ground, through the link) that the scheduler waits for.

Every clock has ``now() -> float`` (seconds) and ``kind`` ("wall", "manual", "sync",
"lockstep": the EPOS4 driver does not wait on a "lockstep" clock in safe stop). The clocks a
scheduler can run on (wall, lockstep, manual) also have ``wait_until(t_s) -> bool`` (True once
the clock has reached ``t_s``; False on a timeout or a stop request), ``request_stop()`` and
``clear_stop()``. The scheduler computes absolute deadlines ``t0 + k*T`` and asks the clock to
wait for them; tasks only ever receive the tick time ``t_s`` and cannot tell which clock runs
them.

Times are Python floats (``time.monotonic()``), not ``monotonic_ns()``: ints above 256 are new
heap objects, floats come from the free list, so waiting allocates nothing.

- :class:`WallClock`: ``time.monotonic``; ``wait_until`` sleeps until the absolute deadline
  (``time.sleep`` is ``clock_nanosleep`` underneath and resumes after signals, PEP 475;
  a stop request is seen at the next deadline, i.e. at a tick boundary).
- :class:`LockstepClock`: ``now()`` is the simulated instant the flight software is at: the
  due time of the tick the clock last let through (so tasks, the emulated drives and the
  lateness check all see tick times, and nothing is "late" in lockstep), while
  ``sim_time()`` is the newest simulation time the source has announced; a tick due at most
  ``lead_s`` past it runs without waiting (SIL sets one wheel period: the wheel tick between
  two estimates depends on nothing the ground sends, so it runs while the ground integrates
  the period; a tick with ``link_in`` still waits for its estimate: the configuration
  refuses a lead as long as its period). Simulation time
  comes from an external ``source`` with
  ``wait_for_time(t_s, timeout_s) -> float`` (blocks until the simulation reaches ``t_s`` or
  the timeout, returns the newest known simulation time). The link's UDP endpoint implements
  it from the packets' simulation time. ``LockstepClock.manual()`` is a source-less variant
  for tests: ``advance_to(t)`` moves time, or ``auto=True`` makes every wait succeed
  immediately (simulation as fast as possible).
- :class:`ManualClock`: ``t_s`` is the time; ``advance(dt_s)`` or setting ``t_s`` moves it,
  and ``wait_until(t_s)`` jumps to ``t_s`` at once (a loop that owns simulation time, e.g. MIL,
  runs a scheduler on it).
"""
from __future__ import annotations

import time


class WallClock:
    """Real time: time.monotonic(), sleeping until absolute deadlines."""

    kind = "wall"

    def __init__(self):
        self._stop = False

    def now(self) -> float:
        return time.monotonic()

    def wait_until(self, t_s: float) -> bool:
        while True:
            if self._stop:
                return False
            dt = t_s - time.monotonic()
            if dt <= 0.0:
                return True
            time.sleep(dt)

    def request_stop(self) -> None:
        self._stop = True

    def clear_stop(self) -> None:
        self._stop = False


class _ManualSource:
    """Simulation time held in a float; ``auto`` jumps to whatever time is asked for."""

    __slots__ = ("t_s", "auto")

    def __init__(self, t_s: float = 0.0, auto: bool = False):
        self.t_s = t_s
        self.auto = auto

    def wait_for_time(self, t_s: float, timeout_s: float) -> float:
        if self.auto and t_s > self.t_s:
            self.t_s = t_s
        return self.t_s


class LockstepClock:
    """Simulation time from an external source (a ground simulator), possibly faster than real time."""

    kind = "lockstep"

    def __init__(self, source=None, timeout_s: float = 0.1, t0_s: float = 0.0, lead_s: float = 0.0):
        self._source = source
        self.timeout_s = float(timeout_s)
        self.lead_s = float(lead_s)  # a tick due at most this far past sim_time() needs no wait
        self._t = float(t0_s)        # newest simulation time announced by the source
        self._now = float(t0_s)      # the tick time reached (what now() returns)
        self._stop = False

    @classmethod
    def manual(cls, t0_s: float = 0.0, auto: bool = False) -> "LockstepClock":
        """A clock for tests: move it with ``advance_to(t)`` (or ``auto=True``: never waits)."""
        return cls(_ManualSource(t0_s, auto), timeout_s=0.0, t0_s=t0_s)

    def attach(self, source) -> None:
        """Late binding: the link task creates the endpoint that provides simulation time."""
        if not hasattr(source, "wait_for_time"):
            raise TypeError(f"{type(source).__name__} has no wait_for_time(t_s, timeout_s)")
        self._source = source

    @property
    def attached(self) -> bool:
        return self._source is not None

    def advance_to(self, t_s: float) -> None:
        """Manual clocks only: set the simulation time (never backwards)."""
        src = self._source
        if not isinstance(src, _ManualSource):
            raise TypeError("advance_to() is only for LockstepClock.manual()")
        if t_s > src.t_s:
            src.t_s = t_s
        # a test moving time by hand moves "now" too (this is how lateness is simulated)
        if t_s > self._t:
            self._t = t_s
        if t_s > self._now:
            self._now = t_s

    def now(self) -> float:
        return self._now

    def sim_time(self) -> float:
        return self._t

    def start_at(self, t_s: float) -> None:
        """Set both times (the first simulation time received, before tick 0)."""
        self._t = float(t_s)
        self._now = float(t_s)

    # Simulation times are sums of float periods on two hosts (k * 0.1 on the ground, k' * 0.05
    # here): equal instants may differ in the last bits, so "reached" allows this much.
    EPS_S = 1e-6

    def _time_needed(self, t_s: float) -> float:
        """The simulation time that lets the tick due at ``t_s`` run (the lead, the slack)."""
        return t_s - self.lead_s - self.EPS_S

    def granted(self, t_s: float) -> bool:
        """The simulation time already announced lets the tick due at ``t_s`` run (no wait)."""
        return self._t >= self._time_needed(t_s)

    def wait_until(self, t_s: float) -> bool:
        """True when the tick due at ``t_s`` may run. After a stop request only the ticks the
        announced simulation time already granted run (the lead tick past the last estimate):
        the end of a lockstep run does not depend on when the stop arrived."""
        t_need = self._time_needed(t_s)
        if self._t < t_need:
            if self._stop:
                return False
            t = self._source.wait_for_time(t_need, self.timeout_s)
            if t > self._t:
                self._t = t
            if self._t < t_need or self._stop:
                return False
        if t_s > self._now:
            self._now = t_s
        return True

    def request_stop(self) -> None:
        self._stop = True

    def clear_stop(self) -> None:
        self._stop = False


class ManualClock:
    """Simulation time its owner moves (tests, MIL, benches): ``t_s``, ``advance(dt_s)``."""

    kind = "manual"

    def __init__(self, t_s: float = 0.0):
        self.t_s = t_s

    def now(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s

    def wait_until(self, t_s: float) -> bool:
        self.t_s = t_s
        return True

    def request_stop(self) -> None:
        pass

    def clear_stop(self) -> None:
        pass


class SyncClock(ManualClock):
    """The drives' time in a process of their own under a lockstep flight: the SYNC period
    times the SYNCs seen (the first SYNC is t = 0), moved by :meth:`on_sync`. Simulation time
    moves as fast as the flight's lockstep ticks, and stops when the master stops sending SYNC
    (as the flight's lockstep clock does): every timer of the drives (heartbeats, consumer
    timeouts, scheduled faults) runs on the same time base as the in-process emulator's."""

    kind = "sync"

    def __init__(self, period_s: float):
        super().__init__(0.0)
        self.period_s = float(period_s)
        self.syncs = 0

    def on_sync(self) -> None:
        self.syncs += 1
        self.t_s = (self.syncs - 1) * self.period_s
