"""Engines that execute the runs: a local process pool (default) or a Dask cluster.

The driver (:func:`execute`) is the same for both: it submits the runs that have no file in
``OUT/runs/``, writes each record the moment its result arrives (:class:`RunStore`, atomic),
shows progress, and stops cleanly on SIGTERM/SIGINT (runs whose worker had finished are
recorded, the others dropped and rerun by the next start). Pool workers die with the driver
(``PR_SET_PDEATHSIG``, however the driver ends) and keep no copy of the folder's lock, so a
resume after SIGKILL needs no clean-up; a run finished by a worker whose driver died is
recorded by the next start (:func:`recover_handover`), not run again. A dead worker:

- local pool: the pool breaks (``BrokenProcessPool``); the driver starts a new pool and
  resubmits the runs that were in flight; a run in flight at ``MAX_POOL_BREAKS`` breaks is
  recorded as failed so one crashing run cannot stall the campaign;
- Dask: the scheduler reschedules the dead worker's tasks on the others by itself; a run
  that killed ``distributed.scheduler.allowed-failures`` workers comes back as
  ``KilledWorker`` and is recorded as failed; a task lost otherwise (cancelled, connection
  lost) is resubmitted, up to ``MAX_POOL_BREAKS`` times.

Dask and dask-jobqueue are imported only here and only when asked for (``pip install
'rwhil[campaign]'``); the flight software never imports them.
"""
from __future__ import annotations

import concurrent.futures as cf
import os
import shutil
import signal
import sys
import time
from pathlib import Path

from ground.progress import Progress, eta_text

MAX_POOL_BREAKS = 3
HANDOVER_DIR = "handover"        # OUT/handover: local pool records, worker -> driver


class Stopped(Exception):
    """SIGTERM / SIGINT: stop submitting, drop in-flight runs, keep what is on disk."""


def campaign_progress(total: int, already: int, stream=None, log_every_s: float = 30.0, enabled: bool = True):
    """A campaign's progress line (:class:`ground.progress.Progress`): runs done / total,
    failures, runs in flight, ETA; a live line when ``stream`` (stderr) is a terminal, else a
    line every ``log_every_s`` from the start, and a final line either way (``done(final_line=True)``)."""
    stream = stream or sys.stderr

    def describe(done, total, elapsed_s, eta_s, running=0, failed=0):
        return (f"campaign: {done:.0f}/{total} runs done, {failed} failed, {running} in flight, "
                f"elapsed {elapsed_s:.0f} s, ETA {eta_text(eta_s)}")
    return Progress("campaign", total, enabled=enabled, line_period_s=log_every_s, describe=describe,
                    start=already, live=stream.isatty(), live_stream=stream, line_stream=stream,
                    line_prefix="", first_line_at_start=True)


def _install_stop_handlers():
    def handler(signum, frame):
        raise Stopped(signal.Signals(signum).name)
    old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    return old


def _restore(old):
    for s, h in old.items():
        signal.signal(s, h)


def _run_handed_over_by_file(camp, k: int, out_dir: str) -> str:
    """A pool worker's run: its record goes to a file (written whole, then renamed) and the
    worker returns only that file's name. The pool's result pipe then carries a message of a
    few hundred bytes, which one write puts there whole; a record (about 50 kB with its trace)
    takes several, and a worker killed between them on a stop leaves half a message that the
    pool's reader thread waits for forever, so the interpreter never exits (seen:
    ``concurrent.futures.process._python_exit`` joining that thread)."""
    import pickle

    from ground.campaign.runner import run_one
    rec = run_one(camp, k, out_dir)
    d = Path(out_dir) / HANDOVER_DIR
    d.mkdir(exist_ok=True)
    path = d / f"run-{k:05d}-{os.getpid()}.pickle"
    tmp = path.with_suffix(".part")
    with open(tmp, "wb") as f:
        pickle.dump(rec, f, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)
    return str(path)


def _die_with_driver(driver_pid: int) -> None:
    """A pool worker ends when the campaign's driver does, however it ends (SIGKILL too):
    ``PR_SET_PDEATHSIG`` (Linux; tied to the forking thread, the driver's main thread, which
    forks the whole pool at its start) and, where that is not available, a thread that
    watches the parent's pid. Checked once now too: the driver may be gone already."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        armed = libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        armed = False
    if os.getppid() != driver_pid:
        os._exit(1)
    if not armed:
        import threading

        def watch():
            while os.getppid() == driver_pid:
                time.sleep(0.5)
            os._exit(1)
        threading.Thread(target=watch, name="driver-watch", daemon=True).start()


def _worker_start(driver_pid: int, inherited_fds: tuple[int, ...]):
    """Pool initializer: die with the driver, let go of the descriptors the fork copied that
    are the driver's alone (the folder's lock: a worker holding a copy kept the lock after
    the driver died), then import and JIT-compile (from numba's cache) before the first run.
    The driver's stop handlers are its own: SIGTERM back to the default, SIGINT ignored (a
    Ctrl-C reaches the whole process group; the driver stops the workers, and a run is never
    recorded as failed by the stop)."""
    _die_with_driver(driver_pid)
    for fd in inherited_fds:
        try:
            os.close(fd)
        except OSError:
            pass
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _warm_up()


def _warm_up():
    """Import and JIT-compile (from numba's cache) before the first run."""
    import ground.mil  # noqa: F401
    import ground.report  # noqa: F401


def recover_handover(store) -> int:
    """Record the runs whose worker finished and handed its record over (a whole file in
    OUT/handover) but whose driver did not record it (stopped, SIGKILLed); remove the rest
    (half-written files). Returns the number of runs recorded. Called at the start of a
    campaign and after its pool has stopped: a finished run is never lost nor run twice."""
    import pickle
    d = store.out / HANDOVER_DIR
    if not d.is_dir():
        return 0
    n = 0
    for path in sorted(d.glob("run-*.pickle")):
        try:
            with open(path, "rb") as f:
                rec = pickle.load(f)
            k = int(rec["row"]["run"])
        except Exception:            # noqa: BLE001 - unreadable: the run is simply run again
            continue
        if not store.path(k).exists():
            store.write(rec)
            n += 1
    shutil.rmtree(d, ignore_errors=True)
    return n


class LocalEngine:
    name = "local"

    def __init__(self, workers: int, private_fds: tuple[int, ...] = ()):
        self.workers = workers
        self.private_fds = tuple(private_fds)    # the driver's descriptors a worker must not keep
        self.pool = None

    def start(self):
        import multiprocessing as mp
        self.pool = cf.ProcessPoolExecutor(self.workers, mp_context=mp.get_context("fork"), initializer=_worker_start,
                                           initargs=(os.getpid(), self.private_fds))

    def submit_run(self, camp, k: int, out_dir: str):
        return self.pool.submit(_run_handed_over_by_file, camp, k, out_dir)

    def wait(self, futs, timeout):
        done, _ = cf.wait(futs, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return done

    @staticmethod
    def result(fut):
        import pickle
        try:
            path = Path(fut.result())
            with open(path, "rb") as f:
                rec = pickle.load(f)
            path.unlink()
        except cf.process.BrokenProcessPool:
            return None, "broken"
        except Exception as e:          # noqa: BLE001 - the hand-over failed (disk full, a file in
            return None, f"the record's hand-over failed: {type(e).__name__}: {e}"   # the way): a failed run
        return rec, None

    def broken(self) -> bool:
        return self.pool is not None and bool(getattr(self.pool, "_broken", False))

    def restart(self):
        self.stop()
        self.start()

    def stop(self):
        if self.pool is None:
            return
        procs = list(getattr(self.pool, "_processes", {}).values())
        self.pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:                 # our own children, by pid: runs in flight are dropped
            if p.is_alive():
                p.kill()
        for p in procs:
            p.join(5)
        self.pool = None

    def describe(self) -> str:
        return f"local process pool, {self.workers} worker(s)"


class DaskEngine:
    name = "dask"

    def __init__(self, address=None, cluster=None):
        self.address = address
        self.cluster = cluster
        self.client = None

    def start(self):
        distributed = import_dask()
        self.client = distributed.Client(self.cluster if self.cluster is not None else self.address, timeout=30)

    def submit_run(self, camp, k: int, out_dir: str):
        from ground.campaign.runner import run_one
        return self.client.submit(run_one, camp, k, out_dir, pure=False,
                                  key=f"campaign-run-{k}-{os.getpid()}-{time.time_ns()}")

    def wait(self, futs, timeout):
        from distributed import wait as dwait
        try:
            res = dwait(list(futs), timeout=timeout, return_when="FIRST_COMPLETED")
        except Exception:        # distributed raises TimeoutError when nothing finished in time
            return set()
        return set(res.done)

    @staticmethod
    def result(fut):
        try:
            return fut.result(), None
        except Exception as e:
            # KilledWorker: the run took down allowed-failures workers -> a failed run.
            # Anything else (cancelled, connection lost) says nothing about the run: retry it.
            if type(e).__name__ == "KilledWorker":
                return None, f"KilledWorker: {e}"
            return None, "broken"

    def broken(self) -> bool:
        return False

    def restart(self):
        pass

    def stop(self):
        if self.client is not None:
            try:
                self.client.close(timeout=10)
            except Exception:
                pass
            self.client = None
        if self.cluster is not None:
            self.cluster.close()

    def describe(self) -> str:
        if self.cluster is not None:
            return f"dask-jobqueue {type(self.cluster).__name__}"
        n = len(self.client.scheduler_info().get("workers", {})) if self.client else 0
        return f"Dask cluster {self.address} ({n} worker(s))"


def import_dask():
    try:
        import distributed
    except ImportError:
        raise RuntimeError("--scheduler needs Dask: pip install 'rwhil[campaign]' "
                           "(dask[distributed], dask-jobqueue)") from None
    return distributed


def jobqueue_cluster(cc):
    """A dask-jobqueue cluster from the SPEC's ``cluster:`` section (not yet scaled)."""
    try:
        import dask_jobqueue
    except ImportError:
        raise RuntimeError("cluster.kind needs dask-jobqueue: pip install 'rwhil[campaign]'") from None
    cls = {"slurm": dask_jobqueue.SLURMCluster, "pbs": dask_jobqueue.PBSCluster}[cc.kind]
    kw = dict(cores=cc.cores, processes=cc.processes, memory=cc.memory, walltime=cc.walltime,
              job_extra_directives=list(cc.job_extra_directives), job_script_prologue=list(cc.job_script_prologue))
    if cc.queue:
        kw["queue"] = cc.queue
    if cc.account:
        kw["account"] = cc.account
    return cls(**kw)


def execute(camp, store, engine, todo: list[int], progress: Progress, on_record=None) -> dict:
    """Run ``todo`` on ``engine``; each record is written to ``store`` as it arrives.
    Returns counts {"done", "failed", "stopped"}; raises nothing for a run's own failure."""
    out_dir = str(store.out.resolve())
    old = _install_stop_handlers()
    pending = list(todo)
    inflight: dict = {}
    breaks: dict[int, int] = {}
    counts = {"done": 0, "failed": 0, "stopped": False}
    window = max(4, 4 * getattr(engine, "workers", 8))     # bounded submission (memory, fast stop)
    try:
        engine.start()
        while pending or inflight:
            while pending and len(inflight) < window and not engine.broken():
                k = pending.pop(0)
                inflight[engine.submit_run(camp, k, out_dir)] = k
            for fut in engine.wait(set(inflight), timeout=0.5):
                k = inflight.pop(fut)
                rec, err = engine.result(fut)
                if err == "broken":              # the engine lost it (dead pool / lost task)
                    breaks[k] = breaks.get(k, 0) + 1
                    if breaks[k] < MAX_POOL_BREAKS:
                        pending.insert(0, k)
                        continue
                    err = f"the engine lost it {breaks[k]} times (worker died / task lost)"
                if rec is None:
                    rec = {"row": {"run": k, "status": "failed", "error": err, "wall_s": None, "worker": None,
                                   "metrics": None,
                                   "criteria": {c.name: False for c in camp.criteria}}, "trace": None}
                store.write(rec)
                counts["done"] += 1
                if rec["row"]["status"] != "ok":
                    counts["failed"] += 1
                if on_record:
                    on_record(rec)
            if engine.broken():
                if not inflight:          # every future of the broken pool has reported
                    engine.restart()
                continue
            progress.update(counts["done"], running=len(inflight), failed=counts["failed"])
    except Stopped as e:
        counts["stopped"] = str(e)
    finally:
        _restore(old)
        engine.stop()
        # runs the pool finished whose records had not reached us (a stop): kept, not rerun
        counts["done"] += recover_handover(store)
    return counts
