"""The flight's own reference-vector models: the geomagnetic field and the sun direction in the
inertial frame N, from the position and time the GPS receiver gives (the SENSORS message).

Written for the flight computer, as simple as a real one's, and independent of the ground's
truth models (ground/environment.py): no code is shared; the two are compared in
tests/tasks/test_attitude.py and in docs/attitude-on-board.md.

Field: a tilted dipole from the flight's own coefficient table (the degree-1 Gauss
coefficients of IGRF-13, epoch 2020: g10, g11, h11 in nT, reference radius 6371.2 km). The
position is turned into the Earth-fixed frame by the Earth rotation angle
theta(t) = ``gmst0_rad`` + OMEGA_E t (t: GPS time since the epoch of ``gmst0_rad``), the field
evaluated there in spherical form (radial and colatitude components about the dipole axis),
and turned back into N. What it leaves out (degree >= 2 of IGRF, about 10 % of the field in
LEO; external fields; precession) a real flight computer's dipole leaves out too; against
the ground's truth (the same degree-1 field) the difference is rounding (docs).

Sun: the direction uploaded with the epoch (``sun_direction_N`` at t = 0), turned about the
ecliptic pole by the sun's motion in ecliptic longitude from the Astronomical Almanac's
low-precision formula (mean longitude and mean anomaly linear in time, the equation of centre
to second order; about 0.01 deg over 1950-2050), between the epoch's Julian date and the
current one. ``sun_motion`` False holds the uploaded direction (what the ground's truth model,
an inertially fixed sun, does). Eclipse is the sun sensor's business (it flags its sample
invalid), not the model's.
"""
from __future__ import annotations

import math

from flightsw.kernels import kernel

# the flight's degree-1 geomagnetic coefficients (IGRF-13, 2020.0), nT, and reference radius, m
DIPOLE_G10_NT = -29404.8
DIPOLE_G11_NT = -1450.9
DIPOLE_H11_NT = 4652.5
DIPOLE_RADIUS_M = 6371200.0
EARTH_RATE_RAD_S = 7.292115e-5          # IERS nominal mean angular velocity of the Earth
OBLIQUITY_J2000_RAD = math.radians(23.439)
DAY_S = 86400.0


@kernel
def dipole_field_N_into(t_s, r_N, gmst0_rad, out):
    """out = the dipole field at the inertial position r_N (m) and GPS time t_s (nT, in N).
    Returns |out| (0 for r_N = 0: out untouched)."""
    rn = math.sqrt(r_N[0] * r_N[0] + r_N[1] * r_N[1] + r_N[2] * r_N[2])
    if rn <= 0.0:
        return 0.0
    th = gmst0_rad + EARTH_RATE_RAD_S * t_s
    c = math.cos(th)
    s = math.sin(th)
    # Earth-fixed unit position
    x = (c * r_N[0] + s * r_N[1]) / rn
    y = (-s * r_N[0] + c * r_N[1]) / rn
    z = r_N[2] / rn
    # dipole axis (Earth-fixed, unit) and strength B0 (nT at the reference radius)
    mx = DIPOLE_G11_NT
    my = DIPOLE_H11_NT
    mz = DIPOLE_G10_NT
    b0 = math.sqrt(mx * mx + my * my + mz * mz)
    mx /= b0
    my /= b0
    mz /= b0
    # colatitude about the axis: cos = m . r_hat; B_r = 2 B cos, B_theta = B sin (along e_theta)
    k = b0 * (DIPOLE_RADIUS_M / rn) ** 3
    cm = mx * x + my * y + mz * z
    br = 2.0 * k * cm                        # radial component (outward)
    # e_theta = (cos * r_hat - m) / sin: B_theta e_theta = k (cos r_hat - m)
    ex = k * (cm * x - mx)
    ey = k * (cm * y - my)
    ez = k * (cm * z - mz)
    bx = br * x + ex
    by = br * y + ey
    bz = br * z + ez
    # back to N
    out[0] = c * bx - s * by
    out[1] = s * bx + c * by
    out[2] = bz
    return math.sqrt(bx * bx + by * by + bz * bz)


@kernel(inline="always")
def _sun_ecliptic_longitude(jd):
    """The sun's apparent ecliptic longitude (rad), Astronomical Almanac low-precision formula."""
    n = jd - 2451545.0
    L = math.radians((280.460 + 0.9856474 * n) % 360.0)
    g = math.radians((357.528 + 0.9856003 * n) % 360.0)
    return L + math.radians(1.915) * math.sin(g) + math.radians(0.020) * math.sin(2.0 * g)


@kernel
def sun_direction_N_into(t_s, sun0_N, epoch_jd, motion, out):
    """out = the unit sun direction in N at GPS time t_s: sun0_N (at t = 0) turned about the
    ecliptic pole by the almanac's change of ecliptic longitude since epoch_jd (motion False:
    sun0_N itself, normalised)."""
    n0 = math.sqrt(sun0_N[0] * sun0_N[0] + sun0_N[1] * sun0_N[1] + sun0_N[2] * sun0_N[2])
    x = sun0_N[0] / n0
    y = sun0_N[1] / n0
    z = sun0_N[2] / n0
    if motion:
        d = (_sun_ecliptic_longitude(epoch_jd + t_s / DAY_S) - _sun_ecliptic_longitude(epoch_jd))
        # into the ecliptic frame (about x by the obliquity), turn about its z by d, and back
        ce = math.cos(OBLIQUITY_J2000_RAD)
        se = math.sin(OBLIQUITY_J2000_RAD)
        ye = ce * y + se * z
        ze = -se * y + ce * z
        cd = math.cos(d)
        sd = math.sin(d)
        xr = cd * x - sd * ye
        yr = sd * x + cd * ye
        x = xr
        y = ce * yr - se * ze
        z = se * yr + ce * ze
    out[0] = x
    out[1] = y
    out[2] = z
