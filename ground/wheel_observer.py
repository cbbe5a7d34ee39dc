"""Wheel observer for HIL-b (docs/design.md §8): per wheel a Kalman filter whose Ω and Ω̇ are
consistent with what the drive reports, for the ground's equations of motion.

Model (per wheel, continuous time, state x = [Ω, d, y])::

    J Ω̇ = K_t i − T_c sign(Ω) − b Ω + d        (d: torque disturbance, a random walk)
    ḋ   = w_d
    ẏ   = (Ω − y) / τ_f                          (the drive's reported-speed filter, 0x30D3:01)

Measurement: the reported speed y, sampled at the SYNC ``measurement_age_s`` before the
telemetry that carries it (the wheel task drains the TxPDOs of the previous SYNC). Inputs:
the **measured current** (0x30D1:01; it already contains the deadband and the current limit)
drives the time update over the past interval; the **commanded current** through the
identified deadband (current mode), or the commanded speed through the drive's first-order
velocity loop τ_v (velocity mode), predicts Ω̇ over the interval to come, which is what the
ground's equations of motion integrate. A torque-constant loss, a drag or a lowered current
limit shows up in d (or directly in the measured current), so the EoMs see the torque the
wheel really delivered, not the one commanded.

Discretisation: exact for the linear part (the matrix exponential of [[A, B], [0, 0]], Van
Loan), the Coulomb term as an input at the current estimate's sign, process noise Q·h.

Parameters come from the wheel model file ``groundsim identify`` writes (:mod:`ground.identify.model`:
inertia, K_t, τ_v and the effects coulomb_friction, viscous_friction, current_deadband,
speed_filter, torque_scale; per wheel when an effect names a wheel), see :func:`params_from_model`.
Without a file, :data:`DEFAULTS` (documented there) and the flight config's J and K_t.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

# Defaults without a wheel model file (the EC 60 flat + EPOS4 as documented, not identified):
DEFAULTS = dict(
    coulomb_friction_Nm=0.0,              # unknown without identification: d absorbs it
    viscous_friction_Nm_s_per_rad=0.0,
    current_deadband_A=0.3,               # the seed paper's ~300 mA
    speed_filter_time_constant_s=1.0 / (2.0 * math.pi * 5.0),   # 0x30D3:01, 5 Hz (EPOS4 firmware spec)
    velocity_loop_time_constant_s=0.05,
    torque_scale=1.0,
    speed_noise_std_rad_s=0.35,           # reported speed noise (faithful chain at 100 rad/s: 0.34)
    torque_noise_Nm=2e-4,                 # unmodelled torque (white, per sqrt(s) as std density)
    disturbance_walk_Nm_per_sqrt_s=2e-3,  # how fast d may change
)


@dataclass(frozen=True)
class ObserverParams:
    inertia_kg_m2: float
    torque_constant_Nm_per_A: float
    coulomb_friction_Nm: float = DEFAULTS["coulomb_friction_Nm"]
    viscous_friction_Nm_s_per_rad: float = DEFAULTS["viscous_friction_Nm_s_per_rad"]
    current_deadband_A: float = DEFAULTS["current_deadband_A"]
    speed_filter_time_constant_s: float = DEFAULTS["speed_filter_time_constant_s"]
    velocity_loop_time_constant_s: float = DEFAULTS["velocity_loop_time_constant_s"]
    torque_scale: float = DEFAULTS["torque_scale"]
    speed_noise_std_rad_s: float = DEFAULTS["speed_noise_std_rad_s"]
    torque_noise_Nm: float = DEFAULTS["torque_noise_Nm"]
    disturbance_walk_Nm_per_sqrt_s: float = DEFAULTS["disturbance_walk_Nm_per_sqrt_s"]


_EFFECT_FIELDS = {
    ("coulomb_friction", "torque_Nm"): "coulomb_friction_Nm",
    ("viscous_friction", "coefficient_Nm_s_per_rad"): "viscous_friction_Nm_s_per_rad",
    ("current_deadband", "width_A"): "current_deadband_A",
    ("speed_filter", "time_constant_s"): "speed_filter_time_constant_s",
    ("torque_scale", "scale"): "torque_scale",
}


def params_from_model(path, n_wheels: int) -> list[ObserverParams]:
    """One ObserverParams per wheel from a wheel-level model file (``groundsim identify`` output).

    Effects without a wheel apply to all wheels, effects with one to that wheel. Effects the
    observer has no use for (transport_delay: below the SYNC period; speed_quantization) are
    ignored. Raises ConfigError (file, key, line) for a bad file."""
    from flightsw.configschema import ConfigError
    from ground.identify.model import load_model
    m = load_model(path, n_wheels)
    if m.level != "wheel":
        raise ConfigError(str(path), "wheel", "a wheel-level model file is needed (wheel: ...)")
    w = m.config
    base = ObserverParams(w.inertia_kg_m2, w.torque_constant_Nm_per_A,
                          velocity_loop_time_constant_s=w.velocity_loop_time_constant_s,
                          coulomb_friction_Nm=0.0, current_deadband_A=0.0,
                          speed_filter_time_constant_s=0.0)
    out = [base] * n_wheels
    for e in sorted(w.effects, key=lambda e: e.wheel is not None):   # wheel-specific last
        for k, v in e.parameters.items():
            f = _EFFECT_FIELDS.get((e.name, k))
            if f is None:
                continue
            for i in range(n_wheels):
                if e.wheel is None or e.wheel == i + 1:
                    out[i] = replace(out[i], **{f: float(v)})
    return out


def _expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential (scaling and squaring of a Taylor series; small matrices)."""
    nrm = float(np.max(np.sum(np.abs(M), axis=1)))
    s = max(0, int(math.ceil(math.log2(nrm))) + 1) if nrm > 0.5 else 0
    A = M / (2.0 ** s)
    E = np.eye(M.shape[0])
    T = np.eye(M.shape[0])
    for k in range(1, 20):
        T = T @ A / k
        E = E + T
    for _ in range(s):
        E = E @ E
    return E


class WheelObserver:
    """N wheel observers stepped once per control period (see the module docstring).

    ``update(t, y_meas, i_meas, cmd)`` with the telemetry of t: the reported speeds, the
    measured currents, and the command sent at t (current in A, or speed in rad/s in
    velocity mode); afterwards ``omega_rad_s`` is Ω̂(t) and ``domega_rad_s2`` the predicted
    mean Ω̇ over [t, t + dt)."""

    def __init__(self, params: list[ObserverParams], dt_s: float, measurement_age_s: float,
                 mode: str = "current", current_limit_A: float = 5.0):
        if mode not in ("current", "velocity"):
            raise ValueError(f"mode: current or velocity, got {mode!r}")
        if not 0.0 <= measurement_age_s < dt_s:
            raise ValueError("measurement_age_s must be in [0, dt_s)")
        self.n = n = len(params)
        self.params = params
        self.dt = dt_s
        self.age = measurement_age_s
        self.mode = mode
        self.ilim = current_limit_A
        g = lambda f: np.array([getattr(p, f) for p in params], float)   # noqa: E731
        self.J = g("inertia_kg_m2")
        self.kt = g("torque_constant_Nm_per_A") * g("torque_scale")
        self.tc = g("coulomb_friction_Nm")
        self.b = g("viscous_friction_Nm_s_per_rad")
        self.db = g("current_deadband_A")
        self.tau_v = g("velocity_loop_time_constant_s")
        self.R = g("speed_noise_std_rad_s") ** 2
        # transition matrices for the two sub-intervals of a period: age, dt - age
        self._h = (measurement_age_s, dt_s - measurement_age_s)
        self._phi = [np.zeros((n, 3, 3)) for _ in range(2)]
        self._gam = [np.zeros((n, 3)) for _ in range(2)]
        self._Q = [np.zeros((n, 3, 3)) for _ in range(2)]
        for i, p in enumerate(params):
            tf = max(p.speed_filter_time_constant_s, 1e-6)
            A = np.array([[-p.viscous_friction_Nm_s_per_rad / p.inertia_kg_m2, 1.0 / p.inertia_kg_m2, 0.0],
                          [0.0, 0.0, 0.0],
                          [1.0 / tf, 0.0, -1.0 / tf]])
            B = np.array([1.0 / p.inertia_kg_m2, 0.0, 0.0])      # input: torque (N·m)
            Qc = np.diag([(p.torque_noise_Nm / p.inertia_kg_m2) ** 2, p.disturbance_walk_Nm_per_sqrt_s ** 2, 0.0])
            for j, h in enumerate(self._h):
                M = np.zeros((4, 4))
                M[:3, :3] = A
                M[:3, 3] = B
                E = _expm(M * h)
                self._phi[j][i] = E[:3, :3]
                self._gam[j][i] = E[:3, 3]
                self._Q[j][i] = E[:3, :3] @ Qc @ E[:3, :3].T * h + 1e-12 * np.eye(3)
        self.x = np.zeros((n, 3))
        self.P = np.zeros((n, 3, 3))
        self.omega_rad_s = np.zeros(n)
        self.domega_rad_s2 = np.zeros(n)
        self.disturbance_Nm = self.x[:, 1]
        self._i_prev = np.zeros(n)
        self._started = False

    def _torque(self, i_A, omega):
        """The input torque of the linear model (the viscous part is in its A matrix)."""
        return self.kt * i_A - self.tc * np.sign(omega)

    def _propagate(self, j, i_A):
        u = self._torque(i_A, self.x[:, 0])
        self.x[:] = np.einsum("nij,nj->ni", self._phi[j], self.x) + self._gam[j] * u[:, None]
        self.P[:] = np.einsum("nij,njk,nlk->nil", self._phi[j], self.P, self._phi[j]) + self._Q[j]

    def deadband(self, i_cmd):
        """The drive's deadband as identified: what a commanded current makes in the motor."""
        c = np.clip(i_cmd, -self.ilim, self.ilim)
        return np.sign(c) * np.maximum(np.abs(c) - self.db, 0.0)

    def update(self, t_s: float, y_meas, i_meas, cmd) -> None:
        y = np.asarray(y_meas, float)
        im = np.asarray(i_meas, float)
        if not self._started:
            self._started = True
            self.x[:, 0] = y
            self.x[:, 1] = 0.0
            self.x[:, 2] = y
            self.P[:] = np.diag([1.0, 1e-6, 0.25])[None]
            self._i_prev[:] = im
        else:
            # [tau_{k-1}, t_{k-1}): the current then measured; [t_{k-1}, tau_k): the current now measured
            self._propagate(0, self._i_prev)
            self._propagate(1, im)
            # measurement update, H = [0, 0, 1]
            S = self.P[:, 2, 2] + self.R
            K = self.P[:, :, 2] / S[:, None]
            innov = y - self.x[:, 2]
            self.x += K * innov[:, None]
            self.P -= K[:, :, None] * self.P[:, 2, None, :]
            self._i_prev[:] = im
        # Ω at t (the measurement is `age` old; the current then measured is still applied)
        om = (np.einsum("nj,nj->n", self._phi[0][:, 0, :], self.x)
              + self._gam[0][:, 0] * self._torque(im, self.x[:, 0]))
        self.omega_rad_s[:] = om
        c = np.asarray(cmd, float)
        if self.mode == "current":
            tq = self.kt * self.deadband(c) - self.tc * np.sign(om) - self.b * om + self.x[:, 1]
            self.domega_rad_s2[:] = tq / self.J
        else:
            a = 1.0 - np.exp(-self.dt / self.tau_v)
            self.domega_rad_s2[:] = (c - om) * a / self.dt
