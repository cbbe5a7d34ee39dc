"""Plausibility gate of the controller task.

An authenticated, in-range estimate burst (|omega| = 9.999 rad/s, inside the link's 10 rad/s
range check) for 3 s at t = 100 s of the paper-hil scenario, closed loop over the real flight
tasks (:func:`ground.mil.run_mil`; the burst is written into the estimate port where link_in
would have put it). With the gate, theta_hat at 600 s is within 0.02 of the run without the
burst; with the gate off (margin 0) the same burst corrupts it (the check can fail).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import ground.mil as mil
from flightsw import topology
from flightsw.tasks import controller
from flightsw.tasks.controller import (IMPLAUSIBLE_ATTITUDE, IMPLAUSIBLE_RATE, PLAUSIBLE,
                                       max_body_acceleration_rad_s2, plausibility)
from ground.scenario import load_scenario

T_END_S = 600.0
BURST = (100.0, 103.0)
OMEGA_BAD = 9.999 * np.array([1.0, -1.0, 1.0]) / np.sqrt(3.0)


class BurstController:
    """The real controller task, its estimate overwritten during BURST (test equipment)."""

    def __init__(self, task, ports):
        self.task, self.est = task, ports.estimate
        self.name = task.name

    def step(self, t_s):
        if BURST[0] <= t_s < BURST[1]:
            self.est.omega_BN_B[:] = OMEGA_BAD
        self.task.step(t_s)

    def __getattr__(self, k):
        return getattr(self.task, k)


def _run(monkeypatch, burst: bool, margin: float | None = None):
    sc = load_scenario("paper-hil")
    sc = dataclasses.replace(sc, file=dataclasses.replace(sc.file, duration_s=T_END_S, baseline=False))
    if margin is not None:
        flight = dataclasses.replace(sc.flight, controller=dataclasses.replace(
            sc.flight.controller, plausibility_margin=margin))
        sc = dataclasses.replace(sc, flight=flight)
    holder = {}

    def build(cfg, ports, ctx):          # the real builder, through the topology MIL builds with
        task = controller.build(cfg, ports, ctx)
        holder["task"] = task
        return BurstController(task, ports) if burst else task
    topology.register_task("controller", build)
    try:
        r = mil.run_mil(sc, quiet=True)
    finally:
        topology.unregister_task("controller")
    n = sc.satellite.n_wheels
    th = np.column_stack([r.ts.col(f"theta_hat{i + 1}") for i in range(n)])
    return th[-1], holder["task"]


@pytest.fixture(scope="module")
def clean():
    mp = pytest.MonkeyPatch()
    try:
        yield _run(mp, burst=False)
    finally:
        mp.undo()


def test_burst_of_implausible_rates_leaves_theta_hat_alone(monkeypatch, clean):
    th_clean, task_clean = clean
    th_burst, task = _run(monkeypatch, burst=True)
    diff = float(np.max(np.abs(th_burst - th_clean)))
    print(f"theta_hat(600 s): clean {np.round(th_clean, 4)}, after the 3 s burst {np.round(th_burst, 4)}, "
          f"max |diff| {diff:.2e}; rejected as implausible: {task.counters()}")
    assert diff <= 0.02
    assert task_clean.counters() == {"implausible_rate": 0, "implausible_attitude": 0}
    # every estimate of the burst (3 s at 10 Hz) was rejected, and nothing after it
    assert task.counters()["implausible_rate"] == 30


def test_without_the_gate_the_burst_corrupts_theta_hat(monkeypatch, clean):
    th_clean, _ = clean
    th_burst, _ = _run(monkeypatch, burst=True, margin=0.0)
    diff = float(np.max(np.abs(th_burst - th_clean)))
    print(f"gate off: theta_hat(600 s) after the burst {np.round(th_burst, 4)}, max |diff| {diff:.3f}")
    assert diff > 0.02


def test_gate_bounds_from_the_physics():
    from flightsw.config import ControllerConfig
    c = ControllerConfig()
    a = max_body_acceleration_rad_s2(c)
    # independent: smallest principal inertia 0.30 kg m^2, 4 wheels x 0.05 N m
    assert a == pytest.approx(4 * 0.05 / 0.30)
    z = np.zeros(3)
    s = np.zeros(3)
    dt, m = 0.1, 10.0
    allowed = a * (m * dt + dt) + 0.01         # margin periods + the period itself
    ok = np.array([0.99 * allowed, 0.0, 0.0])
    bad = np.array([1.01 * allowed, 0.0, 0.0])
    assert plausibility(ok, z, z, z, dt, dt, a, m, 0.01, 0.05, s) == PLAUSIBLE
    assert plausibility(bad, z, z, z, dt, dt, a, m, 0.01, 0.05, s) == IMPLAUSIBLE_RATE
    # attitude: a 30 degree jump at rest in one period
    sig = np.array([np.tan(np.radians(30.0) / 4.0), 0.0, 0.0])
    assert plausibility(z, sig, z, z, dt, dt, a, m, 0.01, 0.05, s) == IMPLAUSIBLE_ATTITUDE
    # a long gap lets the allowance grow only as physics does: 9.999 rad/s after 3 s is not
    # reachable (a_max * (1 + 3) s = 2.7 rad/s), after 20 s it is
    big = np.array([9.999, 0.0, 0.0])
    assert plausibility(big, z, z, z, 3.0, dt, a, m, 0.01, 0.05, s) == IMPLAUSIBLE_RATE
    assert plausibility(big, z, z, z, 20.0, dt, a, m, 0.01, 0.05, s) != IMPLAUSIBLE_RATE
    # the same turn over 60 s at 0.01 rad/s is plausible
    w = np.array([0.01, 0.0, 0.0])
    assert plausibility(w, sig, w, z, 60.0, dt, a, m, 0.01, 0.05, s) == PLAUSIBLE
