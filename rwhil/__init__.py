"""rwhil from Python: run a scenario, identify a log, run a campaign, and get the results as
pandas DataFrames (the same files the commands write, read back: a notebook and
``groundsim run`` see the same numbers).

>>> import rwhil
>>> run = rwhil.run_scenario("journal-case1", mode="mil", duration_s=300)
>>> run.timeseries[["theta_hat3", "phi3"]].tail()          # indexed by time_s
>>> run.metrics["lambda_cross_time_s"]

Each function calls the command's own code (``groundsim run``, ``groundsim identify``,
``groundsim campaign``) with the arguments it is given and reads its output folder:

- :func:`run_scenario` → :class:`RunResult` (``metrics.json``, ``timeseries.csv``, in SIL
  ``timeseries_sil.csv``, the baseline's time series when there is one);
- :func:`load_run` → the same from a folder a ``groundsim run`` wrote earlier;
- :func:`identify` → :class:`IdentifyResult` (``identification.json``, the log as a DataFrame);
- :func:`run_campaign` → :class:`CampaignResult` (one row per run: ``results.csv``).

A failed command raises :class:`CommandError` with its exit code and what it printed on
stderr (the same message the command line shows).
"""
from __future__ import annotations

from rwhil.api import (CampaignResult, CommandError, IdentifyResult, RunResult, identify, load_run,
                       run_campaign, run_scenario)

__all__ = ["run_scenario", "load_run", "identify", "run_campaign", "RunResult", "IdentifyResult",
           "CampaignResult", "CommandError"]
