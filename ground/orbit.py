"""Keplerian orbit from classical elements: r, v in ECI (inertial frame N), SI units.

Elements as the journal gives them: semi-major axis ``a_m``, eccentricity ``e``,
inclination ``i_rad``, argument of perigee ``argp_rad``, right ascension of the ascending
node ``raan_rad``, true anomaly at t = 0 ``nu0_rad``. Two-body motion, no perturbations;
e = 0 is the circular case (mean motion n = sqrt(mu / a^3)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from flightsw.kernels import kernel

from flightsw.configschema import rng

MU_EARTH_M3_S2 = 3.986004418e14


@dataclass(frozen=True)
class OrbitConfig:
    a_m: float = field(default=6878.0e3, metadata=rng(gt=6.4e6))
    e: float = field(default=0.0, metadata=rng(ge=0.0, lt=1.0))
    i_rad: float = 0.8901
    argp_rad: float = 0.5236
    raan_rad: float = 0.3491
    nu0_rad: float = 0.7854
    mu_m3_s2: float = field(default=MU_EARTH_M3_S2, metadata=rng(gt=0))

    def elements(self) -> np.ndarray:
        return np.array([self.a_m, self.e, self.i_rad, self.argp_rad, self.raan_rad,
                         self.nu0_rad, self.mu_m3_s2])

    @property
    def mean_motion_rad_s(self) -> float:
        return math.sqrt(self.mu_m3_s2 / self.a_m ** 3)


@kernel
def orbit_rv(t, el, r_N, v_N):
    """Position and velocity at time t (s) into r_N, v_N. el = OrbitConfig.elements()."""
    a = el[0]; e = el[1]; inc = el[2]; argp = el[3]; raan = el[4]; nu0 = el[5]; mu = el[6]
    n = math.sqrt(mu / (a * a * a))
    E0 = 2.0 * math.atan(math.sqrt((1.0 - e) / (1.0 + e)) * math.tan(0.5 * nu0))
    M = E0 - e * math.sin(E0) + n * t
    E = M
    for _ in range(50):
        dE = (E - e * math.sin(E) - M) / (1.0 - e * math.cos(E))
        E -= dE
        if abs(dE) < 1e-15:
            break
    nu = 2.0 * math.atan2(math.sqrt(1.0 + e) * math.sin(0.5 * E), math.sqrt(1.0 - e) * math.cos(0.5 * E))
    p = a * (1.0 - e * e)
    r = p / (1.0 + e * math.cos(nu))
    xp = r * math.cos(nu); yp = r * math.sin(nu)
    k = math.sqrt(mu / p)
    vxp = -k * math.sin(nu); vyp = k * (e + math.cos(nu))
    cO = math.cos(raan); sO = math.sin(raan)
    cw = math.cos(argp); sw = math.sin(argp)
    ci = math.cos(inc); si = math.sin(inc)
    # columns of the perifocal -> ECI rotation R3(-raan) R1(-i) R3(-argp)
    p0 = cO * cw - sO * sw * ci; p1 = sO * cw + cO * sw * ci; p2 = sw * si
    q0 = -cO * sw - sO * cw * ci; q1 = -sO * sw + cO * cw * ci; q2 = cw * si
    r_N[0] = p0 * xp + q0 * yp; r_N[1] = p1 * xp + q1 * yp; r_N[2] = p2 * xp + q2 * yp
    v_N[0] = p0 * vxp + q0 * vyp; v_N[1] = p1 * vxp + q1 * vyp; v_N[2] = p2 * vxp + q2 * vyp
