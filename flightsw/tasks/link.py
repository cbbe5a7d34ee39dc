"""link_in and link_out: the flight tasks on either side of the cycle.

``link_in`` (first in the control group): drains the UDP endpoint (``ctx.link``), copies the
newest valid estimate into ``ports.estimate`` (with its wire sequence number, ``seq``, an
int64[1] copied in place), and watches staleness: no valid estimate for
more than ``link.stale_after_periods`` control periods (``cfg.scheduler.control_period_s``) asks the
mode manager (``ctx.modes``) for safe mode with ``REASON_STALE_ESTIMATE`` (logged once,
``safe_entries`` counted, ``estimate.valid`` False; the
downstream tasks read ``system.safe_mode`` and hold the wheels), and leaves it after
``link.recover_after_packets`` further valid packets (``request_nominal``). Safe mode entered for
another reason is never cleared (:mod:`flightsw.modes`).

With the on-board estimator (``--estimator flight``), the ground sends SENSORS instead: link_in
copies the newest into ``ports.sensors`` (the attitude task's input, flightsw/tasks/attitude.py,
which writes the estimate), and a SENSORS packet keeps the link fresh as an estimate does.

``link_out`` (in the wheel group): fills the endpoint's preallocated telemetry packet from the
ports (and only from them: the estimate's time and sequence, wheel state, torques, drive
commands, controller telemetry, system state, and the timing port ``ports.timing``, which the
service connects to the scheduler's perf counters and refreshes outside the cycle; zero until
then) and sends it; while the attitude task runs (``ports.attitude_tlm.active``) it first
sends the ATTITUDE report (the on-board estimate and its health, flightsw/link/wire.py).

The endpoint locks onto one ground (see :mod:`flightsw.link.udp`); the builder sets the
lock's release to the staleness time and hands it the log (``ground_locked`` events);
``link_out``'s flush reports ``other_ground_rejected`` (a second ground with our key) at most
once per flush, with the locked ground's address.

Both builders share one endpoint: whichever runs first creates it and stores it in
``ctx.link`` (the topology hands it to the lockstep clock), and registers its close.
"""
from __future__ import annotations

import numpy as np

from flightsw.kernels import kernel

from flightsw.configschema import ConfigError
from flightsw.link import wire
from flightsw.link.auth import load_key_file
from flightsw.link.udp import M_MODE, M_SEQ, SM_MODE, SM_SEQ, SM_VALID, FlightEndpoint, getf, geti
from flightsw.ports import SystemStatePayload

_I_MEAN_MOTION = wire.E_MEAN_MOTION - wire.E_T_SIM     # staging index of the mean motion


def endpoint(cfg, ctx) -> FlightEndpoint:
    ep = ctx.link
    if ep is not None:
        return ep
    lc = cfg.link
    if not lc.key_file:
        raise ConfigError(cfg.source or None, "link.key_file", "required when link tasks are configured")
    keys = load_key_file(lc.key_file)
    try:
        ep = FlightEndpoint(lc, keys)
    except ValueError as e:
        raise ConfigError(cfg.source or None, "link", str(e)) from None
    except OSError as e:
        raise ConfigError(cfg.source or None, "link.bind_port",
                          f"cannot open {lc.bind_host}:{lc.bind_port}: {e.strerror}") from None
    ctx.link = ep
    log = ctx.log
    ep.log = log
    # a locked ground silent for the staleness time may be replaced (a restarted ground gets back
    # in); before that, another authenticated sender is rejected as "other_ground"
    ep.set_release_after(lc.stale_after_periods * cfg.scheduler.control_period_s)

    def close():
        if log is not None:
            log.info("link_counters", **ep.counters())      # final report, outside the cycle
        ep.close()
    ctx.closers.append(close)
    return ep


@kernel(inline="always")
def _put3(staging, j, a):
    for i in range(3):
        a[i] = staging[1 + 3 * j + i]


@kernel
def _publish(staging, omega_BN_B, sigma_BN, sigma_RN, omega_RN_R, domega_RN_R, r_hat_N):
    """Copy the newest estimate (the endpoint's ``staging``) into the EstimatePayload arrays
    (staging 1..18, three each, in this order); returns t_sim. The mean motion (staging 19) is
    read with getf (a Python float; numpy's ``staging[i]`` would be a new numpy scalar)."""
    _put3(staging, 0, omega_BN_B)
    _put3(staging, 1, sigma_BN)
    _put3(staging, 2, sigma_RN)
    _put3(staging, 3, omega_RN_R)
    _put3(staging, 4, domega_RN_R)
    _put3(staging, 5, r_hat_N)
    return staging[0]


# staging indices (wire S_* - S_T_SIM) of a SENSORS packet's scalars
_S_GYRO_T = wire.S_GYRO_T - wire.S_T_SIM
_S_MAG_T = wire.S_MAG_T - wire.S_T_SIM
_S_SUN_T = wire.S_SUN_T - wire.S_T_SIM
_S_GPS_T = wire.S_GPS_T - wire.S_T_SIM
_S_MEAN_MOTION = wire.S_MEAN_MOTION - wire.S_T_SIM


@kernel(inline="always")
def _put3_at(staging, o, a):
    for i in range(3):
        a[i] = staging[o + i]


@kernel
def _publish_sensors(staging, gyro, mag, sun, r_N, v_N, sigma_RN, omega_RN_R, domega_RN_R):
    """Copy the newest SENSORS packet (the endpoint's ``sensors_staging``) into the
    SensorsPayload arrays; returns t_sim (the scalars are read with getf)."""
    o = wire.S_T_SIM
    _put3_at(staging, wire.S_GYRO - o, gyro)
    _put3_at(staging, wire.S_MAG - o, mag)
    _put3_at(staging, wire.S_SUN - o, sun)
    _put3_at(staging, wire.S_R - o, r_N)
    _put3_at(staging, wire.S_V - o, v_N)
    _put3_at(staging, wire.S_SIGMA_R - o, sigma_RN)
    _put3_at(staging, wire.S_OMEGA_R - o, omega_RN_R)
    _put3_at(staging, wire.S_DOMEGA_R - o, domega_RN_R)
    return staging[0]


class LinkInTask:
    name = "link_in"

    def __init__(self, ep: FlightEndpoint, estimate, modes, period_s: float,
                 stale_after_periods: float, recover_after_packets: int, log=None, sensors=None):
        self.ep = ep
        self.estimate = estimate
        self.sensors = sensors             # SensorsPayload (the attitude task's input), or None
        self.modes = modes                 # flightsw.modes.ModeManager: the one writer of the system state
        self.system = modes.system
        self.stale_after_s = stale_after_periods * period_s
        self.recover_after = recover_after_packets
        self.log = log
        self.last_valid_t = None     # tick time of the last valid estimate (None: none yet)
        self.t_start = None
        self.stale = False
        self.recovery_count = 0
        self.stale_entries = 0
        self.recoveries = 0
        e = estimate
        self._dst = (e.omega_BN_B, e.sigma_BN, e.sigma_RN, e.omega_RN_R, e.domega_RN_R, e.r_hat_N)
        for a in self._dst:
            if a.dtype != np.float64 or a.size != 3:
                raise ValueError("estimate vectors must be float64[3]")
        self._staging = ep.staging
        self._p_staging = ep._p_staging
        self._p_meta = ep._p_meta
        self._seq_src = ep.meta[M_SEQ:M_SEQ + 1]     # int64 view: the newest estimate's wire sequence
        self._sens_staging = ep.sensors_staging
        self._p_sens = ep._p_sens
        self._p_smeta = ep._p_smeta
        self._sens_seq_src = ep.smeta[SM_SEQ:SM_SEQ + 1]

    def warm(self) -> None:
        """Compile (or load) the kernels a quiet link never reaches (an estimate or a SENSORS
        message arrived; the lockstep wait), writing nothing that the next estimate does not
        overwrite: the warm-up (:mod:`flightsw.warmup`) calls it on private ports."""
        ep = self.ep
        _publish(ep.staging, *self._dst)
        s = self.sensors
        if s is not None:
            _publish_sensors(ep.sensors_staging, s.gyro_rad_s, s.mag_B, s.sun_B, s.r_N_m, s.v_N_m_s,
                             s.sigma_RN, s.omega_RN_R, s.domega_RN_R)
        getf(self._p_staging, _I_MEAN_MOTION)
        ep.warm()

    def _publish_sensors(self, t_s: float, got: float) -> None:
        s = self.sensors
        p = self._p_sens
        s.t_sample_s = _publish_sensors(self._sens_staging, s.gyro_rad_s, s.mag_B, s.sun_B, s.r_N_m,
                                        s.v_N_m_s, s.sigma_RN, s.omega_RN_R, s.domega_RN_R)
        s.gyro_t_s = getf(p, _S_GYRO_T)
        s.mag_t_s = getf(p, _S_MAG_T)
        s.sun_t_s = getf(p, _S_SUN_T)
        s.gps_t_s = getf(p, _S_GPS_T)
        s.mean_motion_rad_s = getf(p, _S_MEAN_MOTION)
        v = geti(self._p_smeta, SM_VALID)
        s.gyro_valid = (v & wire.SV_GYRO) != 0
        s.mag_valid = (v & wire.SV_MAG) != 0
        s.sun_valid = (v & wire.SV_SUN) != 0
        s.gps_valid = (v & wire.SV_GPS) != 0
        s.mode = geti(self._p_smeta, SM_MODE)
        np.copyto(s.seq, self._sens_seq_src)
        s.count += got
        s.t_publish_s = t_s

    def step(self, t_s: float) -> None:
        self.ep.poll()
        got = self.ep.take_fresh()
        got_s = self.ep.take_fresh_sensors()
        if self.t_start is None:
            self.t_start = t_s
        est = self.estimate
        if got_s and self.sensors is not None:
            self._publish_sensors(t_s, got_s)
            self.last_valid_t = t_s
            if self.stale:
                self.recovery_count += got_s
                if self.recovery_count >= self.recover_after:
                    self._recover(t_s)
            if not got:
                return
        if got:
            est.t_sample_s = _publish(self._staging, est.omega_BN_B, est.sigma_BN, est.sigma_RN,
                                      est.omega_RN_R, est.domega_RN_R, est.r_hat_N)
            est.mean_motion_rad_s = getf(self._p_staging, _I_MEAN_MOTION)
            est.mode = geti(self._p_meta, M_MODE)
            np.copyto(est.seq, self._seq_src)
            est.t_publish_s = t_s
            self.last_valid_t = t_s
            if self.stale:
                self.recovery_count += got
                if self.recovery_count >= self.recover_after:
                    self._recover(t_s)
            if not self.stale:
                est.valid = True
            return
        ref = self.t_start if self.last_valid_t is None else self.last_valid_t
        if not self.stale and t_s - ref > self.stale_after_s:
            self._enter_stale(t_s, ref)

    def _enter_stale(self, t_s: float, ref: float) -> None:
        # rare event: allowed to allocate and log (once per entry)
        self.stale = True
        self.recovery_count = 0
        self.stale_entries += 1
        self.estimate.valid = False
        self.modes.request_safe(SystemStatePayload.REASON_STALE_ESTIMATE)
        if self.log is not None:
            self.log.warning("safe_mode_entered", reason="stale_estimate", t_s=t_s,
                             since_valid_s=t_s - ref, stale_after_s=self.stale_after_s)

    def _recover(self, t_s: float) -> None:
        self.stale = False
        self.recoveries += 1
        self.modes.request_nominal(SystemStatePayload.REASON_STALE_ESTIMATE)
        if self.log is not None:
            self.log.info("safe_mode_left", reason="estimates_recovered", t_s=t_s,
                          valid_packets=self.recovery_count)


def build_link_in(cfg, ports, ctx) -> LinkInTask:
    ep = endpoint(cfg, ctx)
    return LinkInTask(ep, ports.estimate, ctx.modes, cfg.scheduler.control_period_s,
                      cfg.link.stale_after_periods, cfg.link.recover_after_packets,
                      ctx.log, sensors=ports.sensors)


@kernel(inline="always")
def _put_n(f, o, a, n):
    for i in range(wire.N_MAX):
        f[o + i] = a[i] if i < n else 0.0


@kernel
def _fill_wheels(b, f, speed, current, tcmd, tapp, vcmd, ccmd, theta, avail, loss_n, loss_c):
    """The per-wheel part of the telemetry packet (``b``, ``f``: its uint8 and float64 views,
    the endpoint's ``tx_buffer``): n, the availability mask, the seven per-wheel arrays (zero
    beyond n), the per-wheel loss counts and causes."""
    n = speed.shape[0]
    wire.put_u16(b, wire.TB_N, n)
    mask = 0
    for i in range(n):
        if avail[i] != 0:
            mask |= 1 << i
    wire.put_u16(b, wire.TB_AVAIL, mask)
    _put_n(f, wire.T_SPEED, speed, n)
    _put_n(f, wire.T_CURRENT, current, n)
    _put_n(f, wire.T_TORQUE_CMD, tcmd, n)
    _put_n(f, wire.T_TORQUE_APPLIED, tapp, n)
    _put_n(f, wire.T_VEL_CMD, vcmd, n)
    _put_n(f, wire.T_CUR_CMD, ccmd, n)
    _put_n(f, wire.T_THETA, theta, n)
    for i in range(wire.N_MAX):
        b[wire.TB_LOSS_COUNT + i] = loss_n[i] if i < n else 0
        b[wire.TB_LOSS_CAUSE + i] = loss_c[i] if i < n else 0


@kernel
def _fill(b, f, resid, sigma_br, seq, counts, t_sim, t_flight, lam, safe, reason, exec_last,
          exec_max, lat_p99, missed, overruns, safe_entries):
    """The rest of the telemetry packet: times, safe mode, the controller's residual and
    attitude error, timing, the estimate's sequence, the rejection total (``counts``: the
    endpoint's counts by reason, OK first). Two kernels, not one, because a numba call with 20
    or more arguments allocates (docs/hotpath.md)."""
    f[wire.T_T_SIM] = t_sim
    f[wire.T_T_FLIGHT] = t_flight
    wire.put_u16(b, wire.TB_SAFE, 1 if safe else 0)
    wire.put_u16(b, wire.TB_REASON, reason)
    f[wire.T_LAMBDA] = lam
    for i in range(3):
        f[wire.T_RESIDUAL + i] = resid[i]
        f[wire.T_SIGMA_BR + i] = sigma_br[i]
    f[wire.T_EXEC_LAST] = exec_last
    f[wire.T_EXEC_MAX] = exec_max
    f[wire.T_LAT_P99] = lat_p99
    wire.put_u32(b, wire.TB_MISSED, np.int64(min(max(missed, 0.0), 4294967295.0)))
    wire.put_u32(b, wire.TB_OVERRUNS, np.int64(min(max(overruns, 0.0), 4294967295.0)))
    wire.put_u64(b, wire.TB_EST_SEQ, seq[0])
    wire.put_u32(b, wire.TB_SAFE_ENTRIES, safe_entries)
    rej = 0
    for i in range(1, wire.N_REASONS):
        rej += counts[i]
    wire.put_u32(b, wire.TB_REJECTED, rej)


# the port arrays a telemetry packet is made of: name, dtype, size ("n": one per wheel)
_SRC = (("speed", np.float64, "n"), ("current", np.float64, "n"), ("tcmd", np.float64, "n"),
        ("tapp", np.float64, "n"), ("vcmd", np.float64, "n"), ("ccmd", np.float64, "n"),
        ("theta", np.float64, "n"), ("avail", np.bool_, "n"), ("resid", np.float64, 3),
        ("sigma_br", np.float64, 3), ("seq", np.int64, 1))


class LinkOutTask:
    name = "link_out"

    def __init__(self, ep: FlightEndpoint, ports, ctx=None):
        self.ep = ep
        self.ports = ports
        self.ctx = ctx
        self._reported_rejects = 0
        self._reported_other = 0
        self.n = ports.wheel_state.n
        if self.n > wire.N_MAX:
            raise ConfigError(None, "controller.spin_axes", f"the link carries at most {wire.N_MAX} wheels")
        ws, tl = ports.wheel_state, ports.controller_tlm
        arrays = (ws.speed_rad_s, ws.current_A, ports.torque_cmd.u_Nm, ports.torque_applied.u_Nm,
                  ports.drive_cmd.velocity_rad_s, ports.drive_cmd.current_A, tl.theta_hat,
                  ws.available, tl.residual_Nm, tl.sigma_BR, ports.estimate.seq)
        for (name, want, size), a in zip(_SRC, arrays):
            size = self.n if size == "n" else size
            if a.dtype != want or a.shape != (size,):
                raise ValueError(f"link_out: port array {name} must be {np.dtype(want).name}[{size}]")
        self._tx, self._txf = ep.tx_buffer       # uint8 and float64 views of the packet
        self._txa, self._txaf = ep.attitude_buffer
        at = ports.attitude_tlm
        self._att_src = (at.sigma_BN, at.omega_BN_B, at.bias_rad_s, at.att_sigma_rad)

    def flush(self) -> None:          # recorder protocol: called once per flush period by the service
        rej = self.ep.rejected_total()
        if rej != self._reported_rejects:          # report new rejections, at most once per flush
            self._reported_rejects = rej
            log = getattr(self.ctx, "log", None) if self.ctx is not None else None
            if log is not None:
                c = self.ep.counters()
                log.warning("link_rejected", **c)
                if c["other_ground"] != self._reported_other:     # a second ground with our key
                    self._reported_other = c["other_ground"]
                    log.warning("other_ground_rejected", locked_ground=c["ground"],
                                other_ground=c["other_ground"])

    def step(self, t_s: float) -> None:
        p = self.ports
        tm = p.timing
        c = tm.controller_cycle            # the controller's execution time, last / max
        exec_last = c.last * 1e6 if c is not None else 0.0
        exec_max = c.max * 1e6 if c is not None else 0.0
        sysst = p.system
        ws, tl, dc = p.wheel_state, p.controller_tlm, p.drive_cmd
        _fill_wheels(self._tx, self._txf, ws.speed_rad_s, ws.current_A, p.torque_cmd.u_Nm,
                     p.torque_applied.u_Nm, dc.velocity_rad_s, dc.current_A, tl.theta_hat,
                     ws.available, ws.loss_count, ws.loss_cause)
        _fill(self._tx, self._txf, tl.residual_Nm, tl.sigma_BR, p.estimate.seq, self.ep.counts,
              p.estimate.t_sample_s, t_s, tl.lambda_min, sysst.safe_mode, sysst.safe_reason,
              exec_last, exec_max, tm.latency_p99_us, tm.missed_ticks, tm.overruns,
              sysst.safe_entries)
        if p.attitude_tlm.active:          # the on-board estimator's report, before the telemetry
            self._send_attitude(t_s, sysst.safe_mode)
        self.ep.send_telemetry(wire.FLAG_SAFE_MODE if sysst.safe_mode else 0)

    def _send_attitude(self, t_s: float, safe: bool) -> None:
        at = self.ports.attitude_tlm
        c = self.ports.timing.attitude_cycle
        exec_last = c.last * 1e6 if c is not None else 0.0
        exec_max = c.max * 1e6 if c is not None else 0.0
        f = self._txaf
        s, o, b, ps = self._att_src
        _fill_attitude(self._txa, f, s, o, b, ps, at.t_sample_s, t_s, at.nis_mag, at.nis_sun,
                       exec_last, exec_max, at.state, at.mag_used, at.mag_rejected, at.sun_used,
                       at.sun_rejected)
        _fill_attitude_counts(f, at.gyro_used, at.gyro_missing_periods, at.starved_entries,
                              at.diverged_entries, at.initialisations)
        self.ep.send_attitude(wire.FLAG_SAFE_MODE if safe else 0)


@kernel
def _fill_attitude_counts(f, c4, c5, c6, c7, c8):
    """The ATTITUDE report's last five counters (gyro samples used, periods without gyro,
    starved and diverged entries, initialisations; the first four are _fill_attitude's)."""
    o = wire.A_COUNTS
    f[o + 4] = c4
    f[o + 5] = c5
    f[o + 6] = c6
    f[o + 7] = c7
    f[o + 8] = c8


@kernel
def _fill_attitude(b, f, sigma, omega, bias, att_sigma, t_sim, t_flight, nis_mag, nis_sun,
                   exec_last, exec_max, state, c0, c1, c2, c3):
    """The ATTITUDE report's vectors, times, innovations, timing, state word and its first four
    counters (mag used / rejected, sun used / rejected). Two kernels for the report because a
    call from Python with exactly ten arguments can allocate (docs/hotpath.md)."""
    o = wire.A_COUNTS
    f[o] = c0
    f[o + 1] = c1
    f[o + 2] = c2
    f[o + 3] = c3
    f[wire.A_T_SIM] = t_sim
    f[wire.A_T_FLIGHT] = t_flight
    for i in range(3):
        f[wire.A_SIGMA + i] = sigma[i]
        f[wire.A_OMEGA + i] = omega[i]
        f[wire.A_BIAS + i] = bias[i]
        f[wire.A_ATT_SIGMA + i] = att_sigma[i]
    f[wire.A_NIS_MAG] = nis_mag
    f[wire.A_NIS_MAG + 1] = nis_sun
    f[wire.A_EXEC_LAST] = exec_last
    f[wire.A_EXEC_MAX] = exec_max
    wire.put_u32(b, wire.AB_STATE, state)


def build_link_out(cfg, ports, ctx) -> LinkOutTask:
    ep = endpoint(cfg, ctx)
    t = LinkOutTask(ep, ports, ctx)
    ctx.recorders.append(t)
    return t
