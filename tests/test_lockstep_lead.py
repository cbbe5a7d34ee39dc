"""scheduler.lockstep_lead_s (issue 14): ticks due at most lead_s past the simulation time run
without waiting; a rate group with link_in never runs before its estimate."""
from __future__ import annotations

import pytest

from flightsw.clock import LockstepClock
from flightsw.config import SchedulerConfig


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
