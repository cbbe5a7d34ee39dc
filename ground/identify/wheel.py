"""Wheel level: the wheel model being corrected, simulated from the log's commands.

This is the identification's own model of a drive and its wheel (not the emulator's truth).
State: the true speed Ω, the reported-speed filter state y. Inputs: the commanded velocity
(rad/s) or current (A) of the log, held between samples (zero-order hold), applied
``delay_s`` late. Each log interval is split into ``SUBSTEPS`` substeps; a substep uses the
exact average of the delayed held command over it (so the output is smooth in the delay).

Velocity mode (the drive's velocity loop, first order with time constant τ_v: a P loop on
the Hall speed ω_h with gain J/(K_t·τ_v), so that without effects Ω̇ = (c − Ω)/τ_v):
    i = J·(c − ω_h)/(K_t·τ_v),   J·Ω̇ = scale·K_t·i − τ_c·sign(Ω) − b·Ω   (exact per substep)
    reported current i (friction shows as a speed offset and a current offset)
Current mode (torque = K_t·I):
    I = dz(c) with dz(c) = sign(c)·max(|c| − w, 0)      (current deadband)
    J·Ω̇ = scale·K_t·I − τ_c·sign(Ω) − b·Ω   (forward Euler per substep; a wheel at rest
    stays at rest while |scale·K_t·I| ≤ τ_c, and a speed crossing zero under that condition
    sticks at zero), reported current I.
Hall speed ω_h = Ω rounded to a multiple of ``step_rad_s`` (``speed_quantization``); reported
speed y' = (ω_h − y)/τ_f (``speed_filter``, exact for ω_h linear over a substep). The sample at t_k is the state at t_k.

Fit: the engine fits the simulated reported speed and current to the measured ones (output
error, one unknown noise variance per channel); the initial speed is a base parameter.
"""
from __future__ import annotations

import math

import numpy as np
from flightsw.kernels import kernel

from ground.identify.engine import Term

SUBSTEPS = 4
# multiple shooting: the speed is re-started every restart_rows(N) rows (see WheelModelSim.shoot)
RESTART_MIN_ROWS = 50
PAD = 3                    # periods the model runs past the log's end (see WheelModelSim)
LATTICE_SAMPLES = 8000     # the lattice scan looks at the first samples only (plenty)
# parameter vector layout of the kernel
P_COULOMB, P_VISCOUS, P_DEADBAND, P_DELAY, P_FILTER, P_SCALE, P_QUANT, P_LOOP = range(8)
# discovered terms (not in the effect table: offered when a residual's signature asks for them)
P_TORQUE_I_OMEGA, P_CURRENT_OFFSET, P_DRAG2 = range(8, 11)
N_P = 11
P_INDEX = {
    ("coulomb_friction", "torque_Nm"): P_COULOMB,
    ("viscous_friction", "coefficient_Nm_s_per_rad"): P_VISCOUS,
    ("current_deadband", "width_A"): P_DEADBAND,
    ("transport_delay", "delay_s"): P_DELAY,
    ("speed_filter", "time_constant_s"): P_FILTER,
    ("torque_scale", "scale"): P_SCALE,
    ("speed_quantization", "step_rad_s"): P_QUANT,
}
OFF = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
DISCOVERED_INDEX = {
    ("discovered_torque_current_speed", "coefficient_Nm_per_A_rad_s"): P_TORQUE_I_OMEGA,
    ("discovered_current_offset", "offset_A"): P_CURRENT_OFFSET,
    ("discovered_quadratic_drag", "coefficient_Nm_s2_per_rad2"): P_DRAG2,
}
# the effects offered under a loop with integral action too. Not torque_scale: there it only
# scales the reported current, which a current sensor's gain error does as well
LOOP_SENSITIVE = ("coulomb_friction", "viscous_friction")
# the effects whose meaning depends on the loop kind (one kind per wheel: ``compatible``)
LOOP_DEPENDENT = LOOP_SENSITIVE + ("torque_scale",)
REVERSAL_MIN = 0.05     # share of rows of each speed sign for a Coulomb under integral action
# P_LOOP (velocity mode, not an effect): 1 = the drive's velocity loop has integral action
# that holds the speed response to the command at the nominal first order whatever the
# friction and torque constant: friction and a torque scale then show in the current only,
# i = (J (c − ω_h)/τ_v + τ_c sign(Ω) + b Ω) / (scale·K_t). 0 = the P loop above, where
# they show as a speed offset too. A clean log cannot tell them apart (both are the
# nominal model), so the kind is chosen with the effect that needs it (each friction and
# scale candidate comes in both kinds) and reported as the ``velocity_loop`` convention.


@kernel
def _cum(t, c, out):
    out[0] = 0.0
    for k in range(1, t.size):
        out[k] = out[k - 1] + c[k - 1] * (t[k] - t[k - 1])


@kernel
def _C(tau, t, c, cc, k):
    """∫_{t0}^{tau} of the held command, searching from index k (monotone); returns (C, k)."""
    n = t.size
    if tau <= t[0]:
        return c[0] * (tau - t[0]), 0
    while k + 1 < n and t[k + 1] <= tau:
        k += 1
    while k > 0 and t[k] > tau:
        k -= 1
    return cc[k] + c[k] * (tau - t[k]), k


@kernel
def _current_mode_step(om, T, k_abs, tau_c, b, J, h):
    """One substep of J·Ω̇ = T + k_abs·|Ω| − τ_c·sign(Ω) − b·Ω with T and k_abs held: exact
    (within a sign of Ω the equation is affine in Ω: Ω̇ = a·Ω + g); the zero crossing is
    located and the friction sign switched there; a wheel whose torque cannot overcome τ_c
    sticks."""
    rem = h
    for _ in range(3):
        if om == 0.0:
            if abs(T) <= tau_c:
                return 0.0
            s = 1.0 if T > 0.0 else -1.0
        else:
            s = 1.0 if om > 0.0 else -1.0
        a = (k_abs * s - b) / J
        g = (T - tau_c * s) / J
        if abs(a * rem) < 1e-9:
            om_new = om + rem * (a * om + g)
            t_zero = -om / (a * om + g) if (a * om + g) != 0.0 else -1.0
        else:
            e = math.exp(a * rem)
            om_new = om * e + g * (e - 1.0) / a
            ratio = (g / a) / (om + g / a) if (om + g / a) != 0.0 else -1.0
            t_zero = math.log(ratio) / a if ratio > 0.0 else -1.0
        if om != 0.0 and om_new * om < 0.0 and t_zero > 0.0:
            # crosses zero at t_zero; continue from rest with the remaining time
            rem -= t_zero
            om = 0.0
            continue
        if om != 0.0 and om_new * om < 0.0:
            return 0.0
        return om_new
    return om


@kernel
def simulate_kernel(t, c, cc, p, omega0, J, Kt, tau_v, current_mode, substeps, vel_out, cur_out,
                    vel_sub, cur_sub, cur_start, y_meas, restart_rows, window_rows, read_s,
                    phi_sub, phi_out):
    n = t.size
    # the substep trajectories are written only when the caller keeps them (a readout that
    # is not the rows' own samples reads them; size-1 arrays: not kept, see WheelModelSim)
    keep = vel_sub.size > 1
    tau_c = p[0]
    b = p[1]
    w = p[2]
    d = p[3]
    tf = p[4]
    sc = p[5]
    q = p[6]
    li = p[7]
    kiw = p[8]
    ioff = p[9]
    kd2 = p[10]
    om = omega0
    y = omega0
    cur = 0.0
    ka = 0
    kb = 0
    if q > 0.0:
        y = q * math.floor(y / q + 0.5)
    hprev = y
    vel_out[0] = y
    vel_sub[0] = y
    # the sensitivity of the state (φ: speed, φ_h: Hall speed, φ_y: reported speed) to a
    # change of the speed at the last re-start, linearised along the trajectory
    phi = 1.0
    phi_h = 1.0
    phi_y = 1.0
    phi_sub[0] = 1.0
    phi_out[0] = 1.0
    # current at t0: the first substep's value is used (computed below and back-filled)
    for k in range(n - 1):
        if restart_rows > 0 and 0 < k < y_meas.size and k % restart_rows == 0:
            # re-start: the state moved by the mean speed residual of the last rows read
            # out by now (the model's speed read at t_j + read_s, interpolated on the
            # substeps; at t_k itself the state)
            acc_r = 0.0
            cnt = 0
            i = k
            j = k
            while j >= 0 and cnt < window_rows:
                tau = t[j] + read_s
                if t[0] <= tau <= t[k]:
                    while i > 0 and t[i] > tau:
                        i -= 1
                    if i >= k:
                        v = y
                    elif not keep:
                        # (no substeps kept: the default read-out, between the rows' samples)
                        f = (tau - t[i]) / (t[i + 1] - t[i])
                        v = vel_out[i] * (1.0 - f) + vel_out[i + 1] * f
                    else:
                        hh = (t[i + 1] - t[i]) / substeps
                        u = (tau - t[i]) / hh
                        js = min(int(u), substeps - 1)
                        f = u - js
                        v = (vel_sub[i * substeps + js] * (1.0 - f)
                             + vel_sub[i * substeps + js + 1] * f)
                    acc_r += y_meas[j] - v
                    cnt += 1
                j -= 1
            if cnt > 0:
                dlt = acc_r / cnt
                om += dlt
                y += dlt
                hprev += dlt
                if keep:
                    vel_sub[k * substeps] = y
                vel_out[k] = y
            phi = 1.0
            phi_h = 1.0
            phi_y = 1.0
            phi_out[k] = 1.0
            if keep:
                phi_sub[k * substeps] = 1.0
        h = (t[k + 1] - t[k]) / substeps
        B = sc / tau_v + b / J
        eB = math.exp(-B * h)
        ef = math.exp(-h / tf) if tf > 0.0 else 0.0
        for j in range(substeps):
            a = t[k] + j * h
            Ca, ka = _C(a - d, t, c, cc, ka)
            Cb, kb = _C(a + h - d, t, c, cc, kb)
            cbar = (Cb - Ca) / h
            if current_mode == 0:
                # P velocity loop: i = J (c − ω_h) / (K_t τ_v), J Ω̇ = scale K_t i − τ_f
                wh0 = om if q <= 0.0 else q * math.floor(om / q + 0.5)
                if keep:
                    cur_start[k * substeps + j] = J * (cbar - wh0) / (Kt * tau_v) + ioff
                s = 1.0 if om > 0.0 else (-1.0 if om < 0.0 else 0.0)
                if li > 0.0:
                    # integral action: the nominal first-order speed response; the loop
                    # supplies what friction takes, through the true torque constant
                    ev = math.exp(-h / tau_v)
                    om_new = cbar + (om - cbar) * ev
                    phi *= ev
                    wh = om_new if q <= 0.0 else q * math.floor(om_new / q + 0.5)
                    s1 = 1.0 if om_new > 0.0 else (-1.0 if om_new < 0.0 else 0.0)
                    cur = (J * (cbar - wh) / tau_v + tau_c * s1 + b * om_new) / (sc * Kt)
                    if keep:
                        cur_start[k * substeps + j] = (J * (cbar - wh0) / tau_v + tau_c * s
                                                       + b * om) / (sc * Kt) + ioff
                else:
                    A = sc * cbar / tau_v - (tau_c * s + kd2 * om * abs(om)) / J
                    om_new = A / B + (om - A / B) * eB
                    if kd2 != 0.0:
                        phi *= eB - (1.0 - eB) / B * 2.0 * kd2 * abs(om) / J
                    else:
                        phi *= eB
                    wh = om_new if q <= 0.0 else q * math.floor(om_new / q + 0.5)
                    cur = J * (cbar - wh) / (Kt * tau_v)
            else:
                if cbar > w:
                    cur = cbar - w
                elif cbar < -w:
                    cur = cbar + w
                else:
                    cur = 0.0
                if keep:
                    cur_start[k * substeps + j] = cur + ioff
                # discovered torque terms: a torque ∝ I·|Ω| (a droop or rise of the torque
                # constant with speed) and a quadratic drag, held over the substep
                T = sc * Kt * cur - kd2 * om * abs(om)
                om_new = _current_mode_step(om, T, kiw * cur, tau_c, b, J, h)
                if om_new == 0.0:
                    phi = 0.0
                else:
                    a_lin = (kiw * cur * (1.0 if om_new > 0.0 else -1.0) - b
                             - 2.0 * kd2 * abs(om)) / J
                    phi *= math.exp(a_lin * h)
            hn = om_new if q <= 0.0 else q * math.floor(om_new / q + 0.5)
            if tf > 0.0:
                # exact for a (Hall) speed linear over the substep
                g = (hn - hprev) / h
                y = hn - g * tf + (y - hprev + g * tf) * ef
                gp = (phi - phi_h) / h
                phi_y = phi - gp * tf + (phi_y - phi_h + gp * tf) * ef
            else:
                y = hn
                phi_y = phi
            hprev = hn
            phi_h = phi
            om = om_new
            if keep:
                vel_sub[k * substeps + j + 1] = y
                cur_sub[k * substeps + j] = cur + ioff
                phi_sub[k * substeps + j + 1] = phi_y
            if k == 0 and j == 0:
                cur_out[0] = cur + ioff
        vel_out[k + 1] = y
        phi_out[k + 1] = phi_y
        cur_out[k + 1] = cur + ioff


def substep_integrals(y, h, substeps):
    """∫ of the substep trajectory ``y`` (nodes; ``h`` the substep lengths) over each substep.
    Each substep is integrated by the parabola through it and a neighbour of the same period
    (forward, or backward for a period's last substep), never across a row's time, where the
    command steps and the speed has a kink. The trapezoid rule, exact only where the speed is
    linear, is 0.5 % off on a velocity loop's exponential at 4 substeps per period (τ_v = one
    period): 0.04 rad/s on a period mean after a 10 rad/s step, four times a 0.01 rad/s noise."""
    y = np.asarray(y, dtype=float)
    m = y.size - 1
    if m < 2 or substeps < 2:
        return 0.5 * (y[1:] + y[:-1]) * h
    a, b, c = y[:-2], y[1:-1], y[2:]
    q = np.empty(m)
    q[:-1] = 5.0 * a + 8.0 * b - c               # forward, substep j = 0 … m−2
    back = -a + 8.0 * b + 5.0 * c                # backward, substep j = 1 … m−1 (index j−1)
    q[substeps - 1::substeps] = back[substeps - 2::substeps]    # a period's last substep
    q[-1] = back[-1]                             # (and the log's last: no node beyond it)
    return q * h / 12.0


def window_geometry(x_end, T, tf, m):
    """Where the windows [x − T, x] of ``window_mean`` fall on the nodes ``tf`` (``m``
    substeps): computed once per read-out (the rows and the grid do not change between runs)."""
    def locate(x):
        j = np.clip(np.searchsorted(tf, x, side="right") - 1, 0, m - 1)
        frac = np.clip((x - tf[j]) / (tf[j + 1] - tf[j]), 0.0, 1.0)
        lo = np.flatnonzero(x < tf[0])
        hi = np.flatnonzero(x > tf[-1])
        return j, frac, lo, x[lo] - tf[0], hi, x[hi] - tf[-1]
    e1, e2 = locate(x_end - T), locate(x_end)
    span = e2[0] - e1[0]
    S = int(np.bincount(np.maximum(span, 0)).argmax()) if span.size else 0
    if 0 < S <= m:
        usual, rest = np.flatnonzero(span == S), np.flatnonzero(span != S)
    else:
        usual, rest = np.zeros(0, dtype=int), np.arange(span.size)
    return e1, e2, S, usual, rest


def window_mean(x_end, T, tf, q, first, last, ramp0=0.0, geometry=None):
    """Mean over [x − T, x] (each x in ``x_end``) of a trajectory on the nodes ``tf`` whose
    substep integrals are ``q``: the whole substeps inside summed directly (a sliding sum of
    the usual number of them), the two partial ones by their share (linear in the integral,
    as np.interp of it). Not the difference of a cumulative sum from the log's start: that
    carries the start-to-here integral's rounding (3.6e-11 rad/s per rad/s of initial speed
    on the second half of a 150 s log), which a fit on that half reads as the initial speed's
    sensitivity on rows it cannot reach (it sent it to −2.8e5 rad/s). Beyond the nodes:
    ``first`` / ``last`` held, plus before the first node a ramp of slope ``ramp0``.
    ``geometry``: ``window_geometry`` of these windows, if kept."""
    m = q.size
    e1, e2, S, usual, rest = geometry or window_geometry(x_end, T, tf, m)

    def part(e):
        j, frac, lo, d0, hi, d1 = e
        p = frac * q[j]
        if lo.size:          # below the first node: the integral from it (negative)
            p[lo] = first * d0 + 0.5 * ramp0 * d0 * d0
        if hi.size:          # above the last: from node m − 1
            p[hi] = q[j[hi]] + last * d1
        return p
    total = part(e2) - part(e1)
    if usual.size:
        slide = np.convolve(q, np.ones(S), mode="valid")       # slide[i] = q[i] + … + q[i+S−1]
        total[usual] += slide[np.minimum(e1[0][usual], slide.size - 1)]
    for i in rest:
        total[i] += q[e1[0][i]:e2[0][i]].sum()
    return total / T


class Readout:
    """How the log's measured columns are taken from the model's trajectory (conventions).

    ``vel_offset_s``: the speed of row k is the model's at t_k + offset (0: at the row's time;
    one period: the row already holds the measurement taken one period later, so it reflects
    its own row's command); ``vel_mean``: the mean over the period ending there instead of a
    sample. ``cur_offset_s`` / ``cur_mean``: the same for the current (the current of the
    substep ending at t_k + offset; the mean over the period ending there). All zero/False:
    the model's samples at the rows (the project's own logs)."""
    __slots__ = ("vel_offset_s", "vel_mean", "cur_offset_s", "cur_mean")

    def __init__(self, vel_offset_s=0.0, vel_mean=False, cur_offset_s=0.0, cur_mean=False):
        self.vel_offset_s, self.vel_mean = float(vel_offset_s), bool(vel_mean)
        self.cur_offset_s, self.cur_mean = float(cur_offset_s), bool(cur_mean)

    @property
    def default(self) -> bool:
        return (self.vel_offset_s == 0.0 and not self.vel_mean and self.cur_offset_s == 0.0
                and not self.cur_mean)


def restart_rows(n: int) -> int:
    """Rows per shooting segment of an N-row fit: √N (at least ``RESTART_MIN_ROWS``; a log
    shorter than two segments is simulated open loop). Each segment's initial speed is a
    fitted state: √N of them, a share 1/√N of the data, and the −1/K autocorrelation they
    leave in a white residual adds about LAGS·N/K² = LAGS to a Ljung–Box statistic at most
    (measured: a quarter of that)."""
    k = max(RESTART_MIN_ROWS, int(round(math.sqrt(max(n, 1)))))
    return k if n >= 2 * k else 0


PLANS_KEPT = 8      # read-out plans kept per model (the conventions' scans read many once)


def _remember(cache: dict, key, plan) -> None:
    """Keep ``plan`` under ``key``, forgetting the oldest beyond ``PLANS_KEPT``."""
    if len(cache) >= PLANS_KEPT:
        del cache[next(iter(cache))]
    cache[key] = plan


class WheelModelSim:
    """The identification's wheel model for one wheel of a log."""

    def __init__(self, t_s, cmd, mode, J, Kt, tau_v, substeps=SUBSTEPS, keep_substeps=True):
        # keep_substeps=False: the substep trajectories (and their times) are not kept, 25 → 5
        # floats a row; only the default readout (the rows' own samples) can then be read
        t_s = np.asarray(t_s, dtype=float)
        cmd = np.asarray(cmd, dtype=float)
        self.n = t_s.size
        # the model runs PAD periods past the log's last row (its command held), so that a
        # readout offset up to that far reads the model, not an extrapolation; the rows'
        # outputs are the first n samples (the same as without the padding: the model is causal)
        if t_s.size > 1:
            T0 = float(np.median(np.diff(t_s)))
            t_s = np.concatenate([t_s, t_s[-1] + T0 * np.arange(1, PAD + 1)])
            cmd = np.concatenate([cmd, np.full(PAD, cmd[-1])])
        self.t = np.ascontiguousarray(t_s)
        self.c = np.ascontiguousarray(cmd)
        self.cc = np.empty_like(self.t)
        _cum(self.t, self.c, self.cc)
        self.mode = 1 if mode == "current" else 0
        self.J, self.Kt, self.tau_v, self.substeps = float(J), float(Kt), float(tau_v), substeps
        self.vel = np.empty_like(self.t)
        self.cur = np.empty_like(self.t)
        self.keep_substeps = bool(keep_substeps)
        n_sub = max(self.t.size - 1, 0) * substeps if keep_substeps else 0
        self.vel_sub = np.empty(n_sub + 1)
        self.cur_sub = np.empty(max(n_sub, 1))       # the current at each substep's end
        self.cur_start = np.empty(max(n_sub, 1))     # ... and just after its start
        # substep times and lengths (the trajectory the readout samples)
        if keep_substeps:
            h = np.diff(self.t) / substeps
            self.t_sub = np.concatenate([(self.t[:-1, None] + h[:, None] * np.arange(substeps)).ravel(),
                                         self.t[-1:]]) if self.t.size > 1 else self.t.copy()
            self.h_sub = np.repeat(h, substeps)
        self.period = float(np.median(np.diff(self.t))) if self.t.size > 1 else 1.0
        self.readout = Readout()
        # re-starts (multiple shooting): every ``restart_rows`` rows the state is moved by the
        # mean speed residual of the last ``window_rows`` rows against ``y_meas``; 0: open loop
        self.y_meas = np.zeros(0)
        self.restart_rows, self.window_rows = 0, 0
        self.phi_sub = np.empty(n_sub + 1)     # the read-out speed's sensitivity (see shoot)
        self.phi_out = np.empty_like(self.t)     # ... at the rows

    def run(self, p, omega0, restart=True):
        ro = self.readout
        read_s = ro.vel_offset_s - (0.5 * self.period if ro.vel_mean else 0.0)
        simulate_kernel(self.t, self.c, self.cc, p, float(omega0), self.J, self.Kt, self.tau_v,
                        self.mode, self.substeps, self.vel, self.cur, self.vel_sub, self.cur_sub,
                        self.cur_start, self.y_meas, self.restart_rows if restart else 0,
                        self.window_rows, read_s, self.phi_sub, self.phi_out)
        if ro.default:
            return self.vel[: self.n], self.cur[: self.n]
        if not self.keep_substeps:
            raise RuntimeError("this model keeps no substep trajectories: only the default "
                               "readout can be read")
        return self.read(self.vel_sub, self.cur_sub, ro, self.cur_start)

    def shoot(self, vel, y):
        """The speed ``vel`` of the last run with each re-started segment's initial speed
        fitted to the measured ``y`` (linearised: the segment's read-out sensitivity times the
        least-squares shift; the first segment's is the base parameter)."""
        K = self.restart_rows
        if K <= 0 or vel.size <= K:
            return vel
        ro = self.readout
        n = vel.size
        if ro.default:
            # segment k is rows kK … kK + K − 1: sums by reduceat, no segment index kept
            # (a long log's fit holds a million rows), one row-sized temporary
            S = self.phi_out[:n]
            starts = np.arange(0, n, K)
            r = np.subtract(y, vel)
            r *= S
            num = np.add.reduceat(r, starts)
            np.multiply(S, S, out=r)
            den = np.add.reduceat(r, starts)
            d = np.where(den > 1e-9, num / np.maximum(den, 1e-300), 0.0)
            d[0] = 0.0
            np.multiply(np.repeat(d, K)[:n], S, out=r)
            r += vel
            return r
        S = self._read_vel(self.phi_sub, ro, self.t[:n], self.t_sub, self.period, self.h_sub)
        read_s = ro.vel_offset_s - (0.5 * self.period if ro.vel_mean else 0.0)
        key = (read_s, n, K)
        if getattr(self, "_seg_key", None) != key:
            i = np.clip(np.searchsorted(self.t, self.t[:n] + read_s + 1e-9 * self.period,
                                        side="right") - 1, 0, None)
            self._seg, self._seg_key = i // K, key
        seg = self._seg
        r = y - vel
        num = np.bincount(seg, S * r)
        den = np.bincount(seg, S * S)
        d = np.where(den > 1e-9, num / np.maximum(den, 1e-300), 0.0)
        d[0] = 0.0
        return vel + d[seg] * S

    def read(self, vel_sub, cur_sub, ro, cur_start, rows=None, need=(True, True)):
        """(speed, current) at the rows from substep trajectories, by the readout ``ro``
        (the first ``rows`` rows only, if given; a channel not in ``need`` comes back None)."""
        t, tf, T = self.t[: self.n if rows is None else min(rows, self.n)], self.t_sub, self.period
        h = self.h_sub
        if rows is not None and rows < self.n:
            # only the trajectory the first rows can read (PAD periods beyond them)
            k = min((t.size + PAD) * self.substeps, cur_sub.size)
            vel_sub, cur_sub, cur_start, tf, h = (vel_sub[: k + 1], cur_sub[:k], cur_start[:k],
                                                 tf[: k + 1], h[:k])
        vel = self._read_vel(vel_sub, ro, t, tf, T, h) if need[0] else None
        cur = self._read_cur(cur_sub, ro, cur_start, t, tf, T, h) if need[1] else None
        return vel, cur

    def _geometry(self, key, x, T, tf, m):
        """``window_geometry`` kept per read-out (the last 8: the conventions' scans read many
        read-outs once each)."""
        cache = self.__dict__.setdefault("_windows", {})
        k = key + (x.size, tf.size, m)
        g = cache.get(k)
        if g is None:
            g = window_geometry(x, T, tf, m)
            _remember(cache, k, g)
        return g

    def _plan(self, key, x, tf):
        """Linear interpolation on ``tf`` at ``x``, planned once per read-out (the grid and the
        read-out times do not change between runs): (index, weight, below, above)."""
        cache = self.__dict__.setdefault("_plans", {})
        k = key + (x.size, tf.size)
        plan = cache.get(k)
        if plan is None:
            j = np.clip(np.searchsorted(tf, x, side="right") - 1, 0, tf.size - 2)
            f = np.clip((x - tf[j]) / (tf[j + 1] - tf[j]), 0.0, 1.0)
            lo, hi = x < tf[0], x > tf[-1]
            plan = (j, f, (lo, x[lo] - tf[0]) if lo.any() else None,
                    (hi, x[hi] - tf[-1]) if hi.any() else None)
            _remember(cache, k, plan)
        return plan

    @staticmethod
    def _at(plan, f, slope0=None, slope1=None):
        """``f`` interpolated by ``plan``; beyond the grid's ends extended with the slopes
        (None: held at the end value, as np.interp does)."""
        j, w, lo, hi = plan
        y = f[j] + w * (f[j + 1] - f[j])
        if lo is not None and slope0 is not None:
            y[lo[0]] = f[0] + lo[1] * slope0
        if hi is not None and slope1 is not None:
            y[hi[0]] = f[-1] + hi[1] * slope1
        return y

    def _read_vel(self, vel_sub, ro, t, tf, T, h):
        if ro.vel_mean:
            # before the log's first row the first row's command is taken as held (as it is
            # after the last): a velocity loop then sits at its speed, a current-mode wheel
            # ramps along its first substep's slope (20 rad/s in a period), so a row whose
            # period reaches before the log (the first row of an interval-mean log) is the
            # mean of that ramp, not of a constant speed
            s0 = (vel_sub[1] - vel_sub[0]) / h[0] if self.mode == 1 and h.size else 0.0
            q = substep_integrals(vel_sub, h, self.substeps)
            x = t + ro.vel_offset_s
            vel = window_mean(x, T, tf, q, vel_sub[0], vel_sub[-1], s0,
                              self._geometry(("vel", ro.vel_offset_s), x, T, tf, q.size))
        elif ro.vel_offset_s != 0.0:
            vel = self._at(self._plan(("vel", ro.vel_offset_s), t + ro.vel_offset_s, tf), vel_sub)
        else:
            vel = vel_sub[: (t.size - 1) * self.substeps + 1: self.substeps].copy()
        return vel

    def _read_cur(self, cur_sub, ro, cur_start, t, tf, T, h):
        # the current within a substep: linear from just after its start to its end (exact
        # in current mode, where it is constant; in velocity mode the loop's current follows
        # the speed, nearly linear over a substep); a sample at τ is left-continuous (at 0:
        # the kernel's cur_out, the current just before the row's time)
        if ro.cur_mean:
            x = t + ro.cur_offset_s
            cur = window_mean(x, T, tf, 0.5 * (cur_start + cur_sub) * h, cur_start[0],
                              cur_sub[-1], 0.0,
                              self._geometry(("cur", ro.cur_offset_s), x, T, tf, cur_sub.size))
        else:
            cache = self.__dict__.setdefault("_plans", {})
            key = ("cur", ro.cur_offset_s, t.size, tf.size, cur_sub.size)
            plan = cache.get(key)
            if plan is None:
                # (a hair before τ: a stated whole number of periods lands on a substep's end,
                # where t_k + offset in floating point may fall either side of it)
                tau = t + ro.cur_offset_s - 1e-9 * T
                j = np.clip(np.searchsorted(tf, tau, side="left") - 1, 0, cur_sub.size - 1)
                plan = (j, np.clip((tau - tf[j]) / h[j], 0.0, 1.0))
                _remember(cache, key, plan)
            j, f = plan
            cur = cur_start[j] + f * (cur_sub[j] - cur_start[j])
        return cur


def params_from_effects(effects) -> np.ndarray:
    """Kernel parameter vector from [{name, parameters}] (declared effects of one wheel)."""
    p = OFF.copy()
    for e in effects:
        name = e["name"] if isinstance(e, dict) else e.name
        pars = e["parameters"] if isinstance(e, dict) else e.parameters
        for key, v in pars.items():
            p[P_INDEX[(name, key)]] = float(v)
    return p


def lattice_step(y: np.ndarray, q_min: float, q_max: float, n_max: int = 1500) -> tuple[float, float]:
    """The largest step q whose lattice the reported speeds sit on: (q, coherence).

    Uses differences y[k+L] − y[k] for a few lags L (multiples of q plus noise when the speed
    is quantised): coherence(q) = |mean exp(2πi Δy/q)| over the differences between half a
    step and 10 steps (a difference below half a step says nothing about q, a large one makes
    the peak too narrow for the grid); at least 100 of them must qualify."""
    parts = []
    for lag in (1, 3, 10, 30):
        if y.size > lag + 10:
            d = y[lag:] - y[:-lag]
            parts.append(d[:: max(1, d.size // n_max)])
    if not parts:
        return 0.0, 0.0
    d = np.abs(np.concatenate(parts))
    d = d[d > 0]
    if d.size < 100:
        return 0.0, 0.0
    qs = np.geomspace(q_min, q_max, 500)
    best_q, best_c = 0.0, 0.0
    d = np.sort(d)
    for i in range(qs.size - 1, -1, -1):
        q = qs[i]
        m = d[np.searchsorted(d, 0.5 * q): np.searchsorted(d, 10.0 * q, side="right")]
        if m.size < 100:
            continue
        c = abs(np.exp(2j * np.pi * m / q).mean())
        if c > 0.7:
            return _refine_lattice(y, qs[max(i - 5, 0)], qs[min(i + 5, qs.size - 1)]), float(c)
        best_c = max(best_c, c)
    return best_q, best_c


def _refine_lattice(y, qa, qb, n_max=3000):
    """Refine q on the absolute values: |mean exp(2πi y/q)| peaks sharply at the step."""
    ys = y[:: max(1, y.size // n_max)]
    span = float(np.max(np.abs(ys))) + qb
    # the peak is ~q²/span wide: sample it with 8 points, in passes of at most 400
    for _ in range(4):
        n = int(min(400, max(50, 8 * span * (qb - qa) / qa ** 2)))
        fine = np.linspace(qa, qb, n)
        c = np.abs(np.exp(2j * np.pi * ys[None, :] / fine[:, None]).mean(axis=1))
        k = int(np.argmax(c))
        h = fine[1] - fine[0]
        if n < 400:
            break
        qa, qb = fine[k] - 2 * h, fine[k] + 2 * h
    return float(fine[k])


class WheelProblem:
    """One wheel of a wheel log as an engine problem (channels: velocity, current)."""
    channels = ("velocity_rad_s", "current_A")
    n_base = 1
    linear = False
    # effects a read-out convention can mimic (a lag of the measured columns): the conventions
    # are not refitted with them in the model
    convention_like = ("transport_delay", "speed_filter")
    # every chosen effect must also improve the prediction of rows its fit did not see
    # (engine._holdout_check)
    holdout_check = True

    def __init__(self, log, wheel: int, model, declared: list, n_max: int | None = None,
                 lattice: tuple[float, float] | None = None, keep_substeps: bool = True):
        i = wheel - 1
        sl = slice(0, n_max)
        self.wheel = wheel
        self.mode = log.mode
        self.t = np.ascontiguousarray(log.t_s[sl])
        self.cmd = np.ascontiguousarray(log.cmd[i, sl])
        self.y_vel = np.ascontiguousarray(log.velocity_rad_s[i, sl])
        self.y_cur = np.ascontiguousarray(log.current_A[i, sl])
        self.sim = WheelModelSim(self.t, self.cmd, log.mode, model.inertia_kg_m2,
                                 model.torque_constant_Nm_per_A,
                                 model.velocity_loop_time_constant_s,
                                 keep_substeps=keep_substeps)
        self.declared = [e for e in declared if e.wheel in (None, wheel)]
        self.p0 = params_from_effects(self.declared)
        self.base_init = np.array([float(self.y_vel[:3].mean())])
        self.base_scale = np.array([max(1.0, float(np.std(self.y_vel)) * 1e-2)])
        self.dt = float(np.median(np.diff(self.t)))
        self._r_vel = np.empty_like(self.t)
        self._r_cur = np.empty_like(self.t)
        self._cands = None
        self._lat = lattice           # (step, coherence) of the reported speeds, if known
        self.align_s = 0.0
        self.sim.y_meas = self.y_vel
        self.set_shooting(True)

    def set_shooting(self, on: bool) -> None:
        """Multiple shooting on (the fit and the selection) or off (open loop: the scans of
        the conventions, which read the nominal trajectory at many read-outs)."""
        k = restart_rows(self.t.size) if on else 0
        self.sim.restart_rows, self.sim.window_rows = k, max(k // 2, 1)

    def params(self, terms, values) -> np.ndarray:
        p = self.p0.copy()
        for t, v in zip(terms, values):
            for name, x in zip(t.names, v):
                p[P_INDEX.get((t.effect, name)) if (t.effect, name) in P_INDEX
                  else DISCOVERED_INDEX[(t.effect, name)]] = x
            if getattr(t, "loop_integral", False):
                p[P_LOOP] = 1.0
        # the log's alignment (a signed shift of the command column against the measured
        # ones, common to the log) comes on top of any transport delay
        p[P_DELAY] += self.align_s
        return p

    # ----- noise judgement and diagnostics -------------------------------------------------
    def judge(self, f) -> list[dict]:
        """Per-channel noise judgement (velocity, current): output-error residuals, white null."""
        from ground.identify import noise
        chosen = {t.effect for t in f.terms} | {e.name for e in self.declared}
        out = []
        for ch, r in zip(self.channels, f.residuals):
            note = None
            if ch == "velocity_rad_s" and "speed_quantization" not in chosen:
                # a lattice found by the coherence scan (> 0.7) is structure the Δ² floor cannot
                # see (a sub-step dither looks white and inflates that floor)
                q = self._lattice()[0]
                if q > 0:
                    note = (f"reported speeds sit on a lattice of step {q:.4g} rad/s, above "
                            "the noise")
            # the noise may depend on the speed (a Hall estimate near zero speed): the floor is
            # the RMS of the Δ² noise taken in bins of |Ω|
            rs = noise.row_sigmas(r, self.y_vel[: r.size])
            if float(np.max(rs)) > noise.HETERO_RATIO * float(np.median(rs)):
                floor = float(np.sqrt(np.mean(rs * rs)))
            else:           # the noise does not depend on the speed: one σ for every row
                floor, rs = noise.white_sigma(r), None
            # a quantised speed (found or declared) carries rounding noise of variance q²/12 on
            # top of the measurement noise; in velocity mode the drive's loop
            # sees the same rounding, so the current carries it times the loop gain
            q = float(self.params(f.terms, f.values)[P_QUANT])
            if q > 0 and ch == "velocity_rad_s":
                floor = math.sqrt(q * q / 12.0 + floor * floor)
            elif q > 0 and self.mode == "velocity":
                kq = self.sim.J / (self.sim.Kt * self.sim.tau_v) * q
                floor = math.sqrt(kq * kq / 12.0 + floor * floor)
            if q > 0 and rs is not None:
                rs = np.sqrt(rs * rs + (floor * floor - float(np.mean(rs * rs))))
            out.append(noise.judge(ch, r, floor, differenced=False, extra_structure=note,
                                   row_sigma=rs))
        return out

    def _lattice(self):
        if getattr(self, "_lat", None) is None:
            self._lat = lattice_step(self.y_vel[:LATTICE_SAMPLES], 1e-4, 5.0)
        return self._lat

    def diagnostic_groups(self, rows=slice(None)):
        """Generic signals a residual of this wheel may follow (``unexplained``)."""
        from ground.identify.diagnose import Group
        t, om, I, c = self.t[rows], self.y_vel[rows], self.y_cur[rows], self.cmd[rows]
        n = t.size
        w = self.wheel
        one = np.ones((n, 1))
        tt = ((t - t.mean()) / max(np.ptp(t), 1e-9))[:, None]
        # rotor angle integrated from the logged speed (trapezoid)
        th = np.concatenate([[0.0], np.cumsum(0.5 * (om[1:] + om[:-1]) * np.diff(t))])
        dc = np.concatenate([[0.0], np.diff(c)])
        acc = np.gradient(om, t)
        g = [Group("a constant offset (a sensor offset, or a bias)", w, one, "constant"),
             Group("a slow drift in time", w, np.hstack([tt, tt ** 2]), "drift"),
             Group("the wheel speed Ω", w, om[:, None], "Omega"),
             Group("sign(Ω) (a friction-like torque)", w, np.sign(om)[:, None], "sign_Omega"),
             Group("Ω·|Ω| (a drag growing faster than linearly with speed)", w,
                   (om * np.abs(om))[:, None], "Omega_absOmega"),
             Group("|Ω|^0.5·sign(Ω) (a drag growing slower than linearly with speed)", w,
                   (np.sqrt(np.abs(om)) * np.sign(om))[:, None], "sqrt_Omega"),
             Group("the current times |Ω| (I·|Ω|)", w, (I * np.abs(om))[:, None], "I_absOmega"),
             Group("the command", w, c[:, None], "command"),
             Group("the command steps (a sample-alignment difference)", w,
                   np.column_stack([dc, np.roll(dc, -1)]), "command_steps"),
             Group("the wheel acceleration Ω̇", w, acc[:, None], "Omega_dot")]
        for k in range(1, 7):
            cs = np.column_stack([np.cos(k * th), np.sin(k * th)])
            g.append(Group(f"rotor-angle harmonic {k} (cos/sin {k}·angle, a torque ripple "
                           "or cogging)", w, cs, f"rotor_harmonic_{k}"))
            g.append(Group(f"rotor-angle harmonic {k} × Ω² (an imbalance-like term)", w,
                           cs * (om * om)[:, None], f"rotor_harmonic_{k}_Omega2"))
        return g

    def residuals(self, base, terms, values):
        vel, cur = self.sim.run(self.params(terms, values), base[0])
        vel = self.sim.shoot(vel, self.y_vel)
        np.subtract(self.y_vel, vel, out=self._r_vel)
        np.subtract(self.y_cur, cur, out=self._r_cur)
        return [self._r_vel.copy(), self._r_cur.copy()]

    def predict(self, terms, values, base):
        vel, cur = self.sim.run(self.params(terms, values), base[0])
        return self.sim.shoot(vel, self.y_vel).copy(), cur.copy()

    def candidates(self) -> list[Term]:
        if self._cands is not None:
            return self._cands
        dt, w = self.dt, self.wheel
        declared = {e.name for e in self.declared}
        one = lambda x: np.array([float(x)])   # noqa: E731
        c = [
            Term("coulomb_friction", w, ("torque_Nm",), [one(1e-4), one(1e-3), one(1e-2)],
                 one(1e-3), one(0.0), one(1.0), regressor_name="velocity_rad_s"),
            Term("viscous_friction", w, ("coefficient_Nm_s_per_rad",), [one(1e-7), one(1e-5)],
                 one(1e-6), one(0.0), one(1e-2), regressor_name="velocity_rad_s"),
            Term("transport_delay", w, ("delay_s",), [one(x * dt) for x in (0.2, 0.5, 1, 2, 4)],
                 one(dt), one(0.0), one(2.0), regressor_name="command_rate"),
            Term("speed_filter", w, ("time_constant_s",),
                 [one(x * dt) for x in (0.2, 0.5, 1, 2, 5, 10)], one(dt), one(1e-5), one(5.0),
                 regressor_name="speed_rate"),
            Term("torque_scale", w, ("scale",), [one(x) for x in (0.7, 0.9, 1.1, 1.3)], one(0.01),
                 one(0.2), one(5.0), regressor_name="command"),
        ]
        if self.mode == "current":
            c.append(Term("current_deadband", w, ("width_A",),
                          [one(x) for x in (0.02, 0.1, 0.2, 0.35, 0.5)], one(0.01), one(0.0),
                          one(5.0), regressor_name="command"))
        q, coh = self._lattice()
        if q > 0:
            c.append(Term("speed_quantization", w, ("step_rad_s",), [one(q)], one(q), one(0.0),
                          one(np.inf), smooth=False, regressor_name="velocity_rad_s"))
        floors = {"transport_delay": 0.1 * dt, "speed_filter": 0.1 * dt, "torque_scale": 0.02}
        for t in c:
            t.off = one(OFF[P_INDEX[(t.effect, t.names[0])]])
            t.floor = one(floors[t.effect]) if t.effect in floors else None
        if self.mode == "velocity":
            # the same friction and scale terms under a velocity loop with integral action
            # (see P_LOOP): the selection takes the kind that fits
            # (a Coulomb there is a constant current offset unless the wheel reverses: then it
            # cannot be told from a current sensor's offset, and is not offered)
            sg = np.sign(self.y_vel)
            reverses = min(float(np.mean(sg > 0)), float(np.mean(sg < 0))) >= REVERSAL_MIN
            for t in [t for t in c if t.effect in LOOP_SENSITIVE
                      and (reverses or t.effect != "coulomb_friction")]:
                ti = Term(t.effect, t.wheel, t.names, t.init, t.scale, t.lower, t.upper,
                          t.smooth, t.regressor_name)
                ti.off, ti.floor, ti.loop_integral = t.off, t.floor, True
                c.append(ti)
        self._cands = [t for t in c if t.effect not in declared]
        return self._cands

    def discovered_candidates(self, signals: dict) -> list[Term]:
        """Terms beyond the effect table, offered when this wheel's ``unexplained`` entries
        follow their signature (docs/design.md §7: an unknown effect is modelled, added and measured):
        the current's constant → a current-sensor offset; I·|Ω| on the speed (current mode) →
        a torque ∝ I·|Ω|; Ω·|Ω| on the speed → a quadratic drag."""
        one = lambda x: np.array([float(x)])   # noqa: E731
        out = []
        if "current_A:constant" in signals:
            out.append(Term("discovered_current_offset", self.wheel, ("offset_A",),
                            [one(0.0)], one(1e-3), one(-10.0), one(10.0),
                            regressor_name="command"))
        if ({"velocity_rad_s:I_absOmega", "velocity_rate_rad_s2:I_absOmega"} & set(signals)
                and self.mode == "current"):
            out.append(Term("discovered_torque_current_speed", self.wheel,
                            ("coefficient_Nm_per_A_rad_s",), [one(0.0)], one(1e-6),
                            one(-1.0), one(1.0), regressor_name="velocity_rad_s"))
        if {"velocity_rad_s:Omega_absOmega", "velocity_rate_rad_s2:Omega_absOmega"} & set(signals):
            out.append(Term("discovered_quadratic_drag", self.wheel,
                            ("coefficient_Nm_s2_per_rad2",), [one(0.0)], one(1e-9),
                            one(-1.0), one(1.0), regressor_name="velocity_rad_s"))
        keys = {"discovered_current_offset": ["current_A:constant"],
                "discovered_torque_current_speed": ["velocity_rad_s:I_absOmega",
                                                    "velocity_rate_rad_s2:I_absOmega"],
                "discovered_quadratic_drag": ["velocity_rad_s:Omega_absOmega",
                                              "velocity_rate_rad_s2:Omega_absOmega"]}
        for t in out:
            t.off, t.floor, t.discovered = one(0.0), None, True
            # the unexplained entry's words that asked for it
            t.signature = next(signals[k] for k in keys[t.effect] if k in signals)
        return out

    def compatible(self, terms, cand) -> bool:
        """One velocity-loop kind per wheel: a friction term under integral action does not go
        with one under the P loop (see P_LOOP), nor with a torque scale, which is offered
        under the P loop only (under integral action it would scale the reported current
        alone, as a current sensor's gain error does; its term sets no loop kind, so beside an
        integral-action friction it would become just that)."""
        if self.mode != "velocity" or cand.effect not in LOOP_DEPENDENT:
            return True
        kind = bool(getattr(cand, "loop_integral", False))
        return all(bool(getattr(t, "loop_integral", False)) == kind
                   for t in terms if t.effect in LOOP_DEPENDENT)

    def regressor(self, term, base, terms, values):
        """(label, x) to plot the residual against: the picture that shows why this effect."""
        vel, _ = self.predict(terms, values, base)
        if term.regressor_name == "velocity_rad_s":
            return "model speed (rad/s)", vel
        if term.regressor_name == "command_rate":
            unit = "rad/s²" if self.mode == "velocity" else "A/s"
            return f"command rate ({unit})", np.gradient(self.cmd, self.t)
        if term.regressor_name == "speed_rate":
            return "model acceleration (rad/s²)", np.gradient(vel, self.t)
        unit = "rad/s" if self.mode == "velocity" else "A"
        return f"command ({unit})", self.cmd
