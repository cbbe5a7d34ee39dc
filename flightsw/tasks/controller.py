"""Controller task: estimate + wheel_state -> ICL law -> torque_cmd + controller_tlm.

Moves data only; the law is :class:`flightsw.control.icl.ICLController`. When
``ports.system.safe_mode`` is set, the estimate is invalid (stale link) or implausible, it
outputs zero torque and does not adapt (``ctl.skip()``: theta_hat and the ICL sums take no
data, and no ICL sample spans the gap). No allocation per step.

Plausibility gate: an authenticated, in-range estimate can still be one no physics allows.
Against the last estimate the law accepted (``dt`` seconds earlier) it is rejected when

- the body rate changed by more than ``a_max * (margin * T + dt) + rate_floor``, with
  ``a_max = |J^-1|_2 * max_torque * N`` (what all N wheels at full torque can do to the body)
  and T the control period: margin periods of slack, then what physics allows over dt, or
- the attitude moved (principal angle) by more than
  ``w dt + a_max dt^2 / 2 + margin (w + a_max T) T + attitude_floor``, w the larger of the
  two rates.

``controller.plausibility_margin`` (0: gate off), ``plausibility_rate_floor_rad_s`` and
``plausibility_attitude_floor_rad`` set it. The allowance grows with the time since the last
accepted estimate only as fast as physics does (a_max, no margin), so true estimates after a
gap (safe mode, a burst) are taken again and a long burst is not let in by its own length.
Rejections are counted (``implausible_rate``, ``implausible_attitude``) and logged once per run
of rejections (``estimate_implausible`` / ``estimate_plausible_again``, rare events).

Gravity gradient: when the estimate carries the orbit (``mean_motion_rad_s`` > 0 and the unit
position ``r_hat_N`` in ECI), the law gets ``r_hat_B = C(sigma_BN) r_hat_N`` and the mean motion
(its gravity-gradient term, active only with a configured ``gravity_gradient`` effect);
otherwise the mean motion handed to the law is 0 (term off).
"""
from __future__ import annotations

import numpy as np
from flightsw.kernels import kernel

import math

from flightsw.control.icl import ICLController, ICLParams
from flightsw.control.mrp import mrp_C_into, mrp_subtract_into

PLAUSIBLE = 0
IMPLAUSIBLE_RATE = 1
IMPLAUSIBLE_ATTITUDE = 2


@kernel
def body_from_inertial(sigma_BN, v_N, C, out_B):
    """out_B = C(sigma_BN) v_N (C: 3x3 scratch); allocation-free."""
    mrp_C_into(sigma_BN, C)
    for i in range(3):
        out_B[i] = C[i, 0] * v_N[0] + C[i, 1] * v_N[1] + C[i, 2] * v_N[2]


@kernel
def plausibility(omega, sigma, omega_last, sigma_last, dt_s, period_s, a_max, margin, rate_floor, att_floor,
                 scratch):
    """PLAUSIBLE, IMPLAUSIBLE_RATE or IMPLAUSIBLE_ATTITUDE of (omega, sigma) against the last
    accepted estimate dt_s earlier (see the module docstring); allocation-free."""
    d2 = 0.0
    w2 = 0.0
    wl2 = 0.0
    for i in range(3):
        d = omega[i] - omega_last[i]
        d2 += d * d
        w2 += omega[i] * omega[i]
        wl2 += omega_last[i] * omega_last[i]
    if math.sqrt(d2) > a_max * (margin * period_s + dt_s) + rate_floor:
        return IMPLAUSIBLE_RATE
    mrp_subtract_into(sigma, sigma_last, scratch)
    e = math.sqrt(scratch[0] * scratch[0] + scratch[1] * scratch[1] + scratch[2] * scratch[2])
    angle = 4.0 * math.atan(e)
    w = math.sqrt(max(w2, wl2))
    if angle > (w + 0.5 * a_max * dt_s) * dt_s + margin * (w + a_max * period_s) * period_s + att_floor:
        return IMPLAUSIBLE_ATTITUDE
    return PLAUSIBLE


def max_body_acceleration_rad_s2(cfg_controller) -> float:
    """|J^-1|_2 * max_torque * N: what all wheels at full torque can do to the body."""
    J = np.array(cfg_controller.inertia_kg_m2, dtype=float)
    return float(np.linalg.norm(np.linalg.inv(J), 2) * cfg_controller.max_torque_Nm * len(cfg_controller.spin_axes))


class ControllerTask:
    name = "controller"

    def __init__(self, ctl: ICLController, ports, a_max_rad_s2: float = 0.0, margin: float = 0.0,
                 rate_floor_rad_s: float = 0.0, attitude_floor_rad: float = 0.0, log=None):
        self.ctl = ctl
        self.a_max = float(a_max_rad_s2)
        self.margin = float(margin)            # 0: no plausibility gate
        self.rate_floor = float(rate_floor_rad_s)
        self.att_floor = float(attitude_floor_rad)
        self.log = log
        self.implausible_rate = 0.0            # counts (floats: counting never allocates)
        self.implausible_attitude = 0.0
        self._run = 0.0                        # rejections in the current run of them
        self._have_last = False
        self._t_last = 0.0
        self._omega_last = np.zeros(3)
        self._sigma_last = np.zeros(3)
        self._scr = np.zeros(3)
        self.est = ports.estimate
        self.ws = ports.wheel_state
        self.out = ports.torque_cmd
        self.tlm = ports.controller_tlm
        self.system = ports.system
        self.held_steps = 0.0        # steps with zero output (safe mode / invalid estimate)
        self._C = np.zeros((3, 3))   # scratch DCM for r_hat_B

    def step(self, t_s: float) -> None:
        ctl, est, out, tlm = self.ctl, self.est, self.out, self.tlm
        if self.system.safe_mode or not est.valid or not self._plausible(est):
            ctl.skip()
            out.u_Nm.fill(0.0)
            out.t_sample_s = est.t_sample_s
            out.t_publish_s = t_s
            self.held_steps += 1.0
            return
        np.copyto(ctl.omega_BN_B, est.omega_BN_B)
        np.copyto(ctl.sigma_BN, est.sigma_BN)
        np.copyto(ctl.sigma_RN, est.sigma_RN)
        np.copyto(ctl.omega_RN_R, est.omega_RN_R)
        np.copyto(ctl.domega_RN_R, est.domega_RN_R)
        np.copyto(ctl.Omega_rad_s, self.ws.speed_rad_s)
        if est.mean_motion_rad_s > 0.0:
            body_from_inertial(est.sigma_BN, est.r_hat_N, self._C, ctl.r_hat_B)
            ctl.mean_motion = est.mean_motion_rad_s
        else:
            ctl.mean_motion = 0.0
        ctl.step(t_s)
        np.copyto(out.u_Nm, ctl.u_Nm)
        out.t_sample_s = est.t_sample_s
        out.t_publish_s = t_s
        np.copyto(tlm.theta_hat, ctl.theta_hat)
        np.copyto(tlm.residual_Nm, ctl.residual_Nm)
        np.copyto(tlm.sigma_BR, ctl.sigma_BR)
        np.copyto(tlm.u_d_Nm, ctl.u_d_Nm)
        tlm.lambda_min = ctl.lambda_min
        tlm.icl_active = ctl.icl_active
        tlm.t_sample_s = est.t_sample_s
        tlm.steps = ctl.steps

    def _plausible(self, est) -> bool:
        if self.margin <= 0.0:
            return True
        t = est.t_sample_s
        if self._have_last:
            dt = t - self._t_last
            if dt < 0.0:
                dt = 0.0
            r = plausibility(est.omega_BN_B, est.sigma_BN, self._omega_last, self._sigma_last,
                             dt, self.ctl.dt_s, self.a_max, self.margin, self.rate_floor,
                             self.att_floor, self._scr)
            if r != PLAUSIBLE:
                if r == IMPLAUSIBLE_RATE:
                    self.implausible_rate += 1.0
                else:
                    self.implausible_attitude += 1.0
                self._run += 1.0
                if self._run == 1.0 and self.log is not None:        # rare: once per run
                    self.log.warning("estimate_implausible", t_s=t,
                                     reason="rate" if r == IMPLAUSIBLE_RATE else "attitude",
                                     since_accepted_s=t - self._t_last)
                return False
        if self._run > 0.0:
            if self.log is not None:
                self.log.info("estimate_plausible_again", t_s=t, rejected=int(self._run))
            self._run = 0.0
        self._have_last = True
        self._t_last = t
        np.copyto(self._omega_last, est.omega_BN_B)
        np.copyto(self._sigma_last, est.sigma_BN)
        return True

    def counters(self) -> dict:
        return {"implausible_rate": int(self.implausible_rate),
                "implausible_attitude": int(self.implausible_attitude)}

    def enter_safe(self) -> None:
        self.ctl.skip()
        self.out.u_Nm.fill(0.0)


def build(cfg, ports, ctx) -> ControllerTask:
    c = cfg.controller
    params = ICLParams.from_config(c)
    log = getattr(ctx, "log", None) if ctx is not None else None
    task = ControllerTask(ICLController(params, dt_s=cfg.scheduler.control_period_s), ports,
                          a_max_rad_s2=max_body_acceleration_rad_s2(c), margin=c.plausibility_margin,
                          rate_floor_rad_s=c.plausibility_rate_floor_rad_s,
                          attitude_floor_rad=c.plausibility_attitude_floor_rad, log=log)
    if ctx is not None and log is not None and hasattr(ctx, "closers"):
        def report():
            if task.implausible_rate or task.implausible_attitude:
                log.warning("controller_counters", **task.counters())
        ctx.closers.append(report)
    return task
