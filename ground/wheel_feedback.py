"""How the wheel states the flight reports enter the equations of motion (SIL/HIL-b, -c).

One class per method behind one interface, :class:`WheelFeedback`; the SIL loop holds one
and calls it once per control period, after the flight's telemetry of t_k arrived and before
the truth is propagated over [t_k, t_k+1):

- :meth:`WheelFeedback.apply` sets the motor torque on the body ``prop.m`` (and, where the
  method measures them, the truth's wheel speeds ``x[6:]``); it returns False when it has
  already propagated the period itself (the observer before every wheel was heard from);
- :meth:`WheelFeedback.heard` is told the measured speeds of every period, also those in
  which the ground's copy of the control law drove the wheels (HIL-a, before the takeover).

The methods (``--wheel-feedback``):

- ``commanded``: speeds and accelerations from the commands (the paper's final choice):
  velocity mode m = -J_RW (Omega_cmd - Omega) / dt with Omega_cmd saturated at the wheel's
  maximum speed; current mode m = -K_t I_cmd;
- ``measured-speed``: the measured speed, its numerical derivative through a first-order
  low pass of time constant ``speed_filter_s``: m = -J_RW dOmega_filt;
- ``measured-current``: the measured current through K_t: m = -K_t I;
- ``observer``: a Kalman filter per wheel (:mod:`ground.wheel_observer`) gives Omega and
  Omega_dot consistent with the reported speed; its measurement corrections go into the next
  body torque, so the body's momentum change sums to the wheels'.
"""
from __future__ import annotations

import numpy as np


class WheelFeedback:
    """One wheel-feedback method. ``plant`` is the world's :class:`ground.plant_step.PlantStep`
    (its ``prop`` the truth), ``n`` the number of wheels, ``dt`` the control period (s)."""

    name = ""

    def __init__(self, plant, n: int, dt: float):
        self.plant = plant
        self.prop = plant.prop
        self.x = plant.prop.x
        self.n = n
        self.dt = dt

    def apply(self, k: int, t: float, tlm, meas) -> bool:
        """``prop.m`` over [t, t + dt) from the telemetry ``tlm`` of period ``k`` (``meas``:
        its measured wheel speeds). False: the period is already propagated."""
        raise NotImplementedError

    def heard(self, meas) -> None:
        """The measured speeds of this period, whichever side drove the wheels."""


class Commanded(WheelFeedback):
    name = "commanded"

    def __init__(self, plant, n, dt, max_speed_rad_s: float):
        super().__init__(plant, n, dt)
        self.max_speed = max_speed_rad_s

    def apply(self, k, t, tlm, meas) -> bool:
        n, plant, x = self.n, self.plant, self.x
        if plant.velocity_mode:
            cmd = np.minimum(np.maximum(np.asarray(tlm.velocity_cmd_rad_s[:n], float), -self.max_speed),
                             self.max_speed)                         # (np.clip, without its wrapper)
            self.prop.m[:] = -plant.jrw * (cmd - x[6:]) / self.dt
        else:
            self.prop.m[:] = -plant.Kt * np.asarray(tlm.current_cmd_A[:n], float)
        return True


class MeasuredSpeed(WheelFeedback):
    name = "measured-speed"

    def __init__(self, plant, n, dt, speed_filter_s: float):
        super().__init__(plant, n, dt)
        self.speed_filter_s = speed_filter_s
        self.meas_prev = None                   # the previous period's measured speeds
        self.dOm_filt = np.zeros(n)             # the filtered derivative, rad/s^2

    def apply(self, k, t, tlm, meas) -> bool:
        dt = self.dt
        if self.meas_prev is not None:
            raw = (meas - self.meas_prev) / dt
            a = dt / (self.speed_filter_s + dt)
            self.dOm_filt += a * (raw - self.dOm_filt)
        self.prop.m[:] = -self.plant.jrw * self.dOm_filt
        self.x[6:] = meas
        return True

    def heard(self, meas) -> None:
        self.meas_prev = meas


class MeasuredCurrent(WheelFeedback):
    name = "measured-current"

    def apply(self, k, t, tlm, meas) -> bool:
        # motor torque on the wheel K_t I, its reaction on the body
        self.prop.m[:] = -self.plant.Kt * np.asarray(tlm.current_A[:self.n], float)
        self.x[6:] = meas
        return True


class Observer(WheelFeedback):
    """``observer`` is a :class:`ground.wheel_observer.WheelObserver` (:func:`make_observer`)."""

    name = "observer"

    def __init__(self, plant, n, dt, observer):
        super().__init__(plant, n, dt)
        self.observer = observer
        self.corr = np.zeros(n)                 # the last measurement's correction of the speed
        self.pred = np.zeros(n)                 # the speed predicted one period ahead
        self.started = False

    def apply(self, k, t, tlm, meas) -> bool:
        n, observer, dt = self.n, self.observer, self.dt
        cmd = tlm.velocity_cmd_rad_s[:n] if self.plant.velocity_mode else tlm.current_cmd_A[:n]
        if not self.started and not (k > 0 and all(tlm.available[:n])):
            self.prop.m[:] = 0.0              # no wheel heard from yet: nothing to observe
            self.plant.propagate()
            self.plant.u_body[:] = 0.0
            return False
        observer.update(t, meas, np.asarray(tlm.current_A[:n], float), np.asarray(cmd, float))
        # momentum-consistent: the correction the measurement made to the wheel speed (the
        # observer's speed now minus its prediction one period ago) is torque the wheel
        # delivered and the body has not felt yet; it goes into this period's body torque, so
        # the body's momentum change sums to the wheels' (no drift from prediction errors: the
        # sum telescopes to -J_RW (Omega_hat_end - Omega_hat_0))
        if self.started:
            np.subtract(observer.omega_rad_s, self.pred, out=self.corr)
        self.started = True
        self.prop.m[:] = -self.plant.jrw * (observer.domega_rad_s2 + self.corr / dt)
        self.x[6:] = observer.omega_rad_s
        self.pred[:] = observer.omega_rad_s + dt * observer.domega_rad_s2
        return True


def make_observer(wheel_model, cfg, n: int, dt: float, speed_age_s: float):
    """The wheel observer: parameters from ``wheel_model`` (the file ``groundsim identify``
    writes) or the documented defaults with the flight's J_RW and K_t; the reported speed is
    ``speed_age_s`` old (one wheel period: the SYNC before the telemetry)."""
    from ground.wheel_observer import ObserverParams, WheelObserver, params_from_model
    w = cfg.wheels
    if wheel_model:
        params = params_from_model(wheel_model, n)
    else:
        params = [ObserverParams(w.rotor_inertia_kg_m2, w.torque_constant_Nm_per_A)] * n
    return WheelObserver(params, dt, speed_age_s, cfg.command.mode, current_limit_A=w.max_current_A)


WHEEL_FEEDBACK = ("commanded", "measured-speed", "measured-current", "observer")


def make_wheel_feedback(method: str, sc, plant, dt: float, wheel_period_s: float, speed_filter_s: float = 0.3,
                        wheel_model=None) -> WheelFeedback:
    """The wheel feedback ``method`` (one of :data:`WHEEL_FEEDBACK`) for scenario ``sc``;
    ``wheel_period_s``: the flight's wheel task period (the age of a reported speed)."""
    n = sc.satellite.n_wheels
    if method == "commanded":
        return Commanded(plant, n, dt, sc.satellite.wheels.max_speed_rad_s)
    if method == "measured-speed":
        return MeasuredSpeed(plant, n, dt, speed_filter_s)
    if method == "measured-current":
        return MeasuredCurrent(plant, n, dt)
    if method == "observer":
        return Observer(plant, n, dt, make_observer(wheel_model, sc.flight, n, dt, wheel_period_s))
    raise ValueError(f"wheel_feedback must be one of {WHEEL_FEEDBACK}, got {method!r}")
