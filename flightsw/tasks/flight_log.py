"""Flight log task: one record per control cycle of what the flight software saw and did.

Runs at the end of the control rate group. Each step copies the ports into a preallocated
staging row (sub-views made once, ``np.copyto``: no allocation), then into the next row of a
:class:`flightsw.recorder.Recorder`; the service flushes it to
``<logging.dir>/telemetry-<UTC stamp>-<pid>.csv`` once per second, outside the cycle (so a
SIGKILL loses at most the rows of the last second, SIGTERM none, and a restarted service
writes a new file). ``record`` counts from 0 without gaps: a missing number in a file is a
lost row.

Columns (N wheels): ``record, time_s, estimate_seq, estimate_t_s, estimate_valid,
safe_mode, safe_reason, omega_est_x..z_rad_s, sigma_est1..3, sigma_ref1..3, sigma_BR1..3,
speed{i}_rad_s, available{i}, u_cmd{i}_Nm, u_applied{i}_Nm, enabled{i}, cmd_velocity{i}_rad_s,
cmd_current{i}_A, theta_hat{i}, lambda_min, icl_active, residual_x..z_Nm``.
"""
from __future__ import annotations

import numpy as np

from flightsw.recorder import Recorder


def columns(n: int) -> list[str]:
    c = ["record", "time_s", "estimate_seq", "estimate_t_s", "estimate_valid", "safe_mode", "safe_reason",
         "omega_est_x_rad_s", "omega_est_y_rad_s", "omega_est_z_rad_s",
         "sigma_est1", "sigma_est2", "sigma_est3", "sigma_ref1", "sigma_ref2", "sigma_ref3",
         "sigma_BR1", "sigma_BR2", "sigma_BR3"]
    for name in ("speed{}_rad_s", "available{}", "u_cmd{}_Nm", "u_applied{}_Nm", "enabled{}",
                 "cmd_velocity{}_rad_s", "cmd_current{}_A", "theta_hat{}"):
        c += [name.format(i + 1) for i in range(n)]
    c += ["lambda_min", "icl_active", "residual_x_Nm", "residual_y_Nm", "residual_z_Nm"]
    return c


class FlightLogTask:
    name = "flight_log"

    def __init__(self, ports, recorder: Recorder):
        n = ports.n
        self.p = ports
        self.rec = recorder
        self.row = np.zeros(len(recorder.columns))
        r = self.row
        # the wire sequence number of the estimate (EstimatePayload.seq: int64[1], written by link_in)
        self._seq_dst = r[2:3]
        self._seq_src = ports.estimate.seq
        b = 19
        vec = [  # (destination view, source array), views made once
            (r[7:10], ports.estimate.omega_BN_B), (r[10:13], ports.estimate.sigma_BN),
            (r[13:16], ports.estimate.sigma_RN), (r[16:19], ports.controller_tlm.sigma_BR),
            (r[b:b + n], ports.wheel_state.speed_rad_s), (r[b + n:b + 2 * n], ports.wheel_state.available),
            (r[b + 2 * n:b + 3 * n], ports.torque_cmd.u_Nm), (r[b + 3 * n:b + 4 * n], ports.torque_applied.u_Nm),
            (r[b + 4 * n:b + 5 * n], ports.torque_applied.enabled),
            (r[b + 5 * n:b + 6 * n], ports.drive_cmd.velocity_rad_s),
            (r[b + 6 * n:b + 7 * n], ports.drive_cmd.current_A),
            (r[b + 7 * n:b + 8 * n], ports.controller_tlm.theta_hat),
        ]
        # unrolled into attributes: iterating a list in the cycle would allocate an iterator
        (self._d0, self._s0), (self._d1, self._s1), (self._d2, self._s2), (self._d3, self._s3), \
            (self._d4, self._s4), (self._d5, self._s5), (self._d6, self._s6), (self._d7, self._s7), \
            (self._d8, self._s8), (self._d9, self._s9), (self._d10, self._s10), (self._d11, self._s11) = vec
        self._k_lam = b + 8 * n
        self._resid = r[self._k_lam + 2:self._k_lam + 5]
        self.records = 0.0            # float: counting never allocates

    def step(self, t_s: float) -> None:
        r = self.row
        p = self.p
        e = p.estimate
        s = p.system
        r[0] = self.records
        r[1] = t_s
        np.copyto(self._seq_dst, self._seq_src, casting="unsafe")
        r[3] = e.t_sample_s
        r[4] = 1.0 if e.valid else 0.0
        r[5] = 1.0 if s.safe_mode else 0.0
        r[6] = s.safe_reason
        copy = np.copyto
        copy(self._d0, self._s0); copy(self._d1, self._s1); copy(self._d2, self._s2)
        copy(self._d3, self._s3); copy(self._d4, self._s4); copy(self._d5, self._s5)
        copy(self._d6, self._s6); copy(self._d7, self._s7); copy(self._d8, self._s8)
        copy(self._d9, self._s9); copy(self._d10, self._s10); copy(self._d11, self._s11)
        tlm = p.controller_tlm
        k = self._k_lam
        r[k] = tlm.lambda_min
        r[k + 1] = 1.0 if tlm.icl_active else 0.0
        np.copyto(self._resid, tlm.residual_Nm)
        np.copyto(self.rec.row(), r)
        self.rec.commit()
        self.records += 1.0


def build(cfg, ports, ctx) -> FlightLogTask:
    rec = Recorder(cfg.logging.dir, "telemetry", columns(ports.n), capacity=cfg.logging.record_capacity)
    ctx.recorders.append(rec)
    ctx.closers.append(rec.close)
    return FlightLogTask(ports, rec)
