"""Command conversion: torque_applied (the paper's u, torque of each wheel on the body) ->
drive commands (docs/design.md §2).

- velocity mode (what the paper settled on): tau = sat(u, max_torque); with u = -J_RW Omega_dot,
  Omega_dot_cmd = -tau / J_RW; forward Euler Omega_cmd += dt Omega_dot_cmd; |Omega_cmd| <=
  max_speed. Omega_cmd starts at the bias speeds (ControllerConfig.bias_speeds_rad_s).
- current mode: the motor torque on the wheel is -tau (reaction of u), so
  I = -tau / K_t (K_t in N m/A), plus the optional deadband compensation sign(I) * width when
  I != 0 (``deadband_inverse: sign``, the seed's law), then |I| <= max_current_A.
  ``deadband_inverse: model`` inverts the identified drive model instead: the motor
  current that gives J Omega_dot = -tau against the friction at the measured speed,
  I_m = (-tau + T_c sign(Omega) + b Omega) / K_t, then the inverse of the deadband
  dz(I) = sign(I) max(|I| - w, 0), made continuous: I = I_m + sign(I_m) w for |I_m| >= eps,
  I = I_m (w + eps) / eps inside (eps = deadband_smoothing_A). At rest (|Omega| below
  REST_SPEED_RAD_S) the Coulomb term takes the sign of -tau, so a stuck wheel breaks away. The seed's sign law jumps by
  2 w whenever a small command changes sign; this one does not, and it holds the wheel's speed
  against friction, which a velocity loop does in velocity mode.
DriveCommandPayload.torque_Nm carries the motor torque on the wheel (-tau) in both modes, so that
current_A = torque_Nm / K_t before the deadband term. A wheel whose TorquePayload.enabled is
False gets enabled False, zero current, and its velocity command is held (not integrated).
J_RW, K_t and the limits come from cfg.wheels (the drive side), dt from the control period
(``cfg.scheduler.control_period_s``).

A wheel the wheel task reports unavailable (``WheelStatePayload.available`` False: node lost,
faulted, not yet heard from) has its command zeroed: it is converted as if u were 0 (velocity
command held, zero current), while ``enabled`` is left to the fault path, so the drive is
commanded normally again as soon as it is back. The controller is not told: its ICL sees the
commanded u produce nothing and drives that wheel's health estimate towards 0. Availability
comes through ``ports.wheel_state`` (wheels -> command_conversion in the topology's port map);
the EPOS4 driver's own supervision, which puts no set-point on the bus for a node it sees lost
or faulted in that same cycle, is inside the wheel task and no second source of it.
"""
from __future__ import annotations

import numpy as np
from flightsw.kernels import kernel

from flightsw.ports import DriveCommandPayload

# model inverse: below this measured speed the wheel counts as at rest, and the Coulomb term
# takes the sign of the demanded motor torque (breakaway); the Hall edge speed is stale there
# anyway (EC 60 flat: an edge every 0.3 s at 0.5 rad/s)
REST_SPEED_RAD_S = 0.5


@kernel
def convert_kernel(u, en, par, vel, cur, tq, en_out, speed):
    """par: [mode(0 vel, 1 cur), dt, J_rw, K_t, umax, wmax, imax, deadband_A, inverse(0 sign,
    1 model), smoothing_A, coulomb_Nm, viscous_Nm_s_per_rad]; speed: measured wheel speeds."""
    mode = par[0]
    dt = par[1]
    jrw = par[2]
    kt = par[3]
    umax = par[4]
    wmax = par[5]
    imax = par[6]
    db = par[7]
    for i in range(u.shape[0]):
        tau = u[i]
        if tau > umax:
            tau = umax
        elif tau < -umax:
            tau = -umax
        en_out[i] = en[i]
        if not en[i]:
            tau = 0.0
        tq[i] = -tau
        if mode == 0.0:
            if en[i]:
                w = vel[i] - dt * tau / jrw
                if w > wmax:
                    w = wmax
                elif w < -wmax:
                    w = -wmax
                vel[i] = w
            cur[i] = 0.0
        elif par[8] != 0.0:
            c = 0.0
            if en[i]:
                om = speed[i]
                if om > REST_SPEED_RAD_S:
                    sg = 1.0
                elif om < -REST_SPEED_RAD_S:
                    sg = -1.0
                else:                 # at rest: break away in the direction of the demanded torque
                    sg = 1.0 if -tau > 0.0 else (-1.0 if -tau < 0.0 else 0.0)
                c = (-tau + par[10] * sg + par[11] * om) / kt
                eps = par[9]
                if c >= eps:
                    c += db
                elif c <= -eps:
                    c -= db
                else:
                    c *= (db + eps) / eps
            if c > imax:
                c = imax
            elif c < -imax:
                c = -imax
            cur[i] = c
        else:
            c = -tau / kt
            if c > 0.0:
                c += db
            elif c < 0.0:
                c -= db
            if c > imax:
                c = imax
            elif c < -imax:
                c = -imax
            cur[i] = c


class CommandConverter:
    """The pure law; ``velocity_rad_s`` is its integrator state (starts at the bias speeds)."""

    def __init__(self, mode: str, dt_s: float, wheel_inertia_kg_m2: float,
                 torque_constant_Nm_per_A: float, max_torque_Nm: float, max_speed_rad_s: float,
                 max_current_A: float, deadband_compensation_A: float = 0.0, bias_speeds_rad_s=None,
                 n: int = 4, deadband_inverse: str = "sign", deadband_smoothing_A: float = 0.001,
                 coulomb_friction_Nm: float = 0.0, viscous_friction_Nm_s_per_rad: float = 0.0):
        if mode not in ("velocity", "current"):
            raise ValueError(f"mode: must be 'velocity' or 'current', got {mode!r}")
        self.mode = mode
        self.par = np.array([0.0 if mode == "velocity" else 1.0, dt_s, wheel_inertia_kg_m2,
                             torque_constant_Nm_per_A, max_torque_Nm, max_speed_rad_s,
                             max_current_A, deadband_compensation_A,
                             1.0 if deadband_inverse == "model" else 0.0, deadband_smoothing_A,
                             coulomb_friction_Nm, viscous_friction_Nm_s_per_rad])
        if deadband_inverse not in ("sign", "model"):
            raise ValueError(f"deadband_inverse: must be 'sign' or 'model', got {deadband_inverse!r}")
        self.bias = np.zeros(n) if bias_speeds_rad_s is None else np.array(bias_speeds_rad_s, float)
        self.n = self.bias.size
        self.velocity_rad_s = np.clip(self.bias, -max_speed_rad_s, max_speed_rad_s)
        self.current_A = np.zeros(self.n)
        self.torque_Nm = np.zeros(self.n)
        self.enabled = np.ones(self.n, dtype=np.bool_)
        self._no_speed = np.zeros(self.n)

    def reset(self, speeds_rad_s=None) -> None:
        src = self.bias if speeds_rad_s is None else np.asarray(speeds_rad_s, float)
        self.velocity_rad_s[:] = np.clip(src, -self.par[5], self.par[5])

    def apply(self, u_Nm, enabled, speed_rad_s=None) -> None:
        """speed_rad_s: the measured wheel speeds (the model inverse's friction); None: 0."""
        convert_kernel(u_Nm, enabled, self.par, self.velocity_rad_s, self.current_A,
                       self.torque_Nm, self.enabled, self._no_speed if speed_rad_s is None else speed_rad_s)


class CommandConversionTask:
    name = "command_conversion"

    def __init__(self, law: CommandConverter, ports):
        self.law = law
        self.inp = ports.torque_applied
        self.out = ports.drive_cmd
        ws = ports.wheel_state                    # declared in topology.PORT_MAP
        self._available = ws.available
        self._speed = ws.speed_rad_s
        self._u = np.zeros(law.n)          # u with unavailable wheels zeroed
        self._avail_f = np.ones(law.n)     # the mask as float64 (a bool x float ufunc would buffer-cast)
        self.out.mode = (DriveCommandPayload.MODE_VELOCITY if law.mode == "velocity"
                         else DriveCommandPayload.MODE_CURRENT)

    def step(self, t_s: float) -> None:
        law, o = self.law, self.out
        np.copyto(self._avail_f, self._available)
        np.multiply(self.inp.u_Nm, self._avail_f, out=self._u)
        law.apply(self._u, self.inp.enabled, self._speed)
        np.multiply(law.current_A, self._avail_f, out=law.current_A)     # unavailable: zero current
        np.copyto(o.velocity_rad_s, law.velocity_rad_s)
        np.copyto(o.current_A, law.current_A)
        np.copyto(o.torque_Nm, law.torque_Nm)
        np.copyto(o.enabled, law.enabled)
        o.t_sample_s = self.inp.t_sample_s
        o.t_publish_s = t_s


def build(cfg, ports, ctx) -> CommandConversionTask:
    w = cfg.wheels
    law = CommandConverter(cfg.command.mode, cfg.scheduler.control_period_s,
                           w.rotor_inertia_kg_m2, w.torque_constant_Nm_per_A, w.max_torque_Nm,
                           w.max_speed_rad_s, w.max_current_A, cfg.command.deadband_compensation_A,
                           cfg.controller.bias_speeds_rad_s,
                           deadband_inverse=cfg.command.deadband_inverse,
                           deadband_smoothing_A=cfg.command.deadband_smoothing_A,
                           coulomb_friction_Nm=cfg.command.coulomb_friction_Nm,
                           viscous_friction_Nm_s_per_rad=cfg.command.viscous_friction_Nm_s_per_rad)
    return CommandConversionTask(law, ports)
