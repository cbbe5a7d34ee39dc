"""Fault injection: torque_applied = phi(t) * torque_cmd, per wheel (docs/design.md §2).

The controller never sees phi. Profiles (flightsw.config.FaultProfileConfig, 1-based wheel;
several profiles on one wheel multiply; a wheel with no profile has phi = 1):

- ``constant``: phi = value for all t.
- ``step``: phi = 1 before start_s, value from start_s.
- ``ramp``: phi = 1 before start_s, linear to value over duration_s, then value.
- ``log_decay`` (the journal's case 5; ASSUMED form, the exact law was not available here):
  phi = 1 before start_s; for start_s <= t < start_s + duration_s,
  phi = 1 - (1 - value) log10(1 + 9 (t - start_s) / duration_s) (a logarithmic decay from 1 to
  ``value`` over duration_s); from start_s + duration_s on, phi drops to 0.2.
- ``intermittent``: from start_s, in each period_s the first duration_s seconds have
  phi = value (the fault is "on"), the rest phi = 1.
- ``stuck``: phi = 0 from start_s (the wheel delivers no torque, drive still enabled).
- ``disabled``: phi = 0 and TorquePayload.enabled False from start_s (power stage off).
"""
from __future__ import annotations

import math

import numpy as np
from flightsw.kernels import kernel

KINDS = {"constant": 0, "step": 1, "ramp": 2, "log_decay": 3, "intermittent": 4, "stuck": 5,
         "disabled": 6}
LOG_DECAY_DROP = 0.2


def phi_closed_form(kind: str, value: float, start_s: float, duration_s: float, period_s: float,
                    t: float) -> tuple[float, bool]:
    """Plain-Python statement of each profile (documentation and tests). Returns (phi, enabled)."""
    if kind == "constant":
        return value, True
    if t < start_s:
        return 1.0, True
    dt = t - start_s
    if kind == "step":
        return value, True
    if kind == "ramp":
        return (value if duration_s <= 0 or dt >= duration_s
                else 1.0 + (value - 1.0) * dt / duration_s), True
    if kind == "log_decay":
        if duration_s <= 0 or dt >= duration_s:
            return LOG_DECAY_DROP, True
        return 1.0 - (1.0 - value) * math.log10(1.0 + 9.0 * dt / duration_s), True
    if kind == "intermittent":
        if period_s <= 0:
            return value, True
        return (value if math.fmod(dt, period_s) < duration_s else 1.0), True
    if kind == "stuck":
        return 0.0, True
    if kind == "disabled":
        return 0.0, False
    raise ValueError(kind)


@kernel
def fault_kernel(prof, t, u_in, en_in, u_out, en_out, phi):
    """prof rows: [wheel0, kind, value, start, duration, period]."""
    n = u_in.shape[0]
    for i in range(n):
        phi[i] = 1.0
        en_out[i] = en_in[i]
    for k in range(prof.shape[0]):
        w = int(prof[k, 0])
        kind = int(prof[k, 1])
        val = prof[k, 2]
        st = prof[k, 3]
        du = prof[k, 4]
        pe = prof[k, 5]
        f = 1.0
        if kind == 0:
            f = val
        elif t >= st:
            d = t - st
            if kind == 1:
                f = val
            elif kind == 2:
                f = val if (du <= 0.0 or d >= du) else 1.0 + (val - 1.0) * d / du
            elif kind == 3:
                if du <= 0.0 or d >= du:
                    f = 0.2
                else:
                    f = 1.0 - (1.0 - val) * math.log10(1.0 + 9.0 * d / du)
            elif kind == 4:
                if pe <= 0.0:
                    f = val
                elif d - pe * math.floor(d / pe) < du:
                    f = val
            elif kind == 5:
                f = 0.0
            elif kind == 6:
                f = 0.0
                en_out[w] = False
        phi[w] *= f
    for i in range(n):
        u_out[i] = phi[i] * u_in[i]


class FaultInjector:
    """The pure law: ``apply(t, u_in, enabled_in, u_out, enabled_out)``; ``phi`` after a call."""

    def __init__(self, n: int, profiles=()):
        rows = []
        for p in profiles:
            if not 1 <= p.wheel <= n:
                raise ValueError(f"wheel: {p.wheel} is not in 1..{n}")
            rows.append([p.wheel - 1, KINDS[p.kind], p.value, p.start_s, p.duration_s, p.period_s])
        self.prof = np.array(rows, dtype=np.float64).reshape(len(rows), 6)
        self.phi = np.ones(n)
        self.n = n

    def apply(self, t_s, u_in, en_in, u_out, en_out) -> None:
        fault_kernel(self.prof, t_s, u_in, en_in, u_out, en_out, self.phi)


class FaultInjectionTask:
    name = "fault_injection"

    def __init__(self, law: FaultInjector, ports):
        self.law = law
        self.inp = ports.torque_cmd
        self.out = ports.torque_applied

    def step(self, t_s: float) -> None:
        i, o = self.inp, self.out
        self.law.apply(t_s, i.u_Nm, i.enabled, o.u_Nm, o.enabled)
        o.t_sample_s = i.t_sample_s
        o.t_publish_s = t_s


def build(cfg, ports, ctx) -> FaultInjectionTask:
    n = len(cfg.controller.spin_axes)
    return FaultInjectionTask(FaultInjector(n, cfg.fault_injection), ports)
