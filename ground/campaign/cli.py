"""`groundsim campaign SPEC.yaml --out DIR [--workers N] [--scheduler ADDR|jobqueue] [--only K]`.

Runs a Monte Carlo campaign (:mod:`ground.campaign.spec` for the SPEC format) and writes
``DIR/results.parquet``, ``DIR/results.csv``, ``DIR/summary.md`` and ``DIR/plots/``
(:mod:`ground.campaign.store` for the folder layout). Started again with the same ``--out``
after a stop (SIGTERM, SIGKILL, a dead worker) it runs only the runs without a record.

Engines: a local process pool with ``--workers`` processes (default: all cores); with
``--scheduler tcp://HOST:PORT`` a Dask cluster (``dask scheduler`` / ``dask worker``); with
``--scheduler jobqueue`` a dask-jobqueue cluster (Slurm/PBS) described by the SPEC's
``cluster:`` section, scaled to ``cluster.jobs`` jobs. The results do not depend on the engine.

``--only K`` runs run K alone in this process and writes its full report folder
``DIR/run-K/`` (metrics.json, timeseries.csv, plots, as ``groundsim run``); when DIR already
holds run K's record it says whether the two agree (MIL runs are reproduced exactly).

Needs the ``campaign`` extra (``pip install '.[campaign]'``: pyarrow for the tables, Dask for
``--scheduler``); without pyarrow it exits 2 saying so before any run (``--only K`` writes no
table and runs without it).

Exit codes: 0 all runs on disk, 1 runs missing at the end, 2 bad SPEC / arguments / the
``campaign`` extra not installed, 143 / 130 stopped by SIGTERM / SIGINT (the records on disk
kept, the runs finished in flight recorded; the same command resumes).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

from flightsw.configschema import ConfigError

# the row fields that must agree between two executions of one run (not wall time / worker)
VOLATILE = {"wall_s", "worker", "started_utc", "traceback", "wall_time_s", "realtime_ratio", "t_start_unix", "t_end_unix"}


def comparable(rec: dict) -> dict:
    """A record without what depends on the machine and the moment (for equality checks)."""
    r = dict(rec["row"])
    for k in VOLATILE:
        r.pop(k, None)
    if r.get("metrics"):
        r["metrics"] = {k: v for k, v in r["metrics"].items() if k not in VOLATILE}
    return {"row": r, "trace": rec.get("trace")}


def finish(out: Path, camp, store, engine_desc: str, wall_s: float | None, plots: bool = True) -> dict:
    from ground.campaign.store import write_tables
    from ground.campaign.summary import criterion_rates, make_plots, write_summary
    recs = store.records(camp.file.runs)
    write_tables(out, recs)
    files = make_plots(out, camp, recs) if plots else []
    write_summary(out, camp, recs, engine_desc, wall_s, files)
    return {"records": recs, "rates": criterion_rates(camp, recs)}


def missing_extra() -> str | None:
    """Why a campaign cannot write its results here (None: it can). pyarrow (the Parquet and
    CSV tables) is the ``campaign`` extra, not a dependency of the flight software or of the
    other ground tools; ``--only K`` writes no table and does without it."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return ("the campaign's results table needs pyarrow, which is not installed: "
                "pip install '.[campaign]' (from the source tree; 'rwhil[campaign]' from an index)")
    return None


def run_only(camp, out: Path, k: int, no_plots: bool) -> int:
    from ground.campaign.runner import run_one
    from ground.campaign.store import RunStore
    from ground.report import write_report

    if not 0 <= k < camp.file.runs:
        print(f"error: --only {k}: the campaign has runs 0..{camp.file.runs - 1}", file=sys.stderr)
        return 2
    run_dir = out / f"run-{k:05d}"

    def report(sc, ts, wall, sw, base):
        write_report(run_dir, sc, ts, wall, sc.file.duration_s / wall, sw, baseline=base, make_plots=not no_plots)
    rec = run_one(camp, k, on_result=report)
    store = RunStore(out)
    stored = store.read(k) if store.path(k).exists() else None
    print(f"run {k}: {rec['row']['status']}" + (f" ({rec['row']['error']})" if rec["row"]["error"] else ""))
    for key, v in (rec["row"].get("params") or {}).items():
        print(f"  {key} = {v}")
    if rec["row"]["status"] == "ok":
        print(f"wrote {run_dir / 'metrics.json'}")
    for c, met in rec["row"]["criteria"].items():
        print(f"  {c}: {'met' if met else 'not met'}")
    if stored is not None:
        same = comparable(stored) == comparable(json.loads(json.dumps(rec, default=float)))
        print(f"stored record {store.path(k)}: {'identical' if same else 'DIFFERS'} (parameters, metrics, trace)")
        return 0 if same else 1
    return 0


def main(argv: list[str]) -> int:
    """The command, with SIGTERM / SIGINT outside the runs (loading the SPEC, writing the
    tables) a one-line stop too: 143 / 130, no traceback, the records on disk kept."""
    from ground.campaign.engine import Stopped, _install_stop_handlers, _restore
    old = _install_stop_handlers()
    try:
        return _main(argv)
    except (Stopped, KeyboardInterrupt) as e:
        name = str(e) if isinstance(e, Stopped) else "SIGINT"
        print(f"\ngroundsim campaign: stopped ({name}); the records on disk are kept: run the same "
              "command again to finish", file=sys.stderr)
        return 128 + int(getattr(signal.Signals, name, signal.SIGINT))
    except OSError as e:                 # a full disk, a read-only folder: the records written stay
        where = e.filename or args_out(argv)
        print(f"groundsim campaign: error: {where}: {e.strerror or e}; the records on disk are kept "
              "(free space, then run the same command again)", file=sys.stderr)
        return 1
    finally:
        _restore(old)


def args_out(argv: list[str]) -> str:
    """--out's value in argv (for an error raised before or outside argparse's result)."""
    for i, a in enumerate(argv):
        if a == "--out" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--out="):
            return a.split("=", 1)[1]
    return "--out"


def _main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="groundsim campaign")
    ap.add_argument("spec", help="campaign SPEC YAML (see ground/campaign/spec.py)")
    ap.add_argument("--out", required=True, help="output folder (resumed when it holds this campaign)")
    ap.add_argument("--workers", type=int, default=None, help="local pool size (default: all cores)")
    ap.add_argument("--scheduler", default=None,
                    help="tcp://HOST:PORT of a Dask scheduler, or 'jobqueue' for the SPEC's cluster section")
    ap.add_argument("--only", type=int, default=None, metavar="K", help="run run K alone (full report in OUT/run-K)")
    ap.add_argument("--quiet", action="store_true", help="no progress output")
    ap.add_argument("--no-plots", action="store_true", help="write no PNG plots (tables only)")
    ap.add_argument("--log-every", type=float, default=30.0, help="seconds between progress log lines "
                    "when stderr is not a terminal (default 30)")
    args = ap.parse_args(argv)
    from ground.campaign.spec import load_campaign
    try:
        camp = load_campaign(args.spec)
        if args.workers is not None and args.workers < 1:
            raise ConfigError("--workers", "--workers", f"must be >= 1, got {args.workers}")
        if args.scheduler == "jobqueue" and camp.file.cluster is None:
            raise ConfigError(args.spec, "cluster", "--scheduler jobqueue needs a cluster: section in the SPEC")
        if args.scheduler and args.scheduler != "jobqueue" and "://" not in args.scheduler:
            raise ConfigError("--scheduler", "--scheduler", f"expected tcp://HOST:PORT or jobqueue, got {args.scheduler!r}")
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from ground.cli_checks import first, out_dir, scheduler_reachable
    if (problem := first(out_dir("--out", args.out), scheduler_reachable("--scheduler", args.scheduler))) is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    out = Path(args.out)
    if args.only is not None:
        return run_only(camp, out, args.only, args.no_plots)
    problem = missing_extra()
    if problem is not None:               # before any run: the tables are written at the end
        print(f"groundsim campaign: error: {problem}", file=sys.stderr)
        return 2

    from ground.campaign.engine import (DaskEngine, LocalEngine, campaign_progress, execute, jobqueue_cluster,
                                        recover_handover)
    from ground.campaign.store import RunStore
    store = RunStore(out)
    try:
        store.open(camp)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        if args.scheduler == "jobqueue":
            cluster = jobqueue_cluster(camp.file.cluster)
            cluster.scale(jobs=camp.file.cluster.jobs)
            engine = DaskEngine(cluster=cluster)
        elif args.scheduler:
            engine = DaskEngine(address=args.scheduler)
        else:
            engine = LocalEngine(args.workers or os.cpu_count() or 1, private_fds=store.private_fds())
    except RuntimeError as e:
        print(f"groundsim campaign: error: {e}", file=sys.stderr)
        store.close()
        return 2
    recover_handover(store)             # the runs a killed campaign's workers had finished
    done = store.done()
    todo = [k for k in range(camp.file.runs) if k not in done]
    prog = campaign_progress(camp.file.runs, camp.file.runs - len(todo), log_every_s=args.log_every,
                             enabled=not args.quiet)
    if not args.quiet:
        print(f"{camp.file.name}: {camp.file.runs} runs, {len(done & set(range(camp.file.runs)))} already on disk, "
              f"{len(todo)} to run ({engine.describe() if engine.name == 'local' else 'Dask'})", file=sys.stderr)
    t0 = time.monotonic()
    desc = engine.describe() if engine.name == "local" else (args.scheduler or "Dask")
    try:
        counts = execute(camp, store, engine, todo, prog) if todo else {"done": 0, "failed": 0, "stopped": False}
    except RuntimeError as e:
        print(f"\ngroundsim campaign: error: {e}", file=sys.stderr)
        store.close()
        return 2
    wall = time.monotonic() - t0
    prog.done(final_line=True, running=0)
    res = finish(out, camp, store, desc, wall, plots=not args.no_plots)
    store.close()
    n_disk = len(res["records"])
    print(f"{camp.file.name}: {n_disk}/{camp.file.runs} runs on disk "
          f"({sum(1 for r in res['records'] if r['row']['status'] != 'ok')} failed); wrote {out / 'results.parquet'}, "
          f"{out / 'results.csv'}, {out / 'summary.md'}")
    for r in res["rates"]:
        lo, hi = r["ci95"]
        print(f"  {r['name']}: {r['met']}/{r['runs']} = {100 * r['rate']:.1f} % (95 % CI {100 * lo:.1f}–{100 * hi:.1f} %)")
    if counts["stopped"]:
        print(f"stopped ({counts['stopped']}): run the same command again to finish the "
              f"{camp.file.runs - n_disk} missing runs", file=sys.stderr)
        return 128 + int(getattr(signal.Signals, counts["stopped"], signal.SIGTERM))
    return 0 if n_disk == camp.file.runs else 1
