"""What happened during a run, as times and intervals: the marks on every time plot.

- guidance switches (the scenario's schedule: the time and the mode switched to);
- the λ crossing (first sample with λ_min(S_YY) >= λ̄, the ICL switch);
- faults: per wheel, the intervals in which the truth health φ_i is below 1 (start and end;
  an interval still open at the end of the run has no end mark);
- safe mode: the intervals the flight reported safe mode (SIL/HIL telemetry);
- wheel outages: the intervals a wheel was unavailable (the flight's availability mask in
  SIL/HIL), and any the run's metrics list under ``wheel_outages``;
- eclipse: the intervals the orbit is inside the Earth's cylindrical shadow (the sun sensor
  gives no reading there, so the attitude estimate runs on gyro and magnetometer alone).

Computed from what the run wrote (``timeseries.csv`` columns, the SIL extra columns) and the
scenario (schedule, orbit), so a plot made later from the files has the same marks.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Interval:
    start_s: float
    end_s: float                 # the run's last sample time when it lasts to the end
    label: str
    open_end: bool = False       # still on at the end of the run (no end mark)


@dataclass(frozen=True)
class RunEvents:
    switches: tuple[tuple[float, str], ...] = ()          # (time, mode switched to)
    lambda_cross_s: float | None = None
    lambda_bar: float | None = None
    faults: tuple[Interval, ...] = ()
    safe_mode: tuple[Interval, ...] = ()
    wheel_outages: tuple[Interval, ...] = ()
    eclipse: tuple[Interval, ...] = ()
    extra: dict = field(default_factory=dict)


def intervals(t: np.ndarray, on: np.ndarray, label: str) -> list[Interval]:
    """The maximal runs of ``on`` as intervals [first sample on, first sample off after it)."""
    t = np.asarray(t, dtype=float)
    on = np.asarray(on, dtype=bool)
    if t.size == 0 or not on.any():
        return []
    d = np.diff(np.concatenate(([0], on.astype(np.int8), [0])))
    starts = np.nonzero(d == 1)[0]
    ends = np.nonzero(d == -1)[0]          # index of the first sample off (== size at the end)
    out = []
    for a, b in zip(starts, ends):
        open_end = b >= t.size
        out.append(Interval(float(t[a]), float(t[-1] if open_end else t[b]), label, bool(open_end)))
    return out


def eclipse_intervals(t: np.ndarray, orbit, env_cfg=None, max_points: int = 2000) -> list[Interval]:
    """Eclipse intervals of the orbit over the run's sample times ``t``, the shadow evaluated
    at every sample, or at every k-th when there are more than ``max_points`` (a 4000 s run at
    0.1 s: every 2 s; the marks are for the eye, eclipse lasts tens of minutes)."""
    from ground.environment import Environment, EnvironmentConfig
    from ground.orbit import orbit_rv

    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return []
    env = Environment(env_cfg or EnvironmentConfig())
    if not env.cfg.eclipse:
        return []
    stride = max(1, -(-t.size // max_points))
    grid = t[::stride]
    if grid[-1] != t[-1]:
        grid = np.append(grid, t[-1])
    el = orbit.elements()
    r = np.empty(3)
    v = np.empty(3)
    dark = np.empty(grid.size, dtype=bool)
    for k, tk in enumerate(grid):
        orbit_rv(float(tk), el, r, v)
        dark[k] = not env.sun_visible(r)
    return intervals(grid, dark, "eclipse")


def _outages_from_metrics(metrics: dict | None, t_end: float) -> list[Interval]:
    """``metrics["wheel_outages"]``: a list of mappings with a wheel and start/end times (the
    keys read: ``wheel``, ``start_s``/``from_s``/``start``, ``end_s``/``to_s``/``end``; a
    missing end: still out at the end of the run)."""
    raw = (metrics or {}).get("wheel_outages") or []
    if isinstance(raw, dict):          # {wheel: [[start, end], ...] or [{start_s, end_s}, ...]}
        raw = [dict(o, wheel=w) if isinstance(o, dict) else {"wheel": w, "start_s": o[0], "end_s": o[1]}
               for w, lst in raw.items() for o in (lst or []) if isinstance(o, (dict, list, tuple))]
    out = []
    for o in raw:
        if not isinstance(o, dict):
            continue
        a = next((o[k] for k in ("start_s", "from_s", "start", "t_start_s") if o.get(k) is not None), None)
        if a is None:
            continue
        b = next((o[k] for k in ("end_s", "to_s", "end", "t_end_s") if o.get(k) is not None), None)
        w = o.get("wheel", o.get("node", "?"))
        out.append(Interval(float(a), float(t_end if b is None else b), f"wheel {w} out", b is None))
    return out


def from_run(ts, sc, switch_times_s=(), extra=None, extra_names=None, metrics: dict | None = None,
             with_eclipse: bool = True) -> RunEvents:
    """The events of one run: ``ts`` the run's :class:`ground.timeseries.TimeSeries`, ``sc``
    its scenario; ``extra``/``extra_names`` the SIL/HIL extra columns (safe mode, availability)."""
    t = ts.col("time_s")
    lam_bar = float(sc.controller.lambda_bar)
    lam = ts.col("lambda_min")
    crossed = np.nonzero(lam >= lam_bar)[0]
    modes = {float(s.start_s): s.mode for s in sc.file.schedule}
    switches = tuple((float(s), str(modes.get(float(s), ""))) for s in switch_times_s
                     if t.size and float(t[0]) <= float(s) <= float(t[-1]))
    phi = ts.cols("phi")
    faults = []
    for i in range(phi.shape[1]):
        faults += intervals(t, phi[:, i] < 1.0 - 1e-9, f"fault wheel {i + 1}")
    safe, outages = [], []
    if extra is not None and extra_names:
        names = list(extra_names)
        if "safe_mode" in names:
            sm = extra[:, names.index("safe_mode")]
            safe = intervals(t, np.nan_to_num(sm) > 0.5, "safe mode")
        if "available_mask" in names:
            mask = extra[:, names.index("available_mask")]
            seen = np.isfinite(mask)
            bits = np.where(seen, mask, 0).astype(np.int64)
            for i in range(phi.shape[1]):
                outages += intervals(t, seen & ((bits >> i) & 1 == 0), f"wheel {i + 1} out")
    t_end = float(t[-1]) if t.size else 0.0
    known = {(o.label, round(o.start_s, 6)) for o in outages}
    outages += [o for o in _outages_from_metrics(metrics, t_end) if (o.label, round(o.start_s, 6)) not in known]
    ecl = []
    if with_eclipse:
        ecl = eclipse_intervals(t, sc.file.orbit, getattr(sc.file, "environment", None))
    return RunEvents(switches=switches, lambda_cross_s=float(t[crossed[0]]) if crossed.size else None,
                     lambda_bar=lam_bar, faults=tuple(faults), safe_mode=tuple(safe),
                     wheel_outages=tuple(outages), eclipse=tuple(ecl))
