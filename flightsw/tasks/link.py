"""link_in and link_out: the flight tasks on either side of the cycle.

``link_in`` (first in the control group): drains the UDP endpoint (``ctx.link``), copies the
newest valid estimate into ``ports.estimate``, and watches staleness: no valid estimate for
more than ``link.stale_after_periods`` control periods sets ``ports.system.safe_mode`` with
``REASON_STALE_ESTIMATE`` (logged once, ``safe_entries`` counted, ``estimate.valid`` False; the
downstream tasks read ``system.safe_mode`` and hold the wheels), and leaves it after
``link.recover_after_packets`` further valid packets. Safe mode entered for another reason
is never cleared here.

``link_out`` (in the wheel group): fills the endpoint's preallocated telemetry packet from the
ports and sends it. The timing summary fields come from the scheduler's perf counters once
:meth:`LinkOutTask.attach_scheduler` has been called (the service does it after building the
scheduler; until then they are zero); the slow parts (p99) are refreshed once per second by
a recorder, outside the cycle.

The endpoint locks onto one ground (see :mod:`flightsw.link.udp`); the builder sets the
lock's release to the staleness time and hands it the log (``ground_locked`` events);
``link_out``'s flush reports ``other_ground_rejected`` (a second ground with our key) at most
once per flush, with the locked ground's address.

Both builders share one endpoint: whichever runs first creates it and stores it in
``ctx.link`` (the topology hands it to the lockstep clock), and registers its close.

Note: ``ports.estimate.seq`` is not updated per cycle (a Python int above 256 is a heap
allocation); the wire sequence of the newest estimate is ``ctx.link.meta[M_SEQ]`` (int64).
"""
from __future__ import annotations

import numpy as np

from flightsw.nbptr import addresses as _addresses
from flightsw.nbptr import carray
from flightsw.kernels import kernel

from flightsw.configschema import ConfigError
from flightsw.link import wire
from flightsw.link.auth import load_key_file
from flightsw.link.udp import M_MODE, M_SEQ, FlightEndpoint, getf, geti
from flightsw.ports import SystemStatePayload

_I_MEAN_MOTION = wire.E_MEAN_MOTION - wire.E_T_SIM     # staging index of the mean motion


def endpoint(cfg, ctx) -> FlightEndpoint:
    ep = getattr(ctx, "link", None)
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
    log = getattr(ctx, "log", None)
    ep.log = log
    # a locked ground silent for the staleness time may be replaced (a restarted ground gets back
    # in); before that, another authenticated sender is rejected as "other_ground"
    ep.set_release_after(lc.stale_after_periods * control_period_s(cfg, "link_in"))

    def close():
        if log is not None:
            log.info("link_counters", **ep.counters())      # final report, outside the cycle
        ep.close()
    ctx.closers.append(close)
    return ep


def control_period_s(cfg, task: str = "link_in") -> float:
    for g in cfg.scheduler.rate_groups:
        if task in g.tasks:
            return g.divisor * cfg.scheduler.base_period_s
    return cfg.scheduler.base_period_s


@kernel
def _publish(p_staging, p_dst):
    """Copy the newest estimate (staging) into the EstimatePayload arrays (omega_BN_B, sigma_BN,
    sigma_RN, omega_RN_R, domega_RN_R, r_hat_N: staging 1..18); returns t_sim. The mean motion
    (staging 19) is read with getf."""
    staging = carray(wire.p_f64(p_staging), wire.E_N_STAGED)
    dst = carray(wire.p_i64(p_dst), 6)
    for j in range(6):
        a = carray(wire.p_f64(dst[j]), 3)
        for i in range(3):
            a[i] = staging[1 + 3 * j + i]
    return staging[0]


class LinkInTask:
    name = "link_in"

    def __init__(self, ep: FlightEndpoint, estimate, system: SystemStatePayload, period_s: float,
                 stale_after_periods: float, recover_after_packets: int, log=None):
        self.ep = ep
        self.estimate = estimate
        self.system = system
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
        self._dst, self._keep = _addresses(e.omega_BN_B, e.sigma_BN, e.sigma_RN, e.omega_RN_R,
                                           e.domega_RN_R, e.r_hat_N)
        for a in self._keep:
            if a.dtype != np.float64 or a.size != 3:
                raise ValueError("estimate vectors must be float64[3]")
        self._p_dst = self._dst.ctypes.data
        self._p_staging = ep._p_staging
        self._p_meta = ep._p_meta

    def step(self, t_s: float) -> None:
        self.ep.poll()
        got = self.ep.take_fresh()
        if self.t_start is None:
            self.t_start = t_s
        est = self.estimate
        if got:
            est.t_sample_s = _publish(self._p_staging, self._p_dst)
            est.mean_motion_rad_s = getf(self._p_staging, _I_MEAN_MOTION)
            est.mode = geti(self._p_meta, M_MODE)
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
        s = self.system
        if not s.safe_mode:
            s.safe_mode = True
            s.safe_reason = SystemStatePayload.REASON_STALE_ESTIMATE
            s.safe_entries += 1
        if self.log is not None:
            self.log.warning("safe_mode_entered", reason="stale_estimate", t_s=t_s,
                             since_valid_s=t_s - ref, stale_after_s=self.stale_after_s)

    def _recover(self, t_s: float) -> None:
        self.stale = False
        self.recoveries += 1
        s = self.system
        if s.safe_mode and s.safe_reason == SystemStatePayload.REASON_STALE_ESTIMATE:
            s.safe_mode = False
            s.safe_reason = SystemStatePayload.REASON_NONE
        if self.log is not None:
            self.log.info("safe_mode_left", reason="estimates_recovered", t_s=t_s,
                          valid_packets=self.recovery_count)


def build_link_in(cfg, ports, ctx) -> LinkInTask:
    ep = endpoint(cfg, ctx)
    return LinkInTask(ep, ports.estimate, ports.system, control_period_s(cfg, "link_in"),
                      cfg.link.stale_after_periods, cfg.link.recover_after_packets,
                      getattr(ctx, "log", None))


# source arrays of a telemetry packet, in the order of _fill's address table
_SRC = ("speed", "current", "tcmd", "tapp", "vcmd", "ccmd", "theta", "resid", "sigma_br", "avail")


@kernel
def _fill(p_tx, p_src, n, t_sim, t_flight, lam, safe, reason, exec_last, exec_max, lat_p99,
          missed, overruns, safe_entries, p_meta, p_counts):
    b = carray(wire.p_u8(p_tx), wire.TELEMETRY_SIZE)
    f = carray(wire.p_f64(p_tx), wire.TELEMETRY_SIZE // 8)
    src = carray(wire.p_i64(p_src), 10)
    meta = carray(wire.p_i64(p_meta), 8)
    counts = carray(wire.p_i64(p_counts), wire.N_REASONS)
    avail = carray(wire.p_u8(src[9]), n)
    f[wire.T_T_SIM] = t_sim
    f[wire.T_T_FLIGHT] = t_flight
    wire.put_u16(b, wire.TB_N, n)
    mask = 0
    for i in range(n):
        if avail[i] != 0:
            mask |= 1 << i
    wire.put_u16(b, wire.TB_AVAIL, mask)
    wire.put_u16(b, wire.TB_SAFE, 1 if safe else 0)
    wire.put_u16(b, wire.TB_REASON, reason)
    offs = (wire.T_SPEED, wire.T_CURRENT, wire.T_TORQUE_CMD, wire.T_TORQUE_APPLIED,
            wire.T_VEL_CMD, wire.T_CUR_CMD, wire.T_THETA)
    for j in range(7):
        a = carray(wire.p_f64(src[j]), n)
        o = offs[j]
        for i in range(wire.N_MAX):
            f[o + i] = a[i] if i < n else 0.0
    f[wire.T_LAMBDA] = lam
    resid = carray(wire.p_f64(src[7]), 3)
    sigma_br = carray(wire.p_f64(src[8]), 3)
    for i in range(3):
        f[wire.T_RESIDUAL + i] = resid[i]
        f[wire.T_SIGMA_BR + i] = sigma_br[i]
    f[wire.T_EXEC_LAST] = exec_last
    f[wire.T_EXEC_MAX] = exec_max
    f[wire.T_LAT_P99] = lat_p99
    wire.put_u32(b, wire.TB_MISSED, np.int64(min(max(missed, 0.0), 4294967295.0)))
    wire.put_u32(b, wire.TB_OVERRUNS, np.int64(min(max(overruns, 0.0), 4294967295.0)))
    wire.put_u64(b, wire.TB_EST_SEQ, meta[M_SEQ])
    wire.put_u32(b, wire.TB_SAFE_ENTRIES, safe_entries)
    rej = 0
    for i in range(1, wire.N_REASONS):
        rej += counts[i]
    wire.put_u32(b, wire.TB_REJECTED, rej)


class TimingSummary:
    """Timing figures carried in each telemetry packet (floats, refreshed outside the cycle)."""
    __slots__ = ("ctrl_exec_last_us", "ctrl_exec_max_us", "latency_p99_us", "missed_ticks", "overruns")

    def __init__(self):
        self.ctrl_exec_last_us = 0.0
        self.ctrl_exec_max_us = 0.0
        self.latency_p99_us = 0.0
        self.missed_ticks = 0.0
        self.overruns = 0.0


class LinkOutTask:
    name = "link_out"

    def __init__(self, ep: FlightEndpoint, ports, ctx=None):
        self.ep = ep
        self.ports = ports
        self.ctx = ctx
        self.timing = TimingSummary()
        self._ctrl = None          # PerfCounter "controller: cycle" once attached
        self._reported_rejects = 0
        self._reported_other = 0
        self._sched = None
        self.n = ports.wheel_state.n
        if self.n > wire.N_MAX:
            raise ConfigError(None, "controller.spin_axes", f"the link carries at most {wire.N_MAX} wheels")
        ws, tl = ports.wheel_state, ports.controller_tlm
        arrays = (ws.speed_rad_s, ws.current_A, ports.torque_cmd.u_Nm, ports.torque_applied.u_Nm,
                  ports.drive_cmd.velocity_rad_s, ports.drive_cmd.current_A, tl.theta_hat,
                  tl.residual_Nm, tl.sigma_BR, ws.available)
        for name, a in zip(_SRC, arrays):
            want = (np.bool_ if name == "avail" else np.float64)
            size = 3 if name in ("resid", "sigma_br") else self.n
            if a.dtype != want or a.size != size:
                raise ValueError(f"link_out: port array {name} must be {np.dtype(want).name}[{size}]")
        self._src, self._keep = _addresses(*arrays)
        self._p_src = self._src.ctypes.data
        self._p_tx = ep.tx_address
        self._p_meta = ep._p_meta
        self._p_counts = ep.counts.ctypes.data

    def attach_scheduler(self, scheduler) -> None:
        """Give link_out the scheduler's perf counters (call outside the cycle)."""
        self._sched = scheduler
        self._ctrl = scheduler.perf.counters.get("controller: cycle")
        self.refresh_timing()

    def refresh_timing(self) -> None:
        """Once per second, outside the cycle: p99 latency, missed ticks, overruns."""
        s = self._sched
        if s is None and self.ctx is not None:
            s = getattr(self.ctx, "extras", {}).get("scheduler")
            if s is not None:
                self.attach_scheduler(s)
                return
        if s is None:
            return
        tm = self.timing
        lat = None
        overruns = 0.0
        for name, c in s.perf.counters.items():
            if name.endswith(": latency") and lat is None:
                lat = c
            overruns += float(getattr(c, "overruns", 0) or 0)
        if lat is not None and lat.count:
            tm.latency_p99_us = float(lat.percentile(0.99)) * 1e6
        tm.missed_ticks = float(getattr(s, "missed_ticks", 0.0))
        tm.overruns = overruns

    def flush(self) -> None:          # recorder protocol: called once per second by the service
        self.refresh_timing()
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
        tm = self.timing
        c = self._ctrl
        if c is not None:
            tm.ctrl_exec_last_us = c.last * 1e6
            tm.ctrl_exec_max_us = c.max * 1e6
        sysst = p.system
        _fill(self._p_tx, self._p_src, self.n, p.estimate.t_sample_s, t_s, p.controller_tlm.lambda_min,
              sysst.safe_mode, sysst.safe_reason, tm.ctrl_exec_last_us, tm.ctrl_exec_max_us,
              tm.latency_p99_us, tm.missed_ticks, tm.overruns, sysst.safe_entries, self._p_meta,
              self._p_counts)
        self.ep.send_telemetry(wire.FLAG_SAFE_MODE if sysst.safe_mode else 0)


def build_link_out(cfg, ports, ctx) -> LinkOutTask:
    ep = endpoint(cfg, ctx)
    t = LinkOutTask(ep, ports, ctx)
    ctx.recorders.append(t)
    return t
