"""The Python API's functions and result types (see :mod:`rwhil`).

The functions run the commands' own entry points in this process with an argument list, so a
result is exactly what the command writes: a change to a command shows here without a second
implementation to keep in step. Progress lines are off (``--quiet``); what a command prints
on stdout is kept in ``result.log``.
"""
from __future__ import annotations

import contextlib
import io
import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Sequence

import pandas as pd

PathLike = str | Path


class CommandError(RuntimeError):
    """A command failed: ``code`` its exit code, ``stderr`` what it printed there."""

    def __init__(self, command: str, code: int, stderr: str):
        self.command, self.code, self.stderr = command, code, stderr
        super().__init__(f"{command} exited with {code}: {stderr.strip() or '(nothing on stderr)'}")


def _call(command: str, main: Callable[[list[str]], int], argv: list[str]) -> str:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = int(main(argv) or 0)
        except SystemExit as e:            # argparse's own errors (bad option values)
            code = int(e.code or 0) if not isinstance(e.code, str) else 2
            if isinstance(e.code, str):
                err.write(e.code)
    if code != 0:
        raise CommandError(command, code, err.getvalue())
    return out.getvalue()


def _out_dir(out: PathLike | None, prefix: str) -> Path:
    return Path(out) if out is not None else Path(tempfile.mkdtemp(prefix=f"rwhil-{prefix}-"))


def _read_csv(path: Path, index: str | None = "time_s") -> pd.DataFrame | None:
    if not path.exists():
        return None
    df = pd.read_csv(path)
    if index is not None and index in df.columns:
        df = df.set_index(index)
    return df


@dataclass(frozen=True)
class RunResult:
    """One closed-loop run, as ``groundsim run`` wrote it to ``out``.

    ``timeseries``: ``timeseries.csv`` (one row per control period, indexed by ``time_s``;
    columns and units: :mod:`ground.timeseries`); ``sil``: ``timeseries_sil.csv`` in SIL/HIL
    (measured wheels, estimation errors, timing, safe mode; None in MIL); ``baseline``: the
    non-adaptive run's time series when one was run (MIL); ``metrics``: ``metrics.json``
    (definitions: :mod:`ground.report`); ``summary``: ``summary.md``; ``plots``: the PNGs."""
    out: Path
    metrics: dict[str, Any]
    timeseries: pd.DataFrame
    sil: pd.DataFrame | None = None
    baseline: pd.DataFrame | None = None
    summary: str = ""
    plots: tuple[Path, ...] = ()
    log: str = ""

    @property
    def theta_hat(self) -> pd.DataFrame:
        """θ̂ per wheel (columns ``theta_hat1`` …) beside nothing else, indexed by time."""
        return self.timeseries.filter(regex=r"^theta_hat\d+$")

    @property
    def phi(self) -> pd.DataFrame:
        """The truth health φ per wheel, indexed by time."""
        return self.timeseries.filter(regex=r"^phi\d+$")


def load_run(out: PathLike, log: str = "") -> RunResult:
    """The :class:`RunResult` of a folder ``groundsim run`` wrote."""
    out = Path(out)
    mpath = out / "metrics.json"
    if not mpath.exists():
        raise FileNotFoundError(f"{mpath}: not a run folder (no metrics.json)")
    metrics = json.loads(mpath.read_text())
    ts = _read_csv(out / "timeseries.csv")
    if ts is None:
        raise FileNotFoundError(f"{out / 'timeseries.csv'}: the run wrote no time series")
    summary = (out / "summary.md").read_text() if (out / "summary.md").exists() else ""
    plots = tuple(out / p for p in metrics.get("plots") or [] if (out / p).exists())
    return RunResult(out=out, metrics=metrics, timeseries=ts, sil=_read_csv(out / "timeseries_sil.csv"),
                     baseline=_read_csv(out / "timeseries_baseline.csv"), summary=summary, plots=plots, log=log)


def run_scenario(scenario: PathLike = "paper-hil", mode: Literal["mil", "sil"] = "sil", *,
                 out: PathLike | None = None, duration_s: float | None = None, baseline: bool = False,
                 plots: bool = False, seed: int = 0, estimator: Literal["mekf", "truth"] = "mekf",
                 extra_args: Sequence[str] = ()) -> RunResult:
    """Run a scenario closed loop (``groundsim run``) and return its report as DataFrames.

    ``scenario``: a shipped name (``groundsim run --help`` lists the modes; the names are the
    files in ``ground/scenarios/``) or a path to a YAML file. ``mode``: ``mil`` (the flight
    tasks and the truth in one process) or ``sil`` (``flightsw run`` as a subprocess, the UDP
    link, emulated drives). ``out``: the report folder (default: a new temporary folder, kept).
    ``duration_s``: shorten the run. ``baseline``: MIL only, also run the non-adaptive
    controller (the torque comparison). ``plots``: write the PNGs too (slower).
    ``extra_args``: further ``groundsim run`` options as on the command line (e.g.
    ``["--hil-step", "b", "--wheel-feedback", "observer"]``)."""
    from ground.run import main
    if mode not in ("mil", "sil"):
        raise ValueError(f"mode must be 'mil' or 'sil', got {mode!r} (hil: groundsim run --mode hil)")
    out_dir = _out_dir(out, "run")
    argv = ["--scenario", str(scenario), "--mode", mode, "--out", str(out_dir), "--quiet", "--seed", str(seed),
            "--estimator", estimator]
    if duration_s is not None:
        argv += ["--duration", repr(float(duration_s))]
    if not baseline:
        argv.append("--no-baseline")
    if not plots:
        argv.append("--no-plots")
    argv += list(extra_args)
    log = _call("groundsim run", main, argv)
    return load_run(out_dir, log=log)


@dataclass(frozen=True)
class IdentifyResult:
    """``groundsim identify``'s result: ``result`` (``identification.json``: the effects found,
    their parameters, the errors before and after), ``log`` the input log as a DataFrame
    (indexed by ``time_s`` when it has one), ``model`` the model file with the effects added."""
    out: Path
    result: dict[str, Any]
    log: pd.DataFrame
    model: Path
    report: str = ""
    effects: list[dict[str, Any]] = field(default_factory=list)


def identify(log: PathLike, model: PathLike, *, out: PathLike | None = None,
             columns: PathLike | None = None) -> IdentifyResult:
    """Find the effect ``model`` lacks from ``log`` and fit it (``groundsim identify LOG
    --model MODEL --out DIR``). ``columns``: a column map for a log in another tool's
    convention. ``out``: the result folder (default: a new temporary folder, kept)."""
    from ground.identify.cli import main
    out_dir = _out_dir(out, "identify")
    argv = [str(log), "--model", str(model), "--out", str(out_dir)]
    if columns is not None:
        argv += ["--columns", str(columns)]
    _call("groundsim identify", main, argv)
    result = json.loads((out_dir / "identification.json").read_text())
    report = (out_dir / "report.md").read_text() if (out_dir / "report.md").exists() else ""
    return IdentifyResult(out=out_dir, result=result, log=_read_csv(Path(log)), model=out_dir / "model.yaml",
                          report=report, effects=list(result.get("effects") or []))


@dataclass(frozen=True)
class CampaignResult:
    """``groundsim campaign``'s result: ``runs`` one row per run (``results.csv``: status, drawn
    parameters, metrics, criteria; list values as JSON text), ``summary`` (``summary.md``)."""
    out: Path
    runs: pd.DataFrame
    summary: str = ""


def run_campaign(spec: PathLike, *, out: PathLike | None = None, workers: int = 1,
                 plots: bool = False) -> CampaignResult:
    """Run a Monte Carlo campaign on a local process pool (``groundsim campaign SPEC --out DIR
    --workers N``; the spec format: :mod:`ground.campaign.spec`). ``out`` resumes a folder
    that holds this campaign (default: a new temporary folder, kept)."""
    from ground.campaign.cli import main
    out_dir = _out_dir(out, "campaign")
    argv = [str(spec), "--out", str(out_dir), "--workers", str(int(workers)), "--quiet"]
    if not plots:
        argv.append("--no-plots")
    _call("groundsim campaign", main, argv)
    runs = pd.read_csv(out_dir / "results.csv")
    summary = (out_dir / "summary.md").read_text() if (out_dir / "summary.md").exists() else ""
    return CampaignResult(out=out_dir, runs=runs, summary=summary)
