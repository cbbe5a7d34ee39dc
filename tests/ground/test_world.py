"""The world MIL and SIL share (ground/world.py), the wheel-feedback methods
(ground/wheel_feedback.py) and the flight schedule the ground writes (ground/sil.py)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from flightsw import topology
from ground.scenario import load_scenario
from ground.scenario import flight_schedule, wheel_period_s
from ground.wheel_feedback import WHEEL_FEEDBACK, make_wheel_feedback
from ground.world import ControlLawCopy, World

SHIPPED = Path(__file__).resolve().parents[2] / "config" / "flightsw.yaml"


@dataclasses.dataclass
class Telemetry:
    """The fields of a TELEMETRY packet the wheel feedback reads."""
    speed_rad_s: np.ndarray
    velocity_cmd_rad_s: np.ndarray
    current_cmd_A: np.ndarray
    current_A: np.ndarray
    available: tuple


def _tlm(n, speed=0.0, vcmd=0.0, icmd=0.0, cur=0.0):
    return Telemetry(np.full(n, float(speed)), np.full(n, float(vcmd)), np.full(n, float(icmd)),
                     np.full(n, float(cur)), (True,) * n)


@pytest.fixture(scope="module")
def sc():
    return load_scenario("paper-hil")


def test_measured_speed_is_the_low_passed_derivative_of_the_reported_speed(sc):
    dt, tau, rate = 0.1, 0.3, 5.0                  # speeds ramp at 5 rad/s^2
    world = World(sc, dt)
    fb = make_wheel_feedback("measured-speed", sc, world.plant, dt, 0.05, speed_filter_s=tau)
    n = world.n
    a = dt / (tau + dt)
    for k in range(40):
        meas = np.full(n, 10.0 + rate * k * dt)
        assert fb.apply(k, k * dt, _tlm(n, speed=meas[0]), meas)
        fb.heard(meas)
        # k-th period: k derivatives seen, a first-order filter of a step of height `rate`
        want = rate * (1.0 - (1.0 - a) ** k)
        assert world.prop.m == pytest.approx(np.full(n, -sc.satellite.wheels.inertia_kg_m2 * want), rel=1e-9)
        assert np.array_equal(world.x[6:], meas)     # the truth's wheels are the measured ones


def test_commanded_speed_is_saturated_at_the_wheels_maximum(sc):
    dt = 0.1
    world = World(sc, dt)
    fb = make_wheel_feedback("commanded", sc, world.plant, dt, 0.05)
    n = world.n
    world.x[6:] = 100.0
    fb.apply(1, 0.1, _tlm(n, vcmd=1e4), None)
    w = sc.satellite.wheels
    assert world.prop.m == pytest.approx(np.full(n, -w.inertia_kg_m2 * (w.max_speed_rad_s - 100.0) / dt))


def test_measured_current_is_the_motor_torque_through_kt(sc):
    world = World(sc, 0.1)
    fb = make_wheel_feedback("measured-current", sc, world.plant, 0.1, 0.05)
    meas = np.full(world.n, 42.0)
    fb.apply(1, 0.1, _tlm(world.n, cur=0.5), meas)
    assert world.prop.m == pytest.approx(np.full(world.n, -sc.flight.wheels.torque_constant_Nm_per_A * 0.5))
    assert np.array_equal(world.x[6:], meas)


def test_the_observer_waits_for_every_wheel_and_propagates_the_period_itself(sc):
    dt = 0.1
    world = World(sc, dt)
    fb = make_wheel_feedback("observer", sc, world.plant, dt, 0.05)
    x0 = world.x.copy()
    assert not fb.apply(0, 0.0, _tlm(world.n), np.zeros(world.n))     # tick 0: nothing heard yet
    assert np.array_equal(world.prop.m, np.zeros(world.n))
    assert not np.array_equal(world.x[:6], x0[:6])                     # the period was propagated
    assert np.array_equal(world.u_body, np.zeros(world.n))
    assert fb.apply(1, dt, _tlm(world.n), np.zeros(world.n))


def test_an_unknown_method_is_refused(sc):
    world = World(sc, 0.1)
    with pytest.raises(ValueError, match="commanded"):
        make_wheel_feedback("measured-torque", sc, world.plant, 0.1, 0.05)
    assert len(WHEEL_FEEDBACK) == 4


def test_the_flight_schedule_is_the_shipped_one_on_the_scenarios_period(sc):
    shipped = yaml.safe_load(SHIPPED.read_text())["scheduler"]
    for period in (0.1, 0.2):
        s = dataclasses.replace(sc, file=dataclasses.replace(sc.file, control_period_s=period))
        sched = flight_schedule(s)
        assert [g["name"] for g in sched["rate_groups"]] == [g["name"] for g in shipped["rate_groups"]]
        assert [g["tasks"] for g in sched["rate_groups"]] == [g["tasks"] for g in shipped["rate_groups"]]
        ctl = next(g for g in shipped["rate_groups"] if "controller" in g["tasks"])
        io = next(g for g in shipped["rate_groups"] if "wheels" in g["tasks"])
        assert sched["base_period_s"] * ctl["divisor"] == pytest.approx(period)
        assert wheel_period_s(s) == pytest.approx(period / ctl["divisor"] * io["divisor"])
        scale = sched["base_period_s"] / shipped["base_period_s"]
        assert [g["budget_s"] for g in sched["rate_groups"]] == pytest.approx(
            [g["budget_s"] * scale for g in shipped["rate_groups"]])


def test_the_control_law_copy_is_the_configs_rate_group(sc):
    law = ControlLawCopy(sc.flight, sc.satellite.n_wheels)
    cfg_group = next(g for g in sc.flight.scheduler.rate_groups if "controller" in g.tasks)
    assert law.group.name == cfg_group.name
    assert [t.name for t in law.group.tasks] == list(topology.CONTROL_LAW_TASKS)
    e = law.ports.estimate
    e.sigma_BN[:] = [0.1, 0.0, 0.0]                 # an attitude error: the law commands a torque
    for k in range(3):
        law.step(0.1 * k)
    assert law.group.runs == 3
    assert np.abs(law.ports.torque_cmd.u_Nm).max() > 0
    assert law.ports.drive_cmd.enabled.all()
    law.close()


def test_the_world_steps_the_orbit_and_the_guidance(sc):
    world = World(sc, 0.1)
    world.step(0.0)
    r0 = world.r_N.copy()
    world.step(60.0)
    assert np.linalg.norm(world.r_N) == pytest.approx(np.linalg.norm(r0), rel=1e-3)   # a near-circular orbit
    assert not np.allclose(world.r_N, r0)
    world.prop.m[:] = 1e-3
    om0 = world.x[6:].copy()
    world.propagate()
    assert world.u_body == pytest.approx(-sc.satellite.wheels.inertia_kg_m2 * (world.x[6:] - om0) / 0.1)


def test_the_scenarios_flight_config_carries_the_shipped_schedule(sc):
    """The flight config a scenario builds (MIL's control-law copy runs it) is the shipped
    config's schedule on the scenario's period, as the SIL flight's YAML is: one definition."""
    shipped = yaml.safe_load(SHIPPED.read_text())["scheduler"]
    sched = sc.flight.scheduler
    assert [(g.name, list(g.tasks), g.divisor, g.offset) for g in sched.rate_groups] == [
        (g["name"], g["tasks"], g["divisor"], g["offset"]) for g in shipped["rate_groups"]]
    assert sched.control_period_s == pytest.approx(sc.file.control_period_s)
    assert flight_schedule(sc)["base_period_s"] == sched.base_period_s
