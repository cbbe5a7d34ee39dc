"""Attitude sensors at the paper's rates: gyro 10 Hz, magnetometer 2 Hz, sun sensor 2 Hz.

Gyro (Farrenkopf model, docs/design.md §5): omega_meas = omega + b + eta_v, b_dot = eta_u, with
angle random walk ``gyro_arw`` = sigma_v (rad/s^0.5) and rate random walk ``gyro_rrw`` = sigma_u
(rad/s^1.5). Sampled every dt = 1/rate: b_{k+1} = b_k + sigma_u sqrt(dt) n_k and the reading
omega_k + b_k + (sigma_v / sqrt(dt)) m_k (white noise of the rate averaged over dt; the
attitude error it causes over dt has variance sigma_v^2 dt, the MEKF's process noise).
The initial bias is drawn per axis from N(0, gyro_bias0_sigma^2).

Magnetometer: B_B = C_BN B_N + n, n ~ N(0, mag_noise_nT^2 I) (nT).
Sun sensor: s_B = unit(C_BN s_N + n), n ~ N(0, sun_noise_rad^2 I): about sun_noise_rad of
angle error about each axis perpendicular to the line of sight; no reading in eclipse.

All noise comes from one ``numpy.random.Generator`` seeded from ``seed``: a run is repeatable.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flightsw.configschema import rng
from ground.environment import Environment


@dataclass(frozen=True)
class SensorConfig:
    """Ground: sensor models (rates in Hz, noise in the units named)."""
    gyro_rate_hz: float = field(default=10.0, metadata=rng(gt=0))
    gyro_arw: float = field(default=1e-5, metadata=rng(ge=0))          # rad / s^0.5
    gyro_rrw: float = field(default=1e-7, metadata=rng(ge=0))          # rad / s^1.5
    gyro_bias0_sigma_rad_s: float = field(default=1e-3, metadata=rng(ge=0))
    mag_rate_hz: float = field(default=2.0, metadata=rng(gt=0))
    mag_noise_nT: float = field(default=20.0, metadata=rng(ge=0))
    sun_rate_hz: float = field(default=2.0, metadata=rng(gt=0))
    sun_noise_rad: float = field(default=math.radians(0.1), metadata=rng(ge=0))
    seed: int = 0


class Gyro:
    def __init__(self, cfg: SensorConfig, rng_: np.random.Generator):
        self.cfg = cfg
        self.rng = rng_
        self.dt_s = 1.0 / cfg.gyro_rate_hz
        self.bias_rad_s = rng_.normal(0.0, cfg.gyro_bias0_sigma_rad_s, 3)
        self.sigma_white = cfg.gyro_arw / math.sqrt(self.dt_s)
        self.sigma_step = cfg.gyro_rrw * math.sqrt(self.dt_s)

    def measure(self, omega_BN_B: np.ndarray) -> np.ndarray:
        """One reading (call once per gyro period); the bias then takes its random-walk step."""
        z = omega_BN_B + self.bias_rad_s + self.rng.normal(0.0, 1.0, 3) * self.sigma_white
        self.bias_rad_s = self.bias_rad_s + self.rng.normal(0.0, 1.0, 3) * self.sigma_step
        return z


class Magnetometer:
    def __init__(self, cfg: SensorConfig, env: Environment, rng_: np.random.Generator):
        self.cfg, self.env, self.rng = cfg, env, rng_
        self.dt_s = 1.0 / cfg.mag_rate_hz

    def measure(self, t_s: float, C_BN: np.ndarray, r_N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(field measured in B, model field in N), both nT."""
        B_N = self.env.magnetic_field_N(t_s, r_N)
        return C_BN @ B_N + self.rng.normal(0.0, self.cfg.mag_noise_nT, 3), B_N


class SunSensor:
    def __init__(self, cfg: SensorConfig, env: Environment, rng_: np.random.Generator):
        self.cfg, self.env, self.rng = cfg, env, rng_
        self.dt_s = 1.0 / cfg.sun_rate_hz

    def measure(self, C_BN: np.ndarray, r_N: np.ndarray) -> np.ndarray | None:
        """Unit sun vector in B, or None in eclipse."""
        if not self.env.sun_visible(r_N):
            return None
        s = C_BN @ self.env.sun_N + self.rng.normal(0.0, self.cfg.sun_noise_rad, 3)
        return s / np.linalg.norm(s)


class SensorSuite:
    """The three sensors with their own sample clocks (sample k of a sensor at k / rate)."""

    def __init__(self, cfg: SensorConfig = SensorConfig(), env: Environment | None = None):
        self.cfg = cfg
        self.env = env if env is not None else Environment()
        self.rng = np.random.default_rng(cfg.seed)
        self.gyro = Gyro(cfg, self.rng)
        self.mag = Magnetometer(cfg, self.env, self.rng)
        self.sun = SunSensor(cfg, self.env, self.rng)
        self._next = {"gyro": 0, "mag": 0, "sun": 0}
        self._dt = {"gyro": self.gyro.dt_s, "mag": self.mag.dt_s, "sun": self.sun.dt_s}

    def due(self, name: str, t_s: float) -> bool:
        """True (once) when sensor ``name`` has a sample due at or before t_s (+1 us)."""
        k = self._next[name]
        if k * self._dt[name] <= t_s + 1e-6:
            self._next[name] = k + 1
            return True
        return False
