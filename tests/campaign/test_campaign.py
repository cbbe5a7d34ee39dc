"""`groundsim campaign`: SPEC validation, deterministic draws, the local pool against a real Dask
cluster (scheduler and workers started with Dask's own CLI on loopback), a killed worker, a
SIGKILLed campaign resumed, failing runs, the summary's rates and intervals.

Runs are journal case 1 in MIL shortened to a few hundred simulated seconds (~0.3-1 s each).
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from flightsw.netutil import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
GROUNDSIM = [sys.executable, "-m", "ground.cli"]
VOLATILE = {"wall_s", "worker", "started_utc", "traceback", "wall_time_s", "realtime_ratio", "t_start_unix", "t_end_unix"}


def write_spec(tmp: Path, name="t", runs=6, duration_s=200.0, **extra) -> Path:
    spec = {"name": name, "scenario": "journal-case1", "runs": runs, "seed": 11, "time_limit_s": 120,
            "parameters": {
                "duration_s": {"dist": "fixed", "value": duration_s},
                "fault_injection[0].wheel": {"dist": "choice", "values": [1, 2, 3, 4]},
                "fault_injection[0].value": {"dist": "uniform", "low": 0.0, "high": 0.9},
                "satellite.initial.omega_rad_s": {"dist": "normal", "mean": 0.0, "std": 0.005},
                "satellite.inertia_kg_m2": {"dist": "uniform", "low": 0.9, "high": 1.1, "apply": "scale"}},
            "criteria": {"attitude_small": "attitude_error_final < 1e-6",
                         "healthy_below_2pct": "mean_error_healthy_pct < 2"}}
    for k, v in extra.items():
        if k == "parameters":
            spec["parameters"].update(v)
        else:
            spec[k] = v
    p = tmp / f"{name}.yaml"
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    return p


def campaign(*args, timeout=300, **kw):
    return subprocess.run(GROUNDSIM + ["campaign", *map(str, args)], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, **kw)


def records(out: Path) -> dict[int, dict]:
    return {int(p.stem.split("-")[1]): json.loads(p.read_text()) for p in sorted((out / "runs").glob("run-*.json"))}


def comparable(rec):
    r = {k: v for k, v in rec["row"].items() if k not in VOLATILE}
    if r.get("metrics"):
        r["metrics"] = {k: v for k, v in r["metrics"].items() if k not in VOLATILE}
    return r, rec["trace"]


def attempts(out: Path) -> dict[int, int]:
    n: dict[int, int] = {}
    p = out / "attempts.log"
    for line in (p.read_text().splitlines() if p.exists() else []):
        k = int(line.split()[0])
        n[k] = n.get(k, 0) + 1
    return n


def wait_for(cond, timeout_s, what):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


# ---- a real Dask cluster on loopback -----------------------------------------------------

class DaskCluster:
    def __init__(self, tmp: Path, n_workers: int = 2):
        self.port = free_tcp_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        self.scheduler = self._start([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port",
                                      str(self.port), "--no-dashboard"], "scheduler")
        self.workers = [self.add_worker(i) for i in range(n_workers)]
        from distributed import Client
        with Client(self.address, timeout=60) as c:
            c.wait_for_workers(n_workers, timeout=90)

    def _start(self, cmd, name):
        log = open(self.tmp / f"dask-{name}.log", "w")
        p = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append(p)
        return p

    def add_worker(self, i):
        # --no-nanny: the worker is this process; killing it kills the worker for good
        return self._start([str(BIN / "dask"), "worker", self.address, "--nthreads", "1", "--nworkers", "1",
                            "--no-nanny", "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{i}"], f"w{i}")

    def worker_pids(self) -> dict[str, int]:
        from distributed import Client
        with Client(self.address, timeout=30) as c:
            return c.run(os.getpid)

    def stop(self):
        for p in reversed(self.procs):       # workers first, the scheduler last
            if p.poll() is None:
                p.terminate()
        for p in reversed(self.procs):
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


@pytest.fixture
def dask_cluster(tmp_path):
    pytest.importorskip("distributed")
    c = DaskCluster(tmp_path, 2)
    try:
        yield c
    finally:
        c.stop()


# ---- SPEC validation ---------------------------------------------------------------------

@pytest.mark.parametrize("change, key, reason", [
    ({"paramters": {}}, "paramters", "unknown key"),
    ({"parameters": {"fault_injection[0].value": {"dist": "uniform", "low": 0.5, "high": 0.2}}},
     "parameters.fault_injection[0].value.high", "negative"),
    ({"parameters": {"controller.K": {"dist": "normal", "mean": 0.5, "std": -0.1}}},
     "parameters.controller.K.std", "negative"),
    ({"parameters": {"controller.gain_that_does_not_exist": {"dist": "fixed", "value": 1}}},
     "parameters.controller.gain_that_does_not_exist", "no such key"),
    ({"parameters": {"fault_injection[1].value": {"dist": "fixed", "value": 0.5}}},
     "parameters.fault_injection[1].value", "no [1]"),
    ({"parameters": {"controller.K": {"dist": "uniform", "low": 0.1, "high": 0.2, "sigma": 3}}},
     "parameters.controller.K.sigma", "unknown key"),
    ({"parameters": {"emulator.seed": {"dist": "fixed", "value": 1}}}, "parameters.emulator.seed", "mode: sil"),
    ({"criteria": {"c": "no_such_metric < 3"}}, "criteria.c", "not a metrics.json key"),
    ({"criteria": {"c": "mean_error_healthy_pct about 3"}}, "criteria.c", "METRIC OP NUMBER"),
    ({"scenario": "no-such-scenario"}, "scenario", "no such scenario"),
])
def test_bad_spec_rejected_before_any_run(tmp_path, change, key, reason):
    spec = write_spec(tmp_path, **change)
    out = tmp_path / "out"
    r = campaign(spec, "--out", out, "--workers", "1")
    assert r.returncode == 2, r.stderr
    assert str(spec) in r.stderr and key in r.stderr and reason in r.stderr, r.stderr
    assert not out.exists()                     # nothing started, nothing half-written


def test_resume_with_a_changed_spec_refused(tmp_path):
    out = tmp_path / "out"
    assert campaign(write_spec(tmp_path, runs=1, duration_s=20), "--out", out, "--workers", "1").returncode == 0
    r = campaign(write_spec(tmp_path, runs=1, duration_s=30), "--out", out, "--workers", "1")
    assert r.returncode == 2 and "another SPEC" in r.stderr


# ---- draws -------------------------------------------------------------------------------

def test_draws_depend_on_seed_and_index_only_and_follow_the_distributions(tmp_path):
    from ground.campaign.spec import draw_run, load_campaign
    camp = load_campaign(write_spec(tmp_path, runs=2000))
    again = load_campaign(write_spec(tmp_path, runs=2000))
    sat = yaml.safe_load((ROOT / "ground/scenarios/satellite-journal.yaml").read_text())
    J0 = np.array(sat["inertia_kg_m2"], dtype=float)
    wheels, values, omegas, scales = [], [], [], []
    for k in range(2000):
        scen, _, seed, cols = draw_run(camp, k)
        s2, _, seed2, cols2 = draw_run(again, k)
        assert (scen, seed, cols) == (s2, seed2, cols2)
        wheels.append(scen["fault_injection"][0]["wheel"])
        values.append(scen["fault_injection"][0]["value"])
        omegas.append(scen["satellite"]["initial"]["omega_rad_s"])
        s = cols["satellite.inertia_kg_m2:scale"]
        np.testing.assert_allclose(np.array(scen["satellite"]["inertia_kg_m2"]), s * J0, rtol=1e-12)
        # the controller's model keeps the base inertia: a robustness campaign
        np.testing.assert_allclose(np.array(scen["controller"]["inertia_kg_m2"]), J0, rtol=1e-12)
        scales.append(s)
    assert set(wheels) == {1, 2, 3, 4}
    counts = np.bincount(wheels)[1:]
    assert np.all(np.abs(counts - 500) < 5 * math.sqrt(2000 * 0.25 * 0.75))
    v = np.array(values)
    assert v.min() >= 0.0 and v.max() <= 0.9 and abs(v.mean() - 0.45) < 0.02
    om = np.array(omegas)
    assert np.all(np.abs(om.mean(axis=0)) < 4 * 0.005 / math.sqrt(2000))
    np.testing.assert_allclose(om.std(axis=0), 0.005, rtol=0.06)
    assert abs(np.corrcoef(om[:, 0], om[:, 1])[0, 1]) < 0.1          # one independent draw per axis
    sc = np.array(scales)
    assert sc.min() >= 0.9 and sc.max() <= 1.1
    # another campaign seed: other draws
    camp2 = load_campaign(write_spec(tmp_path, name="t2", runs=10, seed=12))
    assert draw_run(camp2, 3)[3] != draw_run(camp, 3)[3]


# ---- engines: the same rows, a killed worker -------------------------------------------

def test_dask_cluster_gives_the_local_pool_rows_and_survives_a_killed_worker(tmp_path, dask_cluster):
    # 2000 s runs (0.4 s each here at the fastest): the run seen started is still running when
    # the worker is killed a poll (0.1 s) later, not finished with the next one begun
    spec = write_spec(tmp_path, runs=8, duration_s=2000)
    local, dask = tmp_path / "local", tmp_path / "dask"
    r = campaign(spec, "--out", local, "--workers", "2")
    assert r.returncode == 0, r.stderr
    pids = dask_cluster.worker_pids()
    proc = subprocess.Popen(GROUNDSIM + ["campaign", str(spec), "--out", str(dask), "--scheduler",
                                         dask_cluster.address, "--log-every", "1"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # kill one worker while it runs a run (each started run appends "k pid host" first),
        # after at least one run has finished
        victim = sorted(pids.values())[0]
        busy = []

        def victim_busy():
            log = dask / "attempts.log"
            mine = [int(l.split()[0]) for l in (log.read_text().splitlines() if log.exists() else [])
                    if l.split()[1] == str(victim)]
            done = records(dask)
            if len(done) >= 1 and mine and mine[-1] not in done:
                busy[:] = [mine[-1]]
                return True
            return False
        wait_for(victim_busy, 120, "a run in progress on the victim worker")
        n_before = len(records(dask))
        os.kill(victim, signal.SIGKILL)
        out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert n_before < 8
    recs_l, recs_d = records(local), records(dask)
    assert sorted(recs_d) == list(range(8)) and sorted(recs_l) == list(range(8))
    for k in range(8):
        assert recs_d[k]["row"]["status"] == "ok", recs_d[k]["row"]["error"]
        assert comparable(recs_d[k]) == comparable(recs_l[k]), f"run {k} differs between engines"
    # the table: one row per run, no duplicates
    import pyarrow.parquet as pq
    runs = pq.read_table(dask / "results.parquet").column("run").to_pylist()
    assert sorted(runs) == list(range(8))
    # the run the killed worker was in was started again and finished on the live worker
    live = {addr for addr, pid in pids.items() if pid != victim}
    assert attempts(dask)[busy[0]] >= 2
    assert recs_d[busy[0]]["row"]["worker"] in live


# ---- stop and resume ---------------------------------------------------------------------

GONE_AFTER_S = 5.0        # every process of a SIGKILLed campaign is gone this long after the kill


def kill_campaign(proc) -> list:
    """SIGKILL the campaign's driver; returns its processes (pool workers...) still alive
    GONE_AFTER_S later (killed then, so that a failing test leaves none behind)."""
    import psutil
    children = psutil.Process(proc.pid).children(recursive=True)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    _, alive = psutil.wait_procs(children, timeout=GONE_AFTER_S)
    left = [(c.pid, c.name()) for c in alive if c.is_running()]
    for c in alive:
        try:
            c.kill()
        except psutil.NoSuchProcess:
            pass
    return left


def recover_finished_handover(out: Path) -> set[int]:
    """The runs a killed campaign's workers finished and handed over (whole files in
    OUT/handover) without the driver recording them: the next start must record these."""
    import pickle
    got = set()
    for p in (out / "handover").glob("run-*.pickle") if (out / "handover").is_dir() else []:
        try:
            got.add(int(pickle.loads(p.read_bytes())["row"]["run"]))
        except Exception:
            pass
    return got

def test_sigkill_then_restart_runs_every_run_once_and_finished_ones_never_again(tmp_path):
    import psutil
    # 1000 s runs (0.2 s each here at the fastest): the five left after the third cannot all
    # finish in the 0.1 s between the third record and the kill
    spec = write_spec(tmp_path, runs=8, duration_s=1000)
    out = tmp_path / "out"
    proc = subprocess.Popen(GROUNDSIM + ["campaign", str(spec), "--out", str(out), "--workers", "2", "--quiet"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_for(lambda: len(records(out)) >= 3, 180, "three finished runs")
        left = kill_campaign(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    # the pool workers died with the driver: nothing to clean up by hand (they used to live
    # on, holding the folder's lock, and every resume was refused)
    assert not left, left
    before = {k: (out / "runs" / f"run-{k:05d}.json").read_bytes() for k in records(out)}
    handed = recover_finished_handover(out) - set(before)     # finished, not yet recorded
    assert 3 <= len(before) < 8
    r = campaign(spec, "--out", out, "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert f"{len(before) + len(handed)} already on disk" in r.stderr
    recs = records(out)
    assert sorted(recs) == list(range(8))
    for k, raw in before.items():                       # not rewritten
        assert (out / "runs" / f"run-{k:05d}.json").read_bytes() == raw
    a = attempts(out)
    assert all(a[k] == 1 for k in set(before) | handed), a   # finished before the kill: started once only
    assert all(a.get(k, 0) >= 1 for k in range(8))
    import pyarrow.parquet as pq
    t = pq.read_table(out / "results.parquet")
    assert sorted(t.column("run").to_pylist()) == list(range(8))
    # and the same rows as an uninterrupted campaign
    ref = tmp_path / "ref"
    assert campaign(spec, "--out", ref, "--workers", "2").returncode == 0
    rr = records(ref)
    assert all(comparable(recs[k]) == comparable(rr[k]) for k in range(8))


def test_sigterm_stops_cleanly_and_the_rerun_finishes(tmp_path):
    # 1000 s runs (0.2 s each here at the fastest): the five left after the first cannot all
    # finish in the 0.1 s between the first record and the signal
    spec = write_spec(tmp_path, runs=6, duration_s=1000)
    out = tmp_path / "out"
    proc = subprocess.Popen(GROUNDSIM + ["campaign", str(spec), "--out", str(out), "--workers", "1"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: len(records(out)) >= 1, 120, "one finished run")
        proc.send_signal(signal.SIGTERM)
        o, e = proc.communicate(timeout=60)       # (it once hung here: see engine._run_handed_over_by_file)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + signal.SIGTERM, e
    assert "run the same command again" in e and "Traceback" not in e
    n = len(records(out))
    assert n < 6
    import pyarrow.parquet as pq
    assert pq.read_table(out / "results.parquet").num_rows == n      # the partial table is consistent
    r = campaign(spec, "--out", out, "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert sorted(records(out)) == list(range(6))
    assert not (out / "handover").exists()            # the pool's hand-over files are gone


def test_sigkilled_three_times_at_random_points_then_resumed_every_run_recorded_once(tmp_path):
    import random
    rng = random.Random(28)
    spec = write_spec(tmp_path, runs=14, duration_s=1000)
    out = tmp_path / "out"
    cmd = GROUNDSIM + ["campaign", str(spec), "--out", str(out), "--workers", "2", "--quiet"]
    recorded_at_kill: list[set[int]] = []
    for i in range(3):
        n0 = len(set(records(out)) | recover_finished_handover(out))     # (the start records the handed over)
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            # a resume must start (no "another campaign process" refusal) and make progress
            wait_for(lambda: len(records(out)) > n0 or proc.poll() is not None, 180, f"progress of start {i}")
            assert proc.poll() is None, proc.communicate()[1].decode()
            time.sleep(rng.uniform(0.0, 1.0))       # a random point of the campaign
            if proc.poll() is not None:
                break                                # it finished first: nothing left to kill
            left = kill_campaign(proc)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert not left, f"kill {i}: still alive {GONE_AFTER_S} s after: {left}"
        recorded_at_kill.append((set(records(out)) | recover_finished_handover(out), attempts(out)))
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    recs = records(out)
    assert sorted(recs) == list(range(14))
    assert all(recs[k]["row"]["run"] == k for k in recs)
    a = attempts(out)
    for kill, (done, a_then) in enumerate(recorded_at_kill):
        # finished before a kill (recorded, or handed over by its worker): never started again
        assert all(a[k] == a_then[k] for k in done), (kill, {k: (a_then[k], a[k]) for k in done if a[k] != a_then[k]})
    # at most the two runs in the two workers' hands are lost to each kill and run again
    assert sum(a.values()) <= 14 + 2 * len(recorded_at_kill), a
    print(f"{len(recorded_at_kill)} SIGKILLs at {[len(d) for d, _ in recorded_at_kill]} runs done: 14/14 recorded "
          f"once, {sum(a.values())} runs started ({sum(a.values()) - 14} again, cut mid-run)")
    assert not (out / "handover").exists()


def test_sigkilled_sil_campaign_leaves_no_flight_service_behind(tmp_path):
    """A SIL campaign's workers each run a flight service (a grandchild of the driver): a
    SIGKILL of the driver takes the workers (PR_SET_PDEATHSIG) and the services (their own
    --parent-pid stop) with it."""
    import psutil
    spec = write_spec(tmp_path, name="sil", runs=2, duration_s=2000, mode="sil", time_limit_s=600)
    out = tmp_path / "out"
    proc = subprocess.Popen(GROUNDSIM + ["campaign", str(spec), "--out", str(out), "--workers", "2", "--quiet"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    def services():
        try:
            return [c for c in psutil.Process(proc.pid).children(recursive=True)
                    if "flightsw.cli" in " ".join(c.cmdline())]
        except psutil.Error:
            return []
    try:
        wait_for(lambda: len(services()) == 2, 300, "two flight services running")
        left = kill_campaign(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not left, left


def test_sigint_stops_with_130_keeps_the_records_and_says_how_to_resume(tmp_path):
    spec = write_spec(tmp_path, runs=6, duration_s=1000)
    out = tmp_path / "out"
    proc = subprocess.Popen(GROUNDSIM + ["campaign", str(spec), "--out", str(out), "--workers", "2"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: len(records(out)) >= 1, 120, "one finished run")
        proc.send_signal(signal.SIGINT)
        o, e = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, e
    assert "run the same command again" in e and "Traceback" not in e and "KeyboardInterrupt" not in e, e
    n = len(records(out))
    assert 1 <= n < 6
    assert all(r["row"]["status"] == "ok" for r in records(out).values())   # no run recorded as failed by the stop
    r = campaign(spec, "--out", out, "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert sorted(records(out)) == list(range(6))


# ---- failures ----------------------------------------------------------------------------

def test_failing_runs_are_recorded_and_the_others_complete(tmp_path):
    # seed 5: run 0 builds (a SPEC whose first run cannot is refused before any run) and the
    # eight runs draw all three kinds
    spec = write_spec(tmp_path, name="fail", runs=8, duration_s=100, seed=5, parameters={
        "fault_injection[0].value": {"dist": "uniform", "low": 0.5, "high": 1.5},       # > 1: invalid
        "satellite.initial.omega_rad_s[0]": {"dist": "choice", "values": [0.001, 1.0e+200]}})   # overflow
    out = tmp_path / "out"
    r = campaign(spec, "--out", out, "--workers", "2")
    assert r.returncode == 0, r.stderr
    recs = records(out)
    assert sorted(recs) == list(range(8))
    kinds = set()
    for k, rec in recs.items():
        row = rec["row"]
        value = row["params"]["fault_injection[0].value"]
        huge = row["params"]["satellite.initial.omega_rad_s[0]"] > 1
        if value > 1.0:
            assert row["status"] == "failed" and "fault_injection[0].value" in row["error"] \
                and "must be <= 1" in row["error"], row
            kinds.add("invalid")
        elif huge:
            assert row["status"] == "failed" and "non-finite" in row["error"], row
            kinds.add("nan")
        else:
            assert row["status"] == "ok" and row["metrics"]["theta_hat_final"], row
            kinds.add("ok")
        assert not any(row["criteria"].values()) or row["status"] == "ok"
    assert kinds == {"invalid", "nan", "ok"}, kinds     # this seed draws all three kinds
    summary = (out / "summary.md").read_text()
    assert "## Failed runs" in summary and "must be <= 1" in summary


def test_a_run_past_its_time_limit_is_failed(tmp_path):
    # a 4000 s MIL run takes 0.8 s on the fastest machine seen here (two at once): a 0.5 s limit
    # once let one finish in time; 0.05 s leaves a margin of 16
    spec = write_spec(tmp_path, name="slow", runs=2, duration_s=4000, time_limit_s=0.05)
    out = tmp_path / "out"
    r = campaign(spec, "--out", out, "--workers", "2")
    assert r.returncode == 0, r.stderr
    recs = records(out)
    assert sorted(recs) == [0, 1]
    for rec in recs.values():
        assert rec["row"]["status"] == "failed" and "time limit" in rec["row"]["error"], rec["row"]
        # stopped at the limit, not run to the end: no metrics, no trace (how many wall seconds
        # that took is the load's)
        assert rec["row"]["metrics"] is None and rec["trace"] is None


# ---- results, summary, --only -------------------------------------------------------------

def test_summary_rates_and_wilson_intervals_and_only_reproduces_a_run(tmp_path):
    from scipy.stats import binomtest
    import pyarrow.parquet as pq
    import csv

    spec = write_spec(tmp_path, runs=6, duration_s=300)
    out = tmp_path / "out"
    r = campaign(spec, "--out", out, "--workers", "2")
    assert r.returncode == 0, r.stderr
    t = pq.read_table(out / "results.parquet").to_pylist()
    with open(out / "results.csv") as f:
        rows_csv = list(csv.DictReader(f))
    assert len(t) == len(rows_csv) == 6
    for col in ("run", "status", "wall_s", "worker", "attitude_error_final", "mean_error_healthy_pct",
                "theta_hat_final", "degraded_within_0p05_time_s", "param:fault_injection[0].wheel"):
        assert col in t[0] and col in rows_csv[0]
    # criteria evaluated here from the metric columns, independently of the campaign's code
    met_att = sum(1 for row in t if row["attitude_error_final"] is not None and row["attitude_error_final"] < 1e-6)
    met_h = sum(1 for row in t if row["mean_error_healthy_pct"] is not None and row["mean_error_healthy_pct"] < 2)
    summary = (out / "summary.md").read_text()
    for name, met in (("attitude_small", met_att), ("healthy_below_2pct", met_h)):
        ci = binomtest(met, 6).proportion_ci(confidence_level=0.95, method="wilson")
        line = next(l for l in summary.splitlines() if l.startswith(f"| {name} |"))
        assert f"| {met} / 6 |" in line
        assert f"{100 * ci.low:.1f} – {100 * ci.high:.1f} %" in line, (line, ci)
    for p in ("histograms.png", "success_vs_parameters.png", "envelope_theta_hat.png", "envelope_attitude_error.png"):
        assert (out / "plots" / p).stat().st_size > 5000
    # outputs share the project's one file mode (0644 under the umask), like `groundsim run`'s
    import stat
    mask = os.umask(0o022)
    os.umask(mask)
    modes = {str(p.relative_to(out)): stat.S_IMODE(p.stat().st_mode) for p in out.rglob("*")
             if p.is_file() and not p.name.startswith(".")}
    assert {"results.parquet", "results.csv", "summary.md"} <= set(modes)
    assert set(modes.values()) == {0o644 & ~mask}, {k: oct(v) for k, v in modes.items()}
    # the fault draw is what the run's truth saw: phi_final of the chosen wheel is its value
    for row in t:
        w = row["param:fault_injection[0].wheel"]
        assert abs(row["phi_final"][w - 1] - row["param:fault_injection[0].value"]) < 1e-12
    # --only K: run 4 alone, its full report, identical to the stored record
    r = campaign(spec, "--out", out, "--only", "4", "--no-plots")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "identical" in r.stdout
    m = json.loads((out / "run-00004" / "metrics.json").read_text())
    stored = records(out)[4]["row"]["metrics"]
    for k in ("theta_hat_final", "attitude_error_final", "mean_error_healthy_pct", "lambda_final"):
        assert m[k] == stored[k]


def test_progress_log_lines_when_not_on_a_terminal(tmp_path):
    spec = write_spec(tmp_path, runs=3, duration_s=100)
    r = campaign(spec, "--out", tmp_path / "out", "--workers", "1", "--log-every", "0")
    assert r.returncode == 0
    lines = [l for l in r.stderr.splitlines() if l.startswith("campaign: ")]
    assert len(lines) >= 3 and "\r" not in r.stderr
    assert lines[-1].startswith("campaign: 3/3 runs done, 0 failed")


def test_jobqueue_cluster_from_the_spec(tmp_path):
    pytest.importorskip("dask_jobqueue")
    from ground.campaign.engine import jobqueue_cluster
    from ground.campaign.spec import load_campaign
    camp = load_campaign(write_spec(tmp_path, cluster={"kind": "slurm", "jobs": 3, "cores": 2, "memory": "4GB",
                                                       "walltime": "00:30:00", "queue": "short"}))
    cluster = jobqueue_cluster(camp.file.cluster)
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert "#SBATCH -p short" in script and "#SBATCH -t 00:30:00" in script and "--nthreads" in script


def test_flight_software_does_not_import_dask():
    code = ("import sys, flightsw.service, flightsw.cli, flightsw.tasks.controller; "
            "print(any(m.split('.')[0] in ('dask', 'distributed', 'dask_jobqueue') for m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "False", r.stderr
    out = subprocess.run(["grep", "-rlE", r"^\s*(import|from) (dask|distributed)", "flightsw"], cwd=ROOT,
                         capture_output=True, text=True)
    assert out.stdout == ""


@pytest.mark.slow
def test_sil_campaign_run_carries_its_draws_into_the_flight_service(tmp_path):
    # one SIL run: flightsw as a subprocess, emulated drives with a drawn friction truth, the
    # ground's sensors seeded per run; the drawn health must reach the flight's fault injection
    spec = write_spec(tmp_path, name="sil", runs=1, duration_s=20, mode="sil", time_limit_s=240, parameters={
        "emulator.parameters.coulomb_friction_Nm": {"dist": "uniform", "low": 0.0, "high": 1.0e-4}})
    out = tmp_path / "out"
    r = campaign(spec, "--out", out, "--workers", "1", timeout=400)
    assert r.returncode == 0, r.stderr
    row = records(out)[0]["row"]
    assert row["status"] == "ok", row["error"]
    w = row["params"]["fault_injection[0].wheel"]
    assert abs(row["metrics"]["phi_final"][w - 1] - row["params"]["fault_injection[0].value"]) < 1e-9
    assert 0.0 <= row["params"]["emulator.parameters.coulomb_friction_Nm"] <= 1.0e-4
    assert isinstance(row["sensor_seed"], int)


def test_a_dead_local_pool_worker_loses_nothing(tmp_path):
    spec = write_spec(tmp_path, runs=8, duration_s=2000)      # (see the Dask test: margins)
    out = tmp_path / "out"
    proc = subprocess.Popen(GROUNDSIM + ["campaign", str(spec), "--out", str(out), "--workers", "2", "--quiet"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    busy = []

    def worker_busy():
        log = out / "attempts.log"
        lines = [l.split() for l in (log.read_text().splitlines() if log.exists() else [])]
        done = records(out)
        if len(done) >= 1 and lines and int(lines[-1][0]) not in done:
            busy[:] = [int(lines[-1][0]), int(lines[-1][1])]
            return True
        return False
    try:
        wait_for(worker_busy, 120, "a run in progress in a pool worker")
        os.kill(busy[1], signal.SIGKILL)             # one pool worker process dies mid-run
        o, e = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, e
    recs = records(out)
    assert sorted(recs) == list(range(8))
    assert all(r["row"]["status"] == "ok" for r in recs.values()), [r["row"]["error"] for r in recs.values()]
    assert attempts(out)[busy[0]] >= 2                # the killed run was started again
    assert recs[busy[0]]["row"]["worker"].split(":")[1] != str(busy[1])
