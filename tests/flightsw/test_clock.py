"""flightsw.clock: the manual and SYNC-driven clocks (the wall and lockstep clocks are covered
by tests/flightsw/test_scheduler.py, tests/flightsw/test_lockstep_lead.py and tests/flightsw/link/test_lockstep.py)."""
from __future__ import annotations

from flightsw.clock import LockstepClock, ManualClock, SyncClock, WallClock


def test_manual_clock_moves_only_when_told():
    c = ManualClock(1.5)
    assert c.now() == 1.5 and c.kind == "manual"
    c.advance(0.25)
    assert c.now() == 1.75
    c.t_s = 3.0
    assert c.now() == 3.0
    assert c.wait_until(2.0) is True and c.now() == 2.0      # the owner's loop sets the tick time
    c.request_stop()
    assert c.wait_until(4.0) is True                           # nothing to stop: it never waits


def test_sync_clock_is_the_sync_count_times_the_period():
    c = SyncClock(0.05)
    assert c.kind == "sync" and c.now() == 0.0
    c.on_sync()
    assert c.now() == 0.0                                      # the first SYNC is t = 0
    for _ in range(40):
        c.on_sync()
    assert c.syncs == 41
    assert c.now() == 40 * 0.05                                # a product, not a running sum


def test_every_clock_has_now_and_kind():
    for c, kind in ((WallClock(), "wall"), (ManualClock(), "manual"), (SyncClock(0.1), "sync"),
                    (LockstepClock.manual(), "lockstep")):
        assert c.kind == kind
        assert isinstance(c.now(), float)
