"""The ground <-> flight wire format: THE one module both sides import.

Fixed-size, versioned, little-endian UDP datagrams. Every packet::

    offset  type     field
    0       u32      magic 0x4B4C5752 ("RWLK" on the wire)
    4       u16      version (VERSION)
    6       u16      type (TYPE_ESTIMATE ground->flight, TYPE_TELEMETRY flight->ground;
                     TYPE_SENSORS / TYPE_ATTITUDE: the on-board estimator's, at the end)
    8       u32      key id (which pre-shared key made the tag; see flightsw.link.auth)
    12      u32      flags (FLAG_LOCKSTEP, FLAG_SHUTDOWN, FLAG_SAFE_MODE)
    16      u64      sequence number (strictly increasing per sender; starts at the sender's
                     start time in microseconds since the Unix epoch so a restarted sender is
                     not taken for a replay)
    24      f64      timestamp_s: the sender's wall clock (Unix epoch s) when sent; the receiver
                     rejects |now - timestamp_s| > link.max_age_s as stale (hosts must be NTP/
                     chrony synchronised, or max_age_s raised)
    32      ...      payload (below; all f64 8-byte aligned)
    SIZE-32 32 B     HMAC-SHA256 tag over bytes [0, SIZE-32)

ESTIMATE payload (ground -> flight, ESTIMATE_SIZE = 232 bytes in all; VERSION 2)::

    32 f64 t_sim_s; 40 f64[3] omega_BN_B [rad/s]; 64 f64[3] sigma_BN; 88 f64[3] sigma_RN;
    112 f64[3] omega_RN_R [rad/s]; 136 f64[3] domega_RN_R [rad/s^2];
    160 f64[3] r_hat_N (unit position in ECI, or all zero: not sent);
    184 f64 mean_motion_rad_s (0: not sent; the controller's gravity-gradient term uses
    r_hat_N and this); 192 u32 mode; 196 u32 pad

(VERSION 1 was 200 bytes: no r_hat_N / mean_motion_rad_s, mode at 160.)

TELEMETRY payload (flight -> ground, sized for N_MAX = 6 wheels, N carried, rest zero;
TELEMETRY_SIZE = 544 bytes)::

    32 f64 t_sim_s (sim time of the estimate answered); 40 f64 t_flight_s (tick time);
    48 u16 n; 50 u16 available mask (bit i = wheel i); 52 u16 safe_mode; 54 u16 safe_reason;
    56 f64[6] speed_rad_s; 104 f64[6] current_A; 152 f64[6] torque_cmd_Nm;
    200 f64[6] torque_applied_Nm; 248 f64[6] velocity_cmd_rad_s; 296 f64[6] current_cmd_A;
    344 f64[6] theta_hat; 392 f64 lambda_min; 400 f64[3] residual_Nm; 424 f64[3] sigma_BR;
    448 f64 ctrl_exec_last_us; 456 f64 ctrl_exec_max_us; 464 f64 latency_p99_us;
    472 u32 missed_ticks; 476 u32 overruns; 480 u64 estimate_seq (seq of the estimate answered);
    488 u32 safe_entries; 492 u32 rejected_total (link packets rejected so far);
    496 u8[6] wheel_loss_count (per wheel: times it became unavailable, mod 256);
    502 u8[6] wheel_loss_cause (per wheel: the last loss's cause, flightsw.ports.LOSS_CAUSES);
    508 u32 reserved (0)

Two implementations of the same bytes:

- ``struct`` with precompiled formats (``pack_estimate`` / ``unpack_estimate`` /
  ``pack_telemetry`` / ``unpack_telemetry``): used by the ground and by tests; allocation does
  not matter there.
- numba kernels over preallocated uint8/float64 views of one buffer (``check_estimate``,
  ``seal``): used by the flight's hot path; zero heap allocations per packet, including the
  HMAC (:mod:`flightsw.link.sha256`: SHA-256 with the key's pad blocks compressed once at
  key load, so each tag costs ceil((len+9)/64) + 1 compressions and nothing else).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from flightsw.kernels import kernel
from flightsw.nbptr import carray

MAGIC = 0x4B4C5752
VERSION = 2
TYPE_ESTIMATE = 1
TYPE_TELEMETRY = 2

FLAG_LOCKSTEP = 0x1     # ground -> flight: the ground paces the flight clock (lockstep)
FLAG_SHUTDOWN = 0x2     # ground -> flight: request an orderly stop of the service
FLAG_SAFE_MODE = 0x4    # flight -> ground: the flight software is in safe mode

N_MAX = 6
HEADER_SIZE = 32
TAG_SIZE = 32
ESTIMATE_SIZE = 232
TELEMETRY_SIZE = 544
MAX_DATAGRAM = 2048      # receive buffers: anything longer is still a "wrong size"

# Range checks applied to a decoded ESTIMATE (values beyond are "out_of_range").
OMEGA_MAX_RAD_S = 10.0        # body and reference rates
DOMEGA_MAX_RAD_S2 = 1.0       # reference angular acceleration
SIGMA_NORM_MAX = 1.0 + 1e-6   # MRPs are sent in the short set (|sigma| <= 1)
T_SIM_MAX_S = 1e9
MODE_MAX = 255
R_HAT_NORM_TOL = 1e-6         # r_hat_N: | |r_hat|^2 - 1 | <= tol, or exactly all zero
MEAN_MOTION_MAX_RAD_S = 0.1   # 0 <= mean_motion_rad_s <= this (LEO is ~1.1e-3)
EB_MODE = 192                 # byte offset of the ESTIMATE's mode word

# Rejection reasons (index into a counter array). 0 is "accepted".
OK = 0
R_WRONG_SIZE = 1
R_BAD_MAGIC = 2
R_BAD_VERSION = 3
R_BAD_TYPE = 4
R_UNKNOWN_KEY = 5
R_BAD_MAC = 6
R_REPLAY = 7
R_OLD = 8
R_NON_FINITE = 9
R_OUT_OF_RANGE = 10
R_STALE = 11
R_SOURCE = 12
R_OTHER_GROUND = 13     # authenticated and valid, but from a ground other than the one locked onto
R_AHEAD = 14            # sequence number ahead of the receiver's clock (start-time microseconds)
N_REASONS = 15
REASON_NAMES = ("accepted", "wrong_size", "bad_magic", "bad_version", "bad_type", "unknown_key",
                "bad_mac", "replay", "old", "non_finite", "out_of_range", "stale", "source",
                "other_ground", "ahead")

_HEADER_FMT = "<IHHIIQd"
_EST_FMT = struct.Struct(_HEADER_FMT + "d3d3d3d3d3d3ddII")
_TLM_FMT = struct.Struct(_HEADER_FMT + "ddHHHH" + "6d" * 7 + "d3d3dddd" + "IIQII" + "6B6BI")
assert _EST_FMT.size == ESTIMATE_SIZE - TAG_SIZE, _EST_FMT.size
assert _TLM_FMT.size == TELEMETRY_SIZE - TAG_SIZE, _TLM_FMT.size

# float64 indices into a packet viewed as '<f8' (offset / 8)
E_T_SIM = 4
E_OMEGA = 5
E_SIGMA = 8
E_SIGMA_R = 11
E_OMEGA_R = 14
E_DOMEGA_R = 17
E_R_HAT = 20
E_MEAN_MOTION = 23
E_NF64 = 24               # f64 words 4..23 are the float payload
E_N_STAGED = E_NF64 - E_T_SIM    # floats a receiver keeps of an estimate (t_sim .. mean_motion)
T_T_SIM = 4
T_T_FLIGHT = 5
T_SPEED = 7
T_CURRENT = 13
T_TORQUE_CMD = 19
T_TORQUE_APPLIED = 25
T_VEL_CMD = 31
T_CUR_CMD = 37
T_THETA = 43
T_LAMBDA = 49
T_RESIDUAL = 50
T_SIGMA_BR = 53
T_EXEC_LAST = 56
T_EXEC_MAX = 57
T_LAT_P99 = 58
# byte offsets of the integer fields of a TELEMETRY packet
TB_N = 48
TB_AVAIL = 50
TB_SAFE = 52
TB_REASON = 54
TB_MISSED = 472
TB_OVERRUNS = 476
TB_EST_SEQ = 480
TB_SAFE_ENTRIES = 488
TB_REJECTED = 492
TB_LOSS_COUNT = 496       # u8[N_MAX]
TB_LOSS_CAUSE = 502       # u8[N_MAX]


# SHA-256 / HMAC-SHA256 and the MAC scratch: flightsw/link/sha256.py (re-exported here for the
# link's users, which take the wire's names)
from flightsw.link.sha256 import (MAC_BLK, MAC_DIG, MAC_K, MAC_SIZE, MAC_ST, MAC_TAG,  # noqa: E402,F401
                                  MAC_W, MacScratch, hmac_into, hmac_sha256_numba, key_midstates,
                                  mac_views as _mac_views, sha256_into, sha256_midstate)
from flightsw.nbptr import p_f64, p_i64, p_u8  # noqa: E402,F401  (re-exported: udp.py, tasks/link.py)


# ----------------------------------------------------------------------------------------
# little-endian integer access on uint8 buffers (numba)
# ----------------------------------------------------------------------------------------
@kernel(inline="always")
def _rd_u16(b, o):
    return np.int64(b[o]) | (np.int64(b[o + 1]) << 8)


@kernel(inline="always")
def _rd_u32(b, o):
    return np.int64(b[o]) | (np.int64(b[o + 1]) << 8) | (np.int64(b[o + 2]) << 16) | \
        (np.int64(b[o + 3]) << 24)


@kernel(inline="always")
def _rd_u64(b, o):
    # sequence numbers are kept below 2^63 by construction (an int64 holds them)
    return _rd_u32(b, o) | (_rd_u32(b, o + 4) << 32)


@kernel(inline="always")
def _wr_u16(b, o, v):
    b[o] = v & 0xFF
    b[o + 1] = (v >> 8) & 0xFF


@kernel(inline="always")
def _wr_u32(b, o, v):
    for i in range(4):
        b[o + i] = (v >> (8 * i)) & 0xFF


@kernel(inline="always")
def _wr_u64(b, o, v):
    for i in range(8):
        b[o + i] = (v >> (8 * i)) & 0xFF


# ----------------------------------------------------------------------------------------
# flight hot path: validate an ESTIMATE in place, seal (header + tag) an outgoing packet
# ----------------------------------------------------------------------------------------
@kernel
def check_estimate(b, f, n, keys, mid, replay, slots, now_s, max_age_s,
                   st, w, blk, dig, tag, k):
    """Validate the datagram b[0:n] (f: the same bytes as float64) as an ESTIMATE.

    keys: int64[3] = [current key id, previous key id, previous accepted (0/1)].
    mid: int64[2, 16] key midstates (row 0 current, row 1 previous).
    replay: int64[1] highest accepted sequence (-1: none yet); slots: int64[W] the sequence
    accepted in each window slot (seq % W). Replay state changes only for packets that pass
    every other check. Returns OK or a reason code.
    """
    r = check_estimate_body(b, f, n, keys, mid, now_s, max_age_s, st, w, blk, dig, tag, k)
    if r != OK:
        return r
    return check_sequence(_rd_u64(b, 16), replay, slots, now_s, max_age_s)


@kernel
def check_auth(b, n, size, ptype, keys, mid, st, w, blk, dig, tag, k):
    """The checks every uplink packet starts with: size, magic, version, type, key id, MAC
    (constant-time compare). Returns OK or a reason code."""
    if n != size:
        return R_WRONG_SIZE
    if _rd_u32(b, 0) != MAGIC:
        return R_BAD_MAGIC
    if _rd_u16(b, 4) != VERSION:
        return R_BAD_VERSION
    if _rd_u16(b, 6) != ptype:
        return R_BAD_TYPE
    kid = _rd_u32(b, 8)
    if kid == keys[0]:
        slot = 0
    elif keys[2] != 0 and kid == keys[1]:
        slot = 1
    else:
        return R_UNKNOWN_KEY
    hmac_into(mid, slot, b, size - 32, tag, 0, st, w, blk, dig, k)
    diff = 0
    for i in range(32):                       # constant-time compare
        diff |= tag[i] ^ b[size - 32 + i]
    if diff != 0:
        return R_BAD_MAC
    return OK


@kernel
def check_estimate_body(b, f, n, keys, mid, now_s, max_age_s, st, w, blk, dig, tag, k):
    """Every check of :func:`check_estimate` that needs no per-sender state: size, header, key,
    MAC, NaN/Inf, ranges, timestamp age. Returns OK or a reason code."""
    r = check_auth(b, n, 232, TYPE_ESTIMATE, keys, mid, st, w, blk, dig, tag, k)
    if r != OK:
        return r
    ts = f[3]
    for i in range(3, E_NF64):
        if not math.isfinite(f[i]):
            return R_NON_FINITE
    t_sim = f[E_T_SIM]
    if t_sim < 0.0 or t_sim > T_SIM_MAX_S:
        return R_OUT_OF_RANGE
    s1 = 0.0
    for i in range(3):
        if abs(f[E_OMEGA + i]) > OMEGA_MAX_RAD_S:
            return R_OUT_OF_RANGE
        s1 += f[E_SIGMA + i] * f[E_SIGMA + i]
    if s1 > SIGMA_NORM_MAX * SIGMA_NORM_MAX:
        return R_OUT_OF_RANGE
    if not _reference_ok(f, E_SIGMA_R, E_OMEGA_R, E_DOMEGA_R, E_MEAN_MOTION):
        return R_OUT_OF_RANGE
    r2 = 0.0
    for i in range(3):
        r2 += f[E_R_HAT + i] * f[E_R_HAT + i]
    if r2 != 0.0 and abs(r2 - 1.0) > R_HAT_NORM_TOL:
        return R_OUT_OF_RANGE
    if _rd_u32(b, EB_MODE) > MODE_MAX:
        return R_OUT_OF_RANGE
    if abs(now_s - ts) > max_age_s:
        return R_STALE
    if _rd_u64(b, 16) < 0:
        return R_OUT_OF_RANGE
    return OK


@kernel(inline="always")
def _reference_ok(f, o_sigma, o_omega, o_domega, o_mm):
    """The guidance reference an uplink carries (ESTIMATE and SENSORS alike): |sigma_R| within
    SIGMA_NORM_MAX, its rate and acceleration within their bounds, the mean motion in range."""
    s2 = 0.0
    for i in range(3):
        if abs(f[o_omega + i]) > OMEGA_MAX_RAD_S or abs(f[o_domega + i]) > DOMEGA_MAX_RAD_S2:
            return False
        s2 += f[o_sigma + i] * f[o_sigma + i]
    if s2 > SIGMA_NORM_MAX * SIGMA_NORM_MAX:
        return False
    mm = f[o_mm]
    return 0.0 <= mm <= MEAN_MOTION_MAX_RAD_S


@kernel
def check_sequence(seq, replay, slots, now_s, max_age_s):
    """The replay window of one sender: OK (and the window updated), R_AHEAD, R_OLD or R_REPLAY.

    Senders start their sequence at their start time in microseconds and add one per packet,
    so a sequence above the receiver's clock (+ max_age_s, the allowed clock offset) in
    microseconds is no sender's: R_AHEAD, and it does not move the window (one such packet
    would otherwise make every later packet of the real sender "old")."""
    if seq < 0:
        return R_OUT_OF_RANGE
    if float(seq) > (now_s + max_age_s) * 1e6:
        return R_AHEAD
    W = slots.shape[0]
    hi = replay[0]
    if seq > hi:
        replay[0] = seq
        slots[seq % W] = seq
        return OK
    if seq <= hi - W:
        return R_OLD
    if slots[seq % W] == seq:
        return R_REPLAY
    slots[seq % W] = seq
    return OK


@kernel
def seal(b, f, n, ptype, key_id, flags, seq, ts, mid, st, w, blk, dig, k):
    """Write the header of the packet b[0:n] (payload already in place) and its tag."""
    _wr_u32(b, 0, MAGIC)
    _wr_u16(b, 4, VERSION)
    _wr_u16(b, 6, ptype)
    _wr_u32(b, 8, key_id)
    _wr_u32(b, 12, flags)
    _wr_u64(b, 16, seq)
    f[3] = ts
    hmac_into(mid, 0, b, n - 32, b, n - 32, st, w, blk, dig, k)


@kernel
def check_estimate_at(pbuf, n, pkeys, pmid, preplay, pslots, nslots, now_s, max_age_s, pmac):
    """check_estimate on raw addresses (buffer of >= 232 bytes, 8-byte aligned)."""
    b = carray(p_u8(pbuf), 232)
    f = carray(p_f64(pbuf), 29)
    keys = carray(p_i64(pkeys), 3)
    mid = carray(p_i64(pmid), (2, 16))
    replay = carray(p_i64(preplay), 1)
    slots = carray(p_i64(pslots), nslots)
    st, w, blk, dig, tag, k = _mac_views(pmac)
    return check_estimate(b, f, n, keys, mid, replay, slots, now_s, max_age_s, st, w, blk, dig, tag, k)


@kernel
def seal_at(pbuf, n, ptype, key_id, flags, seq, ts, pmid, pmac):
    """seal on raw addresses (buffer of n bytes, 8-byte aligned; midstates row 0 signs)."""
    b = carray(p_u8(pbuf), n)
    f = carray(p_f64(pbuf), n // 8)
    mid = carray(p_i64(pmid), (1, 16))
    st, w, blk, dig, tag, k = _mac_views(pmac)
    seal(b, f, n, ptype, key_id, flags, seq, ts, mid, st, w, blk, dig, k)


@kernel
def put_u16(b, o, v):
    _wr_u16(b, o, v)


@kernel
def put_u32(b, o, v):
    _wr_u32(b, o, v)


@kernel
def put_u64(b, o, v):
    _wr_u64(b, o, v)


@kernel
def get_u32(b, o):
    return _rd_u32(b, o)


@kernel
def get_u64(b, o):
    return _rd_u64(b, o)


# ----------------------------------------------------------------------------------------
# SENSORS (ground -> flight) and ATTITUDE (flight -> ground): the on-board estimator's link
# ----------------------------------------------------------------------------------------
# SENSORS payload (SENSORS_SIZE = 312 bytes in all; the header as above, TYPE_SENSORS), what
# the spacecraft's sensors and GPS receiver gave, at their own rates, and the guidance
# reference the ground uplinks with it (the estimate is the flight's own)::
#
#     32 f64 t_sim_s (the time the packet stands for);
#     40 f64 gyro_t_s; 48 f64[3] gyro_rad_s (body rate as measured, bias and noise included);
#     72 f64 mag_t_s; 80 f64[3] mag_B (unit vector, body frame);
#     104 f64 sun_t_s; 112 f64[3] sun_B (unit vector, body frame);
#     136 f64 gps_t_s (GPS time since the epoch the flight's models are set to);
#     144 f64[3] r_N_m; 168 f64[3] v_N_m_s (ECI);
#     192 f64[3] sigma_RN; 216 f64[3] omega_RN_R; 240 f64[3] domega_RN_R;
#     264 f64 mean_motion_rad_s; 272 u32 valid (SV_* bits); 276 u32 mode
#
# A sensor whose valid bit is clear gave no sample (the sun sensor in eclipse); its time and
# vector are then not range-checked (finite only). Checks (reasons as ESTIMATE's): size,
# header, key, MAC, NaN/Inf, ranges (times in [0, T_SIM_MAX_S], |gyro| <= OMEGA_MAX_RAD_S, unit
# vectors within UNIT_NORM_TOL, GPS radius within [GPS_R_MIN_M, GPS_R_MAX_M] and speed at
# most GPS_V_MAX_M_S, the reference as ESTIMATE's, valid <= SV_ALL, mode <= MODE_MAX),
# timestamp age; then the ground lock and the replay window, shared with ESTIMATE (one
# sequence per sender).
#
# ATTITUDE payload (flight -> ground, ATTITUDE_SIZE = 288 bytes; TYPE_ATTITUDE), sent by
# link_out before each TELEMETRY while the attitude task runs::
#
#     32 f64 t_sim_s (sensor time of the estimate); 40 f64 t_flight_s; 48 f64[3] sigma_BN;
#     72 f64[3] omega_BN_B; 96 f64[3] bias_rad_s; 120 f64[3] att_sigma_rad (sqrt diag P);
#     144 f64 nis_mag; 152 f64 nis_sun; 160 f64 mag_used; 168 f64 mag_rejected;
#     176 f64 sun_used; 184 f64 sun_rejected; 192 f64 gyro_used; 200 f64 gyro_missing_periods;
#     208 f64 starved_entries; 216 f64 diverged_entries; 224 f64 initialisations;
#     232 f64 exec_last_us; 240 f64 exec_max_us (the attitude task's execution time);
#     248 u32 state (AttitudeTelemetryPayload.STATE_*); 252 u32 pad
TYPE_SENSORS = 3
TYPE_ATTITUDE = 4
SENSORS_SIZE = 312
ATTITUDE_SIZE = 288
SV_GYRO = 0x1
SV_MAG = 0x2
SV_SUN = 0x4
SV_GPS = 0x8
SV_ALL = 0xF
UNIT_NORM_TOL = 1e-6          # | |u|^2 - 1 | of a valid unit vector
GPS_R_MIN_M = 6.0e6           # below the Earth's surface (and above GEO) is no orbit of ours
GPS_R_MAX_M = 5.0e7
GPS_V_MAX_M_S = 2.0e4
# float64 indices of a SENSORS packet
S_T_SIM = 4
S_GYRO_T = 5
S_GYRO = 6
S_MAG_T = 9
S_MAG = 10
S_SUN_T = 13
S_SUN = 14
S_GPS_T = 17
S_R = 18
S_V = 21
S_SIGMA_R = 24
S_OMEGA_R = 27
S_DOMEGA_R = 30
S_MEAN_MOTION = 33
S_NF64 = 34               # f64 words 4..33 are the float payload
S_N_STAGED = S_NF64 - S_T_SIM    # floats a receiver keeps of a SENSORS packet
SB_VALID = 272
SB_MODE = 276
# float64 indices of an ATTITUDE packet
A_T_SIM = 4
A_T_FLIGHT = 5
A_SIGMA = 6
A_OMEGA = 9
A_BIAS = 12
A_ATT_SIGMA = 15
A_NIS_MAG = 18
A_COUNTS = 20             # mag_used .. initialisations: 9 floats
A_EXEC_LAST = 29
A_EXEC_MAX = 30
AB_STATE = 248

_SENS_FMT = struct.Struct(_HEADER_FMT + "d" * 30 + "II")
_ATT_FMT = struct.Struct(_HEADER_FMT + "d" * 27 + "II")
assert _SENS_FMT.size == SENSORS_SIZE - TAG_SIZE, _SENS_FMT.size
assert _ATT_FMT.size == ATTITUDE_SIZE - TAG_SIZE, _ATT_FMT.size


@kernel(inline="always")
def _unit_ok(f, o):
    n2 = f[o] * f[o] + f[o + 1] * f[o + 1] + f[o + 2] * f[o + 2]
    return abs(n2 - 1.0) <= UNIT_NORM_TOL


@kernel(inline="always")
def _time_ok(t):
    return 0.0 <= t <= T_SIM_MAX_S


@kernel
def check_sensors_body(b, f, n, keys, mid, now_s, max_age_s, st, w, blk, dig, tag, k):
    """Every check of a SENSORS packet that needs no per-sender state (as
    :func:`check_estimate_body` for ESTIMATE). Returns OK or a reason code."""
    r = check_auth(b, n, SENSORS_SIZE, TYPE_SENSORS, keys, mid, st, w, blk, dig, tag, k)
    if r != OK:
        return r
    ts = f[3]
    for i in range(3, S_NF64):
        if not math.isfinite(f[i]):
            return R_NON_FINITE
    valid = _rd_u32(b, SB_VALID)
    if valid > SV_ALL or _rd_u32(b, SB_MODE) > MODE_MAX:
        return R_OUT_OF_RANGE
    if not _time_ok(f[S_T_SIM]):
        return R_OUT_OF_RANGE
    if valid & SV_GYRO:
        if not _time_ok(f[S_GYRO_T]):
            return R_OUT_OF_RANGE
        for i in range(3):
            if abs(f[S_GYRO + i]) > OMEGA_MAX_RAD_S:
                return R_OUT_OF_RANGE
    if valid & SV_MAG:
        if not _time_ok(f[S_MAG_T]) or not _unit_ok(f, S_MAG):
            return R_OUT_OF_RANGE
    if valid & SV_SUN:
        if not _time_ok(f[S_SUN_T]) or not _unit_ok(f, S_SUN):
            return R_OUT_OF_RANGE
    if valid & SV_GPS:
        if not _time_ok(f[S_GPS_T]):
            return R_OUT_OF_RANGE
        r2 = f[S_R] * f[S_R] + f[S_R + 1] * f[S_R + 1] + f[S_R + 2] * f[S_R + 2]
        v2 = f[S_V] * f[S_V] + f[S_V + 1] * f[S_V + 1] + f[S_V + 2] * f[S_V + 2]
        if r2 < GPS_R_MIN_M * GPS_R_MIN_M or r2 > GPS_R_MAX_M * GPS_R_MAX_M:
            return R_OUT_OF_RANGE
        if v2 > GPS_V_MAX_M_S * GPS_V_MAX_M_S:
            return R_OUT_OF_RANGE
    if not _reference_ok(f, S_SIGMA_R, S_OMEGA_R, S_DOMEGA_R, S_MEAN_MOTION):
        return R_OUT_OF_RANGE
    if abs(now_s - ts) > max_age_s:
        return R_STALE
    if _rd_u64(b, 16) < 0:
        return R_OUT_OF_RANGE
    return OK


@kernel
def check_uplink_body(b, f, n, keys, mid, now_s, max_age_s, st, w, blk, dig, tag, k):
    """The receiver's dispatch: a datagram of SENSORS' size whose type word says SENSORS is
    checked as SENSORS, anything else as ESTIMATE (so every wrong size, type ... is counted as
    before)."""
    if n == SENSORS_SIZE and _rd_u16(b, 6) == TYPE_SENSORS:
        return check_sensors_body(b, f, n, keys, mid, now_s, max_age_s, st, w, blk, dig, tag, k)
    return check_estimate_body(b, f, n, keys, mid, now_s, max_age_s, st, w, blk, dig, tag, k)


@dataclass
class Sensors:
    """A SENSORS message (ground side, tests). Vectors are 3-tuples; ``valid``: SV_* bits."""
    t_sim_s: float
    gyro_t_s: float = 0.0
    gyro_rad_s: tuple = (0.0, 0.0, 0.0)
    mag_t_s: float = 0.0
    mag_B: tuple = (0.0, 0.0, 0.0)
    sun_t_s: float = 0.0
    sun_B: tuple = (0.0, 0.0, 0.0)
    gps_t_s: float = 0.0
    r_N_m: tuple = (0.0, 0.0, 0.0)
    v_N_m_s: tuple = (0.0, 0.0, 0.0)
    sigma_RN: tuple = (0.0, 0.0, 0.0)
    omega_RN_R: tuple = (0.0, 0.0, 0.0)
    domega_RN_R: tuple = (0.0, 0.0, 0.0)
    mean_motion_rad_s: float = 0.0
    valid: int = 0
    mode: int = 0
    flags: int = 0


@dataclass
class Attitude:
    """An ATTITUDE report (ground side, tests)."""
    header: Header
    t_sim_s: float
    t_flight_s: float
    sigma_BN: tuple
    omega_BN_B: tuple
    bias_rad_s: tuple
    att_sigma_rad: tuple
    nis_mag: float
    nis_sun: float
    mag_used: float
    mag_rejected: float
    sun_used: float
    sun_rejected: float
    gyro_used: float
    gyro_missing_periods: float
    starved_entries: float
    diverged_entries: float
    initialisations: float
    exec_last_us: float
    exec_max_us: float
    state: int


def pack_sensors(buf, s: Sensors, *, key_id: int, seq: int, timestamp_s: float) -> None:
    """Write a SENSORS packet without its tag into buf[0:SENSORS_SIZE - 32] (struct)."""
    _SENS_FMT.pack_into(buf, 0, MAGIC, VERSION, TYPE_SENSORS, key_id, s.flags, seq, timestamp_s,
                        s.t_sim_s, s.gyro_t_s, *s.gyro_rad_s, s.mag_t_s, *s.mag_B, s.sun_t_s,
                        *s.sun_B, s.gps_t_s, *s.r_N_m, *s.v_N_m_s, *s.sigma_RN, *s.omega_RN_R,
                        *s.domega_RN_R, s.mean_motion_rad_s, s.valid, s.mode)


def unpack_sensors(buf) -> tuple[Header, Sensors]:
    v = _SENS_FMT.unpack_from(buf, 0)
    h = Header(*v[:7])
    p = v[7:]
    return h, Sensors(p[0], p[1], p[2:5], p[5], p[6:9], p[9], p[10:13], p[13], p[14:17], p[17:20],
                      p[20:23], p[23:26], p[26:29], p[29], p[30], p[31], h.flags)


def unpack_attitude(buf) -> Attitude:
    v = _ATT_FMT.unpack_from(buf, 0)
    p = v[7:]
    return Attitude(Header(*v[:7]), p[0], p[1], p[2:5], p[5:8], p[8:11], p[11:14], *p[14:27], p[27])


def pack_attitude(buf, a: Attitude, *, key_id: int, seq: int, timestamp_s: float) -> None:
    """struct encoder of an ATTITUDE report without its tag (tests; the flight uses views)."""
    _ATT_FMT.pack_into(buf, 0, MAGIC, VERSION, TYPE_ATTITUDE, key_id, 0, seq, timestamp_s,
                       a.t_sim_s, a.t_flight_s, *a.sigma_BN, *a.omega_BN_B, *a.bias_rad_s,
                       *a.att_sigma_rad, a.nis_mag, a.nis_sun, a.mag_used, a.mag_rejected,
                       a.sun_used, a.sun_rejected, a.gyro_used, a.gyro_missing_periods,
                       a.starved_entries, a.diverged_entries, a.initialisations, a.exec_last_us,
                       a.exec_max_us, a.state, 0)


# ----------------------------------------------------------------------------------------
# struct codecs (ground side, tests): allocation does not matter here
# ----------------------------------------------------------------------------------------
@dataclass
class Header:
    magic: int
    version: int
    ptype: int
    key_id: int
    flags: int
    seq: int
    timestamp_s: float


@dataclass
class Estimate:
    t_sim_s: float
    omega_BN_B: tuple
    sigma_BN: tuple
    sigma_RN: tuple
    omega_RN_R: tuple
    domega_RN_R: tuple
    mode: int = 0
    flags: int = 0
    r_hat_N: tuple = (0.0, 0.0, 0.0)     # unit position in ECI (all zero: not sent)
    mean_motion_rad_s: float = 0.0       # 0: not sent


@dataclass
class Telemetry:
    header: Header
    t_sim_s: float
    t_flight_s: float
    n: int
    available: tuple
    safe_mode: bool
    safe_reason: int
    speed_rad_s: np.ndarray
    current_A: np.ndarray
    torque_cmd_Nm: np.ndarray
    torque_applied_Nm: np.ndarray
    velocity_cmd_rad_s: np.ndarray
    current_cmd_A: np.ndarray
    theta_hat: np.ndarray
    lambda_min: float
    residual_Nm: np.ndarray
    sigma_BR: np.ndarray
    ctrl_exec_last_us: float
    ctrl_exec_max_us: float
    latency_p99_us: float
    missed_ticks: int
    overruns: int
    estimate_seq: int
    safe_entries: int
    rejected_total: int
    wheel_loss_count: tuple = ()      # per wheel (n): times it became unavailable, mod 256
    wheel_loss_cause: tuple = ()      # per wheel (n): the last loss's cause code (LOSS_CAUSES)


def pack_estimate(buf, est: Estimate, *, key_id: int, seq: int, timestamp_s: float) -> None:
    """Write an ESTIMATE without its tag into buf[0:ESTIMATE_SIZE - 32] (struct)."""
    _EST_FMT.pack_into(buf, 0, MAGIC, VERSION, TYPE_ESTIMATE, key_id, est.flags, seq, timestamp_s,
                       est.t_sim_s, *est.omega_BN_B, *est.sigma_BN, *est.sigma_RN,
                       *est.omega_RN_R, *est.domega_RN_R, *est.r_hat_N, est.mean_motion_rad_s,
                       est.mode, 0)


def unpack_header(buf) -> Header:
    return Header(*struct.unpack_from(_HEADER_FMT, buf, 0))


def unpack_estimate(buf) -> tuple[Header, Estimate]:
    v = _EST_FMT.unpack_from(buf, 0)
    h = Header(*v[:7])
    p = v[7:]
    return h, Estimate(p[0], p[1:4], p[4:7], p[7:10], p[10:13], p[13:16], p[20], h.flags,
                       p[16:19], p[19])


# indices into unpack_telemetry_values(buf) (the header's 7 fields, then the payload's)
TV_T_SIM, TV_T_FLIGHT, TV_N, TV_AVAILABLE = 7, 8, 9, 10
TV_BLOCKS = 13            # 7 blocks of N_MAX: speed, current, torque cmd, torque applied,
TV_LAMBDA = TV_BLOCKS + 7 * N_MAX      # velocity cmd, current cmd, theta_hat; then lambda_min,
TV_RESIDUAL = TV_LAMBDA + 1            # residual (3), sigma_BR (3), the timing and counters


def unpack_telemetry_values(buf) -> tuple:
    """The fields of a TELEMETRY packet (without its tag) as one flat tuple (``TV_*`` indices)."""
    return _TLM_FMT.unpack_from(buf, 0)


def unpack_telemetry(buf) -> Telemetry:
    return telemetry_from_values(_TLM_FMT.unpack_from(buf, 0))


def telemetry_from_values(v: tuple) -> Telemetry:
    """:class:`Telemetry` of :func:`unpack_telemetry_values`'s tuple (the per-wheel arrays are
    rows of one (7, N_MAX) array, cut to the packet's n wheels)."""
    h = Header(*v[:7])
    p = v[7:]
    t_sim, t_fl, n, avail, safe, reason = p[:6]
    arrs = np.array(p[6:6 + 7 * N_MAX]).reshape(7, N_MAX)
    q = p[6 + 7 * N_MAX:]
    n = min(int(n), N_MAX)
    return Telemetry(
        header=h, t_sim_s=t_sim, t_flight_s=t_fl, n=n,
        available=tuple(bool(avail >> i & 1) for i in range(n)), safe_mode=bool(safe),
        safe_reason=reason, speed_rad_s=arrs[0, :n], current_A=arrs[1, :n],
        torque_cmd_Nm=arrs[2, :n], torque_applied_Nm=arrs[3, :n], velocity_cmd_rad_s=arrs[4, :n],
        current_cmd_A=arrs[5, :n], theta_hat=arrs[6, :n], lambda_min=q[0],
        residual_Nm=np.array(q[1:4]), sigma_BR=np.array(q[4:7]), ctrl_exec_last_us=q[7],
        ctrl_exec_max_us=q[8], latency_p99_us=q[9], missed_ticks=q[10], overruns=q[11],
        estimate_seq=q[12], safe_entries=q[13], rejected_total=q[14],
        wheel_loss_count=tuple(q[15:15 + n]), wheel_loss_cause=tuple(q[15 + N_MAX:15 + N_MAX + n]))


def pack_telemetry(buf, t: Telemetry, *, key_id: int, seq: int, timestamp_s: float) -> None:
    """struct encoder of a TELEMETRY packet without its tag (tests; the flight uses views)."""
    def six(a):
        a = list(a)[:N_MAX]
        return a + [0.0] * (N_MAX - len(a))
    mask = 0
    for i, a in enumerate(t.available):
        mask |= (1 << i) if a else 0
    _TLM_FMT.pack_into(
        buf, 0, MAGIC, VERSION, TYPE_TELEMETRY, key_id, t.header.flags if t.header else 0, seq,
        timestamp_s, t.t_sim_s, t.t_flight_s, t.n, mask, int(t.safe_mode), t.safe_reason,
        *six(t.speed_rad_s), *six(t.current_A), *six(t.torque_cmd_Nm), *six(t.torque_applied_Nm),
        *six(t.velocity_cmd_rad_s), *six(t.current_cmd_A), *six(t.theta_hat), t.lambda_min,
        *t.residual_Nm, *t.sigma_BR, t.ctrl_exec_last_us, t.ctrl_exec_max_us, t.latency_p99_us,
        t.missed_ticks, t.overruns, t.estimate_seq, t.safe_entries, t.rejected_total,
        *[int(x) for x in six(t.wheel_loss_count)], *[int(x) for x in six(t.wheel_loss_cause)], 0)
