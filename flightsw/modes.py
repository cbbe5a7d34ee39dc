"""The mode manager: the one writer of :class:`flightsw.ports.SystemStatePayload`.

Every task reads ``ports.system.safe_mode`` (and holds its outputs while it is set); only the
:class:`ModeManager` writes it. The scheduler asks it when a task raises
(:meth:`ModeManager.task_failed`), ``link_in`` asks it when estimates go stale and when they
come back (:meth:`ModeManager.request_safe` / :meth:`ModeManager.request_nominal` with
``REASON_STALE_ESTIMATE``), the service asks it at stop (:meth:`ModeManager.shutdown`). The
topology creates one per task graph (``BuildContext.modes``); the scheduler runs with the same
one and registers its rate groups' members with it.

What a reason does (the table :data:`POLICY`, one line per reason):

- ``REASON_STALE_ESTIMATE`` — *held*: safe mode is entered and counted, the tasks are not
  called (they hold on the flag: the controller outputs zero, command conversion holds the
  wheels), and it is left by ``request_nominal(REASON_STALE_ESTIMATE)`` while it is still the
  reason.
- ``REASON_WHEEL_LOST`` — *held*, as a stale estimate: the wheel task asks for it when a wheel
  becomes unavailable and ``wheels.on_wheel_lost`` is ``safe_mode`` (the default,
  ``continue``, goes on with the remaining wheels), and leaves it when every wheel is back.
- ``REASON_TASK_EXCEPTION`` — *latched*: the reason is set even over a held safe mode (which
  is then no longer left by the link), and every registered task's ``enter_safe()`` is called
  once per safe episode (the first latched request of the episode; later ones are only
  counted). Never left.
- ``REASON_ESTIMATOR_STARVED`` / ``REASON_ESTIMATOR_DIVERGED`` — *held*, like a stale
  estimate: asked and left by the attitude task (flightsw/tasks/attitude.py).
- ``REASON_SHUTDOWN`` (:meth:`shutdown`) — not an entry: ``safe_entries`` is not counted, the
  reason is set only if the system was nominal, and every task's ``enter_safe()`` is called
  (at every stop, whatever was called before: the last guarantee that the wheels are safe).

``safe_entries`` counts the transitions nominal -> safe caused by faults (stale estimates,
task exceptions): one per episode, however many requests the episode brings.
``task_exceptions`` counts every exception (:meth:`task_failed`).

An ``enter_safe()`` that raises does not stop the others; its traceback is logged once per
task (``enter_safe_failed``). A task's own exception is logged once per task
(``task_exception``); later ones are only counted.

Nothing here runs per tick in the steady state: a request is a rare event and may allocate
and log. ``mode`` / ``safe`` read the flag.
"""
from __future__ import annotations

import traceback

from flightsw.ports import SystemStatePayload

R = SystemStatePayload

#: reason -> (counts as an entry, overrides the reason of a safe mode already entered,
#:            calls every task's enter_safe(), left by request_nominal(reason))
POLICY: dict[int, tuple[bool, bool, bool, bool]] = {
    R.REASON_STALE_ESTIMATE: (True, False, False, True),      # held: tasks hold on the flag
    R.REASON_WHEEL_LOST: (True, False, False, True),          # held, as a stale estimate
    R.REASON_TASK_EXCEPTION: (True, True, True, False),       # latched
    R.REASON_SHUTDOWN: (False, False, True, False),           # the stop: not an entry
    R.REASON_ESTIMATOR_STARVED: (True, False, False, True),   # held: the attitude task leaves it
    R.REASON_ESTIMATOR_DIVERGED: (True, False, False, True),  # held: left after a new TRIAD and updates
}


class ModeManager:
    """Owns a :class:`SystemStatePayload`: safe-mode entry, exit, counters. See the module docstring."""

    def __init__(self, system: SystemStatePayload | None = None, log=None):
        self.system = system if system is not None else SystemStatePayload()
        self.log = log
        self.tasks: tuple = ()          # whose enter_safe() a latched entry calls, in registration order
        self._tasks_safe = False        # enter_safe() already called in this safe episode
        self._logged: set[str] = set()

    # ---- wiring (outside the cycle) ---------------------------------------------------------
    def register(self, tasks) -> None:
        """Add tasks (once each, by identity) to those a latched safe entry puts in their safe state."""
        have = {id(t) for t in self.tasks}
        new = []
        for t in tasks:
            if id(t) not in have:
                have.add(id(t))
                new.append(t)
        self.tasks = self.tasks + tuple(new)

    # ---- state ----------------------------------------------------------------------------
    @property
    def safe(self) -> bool:
        return self.system.safe_mode

    @property
    def mode(self) -> str:
        return "safe" if self.system.safe_mode else "nominal"

    # ---- requests (rare events) ------------------------------------------------------------
    def request_safe(self, reason: int) -> bool:
        """Enter safe mode for ``reason`` (see :data:`POLICY`); True if this call entered it."""
        entered = self._enter(reason)
        if POLICY[reason][2] and not self._tasks_safe:
            self._safe_all_tasks()
        return entered

    def request_nominal(self, reason: int) -> bool:
        """Leave safe mode if it is held for ``reason`` (and that reason may be left); True if left."""
        s = self.system
        if not (POLICY[reason][3] and s.safe_mode and s.safe_reason == reason):
            return False
        s.safe_mode = False
        s.safe_reason = R.REASON_NONE
        self._tasks_safe = False
        return True

    def task_failed(self, task, exc: BaseException, t_s: float) -> None:
        """A task's step raised: count it, enter (latched) safe mode, log the first one per task."""
        s = self.system
        s.task_exceptions += 1
        self._enter(R.REASON_TASK_EXCEPTION)
        name = getattr(task, "name", repr(task))
        if name not in self._logged:
            self._logged.add(name)
            if self.log is not None:
                self.log.error("task_exception", task=name, t_s=t_s, error=repr(exc),
                               traceback="".join(traceback.format_exception(exc)),
                               safe_entries=s.safe_entries,
                               note="logged once per task; later exceptions are only counted")
        if not self._tasks_safe:
            self._safe_all_tasks()

    def shutdown(self) -> None:
        """The stop: safe mode (not counted as an entry), every task's enter_safe()."""
        self._enter(R.REASON_SHUTDOWN)
        self._safe_all_tasks()

    # ---- internals ---------------------------------------------------------------------------
    def _enter(self, reason: int) -> bool:
        counts, overrides, _, _ = POLICY[reason]
        s = self.system
        if s.safe_mode:
            if overrides:
                s.safe_reason = reason
            return False
        s.safe_mode = True
        s.safe_reason = reason
        if counts:
            s.safe_entries += 1
        return True

    def _safe_all_tasks(self) -> None:
        self._tasks_safe = True
        for t in self.tasks:
            fn = getattr(t, "enter_safe", None)
            if fn is None:
                continue
            try:
                fn()
            except Exception as exc:       # noqa: BLE001 - one failing task never stops the others
                name = getattr(t, "name", repr(t))
                key = f"{name}.enter_safe"
                if key not in self._logged:
                    self._logged.add(key)
                    if self.log is not None:
                        self.log.error("enter_safe_failed", task=name, error=repr(exc),
                                       traceback="".join(traceback.format_exception(exc)))


__all__ = ["ModeManager", "POLICY"]
