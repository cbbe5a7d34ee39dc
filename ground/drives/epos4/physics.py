"""Wheel + drive physics of one EPOS4 + EC 60 flat reaction wheel, usable without the CAN layer.

The emulator (:mod:`ground.drives.epos4.emulator`) steps one :class:`WheelPhysics` per node;
the identification tools generate test data with :func:`simulate_log`. Both run the same numba
kernel (:func:`_advance_kernel`), so a log simulated here is what the emulated drive reports.

State: rotor speed Ω (rad/s), motor current i (A), velocity-loop integrator, Hall speed
estimate, reported (filtered) speed, a command delay line. Units SI throughout.

Every step of length dt (``dt_s``, ≤ 1 ms) does, in this order:

1. **Transport delay** (effect ``transport_delay`` {delay_s}): the command applied this step is
   the one set ``round(delay_s / dt)`` steps ago (a ring buffer; 0 = off).
2. **Hall speed estimate** ω_h (what the drive's own loops see)::

       ω_h = q · round(Ω / q)                 (effect ``speed_quantization`` {step_rad_s}; 0 = off)
             + n,  n ~ N(0, σ_n²),  σ_n = hall_noise_std_rad_s · max(0, 1 − |Ω| / hall_noise_band_rad_s)

   (``hall_noise`` {std_rad_s, band_rad_s}: noise only near zero speed; std 0 = off; the noise is
   drawn once per physics step, so its level refers to dt).
3. **Current reference** i_ref by mode:
   - velocity (mode 0): P(I) velocity loop on ω_h. k_p = J / (K_t · τ_v) makes the loop, with
     ideal current and measurement, exactly first order with time constant τ_v
     (``velocity_loop_time_constant_s``)::

         i_ref = k_p (Ω_cmd − ω_h) + x,   ẋ = (k_p / T_i)(Ω_cmd − ω_h)   (T_i = velocity_integral_time_s; 0 = P only)

     The integrator is frozen while i_ref is limited (anti-windup).
   - current (mode 1): i_ref = I_cmd.
   - torque (mode 2): i_ref = τ_cmd / K_t (the drive converts with its nominal K_t).
   - quick stop (mode 3): velocity loop towards a reference ramped to 0 at
     ``quick_stop_decel_rad_s2``.
   - disabled (mode 4): power stage off, i_ref = 0 and i = 0 at once (the wheel coasts).
   Then the **current limit**: i_ref ← clip(i_ref, ±current_limit_A).
4. **Current deadband** (effect ``current_deadband`` {width_A}; 0 = off), a dead zone on an
   external current or torque command (modes 1, 2; the seed saw it in current mode; in
   velocity mode the drive's own loops hide it)::

       i_db = sign(i_ref) · max(|i_ref| − w, 0)

5. **Current loop**, first order with time constant τ_i (``current_loop_time_constant_s``; 0 =
   ideal), discretised exactly: i ← i + (i_db − i)(1 − exp(−dt/τ_i)).
6. **Rotor**, J Ω̇ = τ_m − τ_f with τ_m = s · K_t · i (effect ``torque_scale`` {scale}: the
   torque the motor really makes per amp, relative to the nominal K_t) and friction
   (``coulomb_friction`` {torque_Nm} = T_c, ``viscous_friction`` {coefficient_Nm_s_per_rad} = b)::

       τ_f = T_c · sign(Ω) + b · Ω                      (Ω ≠ 0)
       Ω stays 0 while |τ_m| ≤ T_c (stiction); a step that would cross zero under friction ends at 0.

   Integrated with explicit Euler at dt (τ_v = 50 ms ≫ dt; the current loop is exact).
7. **Reported speed** (effect ``speed_filter`` {time_constant_s}; 0 = off), the drive's
   "velocity actual averaged", a first-order low pass of ω_h, exact discretisation:
   ω_r ← ω_r + (ω_h − ω_r)(1 − exp(−dt/τ_f)).
8. **Reported current**: the motor current i plus N(0, current_noise_std_A²) at readout.

Torque on the body (the paper's u = −J_RW Ω̇): u = −(τ_m − τ_f), averaged over the steps of
the last ``advance()`` call (= −J ΔΩ / duration); :meth:`WheelPhysics.take_delivered` gives the
mean since its previous call (the emulator's truth log, one row per SYNC).

Faithful measurement chain (preset ``WheelTruth.ec60_flat_faithful``, each part off at 0):

- ``hall_edges`` {pole_pairs, edge_error_rad, sample_period_s}: step 2's ω_h comes from Hall
  edge timing instead of Ω. 3 sensors give 6 edges per electrical turn, 6·p per revolution
  (EC 60 flat: p = 7, 42 edges, Δ = 0.150 rad apart). Edge k sits at k·Δ + e_(k mod 6)/p, e a
  fixed zero-mean sensor placement error (std edge_error_rad electrical, drawn from the seed).
  The rotor angle is integrated (trapezoid); each edge crossed is time-stamped by linear
  interpolation inside the step and rounded up to sample_period_s (the drive sees the Hall
  state at its current-loop rate). ω_h = ±Δ / (time between the last two edges in the same
  direction), held until the next edge; 0 after a reversal; when no edge has come for longer
  than the last interval, ω_h = ±Δ / (time since the last edge) (it can only be that slow).
  So the speed is a staircase updated at 6·p·|Ω|/2π Hz: resolution and staleness grow as the
  speed falls (an edge every 1.5 ms at 100 rad/s, 0.3 s at 0.5 rad/s), and the timing
  quantum adds relative noise ts·|Ω|/Δ.
- ``speed_filter`` (0x30D3:01, step 7) then low-passes ω_h.
- ``current_filter`` {time_constant_s}: the reported current is the motor current sampled each
  physics step with N(0, current_noise_std_A²) and low-passed (0x30D1:01 "current actual
  averaged"); without it the noise is drawn at readout as before.
- Sample-and-hold: the emulator latches these readouts into its TxPDOs at each SYNC and applies
  RxPDOs on the SYNC (emulator.py), so the flight reads values one wheel period old.

Physically induced failures (emulator events): ``set_torque_scale`` (s in step 6),
``set_current_limit`` (step 3; ``current_limit_active`` when the reference is clipped, the
drive's statusword bit 11), ``set_drag`` (Coulomb + viscous added to the friction of step 6).

``simulate_log`` with uniform log spacing uses a step dt' = gap / ceil(gap / dt_s) ≤ dt_s so a
whole number of steps spans each gap; with non-uniform spacing it uses dt_s and rounds each gap
up to whole steps.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Iterable, Mapping

import numpy as np
from numba import types

from flightsw.kernels import JIT, kernel
from flightsw.nbptr import carray, p_f64 as _p_f64, p_i64 as _p_i64, p_u64 as _p_u64

from flightsw.effects import EFFECTS as EFFECT_TABLE, names as effect_names

MODE_VELOCITY = 0
MODE_CURRENT = 1
MODE_TORQUE = 2
MODE_QUICK_STOP = 3
MODE_DISABLED = 4
_MODE_NAMES = {"velocity": MODE_VELOCITY, "current": MODE_CURRENT, "torque": MODE_TORQUE,
               "quick_stop": MODE_QUICK_STOP, "disabled": MODE_DISABLED}

# parameter vector layout (float64 array handed to the kernel)
P_J, P_KT, P_TAU_I, P_KP, P_TI, P_ILIM, P_DB, P_TC, P_B, P_SCALE, P_Q, P_HN, P_HB, P_TAUF, \
    P_QSD, P_DT, P_NDELAY, P_INOISE, P_POLES, P_HTS, P_TAUC, P_DRAG, P_DRAGV, P_E0 = range(24)
N_HALL_EDGES = 6                    # edges per electrical turn (3 Hall sensors)
N_PARAMS = P_E0 + N_HALL_EDGES      # P_E0 .. P_E0+5: the edge position errors (electrical rad)
# state vector layout
S_OMEGA, S_I, S_X, S_OMEGA_H, S_OMEGA_R, S_CMD, S_MODE, S_QSREF, S_TBODY, S_DIDX, S_T, \
    S_ANGLE, S_EDGE_K, S_T_EDGE, S_HALL_W, S_HALL_DIR, S_ILIM_ACTIVE, S_IAVG, S_TB_ACC, S_TM_ACC, \
    S_ACC_T, S_RESIDUAL = range(22)
N_STATE = 22                        # S_RESIDUAL: advance()'s time not yet stepped (under one dt)


@dataclass(frozen=True)
class WheelTruth:
    """The true parameters of one wheel + drive. Defaults: ideal (every effect off).

    ``WheelTruth.ec60_flat()`` gives the mild realistic set the built-in emulator uses.
    """
    inertia_kg_m2: float = 8.1e-5                  # rotor + flywheel spin inertia J
    torque_constant_Nm_per_A: float = 0.0525       # K_t (EC 60 flat 150 W)
    current_loop_time_constant_s: float = 1e-4     # τ_i (25 kHz loop, ~1.6 kHz bandwidth); 0 ideal
    velocity_loop_time_constant_s: float = 0.05    # τ_v: defines k_p = J / (K_t τ_v)
    velocity_integral_time_s: float = 0.0          # T_i of the velocity PI; 0 = P only
    current_limit_A: float = 5.0                   # EPOS4 50/5 continuous
    current_deadband_A: float = 0.0                # effect current_deadband {width_A}
    coulomb_friction_Nm: float = 0.0               # effect coulomb_friction {torque_Nm}
    viscous_friction_Nm_s_per_rad: float = 0.0     # effect viscous_friction {coefficient_Nm_s_per_rad}
    torque_scale: float = 1.0                      # effect torque_scale {scale}
    speed_quantization_rad_s: float = 0.0          # effect speed_quantization {step_rad_s}
    hall_noise_std_rad_s: float = 0.0              # effect hall_noise {std_rad_s, band_rad_s}
    hall_noise_band_rad_s: float = 10.0
    speed_filter_time_constant_s: float = 0.0      # effect speed_filter {time_constant_s}
    transport_delay_s: float = 0.0                 # effect transport_delay {delay_s}
    current_noise_std_A: float = 0.0               # effect current_noise {std_A}
    quick_stop_decel_rad_s2: float = 500.0         # quick-stop ramp (0x6085 equivalent)
    # the faithful measurement chain (each part off at 0):
    hall_pole_pairs: float = 0.0                   # effect hall_edges {pole_pairs}: speed from edge timing
    hall_edge_error_rad: float = 0.0               # effect hall_edges {edge_error_rad}: edge position error std (electrical)
    hall_sample_period_s: float = 0.0              # effect hall_edges {sample_period_s}: edge time quantum
    current_filter_time_constant_s: float = 0.0    # effect current_filter {time_constant_s} (0x30D1:01 averaging)
    drag_torque_Nm: float = 0.0                    # event drag {torque_Nm}: a brake (Coulomb)
    drag_viscous_Nm_s_per_rad: float = 0.0         # event drag {coefficient_Nm_s_per_rad}

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{f.name}: must be a finite number, got {v!r}")
        for name in ("inertia_kg_m2", "torque_constant_Nm_per_A", "velocity_loop_time_constant_s",
                     "current_limit_A", "hall_noise_band_rad_s", "quick_stop_decel_rad_s2"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for f in dataclasses.fields(self):
            if f.name != "torque_scale" and getattr(self, f.name) < 0:
                raise ValueError(f"{f.name}: must be >= 0, got {getattr(self, f.name)}")

    # effect name -> {parameter key: the field it sets}: the emulator's implementation of the
    # effects flightsw.effects gives the layer "emulator" (names, keys and units are the table's)
    EFFECTS = {
        "coulomb_friction": {"torque_Nm": "coulomb_friction_Nm"},
        "viscous_friction": {"coefficient_Nm_s_per_rad": "viscous_friction_Nm_s_per_rad"},
        "current_deadband": {"width_A": "current_deadband_A"},
        "transport_delay": {"delay_s": "transport_delay_s"},
        "speed_filter": {"time_constant_s": "speed_filter_time_constant_s"},
        "torque_scale": {"scale": "torque_scale"},
        "speed_quantization": {"step_rad_s": "speed_quantization_rad_s"},
        "hall_noise": {"std_rad_s": "hall_noise_std_rad_s", "band_rad_s": "hall_noise_band_rad_s"},
        "current_noise": {"std_A": "current_noise_std_A"},
        "hall_edges": {"pole_pairs": "hall_pole_pairs", "edge_error_rad": "hall_edge_error_rad",
                       "sample_period_s": "hall_sample_period_s"},
        "current_filter": {"time_constant_s": "current_filter_time_constant_s"},
        "drag": {"torque_Nm": "drag_torque_Nm", "coefficient_Nm_s_per_rad": "drag_viscous_Nm_s_per_rad"},
    }

    @classmethod
    def from_effects(cls, base: "WheelTruth", effects: Iterable[Mapping]) -> "WheelTruth":
        """``base`` with the listed effects set: ``[{"name": ..., "parameters": {...}}, ...]``.

        Unknown effect names or parameter keys raise ValueError naming them.
        """
        known = effect_names("emulator")
        changes = {}
        for k, eff in enumerate(effects):
            name = eff.get("name") if isinstance(eff, Mapping) else getattr(eff, "name", None)
            params = eff.get("parameters", {}) if isinstance(eff, Mapping) else getattr(eff, "parameters", {})
            if name not in known:
                raise ValueError(f"effects[{k}].name: unknown effect {name!r} "
                                 f"(known: {', '.join(sorted(known))})")
            keys = EFFECT_TABLE[name].accepted("emulator")
            for pk, pv in dict(params).items():
                if pk not in keys:
                    raise ValueError(f"effects[{k}].parameters.{pk}: unknown parameter of {name} "
                                     f"(known: {', '.join(keys)})")
                changes[cls.EFFECTS[name][pk]] = float(pv)
        return dataclasses.replace(base, **changes)

    @classmethod
    def ec60_flat(cls, **overrides) -> "WheelTruth":
        """EC 60 flat + EPOS4 50/5 with the mild effects seen on the paper's hardware."""
        base = dict(current_deadband_A=0.3, coulomb_friction_Nm=2e-4,
                    viscous_friction_Nm_s_per_rad=1e-7, speed_quantization_rad_s=0.0,
                    hall_noise_std_rad_s=0.5, hall_noise_band_rad_s=10.0,
                    speed_filter_time_constant_s=0.01, current_noise_std_A=0.005)
        base.update(overrides)
        return cls(**base)

    @classmethod
    def ec60_flat_faithful(cls, **overrides) -> "WheelTruth":
        """EC 60 flat + EPOS4 with the measurement chain of an EPOS4 on Hall sensors only.

        Sources (see the module docstring, "Faithful measurement chain"): 7 pole pairs
        (maxon EC 60 flat catalogue; docs/design.md §4), 6 Hall edges per electrical turn,
        edges sampled by the 25 kHz current loop (40 us), Hall mounting error ~1 electrical
        degree (assumed), 0x30D3:01 a first-order low pass at 5 Hz (EPOS4 firmware
        specification, from memory: not verified here), 0x30D1:01 at 50 Hz (same), current
        noise 5 mA per 1 ms sample (assumed), the seed's 300 mA deadband, friction as ec60_flat.
        """
        base = dict(hall_pole_pairs=7.0, hall_edge_error_rad=math.radians(1.0), hall_sample_period_s=40e-6,
                    hall_noise_std_rad_s=0.0, speed_filter_time_constant_s=1.0 / (2.0 * math.pi * 5.0),
                    current_filter_time_constant_s=1.0 / (2.0 * math.pi * 50.0), current_noise_std_A=0.005)
        base.update(overrides)
        return cls.ec60_flat(**base)

    @property
    def velocity_kp_A_s_per_rad(self) -> float:
        return self.inertia_kg_m2 / (self.torque_constant_Nm_per_A * self.velocity_loop_time_constant_s)

    def param_vector(self, dt_s: float) -> np.ndarray:
        p = np.zeros(N_PARAMS)
        p[P_J] = self.inertia_kg_m2
        p[P_KT] = self.torque_constant_Nm_per_A
        p[P_TAU_I] = self.current_loop_time_constant_s
        p[P_KP] = self.velocity_kp_A_s_per_rad
        p[P_TI] = self.velocity_integral_time_s
        p[P_ILIM] = self.current_limit_A
        p[P_DB] = self.current_deadband_A
        p[P_TC] = self.coulomb_friction_Nm
        p[P_B] = self.viscous_friction_Nm_s_per_rad
        p[P_SCALE] = self.torque_scale
        p[P_Q] = self.speed_quantization_rad_s
        p[P_HN] = self.hall_noise_std_rad_s
        p[P_HB] = self.hall_noise_band_rad_s
        p[P_TAUF] = self.speed_filter_time_constant_s
        p[P_QSD] = self.quick_stop_decel_rad_s2
        p[P_DT] = dt_s
        p[P_NDELAY] = float(int(round(self.transport_delay_s / dt_s)))
        p[P_INOISE] = self.current_noise_std_A
        p[P_POLES] = self.hall_pole_pairs
        p[P_HTS] = self.hall_sample_period_s
        p[P_TAUC] = self.current_filter_time_constant_s
        p[P_DRAG] = self.drag_torque_Nm
        p[P_DRAGV] = self.drag_viscous_Nm_s_per_rad
        return p


@kernel
def _next_u64(rng):
    # splitmix64 on a one-element uint64 array (deterministic, allocation-free)
    rng[0] = rng[0] + np.uint64(0x9E3779B97F4A7C15)
    z = rng[0]
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@kernel
def _gauss(rng):
    u1 = (float(_next_u64(rng) >> np.uint64(11)) + 1.0) * (1.0 / 9007199254740992.0)
    u2 = float(_next_u64(rng) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@kernel
def _edge_pos(p, k, delta, poles):
    """Angle (mechanical rad) of Hall edge k: k·Δ plus the fixed error of its sensor edge."""
    j = k % N_HALL_EDGES
    if j < 0:
        j += N_HALL_EDGES
    return k * delta + p[P_E0 + j] / poles


@kernel
def _hall_edges(s, p, a0, a1, t0, dt):
    """Edges crossed while the rotor turned from a0 to a1 during [t0, t0 + dt]; updates the
    edge-timing speed S_HALL_W (nominal edge spacing over the time between two edges in the
    same direction, edge times rounded up to the sample period) and returns it."""
    poles = p[P_POLES]
    delta = 2.0 * math.pi / (N_HALL_EDGES * poles)
    ts = p[P_HTS]
    k = int(s[S_EDGE_K])
    for _ in range(64):
        nxt = _edge_pos(p, k + 1, delta, poles)
        cur = _edge_pos(p, k, delta, poles)
        if a1 >= nxt and a1 > a0:
            pos = nxt
            direction = 1.0
            k += 1
        elif a1 < cur and a1 < a0:
            pos = cur
            direction = -1.0
            k -= 1
        else:
            break
        tc = t0 + dt * (pos - a0) / (a1 - a0)
        if ts > 0.0:
            tc = math.ceil(tc / ts - 1e-9) * ts
        if direction == s[S_HALL_DIR] and tc > s[S_T_EDGE]:
            s[S_HALL_W] = direction * delta / (tc - s[S_T_EDGE])
        else:
            s[S_HALL_W] = 0.0             # a reversal: no interval to measure yet
        s[S_HALL_DIR] = direction
        s[S_T_EDGE] = tc
    s[S_EDGE_K] = float(k)
    # no edge for longer than the last interval: the speed is at most Δ / (time since the edge)
    t1 = t0 + dt
    w = s[S_HALL_W]
    since = t1 - s[S_T_EDGE]
    if w != 0.0 and since * abs(w) > delta:
        w = s[S_HALL_DIR] * delta / since
    return w


@kernel
def _advance_kernel(s, p, delay, rng, n_steps):
    """Advance one wheel by n_steps of p[P_DT]. s: state, p: params, delay: command ring."""
    dt = p[P_DT]
    J = p[P_J]
    kt = p[P_KT]
    a_i = 1.0 if p[P_TAU_I] <= 0.0 else 1.0 - math.exp(-dt / p[P_TAU_I])
    a_f = 1.0 if p[P_TAUF] <= 0.0 else 1.0 - math.exp(-dt / p[P_TAUF])
    a_c = 1.0 if p[P_TAUC] <= 0.0 else 1.0 - math.exp(-dt / p[P_TAUC])
    nd = int(p[P_NDELAY])
    nbuf = delay.shape[0]
    tc = p[P_TC] + p[P_DRAG]
    bv = p[P_B] + p[P_DRAGV]
    edges = p[P_POLES] > 0.0
    tb_sum = 0.0
    for _ in range(n_steps):
        # 1. transport delay: the ring holds (mode, value) pairs
        idx = int(s[S_DIDX])
        delay[idx, 0] = s[S_MODE]
        delay[idx, 1] = s[S_CMD]
        j = idx - nd
        if j < 0:
            j += nbuf
        mode = int(delay[j, 0])
        cmd = delay[j, 1]
        s[S_DIDX] = float((idx + 1) % nbuf)
        omega = s[S_OMEGA]
        # 2. Hall speed estimate
        q = p[P_Q]
        if edges:
            wh = s[S_HALL_W]
            since = s[S_T] - s[S_T_EDGE]
            delta = 2.0 * math.pi / (N_HALL_EDGES * p[P_POLES])
            if wh != 0.0 and since * abs(wh) > delta:
                wh = s[S_HALL_DIR] * delta / since
        else:
            wh = omega
        if q > 0.0:
            wh = q * math.floor(wh / q + 0.5)
        if p[P_HN] > 0.0:
            sig = p[P_HN] * (1.0 - abs(omega) / p[P_HB])
            if sig > 0.0:
                wh += sig * _gauss(rng)
        s[S_OMEGA_H] = wh
        # 3. current reference
        ilim = p[P_ILIM]
        iref = 0.0
        limited = 0.0
        if mode == 0 or mode == 3:
            wref = cmd
            if mode == 3:
                r = s[S_QSREF]
                step = p[P_QSD] * dt
                if r > step:
                    r -= step
                elif r < -step:
                    r += step
                else:
                    r = 0.0
                s[S_QSREF] = r
                wref = r
            e = wref - wh
            iref = p[P_KP] * e + s[S_X]
            if iref > ilim:
                iref = ilim
                limited = 1.0
            elif iref < -ilim:
                iref = -ilim
                limited = 1.0
            elif p[P_TI] > 0.0:
                s[S_X] += p[P_KP] / p[P_TI] * e * dt
        elif mode == 1:
            iref = cmd
        elif mode == 2:
            iref = cmd / kt
        if iref >= ilim:          # at the limit counts: the drive clips a CST demand to it first
            iref = ilim
            limited = 1.0
        elif iref <= -ilim:
            iref = -ilim
            limited = 1.0
        s[S_ILIM_ACTIVE] = limited if mode != 4 else 0.0
        # 4. deadband (external current / torque commands only)
        db = p[P_DB]
        if db > 0.0 and (mode == 1 or mode == 2):
            if iref > db:
                iref -= db
            elif iref < -db:
                iref += db
            else:
                iref = 0.0
        # 5. current loop
        if mode == 4:
            s[S_I] = 0.0
            s[S_X] = 0.0
        else:
            s[S_I] += (iref - s[S_I]) * a_i
        # current as the drive samples it (noise per sample), averaged (0x30D1:01)
        if p[P_TAUC] > 0.0:
            ci = s[S_I]
            if p[P_INOISE] > 0.0:
                ci += p[P_INOISE] * _gauss(rng)
            s[S_IAVG] += (ci - s[S_IAVG]) * a_c
        # 6. rotor with friction
        tm = p[P_SCALE] * kt * s[S_I]
        if omega == 0.0:
            if abs(tm) <= tc:
                new = 0.0
                tnet = 0.0
            else:
                sg = 1.0 if tm > 0.0 else -1.0
                tnet = tm - tc * sg
                new = tnet / J * dt
        else:
            sg = 1.0 if omega > 0.0 else -1.0
            tnet = tm - tc * sg - bv * omega
            new = omega + tnet / J * dt
            if new * omega < 0.0 and abs(tm) <= tc:
                new = 0.0
                tnet = -omega * J / dt
        s[S_OMEGA] = new
        tb_sum += -tnet
        s[S_TB_ACC] += -tnet * dt
        s[S_TM_ACC] += -tm * dt
        s[S_ACC_T] += dt
        if edges:
            a0 = s[S_ANGLE]
            a1 = a0 + 0.5 * (omega + new) * dt
            s[S_ANGLE] = a1
            _hall_edges(s, p, a0, a1, s[S_T], dt)
        # 7. reported speed
        s[S_OMEGA_R] += (wh - s[S_OMEGA_R]) * a_f
        s[S_T] += dt
    if n_steps > 0:
        s[S_TBODY] = tb_sum / n_steps


@kernel(inline="always")
def advance_by(s, p, delay, rng, duration_s, h):
    """Step by ``duration_s`` in whole steps of ``h`` (the wheel's dt_s); the remainder carries
    over in s[S_RESIDUAL]: :meth:`WheelPhysics.advance`, and the emulator's steady pass."""
    total = duration_s + s[S_RESIDUAL]
    n = int(total / h + 1e-9)
    s[S_RESIDUAL] = total - n * h
    if n > 0:
        _advance_kernel(s, p, delay, rng, n)


@kernel
def _advance_by_at(a_s, a_p, a_delay, nbuf, a_rng, duration_s, h):
    """:func:`advance_by` on buffers given by address (state, params, the (nbuf, 2) delay ring,
    the rng word): a numba call with array arguments boxes each array (a heap allocation and
    most of the call's cost at one SYNC's 50 steps); int and float arguments cost nothing."""
    advance_by(carray(_p_f64(a_s), N_STATE), carray(_p_f64(a_p), N_PARAMS),
               carray(_p_f64(a_delay), (nbuf, 2)), carray(_p_u64(a_rng), 1), duration_s, h)


@kernel(inline="always")
def measured_current(s, p, rng):
    """The drive's current measurement (A): the current loop's averaged sample where the loop
    samples (τ_c > 0), else the true current plus its noise (one draw). The one home of it:
    :attr:`WheelPhysics.current_A` and the readouts (:mod:`readouts`)."""
    if p[P_TAUC] > 0.0:
        return s[S_IAVG]
    sd = p[P_INOISE]
    if sd > 0.0:
        return s[S_I] + sd * _gauss(rng)
    return s[S_I]


@kernel
def _measured_current_at(a_s, a_p, a_rng):
    return measured_current(carray(_p_f64(a_s), N_STATE), carray(_p_f64(a_p), N_PARAMS), carray(_p_u64(a_rng), 1))


class WheelPhysics:
    """One wheel + drive, stepped at ``dt_s``; readouts in SI. No allocation per advance()."""

    def __init__(self, truth: WheelTruth, dt_s: float = 1e-3, seed: int = 0,
                 initial_speed_rad_s: float = 0.0):
        if not 0 < dt_s <= 1e-3:
            raise ValueError(f"dt_s: must be in (0, 1 ms], got {dt_s}")
        self.truth = truth
        self.dt_s = dt_s
        self._p = truth.param_vector(dt_s)
        self._s = np.zeros(N_STATE)
        self._delay = np.zeros((int(self._p[P_NDELAY]) + 1, 2))
        self._rng = np.array([np.uint64(seed * 2654435761 + 12345)], dtype=np.uint64)
        if truth.hall_pole_pairs > 0:
            # fixed edge position errors of the 3 sensors (6 edges per electrical turn), zero mean
            e = np.random.default_rng(seed + 7919).standard_normal(N_HALL_EDGES) * truth.hall_edge_error_rad
            self._p[P_E0:P_E0 + N_HALL_EDGES] = e - e.mean()
        self.set_speed(initial_speed_rad_s)
        self._s[S_MODE] = MODE_DISABLED
        self._delay[:, 0] = MODE_DISABLED
        self._bind()
        _advance_kernel(self._s, self._p, self._delay, self._rng, 0)   # load/compile now, not mid-run
        _advance_by_at(*self._addr, 0.0, dt_s)
        if JIT:             # the current readout: load/compile now (calling it would draw noise)
            _measured_current_at.compile((types.int64, types.int64, types.int64))

    def _bind(self) -> None:
        """advance() reaches the buffers by address: call again after rebinding one."""
        self._addr = (self._s.ctypes.data, self._p.ctypes.data, self._delay.ctypes.data,
                      self._delay.shape[0], self._rng.ctypes.data)

    # -- commands
    def set_command(self, mode, value_SI: float) -> None:
        """mode: "velocity" (rad/s) | "current" (A) | "torque" (N·m) | "quick_stop" | "disabled"
        (or the MODE_* integers)."""
        m = _MODE_NAMES[mode] if isinstance(mode, str) else int(mode)
        s = self._s
        was = s.item(S_MODE)                  # (a Python float: the modes are small integers)
        if m == MODE_QUICK_STOP and was != MODE_QUICK_STOP:
            s[S_QSREF] = s[S_OMEGA]
        if (m == MODE_VELOCITY or m == MODE_QUICK_STOP) and was != MODE_VELOCITY and was != MODE_QUICK_STOP:
            s[S_X] = 0.0
        s[S_MODE] = m
        s[S_CMD] = value_SI

    @property
    def mode(self) -> int:
        return int(self._s[S_MODE])

    def advance(self, duration_s: float) -> None:
        """Step the physics by duration_s (whole steps of dt_s; the remainder carries over)."""
        a = self._addr
        _advance_by_at(a[0], a[1], a[2], a[3], a[4], duration_s, self.dt_s)

    # -- readouts
    @property
    def time_s(self) -> float:
        return self._s[S_T]

    @property
    def speed_rad_s(self) -> float:
        return self._s[S_OMEGA]

    @property
    def measured_speed_rad_s(self) -> float:
        return self._s[S_OMEGA_R]

    @property
    def hall_speed_rad_s(self) -> float:
        return self._s[S_OMEGA_H]

    @property
    def current_A(self) -> float:
        a = self._addr                    # (by address: no array boxed)
        return _measured_current_at(a[0], a[1], a[4])

    @property
    def true_current_A(self) -> float:
        return self._s[S_I]

    @property
    def torque_on_body_Nm(self) -> float:
        return self._s[S_TBODY]

    def set_speed(self, omega_rad_s: float) -> None:
        """Test helper: put the rotor at a speed (e.g. a bias speed) with settled estimates."""
        s = self._s
        s[S_OMEGA] = omega_rad_s
        s[S_OMEGA_H] = omega_rad_s
        s[S_OMEGA_R] = omega_rad_s
        poles = self._p[P_POLES]
        if poles > 0:
            # the rotor sits on edge 0, which it crossed one edge interval ago at this speed
            delta = 2.0 * math.pi / (N_HALL_EDGES * poles)
            s[S_EDGE_K] = 0.0
            s[S_ANGLE] = self._p[P_E0] / poles
            s[S_HALL_W] = omega_rad_s
            s[S_HALL_DIR] = 1.0 if omega_rad_s >= 0 else -1.0
            s[S_T_EDGE] = s[S_T] - (delta / abs(omega_rad_s) if omega_rad_s != 0 else 1.0)

    # -- physically induced failures: they act on the wheel and drive, not the command
    def set_torque_scale(self, scale: float) -> None:
        """Torque per ampere relative to the nominal K_t (a winding or magnet fault)."""
        self._p[P_SCALE] = scale

    def set_current_limit(self, limit_A: float) -> None:
        """The drive's output current limit (what a write of 0x3001:02 sets)."""
        self._p[P_ILIM] = limit_A

    def set_drag(self, torque_Nm: float, coefficient_Nm_s_per_rad: float = 0.0) -> None:
        """An added drag (a brake): Coulomb torque_Nm plus viscous coefficient, on top of friction."""
        self._p[P_DRAG] = torque_Nm
        self._p[P_DRAGV] = coefficient_Nm_s_per_rad

    @property
    def torque_scale(self) -> float:
        return self._p[P_SCALE]

    @property
    def current_limit_A(self) -> float:
        return self._p[P_ILIM]

    @property
    def current_limit_active(self) -> bool:
        """The last step's current reference was clipped at the output current limit."""
        return self._s[S_ILIM_ACTIVE] != 0.0

    def take_delivered(self, out) -> None:
        """out[0:3] = (mean torque on the body −J Ω̇, mean motor torque reaction −s K_t i, the
        duration they average over) since the previous call; resets the accumulators."""
        s = self._s
        d = s[S_ACC_T]
        out[2] = d
        if d > 0.0:
            out[0] = s[S_TB_ACC] / d
            out[1] = s[S_TM_ACC] / d
        else:
            out[0] = 0.0
            out[1] = 0.0
        s[S_TB_ACC] = 0.0
        s[S_TM_ACC] = 0.0
        s[S_ACC_T] = 0.0


@kernel
def _take_delivered_row_at(a_tab, n, a_row):
    """For each of n wheels (a_tab: int64 (n, 2) of state and parameter addresses), what
    :meth:`WheelPhysics.take_delivered` gives, plus the speed, torque scale and current limit,
    into the truth-log row at a_row: row[1 + k n + j] for k = tau_body, tau_motor, omega,
    scale, ilim. One call per SYNC for all the wheels."""
    tab = carray(_p_i64(a_tab), (n, 2))
    row = carray(_p_f64(a_row), 1 + 5 * n)
    for j in range(n):
        s = carray(_p_f64(tab[j, 0]), N_STATE)
        p = carray(_p_f64(tab[j, 1]), N_PARAMS)
        d = s[S_ACC_T]
        if d > 0.0:
            row[1 + j] = s[S_TB_ACC] / d
            row[1 + n + j] = s[S_TM_ACC] / d
        else:
            row[1 + j] = 0.0
            row[1 + n + j] = 0.0
        s[S_TB_ACC] = 0.0
        s[S_TM_ACC] = 0.0
        s[S_ACC_T] = 0.0
        row[1 + 2 * n + j] = s[S_OMEGA]
        row[1 + 3 * n + j] = p[P_SCALE]
        row[1 + 4 * n + j] = p[P_ILIM]


class DeliveredRows:
    """The truth log's per-SYNC row for a fixed list of wheels in one numba call (by address):
    ``fill(row)`` writes row[1 : 1 + 5 n] as n :meth:`WheelPhysics.take_delivered` calls and the
    readouts would. ``row`` must be a C-contiguous float64 row of at least 1 + 5 n values."""

    def __init__(self, wheels):
        self.wheels = tuple(wheels)
        self.n = len(self.wheels)
        self._tab = np.array([[w._s.ctypes.data, w._p.ctypes.data] for w in self.wheels], dtype=np.int64)
        self._keep = tuple((w._s, w._p) for w in self.wheels)
        self._a_tab = self._tab.ctypes.data
        _take_delivered_row_at(self._a_tab, 0, self._tab.ctypes.data)     # load/compile now

    def fill(self, row_addr: int) -> None:
        _take_delivered_row_at(self._a_tab, self.n, row_addr)


# WheelAdvance's tables: addresses (int64) and constants (float64) per wheel
A_STATE, A_PARAMS, A_DELAY, A_NBUF, A_RNG, A_ANGLE = range(6)
K_DT, K_ANGLE_SCALE = range(2)


@kernel
def advance_wheels_at(a_tab, a_const, n, dt):
    """For each of n wheels: its physics by ``dt`` (:func:`advance_by`), then its angle
    accumulator (tab[j, A_ANGLE], one float64) by the trapezoid of the rotor speed over dt,
    times const[j, K_ANGLE_SCALE] (the emulated drive's 0x6064 counts Hall increments)."""
    tab = carray(_p_i64(a_tab), (n, 6))
    const = carray(_p_f64(a_const), (n, 2))
    for j in range(n):
        s = carray(_p_f64(tab[j, A_STATE]), N_STATE)
        w0 = s[S_OMEGA]
        advance_by(s, carray(_p_f64(tab[j, A_PARAMS]), N_PARAMS), carray(_p_f64(tab[j, A_DELAY]), (tab[j, A_NBUF], 2)),
                   carray(_p_u64(tab[j, A_RNG]), 1), dt, const[j, K_DT])
        acc = carray(_p_f64(tab[j, A_ANGLE]), 1)
        acc[0] = acc[0] + 0.5 * (w0 + s[S_OMEGA]) * dt * const[j, K_ANGLE_SCALE]


class WheelAdvance:
    """:func:`advance_wheels_at` for a fixed list of wheels and their angle accumulators
    (one-element float64 arrays): ``run(dt)``; ``const[j, K_ANGLE_SCALE]`` is the caller's."""

    def __init__(self, wheels, accumulators):
        self.wheels = tuple(wheels)
        self.n = len(self.wheels)
        self._tab = np.zeros((self.n, 6), dtype=np.int64)
        self.const = np.zeros((self.n, 2))
        for j, (w, acc) in enumerate(zip(self.wheels, accumulators)):
            a = w._addr
            self._tab[j] = (a[0], a[1], a[2], a[3], a[4], acc.ctypes.data)
            self.const[j, K_DT] = w.dt_s
        self._keep = tuple((w._delay, acc) for w, acc in zip(self.wheels, accumulators))
        self._args = (self._tab.ctypes.data, self.const.ctypes.data, self.n)
        advance_wheels_at(self._args[0], self._args[1], 0, 0.0)     # load now

    def run(self, dt: float) -> None:
        a = self._args
        advance_wheels_at(a[0], a[1], a[2], dt)


@kernel
def _simulate_kernel(s, p, delay, rng, mode, t_s, command, steps_between, out_v, out_i):
    n = t_s.shape[0]
    for k in range(n):
        out_v[k] = s[S_OMEGA_R]
        if p[P_TAUC] > 0.0:
            ci = s[S_IAVG]
        else:
            ci = s[S_I]
            if p[P_INOISE] > 0.0:
                ci += p[P_INOISE] * _gauss(rng)
        out_i[k] = ci
        s[S_MODE] = mode
        s[S_CMD] = command[k]
        if k + 1 < n:
            _advance_kernel(s, p, delay, rng, steps_between[k])


def simulate_log(truth: WheelTruth, mode, t_s, command, dt_s: float = 1e-3, seed: int = 0,
                 initial_speed_rad_s: float = 0.0):
    """Simulate a log: returns (measured_velocity_rad_s, measured_current_A) at the times t_s.

    Row k: the measurements are sampled at t_s[k], then command[k] (rad/s, A or N·m by ``mode``)
    is held until t_s[k+1] (what the wheel task logs: measurement from the last SYNC, command
    sent now). The interval between log times is split into whole steps of ≤ dt_s.
    """
    t = np.ascontiguousarray(t_s, dtype=np.float64)
    c = np.ascontiguousarray(command, dtype=np.float64)
    if t.ndim != 1 or c.shape != t.shape:
        raise ValueError("t_s and command must be 1-D arrays of the same length")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("t_s must be strictly increasing")
    m = _MODE_NAMES[mode] if isinstance(mode, str) else int(mode)
    ph = WheelPhysics(truth, dt_s=dt_s, seed=seed, initial_speed_rad_s=initial_speed_rad_s)
    gaps = np.diff(t) if t.size > 1 else np.zeros(0)
    steps = np.maximum(1, np.ceil(gaps / dt_s - 1e-9)).astype(np.int64)
    # use a per-interval step so that steps * step == gap exactly when gaps are uniform
    if steps.size and np.allclose(gaps, gaps[0]):
        step = gaps[0] / steps[0]
        ph._p[P_DT] = step
        nd = int(round(truth.transport_delay_s / step))
        ph._p[P_NDELAY] = nd
        ph._delay = np.zeros((nd + 1, 2))
        ph._bind()
    ph._delay[:, 0] = m
    ph._s[S_MODE] = m
    out_v = np.empty_like(t)
    out_i = np.empty_like(t)
    _simulate_kernel(ph._s, ph._p, ph._delay, ph._rng, m, t, c, np.append(steps, 0), out_v, out_i)
    return out_v, out_i
