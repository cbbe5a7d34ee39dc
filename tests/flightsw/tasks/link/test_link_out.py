"""link_out (flightsw/tasks/link.py): the telemetry packet it fills from the ports arrives at
the ground field for field; the link tasks allocate nothing per packet."""
from __future__ import annotations

import time

import numpy as np

from flightsw.link import wire
from linkkit import link_tasks_rig


def test_telemetry_round_trip_through_link_out(keyring, tmp_path):
    gl, ports, ctx, li, lo = link_tasks_rig(keyring)
    try:
        assert ctx.link is li.ep is lo.ep
        seq = gl.send_estimate(42.0, (0, 0, 0), (0, 0, 0))
        time.sleep(0.02)
        li.step(0.0)
        rng = np.random.default_rng(1)
        ws = ports.wheel_state
        ws.speed_rad_s[:] = rng.normal(size=4) * 100
        ws.current_A[:] = rng.normal(size=4)
        ws.available[:] = [True, True, False, True]
        ports.torque_cmd.u_Nm[:] = rng.normal(size=4) * 1e-3
        ports.torque_applied.u_Nm[:] = rng.normal(size=4) * 1e-3
        ports.drive_cmd.velocity_rad_s[:] = rng.normal(size=4) * 100
        ports.drive_cmd.current_A[:] = rng.normal(size=4)
        ports.controller_tlm.theta_hat[:] = [1.0, 0.9, 0.5, 0.95]
        ports.controller_tlm.lambda_min = 3.5e-7
        ports.controller_tlm.residual_Nm[:] = [1e-5, -2e-5, 3e-6]
        ports.controller_tlm.sigma_BR[:] = [0.01, 0.02, -0.03]
        ports.system.safe_mode = True
        ports.system.safe_reason = 2
        ports.system.safe_entries = 1
        ports.timing.latency_p99_us = 123.5       # the timing port (the service writes it)
        ports.timing.missed_ticks = 7.0
        ports.timing.overruns = 2.0
        lo.step(0.1)
        t = gl.receive(2.0)
        assert t is not None, gl.counters()
        assert t.t_sim_s == 42.0 and t.t_flight_s == 0.1 and t.n == 4
        assert t.estimate_seq == seq == ports.estimate.seq[0]     # through the estimate port
        np.testing.assert_array_equal(t.speed_rad_s, ws.speed_rad_s)
        np.testing.assert_array_equal(t.current_A, ws.current_A)
        np.testing.assert_array_equal(t.torque_cmd_Nm, ports.torque_cmd.u_Nm)
        np.testing.assert_array_equal(t.torque_applied_Nm, ports.torque_applied.u_Nm)
        np.testing.assert_array_equal(t.velocity_cmd_rad_s, ports.drive_cmd.velocity_rad_s)
        np.testing.assert_array_equal(t.current_cmd_A, ports.drive_cmd.current_A)
        np.testing.assert_array_equal(t.theta_hat, [1.0, 0.9, 0.5, 0.95])
        np.testing.assert_array_equal(t.residual_Nm, [1e-5, -2e-5, 3e-6])
        np.testing.assert_array_equal(t.sigma_BR, [0.01, 0.02, -0.03])
        assert t.lambda_min == 3.5e-7
        assert t.available == (True, True, False, True)
        assert t.safe_mode and t.safe_reason == 2 and t.safe_entries == 1
        assert t.header.flags & wire.FLAG_SAFE_MODE
        assert (t.latency_p99_us, t.missed_ticks, t.overruns) == (123.5, 7, 2)
        assert t.rejected_total == 0
        # contiguous telemetry sequence numbers
        lo.step(0.15)
        t2 = gl.receive(2.0)
        assert t2.header.seq == t.header.seq + 1
    finally:
        ctx.close_all()
        gl.close()


def test_link_tasks_allocate_nothing_per_packet():
    """link_in.step + link_out.step with the topology's Ports, a real socket pair (the factory
    lives with the link's other allocation targets, tests/flightsw/link/alloc_targets.py)."""
    from flightsw.bench.alloc import allocations_per_cycle
    r = allocations_per_cycle("tests.flightsw.link.alloc_targets:tasks_factory", n1=1000, n2=3000, warm=200)
    assert r["allocations_per_cycle"] == 0, r
