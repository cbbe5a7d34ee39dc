"""attitude: the on-board attitude determination (the MEKF on the flight computer).

In the control group after ``link_in``: reads ``ports.sensors`` (the newest SENSORS message:
gyro, magnetometer and sun-sensor samples with their times and validity, GPS position,
velocity and time, the guidance reference), writes ``ports.estimate`` (what the controller
reads, as link_in does from an ESTIMATE) and ``ports.attitude_tlm`` (state and health, sent by
link_out as the ATTITUDE report).

Each step (one control period):

1. the filter's time: the new packet's simulation time, or, without one, one control
   period on from the last (the filter coasts at the control rate);
2. propagation to that time with the last gyro reading (zeroth-order hold,
   :func:`flightsw.estimation.mekf.mekf_propagate`);
3. each vector measurement whose sample time is new: rejected (and counted) when it repeats
   the previous sample exactly (the frozen-value check: a sensor with noise never does; a
   stuck sensor does); else the reference vector from the flight's own models
   (:mod:`flightsw.estimation.refmodels`) at the sample time and at the GPS position moved to
   it (r + v (t - t_gps)), then the innovation gate: an update whose normalised innovation
   squared is above ``attitude.gate_nis`` is rejected and counted;
4. the gyro sample, if new, is the reading for the next propagation;
5. the estimate: omega = gyro - bias, sigma_BN (short-set MRP), the reference and orbit.

The same order as the ground's estimator (ground/mekf.py), so the two filters on the same
sensor samples give the same estimate up to the reference models. The first estimate is a
TRIAD of the sun (primary) and field directions (the filter waits for both).

Health: no new gyro sample for ``gyro_starved_after_periods`` periods -> safe mode
``REASON_ESTIMATOR_STARVED`` (left after ``gyro_recover_after_periods`` periods with samples);
``reject_limit`` consecutive rejections of the magnetometer and of the sun sensor alike, or an
attitude standard deviation above ``att_sigma_max_rad`` -> ``REASON_ESTIMATOR_DIVERGED``, the
filter re-initialised by TRIAD and the safe mode left after ``recover_after_updates``
accepted updates. Entries are logged once each (rare events); the steady step allocates and
logs nothing.
"""
from __future__ import annotations

import math

import numpy as np

from flightsw.estimation.mekf import (mekf_propagate, mekf_update_vector, quat_to_mrp_into,
                                      triad_into)
from flightsw.estimation.refmodels import dipole_field_N_into, sun_direction_N_into
from flightsw.kernels import kernel
from flightsw.ports import AttitudeTelemetryPayload as AT
from flightsw.ports import SystemStatePayload


@kernel
def _frozen(sample, last):
    """True when sample repeats last exactly (a sensor with noise never does: stuck); then
    last = sample either way."""
    same = sample[0] == last[0] and sample[1] == last[1] and sample[2] == last[2]
    for i in range(3):
        last[i] = sample[i]
    return same


@kernel
def _position_at(r_N, v_N, dt, out):
    """out = r_N + v_N dt (the GPS fix moved to a sample time)."""
    for i in range(3):
        out[i] = r_N[i] + v_N[i] * dt


@kernel
def _outputs(q, b, P, z, omega_out, sigma_out, tlm):
    """The estimate (omega = z - b, sigma_BN) into the estimate port and the report (``tlm``:
    its rows sigma_BN, omega_BN_B, bias, attitude standard deviation); returns the largest
    attitude standard deviation (rad)."""
    quat_to_mrp_into(q, sigma_out)
    smax = 0.0
    for i in range(3):
        w = z[i] - b[i]
        omega_out[i] = w
        tlm[1, i] = w
        tlm[0, i] = sigma_out[i]
        tlm[2, i] = b[i]
        s = math.sqrt(P[i, i]) if P[i, i] > 0.0 else 0.0
        tlm[3, i] = s
        if s > smax:
            smax = s
    return smax


@kernel
def _reference(sigma_RN, omega_RN_R, domega_RN_R, r_N, e_sigma_RN, e_omega_RN_R, e_domega_RN_R,
               e_r_hat_N):
    """The guidance reference and the unit position into the estimate port."""
    rn = math.sqrt(r_N[0] * r_N[0] + r_N[1] * r_N[1] + r_N[2] * r_N[2])
    for i in range(3):
        e_sigma_RN[i] = sigma_RN[i]
        e_omega_RN_R[i] = omega_RN_R[i]
        e_domega_RN_R[i] = domega_RN_R[i]
        e_r_hat_N[i] = r_N[i] / rn if rn > 0.0 else 0.0


@kernel
def _reset_filter(q, b, P, q0, att_var, bias_var):
    """q = q0, b = 0, P = diag(att_var x3, bias_var x3)."""
    for i in range(4):
        q[i] = q0[i]
    for i in range(3):
        b[i] = 0.0
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.0
    for i in range(3):
        P[i, i] = att_var
        P[3 + i, 3 + i] = bias_var


class AttitudeTask:
    name = "attitude"

    def __init__(self, cfg, sensors, estimate, tlm, modes, period_s: float, log=None):
        a = cfg
        self.cfg = a
        self.sensors = sensors
        self.estimate = estimate
        self.tlm = tlm
        self.modes = modes
        self.system = modes.system
        self.log = log
        self.period_s = float(period_s)
        self.sv2 = a.gyro_arw ** 2
        self.su2 = a.gyro_rrw ** 2
        self.mag_noise_nT = float(a.mag_noise_nT)
        self.sun_noise_rad = float(a.sun_noise_rad)
        self.gate = float(a.gate_nis)
        self.att_var0 = a.att_sigma0_rad ** 2
        self.bias_var0 = a.bias_sigma0_rad_s ** 2
        self.starve_after = float(a.gyro_starved_after_periods)
        self.recover_gyro = float(a.gyro_recover_after_periods)
        self.reject_limit = float(a.reject_limit)
        self.att_sigma_max = float(a.att_sigma_max_rad)
        self.recover_updates = float(a.recover_after_updates)
        self.gmst0 = float(a.gmst0_rad)
        self.sun0_N = np.array(a.sun_direction_N, dtype=np.float64)
        self.sun_epoch_jd = float(a.sun_epoch_jd)
        self.sun_motion = bool(a.sun_motion)
        # the filter's state and work arrays (flightsw.estimation.mekf's kernels write them)
        self.q = np.array([0.0, 0.0, 0.0, 1.0])
        self.b = np.zeros(3)
        self.P = np.zeros((6, 6))
        self.omega_hat = np.zeros(3)
        self.z = np.zeros(3)               # the gyro reading held for the next propagation
        self._A = np.zeros((3, 3))
        self._H = np.zeros((3, 3))
        self._S = np.zeros((3, 3))
        self._PHt = np.zeros((6, 3))
        self._K = np.zeros((6, 3))
        self._work = np.zeros((2, 6, 6))          # mekf_propagate's Phi and T
        self._M = self._work[0]
        self._T = self._work[1]
        self._Fb = np.zeros((3, 3))
        self._q0 = np.zeros(4)
        self._res = np.zeros(3)
        self._r_at = np.zeros(3)           # position at a sample time
        self.B_N = np.zeros(3)             # the field model (nT, N) at the last magnetometer sample
        self.sun_N = np.zeros(3)           # the sun model (unit, N) at the last sun sample
        self._last_mag = np.zeros(3)       # the previous samples (the frozen-value check)
        self._last_sun = np.zeros(3)
        self.mag_frozen = 0.0              # samples rejected as frozen (also in mag_rejected)
        self.sun_frozen = 0.0
        self._frozen_logged = False
        # where the filter is (floats and bools: no allocation per step)
        self.initialised = False
        self.have_z = False
        self.t_prop = 0.0
        self.seen = 0.0                    # sensors.count handled
        self.last_gyro_t = -1.0
        self.last_mag_t = -1.0
        self.last_sun_t = -1.0
        self.mag_streak = 0.0              # consecutive rejections
        self.sun_streak = 0.0
        self.starved = False
        self.gyro_good = 0.0               # periods with gyro since starved
        self.diverged = False
        self.updates_since_init = 0.0
        tlm.active = True
        tlm.state = AT.STATE_WAITING

    # ---- the step -------------------------------------------------------------------------
    def step(self, t_s: float) -> None:
        s = self.sensors
        at = self.tlm
        new = s.count != self.seen
        if new:
            self.seen = s.count
        if not self.initialised:
            if new and s.mag_valid and s.sun_valid and s.gps_valid:
                self._initialise(s)
            if not self.initialised:
                self._gyro(s, new)
                self._health()
                return
        t_now = s.t_sample_s if new else self.t_prop + self.period_s
        if self.have_z and t_now > self.t_prop:
            mekf_propagate(self.q, self.b, self.P, self.omega_hat, self.z, t_now - self.t_prop,
                           self.sv2, self.su2, self._work)
        if t_now > self.t_prop:
            self.t_prop = t_now
        if new:
            if s.mag_valid and s.gps_valid and s.mag_t_s > self.last_mag_t:
                self.last_mag_t = s.mag_t_s
                self._update_mag(s)
            if s.sun_valid and s.gps_valid and s.sun_t_s > self.last_sun_t:
                self.last_sun_t = s.sun_t_s
                self._update_sun(s)
        self._gyro(s, new)
        e = self.estimate
        smax = _outputs(self.q, self.b, self.P, self.z, e.omega_BN_B, e.sigma_BN, at.vectors)
        _reference(s.sigma_RN, s.omega_RN_R, s.domega_RN_R, s.r_N_m, e.sigma_RN, e.omega_RN_R,
                   e.domega_RN_R, e.r_hat_N)
        e.mode = s.mode
        e.mean_motion_rad_s = s.mean_motion_rad_s
        e.t_sample_s = self.t_prop
        e.t_publish_s = t_s
        np.copyto(e.seq, s.seq)
        at.t_sample_s = self.t_prop
        e.valid = self.have_z
        if smax > self.att_sigma_max:
            self._diverge(t_s, "covariance")
        self._health()

    # ---- parts of the step ----------------------------------------------------------------
    def _gyro(self, s, new: bool) -> None:
        at = self.tlm
        if new and s.gyro_valid and s.gyro_t_s > self.last_gyro_t:
            self.last_gyro_t = s.gyro_t_s
            np.copyto(self.z, s.gyro_rad_s)
            self.have_z = True
            at.gyro_used += 1.0
            at.gyro_missing_periods = 0.0
            if self.starved:
                self.gyro_good += 1.0
        else:
            at.gyro_missing_periods += 1.0
            self.gyro_good = 0.0

    def _update_mag(self, s) -> None:
        at = self.tlm
        if _frozen(s.mag_B, self._last_mag):
            at.mag_rejected += 1.0
            self.mag_streak += 1.0
            self.mag_frozen += 1.0
            self._log_frozen("magnetometer", s.mag_t_s)
            return
        _position_at(s.r_N_m, s.v_N_m_s, s.mag_t_s - s.gps_t_s, self._r_at)
        bn = dipole_field_N_into(s.mag_t_s, self._r_at, self.gmst0, self.B_N)
        if bn <= 0.0:
            return
        nis = mekf_update_vector(self.q, self.b, self.P, s.mag_B, self.B_N, 0.0, self.mag_noise_nT,
                                 self.gate, self._res, self._A, self._H, self._S, self._PHt, self._K,
                                 self._M, self._T)
        at.nis_mag = nis
        if nis > self.gate:
            at.mag_rejected += 1.0
            self.mag_streak += 1.0
        else:
            at.mag_used += 1.0
            self.mag_streak = 0.0
            self.updates_since_init += 1.0

    def _update_sun(self, s) -> None:
        at = self.tlm
        if _frozen(s.sun_B, self._last_sun):
            at.sun_rejected += 1.0
            self.sun_streak += 1.0
            self.sun_frozen += 1.0
            self._log_frozen("sun_sensor", s.sun_t_s)
            return
        sun_direction_N_into(s.sun_t_s, self.sun0_N, self.sun_epoch_jd, self.sun_motion, self.sun_N)
        nis = mekf_update_vector(self.q, self.b, self.P, s.sun_B, self.sun_N, self.sun_noise_rad, 0.0,
                                 self.gate, self._res, self._A, self._H, self._S, self._PHt, self._K,
                                 self._M, self._T)
        at.nis_sun = nis
        if nis > self.gate:
            at.sun_rejected += 1.0
            self.sun_streak += 1.0
        else:
            at.sun_used += 1.0
            self.sun_streak = 0.0
            self.updates_since_init += 1.0

    def _health(self) -> None:
        at = self.tlm
        if not self.starved and at.gyro_missing_periods >= self.starve_after and self.initialised:
            self._starve()
        elif self.starved and self.gyro_good >= self.recover_gyro:
            self.starved = False
            self.modes.request_nominal(SystemStatePayload.REASON_ESTIMATOR_STARVED)
            if self.log is not None:
                self.log.info("safe_mode_left", reason="estimator_gyro_back", t_s=self.t_prop,
                              periods_with_gyro=int(self.gyro_good))
        if (self.initialised and not self.diverged and self.mag_streak >= self.reject_limit
                and self.sun_streak >= self.reject_limit):
            self._diverge(self.t_prop, "innovations")
        if self.diverged and self.initialised and self.updates_since_init >= self.recover_updates:
            self.diverged = False
            self.modes.request_nominal(SystemStatePayload.REASON_ESTIMATOR_DIVERGED)
            if self.log is not None:
                self.log.info("safe_mode_left", reason="estimator_reinitialised", t_s=self.t_prop)
        if not self.initialised:
            at.state = AT.STATE_DIVERGED if self.diverged else AT.STATE_WAITING
        elif self.starved:
            at.state = AT.STATE_STARVED
        elif self.diverged:
            at.state = AT.STATE_DIVERGED
        else:
            at.state = AT.STATE_RUNNING

    def _log_frozen(self, sensor: str, t_s: float) -> None:
        if not self._frozen_logged and self.log is not None:      # rare: once per run
            self._frozen_logged = True
            self.log.warning("sensor_frozen", sensor=sensor, t_s=t_s,
                             note="a sample repeating the previous one exactly is rejected; logged once")

    def _initialise(self, s) -> None:
        """TRIAD of the sun (primary) and the field at the magnetometer's sample time."""
        _position_at(s.r_N_m, s.v_N_m_s, s.mag_t_s - s.gps_t_s, self._r_at)
        if dipole_field_N_into(s.mag_t_s, self._r_at, self.gmst0, self.B_N) <= 0.0:
            return
        sun_direction_N_into(s.sun_t_s, self.sun0_N, self.sun_epoch_jd, self.sun_motion, self.sun_N)
        if triad_into(s.sun_B, self.sun_N, s.mag_B, self.B_N, self._Fb, self._T, self._A, self._q0) < 0.05:
            return                          # the two directions nearly parallel: wait for better
        _reset_filter(self.q, self.b, self.P, self._q0, self.att_var0, self.bias_var0)
        self.initialised = True
        self.t_prop = s.t_sample_s
        self.last_mag_t = s.mag_t_s
        self.last_sun_t = s.sun_t_s
        self.mag_streak = 0.0
        self.sun_streak = 0.0
        self.updates_since_init = 0.0
        self.tlm.initialisations += 1.0
        if self.log is not None:          # rare: once per initialisation
            self.log.info("attitude_initialised", t_s=s.t_sample_s, method="triad",
                          initialisations=int(self.tlm.initialisations))

    def _starve(self) -> None:
        self.starved = True
        self.gyro_good = 0.0
        self.tlm.starved_entries += 1.0
        self.modes.request_safe(SystemStatePayload.REASON_ESTIMATOR_STARVED)
        if self.log is not None:          # rare: once per entry
            self.log.warning("safe_mode_entered", reason="estimator_starved", t_s=self.t_prop,
                             periods_without_gyro=int(self.tlm.gyro_missing_periods))

    def _diverge(self, t_s: float, why: str) -> None:
        self.diverged = True
        self.initialised = False           # a new TRIAD at the next pair of vectors
        self.have_z = False
        self.estimate.valid = False
        self.tlm.diverged_entries += 1.0
        self.modes.request_safe(SystemStatePayload.REASON_ESTIMATOR_DIVERGED)
        if self.log is not None:          # rare: once per entry
            self.log.warning("safe_mode_entered", reason="estimator_diverged", t_s=t_s, why=why,
                             mag_rejected_in_a_row=int(self.mag_streak),
                             sun_rejected_in_a_row=int(self.sun_streak))

    def enter_safe(self) -> None:
        """Nothing to drive: the filter keeps running in safe mode (its health decides the exit)."""


def build(cfg, ports, ctx) -> AttitudeTask:
    return AttitudeTask(cfg.attitude, ports.sensors, ports.estimate, ports.attitude_tlm, ctx.modes,
                        cfg.scheduler.control_period_s, ctx.log)
