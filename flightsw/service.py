"""`flightsw run --config FILE [--duration S] [--lockstep]`: the service systemd starts.

Order of events:

1. Validate the config (exit 2 with the ConfigError on stderr; nothing started).
2. Configure structlog (JSON lines on stdout; console renderer on a TTY), build the
   topology (every task and port; a task whose module does not exist yet is a clear
   error, exit 2), the scheduler, the telemetry socket.
3. Real-time set-up (affinity, SCHED_FIFO or one warning, mlockall or a warning).
4. SIGTERM / SIGINT handlers (they only request a stop: the loop ends at a tick boundary).
5. ``READY=1`` + ``STATUS=`` through sd_notify (a no-op without ``$NOTIFY_SOCKET``).
6. The loop. After every tick, in slack time, a float comparison decides whether
   housekeeping is due; housekeeping (outside the cycle) sends ``WATCHDOG=1`` at half of
   ``$WATCHDOG_USEC`` only if ticks progressed since the last ping (in lockstep, waiting for
   a stalled simulator also counts as alive), sends ``STATUS=`` when the mode changes,
   flushes the recorders every ``logging.flush_period_s`` and emits the timing summary every
   ``telemetry.period_s`` (one structlog event ``timing_summary`` + one UDP datagram, see
   :mod:`flightsw.telemetry`).
7. Stop: every task's ``enter_safe()`` (wheels to their safe state), the closers, a last
   recorder flush, the final timing summary (structlog event with ``final: true``, datagram,
   and the one-line counters on stderr), ``STOPPING=1``, exit 0.

An exception inside a task does not end the service: the scheduler puts the system in
safe mode (see :mod:`flightsw.scheduler`). Anything escaping the loop itself is logged and
exits 1 (systemd's Restart=on-failure), after the same safe shutdown.

``--parent-pid PID`` (what a ground's SIL run passes, :class:`ground.sil.FlightProcess`): the
service is that process's child and must not outlive it. The kernel sends it SIGTERM when the
parent dies (``prctl(PR_SET_PDEATHSIG)``), and housekeeping also checks ``getppid()`` (a
parent-pid watch, in case the signal is lost): either way the same orderly stop as SIGTERM
(wheels safe, logs flushed), with ``stopped.signal`` "parent exited". Without the option the
service outlives whatever started it (systemd, a shell).
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time
import traceback

from flightsw import log as flog
from flightsw import telemetry as ftlm
from flightsw import jitstats
from flightsw.clock import LockstepClock, WallClock
from flightsw.config import ConfigError, emulated_hardware, load_flight_config
from flightsw.configschema import load_or_report
from flightsw.scheduler import build_scheduler, setup_realtime
from flightsw.sdnotify import Notifier


def connect_timing(timing, sched) -> None:
    """Make the timing port (:class:`flightsw.ports.TimingPayload`, read by link_out) the
    scheduler's: the controller task's perf counter, then a first refresh (outside the cycle)."""
    timing.controller_cycle = sched.perf.counters.get("controller: cycle")
    timing.attitude_cycle = sched.perf.counters.get("attitude: cycle")
    refresh_timing(timing, sched)


def refresh_timing(timing, sched) -> None:
    """Outside the cycle, once per flush period: p99 start latency (the first rate group's),
    missed ticks, overruns summed over every perf counter."""
    lat = None
    overruns = 0.0
    for name, c in sched.perf.counters.items():
        if name.endswith(": latency") and lat is None:
            lat = c
        overruns += float(getattr(c, "overruns", 0) or 0)
    if lat is not None and lat.count:
        timing.latency_p99_us = float(lat.percentile(0.99)) * 1e6
    timing.missed_ticks = float(getattr(sched, "missed_ticks", 0.0))
    timing.overruns = overruns


class Service:
    def __init__(self, cfg, clock, topo, log, notifier: Notifier, duration_s: float | None = None,
                 parent_pid: int | None = None):
        self.cfg = cfg
        self.parent_pid = parent_pid
        self.emulated = emulated_hardware(cfg)     # None: real drives (announced when not)
        self.clock = clock
        self.topo = topo
        self.log = log
        self.notifier = notifier
        self.duration_s = duration_s
        self.sched = build_scheduler(cfg.scheduler, topo.tasks, clock, system=topo.ports.system, log=log,
                                     on_slack=self._slack, members=topo.members, modes=topo.ctx.modes)
        # the timing port (read by link_out): the controller's perf counter, refreshed outside the cycle
        connect_timing(topo.ports.timing, self.sched)
        self._link = topo.ctx.link
        t = cfg.telemetry
        self.telemetry = ftlm.TimingTelemetry(t.host, t.port, t.period_s)
        self.summaries = 0
        self.stop_signal: str | None = None
        now = time.monotonic()
        self._next_hk = now
        self._next_tlm = now + t.period_s
        self._next_flush = now + cfg.logging.flush_period_s
        self._wd_interval = notifier.watchdog_interval_s()
        self._next_wd = now
        self._wd_ticks = -1.0
        self.watchdog_pings = 0
        self._last_safe = False
        self._hk_step = min(t.period_s, cfg.logging.flush_period_s, self._wd_interval or 1.0, 0.25)

    # ---- slack time ---------------------------------------------------------------------
    def _slack(self, next_due_s: float) -> None:
        """Called by the scheduler after every tick: one comparison unless housekeeping is due."""
        if self.sched.system.safe_mode != self._last_safe:
            self._mode_changed()
        if self._link is not None and self._link.shutdown_requested and self.stop_signal is None:
            self.stop_signal = "ground shutdown request"      # an authenticated FLAG_SHUTDOWN packet
            self.sched.request_stop()
        now = time.monotonic()
        if now >= self._next_hk:
            self._housekeeping(now)

    def _mode_changed(self) -> None:
        s = self.sched.system
        self._last_safe = s.safe_mode
        self.notifier.status(self.status_text())
        self.log.warning("mode_changed", mode=self.sched.mode, safe_reason=s.safe_reason,
                         safe_entries=s.safe_entries, task_exceptions=s.task_exceptions)

    def status_text(self) -> str:
        s = self.sched
        text = (f"mode={s.mode} ticks={int(s.ticks)} missed={int(s.missed_ticks)} "
                f"exceptions={int(s.system.task_exceptions)}")
        return text if self.emulated is None else text + " hardware=EMULATED"

    def _parent_gone(self) -> bool:
        return self.parent_pid is not None and os.getppid() != self.parent_pid

    def _housekeeping(self, now: float) -> None:
        self._next_hk = now + self._hk_step
        if self._parent_gone() and self.stop_signal != "parent exited":
            self.stop_signal = "parent exited"          # orphaned: stop as on SIGTERM
            if self._link is not None:
                self._link.stop_waiting = True
            self.sched.request_stop()
        if self._wd_interval is not None and now >= self._next_wd:
            progressing = self.sched.ticks > self._wd_ticks or (self.sched.waiting and self.clock.kind == "lockstep")
            if progressing:
                self.notifier.watchdog()
                self.watchdog_pings += 1
                self._wd_ticks = self.sched.ticks
            self._next_wd = now + self._wd_interval
        if now >= self._next_flush:
            self._next_flush = now + self.cfg.logging.flush_period_s
            refresh_timing(self.topo.ports.timing, self.sched)
            for err in self.topo.ctx.flush_recorders():
                self.log.error("recorder_flush_failed", error=err)
        if now >= self._next_tlm:
            self._next_tlm = now + self.cfg.telemetry.period_s
            self.emit_summary()

    def emit_summary(self, final: bool = False) -> dict:
        msg = ftlm.make_message(self.sched, final=final)
        link = self.topo.ctx.link
        if link is not None and hasattr(link, "counters"):
            msg["link"] = link.counters()          # accepted and rejected by reason (outside the cycle)
            if self.clock.kind == "lockstep":
                msg["link"]["sim_time_s"] = float(getattr(link, "sim_time_s", float("nan")))
        self.telemetry.send(msg)
        self.log.info("timing_summary", **msg)
        self.summaries += 1
        if not final:
            self.notifier.status(self.status_text())
        return msg

    # ---- signals ------------------------------------------------------------------------
    def _on_signal(self, signum, frame) -> None:
        self.stop_signal = "parent exited" if self._parent_gone() else signal.Signals(signum).name
        if self._link is not None:
            self._link.stop_waiting = True      # a lockstep wait on the ground returns now
        self.sched.request_stop()

    # ---- run ----------------------------------------------------------------------------
    def run(self, rt_applied: dict) -> int:
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        rc = 0
        try:
            self.log.info("started", pid=os.getpid(), config=self.cfg.source, clock=self.clock.kind,
                          base_period_s=self.sched.T,
                          rate_groups=[{"name": g.name, "divisor": int(g.divisor), "offset": int(g.offset),
                                        "tasks": [t.name for t in g.tasks]} for g in self.sched.groups],
                          telemetry=f"{self.telemetry.host}:{self.telemetry.port}" if self.telemetry.port else "off",
                          sd_notify=self.notifier.enabled, watchdog_interval_s=self._wd_interval,
                          hardware="real" if self.emulated is None else f"EMULATED: {self.emulated}", **rt_applied)
            flog.flush()
            self.notifier.ready(self.status_text())
            try:
                if self.clock.kind == "lockstep" and not self._wait_first_sim_time():
                    return rc
                self.sched.run(duration_s=self.duration_s)
            except Exception as exc:         # noqa: BLE001 - the loop itself failed: safe stop, exit 1
                rc = 1
                self.log.error("loop_failed", error=repr(exc), traceback="".join(traceback.format_exception(exc)))
        finally:
            self.shutdown()
            for s, h in old.items():
                signal.signal(s, h)
        return rc

    def _wait_first_sim_time(self) -> bool:
        """Lockstep: tick 0 is the first simulation time the ground sends (False: stopped first).

        Housekeeping (watchdog: alive and waiting) goes on meanwhile.
        """
        src = self.topo.ctx.link
        self.sched.waiting = True
        while self.stop_signal is None and not getattr(src, "has_estimate", True):
            src.wait_for_time(float("inf"), 0.25)
            self._housekeeping(time.monotonic())
        if self.stop_signal is not None:
            return False
        t0 = float(src.sim_time_s)
        self.clock.start_at(t0)
        self.sched.start(t0)
        self.log.info("lockstep_started", t0_s=t0)
        return True

    def shutdown(self) -> None:
        self.notifier.stopping("stopping: wheels to safe state")
        self.sched.modes.shutdown()
        self.log.info("safe_state", reason="shutdown",
                      tasks=[t.name for t in self.sched.tasks if hasattr(t, "enter_safe")])
        for err in self.topo.ctx.close_all():
            self.log.error("close_failed", error=err)
        refresh_timing(self.topo.ports.timing, self.sched)
        for err in self.topo.ctx.flush_recorders():
            self.log.error("recorder_flush_failed", error=err)
        self.emit_summary(final=True)
        for line in self.sched.lines():
            print(line, file=sys.stderr)
        self.log.info("stopped", signal=self.stop_signal, ticks=int(self.sched.ticks),
                      missed_ticks=int(self.sched.missed_ticks), watchdog_pings=self.watchdog_pings,
                      numba=jitstats.summary())   # any compile in the loop shows here
        self.telemetry.close()
        self.notifier.close()
        flog.flush()
        sys.stderr.flush()


def _die_with_parent(parent_pid: int) -> None:
    """SIGTERM from the kernel when the parent exits (Linux); exit now if it already has."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        pass                           # not Linux: the parent-pid watch in housekeeping remains
    if os.getppid() != parent_pid:
        print(f"flightsw run: parent {parent_pid} already exited; not starting", file=sys.stderr)
        sys.exit(1)


def _bringup_failure(cfg, exc: BaseException) -> str:
    """The operator's message for a start-up the hardware refused (exit 2, no traceback): the
    drives' bring-up error, or what is wrong with the CAN interface and the command that fixes
    it (:func:`flightsw.wheels_cli.can_interface_problem`), else the OS's own error."""
    from flightsw.config import runs_wheels
    from flightsw.drivers.epos4.driver import BringUpError
    from flightsw.wheels_cli import can_interface_problem
    c = cfg.can
    if isinstance(exc, BringUpError):
        return f"wheels: the drives did not come up (can.interface {c.interface}, can.channel {c.channel}): {exc}"
    problem = can_interface_problem(c.interface, c.channel, c.bitrate) if runs_wheels(cfg) else None
    if problem is not None:
        return f"can: {problem} ({type(exc).__name__}: {exc})"
    return f"start-up failed: {type(exc).__name__}: {exc}"


def main(argv: list[str]) -> int:
    from flightsw.cli import HelpFormatter
    ap = argparse.ArgumentParser(prog="flightsw run", formatter_class=HelpFormatter,
                                 description="Run the flight service (what systemd starts).")
    ap.add_argument("--config", required=True,
                    help="the service's YAML file; the documented default is config/flightsw.yaml "
                         "(check it first: flightsw check-config FILE)")
    ap.add_argument("--duration", type=float, default=None, help="stop after S seconds of clock time")
    ap.add_argument("--lockstep", action="store_true", help="clock: simulation time from the ground link")
    ap.add_argument("--parent-pid", type=int, default=None,
                    help="stop (orderly, as on SIGTERM) when this process, our parent, exits")
    args = ap.parse_args(argv)
    if args.parent_pid is not None:
        _die_with_parent(args.parent_pid)
    if args.duration is not None and not args.duration > 0:
        print(f"error: --duration: must be > 0, got {args.duration}", file=sys.stderr)
        return 2
    cfg = load_or_report(load_flight_config, args.config, require_hardware=True)
    if cfg is None:
        return 2
    from flightsw.instance import InstanceBusy, claim
    try:
        _instance_locks = claim(cfg)     # held (open) until the process ends  # noqa: F841
    except InstanceBusy as e:
        print(f"error: {args.config}: {e}", file=sys.stderr)
        return 2

    log = flog.configure(cfg.logging.level)
    # `kill -USR1 <pid>`: every thread's Python stack on stderr (the journal), for a service that
    # looks stuck; it does not stop the service.
    import faulthandler
    faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)
    lockstep = args.lockstep or cfg.scheduler.clock == "lockstep"
    clock = LockstepClock(timeout_s=cfg.scheduler.lockstep_timeout_s,
                          lead_s=cfg.scheduler.lockstep_lead_s) if lockstep else WallClock()

    notifier = Notifier()
    warm = {}
    if cfg.scheduler.warm_up:
        # JIT warm-up of the configured tasks' kernels, before anything of ours moves: no
        # compilation in the loop, even on a cold numba cache (a first boot compiles for
        # seconds, minutes on a slow or busy machine: EXTEND_TIMEOUT_USEC keeps systemd's and
        # the SIL runner's start timeout from killing it while it works); reported in the
        # "started" event
        from flightsw.warmup import warm_up
        try:
            with notifier.extending_start():
                warm["warm_up_s"] = round(warm_up(cfg), 3)
        except Exception as exc:          # noqa: BLE001 - never fatal: the loop compiles lazily then
            warm["warm_up_error"] = repr(exc)
    warm["numba"] = jitstats.summary()       # compiled here vs loaded from NUMBA_CACHE_DIR (install-time cache)

    from can import CanError

    from flightsw import topology
    from flightsw.drivers.epos4.driver import BringUpError
    try:
        topo = topology.build(cfg, clock, log)
    except topology.TopologyError as e:
        print(f"error: {args.config}: scheduler.rate_groups: {e}", file=sys.stderr)
        log.error("startup_failed", error=str(e))
        return 2
    except ConfigError as e:          # a builder found a bad or missing setting (e.g. a key file)
        print(f"error: {e}", file=sys.stderr)
        log.error("startup_failed", error=str(e))
        return 2
    except (OSError, CanError, BringUpError) as e:    # the CAN bus did not open, the drives did not come up
        msg = f"{args.config}: {_bringup_failure(cfg, e)}"
        print(f"error: {msg}", file=sys.stderr)
        log.error("startup_failed", error=msg)
        return 2
    if lockstep:
        src = topo.ctx.link
        if src is None or not hasattr(src, "wait_for_time"):
            topo.ctx.close_all()
            msg = (f"{args.config}: scheduler.clock: lockstep needs a task that provides simulation time "
                   f"(link_in sets ctx.link with wait_for_time); none in scheduler.rate_groups")
            print(f"error: {msg}", file=sys.stderr)
            log.error("startup_failed", error=msg)
            return 2
        clock.attach(src)

    try:
        svc = Service(cfg, clock, topo, log, notifier, duration_s=args.duration, parent_pid=args.parent_pid)
        rt = setup_realtime(cfg.scheduler, log, cfg.source)
        rt.update(warm)
    except (ConfigError, ValueError, TypeError) as e:
        topo.ctx.close_all()
        print(f"error: {e}", file=sys.stderr)
        log.error("startup_failed", error=str(e))
        return 2
    return svc.run(rt)
