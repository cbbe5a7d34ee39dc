"""``--estimator flight``: the ground sends the sensors' samples, the flight estimates.

:class:`SensorsForFlight` takes the place of the ground's estimator in a SIL/HIL run: at each
ground step it runs the same sensor models as the ground's MEKF (:mod:`ground.sensors`:
gyro 10 Hz, magnetometer and sun sensor 2 Hz, the same seed, the same order of draws, so a
``--estimator mekf`` run with the same seed sees the same samples) and keeps the newest sample
of each with its time and validity (the sun sensor gives none in eclipse). :meth:`send` puts
them in a SENSORS message (:mod:`flightsw.link.wire`) with the GPS position, velocity and time
and the guidance reference; nothing in it is computed from the truth attitude except through
the sensor models. The flight's estimate comes back in its ATTITUDE report, and
:meth:`take` copies it into ``omega_BN_B`` / ``sigma_BN``, which the run then logs beside the
truth as it logs the ground's MEKF.

Sensor faults for tests and demonstrations (``faults``, a :class:`SensorFaults`): a gyro
outage (no gyro sample sent over [from, to)), a magnetometer stuck at its last good vector
from a time on. The draws of the noise go on as without the fault (the rest of the stream is
unchanged).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from flightsw.control.mrp import mrp_C_into
from flightsw.link import wire
from flightsw.ports import SystemStatePayload
from ground.environment import Environment, EnvironmentConfig
from ground.sensors import SensorConfig, SensorSuite


@dataclass(frozen=True)
class SensorFaults:
    gyro_outage_s: tuple[float, float] | None = None     # [from, to): no gyro sample sent
    mag_stuck_from_s: float | None = None                # the magnetometer repeats its last vector

    @classmethod
    def parse(cls, specs) -> "SensorFaults":
        """From CLI words: ``gyro-outage:FROM:TO``, ``mag-stuck:FROM``."""
        gyro = mag = None
        for s in specs or ():
            kind, _, rest = s.partition(":")
            try:
                vals = [float(v) for v in rest.split(":")] if rest else []
            except ValueError:
                raise ValueError(f"sensor fault {s!r}: numbers expected after the kind") from None
            if kind == "gyro-outage" and len(vals) == 2 and vals[0] < vals[1]:
                gyro = (vals[0], vals[1])
            elif kind == "mag-stuck" and len(vals) == 1:
                mag = vals[0]
            else:
                raise ValueError(f"sensor fault {s!r}: expected gyro-outage:FROM:TO or mag-stuck:FROM")
        return cls(gyro, mag)


def attitude_config(sc) -> dict:
    """The flight's ``attitude`` section for this scenario: the sensors' noise (their data
    sheets: the ground's sensor models' parameters) and the epoch of its models (Earth
    rotation angle and sun direction at GPS time 0: the ephemeris upload). The ground's truth
    sun is inertially fixed, so the flight's sun model is told to hold it (sun_motion false)."""
    scfg = getattr(sc, "sensors", None) or SensorConfig()
    ecfg = getattr(sc, "environment", None) or EnvironmentConfig()
    s = np.asarray(ecfg.sun_direction_N, float)
    s = s / np.linalg.norm(s)
    return {"gyro_arw": max(scfg.gyro_arw, 1e-12), "gyro_rrw": max(scfg.gyro_rrw, 1e-15),
            "mag_noise_nT": max(scfg.mag_noise_nT, 1e-3), "sun_noise_rad": max(scfg.sun_noise_rad, 1e-9),
            "bias_sigma0_rad_s": max(scfg.gyro_bias0_sigma_rad_s, 1e-9),
            "gmst0_rad": float(ecfg.gmst0_rad), "sun_direction_N": [float(v) for v in s],
            "sun_motion": False}


def with_attitude_task(cfg, sc):
    """A FlightConfig with the attitude task after link_in (first, without one) in the control
    group and the scenario's attitude section (MIL: the task in process)."""
    import dataclasses
    from flightsw.config import AttitudeConfig
    groups = cfg.scheduler.rate_groups
    i = next(j for j, g in enumerate(groups) if "controller" in g.tasks)
    tasks = list(groups[i].tasks)
    tasks.insert(tasks.index("link_in") + 1 if "link_in" in tasks else 0, "attitude")
    g = dataclasses.replace(groups[i], tasks=tuple(tasks))
    att = AttitudeConfig(**{**{k: getattr(cfg.attitude, k) for k in AttitudeConfig.__dataclass_fields__},
                            **{k: tuple(v) if isinstance(v, list) else v for k, v in attitude_config(sc).items()}})
    return dataclasses.replace(cfg, scheduler=dataclasses.replace(cfg.scheduler, rate_groups=groups[:i] + (g,) + groups[i + 1:]),
                               attitude=att)


class SensorsForFlight:
    """The ground's side of the on-board estimator (see the module docstring)."""

    name = "flight"

    def __init__(self, sc=None, seed: int = 0, dt_s: float = 0.1, faults: SensorFaults | None = None):
        scfg = getattr(sc, "sensors", None) or SensorConfig()
        scfg = replace(scfg, seed=int(seed))
        ecfg = getattr(sc, "environment", None) or EnvironmentConfig()
        self.sensors = SensorSuite(scfg, Environment(ecfg))
        self.faults = faults or SensorFaults()
        self.dt_s = float(dt_s)
        self._A_true = np.zeros((3, 3))
        self.omega_BN_B = np.zeros(3)          # the flight's estimate (from its ATTITUDE report)
        self.sigma_BN = np.zeros(3)
        self.gyro_t = -1.0
        self.gyro = np.zeros(3)
        self.mag_t = -1.0
        self.mag = np.zeros(3)
        self.sun_t = -1.0
        self.sun = np.zeros(3)
        self.sun_valid = False
        self.have_gyro = self.have_mag = False
        self.r_N = np.zeros(3)
        self.gyro_sent = 0
        self.gyro_withheld = 0
        self.mag_stuck_samples = 0
        self.last_attitude = None
        self.reports = 0
        self.mismatched_reports = 0            # reports whose time is not the period's
        self.safe_reasons: dict[int, int] = {}     # safe reason -> periods seen
        self.states: dict[int, int] = {}

    # ---- the sensors at the ground's step --------------------------------------------------
    def update(self, t_s: float, x, r_N) -> None:
        """The samples due at t_s (same order of draws as ground.mekf.SensorsAndMekf.update)."""
        x = np.asarray(x, dtype=float)
        A_true = self._A_true
        mrp_C_into(x[3:6], A_true)
        s = self.sensors
        f = self.faults
        if s.due("mag", t_s):
            Bm, _BN = s.mag.measure(t_s, A_true, r_N)     # the truth field stays here
            if f.mag_stuck_from_s is not None and t_s >= f.mag_stuck_from_s and self.have_mag:
                self.mag_stuck_samples += 1                 # the same vector again, a new time
            else:
                self.mag[:] = Bm / np.linalg.norm(Bm)
            self.mag_t = t_s
            self.have_mag = True
        if s.due("sun", t_s):
            u = s.sun.measure(A_true, r_N)
            self.sun_t = t_s
            self.sun_valid = u is not None
            if u is not None:
                self.sun[:] = u
        if s.due("gyro", t_s):
            z = s.gyro.measure(x[0:3])
            g = f.gyro_outage_s
            if g is not None and g[0] <= t_s < g[1]:
                self.gyro_withheld += 1
            else:
                self.gyro[:] = z
                self.gyro_t = t_s
                self.have_gyro = True
                self.gyro_sent += 1

    def message(self, t_s: float, guid, r_N, v_N, mean_motion_rad_s: float) -> wire.Sensors:
        """The SENSORS message of t_s (the newest samples, the GPS fix of t_s, the reference)."""
        valid = wire.SV_GPS
        if self.have_gyro:
            valid |= wire.SV_GYRO
        if self.have_mag:
            valid |= wire.SV_MAG
        if self.sun_valid:
            valid |= wire.SV_SUN
        f3 = lambda v: tuple(float(a) for a in v)      # noqa: E731
        return wire.Sensors(float(t_s), self.gyro_t if self.have_gyro else 0.0, f3(self.gyro),
                            self.mag_t if self.have_mag else 0.0, f3(self.mag),
                            self.sun_t if self.sun_t >= 0 else 0.0, f3(self.sun), float(t_s),
                            f3(r_N), f3(v_N), f3(guid.sigma_RN), f3(guid.omega_RN_R),
                            f3(guid.domega_RN_R), float(mean_motion_rad_s), valid, int(guid.mode))

    def write(self, sensors, t_s: float, guid, r_N, v_N, mean_motion_rad_s: float) -> None:
        """The message of t_s into a SensorsPayload, as link_in writes it (MIL: the task in
        process)."""
        from flightsw.bench.factories import write_sensors
        write_sensors(sensors, self.message(t_s, guid, r_N, v_N, mean_motion_rad_s))

    def attitude_error_deg(self, est, x) -> float:
        """Angle between the estimate's attitude and the truth's (nan while it is not valid)."""
        if not est.valid:
            return math.nan
        from flightsw.control.mrp import subtract
        e = subtract(np.asarray(est.sigma_BN, float), np.asarray(x[3:6], float))
        return math.degrees(4.0 * math.atan(math.sqrt(float(e @ e))))

    def send(self, link, t_s: float, guid, r_N, v_N, mean_motion_rad_s: float, lockstep: bool) -> int:
        return link.send_sensors(self.message(t_s, guid, r_N, v_N, mean_motion_rad_s), lockstep=lockstep)

    # ---- the flight's answer ------------------------------------------------------------
    def take(self, att, tlm, t_s: float) -> None:
        """The flight's estimate (its newest ATTITUDE report) into omega_BN_B / sigma_BN."""
        if tlm is not None:
            r = int(tlm.safe_reason) if tlm.safe_mode else 0
            self.safe_reasons[r] = self.safe_reasons.get(r, 0) + 1
        if att is None:
            return
        self.last_attitude = att
        self.reports += 1
        self.states[int(att.state)] = self.states.get(int(att.state), 0) + 1
        if abs(att.t_sim_s - t_s) > 1e-6:
            self.mismatched_reports += 1
        self.omega_BN_B[:] = att.omega_BN_B
        self.sigma_BN[:] = att.sigma_BN

    def health(self) -> dict:
        """The estimator's health for metrics.json (the flight's counters, as last reported)."""
        a = self.last_attitude
        names = {getattr(SystemStatePayload, k): "nominal" if k == "REASON_NONE" else k[len("REASON_"):].lower()
                 for k in dir(SystemStatePayload) if k.startswith("REASON_")}
        state_names = {0: "waiting", 1: "running", 2: "starved", 3: "diverged"}
        d = {"reports": self.reports, "reports_not_of_their_period": self.mismatched_reports,
             "periods_by_safe_reason": {names.get(k, str(k)): v for k, v in sorted(self.safe_reasons.items())},
             "reports_by_state": {state_names.get(k, str(k)): v for k, v in sorted(self.states.items())},
             "ground": {"gyro_samples_sent": self.gyro_sent, "gyro_samples_withheld": self.gyro_withheld,
                        "mag_stuck_samples": self.mag_stuck_samples}}
        if a is not None:
            d.update({"mag_used": int(a.mag_used), "mag_rejected": int(a.mag_rejected),
                      "sun_used": int(a.sun_used), "sun_rejected": int(a.sun_rejected),
                      "gyro_used": int(a.gyro_used), "starved_entries": int(a.starved_entries),
                      "diverged_entries": int(a.diverged_entries),
                      "initialisations": int(a.initialisations),
                      "att_sigma_deg_last": [math.degrees(v) for v in a.att_sigma_rad],
                      "attitude_exec_max_us": float(a.exec_max_us)})
        return d
