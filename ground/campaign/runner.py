"""One campaign run, as a plain function any engine can call (local pool, Dask worker).

``run_one(campaign, k, out_dir)`` draws run k's parameters from (campaign seed, k), builds the
scenario (an invalid draw is a failed run, not a crash), runs it in MIL or SIL under the
campaign's wall-time limit, computes the metrics of :mod:`ground.report` and returns a record
``{"row": {...}, "trace": {...}}``. It never raises for a run's own failure: the row's
``status`` is ``failed`` and ``error`` says why (exception, non-finite result, time limit).
A SIL run with a wheel outage (:mod:`ground.wheel_outages`) is ``degraded``: its metrics are
kept (with ``wheel_outages``), ``error`` names the outages, and it meets no criterion.

Before starting, it appends one line ``k pid host`` to ``OUT/attempts.log`` when OUT is
reachable from the worker (the local pool; a cluster with a shared file system): a count of
the runs actually started, which the resume tests check.
"""
from __future__ import annotations

import ctypes
import math
import os
import socket
import threading
import time
import traceback

import numpy as np

TRACE_POINTS = 400


class RunTimeLimit(Exception):
    """Raised inside a run that passed the campaign's time_limit_s."""


class _TimeLimit:
    """Raise RunTimeLimit in the calling thread after ``seconds`` (works in any thread, so in
    Dask's worker threads too, where SIGALRM cannot be used)."""

    def __init__(self, seconds: float):
        self.seconds = seconds
        self.tid = threading.get_ident()
        self.lock = threading.Lock()
        self.done = False
        self.timer = threading.Timer(seconds, self._fire)
        self.timer.daemon = True

    def _fire(self):
        with self.lock:
            if not self.done:
                ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(self.tid), ctypes.py_object(RunTimeLimit))

    def __enter__(self):
        self.timer.start()
        return self

    def __exit__(self, *exc):
        with self.lock:
            self.done = True
        self.timer.cancel()
        return False


def worker_name() -> str:
    try:
        from distributed import get_worker
        return get_worker().address
    except Exception:
        return f"{socket.gethostname()}:{os.getpid()}"


def _note_attempt(out_dir: str | None, k: int) -> None:
    if not out_dir or not os.path.isdir(out_dir):
        return
    line = f"{k} {os.getpid()} {socket.gethostname()}\n".encode()
    fd = os.open(os.path.join(out_dir, "attempts.log"), os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line)            # one short O_APPEND write: whole lines, even from many writers
    finally:
        os.close(fd)


def _trace(ts) -> dict:
    t = ts.col("time_s")
    step = max(1, int(math.ceil(t.size / TRACE_POINTS)))
    idx = np.arange(0, t.size, step)
    if idx[-1] != t.size - 1:
        idx = np.append(idx, t.size - 1)
    s_br = np.linalg.norm(np.column_stack([ts.col(f"sigma_BR{j}") for j in (1, 2, 3)]), axis=1)
    return {"time_s": t[idx].tolist(), "theta_hat": ts.cols("theta_hat")[idx].T.tolist(),
            "phi": ts.cols("phi")[idx].T.tolist(), "attitude_error": s_br[idx].tolist()}


def _finite(x) -> bool:
    if isinstance(x, (list, tuple)):
        return all(_finite(v) for v in x)
    return not isinstance(x, float) or math.isfinite(x)


def simulate(camp, k: int, scen: dict, emu: dict | None, sensor_seed: int, workdir: str | None = None):
    """Build and run one scenario; returns (scenario, timeseries, wall_s, switch_times, baseline ts)."""
    from ground.scenario import build_scenario, with_controller
    sc = build_scenario(scen, f"{camp.source} run {k}")
    if camp.file.mode == "mil":
        from ground.mil import run_mil
        res = run_mil(sc, quiet=True)
        base = None
        if sc.file.baseline:
            base = run_mil(with_controller(sc, gamma=0.0, k_icl=0.0), quiet=True).ts
        return sc, res.ts, res.wall_time_s, res.switch_times_s, base, []
    import tempfile
    import yaml
    from ground.sil import SilError, SilOptions, run_sil
    with tempfile.TemporaryDirectory(prefix=f"rwhil-campaign-{k}-", dir=workdir) as tmp:
        emu_file = os.path.join(tmp, "emulator-truth.yaml")
        with open(emu_file, "w") as f:
            yaml.safe_dump(emu, f)
        opts = SilOptions(seed=sensor_seed, quiet=True, emulator=emu_file)
        try:
            res = run_sil(sc, tmp, opts)
        except SilError as e:
            raise RuntimeError(str(e)) from None
    return sc, res.ts, res.wall_time_s, res.switch_times_s, None, list(getattr(res, "wheel_outages", []))


def run_one(camp, k: int, out_dir: str | None = None, on_result=None) -> dict:
    """Run k of the campaign; always returns a record (see the module docstring).
    ``on_result(sc, ts, wall_s, switch_times, baseline)``, if given, sees the raw result of an
    ok run (``groundsim campaign --only K`` writes the full report with it)."""
    from ground.campaign.spec import draw_run
    from ground.report import compute_metrics

    _note_attempt(out_dir, k)
    t_start = time.time()
    t0 = time.perf_counter()
    row = {"run": int(k), "status": "failed", "error": None, "wall_s": None, "worker": worker_name(),
           "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    trace = None
    metrics = None
    try:
        scen, emu, sensor_seed, cols = draw_run(camp, k)
        row["sensor_seed"] = sensor_seed
        row["params"] = cols
        with _TimeLimit(camp.file.time_limit_s):
            sc, ts, _, switch_times, base, outages = simulate(camp, k, scen, emu, sensor_seed)
            if not np.all(np.isfinite(ts.table())):
                bad = np.nonzero(~np.all(np.isfinite(ts.table()), axis=1))[0][0]
                raise FloatingPointError(f"non-finite state from t = {float(ts.col('time_s')[bad]):.6g} s")
            exclude = None
            if outages:
                from ground.wheel_outages import outage_mask
                exclude = outage_mask(ts.col("time_s"), outages, ts.n)
            metrics = compute_metrics(ts, sc.controller.lambda_bar, sc.file.metrics.settle_s, switch_times,
                                      sc.file.duration_s, base, sc.satellite.wheels.max_torque_Nm, exclude=exclude)
            trace = _trace(ts)
            result = (sc, ts, _, switch_times, base)
        if not _finite(list(v for v in metrics.values() if isinstance(v, (float, list)))):
            raise FloatingPointError("non-finite metric: " + ", ".join(
                kk for kk, v in metrics.items() if isinstance(v, (float, list)) and not _finite(v)))
        row["status"] = "ok"
        if outages:                  # a wheel was lost: recorded as such, and it meets no criterion
            from ground.wheel_outages import describe
            metrics["wheel_outages"] = outages
            row["status"] = "degraded"
            row["error"] = f"wheel outages: {describe(outages)}"
    except RunTimeLimit:
        row["error"] = f"time limit: run passed time_limit_s = {camp.file.time_limit_s:g} s"
    except Exception as e:          # noqa: BLE001 - a run's own failure is data, the campaign goes on
        row["error"] = f"{type(e).__name__}: {e}".strip()
        row["traceback"] = traceback.format_exc(limit=6)
        metrics = None
    wall = time.perf_counter() - t0
    row["wall_s"] = wall
    row["t_start_unix"], row["t_end_unix"] = t_start, t_start + wall
    if metrics is not None:
        metrics["wall_time_s"] = wall
        metrics["realtime_ratio"] = float(scen["duration_s"]) / wall if wall > 0 else None
    row["metrics"] = metrics
    row["criteria"] = {c.name: (c.met(metrics) if row["status"] == "ok" else False) for c in camp.criteria}
    if on_result is not None and row["status"] == "ok":
        on_result(*result)
    return {"row": row, "trace": trace}
