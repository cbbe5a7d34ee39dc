"""The HIL-b wheel observer against the emulator's true wheel acceleration.

The wheel is the emulator's physics (faithful EPOS4 chain: Hall edge timing, 5 Hz averaged
speed, 50 Hz averaged current with noise, 300 mA deadband, friction), sampled as in the SIL
loop: the command changes every 0.1 s at t_k, the telemetry of t_k carries what the drive
latched at the SYNC 0.05 s earlier. The truth is the rotor's mean acceleration over each
period, (Ω(t_k+1) − Ω(t_k)) / dt, from the physics state. Beside the observer: the seed's
method b, a backward difference of the reported speed and a first-order low pass, its time
constant chosen here (bisection) so that its output noise equals the observer's. Phase and
gain at each frequency come from a least-squares sine fit, computed here.
"""
import math

import numpy as np
import pytest

from ground.drives.epos4.physics import WheelPhysics, WheelTruth
from ground.wheel_observer import ObserverParams, WheelObserver

DT, AGE = 0.1, 0.05
TRUTH = WheelTruth.ec60_flat_faithful()
KT, DB = TRUTH.torque_constant_Nm_per_A, TRUTH.current_deadband_A
PAR = ObserverParams(TRUTH.inertia_kg_m2, KT, coulomb_friction_Nm=TRUTH.coulomb_friction_Nm,
                     viscous_friction_Nm_s_per_rad=TRUTH.viscous_friction_Nm_s_per_rad,
                     current_deadband_A=DB, speed_filter_time_constant_s=TRUTH.speed_filter_time_constant_s)


def _compensated(tau_Nm):
    return tau_Nm / KT + math.copysign(DB, tau_Nm) if tau_Nm != 0 else 0.0


def _run(cmd_fn, T, scale=1.0, om0=100.0, seed=1):
    ph = WheelPhysics(TRUTH, seed=seed, initial_speed_rad_s=om0)
    ph.set_torque_scale(scale)
    obs = WheelObserver([PAR], DT, AGE, "current")
    n = int(round(T / DT))
    t = np.arange(n) * DT
    est, meas, true = np.zeros(n), np.zeros(n), np.zeros(n)
    y, i = ph.measured_speed_rad_s, ph.current_A
    for k in range(n):
        c = cmd_fn(t[k])
        obs.update(t[k], [y], [i], [c])
        est[k] = obs.domega_rad_s2[0]
        meas[k] = y
        ph.set_command("current", c)
        w0 = ph.speed_rad_s
        ph.advance(AGE)
        y, i = ph.measured_speed_rad_s, ph.current_A        # latched at this SYNC
        ph.advance(DT - AGE)
        true[k] = (ph.speed_rad_s - w0) / DT
    return t, est, meas, true


def _differentiator(meas, tau_s):
    out = np.zeros_like(meas)
    f = 0.0
    for k in range(1, meas.size):
        f += DT / (tau_s + DT) * ((meas[k] - meas[k - 1]) / DT - f)
        out[k] = f
    return out


def _fit(t, x, f):
    X = np.column_stack([np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t), np.ones_like(t)])
    a = np.linalg.lstsq(X, x, rcond=None)[0]
    return math.hypot(a[0], a[1]), math.atan2(-a[1], a[0])


def _lag_deg_and_gain(t, est, true, f):
    ae, pe = _fit(t, est, f)
    at, pt = _fit(t, true, f)
    return math.degrees((pt - pe + math.pi) % (2 * math.pi) - math.pi), ae / at


@pytest.fixture(scope="module")
def matched_tau():
    """Output noise of both on a coasting wheel (no signal); the low pass that matches it."""
    t, est, meas, true = _run(lambda t: 0.0, 40.0, om0=150.0)
    s = slice(20, None)
    noise_obs = float(np.std(est[s] - true[s]))
    lo, hi = 0.001, 1.0                    # the differentiator's noise falls as tau grows here
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        if np.std(_differentiator(meas, mid)[s] - true[s]) > noise_obs:
            lo = mid
        else:
            hi = mid
    tau = math.sqrt(lo * hi)
    print(f"\noutput noise (coasting): observer {noise_obs:.3f} rad/s^2; differentiator + low pass "
          f"matched at tau = {tau * 1e3:.1f} ms: {np.std(_differentiator(meas, tau)[s] - true[s]):.3f} rad/s^2")
    return tau


@pytest.mark.parametrize("f_hz", [0.1, 0.3, 1.0])
def test_observer_vs_differentiator(matched_tau, f_hz):
    # a 2 mN·m motor torque sine, compensated for the deadband (a typical HIL-b command)
    t, est, meas, true = _run(lambda t: _compensated(2e-3 * math.sin(2 * math.pi * f_hz * t)), 60.0)
    s = slice(20, None)
    dif = _differentiator(meas, matched_tau)
    lag_o, g_o = _lag_deg_and_gain(t[s], est[s], true[s], f_hz)
    lag_d, g_d = _lag_deg_and_gain(t[s], dif[s], true[s], f_hz)
    rms_o = float(np.sqrt(np.mean((est[s] - true[s]) ** 2)))
    rms_d = float(np.sqrt(np.mean((dif[s] - true[s]) ** 2)))
    rms_true = float(np.sqrt(np.mean(true[s] ** 2)))
    print(f"\n{f_hz} Hz: true rms {rms_true:.2f} rad/s^2 | observer: rms error {rms_o:.2f}, lag {lag_o:.2f} deg, "
          f"gain {g_o:.3f} | differentiator (tau {matched_tau * 1e3:.0f} ms): rms error {rms_d:.2f}, "
          f"lag {lag_d:.2f} deg, gain {g_d:.3f}")
    assert abs(lag_o) < 5.0
    assert 0.85 < g_o < 1.15
    assert rms_o < 0.3 * rms_true
    assert lag_d > abs(lag_o) + 5.0           # the differentiator lags; the observer does not
    assert rms_o < rms_d


def test_observer_sees_torque_constant_loss():
    """Half the torque per ampere: the observer's Ω̇ follows the wheel, not the command."""
    cmd = lambda t: _compensated(2e-3 * math.sin(2 * math.pi * 0.05 * t))   # noqa: E731
    t, est, meas, true = _run(cmd, 120.0, scale=0.5)
    s = slice(100, None)
    rms_o = float(np.sqrt(np.mean((est[s] - true[s]) ** 2)))
    rms_true = float(np.sqrt(np.mean(true[s] ** 2)))
    ratio = float(np.dot(est[s], true[s]) / np.dot(true[s], true[s]))
    print(f"\ntorque constant 50 %: observer rms error {rms_o:.2f} of true rms {rms_true:.2f} rad/s^2, "
          f"regression slope {ratio:.3f}")
    assert rms_o < 0.3 * rms_true
    assert 0.9 < ratio < 1.1


def test_measured_speed_chain_lag_at_the_attitude_loop_crossover():
    """Why a faithful chain does not destabilise paper-hil with --wheel-feedback measured-speed.

    The attitude loop near sigma = 0 (docs/design.md §2 with B = I, sigma_dot = omega / 4):
    sigma'' + (alpha + K) sigma' + (K alpha + beta) sigma = 0, open loop
    L(s) = ((alpha + K) s + K alpha + beta) / s^2. Seed HIL gains: crossover and phase margin
    computed here; the chain's lag at that frequency measured through the emulated drive with
    the SIL's differentiator (low pass 0.3 s, ground.sil.SilOptions.speed_filter_s)."""
    alpha, K, beta = 0.03, 0.01, 5e-3
    a, b = alpha + K, K * alpha + beta
    w2 = (a * a + math.sqrt(a ** 4 + 4 * b * b)) / 2.0           # |L(jw)| = 1
    wc = math.sqrt(w2)
    pm = math.degrees(math.atan2(a * wc, b))
    fc = wc / (2 * math.pi)
    amp = 2e-3
    t, est, meas, true = _run(lambda t: _compensated(amp * math.sin(2 * math.pi * fc * t)), 4.0 / fc)
    s = slice(20, None)
    lag_d, g_d = _lag_deg_and_gain(t[s], _differentiator(meas, 0.3)[s], true[s], fc)
    lag_o, _ = _lag_deg_and_gain(t[s], est[s], true[s], fc)
    tau_unstable = math.tan(math.radians(pm)) / wc                 # a first-order lag eating the margin
    print(f"\ncrossover {wc:.4f} rad/s ({fc * 1e3:.2f} mHz), phase margin {pm:.1f} deg; measured-speed chain "
          f"lag {lag_d:.2f} deg (gain {g_d:.3f}), observer {lag_o:.2f} deg; a low pass needs tau >= "
          f"{tau_unstable:.1f} s (or a delay >= {math.radians(pm) / wc:.1f} s) to remove the margin")
    assert 0.07 < wc < 0.09 and 25 < pm < 35
    assert 0.0 < lag_d < 0.2 * pm           # the faithful chain takes a few degrees of ~30
