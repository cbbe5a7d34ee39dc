"""scheduler.lockstep_lead_s: ticks due at most lead_s past the simulation time run
without waiting; a rate group with link_in never runs before its estimate."""
from __future__ import annotations

import pytest

from flightsw.clock import LockstepClock
from flightsw.config import SchedulerConfig
from flightsw.scheduler import Scheduler


def test_lead_lets_the_wheel_tick_through_but_not_the_next_control_tick():
    clock = LockstepClock.manual(0.0)
    clock.lead_s = 0.05
    clock.advance_to(1.0)                       # the estimate of t = 1.0 arrived
    assert clock.wait_until(1.0)                # control + wheels at 1.0
    assert clock.wait_until(1.05)               # the wheel tick between two estimates
    assert clock.now() == pytest.approx(1.05)
    assert not clock.wait_until(1.1)            # the next control tick waits for its estimate
    clock.advance_to(1.1)
    assert clock.wait_until(1.1)


def test_without_lead_every_tick_waits_for_its_time():
    clock = LockstepClock.manual(0.0)
    clock.advance_to(1.0)
    assert clock.wait_until(1.0)
    assert not clock.wait_until(1.05)


def test_config_refuses_a_lead_as_long_as_the_link_in_period():
    ok = SchedulerConfig(base_period_s=0.05, lockstep_lead_s=0.05)     # control group: 2 x 0.05
    ok.validate()
    with pytest.raises(ValueError, match="lockstep_lead_s"):
        SchedulerConfig(base_period_s=0.05, lockstep_lead_s=0.1).validate()


def _ground_driven(lead_s: float, last_estimate_s: float, stop_at_s: float | None = None):
    """A scheduler at 0.05 s on a lockstep clock whose estimates arrive one per tick up to
    ``last_estimate_s`` (each tick announces the next); the task logs each tick's time and, at
    ``stop_at_s``, requests the stop (as SIGTERM does). Returns (scheduler, clock, ticks run)."""
    clock = LockstepClock.manual(0.0)
    clock.lead_s = lead_s
    s = Scheduler(clock, 0.05)
    ran = []

    class Stamp:
        name = "stamp"

        def step(self, t_s):
            ran.append(round(t_s, 9))
            if t_s < last_estimate_s - 1e-9:
                clock.advance_to(t_s + 0.05)      # the ground's next estimate
            if stop_at_s is not None and abs(t_s - stop_at_s) < 1e-9:
                s.request_stop()

    s.group("g", [Stamp()], 1, 0)
    s.start(0.0)
    return s, clock, ran


@pytest.mark.parametrize("stop_in", ["control tick", "lead tick", "between"])
def test_a_stop_after_the_last_estimate_still_runs_the_granted_lead_tick(stop_in):
    """The ground stops the flight (SIGTERM) once it has the telemetry of its last estimate.
    Whether the stop lands during that control tick or after it, the wheel tick the lead
    already granted (t = 1.05 after the estimate of 1.0) runs, and no tick after it: the
    wheel log's last row does not depend on when the stop arrived (CI saw it end one wheel
    period early)."""
    stop_at_s = {"control tick": 1.0, "lead tick": 1.05, "between": None}[stop_in]
    s, _, ran = _ground_driven(lead_s=0.05, last_estimate_s=1.0, stop_at_s=stop_at_s)
    if stop_in == "between":
        s.run(max_ticks=21, manage_gc=False)      # ticks 0.0 .. 1.0, then the stop
        s.request_stop()
    s.run(max_ticks=100, manage_gc=False)
    assert ran == [round(0.05 * k, 9) for k in range(22)]      # 0.0 .. 1.05, not 1.1
    assert s.stop_requested


def test_a_stop_never_runs_a_tick_the_simulation_time_has_not_granted():
    s, clock, ran = _ground_driven(lead_s=0.0, last_estimate_s=0.5, stop_at_s=0.5)
    s.run(max_ticks=100, manage_gc=False)
    assert ran == [round(0.05 * k, 9) for k in range(11)]      # the granted ticks 0.0 .. 0.5 only
    assert not clock.wait_until(0.55)
