"""`groundsim bench campaign [--json] [--runs N] [--duration-s S] [--repeat R]`.

The same small campaign (journal case 1 in MIL, shortened to S simulated seconds, N runs) on
three engines, interleaved R times (medians reported): a local pool with 1 worker, with 2
workers, and a 2-worker Dask cluster started with Dask's own CLI on loopback (``dask
scheduler`` + two ``dask worker --nthreads 1``; started before the clock runs, as a user
would have it running). Each repetition writes into a fresh temporary folder.

Keys:

- ``runs_per_min_local_1``, ``runs_per_min_local_2``, ``runs_per_min_dask_2``: runs / wall
  minute of the whole campaign (engine start, submission, the runs, the atomic record writes;
  not the final table/plots, which are done once per campaign);
- ``overhead_pct`` (local, 2 workers; ``overhead_pct_local_1``, ``overhead_pct_dask_2`` too):
  the share of the workers' wall time not spent inside runs, ``100 (1 - sum(run wall_s) /
  (workers * campaign wall))``;
  ``drain_pct``: the part of it at the end, when fewer runs than workers are left (idle by
  construction in a finite campaign), ``overhead_pct_without_drain`` the rest;
- ``scaling_efficiency_2``: ``runs_per_min_local_2 / (2 runs_per_min_local_1)``; on a shared
  2-core machine it also measures the other load (``loadavg_*`` says how much there was;
  ``run_slowdown_local_2``, the mean run time with 2 workers over that with 1, how much the
  runs themselves slowed down for lack of a free core).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from flightsw.netutil import free_tcp_port


def _spec(tmp: Path, runs: int, duration_s: float) -> Path:
    spec = {"name": "bench", "scenario": "journal-case1", "runs": runs, "seed": 1, "time_limit_s": 3600,
            "parameters": {"duration_s": {"dist": "fixed", "value": duration_s},
                           "fault_injection[0].wheel": {"dist": "choice", "values": [1, 2, 3, 4]},
                           "fault_injection[0].value": {"dist": "uniform", "low": 0.0, "high": 0.9},
                           "satellite.initial.omega_rad_s": {"dist": "normal", "mean": 0.0, "std": 0.005}},
            "criteria": {"converged": "degraded_within_0p05_time_s < 2000"}}
    p = tmp / "bench.yaml"
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    return p


def _one(camp, engine, workers: int, tmp: Path, tag: str) -> dict:
    from ground.campaign.engine import campaign_progress, execute
    from ground.campaign.store import RunStore
    out = Path(tempfile.mkdtemp(prefix=f"{tag}-", dir=tmp))
    store = RunStore(out)
    store.open(camp)
    t0 = time.perf_counter()
    counts = execute(camp, store, engine, list(range(camp.file.runs)), campaign_progress(camp.file.runs, 0, enabled=False))
    wall = time.perf_counter() - t0
    recs = store.records(camp.file.runs)
    store.close()
    if counts["failed"] or len(recs) != camp.file.runs:
        raise RuntimeError(f"{tag}: {counts['failed']} failed runs, {len(recs)} records: "
                           + "; ".join(str(r["row"]["error"]) for r in recs if r["row"]["status"] != "ok"))
    busy = sum(r["row"]["wall_s"] for r in recs)
    # the drain: from the moment fewer runs than workers are left, workers fall idle by
    # construction (a finite campaign), not because of the engine
    ends = sorted(r["row"]["t_end_unix"] for r in recs)
    drain = sum(ends[-1] - e for e in ends[-workers:])     # idle while the last run still runs
    return {"wall_s": wall, "runs_per_min": 60.0 * camp.file.runs / wall,
            "overhead_pct": 100.0 * (1.0 - busy / (workers * wall)),
            "drain_pct": 100.0 * drain / (workers * wall),
            "mean_run_s": busy / len(recs)}


class _Cluster:
    def __init__(self, n: int, tmp: Path):
        bindir = Path(sys.executable).parent
        self.port = free_tcp_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.procs = []
        log = open(tmp / "dask.log", "w")
        self.procs.append(subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port",
                                            str(self.port), "--no-dashboard"], stdout=log, stderr=subprocess.STDOUT))
        for i in range(n):
            self.procs.append(subprocess.Popen([str(bindir / "dask"), "worker", self.address, "--nthreads", "1",
                                                "--nworkers", "1", "--no-nanny", "--host", "127.0.0.1",
                                                "--no-dashboard"], stdout=log, stderr=subprocess.STDOUT))
        from distributed import Client
        with Client(self.address, timeout=60) as c:
            c.wait_for_workers(n, timeout=120)
            c.run(_warm)          # imports + numba cache load, as the local pool's initializer does

    def stop(self):
        for p in reversed(self.procs):
            p.terminate()
        for p in reversed(self.procs):
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


def _warm():
    from ground.campaign.engine import _warm_up
    _warm_up()


def measure(runs: int = 12, duration_s: float = 1000.0, repeat: int = 3, dask: bool = True) -> dict:
    from ground.campaign.engine import DaskEngine, LocalEngine
    from ground.campaign.spec import load_campaign

    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="rwhil-bench-campaign-") as td:
        tmp = Path(td)
        camp = load_campaign(_spec(tmp, runs, duration_s))
        cluster = _Cluster(2, tmp) if dask else None
        res: dict[str, list] = {"local_1": [], "local_2": [], "dask_2": []}
        try:
            for r in range(repeat):
                res["local_1"].append(_one(camp, LocalEngine(1), 1, tmp, f"l1-{r}"))
                res["local_2"].append(_one(camp, LocalEngine(2), 2, tmp, f"l2-{r}"))
                if cluster is not None:
                    res["dask_2"].append(_one(camp, DaskEngine(address=cluster.address), 2, tmp, f"d2-{r}"))
        finally:
            if cluster is not None:
                cluster.stop()
    med = {k: {m: statistics.median(x[m] for x in v) for m in v[0]} for k, v in res.items() if v}
    out = {"runs_per_min_local_1": med["local_1"]["runs_per_min"],
           "runs_per_min_local_2": med["local_2"]["runs_per_min"],
           "runs_per_min_dask_2": med["dask_2"]["runs_per_min"] if "dask_2" in med else None,
           "overhead_pct": med["local_2"]["overhead_pct"],
           "overhead_pct_local_1": med["local_1"]["overhead_pct"],
           "overhead_pct_dask_2": med["dask_2"]["overhead_pct"] if "dask_2" in med else None,
           "scaling_efficiency_2": med["local_2"]["runs_per_min"] / (2.0 * med["local_1"]["runs_per_min"]),
           "scaling_efficiency_dask_2": (med["dask_2"]["runs_per_min"] / (2.0 * med["local_1"]["runs_per_min"])
                                         if "dask_2" in med else None),
           "overhead_pct_without_drain": med["local_2"]["overhead_pct"] - med["local_2"]["drain_pct"],
           "drain_pct": {k: v["drain_pct"] for k, v in med.items()},
           "mean_run_s": {k: v["mean_run_s"] for k, v in med.items()},
           # > 1: the runs themselves got slower with 2 workers (CPU shared with other load)
           "run_slowdown_local_2": med["local_2"]["mean_run_s"] / med["local_1"]["mean_run_s"],
           "runs": runs, "duration_s": duration_s, "repeat": repeat, "cpu_count": os.cpu_count(),
           "loadavg_before": list(load0), "loadavg_after": list(os.getloadavg()),
           "all": res}
    return out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="groundsim bench campaign")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    ap.add_argument("--runs", type=int, default=12, help="runs per campaign (default 12)")
    ap.add_argument("--duration-s", type=float, default=1000.0, help="simulated seconds per run (default 1000)")
    ap.add_argument("--repeat", type=int, default=3, help="interleaved repetitions, medians reported (default 3)")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask cluster")
    args = ap.parse_args(argv)
    if args.runs < 1 or args.repeat < 1 or args.duration_s <= 0:
        print("error: --runs and --repeat must be >= 1, --duration-s > 0", file=sys.stderr)
        return 2
    if not args.no_dask:
        try:
            import distributed  # noqa: F401
        except ImportError:
            print("error: the Dask part needs pip install 'rwhil[campaign]' (or --no-dask)", file=sys.stderr)
            return 2
    r = measure(args.runs, args.duration_s, args.repeat, dask=not args.no_dask)
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        for k, v in r.items():
            if k != "all":
                print(f"{k}: {v}")
    return 0
