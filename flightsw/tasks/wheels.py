"""Wheel task: owns the EPOS4 driver's cyclic path and writes the wheel log.

``build(cfg, ports, ctx)`` opens the CAN bus (python-can, from ``cfg.can``: :mod:`flightsw.canbus`);
when that bus runs its devices in this process (the emulated drives, interface
``rwhil-emulated``), starts them on the flight's clock and registers them with
``ctx.extra_tasks`` so the topology runs them at the end of this task's rate group, like a
device answering the SYNC while the master's cycle goes on; brings every drive up (outside
the cycle), and returns the task.

Each step: take the command from ``ports.drive_cmd`` (velocity rad/s, current A, or torque
N·m as ``cfg.wheels.command_mode`` says), run one driver cycle, publish
``ports.wheel_state``, and write one wheel-log row. The TxPDOs collected at step t answer the
SYNC sent at the previous step, so the row written at t is the previous step's: ``time_s`` =
previous SYNC time, the command given to the driver with it (for a lost node the driver
puts nothing on the bus; command conversion already holds a lost wheel's command), and the
speed/current sampled at it (the
convention of :func:`ground.drives.epos4.physics.simulate_log`). Columns: ``time_s``, then
per wheel i: ``rw{i}_cmd_velocity_rad_s`` (velocity mode) or ``rw{i}_cmd_current_A``
(current mode; in torque mode the torque / K_t), ``rw{i}_velocity_rad_s``, ``rw{i}_current_A``.

Availability events: a cycle in which a wheel's availability changed (rare) logs the driver's
``wheel_lost`` (``wheel``, ``node``, ``t_s``, ``cause``: heartbeat | pdo_timeout | bus_error |
drive_fault) and ``wheel_recovered`` events, and applies ``wheels.on_wheel_lost``: ``continue``
(the remaining wheels go on; command conversion zeroes the lost one's command) or
``safe_mode`` (held, ``REASON_WHEEL_LOST``, left when every wheel is back). A cycle that raises
(the bus itself failed: interface gone, hub down) makes every wheel unavailable with cause
``bus_error``, publishes that, and re-raises (the scheduler's task-exception path).
"""
from __future__ import annotations

import numpy as np

from flightsw.kernels import kernel

from flightsw.drivers.epos4.driver import Epos4Driver
from flightsw.recorder import Recorder


@kernel
def _log_kernel(stage, prev, cmd, speed, cur, fill, t_prev, scale):
    """Stage the previous step's log row (time, command, measured) in ``stage`` (1 + 3 n),
    then remember this command (``prev`` = ``cmd`` * ``scale``)."""
    n = prev.shape[0]
    if fill:
        stage[0] = t_prev
        for i in range(n):
            stage[1 + 3 * i] = prev[i]
            stage[2 + 3 * i] = speed[i]
            stage[3 + 3 * i] = cur[i]
    for i in range(n):
        prev[i] = cmd[i] * scale


def log_columns(n: int, mode: str) -> list[str]:
    cmd = "cmd_velocity_rad_s" if mode == "velocity" else "cmd_current_A"
    cols = ["time_s"]
    for i in range(1, n + 1):
        cols += [f"rw{i}_{cmd}", f"rw{i}_velocity_rad_s", f"rw{i}_current_A"]
    return cols


class WheelTask:
    name = "wheels"

    def __init__(self, driver: Epos4Driver, drive_cmd, wheel_state, recorder: Recorder | None,
                 mode: str, torque_constant_Nm_per_A: float, calibration=(), log=None, modes=None,
                 on_wheel_lost: str = "continue"):
        self.driver = driver
        self.log = log                   # structlog logger for the availability events (None: not logged)
        self.modes = modes               # flightsw.modes.ModeManager (safe_mode policy)
        if on_wheel_lost not in ("continue", "safe_mode"):
            raise ValueError(f"on_wheel_lost: continue or safe_mode, got {on_wheel_lost!r}")
        self.safe_on_loss = on_wheel_lost == "safe_mode" and modes is not None
        self.wheels_down = 0             # wheels unavailable after having been up (the events' count)
        n = driver.n
        # per-node calibration (WheelsConfig.calibration), identity where not given
        self.speed_scale = np.ones(n)
        self.current_scale = np.ones(n)
        self.current_offset_A = np.zeros(n)
        ids = list(driver.node_ids) if hasattr(driver, "node_ids") else []
        for c in calibration:
            i = ids.index(c.node_id)
            self.speed_scale[i] = c.speed_scale
            self.current_scale[i] = c.current_scale
            self.current_offset_A[i] = c.current_offset_A
        self.calibrated = bool(calibration)
        self.drive_cmd = drive_cmd
        self.wheel_state = wheel_state
        self.recorder = recorder
        self.mode = mode
        self.n = driver.n
        self._src = {"velocity": drive_cmd.velocity_rad_s, "current": drive_cmd.current_A,
                     "torque": drive_cmd.torque_Nm}[mode]
        self._log_scale = 1.0 / torque_constant_Nm_per_A if mode == "torque" else 1.0
        self._prev_cmd = np.zeros(self.n)
        self._prev_t = 0.0
        self._have_prev = False
        ncols = 1 + 3 * self.n
        self._stage = np.zeros(ncols)             # the log row, built by a kernel, copied in

    def step(self, t_s: float) -> None:
        """One cycle, allocation-free: copy the command, driver cycle, publish, log row."""
        d = self.driver
        if self.calibrated:              # commands in the drive's own (uncalibrated) terms
            if self.mode == "velocity":
                np.divide(self._src, self.speed_scale, out=d.cmd)
            else:
                if self.mode == "current":
                    np.subtract(self._src, self.current_offset_A, out=d.cmd)
                else:
                    np.copyto(d.cmd, self._src)
                np.divide(d.cmd, self.current_scale, out=d.cmd)
        else:
            np.copyto(d.cmd, self._src)
        np.copyto(d.enabled, self.drive_cmd.enabled)
        try:
            d.cycle(t_s)
        except Exception:
            d.bus_failed(t_s)                 # every wheel unavailable (bus_error), said and shown
            d.publish(self.wheel_state, t_s)
            self._availability_events()
            raise
        d.publish(self.wheel_state, t_s)
        if d.avail_events:                    # (a list's truth value: no allocation)
            self._availability_events()
        if self.wheels_down and self.safe_on_loss and not self.modes.system.safe_mode:
            self.modes.request_safe(self.modes.system.REASON_WHEEL_LOST)   # (again after another reason left)
        if self.calibrated:
            ws = self.wheel_state
            np.multiply(ws.speed_rad_s, self.speed_scale, out=ws.speed_rad_s)
            np.multiply(ws.current_A, self.current_scale, out=ws.current_A)
            np.add(ws.current_A, self.current_offset_A, out=ws.current_A)
        rec = self.recorder
        have = self._have_prev and rec is not None
        _log_kernel(self._stage, self._prev_cmd, d.cmd, d.speed_rad_s, d.current_A, have,
                    self._prev_t, self._log_scale)
        if have:
            np.copyto(rec.row(), self._stage)
            rec.commit()
        self._prev_t = t_s
        self._have_prev = True

    def _availability_events(self) -> None:
        """Log the driver's wheel_lost / wheel_recovered events and apply the policy (rare)."""
        d = self.driver
        evs, d.avail_events = d.avail_events, []
        for ev in evs:
            self.wheels_down += 1 if ev["event"] == "wheel_lost" else -1
            if self.log is not None:
                ev = dict(ev)
                name = ev.pop("event")
                ev["policy"] = "safe_mode" if self.safe_on_loss else "continue"
                ev["wheels_down"] = self.wheels_down
                (self.log.warning if name == "wheel_lost" else self.log.info)(name, **ev)
        self.wheels_down = max(self.wheels_down, 0)
        if self.safe_on_loss:
            R = self.modes.system
            if self.wheels_down:
                self.modes.request_safe(R.REASON_WHEEL_LOST)
            else:
                self.modes.request_nominal(R.REASON_WHEEL_LOST)

    def enter_safe(self) -> None:
        """Quick stop then disable, driven by the following cycles (non-blocking)."""
        self.driver.safe_stopping = True


def driver_from_config(cfg, bus, clock, pump=None) -> Epos4Driver:
    """The EPOS4 master as ``cfg.wheels`` sets it up, on ``bus`` (not brought up); the wheel
    task's builder and the service's warm-up (:mod:`flightsw.warmup`) share it."""
    w = cfg.wheels
    period = cfg.scheduler.period_of("wheels") or cfg.scheduler.base_period_s
    return Epos4Driver(
        bus, w.node_ids, clock, directions=w.directions, mode=w.command_mode,
        torque_constant_Nm_per_A=w.torque_constant_Nm_per_A, max_current_A=w.max_current_A,
        max_speed_rad_s=w.max_speed_rad_s, rated_torque_Nm=w.rated_torque_Nm,
        quick_stop_decel_rad_s2=w.quick_stop_decel_rad_s2,
        heartbeat_producer_ms=w.heartbeat_producer_ms, master_heartbeat_ms=w.master_heartbeat_ms,
        consumer_heartbeat_ms=w.consumer_heartbeat_ms, master_id=w.master_node_id,
        cycle_period_s=period, bringup_timeout_s=w.bringup_timeout_s,
        max_fault_resets=w.max_fault_resets, pump=pump)


def build(cfg, ports, ctx):
    from flightsw import canbus

    w, c = cfg.wheels, cfg.can
    clock = ctx.clock                   # a flightsw.clock clock (its kind: lockstep or not)
    bus = canbus.open_bus(c)
    emulator = None
    try:
        emulator = canbus.start_devices(bus, clock, w.node_ids)   # an emulated bus's drives
        driver = driver_from_config(cfg, bus, clock, pump=emulator.poll if emulator is not None else None)
        driver.bring_up()
    except BaseException:               # nothing registered a closer yet: close what we opened
        bus.shutdown()
        if emulator is not None:
            emulator.close()
        raise
    ctx.can_bus = bus
    ctx.wheel_driver = driver
    rec = Recorder(cfg.logging.dir, "wheels", log_columns(len(w.node_ids), w.command_mode),
                   capacity=cfg.logging.record_capacity)
    if hasattr(ctx, "recorders"):
        ctx.recorders.append(rec)
    task = WheelTask(driver, ports.drive_cmd, ports.wheel_state, rec, w.command_mode,
                     w.torque_constant_Nm_per_A, calibration=w.calibration, log=getattr(ctx, "log", None),
                     modes=getattr(ctx, "modes", None), on_wheel_lost=w.on_wheel_lost)

    def _close():
        if driver.await_answers:          # lockstep with the drives in another process
            import structlog
            structlog.get_logger().info("lockstep_drive_answers", cycles=driver.cycles,
                                        cycles_waited=driver.answer_waits, timeouts=driver.answer_timeouts)
        driver.safe_stop(timeout_s=2.0, step=emulator.step if emulator is not None else None)
        rec.close()
        bus.shutdown()
        if emulator is not None:
            emulator.close()          # flushes its truth log, shuts its bus

    if hasattr(ctx, "closers"):
        ctx.closers.append(_close)
    if emulator is not None:
        ctx.emulator = emulator
        if hasattr(ctx, "extra_tasks"):
            ctx.extra_tasks.append(emulator)
    return task


class DiscardBus:
    """A CAN bus that takes every frame and never receives one (the warm-up's)."""

    def send(self, msg, timeout=None) -> None:
        return None

    def recv(self, timeout=None):
        return None

    def shutdown(self) -> None:
        return None


def build_for_warm_up(cfg, ports) -> WheelTask:
    """The wheel task as :func:`build` configures it, on private ``ports`` and a
    :class:`DiscardBus` (no CAN interface opened, nothing brought up, no recorder), for the
    JIT warm-up (:mod:`flightsw.warmup`) to step; with an emulated bus configured, its drives'
    kernels are compiled (or loaded) too, through the interface (``canbus.warm_kernels``)."""
    import time

    from flightsw import canbus

    w = cfg.wheels
    driver = driver_from_config(cfg, DiscardBus(), time.monotonic)
    task = WheelTask(driver, ports.drive_cmd, ports.wheel_state, None, w.command_mode,
                     w.torque_constant_Nm_per_A, calibration=w.calibration)
    canbus.warm_kernels(cfg.can)                  # an emulated bus's drives (their kernels)
    return task
