"""Software/hardware in the loop: groundsim on one side, the real ``flightsw run`` on the other.

``run_sil(sc, out_dir, ...)`` starts ``flightsw run`` as a subprocess on loopback (unless
``flight=HOST:PORT`` names a service already running elsewhere: the real HIL set-up), with the
emulated EPOS4 drives on the service's in-process virtual CAN bus, and closes the loop over
the authenticated UDP link:

    every control period t_k (lockstep: the flight scheduler runs on the simulation time the
    ESTIMATE packets carry, so the pair runs faster than real time):
      orbit, guidance -> reference            truth -> sensors -> MEKF -> estimate
      ESTIMATE(t_k) ---------------------------------------------> flightsw
                        link_in -> controller -> fault_injection -> command_conversion
                        -> wheels (EPOS4 driver <-> emulator on CAN) -> link_out
      TELEMETRY(t_k) <-------------------------------------------- flightsw
      wheel feedback -> torque on the body over [t_k, t_k+1) -> truth RK4

The paper's HIL steps are options of the same run:

- ``hil_step="a"``: the loop closes on simulated wheels driven by the ground's own copy of
  the flight tasks (same code); the commands still go to the (emulated or real) wheels, and
  the report compares simulated and measured wheel speeds.
- ``hil_step="b"``: the flight's commands drive the simulation; ``wheel_feedback`` picks how
  the wheel states enter the equations of motion: ``commanded`` (speeds and accelerations
  computed from the commands: the paper's final choice), ``measured-speed`` (measured speed,
  numerical derivative, first-order low-pass), ``measured-current`` (measured current through
  K_t). The last two show why the paper abandoned them (phase lag; the current deadband).
  ``observer``: per wheel a Kalman filter (:mod:`ground.wheel_observer`, parameters
  from ``wheel_model``, the file ``groundsim identify`` writes) gives Omega and Omega_dot
  consistent with the reported speed; its measurement corrections go into the next body
  torque, so the body's momentum change sums to the wheels'. The emulator's truth log
  (``flight/emulator_truth.csv``) gives ``effectiveness_true`` (see :func:`effectiveness_true`).
- ``hil_step="c"`` (default): as b, and the ground runs its copy of the controller in
  parallel on the same inputs; the differences (u, theta_hat) are reported, and before
  ``takeover_s`` the ground's copy drives the simulation, after it the flight side.

Estimates come from the MEKF on simulated gyro / magnetometer / sun sensor
(``estimator="mekf"``, the default) or from the truth (``estimator="truth"``).
"""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from flightsw.configschema import to_dict
from flightsw.control.mrp import subtract as mrp_subtract
from flightsw.link.auth import write_key_file
from flightsw.netutil import free_udp_port
from ground import interrupt
# (extended_deadline: also importable from here, as before)
from ground.flight_process import FlightProcess, SilError, extended_deadline  # noqa: F401
from ground.link_client import FlightLink
from ground.progress import Progress
from ground.run_result import SilResult
from ground.scenario import wheel_period_s
from ground.timeseries import TimeSeries
from ground.wheel_feedback import WHEEL_FEEDBACK, make_wheel_feedback
from ground.wheel_outages import OutageTracker
from ground.world import ControlLawCopy, World

HIL_STEPS = ("a", "b", "c")

FLIGHT_POLL_S = 0.2     # while waiting for telemetry, how often the ground checks the flight is alive


# --------------------------------------------------------------------------------------------
# the flight service's config, the drives in their own process (the service: ground.flight_process)
# --------------------------------------------------------------------------------------------

def flight_config(sc, work: Path, flight_port: int, ground_port: int, key_path: Path,
                  telemetry_port: int = 0, emulator: str | None = "builtin", pacing: str = "lockstep",
                  can_url: str | None = None, estimator: str = "mekf") -> dict:
    """The flightsw YAML for this scenario: the scenario's flight config, link on, the clock
    ``lockstep`` (simulation time from the packets) or ``wall`` (real time)."""
    d = to_dict(sc.flight)
    d.pop("source", None)
    # d["scheduler"] is the shipped config's schedule on the scenario's period (ground.scenario)
    d["scheduler"].update({
        "clock": "lockstep" if pacing == "lockstep" else "wall",
        "cpu_affinity": [], "policy": "other",
        "mlockall": False, "lockstep_timeout_s": 0.5,
        # the wheel tick between two estimates runs without waiting for the next one (it needs
        # nothing from the ground): the flight's wheel ticks overlap the ground's integration
        "lockstep_lead_s": wheel_period_s(sc)})
    d["link"].update({"enabled": True, "bind_host": "127.0.0.1", "bind_port": flight_port,
                      "ground_host": "127.0.0.1", "ground_port": ground_port,
                      "key_file": str(key_path), "max_age_s": 30.0})
    d["telemetry"].update({"host": "127.0.0.1", "port": telemetry_port})
    # lockstep runs ~50-100x faster than real time while recorders flush once per wall second:
    # room for a few seconds of rows
    d["logging"].update({"dir": str(work / "logs"), "record_capacity": 16384})
    # the emulated drives in the flight's process: the python-can interface plugin rwhil-emulated
    # (ground/drives/epos4/emulated_bus.py; the flight names it and imports nothing of it)
    if emulator is not None:
        d["can"].update({"interface": "rwhil-emulated", "channel": f"rwhil-sil-{os.getpid()}",
                         "options": {"truth": str(emulator)}})
    else:                             # no drives: an empty in-process bus
        d["can"].update({"interface": "rwhil_inproc", "channel": f"rwhil-sil-{os.getpid()}", "options": {}})
    if can_url is not None:           # the drives in their own process, on a bus hub (DrivesProcess)
        d["can"].update({"interface": "remote", "channel": can_url, "options": {}})
    if estimator == "flight":         # the on-board MEKF after link_in (ground/flight_estimator.py)
        from ground.flight_estimator import attitude_config
        ctl = next(g["tasks"] for g in d["scheduler"]["rate_groups"] if "link_in" in g["tasks"])
        ctl.insert(ctl.index("link_in") + 1, "attitude")
        d["attitude"] = {**d.get("attitude", {}), **attitude_config(sc)}
    return d


class DrivesProcess:
    """The emulated drives in a process of their own (``--emulator-process``).

    Two children: the bus hub (:mod:`ground.drives.epos4.bushub`, the cable: python-can-remote
    on 127.0.0.1) and ``python -m ground.drives.epos4.emulator_cli --interface remote`` on it
    (``--clock sync`` under lockstep pacing: the drives' time is the flight's SYNCs; ``wall``
    under real time). The flight service connects to the hub with ``can.interface: remote``,
    so its process holds only what the embedded computer runs. ``drives.pid`` in ``work`` names
    the emulator process (tests kill it to cut the drives off), ``hub.pid`` the hub (killing it
cuts the cable)."""

    def __init__(self, sc, work: Path, emulator: str | None, pacing: str, start_timeout_s: float = 120.0):
        self.work = work
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        self._hub_err = open(work / "bushub.stderr.txt", "wb")
        self.hub = subprocess.Popen([sys.executable, "-m", "ground.drives.epos4.bushub", "--host", "127.0.0.1",
                                     "--parent-pid", str(os.getpid())],
                                    stdout=subprocess.PIPE, stderr=self._hub_err, stdin=subprocess.DEVNULL, env=env)
        self.emu = None
        try:
            line = self.hub.stdout.readline().decode().strip()
            if not line.startswith("ws://"):
                raise SilError(f"the CAN bus hub did not start (code {self.hub.poll()}): "
                               f"{(work / 'bushub.stderr.txt').read_text(errors='replace')[-500:]}")
            self.url = line
            (work / "hub.pid").write_text(f"{self.hub.pid}\n")
            cmd = [sys.executable, "-m", "ground.drives.epos4.emulator_cli", "--interface", "remote",
                   "--channel", self.url, "--nodes", *map(str, sc.flight.wheels.node_ids),
                   "--clock", "sync" if pacing == "lockstep" else "wall",
                   "--sync-period-s", repr(wheel_period_s(sc)), "--parent-pid", str(os.getpid())]
            if emulator not in (None, "builtin"):
                cmd += ["--truth", str(emulator)]
            self.stderr_path = work / "emulator.stderr.txt"
            self._emu_err = open(self.stderr_path, "wb")
            self.emu = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=self._emu_err,
                                        stdin=subprocess.DEVNULL, env=env)
            (work / "drives.pid").write_text(f"{self.emu.pid}\n")
            deadline = time.monotonic() + start_timeout_s
            while "emulating EPOS4" not in self.stderr_path.read_text(errors="replace"):
                if self.emu.poll() is not None:
                    raise SilError(f"the emulated drives exited with code {self.emu.returncode}: "
                                   f"{self.stderr_path.read_text(errors='replace')[-800:]}")
                if time.monotonic() > deadline:
                    raise SilError(f"the emulated drives did not start within {start_timeout_s:.0f} s")
                if interrupt.requested() is not None:          # SIGINT / SIGTERM while starting
                    raise interrupt.Interrupted(interrupt.requested())
                time.sleep(0.05)
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        for p in (self.emu, self.hub):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(5.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for f in (getattr(self, "_emu_err", None), self._hub_err):
            if f is not None:
                f.close()
        if self.hub.stdout is not None:
            self.hub.stdout.close()


# --------------------------------------------------------------------------------------------
# estimation
# --------------------------------------------------------------------------------------------

class TruthEstimator:
    name = "truth"

    def __init__(self, *a, **k):
        self.omega_BN_B = np.zeros(3)
        self.sigma_BN = np.zeros(3)

    def update(self, t_s: float, x, r_N) -> None:
        self.omega_BN_B[:] = x[0:3]
        self.sigma_BN[:] = x[3:6]


def make_estimator(kind: str, sc, seed: int, dt_s: float, sensor_faults=()):
    if kind == "truth":
        return TruthEstimator()
    if kind == "mekf":
        from ground.mekf import SensorsAndMekf
        return SensorsAndMekf(sc, seed=seed, dt_s=dt_s)
    if kind == "flight":          # the sensors' samples to the flight, which estimates on board
        from ground.flight_estimator import SensorFaults, SensorsForFlight
        return SensorsForFlight(sc, seed=seed, dt_s=dt_s, faults=SensorFaults.parse(sensor_faults))
    raise ValueError(f"unknown estimator {kind!r} (truth | mekf | flight)")


def _attitude_error_deg(sigma_hat, sigma_true) -> float:
    """Angle of the rotation between two MRP attitudes, degrees."""
    e = mrp_subtract(np.asarray(sigma_hat, float), np.asarray(sigma_true, float))
    return math.degrees(4.0 * math.atan(math.sqrt(e @ e)))       # (= np.linalg.norm(e))


# --------------------------------------------------------------------------------------------
# the run
# --------------------------------------------------------------------------------------------

EXTRA_COLUMNS_PER_WHEEL = ("Omega_meas", "Omega_cmd", "current_meas", "u_applied")
EXTRA_COLUMNS = ("att_est_err_deg", "rate_est_err_rad_s", "ctrl_exec_last_us", "safe_mode",
                 "parallel_du_Nm", "parallel_dtheta", "available_mask")


@dataclass
class SilOptions:
    hil_step: str = "c"
    wheel_feedback: str = "commanded"
    takeover_s: float = 0.0
    estimator: str = "mekf"
    flight: str | None = None           # HOST:PORT of a running service (real HIL)
    key_file: str | None = None         # with flight=...: the pre-shared key
    seed: int = 0
    duration_s: float | None = None     # shorten the scenario
    speed_filter_s: float = 0.3         # measured-speed feedback: low-pass time constant
    answer_timeout_s: float = 20.0
    quiet: bool = False
    emulator: str | None = "builtin"    # or an emulator truth YAML (effects, scheduled faults)
    pacing: str = "lockstep"            # lockstep (faster than real time) | realtime (wall clock)
    live: str | None = None             # HOST:PORT: JSON telemetry datagrams for a live plot
    live_rate_hz: float = 10.0
    listen: str | None = None           # HOST:PORT where telemetry arrives (the service's link.ground_port);
                                        # default: a free loopback port (SIL), 127.0.0.1:47201 (--flight)
    telemetry_port: int = 0             # the service's timing datagrams (flightsw-profile) to this loopback port; 0: off
    wheel_model: str | None = None      # observer feedback: the wheel model file groundsim identify wrote
    emulator_process: bool = False      # the drives in a process of their own (DrivesProcess)
    sensor_faults: tuple = ()           # --estimator flight: "gyro-outage:FROM:TO", "mag-stuck:FROM"


def run_sil(sc, out_dir: str | Path, opts: SilOptions | None = None) -> SilResult:
    opts = opts or SilOptions()
    if opts.hil_step not in HIL_STEPS:
        raise ValueError(f"hil_step must be one of {HIL_STEPS}")
    if opts.wheel_feedback not in WHEEL_FEEDBACK:
        raise ValueError(f"wheel_feedback must be one of {WHEEL_FEEDBACK}")
    if opts.pacing not in ("lockstep", "realtime"):
        raise ValueError("pacing must be lockstep or realtime")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = out / "flight"
    work.mkdir(exist_ok=True)
    sat = sc.satellite
    n = sat.n_wheels
    dt = sc.file.control_period_s
    duration = sc.file.duration_s if opts.duration_s is None else min(opts.duration_s, sc.file.duration_s)
    steps = int(round(duration / dt))

    listen_host, ground_port = "127.0.0.1", None
    if opts.listen:
        h, _, p = opts.listen.rpartition(":")
        listen_host, ground_port = (h or "127.0.0.1"), int(p)
    elif opts.flight is not None:
        ground_port = 47201              # flightsw's default link.ground_port
    if ground_port is None:
        ground_port = free_udp_port()
    proc = None
    drives = None
    if opts.emulator_process and opts.flight is not None:
        raise ValueError("--emulator-process is for SIL (the service started here), not with --flight")
    emulator = _emulator_with_truth_log(opts.emulator, work) if opts.flight is None else None
    if opts.emulator_process:
        drives = DrivesProcess(sc, work, emulator, opts.pacing)
    if opts.flight is None:
        key_path = work / "link.key"
        if key_path.exists():
            key_path.unlink()
        write_key_file(key_path)
        flight_port = free_udp_port()
        cfg_path = work / "flightsw.yaml"
        cfg_path.write_text("# generated by groundsim run --mode sil\n" + yaml.safe_dump(
            flight_config(sc, work, flight_port, ground_port, key_path, emulator=emulator,
                          pacing=opts.pacing, telemetry_port=opts.telemetry_port,
                          can_url=None if drives is None else drives.url, estimator=opts.estimator),
            sort_keys=False))
        host = "127.0.0.1"
    else:
        host, _, p = opts.flight.rpartition(":")
        flight_port = int(p)
        if opts.key_file is None:
            raise ValueError("--flight needs --key-file (the pre-shared link key)")
        key_path = Path(opts.key_file)
    try:
        link = FlightLink(host, flight_port, key_path, bind_host=listen_host, bind_port=ground_port)
    except OSError as e:
        if drives is not None:
            drives.stop()
        raise SilError(f"cannot listen for telemetry on {listen_host}:{ground_port}: {e.strerror}") from None
    try:
        if opts.flight is None:
            proc = FlightProcess(cfg_path, work)
        return _loop(sc, opts, out, link, proc, n, dt, steps, duration, host, flight_port, ground_port)
    except interrupt.Interrupted:
        if proc is not None:
            proc.stop(timeout_s=10.0)         # a signal: the flight's orderly stop, not SIGKILL
        raise
    finally:
        link.close()
        if proc is not None and proc.proc.poll() is None:
            proc.kill()
        if drives is not None:
            drives.stop()


TRUTH_LOG = "emulator_truth.csv"


def _emulator_with_truth_log(emulator: str | None, work: Path) -> str | None:
    """The emulator truth file the service gets: the chosen one (``builtin`` = the ec60_flat
    preset) with ``truth_log`` set to ``<work>/emulator_truth.csv``, so that the report can
    say what each wheel really delivered (``effectiveness_true``)."""
    if emulator is None:
        return None
    from flightsw.configschema import read_yaml
    data = {"preset": "ec60_flat"} if emulator == "builtin" else dict(read_yaml(emulator))
    data = {k: v for k, v in data.items()}
    data["truth_log"] = str((work / TRUTH_LOG).resolve())
    path = work / "emulator_truth.yaml"
    path.write_text("# generated by groundsim run: the emulator truth with its truth log\n"
                    + yaml.safe_dump(_plain_yaml(data), sort_keys=False))
    return str(path.resolve())


def _plain_yaml(x):
    if isinstance(x, dict):
        return {str(k): _plain_yaml(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain_yaml(v) for v in x]
    return x


# the largest standard error of a wheel's effectiveness ratio that is still reported: above it
# the window holds next to no command against the torque the wheel puts on the body anyway
# (a 20 s run: commands of 1e-4 N m against 5e-3 N m of spin-up torque, ratios of 3.8 and -1.8
# with errors of 2.5 to 3.9), and the ratio says nothing; it is "not available" (None)
EFFECTIVENESS_MAX_STDERR = 0.25


def effectiveness_true(truth_log_path, t_cmd_s, u_cmd_Nm, max_torque_Nm: float, window_s: float = 600.0,
                       node_ids=None) -> list[float | None] | None:
    """Per wheel, delivered over commanded torque over the last ``window_s`` of the run: the
    least-squares ratio sum(tau_body * u) / sum(u^2), with tau_body the torque the wheel put on
    the body over each SYNC period (the emulator's truth log) and u the saturated command in
    force during it (the control tick before the SYNC row: a command sent at t_k is applied at
    the SYNC of t_k and acts until t_k+1). None for a wheel with no command in the window, or
    whose ratio's standard error (the residual's RMS over the command's norm) passes
    EFFECTIVENESS_MAX_STDERR."""
    from ground.drives.epos4.emulator import read_truth_log
    try:
        log = read_truth_log(truth_log_path)
    except (OSError, ValueError, IndexError):
        return None
    if "t_s" not in log:          # empty (the drives process was killed before its first flush)
        return None
    tr = log["t_s"]
    if tr.size < 2:
        return None
    t_cmd = np.asarray(t_cmd_s, float)
    u = np.clip(np.asarray(u_cmd_Nm, float), -max_torque_Nm, max_torque_Nm)
    n = u.shape[1]
    ids = list(node_ids) if node_ids is not None else list(range(1, n + 1))
    k = np.searchsorted(t_cmd, tr - 1e-6, side="left") - 1          # last command strictly before the row
    ok = (k >= 0) & (tr > min(tr[-1], t_cmd[-1]) - window_s) & (tr <= t_cmd[-1] + 1e-9)
    # one row per SYNC: the shutdown's safe stop steps the drives again at the last SYNC's time
    # (zero-torque rows at that t_s). A lockstep SIL run ends after the lead tick, past the last
    # command, but a flight stopped otherwise (a service of its own, a signal) ends anywhere
    ok[1:] &= tr[1:] > tr[:-1]
    out = []
    for i in range(n):
        tb = log[f"tau_body_{ids[i]}"][ok]
        uc = u[k[ok], i]
        den = float(np.dot(uc, uc))
        if not den > 0:
            out.append(None)                 # no command in the window
            continue
        ratio = float(np.dot(tb, uc) / den)
        res = tb - ratio * uc
        stderr = math.sqrt(float(np.dot(res, res)) / max(1, uc.size - 1) / den)
        out.append(ratio if stderr <= EFFECTIVENESS_MAX_STDERR else None)   # None: next to no command
    return out


def _last_event_s(truth_yaml) -> float | None:
    """Time of the last scheduled event of an emulator truth file (None: no events)."""
    try:
        data = yaml.safe_load(Path(truth_yaml).read_text()) or {}
    except (OSError, yaml.YAMLError):
        return None
    times = [float(e["at_s"]) for e in data.get("events") or [] if isinstance(e, dict) and "at_s" in e]
    return max(times) if times else None


def _loop(sc, opts, out, link, proc, n, dt, steps, duration, host, flight_port, ground_port):
    """Start-up of the run (the world, the estimator, the ground's copy of the control law, the
    wheel feedback, the records), then :class:`SilLoop`: the periods, then its
    :meth:`SilLoop.finish`."""
    # commanded speeds in velocity mode: the drive's velocity loop absorbs friction (as in MIL)
    world = World(sc, dt, absorb_wheel_friction=(sc.flight.command.mode == "velocity"
                                                 and opts.wheel_feedback == "commanded"))
    estimator = make_estimator(opts.estimator, sc, opts.seed, dt, opts.sensor_faults)
    law = ControlLawCopy(sc.flight, n)        # HIL-a: it drives; HIL-c: the parallel check
    feedback = make_wheel_feedback(opts.wheel_feedback, sc, world.plant, dt, wheel_period_s(sc),
                                   opts.speed_filter_s, opts.wheel_model)
    ts = TimeSeries(n, steps + 1)
    extra_names = [f"{c}{i + 1}" for c in EXTRA_COLUMNS_PER_WHEEL for i in range(n)] + list(EXTRA_COLUMNS)
    extra = np.full((steps + 1, len(extra_names)), np.nan)
    run = SilLoop(sc, opts, link, proc, steps, duration, world, estimator, law, feedback, ts, extra)
    run.run()
    return run.finish(out, extra_names, host, flight_port, ground_port)


class SilLoop:
    """The periods of one SIL/HIL run, one method per step (set up by :func:`_loop`).

    :meth:`run` is the loop; one control period t_k = k dt:

    1. :meth:`flight_exited`: a dead service ends the loop (its records so far are the report);
    2. :meth:`ground_step`: orbit, guidance, the truth effects, the estimator at t_k;
    3. :meth:`exchange`: ESTIMATE(t_k) to the flight and its TELEMETRY(t_k) back (lockstep:
       wait for it, ``answer_timeout_s`` at most; real time: the newest before the next period);
    4. :meth:`ground_copy_step`: the ground's copy of the control tasks on the inputs the
       flight's controller had (HIL-a: it drives; HIL-c: the parallel check du, dtheta);
    5. :meth:`record`: the time-series row and the extra columns of t_k;
       in lockstep, 4 and 5 run on the inputs :meth:`hold` kept, after ESTIMATE(t_k+1) is
       sent (while the flight works on it), unless the copy drives the wheels (HIL-a, before
       the takeover) or t_k is the last period;
    6. :meth:`wheel_torque`: the wheel feedback (:mod:`ground.wheel_feedback`) -> motor torque on
       the body over [t_k, t_k+1); then :meth:`ground.plant_step.PlantStep.propagate`;
    7. a diverged simulation is a :class:`SilError`.

    :meth:`finish` is the shutdown: the service stopped in order, the emulator's truth metrics,
    the result (:class:`ground.run_result.SilResult`); a run that never heard from the flight
    is a :class:`SilError` naming the addresses.
    """

    def __init__(self, sc, opts, link, proc, steps, duration, world, estimator, law, feedback, ts, extra):
        self.sc = sc
        self.opts = opts
        self.link = link
        self.proc = proc
        self.n = n = world.n
        self.dt = world.dt
        self.steps = steps
        self.duration = duration
        self.world = world
        self.plant = world.plant
        self.prop = world.prop
        self.x = world.x
        self.guid = world.guid
        self.mean_motion = world.mean_motion
        self.r_N = world.r_N; self.v_N = world.v_N
        self.estimator = estimator
        self.law = law
        self.gports = law.ports
        self.phi_src = law.phi_src
        self.feedback = feedback
        self.ts = ts
        self.extra = extra
        self.w_hat = estimator.omega_BN_B; self.s_hat = estimator.sigma_BN
        self.phi_rec = np.ones(n)
        # the link's record
        self.prev_tlm = None                  # the newest telemetry older than the period (lockstep)
        self.last = None                      # the telemetry the last period used
        self.seqs_rx: list[int] = []
        self.est_seqs: list[int] = []
        self.answer_lat = []
        self.t_send = 0.0
        self.du = 0.0
        self.dth = 0.0
        self.f_u = self.f_ua = self.f_th = None
        self.prog = Progress(f"{sc.file.name} ({'sil' if opts.flight is None else 'hil'}, step {opts.hil_step})",
                             duration, enabled=(False if opts.quiet else None))
        self.realtime = opts.pacing == "realtime"
        self.live = LiveView(opts.live, opts.live_rate_hz, n, sc.controller.lambda_bar) if opts.live else None
        self.flight_rc = None                 # the service's exit code if it died under us
        self.t0 = time.perf_counter()
        self.t_wall0 = time.monotonic()
        self.held = PeriodInputs(n, self.x.size)   # the period whose copy and records wait
        self.outages = OutageTracker(n)       # wheel outages from the telemetry (wheel_outages)

    # ---- the loop -----------------------------------------------------------------------
    def run(self) -> None:
        try:
            self._periods()
        except BaseException:
            self.held.waiting = False         # a failed run ends with its error, not its records
            raise
        self.complete_held()                  # a run that ended early keeps its last period

    def _periods(self) -> None:
        dt = self.dt
        for k in range(self.steps + 1):
            if interrupt.requested() is not None:      # SIGINT / SIGTERM: stop at this boundary
                break
            if self.flight_exited():
                break
            t = k * dt
            self.ground_step(t)
            tlm = self.exchange(k, t)
            if self.flight_rc is not None:
                break
            if tlm is None and interrupt.requested() is not None:
                break
            if tlm is None:                   # real time, nothing heard from the flight yet
                self.prop.step(dt)
                continue
            # lockstep: the answer's arrival (the kernel's stamp) minus the send; real time:
            # the newest packet of the period may have come before the send, so until now
            arrived = time.time() if self.realtime else self.link.received_at_s
            self.answer_lat.append(arrived - self.t_send)
            self.last = tlm
            if self.live is not None:
                self.live.maybe_send(t, tlm, self.x, self.w_hat, self.s_hat, self.guid, self.phi_rec)
            ground_drives = self.opts.hil_step == "a" or t < self.opts.takeover_s
            self.hold(k, t, tlm, ground_drives)
            # the ground's copy and the records of this period wait until the next estimate
            # is sent (exchange), off the lockstep's critical path, unless the copy drives
            # the wheels now, this is the last period, or the pacing is real time
            if ground_drives or k == self.steps or self.realtime:
                self.complete_held()
            if k == self.steps:
                break
            if not self.wheel_torque(k, t, tlm, ground_drives):
                continue                      # (the observer's first period: already propagated)
            self.world.propagate()
            if (k & 63) == 0:
                self.prog.update(t)
            self.check_diverged(t)

    def hold(self, k: int, t: float, tlm, ground_drives: bool) -> None:
        """Keep what period k's copy and records read that the next period changes: the
        estimate sent, the guidance, the truth state, the delivered torque (copies into
        preallocated arrays), the telemetry before this one."""
        h = self.held
        np.copyto(h.w_hat, self.w_hat); np.copyto(h.s_hat, self.s_hat)
        guid = self.guid
        h.mode = guid.mode
        np.copyto(h.sigma_RN, guid.sigma_RN); np.copyto(h.omega_RN_R, guid.omega_RN_R)
        np.copyto(h.domega_RN_R, guid.domega_RN_R)
        np.copyto(h.x, self.x); np.copyto(h.u_body, self.plant.u_body)
        h.prev_tlm = self.prev_tlm
        h.k, h.t_s, h.tlm, h.ground_drives = k, t, tlm, ground_drives
        h.waiting = True

    def complete_held(self) -> None:
        """The held period's ground copy (du, dtheta) and records, if one waits."""
        h = self.held
        if not h.waiting:
            return
        h.waiting = False
        self.ground_copy_step(h.k, h.t_s, h.tlm)
        self.record(h.k, h.t_s, h.tlm, h.ground_drives)

    def flight_exited(self) -> bool:
        proc = self.proc
        if proc is not None and proc.proc.poll() is not None:
            self.flight_rc = proc.proc.returncode
            return True
        return False

    # ---- 2. the ground at t_k -----------------------------------------------------------
    def ground_step(self, t: float) -> None:
        self.world.step(t)
        self.estimator.update(t, self.x, self.r_N)
        self.w_hat = self.estimator.omega_BN_B; self.s_hat = self.estimator.sigma_BN

    # ---- 3. the link --------------------------------------------------------------------
    def exchange(self, k: int, t: float):
        """Send ESTIMATE(t), return the telemetry that answers it: None with ``flight_rc`` set
        (the flight died while we waited) or, under real-time pacing, None when nothing has
        arrived yet."""
        guid = self.guid
        r_N = self.r_N
        if self.realtime:                     # absolute wall deadlines: t_wall0 + k dt
            rem = self.t_wall0 + t - time.monotonic()
            if rem > 0:
                time.sleep(rem)
        self.t_send = time.time()             # (wall: the link stamps arrivals in wall time)
        on_board = self.estimator.name == "flight"
        if on_board:                          # the sensors' samples: the flight estimates
            seq = self.estimator.send(self.link, t, guid, r_N, self.v_N, self.mean_motion,
                                      lockstep=not self.realtime)
        else:
            seq = self.link.send_estimate(t, self.w_hat, self.s_hat, guid.sigma_RN, guid.omega_RN_R, guid.domega_RN_R,
                                          guid.mode, lockstep=not self.realtime, r_hat_N=r_N / np.linalg.norm(r_N),
                                          mean_motion_rad_s=self.mean_motion)
        self.est_seqs.append(seq)
        if self.realtime:
            tlm = self._receive_realtime(t)
        else:
            self.complete_held()                  # while the flight answers
            tlm = self._receive_lockstep(t)
        if on_board:                          # the flight's estimate, logged beside the truth
            self.estimator.take(self.link.last_attitude, tlm, t)
        return tlm

    def _receive_realtime(self, t: float):
        # the newest telemetry that arrives before the next period (the flight ticks on
        # its own clock; at least one packet answers each period unless it is in trouble)
        link, proc = self.link, self.proc
        tlm = None
        until = self.t_wall0 + t + 0.9 * self.dt
        while True:
            p = link.receive(min(max(until - time.monotonic(), 0.0), FLIGHT_POLL_S))
            if p is None:
                if time.monotonic() < until and (proc is None or proc.alive()):
                    continue
                break
            self.seqs_rx.append(p.header.seq)
            tlm = p
        if tlm is None:
            tlm = self.last
        if tlm is None and time.monotonic() - self.t_wall0 > self.opts.answer_timeout_s:
            raise SilError("flight service sent no telemetry (real-time pacing)")
        return tlm

    def _receive_lockstep(self, t: float):
        # the packet of this period; older ones (the wheel tick's) are kept as prev_tlm
        link, proc, opts = self.link, self.proc, self.opts
        deadline = time.monotonic() + opts.answer_timeout_s
        while True:
            rem = deadline - time.monotonic()
            p = link.receive(min(rem, FLIGHT_POLL_S)) if rem > 0 else None
            if p is None and proc is not None and proc.proc.poll() is not None:
                self.flight_rc = proc.proc.returncode     # the flight died: report what we have
                return None
            if p is None and interrupt.requested() is not None:
                return None                       # a signal while waiting: the loop stops
            if p is None and rem > FLIGHT_POLL_S:
                continue
            if p is None:
                rc = proc.proc.poll() if proc is not None else None
                msg = (f"flight service did not answer the estimate at t = {t:.2f} s within "
                       f"{opts.answer_timeout_s:.0f} s")
                if rc is not None:
                    msg += f" (it exited with code {rc}: {proc.stderr_tail()})"
                elif proc is not None:
                    proc.proc.send_signal(signal.SIGUSR1)      # its stacks, for the record
                    time.sleep(1.0)
                    msg += f"; its stacks are in {proc.stderr_path}"
                raise SilError(msg)
            self.seqs_rx.append(p.header.seq)
            if p.t_flight_s >= t - 1e-6:
                return p
            self.prev_tlm = p

    # ---- 4. the ground's copy of the control tasks --------------------------------------
    def ground_copy_step(self, k: int, t: float, tlm) -> None:
        """On the inputs the flight controller had at t: the estimate just sent and the wheel
        speeds published by the previous wheel tick; du, dtheta against the flight's answer."""
        n, gports, h = self.n, self.gports, self.held       # (the inputs of period k: hold())
        ge = gports.estimate
        ge.t_sample_s = t; ge.seq[0] = k; ge.mode = h.mode
        ge.omega_BN_B[:] = h.w_hat; ge.sigma_BN[:] = h.s_hat
        ge.sigma_RN[:] = h.sigma_RN; ge.omega_RN_R[:] = h.omega_RN_R; ge.domega_RN_R[:] = h.domega_RN_R
        if self.opts.hil_step == "a":
            gports.wheel_state.speed_rad_s[:] = h.x[6:]
        elif h.prev_tlm is not None:
            gports.wheel_state.speed_rad_s[:] = h.prev_tlm.speed_rad_s[:n]
        else:
            gports.wheel_state.speed_rad_s[:] = tlm.speed_rad_s[:n]
        self.law.step(t)
        self.f_u = np.asarray(tlm.torque_cmd_Nm[:n]); self.f_ua = np.asarray(tlm.torque_applied_Nm[:n])
        self.f_th = np.asarray(tlm.theta_hat[:n])
        self.du = float(np.abs(gports.torque_cmd.u_Nm - self.f_u).max())
        self.dth = float(np.abs(gports.controller_tlm.theta_hat - self.f_th).max())

    # ---- 5. the records -----------------------------------------------------------------
    def record(self, k: int, t: float, tlm, ground_drives: bool) -> None:
        """The time-series row (what drives the simulation: the ground's copy or the flight)
        and the extra columns (measured wheels, estimation errors, timing, the parallel check)."""
        n, gports, phi_rec, h = self.n, self.gports, self.phi_rec, self.held    # (period k: hold())
        x = h.x
        f_u, f_th = self.f_u, self.f_th
        if self.phi_src is not None:
            phi_rec[:] = self.phi_src
        if k > 0:      # a wheel reported unavailable delivers nothing: its truth health is 0
            for i in range(n):      # (tick 0 answers before any wheel was heard from)
                if not tlm.available[i]:
                    phi_rec[i] = 0.0
        u_cmd_rec = gports.torque_cmd.u_Nm if ground_drives else f_u
        th_rec = gports.controller_tlm.theta_hat if ground_drives else f_th
        sig_br = gports.controller_tlm.sigma_BR if ground_drives else np.asarray(tlm.sigma_BR)
        lam = gports.controller_tlm.lambda_min if ground_drives else tlm.lambda_min
        resid = gports.controller_tlm.residual_Nm if ground_drives else np.asarray(tlm.residual_Nm)
        ts = self.ts
        ts.record(t, float(h.mode), x, np.ascontiguousarray(sig_br, dtype=float), h.sigma_RN,
                  np.ascontiguousarray(u_cmd_rec, dtype=float), h.u_body,
                  np.ascontiguousarray(th_rec, dtype=float),
                  phi_rec, float(lam), 1.0 if lam >= self.sc.controller.lambda_bar else 0.0,
                  np.ascontiguousarray(resid, dtype=float))
        row = self.extra[ts.rows - 1]     # the record just made (real-time pacing may skip periods)
        row[0:n] = tlm.speed_rad_s[:n]
        row[n:2 * n] = tlm.velocity_cmd_rad_s[:n]
        row[2 * n:3 * n] = tlm.current_A[:n]
        row[3 * n:4 * n] = gports.torque_applied.u_Nm if ground_drives else self.f_ua
        b = 4 * n
        row[b] = _attitude_error_deg(h.s_hat, x[3:6])
        dw = h.w_hat - x[0:3]
        row[b + 1] = math.sqrt(dw @ dw)                                  # |w_hat - w|
        row[b + 2] = tlm.ctrl_exec_last_us
        row[b + 3] = float(tlm.safe_mode)
        row[b + 4] = self.du
        row[b + 5] = self.dth
        row[b + 6] = float(sum(1 << i for i, a in enumerate(tlm.available) if a))
        self.outages.update(t, tlm.available, tlm.wheel_loss_count, tlm.wheel_loss_cause)

    # ---- 6. the wheels on the body ------------------------------------------------------
    def wheel_torque(self, k: int, t: float, tlm, ground_drives: bool) -> bool:
        """``prop.m`` over [t, t + dt): the ground's copy's drive command, or the wheel
        feedback (:mod:`ground.wheel_feedback`; the wheel speeds of the truth where it
        measures them). False: the period is already propagated (the observer has not heard
        from every wheel yet: nothing to observe)."""
        n, prop = self.n, self.prop
        meas = np.asarray(tlm.speed_rad_s[:n], dtype=float)
        if ground_drives:
            self.plant.motor_torque_from(self.gports.drive_cmd)
        elif not self.feedback.apply(k, t, tlm, meas):
            return False
        # a wheel the flight reports unavailable (lost node, fault, disabled drive) has its
        # command zeroed by the driver: it delivers no motor torque and coasts
        for i in range(n):
            if not tlm.available[i]:
                prop.m[i] = 0.0
        self.feedback.heard(meas)
        return True

    def check_diverged(self, t: float) -> None:
        x = self.x
        w = x[0:3]
        if not np.isfinite(x).all() or math.sqrt(w @ w) > 10.0:
            self.prog.done()
            raise SilError(f"the simulation diverged at t = {t:.1f} s (|omega| = "
                           f"{float(np.linalg.norm(x[0:3])):.3g} rad/s) with wheel feedback "
                           f"{self.opts.wheel_feedback!r}")

    # ---- the shutdown -------------------------------------------------------------------
    def finish(self, out: Path, extra_names: list[str], host: str, flight_port: int,
               ground_port: int) -> SilResult:
        """After the loop: the service stopped in order (its exit code, final events), the
        emulator's truth metrics, the result. ``host``, ``flight_port``, ``ground_port`` name
        the link in the error of a run that never heard from the flight."""
        opts, ts, proc, n, dt = self.opts, self.ts, self.proc, self.n, self.dt
        flight_rc, duration = self.flight_rc, self.duration
        sat, cfg = self.sc.satellite, self.sc.flight
        wall = time.perf_counter() - self.t0
        self.prog.done()
        if self.live is not None:
            self.live.close()
        interrupted = interrupt.requested()
        if ts.rows == 0 and flight_rc is None and interrupted is None:
            raise SilError(f"no telemetry from the flight service at {host}:{flight_port}; it sends to its "
                           f"link.ground_port, which must be this run's --listen port ({ground_port})")
        # orderly stop of the service; its final records and counters
        rc = None
        events = []
        if proc is not None:
            rc = proc.stop()                  # (already exited: its code)
            events = proc.events()
        eff = None
        eff_extra = {}
        if opts.flight is None and opts.emulator is not None and ts.rows >= 2:
            u_ctl = np.column_stack([ts.col(f"u_cmd{i + 1}_Nm") for i in range(n)])     # the controller's u
            t_col = ts.col("time_s")
            eff = effectiveness_true(out / "flight" / TRUTH_LOG, t_col, u_ctl,
                                     sat.wheels.max_torque_Nm, node_ids=cfg.wheels.node_ids)
            # the same from the last scheduled emulator event to the end (better conditioned when
            # the last 600 s hold only torques near the command resolution), and the RMS command
            t_ev = _last_event_s(out / "flight" / "emulator_truth.yaml")
            in_last = t_col > t_col[-1] - 600.0
            eff_extra = {
                "effectiveness_true_after_events": (effectiveness_true(
                    out / "flight" / TRUTH_LOG, t_col, u_ctl, sat.wheels.max_torque_Nm,
                    window_s=float(t_col[-1] - t_ev), node_ids=cfg.wheels.node_ids)
                    if t_ev is not None and t_ev < t_col[-1] else None),
                "effectiveness_true_after_events_from_s": t_ev,
                "command_rms_last_600_s_Nm": [float(v) for v in np.sqrt(np.mean(u_ctl[in_last] ** 2, axis=0))]}
        outages = self.outages.outages()
        status = "completed" if flight_rc is None else "flight_exited"
        if status == "completed" and outages:
            status = "degraded"               # a wheel was lost: not a clean run, whatever its numbers
        if interrupted is not None:           # (a terminal's Ctrl-C also stops the flight, its own way)
            status = "interrupted"
        if flight_rc is not None and interrupted is None:    # an error, not progress: said even with --quiet
            print(f"groundsim: flight service exited with code {flight_rc} at t = {ts.rows * dt - dt if ts.rows else 0.0:.1f} s "
                  f"of {duration:.0f} s; stderr: {proc.stderr_tail(4)}", file=sys.stderr, flush=True)
        return SilResult(ts=ts, extra=self.extra[: ts.rows], extra_names=extra_names, wall_time_s=wall,
                               effectiveness_true=eff, effectiveness_extra=eff_extra,
                               realtime_ratio=duration / wall, switch_times_s=self.guid.switch_times_s,
                               link_counters=self.link.counters(), last_tlm=self.last, telemetry_seqs=self.seqs_rx,
                               flight_exit_code=rc, flight_events=events, est_seqs=self.est_seqs,
                               answer_latency_s=np.array(self.answer_lat),
                               work=out / "flight", estimator=self.estimator.name, opts=opts, status=status,
                               estimator_health=(self.estimator.health() if hasattr(self.estimator, "health")
                                                 else None),
                               wheel_outages=outages, interrupted=interrupted, planned_duration_s=duration,
                               flight_stderr=proc.stderr_tail(6) if proc is not None and flight_rc is not None else "")


class PeriodInputs:
    """One period whose ground copy and records wait (SilLoop.hold, complete_held): which
    period (k, t_s, the flight's answer, whether the ground's copy drove the wheels) and what
    they read that the next period changes."""

    def __init__(self, n: int, n_state: int):
        self.waiting = False               # held, its copy and records not yet done
        self.k = 0; self.t_s = 0.0; self.tlm = None; self.ground_drives = False
        self.w_hat = np.zeros(3); self.s_hat = np.zeros(3)
        self.mode = 0
        self.sigma_RN = np.zeros(3); self.omega_RN_R = np.zeros(3); self.domega_RN_R = np.zeros(3)
        self.x = np.zeros(n_state); self.u_body = np.zeros(n)
        self.prev_tlm = None


class LiveView:
    """Optional live telemetry for people at the bench: one UDP JSON datagram per
    ``1/rate_hz`` of simulated time, ``{"timestamp": t_sim_s, "<name>_<unit>": value, ...}``
    (SI-suffixed flat keys, the form PlotJuggler's UDP/JSON source reads; the fields are
    listed in docs/guide/using.md). Numbers are JSON numbers, states are JSON booleans
    (``safe_mode``, ``icl_active``, ``wheelI_available``), the guidance mode is its number
    (``guidance_mode``: 0 inertial, 1 nadir). Sent by the ground after it has the flight's
    answer, so it is off the flight's critical path; a send that fails is counted and
    dropped. Off unless ``--live HOST:PORT`` is given."""

    def __init__(self, target: str, rate_hz: float, n: int, lambda_bar: float = math.inf):
        host, _, port = target.rpartition(":")
        self.addr = (host or "127.0.0.1", int(port))
        self.period = 1.0 / rate_hz
        self.next_t = 0.0
        self.n = n
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sent = 0
        self.dropped = 0
        self.lambda_bar = float(lambda_bar)

    def maybe_send(self, t, tlm, x, w_hat, s_hat, guid, phi=None) -> None:
        """``phi``: the truth health of the last recorded period (beside θ̂)."""
        if t + 1e-9 < self.next_t:
            return
        self.next_t = t + self.period
        d = {"timestamp": float(t)}
        for j, ax in enumerate("xyz"):
            d[f"omega_{ax}_rad_s"] = float(x[j])
            d[f"omega_est_{ax}_rad_s"] = float(w_hat[j])
            d[f"sigma_BR{j + 1}"] = float(tlm.sigma_BR[j])
            d[f"residual_{ax}_Nm"] = float(tlm.residual_Nm[j])
        for i in range(self.n):
            d[f"wheel{i + 1}_speed_rad_s"] = float(tlm.speed_rad_s[i])
            d[f"wheel{i + 1}_cmd_speed_rad_s"] = float(tlm.velocity_cmd_rad_s[i])
            d[f"wheel{i + 1}_torque_cmd_Nm"] = float(tlm.torque_cmd_Nm[i])
            d[f"wheel{i + 1}_current_A"] = float(tlm.current_A[i])
            d[f"theta_hat{i + 1}"] = float(tlm.theta_hat[i])
            if phi is not None:
                d[f"phi{i + 1}"] = float(phi[i])
            d[f"wheel{i + 1}_available"] = bool(tlm.available[i])
        sb = tlm.sigma_BR
        d["sigma_BR_norm"] = math.sqrt(float(sb[0]) ** 2 + float(sb[1]) ** 2 + float(sb[2]) ** 2)
        d["lambda_min"] = float(tlm.lambda_min)
        d["icl_active"] = bool(tlm.lambda_min >= self.lambda_bar)
        d["guidance_mode"] = int(guid.mode)
        d["safe_mode"] = bool(tlm.safe_mode)
        d["ctrl_exec_us"] = float(tlm.ctrl_exec_last_us)
        try:
            self.sock.sendto(json.dumps(d).encode(), self.addr)
            self.sent += 1
        except OSError:
            self.dropped += 1

    def close(self) -> None:
        self.sock.close()
