"""Lockstep over the real link: the flight scheduler runs on the simulation time carried by
the ground's packets (flightsw.clock.LockstepClock with the UDP endpoint as its source)."""
from __future__ import annotations

import threading

import numpy as np

from flightsw.clock import LockstepClock
from flightsw.scheduler import Scheduler
from flightsw.service import connect_timing
from linkkit import link_tasks_rig


def test_lockstep_ticks_follow_packet_time(keyring):
    gl, ports, ctx, li, lo = link_tasks_rig(keyring)
    ep = ctx.link
    T = 0.05
    n_ticks = 60
    t_sim0 = 1000.0          # the simulation does not start at 0: tick times follow it
    clock = LockstepClock(timeout_s=2.0)
    clock.attach(ep)
    sched = Scheduler(clock, T, system=ports.system)
    class Controller:                      # stands in for the controller: its perf counter feeds link_out
        name = "controller"

        def step(self, t_s):
            sum(range(200))
    sched.group("control", [li, Controller()], divisor=2, offset=0)
    sched.group("wheels", [lo], divisor=1, offset=0)
    connect_timing(ports.timing, sched)     # what the service does once the scheduler is built
    got = []
    errors = []

    def ground():
        try:
            for k in range(n_ticks):
                t = t_sim0 + k * T
                gl.send_estimate(t, (0.001 * k, 0.0, 0.0), (0.0, 0.0, 0.0), lockstep=True)
                tlm = gl.receive(60.0)      # a bound on a hang: the first tick may compile the link kernels
                if tlm is None:
                    errors.append(f"no telemetry for t = {t}")
                    return
                got.append(tlm)
        except Exception as exc:         # noqa: BLE001
            errors.append(repr(exc))
        finally:
            if errors:                   # a ground that gave up stops the flight: the lockstep
                sched.request_stop()     # clock would wait for its next packet for ever
    th = threading.Thread(target=ground)
    th.start()
    assert ep.wait_for_time(t_sim0, 5.0) >= t_sim0
    clock.start_at(ep.sim_time_s)
    sched.start(ep.sim_time_s)
    sched.run(max_ticks=n_ticks, manage_gc=False)
    th.join(10.0)
    ctx.close_all()
    gl.close()
    assert not errors, errors
    assert len(got) == n_ticks
    t_fl = np.array([g.t_flight_s for g in got])
    np.testing.assert_allclose(t_fl, t_sim0 + T * np.arange(n_ticks), atol=1e-9)   # one tick per packet
    # link_out runs in every tick; it reports the estimate link_in took at the last control tick
    t_est = np.array([g.t_sim_s for g in got])
    np.testing.assert_allclose(t_est, t_sim0 + T * 2 * (np.arange(n_ticks) // 2), atol=1e-9)
    seqs = [g.header.seq for g in got]
    assert seqs == list(range(seqs[0], seqs[0] + n_ticks))       # contiguous, nothing lost
    assert ep.counters()["rejected_total"] == 0 and gl.counters()["rejected_total"] == 0
    assert ep.counters()["accepted"] == n_ticks
    assert not ports.system.safe_mode and ports.system.safe_entries == 0
    assert sched.missed_ticks == 0
    # the timing summary in the packets comes from the scheduler's perf counters
    c = sched.perf.counters["controller: cycle"]
    assert got[-1].ctrl_exec_last_us == c.last * 1e6 > 0
    assert got[-1].ctrl_exec_max_us == c.max * 1e6
    assert max(g.ctrl_exec_max_us for g in got) == c.max * 1e6
