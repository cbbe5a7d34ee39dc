"""What a closed-loop run returns: :class:`MilResult` (:func:`ground.mil.run_mil`) and
:class:`SilResult` (:func:`ground.sil.run_sil`), both a :class:`RunResult`.

Times are seconds; ``ts`` is the :class:`ground.timeseries.TimeSeries` of the run (its rows so
far when it stopped early); ``interrupted`` the signal that stopped it
(:mod:`ground.interrupt`; None: it ran to its end).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class RunResult:
    ts: Any                                   # ground.timeseries.TimeSeries
    wall_time_s: float
    realtime_ratio: float                     # simulated over wall time
    switch_times_s: list                      # the guidance's mode switches
    interrupted: Any = None                   # the stopping signal, or None


@dataclass
class MilResult(RunResult):
    prop: Any = None                          # the final truth (ground.dynamics.Propagator)
    phi_exposed: bool = True                  # False: phi reconstructed from applied / commanded torque
    estimator: str = "truth"                  # "flight": the attitude task ran in process
    estimation_error: dict | None = None      # estimator "flight": attitude error vs the truth, deg
    estimator_health: dict | None = None      # estimator "flight": the attitude task's counters


@dataclass
class SilResult(RunResult):
    extra: np.ndarray = None                  # the extra columns (EXTRA_COLUMNS*), one row per record
    extra_names: list = field(default_factory=list)
    effectiveness_true: list | None = None    # per wheel, delivered / commanded (the emulator's truth)
    effectiveness_extra: dict = field(default_factory=dict)
    link_counters: dict = field(default_factory=dict)
    last_tlm: Any = None                      # the telemetry the last period used
    telemetry_seqs: list = field(default_factory=list)
    flight_exit_code: int | None = None
    flight_events: list = field(default_factory=list)
    est_seqs: list = field(default_factory=list)
    answer_latency_s: np.ndarray = None       # per period, the flight's answer minus the send
    work: Path | None = None                  # the flight's folder (<out>/flight)
    estimator: str = "mekf"
    opts: Any = None                          # the ground.sil.SilOptions of the run
    status: str = "completed"                 # completed | degraded | flight_exited | interrupted
    estimator_health: dict | None = None
    wheel_outages: list = field(default_factory=list)
    planned_duration_s: float = 0.0
    flight_stderr: str = ""
