"""The attitude task (flightsw/tasks/attitude.py) and the flight's reference models
(flightsw/estimation/refmodels.py), in process: the task built by the topology, fed by the
ground's sensor models (ground/sensors.py through ground/flight_estimator.py, the samples
``--estimator flight`` sends) on a spacecraft turning at a constant rate on paper-hil's orbit,
with a real mode manager.

- the flight's field and sun models against the ground's truth models (the errors the docs
  state);
- TRIAD of exact vectors gives the attitude;
- on the same samples (same seed) the flight's filter is as good as the ground's MEKF
  (attitude RMS within 10 %), and well inside 0.05 deg;
- the gyro stream stops for 2 s: safe mode with REASON_ESTIMATOR_STARVED, and back when it
  resumes; a magnetometer stuck at one vector: its updates rejected by the gate and counted,
  the estimate within bound from the sun sensor and the gyro; every vector measurement
  wrong: REASON_ESTIMATOR_DIVERGED, a new TRIAD, back to nominal;
- the task allocates nothing per cycle (the allocation counter).
"""
from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from flightsw import topology
from flightsw.bench.factories import write_sensors
from flightsw.config import AttitudeConfig, FlightConfig
from flightsw.ports import SystemStatePayload as SYS

OMEGA_TRUE = np.array([1.0e-3, -6.0e-4, 1.5e-3])      # rad/s, constant
AXIS0 = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])


def _rot(axis, angle):
    """C of a rotation by angle about axis (passive: the frame turns), as an MRP-free matrix."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) - math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _mrp_of_C(C):
    from ground.mekf import dcm_to_quat, quat_to_mrp
    return quat_to_mrp(dcm_to_quat(C))


def _angle_deg(C_est, C_true):
    E = C_true @ C_est.T
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(E) - 1.0) / 2.0))))


class Harness:
    """Truth (constant body rate from a fixed initial attitude, paper-hil's orbit), the ground's
    sensor models and the flight's attitude task; ``run(t_end)`` steps both at 10 Hz."""

    def __init__(self, seed: int = 3, faults=None, cfg_over: dict | None = None, with_ground_mekf=False):
        from ground.flight_estimator import SensorFaults, SensorsForFlight, attitude_config
        from ground.mekf import SensorsAndMekf
        from ground.scenario import load_scenario
        self.sc = load_scenario("paper-hil")
        self.el = self.sc.file.orbit.elements()
        self.ground = SensorsForFlight(self.sc, seed=seed, faults=faults or SensorFaults())
        self.mekf = SensorsAndMekf(self.sc, seed=seed) if with_ground_mekf else None
        cfg = FlightConfig()
        g = cfg.scheduler.rate_groups
        ctl = dataclasses.replace(g[0], tasks=("link_in", "attitude") + g[0].tasks[1:])
        att = AttitudeConfig(**{**{k: (tuple(v) if isinstance(v, list) else v)
                                   for k, v in attitude_config(self.sc).items()}, **(cfg_over or {})})
        cfg = dataclasses.replace(cfg, scheduler=dataclasses.replace(cfg.scheduler, rate_groups=(ctl,) + g[1:]),
                                  attitude=att)
        self.topo = topology.build(cfg, None, None, tasks=("attitude",))
        self.task = self.topo.tasks["attitude"]
        self.p = self.topo.ports
        self.C0 = _rot(AXIS0, 0.7)
        self.r = np.zeros(3)
        self.v = np.zeros(3)
        self.guid = SimpleNamespace(sigma_RN=np.zeros(3), omega_RN_R=np.zeros(3), domega_RN_R=np.zeros(3), mode=0)
        self.k = 0
        self.rows = []          # t, flight error deg, ground MEKF error deg, safe, reason, sun valid,
                                # the flight's attitude sigma (RSS of sqrt diag P, deg)
        self.corrupt = None     # (from_s, C): vector samples turned by C from then on

    def C_true(self, t):
        w = np.linalg.norm(OMEGA_TRUE)
        return _rot(OMEGA_TRUE / w, w * t) @ self.C0

    def step(self):
        from ground.orbit import orbit_rv
        t = self.k * 0.1
        self.k += 1
        orbit_rv(t, self.el, self.r, self.v)
        C = self.C_true(t)
        x = np.concatenate([OMEGA_TRUE, _mrp_of_C(C), np.zeros(4)])
        self.ground.update(t, x, self.r)
        m = self.ground.message(t, self.guid, self.r, self.v, 1.1e-3)
        if self.corrupt is not None and t >= self.corrupt[0]:
            m.mag_B = tuple(self.corrupt[1] @ np.array(m.mag_B))
            m.sun_B = tuple(self.corrupt[1] @ np.array(m.sun_B))
        s = self.p.sensors                 # what link_in writes from the packet
        write_sensors(s, m)
        self.task.step(t)
        from flightsw.control.mrp import mrp_C_into
        Ce = np.zeros((3, 3))
        mrp_C_into(self.p.estimate.sigma_BN, Ce)
        err = _angle_deg(Ce, C) if self.p.estimate.valid else math.nan
        gerr = math.nan
        if self.mekf is not None:
            self.mekf.update(t, x, self.r)
            mrp_C_into(self.mekf.sigma_BN, Ce)
            gerr = _angle_deg(Ce, C)
        sys_ = self.p.system
        sig = math.degrees(float(np.linalg.norm(self.p.attitude_tlm.att_sigma_rad)))
        self.rows.append((t, err, gerr, sys_.safe_mode, sys_.safe_reason, s.sun_valid, sig))

    def run(self, t_end):
        while self.k * 0.1 <= t_end + 1e-9:
            self.step()
        return np.array(self.rows, dtype=float)


# ---- the reference models -----------------------------------------------------------------

def test_field_model_against_the_truth_model():
    """The flight's dipole (its own code and table) against the ground's truth field: the
    direction within 1e-5 deg and the magnitude within 1e-6 (relative) over LEO positions and
    4000 s; the residue is the Earth rate (IERS 7.292115e-5 vs the truth's 7.2921159e-5)."""
    from flightsw.estimation.refmodels import dipole_field_N_into
    from ground.environment import Environment, EnvironmentConfig
    env = Environment(EnvironmentConfig(gmst0_rad=0.4))
    rng = np.random.default_rng(7)
    out = np.zeros(3)
    worst_deg = worst_rel = 0.0
    for _ in range(500):
        r = rng.normal(size=3)
        r *= rng.uniform(6.7e6, 7.5e6) / np.linalg.norm(r)
        t = rng.uniform(0.0, 4000.0)
        bt = env.magnetic_field_N(t, r)
        mag = dipole_field_N_into(t, r, 0.4, out)
        assert mag == pytest.approx(np.linalg.norm(out), rel=1e-14)
        c = out @ bt / (np.linalg.norm(out) * np.linalg.norm(bt))
        worst_deg = max(worst_deg, math.degrees(math.acos(min(1.0, c))))
        worst_rel = max(worst_rel, abs(mag - np.linalg.norm(bt)) / np.linalg.norm(bt))
    assert worst_deg < 1e-5 and worst_rel < 1e-6, (worst_deg, worst_rel)


def test_sun_model_against_the_truth_model():
    """Held (sun_motion false): the uploaded direction, as the truth's fixed sun. Moving: about
    the ecliptic pole at the sun's rate, 0.9856 deg/day (+- 3.4 % for the equation of centre):
    0.046 deg after 4000 s, the error the docs state against the truth's fixed sun."""
    from flightsw.estimation.refmodels import sun_direction_N_into
    from ground.environment import Environment
    env = Environment()
    out = np.zeros(3)
    s0 = np.array(env.sun_N)
    sun_direction_N_into(4000.0, s0, 2460000.5, False, out)
    assert np.array_equal(out, s0 / np.linalg.norm(s0))
    for jd in (2451545.0, 2460000.5, 2460100.5):
        sun_direction_N_into(4000.0, s0, jd, True, out)
        ang = math.degrees(math.acos(min(1.0, out @ s0)))
        # the turn is about the ecliptic pole: the angle between the sun and the pole is kept
        pole = np.array([0.0, -math.sin(math.radians(23.439)), math.cos(math.radians(23.439))])
        assert out @ pole == pytest.approx(s0 @ pole, abs=1e-12)
        sin_to_pole = math.sqrt(1.0 - (s0 @ pole) ** 2)
        rate = 360.0 / 365.2422 / 86400.0 * 4000.0 * sin_to_pole     # chord angle of the turn
        assert rate * 0.96 < ang < rate * 1.04, (jd, ang, rate)
        assert 0.040 < ang < 0.050


def test_triad_of_exact_vectors_is_the_attitude():
    from flightsw.estimation.mekf import quat_to_dcm_into, triad_into
    C = _rot([0.2, 0.9, -0.4], 2.1)
    r1 = np.array([0.6, 0.7, 0.387298334620742])
    r2 = np.array([-0.3, 0.2, 0.93])
    q = np.zeros(4)
    s = triad_into(C @ r1, r1, C @ r2, r2, np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)), q)
    assert s > 0.5
    A = np.zeros((3, 3))
    quat_to_dcm_into(q, A)
    assert np.abs(A - C).max() < 1e-12
    assert triad_into(r1, r1, 2 * r1, r1, np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)), q) == 0.0


# ---- the filter on the ground's sensor samples ------------------------------------------------

def test_flight_filter_matches_the_ground_mekf_on_the_same_samples():
    """600 s, seed 3: both filters on identical samples (same seed, same order of draws); the
    flight starts from TRIAD, the ground from the truth plus 1 deg; from 60 s on the flight's
    attitude RMS is within 10 % of the ground's and below 0.05 deg; every vector sample used."""
    h = Harness(seed=3, with_ground_mekf=True)
    rows = h.run(600.0)
    after = rows[:, 0] >= 60.0
    fl = math.sqrt(np.nanmean(rows[after, 1] ** 2))
    gr = math.sqrt(np.nanmean(rows[after, 2] ** 2))
    assert fl < 0.05 and gr < 0.05, (fl, gr)
    assert abs(fl - gr) <= 0.10 * gr, (fl, gr)
    at = h.p.attitude_tlm
    assert at.mag_rejected + at.sun_rejected <= 2, (at.mag_rejected, at.sun_rejected)
    assert at.mag_used >= 1190 and at.initialisations == 1
    assert not rows[:, 3].any()                 # never in safe mode


def test_gyro_outage_of_2_s_is_safe_mode_with_its_reason_and_back():
    from ground.flight_estimator import SensorFaults
    h = Harness(faults=SensorFaults(gyro_outage_s=(100.0, 102.0)))
    rows = h.run(130.0)
    t, safe, reason = rows[:, 0], rows[:, 3] > 0, rows[:, 4]
    assert not safe[t < 100.0].any()
    # the starved rule: gyro_starved_after_periods (5) periods without a sample
    entered = t[safe][0]
    assert 100.4 <= entered <= 100.6, entered
    assert set(reason[safe]) == {SYS.REASON_ESTIMATOR_STARVED}
    left = t[(t > entered) & ~safe][0]
    assert 102.3 <= left <= 102.6, left              # 5 periods with samples again
    assert not safe[t > left].any()
    assert h.p.system.safe_entries == 1
    at = h.p.attitude_tlm
    assert at.starved_entries == 1 and at.diverged_entries == 0
    assert np.nanmax(rows[t > 105.0, 1]) < 0.1       # the filter coasted through it


def test_stuck_magnetometer_is_rejected_and_counted_and_the_estimate_stays_within_bound():
    """From 60 s the magnetometer repeats its last vector: every such sample is rejected by the
    measurement gate's frozen-value check (a sensor with noise never repeats a sample exactly)
    and counted, and the filter is not declared diverged. On the sun sensor and the gyro alone
    the rotation about the sun line is not observed: the error grows (about 0.1 deg after 340 s
    here) and so does the filter's own uncertainty; the bound is its 3 sigma (RSS of the three
    axes), and 0.25 deg over the window. (With the innovation gate alone, at 8 sigma, 33 stuck
    samples passed and pulled the estimate 0.8 deg off: docs/attitude-on-board.md.)"""
    from ground.flight_estimator import SensorFaults
    h = Harness(faults=SensorFaults(mag_stuck_from_s=60.0))
    h.run(59.95)
    used_before = h.p.attitude_tlm.mag_used
    rows = h.run(400.0)
    at = h.p.attitude_tlm
    t = rows[:, 0]
    stuck_samples = int(round((400.0 - 60.0) * 2)) + 1
    assert at.mag_rejected == stuck_samples and at.mag_used == used_before
    assert h.task.mag_frozen == stuck_samples
    assert h.ground.mag_stuck_samples == stuck_samples
    sunlit = rows[:, 5] > 0
    assert sunlit[t > 60.0].mean() > 0.9             # the window has the sun (paper-hil's orbit)
    w = t > 60.0
    assert np.all(rows[w, 1] <= 3.0 * rows[w, 6]), np.max(rows[w, 1] / rows[w, 6])
    assert np.nanmax(rows[w, 1]) < 0.25, np.nanmax(rows[w, 1])
    assert not (rows[:, 3] > 0).any() and at.diverged_entries == 0


def test_every_vector_wrong_is_diverged_then_a_new_triad_and_back():
    """From 100 s every magnetometer and sun sample is turned by 3 deg (the filter has lost
    the attitude): both sensors rejected reject_limit times in a row -> safe mode with
    REASON_ESTIMATOR_DIVERGED, a new TRIAD on the (turned) vectors, back to nominal after
    recover_after_updates accepted updates."""
    h = Harness()
    h.corrupt = (100.0, _rot([0.0, 0.0, 1.0], math.radians(3.0)))
    rows = h.run(140.0)
    t, safe, reason = rows[:, 0], rows[:, 3] > 0, rows[:, 4]
    assert not safe[t < 100.0].any()
    assert set(reason[safe]) == {SYS.REASON_ESTIMATOR_DIVERGED}
    entered = t[safe][0]
    assert 100.0 < entered <= 104.5, entered         # 8 samples of each at 2 Hz
    at = h.p.attitude_tlm
    assert at.diverged_entries == 1 and at.initialisations == 2
    assert not safe[t > entered + 5.0].any()
    # now it follows what the vectors say: 3 deg from the truth
    assert np.nanmean(rows[t > 120.0, 1]) == pytest.approx(3.0, abs=0.1)


# ---- the hot path ---------------------------------------------------------------------------

def test_attitude_task_allocates_nothing_per_cycle():
    from flightsw.bench.alloc import allocations_per_cycle
    r = allocations_per_cycle("flightsw.bench.factories:attitude_task", n1=1000, n2=3000, warm=200)
    assert r["allocations_per_cycle"] == 0, r
