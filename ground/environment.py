"""Environment models for the sensors: tilted-dipole geomagnetic field, fixed sun direction.

Magnetic field (docs/design.md §5): the n = 1 terms of IGRF-13 for epoch 2020,
g10 = -29404.8, g11 = -1450.9, h11 = 4652.5 nT. The degree-1 potential
V = a (a/r)^2 [g10 cos(theta) + (g11 cos(phi) + h11 sin(phi)) sin(theta)] equals
a^3 (m . r) / r^3 with the Earth-fixed vector m = (g11, h11, g10), so

    B(r) = -grad V = (a / |r|)^3 [3 (m . r_hat) r_hat - m]      (nT, Earth-fixed frame)

with a = 6371.2 km, the IGRF reference radius. |B| = |m| (a/r)^3 sqrt(1 + 3 cos^2 xi), xi the
angle between r_hat and m: 2 |m| (a/r)^3 at the magnetic poles, |m| (a/r)^3 on the magnetic
equator. The Earth-fixed frame turns about z at OMEGA_EARTH_RAD_S from the Greenwich angle
``gmst0_rad`` at t = 0 (a simple sidereal rotation, no precession / nutation).

Sun: an inertially fixed unit vector (over 4000 s the true direction moves by < 0.05 deg),
with an optional cylindrical Earth shadow for the sun sensor.

Units: SI for positions (m) and time (s); the field is in nT (as the sensors report it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flightsw.configschema import rng

G10_NT = -29404.8
G11_NT = -1450.9
H11_NT = 4652.5
R_REF_M = 6371.2e3            # IGRF reference radius
R_EARTH_M = 6378.137e3        # equatorial radius (shadow model)
OMEGA_EARTH_RAD_S = 7.2921159e-5


@dataclass(frozen=True)
class EnvironmentConfig:
    """Ground: environment models (magnetic field, sun)."""
    gmst0_rad: float = 0.0
    sun_direction_N: tuple[float, float, float] = field(default=(0.6, 0.7, 0.387298334620742),
                                                        metadata=rng(unit_norm=True))
    eclipse: bool = True


def dipole_moment_E() -> np.ndarray:
    """The dipole vector m = (g11, h11, g10) in the Earth-fixed frame, nT."""
    return np.array([G11_NT, H11_NT, G10_NT])


def dipole_field(r: np.ndarray, m: np.ndarray | None = None) -> np.ndarray:
    """B = (a/|r|)^3 [3 (m . r_hat) r_hat - m], r and the result in the same frame (nT)."""
    m = dipole_moment_E() if m is None else m
    r = np.asarray(r, dtype=float)
    rn = np.linalg.norm(r)
    rh = r / rn
    return (R_REF_M / rn) ** 3 * (3.0 * np.dot(m, rh) * rh - m)


class Environment:
    """Field and sun direction in the inertial frame N at time t."""

    def __init__(self, cfg: EnvironmentConfig = EnvironmentConfig()):
        self.cfg = cfg
        self.m_E = dipole_moment_E()
        s = np.asarray(cfg.sun_direction_N, dtype=float)
        self.sun_N = s / np.linalg.norm(s)

    def earth_angle(self, t_s: float) -> float:
        return self.cfg.gmst0_rad + OMEGA_EARTH_RAD_S * t_s

    def dipole_N(self, t_s: float) -> np.ndarray:
        """The dipole vector rotated into N at time t."""
        th = self.earth_angle(t_s)
        c, s = math.cos(th), math.sin(th)
        m = self.m_E
        return np.array([c * m[0] - s * m[1], s * m[0] + c * m[1], m[2]])

    def magnetic_field_N(self, t_s: float, r_N: np.ndarray) -> np.ndarray:
        """Geomagnetic field at position r_N (m, inertial) and time t, in N, nT."""
        return dipole_field(r_N, self.dipole_N(t_s))

    def sun_visible(self, r_N: np.ndarray) -> bool:
        """False inside the cylindrical Earth shadow (only when eclipse is enabled)."""
        if not self.cfg.eclipse:
            return True
        along = float(np.dot(r_N, self.sun_N))
        if along >= 0.0:
            return True
        perp = np.asarray(r_N) - along * self.sun_N
        return float(np.linalg.norm(perp)) > R_EARTH_M
