"""`flightsw wheels scan|test`: bench tools for the drives (the paper's HIL-a step).

``scan [--config FILE] [--interface I --channel C --bitrate B]``: NMT reset communication per configured node, wait for the boot-up
frame (bounded), then SDO reads of the identity 0x1018:01..04, the device name 0x1008 (shown
"-" when the object is absent, as on the emulator), the statusword 0x6041 (CiA 402 state) and
the error register 0x1001; printed as a table, exit 0 when every node answered, 1 otherwise.

``test [--config FILE] --profile velocity|torque --out DIR``: brings every drive up (CSV or
CST), runs a profile at ``--period`` seconds per SYNC, logs command and measured response, and
compares it with the model:
- velocity: steps and ramps around the bias speeds (+-100 rad/s, signs of the null-space
  direction [1, -1, -1, 1]); model a first-order velocity loop with time constant
  ``--time-constant`` (WheelsConfig has no such field yet; default 0.05 s, the EPOS4 tuning
  the emulator uses), discretised exactly at the SYNC period;
- torque: torque steps (+-20 mN·m) from rest; model J dΩ/dt = K_t I with I = τ/K_t, J the
  configured rotor inertia.
Sample k (answering SYNC k) is the state just before command k applies, so the model steps
meas[k] -> model[k+1] with command k. Outputs in DIR: ``wheels_test.csv`` (time_s, per wheel
command, measured, model), ``wheels_test.png`` (matplotlib Agg), ``wheels_test.json``
(RMS error per wheel, in rad/s). With an emulator the run uses simulated time (as fast as
possible); with real drives (any interface but ``rwhil-emulated``) it runs at wall time.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
import uuid
from pathlib import Path

import numpy as np
from flightsw.cli import HelpFormatter

BIAS_SIGNS = (1.0, -1.0, -1.0, 1.0)


CAN_UNIT = "rwhil-can@{channel}.service"      # deploy/rwhil-can@.service: brings the interface up


def bring_up_command(channel: str, bitrate: int) -> str:
    """The commands that bring a SocketCAN interface up (the shipped unit, or by hand)."""
    return (f"sudo systemctl start {CAN_UNIT.format(channel=channel)}   (or by hand: sudo ip link set {channel} "
            f"type can bitrate {bitrate} restart-ms 100 && sudo ip link set {channel} up)")


def can_interface_problem(interface: str, channel: str, bitrate: int) -> str | None:
    """Why a SocketCAN channel cannot be used, with the command that fixes it; None if it can.

    Reads /sys/class/net (no socket, no privilege): the interface must exist, be a CAN device
    and be administratively up. Other python-can interfaces (USB adapters with their own
    drivers) are not checked here; opening the bus reports their errors."""
    if interface != "socketcan":
        return None
    net = Path("/sys/class/net") / channel
    if not net.exists():
        return (f"CAN interface {channel!r} does not exist (can.interface: socketcan, can.channel: {channel}); "
                f"load the controller's driver (on-chip: modprobe mttcan; USB adapter: plug it in), then bring "
                f"it up: {bring_up_command(channel, bitrate)}")
    try:
        link_type = int((net / "type").read_text())
        flags = int((net / "flags").read_text(), 16)
    except (OSError, ValueError):
        return None
    if link_type != 280:                          # ARPHRD_CAN
        return f"network interface {channel!r} is not a CAN interface (link type {link_type}, CAN is 280)"
    if not flags & 0x1:                           # IFF_UP
        return f"CAN interface {channel!r} exists but is down; bring it up: {bring_up_command(channel, bitrate)}"
    return None


def bus_description(cfg) -> str:
    """One line saying which bus a command talks to: emulated drives or the real interface."""
    c = cfg.can
    if _emulated(c):
        truth = c.options.get("truth", "builtin")
        what = "built-in emulator" if truth == "builtin" else f"emulator {truth}"
        return f"bus: emulated ({what} on {c.interface} channel {c.channel!r}; no real drives)"
    return f"bus: {c.interface} channel {c.channel!r} at {c.bitrate} bit/s (real drives)"


def _load(path):
    from flightsw.config import FlightConfig, load_flight_config
    return load_flight_config(path) if path else FlightConfig()


def _emulated(c) -> bool:
    from flightsw.config import EMULATED_INTERFACES
    return c.interface in EMULATED_INTERFACES


def _open(cfg, clock):
    """(bus, its in-process drives or None) from the config's CAN section."""
    import dataclasses

    from flightsw import canbus
    c = cfg.can
    if _emulated(c):                    # a channel of its own in this process
        c = dataclasses.replace(c, channel=f"{c.channel}-{uuid.uuid4().hex[:8]}")
    bus = canbus.open_bus(c)
    try:
        emu = canbus.start_devices(bus, clock, cfg.wheels.node_ids)
    except BaseException:
        bus.shutdown()
        raise
    return bus, emu


def _driver(cfg, bus, clock, mode, pump, period_s):
    from flightsw.drivers.epos4.driver import Epos4Driver
    w = cfg.wheels
    return Epos4Driver(bus, w.node_ids, clock, directions=w.directions, mode=mode,
                       torque_constant_Nm_per_A=w.torque_constant_Nm_per_A, max_current_A=w.max_current_A,
                       max_speed_rad_s=w.max_speed_rad_s, rated_torque_Nm=w.rated_torque_Nm,
                       quick_stop_decel_rad_s2=w.quick_stop_decel_rad_s2,
                       heartbeat_producer_ms=w.heartbeat_producer_ms,
                       master_heartbeat_ms=w.master_heartbeat_ms,
                       consumer_heartbeat_ms=w.consumer_heartbeat_ms, master_id=w.master_node_id,
                       cycle_period_s=period_s, bringup_timeout_s=w.bringup_timeout_s,
                       max_fault_resets=w.max_fault_resets, pump=pump)


# ---- scan ------------------------------------------------------------------------------------

def scan_nodes(drv, timeout_s: float = 0.5) -> list[dict]:
    """Ask each of the driver's nodes who and how it is (outside any cycle)."""
    from flightsw.drivers.epos4 import cia402, nmt, objects as od
    from flightsw.drivers.epos4.driver import BringUpError
    rows = []
    drv._master_heartbeat(drv.clock.now(), force=True)
    for i, nid in enumerate(drv.node_ids):
        row = {"node": nid, "answers": False}
        drv.nmt_state[i] = -1
        drv.nmt(nmt.CS_RESET_COMMUNICATION, nid)
        if not drv._wait(lambda: drv.nmt_state[i] == nmt.BOOTUP, timeout_s):
            row["error"] = "no boot-up / heartbeat"
            rows.append(row)
            continue
        row["answers"] = True
        try:
            row["vendor_id"] = drv.sdo_read(i, od.IDENTITY, 1)
            row["product_code"] = drv.sdo_read(i, od.IDENTITY, 2)
            row["revision"] = drv.sdo_read(i, od.IDENTITY, 3)
            row["serial"] = drv.sdo_read(i, od.IDENTITY, 4)
            try:
                row["device_name"] = _read_raw(drv, i, 0x1008, 0)
            except BringUpError:
                row["device_name"] = None          # object absent (SDO abort)
            sw = drv.sdo_read(i, od.STATUSWORD, 0)
            row["statusword"] = sw
            row["state"] = cia402.decode(sw).name
            row["error_register"] = drv.sdo_read(i, od.ERROR_REGISTER, 0)
        except BringUpError as e:
            row["error"] = str(e)
        rows.append(row)
    return rows


def _read_raw(drv, i, index, sub):
    payload = drv.sdo_read_bytes(i, index, sub)        # expedited or segmented (0x1008 "EPOS4")
    return bytes(payload).rstrip(b"\0").decode("ascii", "replace")


def _table(rows) -> str:
    head = f"{'node':>4}  {'answers':<7}  {'vendor':>10}  {'product':>10}  {'revision':>10}  {'serial':>10}  " \
           f"{'name':<12}  {'statusword':>10}  {'state':<20}  {'err reg':>7}"
    lines = [head]
    for r in rows:
        if not r["answers"] or "statusword" not in r:
            lines.append(f"{r['node']:>4}  {'no' if not r['answers'] else 'yes':<7}  {r.get('error', '')}")
            continue
        lines.append(f"{r['node']:>4}  {'yes':<7}  0x{r['vendor_id']:08X}  0x{r['product_code']:08X}  "
                     f"0x{r['revision']:08X}  {r['serial']:>10}  {(r['device_name'] or '-'):<12}  "
                     f"0x{r['statusword']:04X}      {r['state']:<20}  0x{r['error_register']:02X}")
    return "\n".join(lines)


def scan_main(argv) -> int:
    from flightsw.configschema import load_or_report
    from flightsw.clock import WallClock
    ap = argparse.ArgumentParser(prog="flightsw wheels scan", formatter_class=HelpFormatter,
                                 description="Which drives answer on the CAN bus.")
    ap.add_argument("--config", help="the flight config (its can and wheels sections); default: the built-in "
                                     "defaults (virtual bus, builtin emulator)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--timeout", type=float, default=0.5, help="boot-up wait per node, s")
    ap.add_argument("--interface", help="python-can interface, e.g. socketcan (overrides can.interface; "
                                        "any but rwhil-emulated means real drives)")
    ap.add_argument("--channel", help="e.g. can0 (overrides can.channel)")
    ap.add_argument("--bitrate", type=int, help="bit/s (overrides can.bitrate)")
    args = ap.parse_args(argv)
    cfg = load_or_report(_load, args.config)
    if cfg is None:
        return 2
    if args.interface or args.channel or args.bitrate:
        import dataclasses
        over = {k: v for k, v in (("interface", args.interface), ("channel", args.channel),
                                  ("bitrate", args.bitrate)) if v}
        cfg = dataclasses.replace(cfg, can=dataclasses.replace(cfg.can, **over))
    c = cfg.can
    problem = can_interface_problem(c.interface, c.channel, c.bitrate) if not _emulated(c) else None
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    clock = WallClock()
    try:
        bus, emu = _open(cfg, clock)
    except (OSError, ImportError, ValueError) as e:      # python-can's CanError is an OSError
        print(f"error: cannot open CAN interface {c.interface!r} channel {c.channel!r}: {e}"
              + (f"; bring it up: {bring_up_command(c.channel, c.bitrate)}" if c.interface == "socketcan" else ""),
              file=sys.stderr)
        return 2
    try:
        drv = _driver(cfg, bus, clock, "velocity", emu.poll if emu else None, 0.05)
        rows = scan_nodes(drv, args.timeout)
    finally:
        bus.shutdown()
        if emu:
            emu.bus.shutdown()
    # the bus line goes to stderr with --json, so that stdout stays one JSON document
    print(bus_description(cfg), file=sys.stderr if args.json else sys.stdout)
    print(json.dumps(rows) if args.json else _table(rows))
    return 0 if all(r["answers"] and "error" not in r for r in rows) else 1


# ---- test (HIL-a) ----------------------------------------------------------------------------

def velocity_profile(t: np.ndarray, bias: float) -> np.ndarray:
    """Ramp to the bias, hold, +20 rad/s step, ramp to -20 rad/s around the bias, hold."""
    p = np.where(t < 1.0, bias * t, bias)
    p = np.where((t >= 3.0) & (t < 5.0), bias + 20.0, p)
    ramp = (t >= 5.0) & (t < 7.0)
    p = np.where(ramp, bias + 20.0 - 20.0 * (t - 5.0), p)
    p = np.where(t >= 7.0, bias - 20.0, p)
    return p


def torque_profile(t: np.ndarray, sign: float) -> np.ndarray:
    """+20 mN·m for 0.5 s, rest 0.5 s, -20 mN·m for 0.5 s, rest (about 120 rad/s swing)."""
    p = np.zeros_like(t)
    p[(t >= 0.5) & (t < 1.0)] = 0.02 * sign
    p[(t >= 1.5) & (t < 2.0)] = -0.02 * sign
    return p


def run_test(cfg, profile: str, out_dir, period_s: float = 0.01, time_constant_s: float = 0.05,
             duration_s: float | None = None) -> dict:
    from flightsw.clock import ManualClock, WallClock
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    w = cfg.wheels
    n = len(w.node_ids)
    sim = _emulated(cfg.can)
    clock = ManualClock(0.0) if sim else WallClock()
    bus, emu = _open(cfg, clock)
    mode = "velocity" if profile == "velocity" else "torque"
    duration = duration_s or (8.0 if profile == "velocity" else 2.5)
    steps = int(round(duration / period_s))
    t_rel = np.arange(steps + 1) * period_s
    cmd = np.zeros((steps + 1, n))
    for i in range(n):
        s = BIAS_SIGNS[i % 4]
        cmd[:, i] = velocity_profile(t_rel, 100.0 * s) if profile == "velocity" else torque_profile(t_rel, s)
    meas = np.full((steps + 1, n), np.nan)
    try:
        drv = _driver(cfg, bus, clock, mode, emu.poll if emu else None, period_s)
        drv.bring_up()
        t0 = clock.now()
        for k in range(steps + 2):
            if sim:
                clock.t_s = t0 + k * period_s
            else:
                dt = t0 + k * period_s - time.monotonic()
                if dt > 0:
                    time.sleep(dt)
            drv.cmd[:] = cmd[min(k, steps)]
            drv.cycle(clock.now())
            if emu is not None:
                emu.step(clock.now())
                emu.poll()
            if k >= 1:
                meas[k - 1] = drv.speed_rad_s      # sampled at SYNC k-1 (before command k-1 acts)
        drv.safe_stop(timeout_s=2.0, step=(lambda t: emu.poll()) if emu else None, lockstep=sim)
    finally:
        bus.shutdown()
        if emu:
            emu.bus.shutdown()
    model = np.empty_like(meas)
    model[0] = meas[0]
    a = math.exp(-period_s / time_constant_s)
    for k in range(steps):
        if profile == "velocity":
            model[k + 1] = cmd[k] + (model[k] - cmd[k]) * a
        else:
            model[k + 1] = model[k] + cmd[k] / w.rotor_inertia_kg_m2 * period_s
    err = meas - model
    rms = np.sqrt(np.nanmean(err ** 2, axis=0))
    cols = ["time_s"] + [f"rw{i + 1}_{c}" for i in range(n) for c in
                         (("cmd_velocity_rad_s" if profile == "velocity" else "cmd_torque_Nm"),
                          "velocity_rad_s", "model_velocity_rad_s")]
    data = np.column_stack([t_rel] + [x for i in range(n) for x in (cmd[:, i], meas[:, i], model[:, i])])
    np.savetxt(out / "wheels_test.csv", data, delimiter=",", header=",".join(cols), comments="")
    _plot(out / "wheels_test.png", t_rel, cmd, meas, model, profile)
    summary = {"profile": profile, "mode": mode, "nodes": list(w.node_ids), "period_s": period_s,
               "duration_s": duration, "model": ("first-order velocity loop, tau = %g s" % time_constant_s
                                                if profile == "velocity" else
                                                "J dOmega/dt = K_t I, J = %g kg m^2" % w.rotor_inertia_kg_m2),
               "rms_error_rad_s": [float(x) for x in rms],
               "max_abs_error_rad_s": [float(x) for x in np.nanmax(np.abs(err), axis=0)],
               "emulator": cfg.can.options.get("truth", "builtin") if sim else None, "files": ["wheels_test.csv", "wheels_test.png", "wheels_test.json"]}
    (out / "wheels_test.json").write_text(json.dumps(summary, indent=2))
    return summary


def _plot(path, t, cmd, meas, model, profile):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = meas.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.2 * n), sharex=True, squeeze=False)
    for i in range(n):
        ax = axes[i, 0]
        ax.plot(t, meas[:, i], label="measured")
        ax.plot(t, model[:, i], "--", label="model")
        if profile == "velocity":
            ax.plot(t, cmd[:, i], ":", label="command")
        ax.set_ylabel(f"rw{i + 1} Ω [rad/s]")
        ax.legend(loc="best", fontsize=7)
    axes[-1, 0].set_xlabel("t [s]")        # the reports' label style (ground/plotting.py)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def test_main(argv) -> int:
    from flightsw.configschema import load_or_report
    from flightsw.drivers.epos4.driver import BringUpError
    ap = argparse.ArgumentParser(prog="flightsw wheels test", formatter_class=HelpFormatter,
                                 description="The seed paper's HIL-a response test of the drives.")
    ap.add_argument("--config", help="the flight config (its can and wheels sections); default: the built-in "
                                     "defaults (virtual bus, builtin emulator)")
    ap.add_argument("--profile", choices=("velocity", "torque"), required=True,
                    help="velocity: speed steps through the velocity loop; torque: torque steps")
    ap.add_argument("--out", required=True, help="output directory (wheels_test.csv, .png, .json)")
    ap.add_argument("--period", type=float, default=0.01, help="SYNC period, s")
    ap.add_argument("--time-constant", type=float, default=0.05, help="model velocity-loop time constant, s")
    args = ap.parse_args(argv)
    cfg = load_or_report(_load, args.config)
    if cfg is None:
        return 2
    if args.period <= 0 or args.time_constant <= 0:
        print("error: --period and --time-constant must be > 0", file=sys.stderr)
        return 2
    try:
        s = run_test(cfg, args.profile, args.out, args.period, args.time_constant)
    except BringUpError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(s))
    return 0


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("scan", "test"):
        print("usage: flightsw wheels scan [--config FILE] | test [--config FILE] --profile velocity|torque --out DIR")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return scan_main(argv[1:]) if argv[0] == "scan" else test_main(argv[1:])
