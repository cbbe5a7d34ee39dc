"""Independent truth models for the identification tests: plain numpy and math, written from
the physics, importing nothing from ground/ or flightsw/ (so a shared mistake cannot hide).

wheel_log(): a drive with its wheel, run at a 1 kHz control tick (the drive's own loop):
  velocity mode: i = kp (c − ω_hall), kp = J / (K_t τ_v)          (P loop on the Hall speed)
  current mode:  i = dz(c) (current deadband)
  J Ω̇ = scale K_t(Ω) i + ripple(θ) − τ_c sign(Ω) − b Ω − c_b |Ω|^1.5 sign(Ω)   (torque held per tick)
  (K_t(Ω) = K_t (1 − |Ω|/Ω₀) with a droop, else K_t); θ̇ = Ω; reported speed: the Hall speed (rounded to a step q) through a first-order filter τ_f,
  sampled at the log times; reported current: i (+ a sensor offset) + noise. The command is
  applied ``delay_s`` late. ``alignment="own_row"`` writes in row k the measurement taken one
  period later, i.e. already reflecting row k's command (the other logging convention).

spacecraft_log(): a rigid body with N reaction wheels, RK4 at 0.05 s, commands held per 0.1 s
  log period: Ḣ = −ω × H + τ_ext, H = J ω + J_RW G Ω, J_RW Ω̇_i = −φ_i u_i − f_i(Ω_i), so the body
  receives G Φ u + Σ f_i ŝ_i; τ_ext from the chosen effects (constant, inertial-fixed (solar
  pressure over a short arc), a residual magnetic dipole m × B in the Earth's tilted-dipole
  field (IGRF-13 degree 1, turning with the Earth).
  Misalignment: the true spin axes differ from the nominal G; inertia error: the true J
  differs from the nominal. The log carries ω (+ white noise), the MRP, Ω (+ noise), the
  commanded u (before φ) and the ECI position.
"""
from __future__ import annotations

import math

import numpy as np

# nominal wheel (EC 60 flat class)
J_RW, K_T, TAU_V = 8.1e-5, 0.0525, 0.05
CURRENT_NOISE_A, SPEED_NOISE_RAD_S = 0.005, 0.01
TICK_S = 2.5e-4

# nominal spacecraft (journal case 1)
J_SC = np.diag([0.4333, 0.7042, 0.7042])
J_RW_SC = 5.7296e-5
_S3 = 1.0 / math.sqrt(3.0)
G_SC = np.array([[1, -1, 1, -1], [1, 1, -1, -1], [1, 1, 1, 1]], dtype=float) * _S3
MU = 3.986004418e14
A_ORBIT = 6878e3
INC = 0.8901
N_ORBIT = math.sqrt(MU / A_ORBIT ** 3)
OMEGA_NOISE_RAD_S = 1e-6


def wheel_command(mode: str, t: np.ndarray, wheel: int) -> np.ndarray:
    ph = 1.3 * wheel
    if mode == "velocity":
        bias = 90.0 if wheel % 2 else -90.0
        return (bias + 70 * np.sin(2 * np.pi * t / 130 + ph) + 12 * np.sin(2 * np.pi * t / 19 + ph)
                + 5 * np.sign(np.sin(2 * np.pi * t / 7.3 + ph)))
    return (0.45 * np.sin(2 * np.pi * t / 37 + ph) + 0.3 * np.sign(np.sin(2 * np.pi * t / 8.1 + ph))
            + 0.1 * np.sin(2 * np.pi * t / 2.9 + ph))


def _one_wheel(mode, t_log, cmd, e, rng, tick=TICK_S, means=False):
    """Simulate one wheel; returns (velocity, current) at t_log and at t_log + dt (own_row).
    means=True: also the interval means (velocity_mean, current_mean), entry j the mean over
    the period ending at sample j (the speed by the trapezoid rule over the ticks, the current
    held per tick; entry 0, which has no period before it, is sample 0), with the same noise
    draw as the samples."""
    dt = t_log[1] - t_log[0]
    n = t_log.size
    sub = int(round(dt / tick))
    h = dt / sub
    kp = J_RW / (K_T * TAU_V)
    tc = e.get("coulomb", 0.0)
    b = e.get("viscous", 0.0)
    cb = e.get("drag15", 0.0)                 # bearing drag c |Ω|^1.5
    scale = e.get("scale", 1.0)
    w_db = e.get("deadband", 0.0)
    delay = e.get("delay", 0.0)
    tf = e.get("filter", 0.0)
    q = e.get("quant", 0.0)
    rip_a, rip_k = e.get("ripple", (0.0, 0))
    i_off = e.get("current_offset", 0.0)
    droop = e.get("droop_speed", 0.0)         # K_t (1 − |Ω|/Ω₀): a back-EMF-like droop
    om = float(cmd[0]) if mode == "velocity" else (50.0 if cmd[0] >= 0 else -50.0)
    th = 0.0
    y = om
    vel = np.empty(n + 1)
    cur = np.empty(n + 1)
    c0 = float(cmd[0])
    i_now = 0.0 if mode == "velocity" else (c0 - w_db if c0 > w_db else (c0 + w_db if c0 < -w_db else 0.0))
    kd = int(round(delay / h))
    total = (n + 1) * sub
    c_tick = np.repeat(np.append(cmd, cmd[-1]), sub)
    c_tick = np.concatenate([np.full(kd, c_tick[0]), c_tick])[:total]
    vel_mean = np.empty(n + 1)
    cur_mean = np.empty(n + 1)
    acc_v = acc_c = 0.0
    for k in range(total):
        if k % sub == 0:
            j = k // sub
            vel[j] = y
            cur[j] = i_now + i_off
            # the period that ends here: acc_v holds y_start/2 + y_1 + ... + y_end
            vel_mean[j] = (acc_v - 0.5 * y) / sub if j else y
            cur_mean[j] = acc_c / sub + i_off if j else cur[j]
            acc_v, acc_c = 0.5 * y, 0.0
        c = c_tick[k]
        hall = om if q <= 0 else q * math.floor(om / q + 0.5)
        if mode == "velocity":
            i_now = kp * (c - hall)
        else:
            i_now = c - w_db if c > w_db else (c + w_db if c < -w_db else 0.0)
        acc_c += i_now
        kt = K_T * (1.0 - abs(om) / droop) if droop > 0 else K_T
        T = scale * kt * i_now + (rip_a * math.sin(rip_k * th) if rip_a else 0.0)
        s = 1.0 if om > 0 else (-1.0 if om < 0 else 0.0)
        if s == 0.0 and abs(T) <= tc:
            om_new = 0.0
        else:
            if s == 0.0:
                s = 1.0 if T > 0 else -1.0
            acc = (T - tc * s - b * om - cb * abs(om) ** 1.5 * s) / J_RW
            om_new = om + h * acc
            if om * om_new < 0 and abs(T) <= tc:
                om_new = 0.0
        th += 0.5 * (om + om_new) * h
        om = om_new
        hall_new = om if q <= 0 else q * math.floor(om / q + 0.5)
        y = hall_new if tf <= 0 else y + (hall_new - y) * (1.0 - math.exp(-h / tf))
        acc_v += y
    noise_v = rng.normal(0.0, SPEED_NOISE_RAD_S, n + 1)
    noise_c = rng.normal(0.0, CURRENT_NOISE_A, n + 1)
    vel += noise_v
    cur += noise_c
    if means:
        return vel, cur, vel_mean + noise_v, cur_mean + noise_c
    return vel, cur


def wheel_log(path, mode: str, effects: dict[int, dict], n_wheels: int = 3,
              duration_s: float = 200.0, dt_s: float = 0.05, seed: int = 0,
              alignment: str = "previous_row") -> None:
    """Write a wheel log (the identify format). effects: wheel -> {coulomb, viscous, drag15,
    scale, deadband, delay, filter, quant, ripple: (amplitude_Nm, harmonic), current_offset,
    droop_speed: Ω₀ of a torque constant K_t (1 − |Ω|/Ω₀)}."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, dt_s)
    cols = {"time_s": t}
    for i in range(1, n_wheels + 1):
        c = wheel_command(mode, t, i)
        vel, cur = _one_wheel(mode, t, c, effects.get(i, {}), rng)
        sl = slice(1, None) if alignment == "own_row" else slice(0, -1)
        name = "cmd_velocity_rad_s" if mode == "velocity" else "cmd_current_A"
        cols[f"rw{i}_{name}"] = c
        cols[f"rw{i}_velocity_rad_s"] = vel[sl]
        cols[f"rw{i}_current_A"] = cur[sl]
    _write(path, cols)


def wheel_model(path, mode: str) -> None:
    path.write_text(f"wheel:\n  command_mode: {mode}\n  inertia_kg_m2: {J_RW}\n"
                    f"  torque_constant_Nm_per_A: {K_T}\n  velocity_loop_time_constant_s: {TAU_V}\n"
                    "  effects: []\n")


def _write(path, cols):
    names = list(cols)
    data = np.column_stack([cols[k] for k in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.12g")


# ----- spacecraft -------------------------------------------------------------------------
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _dcm(s):
    """[BN] of an MRP."""
    ss = float(s @ s)
    S = np.array([[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]])
    return np.eye(3) + (8 * S @ S - 4 * (1 - ss) * S) / (1 + ss) ** 2


def _position(t):
    return A_ORBIT * np.array([math.cos(N_ORBIT * t), math.sin(N_ORBIT * t) * math.cos(INC),
                               math.sin(N_ORBIT * t) * math.sin(INC)])


# the Earth's dipole: the degree-1 Gauss coefficients of IGRF-13 (2020), nT, reference
# radius 6371.2 km; the Earth-fixed frame turns about z at the sidereal rate (Greenwich at
# x when t = 0)
_IGRF_G10, _IGRF_G11, _IGRF_H11 = -29404.8, -1450.9, 4652.5
_IGRF_A = 6371.2e3
_EARTH_RATE = 7.2921159e-5


def _b_field(r, t=0.0):
    """Tilted-dipole field (T) in ECI at time t: the potential a (a/r)² (g10 cos θ + (g11 cos φ
    + h11 sin φ) sin θ) is a³ (m·r)/r³ with m = (g11, h11, g10) Earth-fixed, so
    B = −∇V = (a/|r|)³ (3 (m·r̂) r̂ − m), m turned into ECI by the Earth's rotation angle."""
    th = _EARTH_RATE * t
    mE = np.array([_IGRF_G11, _IGRF_H11, _IGRF_G10])
    m = np.array([math.cos(th) * mE[0] - math.sin(th) * mE[1],
                  math.sin(th) * mE[0] + math.cos(th) * mE[1], mE[2]])
    rn = np.linalg.norm(r)
    rh = r / rn
    return 1e-9 * (_IGRF_A / rn) ** 3 * (3 * (m @ rh) * rh - m)


def sc_commands(t, bias=(40.0, -40.0, -40.0, 40.0)):
    """Open-loop wheel torques: sinusoids and steps that reverse the wheel speeds."""
    u = np.zeros((t.size, 4))
    for i in range(4):
        ph = 0.9 * i
        u[:, i] = (6e-4 * np.sin(2 * np.pi * t / 60 + ph) + 3e-4 * np.sign(np.sin(2 * np.pi * t / 23 + 2 * ph))
                   + 2e-4 * np.sin(2 * np.pi * t / 9 + ph))
    return u


def spacecraft_log(path, duration_s=1000.0, seed=0, phi=(1.0, 1.0, 0.5, 1.0), coulomb=None,
                   viscous=None, constant=None, inertial=None, dipole=None, spin_axes=None,
                   J_true=None, alignment="previous_row", omega_noise=OMEGA_NOISE_RAD_S,
                   bias=(40.0, -40.0, -40.0, 40.0), u_scale=1.0, hold_null_space=False,
                   speed_noise=SPEED_NOISE_RAD_S, torque_droop=None, torque_deadband=None,
                   wheel_speed="inertial", conventions=None) -> None:
    """Write a spacecraft log. coulomb/viscous: per-wheel arrays; constant: body torque;
    inertial: a torque fixed in ECI; dipole: residual dipole (A m²) in body; spin_axes: true
    3×N G; J_true: true inertia; torque_droop: per-wheel speed scale s_i (rad/s, None or inf:
    none) of a back-EMF-like droop, the wheel delivering φ_i u_i (1 − |Ω_i|/s_i) (outside
    the spacecraft vocabulary); torque_deadband: per-wheel width w (N·m) of a command
    deadband, the wheel delivering φ_i (u_i − w sign u_i) beyond it and nothing within.
    wheel_speed: the logged Ω is the wheel's absolute spin ("inertial") or its speed relative
    to the body ("relative", Ω − ĝᵢᵀω, as tachometers and most simulators log it).
    conventions: {path: (alignment, wheel_speed)} writes the one run under each of them
    (``path``, ``alignment`` and ``wheel_speed`` are then not used)."""
    rng = np.random.default_rng(seed)
    dt, sub = 0.1, 2
    h = dt / sub
    t = np.arange(0.0, duration_s, dt)
    n = t.size
    u = sc_commands(t) * u_scale
    nvec = np.array([1.0, -1.0, -1.0, 1.0]) / 2.0          # null space of the nominal G
    G = G_SC if spin_axes is None else np.asarray(spin_axes, float)
    J = J_SC if J_true is None else np.asarray(J_true, float)
    Ji = np.linalg.inv(J)
    phi = np.asarray(phi, float)
    tc = np.zeros(4) if coulomb is None else np.asarray(coulomb, float)
    bv = np.zeros(4) if viscous is None else np.asarray(viscous, float)
    droop = np.zeros(4) if torque_droop is None else 1.0 / np.asarray(torque_droop, float)
    dz = np.zeros(4) if torque_deadband is None else np.asarray(torque_deadband, float)

    def deriv(tt, x, uk):
        w, s, O = x[:3], x[3:6], x[6:]
        fr = tc * np.sign(O) + bv * O               # friction torque on each wheel (opposing)
        ud = np.sign(uk) * np.maximum(np.abs(uk) - dz, 0.0)
        wheel_acc = (-phi * ud * (1.0 - np.abs(O) * droop) - fr) / J_RW_SC
        tau = np.zeros(3)
        C = _dcm(s)
        if constant is not None:
            tau += constant
        if inertial is not None:
            tau += C @ np.asarray(inertial, float)
        if dipole is not None:
            tau += _cross(np.asarray(dipole, float), C @ _b_field(_position(tt), tt))
        H = J @ w + J_RW_SC * G @ O
        wdot = Ji @ (-_cross(w, H) - J_RW_SC * G @ wheel_acc + tau)
        ss = float(s @ s)
        B = (1 - ss) * np.eye(3) + 2 * np.array([[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]]) \
            + 2 * np.outer(s, s)
        return np.concatenate([wdot, 0.25 * B @ w, wheel_acc])

    x = np.concatenate([[0.0017, 0.0087, 0.0017], [0.0, 0.0, 0.0], np.asarray(bias, float)])
    X = np.empty((n + 1, 10))
    X[0] = x
    for k in range(n):
        if hold_null_space:
            # a speed hold: each wheel is commanded back to its bias speed (time constant 2 s),
            # so the speeds never reverse and friction never changes sign
            u[k] = u[k] + J_RW_SC * 0.5 * (x[6:] - np.asarray(bias, float))
        uk = u[k]
        # finer steps while a wheel is near a reversal (its friction torque switches sign)
        ns = sub * 5 if np.min(np.abs(x[6:])) < 4.0 else sub
        h = dt / ns
        for j in range(ns):
            tt = t[k] + j * h
            k1 = deriv(tt, x, uk)
            k2 = deriv(tt + h / 2, x + h / 2 * k1, uk)
            k3 = deriv(tt + h / 2, x + h / 2 * k2, uk)
            k4 = deriv(tt + h, x + h * k3, uk)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            ssq = float(x[3:6] @ x[3:6])
            if ssq > 1:
                x[3:6] = -x[3:6] / ssq
        X[k + 1] = x
    noise_w = rng.normal(0, omega_noise, (n, 3))
    noise_O = rng.normal(0, speed_noise, (n, 4))
    # one run, written under each convention asked for (the same trajectory, the same noise)
    for out, (align, speed) in (conventions or {path: (alignment, wheel_speed)}).items():
        # previous_row: row k has the state at t_k and the command applied from t_k on;
        # own_row: row k has the state at t_{k+1}, which already reflects row k's command
        S = X[1:] if align == "own_row" else X[:-1]
        cols = {"time_s": t}
        w = S[:, :3] + noise_w
        for a, name in enumerate("xyz"):
            cols[f"w{name}_rad_s"] = w[:, a]
        for a in range(3):
            cols[f"mrp{a + 1}"] = S[:, 3 + a]
        # the state's Ω is the wheel's absolute spin; relative to the body it is Ω − ĝᵢᵀω
        # (the true spin axes)
        O = (S[:, 6:] - S[:, :3] @ G if speed == "relative" else S[:, 6:]) + noise_O
        for i in range(4):
            cols[f"Omega{i + 1}_rad_s"] = O[:, i]
        for i in range(4):
            cols[f"u{i + 1}_Nm"] = u[:, i]
        tr = t + dt if align == "own_row" else t
        r = np.array([_position(tt) for tt in tr])
        for a, name in enumerate("xyz"):
            cols[f"r_{name}_m"] = r[:, a]
        _write(out, cols)


def spacecraft_model(path, effects_yaml: str = "[]") -> None:
    rows = ", ".join("[" + ", ".join(f"{v:.10g}" for v in row) + "]" for row in J_SC)
    axes = ", ".join("[" + ", ".join(f"{v:.10g}" for v in G_SC[:, i]) + "]" for i in range(4))
    path.write_text(f"inertia_kg_m2: [{rows}]\nwheels:\n  spin_axes: [{axes}]\n"
                    f"  inertia_kg_m2: {J_RW_SC}\n  max_torque_Nm: 0.02\n"
                    "  max_speed_rad_s: 1047.2\n"
                    f"effects: {effects_yaml}\n")


# ----- spacecraft with stick-slip friction --------------------------------------------------
STICK_J = np.diag([0.35, 0.55, 0.62])
STICK_J_RW = 1.0e-4
STICK_COULOMB_NM = 5.0e-4


def stickslip_commands(t, coast_wheels, speed0, seed=1, coulomb_Nm=STICK_COULOMB_NM):
    """Held torques (n, 4), N·m: sums of two sines (speed swings of about ±170 rad/s). The
    ``coast_wheels`` get stretches of zero command (|sum| below 6e-4 N·m: friction brings the
    wheel to rest, where it sticks until the command returns above the Coulomb level); the
    others also cancel their friction at their initial speed, so they stay far from zero."""
    rng = np.random.default_rng(seed)
    u = np.zeros((t.size, 4))
    for i in range(4):
        f1, f2 = rng.uniform(0.006, 0.012), rng.uniform(0.02, 0.05)
        p1, p2 = rng.uniform(0, 2 * np.pi, 2)
        x = 1e-3 * np.sin(2 * np.pi * f1 * t + p1) + 3e-4 * np.sin(2 * np.pi * f2 * t + p2)
        if i in coast_wheels:
            x = np.where(np.abs(x) < 6e-4, 0.0, x)
        else:
            x = x - coulomb_Nm * np.sign(speed0[i])
        u[:, i] = x
    return u


def stickslip_spacecraft_log(path, duration_s=600.0, coast_wheels=(0, 1), bias=450.0, seed=0,
                             omega_noise=1e-6, speed_noise=0.01, steps_per_sample=10,
                             coulomb_Nm=STICK_COULOMB_NM) -> dict:
    """A rigid body with four wheels whose friction is Coulomb with sticking (stiction).

    Per step h, wheel i with motor torque m_i (held over each 0.1 s log period), level c:
    moving, Ω_i ← Ω_i − h (m_i + c sgn Ω_i)/J_RW, and if that crosses zero while |m_i| ≤ c the
    wheel stops at zero and sticks (with |m_i| > c it goes through); at rest it stays while
    |m_i| ≤ c (friction holds the motor torque) and beyond that breaks away with
    J_RW Ω̇_i = −(m_i − c sgn m_i). Within a step the speed is linear, so the step is exact for
    the wheels; the torque a wheel puts on the body over it is what its rotor lost,
    −J_RW ΔΩ_i / h. Body: J ω̇ = −ω × (J ω + J_RW G Ω) + G τ and σ̇ = ¼ B(σ) ω by a midpoint
    step, shadow set past |σ| = 1. The log: 10 Hz ω (+ noise), σ, Ω (+ noise), the commanded
    u and the ECI position (the truth has no gravity gradient). Returns what the truth did:
    the fraction of samples each wheel was at rest, and its lowest |Ω|."""
    dt = 0.1
    h = dt / steps_per_sample
    t = np.arange(0.0, duration_s + dt / 2, dt)
    n = t.size
    O = np.array([0.0 if i in coast_wheels else (bias if i % 2 == 0 else -bias) for i in range(4)])
    u = stickslip_commands(t, coast_wheels, O.copy(), seed + 1, coulomb_Nm)
    J, Ji, G, jrw, c = STICK_J, np.linalg.inv(STICK_J), G_SC, STICK_J_RW, coulomb_Nm
    w, s = np.array([1e-3, -2e-3, 1.5e-3]), np.zeros(3)
    W, S, OM = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4))
    for k in range(n):
        W[k], S[k], OM[k] = w, s, O
        m = u[k]
        am = np.abs(m) <= c
        for _ in range(steps_per_sample):
            moving = O != 0.0
            O2 = np.where(moving, O - h * (m + c * np.sign(O)) / jrw, 0.0)
            O2 = np.where(moving & (O2 * O < 0.0) & am, 0.0, O2)           # stops and sticks
            O2 = np.where(~moving & ~am, -h * (m - c * np.sign(m)) / jrw, O2)  # breaks away
            tau = -jrw * (O2 - O) / h
            O = O2
            Gt = G @ tau
            wd = Ji @ (Gt - _cross(w, J @ w + jrw * (G @ O)))
            wm = w + 0.5 * h * wd
            wd = Ji @ (Gt - _cross(wm, J @ wm + jrw * (G @ O)))
            ss = float(s @ s)
            B = (1 - ss) * np.eye(3) + 2 * np.array([[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]]) \
                + 2 * np.outer(s, s)
            s = s + 0.25 * h * (B @ wm)
            w = w + h * wd
            ss = float(s @ s)
            if ss > 1.0:
                s = -s / ss
    rng = np.random.default_rng(seed)
    cols = {"time_s": t}
    wn = W + rng.normal(0, omega_noise, W.shape)
    for a, name in enumerate("xyz"):
        cols[f"w{name}_rad_s"] = wn[:, a]
    for a in range(3):
        cols[f"mrp{a + 1}"] = S[:, a]
    On = OM + rng.normal(0, speed_noise, OM.shape)
    for i in range(4):
        cols[f"Omega{i + 1}_rad_s"] = On[:, i]
    for i in range(4):
        cols[f"u{i + 1}_Nm"] = u[:, i]
    r = np.array([_position(tt) for tt in t])
    for a, name in enumerate("xyz"):
        cols[f"r_{name}_m"] = r[:, a]
    _write(path, cols)
    return {"at_rest_fraction": [float(np.mean(OM[:, i] == 0.0)) for i in range(4)],
            "min_abs_speed": [float(np.abs(OM[:, i]).min()) for i in range(4)]}


def stickslip_model(path) -> None:
    """The model of stickslip_spacecraft_log's spacecraft, no effect declared."""
    rows = ", ".join("[" + ", ".join(f"{v:.10g}" for v in row) + "]" for row in STICK_J)
    axes = ", ".join("[" + ", ".join(f"{v:.10g}" for v in G_SC[:, i]) + "]" for i in range(4))
    path.write_text(f"inertia_kg_m2: [{rows}]\nwheels:\n  spin_axes: [{axes}]\n"
                    f"  inertia_kg_m2: {STICK_J_RW}\n  max_torque_Nm: 0.02\n"
                    "  max_speed_rad_s: 1047.2\neffects: []\n")
