"""The one progress line of the ground's long jobs (a MIL/SIL run, a campaign).

A job tells :class:`Progress` how much of its total is done (simulated seconds, runs); the
class keeps the wall time, the rate and the ETA, and decides when and where a line is
written: when the line stream is a terminal, one live line on ``live_stream`` (stderr),
redrawn at most ``rate_hz`` times a second; otherwise one plain line on ``line_stream`` every
``line_period_s`` wall seconds (default :attr:`Progress.LINE_PERIOD_S`, which ``groundsim run
--progress-every S`` sets), flushed, so a redirected job shows it is alive. ``enabled=False``
(``--quiet``) prints nothing; ``enabled=True`` forces the live line (``live`` decides it
outright). What the line says is the
job's: ``describe(done, total, elapsed_s, eta, **extra)`` (the default is a run's simulated
time and real-time ratio, :func:`run_line`).
"""
from __future__ import annotations

import math
import sys
import time
from typing import Callable, Optional


def eta_text(eta_s: float) -> str:
    return f"{eta_s:.0f} s" if math.isfinite(eta_s) else "?"


def run_line(label: str):
    """A simulated run's wording: ``label: t = ... / ... s (.. %), Nx real time, ETA ...``."""
    def describe(t_s: float, total_s: float, wall_s: float, eta_s: float) -> str:
        rt = t_s / wall_s if wall_s > 0 else 0.0
        return (f"{label}: t = {t_s:7.1f} / {total_s:.0f} s ({100 * t_s / total_s:5.1f} %), "
                f"{rt:6.0f}x real time, ETA {eta_text(eta_s)}")
    return describe


class Progress:
    """Progress of a long job (module docstring). ``label`` names a simulated run (the default
    wording); ``start`` is what was done before (a resumed campaign's runs on disk), and
    ``update(done)`` counts from it."""

    LINE_PERIOD_S = 10.0

    def __init__(self, label: str, total: float, enabled: Optional[bool] = None, rate_hz: float = 4.0,
                 line_period_s: Optional[float] = None, *, describe: Optional[Callable[..., str]] = None,
                 start: float = 0.0, live: Optional[bool] = None, live_stream=None, line_stream=None,
                 line_prefix: str = "progress: ", first_line_at_start: bool = False):
        self.live_stream = live_stream or sys.stderr
        self.line_stream = line_stream or sys.stdout
        self.enabled = True if enabled is None else bool(enabled)
        if live is None:                  # enabled=True forces the live line
            live = True if enabled is True else self.line_stream.isatty()
        self.live = live
        if line_period_s is None:
            line_period_s = Progress.LINE_PERIOD_S
        self.label = label
        self.total = total
        self.start = start
        self.describe = describe or run_line(label)
        self.line_prefix = line_prefix
        self.period = 1.0 / rate_hz if self.live else max(float(line_period_s), 0.0)
        self.t0 = time.perf_counter()
        self.next = self.t0 + (0.0 if self.live or first_line_at_start else self.period)
        self.drawn = False
        self.value = 0.0
        self.extra: dict = {}

    def text(self, value: float, wall_s: float, **extra) -> str:
        """The line for ``value`` done (since ``start``) after ``wall_s`` wall seconds."""
        left = self.total - self.start - value
        eta = left * wall_s / value if value > 0 and wall_s > 0 else float("inf")
        return self.describe(self.start + value, self.total, wall_s, eta, **extra)

    def update(self, value: float, **extra) -> None:
        self.value, self.extra = value, extra
        if not self.enabled:
            return
        now = time.perf_counter()
        if now < self.next:
            return
        self.next = now + self.period
        line = self.text(value, now - self.t0, **extra)
        if self.live:
            self.live_stream.write("\r" + line + " ")
            self.live_stream.flush()
            self.drawn = True
        else:
            self.line_stream.write(self.line_prefix + line + "\n")
            self.line_stream.flush()

    def done(self, final_line: bool = False, **extra) -> None:
        """End the live line; with ``final_line``, write the last state once more, either way."""
        if not self.enabled:
            return
        if final_line:
            line = self.text(self.value, time.perf_counter() - self.t0, **{**self.extra, **extra})
            if self.live:
                self.live_stream.write("\r" + line + "\n")
                self.live_stream.flush()
            else:
                self.line_stream.write(self.line_prefix + line + "\n")
                self.line_stream.flush()
            self.drawn = False
        elif self.live and self.drawn:
            self.live_stream.write("\n")
            self.live_stream.flush()
            self.drawn = False
