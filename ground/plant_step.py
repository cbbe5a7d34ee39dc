"""The wheels and the truth over one control period: the step MIL and SIL share.

One period [t_k, t_k+1) after the controller has run::

    drive command -> motor torque on the body m_i (prop.m), held over the period
    truth RK4 over the period (ground.dynamics.Propagator.step)
    delivered torque u_body = -J_RW (Omega(t_k+1) - Omega(t_k)) / dt

:meth:`PlantStep.motor_torque_from` is the wheel model of :mod:`ground.mil` (its module
docstring states it): current mode m_i = -K_t I_cmd,i; velocity mode (the drive's loop reaches
the commanded speed by the end of the period) m_i = -J_RW (Omega_cmd,i - Omega_i(t_k)) / dt;
a disabled drive delivers no motor torque. SIL uses it when the ground's copy of the flight
tasks drives the simulation; its other wheel-feedback methods set ``prop.m`` themselves and
then call :meth:`PlantStep.propagate` like MIL.

``u_body`` (what the time series records as the torque each wheel delivered) includes the
wheels' friction and sticking, which act inside the propagation. Nothing is allocated per call.
"""
from __future__ import annotations

import numpy as np


class PlantStep:
    """Motor torque and propagation over one control period of ``dt_s``.

    ``prop`` is the truth (:class:`ground.dynamics.Propagator`); ``jrw`` the wheels' spin
    inertia (kg m^2), ``Kt`` the torque constant command conversion divides by (N m/A).
    ``u_body`` and ``Omega_prev`` (the wheel speeds at the start of the last period) are
    preallocated arrays the caller may read."""

    def __init__(self, prop, jrw: float, Kt: float, dt_s: float, velocity_mode: bool):
        self.prop = prop
        self.jrw = jrw
        self.Kt = Kt
        self.dt = dt_s
        self.velocity_mode = velocity_mode
        n = prop.m.shape[0]
        self.Omega_prev = np.zeros(n)
        self.u_body = np.zeros(n)

    def motor_torque_from(self, dc) -> None:
        """``prop.m`` from a :class:`flightsw.ports.DriveCommandPayload` (the wheel model)."""
        prop = self.prop
        if self.velocity_mode:
            np.subtract(dc.velocity_rad_s, prop.x[6:], out=prop.m)
            prop.m *= -self.jrw / self.dt
        else:
            np.multiply(dc.current_A, -self.Kt, out=prop.m)
        if not dc.enabled.all():
            prop.m[~dc.enabled] = 0.0

    def propagate(self) -> None:
        """The truth over the period with ``prop.m`` held; then ``u_body``."""
        x = self.prop.x
        self.Omega_prev[:] = x[6:]
        self.prop.step(self.dt)
        np.subtract(x[6:], self.Omega_prev, out=self.u_body)
        self.u_body *= -self.jrw / self.dt
