"""Wheel outages seen by the ground: the periods in which the flight's telemetry said a wheel
was unavailable (``wheel_outages`` in ``metrics.json``).

A wheel's outage starts at the first recorded period whose telemetry has its availability bit
off, after the wheel was once seen available (before that, the drives are coming up), and ends
at the first period with the bit on again (``to_s``; ``recovered`` true) or at the end of the
run (``to_s`` = the last period's time, ``recovered`` false). The telemetry's per-wheel loss
count also catches an outage that began and ended between two periods: it is recorded with
``from_s`` = the previous period and ``to_s`` = this one. ``cause`` is the flight's
(``flightsw.ports.LOSS_CAUSES``: heartbeat, pdo_timeout, bus_error, drive_fault).

:func:`outage_mask` turns the list into a (rows, n) mask of the time series rows inside an
outage: the health metrics leave those rows out (an unavailable wheel is not an estimate that
converged to 0).
"""
from __future__ import annotations

import numpy as np

from flightsw.ports import LOSS_CAUSES


class OutageTracker:
    """Fed once per recorded period (:meth:`update`); :meth:`outages` gives the list."""

    def __init__(self, n: int):
        self.n = n
        self.seen_up = [False] * n
        self.open: list[dict | None] = [None] * n
        self.count = [None] * n          # the last loss count seen
        self.done: list[dict] = []
        self.t_prev = None
        self.t_last = None

    def update(self, t: float, available, loss_count=(), loss_cause=()) -> None:
        for i in range(self.n):
            up = bool(available[i])
            cnt = int(loss_count[i]) if i < len(loss_count) else None
            cause = _cause(loss_cause[i]) if i < len(loss_cause) else None
            o = self.open[i]
            if o is None and self.seen_up[i] and not up:
                self.open[i] = {"wheel": i + 1, "from_s": float(t), "to_s": None, "cause": cause,
                                "recovered": False}
            elif o is not None and up:
                o["to_s"] = float(t)
                o["recovered"] = True
                self.done.append(o)
                self.open[i] = None
            elif (o is None and up and self.seen_up[i] and cnt is not None and self.count[i] is not None
                  and cnt != self.count[i] and self.t_prev is not None):
                # lost and back between two periods: only the count says so
                self.done.append({"wheel": i + 1, "from_s": float(self.t_prev), "to_s": float(t),
                                  "cause": cause, "recovered": True})
            if up:
                self.seen_up[i] = True
            if cnt is not None:
                self.count[i] = cnt
        self.t_prev = float(t)
        self.t_last = float(t)

    def outages(self) -> list[dict]:
        """Every outage so far, open ones ending at the last period (``recovered`` false)."""
        out = list(self.done)
        for o in self.open:
            if o is not None:
                out.append({**o, "to_s": self.t_last})
        return sorted(out, key=lambda o: (o["from_s"], o["wheel"]))


def _cause(code) -> str | None:
    c = int(code)
    return LOSS_CAUSES[c] if 0 < c < len(LOSS_CAUSES) else None


def outage_mask(t_s, outages: list[dict], n: int) -> np.ndarray:
    """(rows, n) bool: row r of wheel i lies in one of wheel i's outages [from_s, to_s)
    (an outage not recovered includes the last row)."""
    t = np.asarray(t_s, float)
    m = np.zeros((t.size, n), dtype=bool)
    for o in outages:
        i = int(o["wheel"]) - 1
        end = t <= o["to_s"] + 1e-9 if not o.get("recovered") else t < o["to_s"] - 1e-9
        m[:, i] |= (t >= o["from_s"] - 1e-9) & end
    return m


def describe(outages: list[dict]) -> str:
    """One line per outage for summary.md and the command line."""
    parts = []
    for o in outages:
        end = f"{o['to_s']:.1f} s" if o.get("recovered") else f"the end of the run ({o['to_s']:.1f} s, not recovered)"
        parts.append(f"wheel {o['wheel']} from {o['from_s']:.1f} s to {end}"
                     + (f", cause {o['cause']}" if o.get("cause") else ""))
    return "; ".join(parts)
