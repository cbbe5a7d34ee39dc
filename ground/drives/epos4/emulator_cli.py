"""``python -m ground.drives.epos4.emulator_cli``: emulated EPOS4 drives in a process of their own.

This module imports :mod:`emulator`; the emulator does not import it back.
"""
from __future__ import annotations

import threading

import can

from flightsw.clock import SyncClock, WallClock
from flightsw.configschema import ConfigError
from ground.drives.epos4.emulator import Epos4Emulator


def _stop_with_parent(parent_pid: int, stop: threading.Event, period_s: float = 0.5) -> None:
    """Set ``stop`` once ``parent_pid`` is no longer our parent (it died; we were re-parented)."""
    import os

    def watch():
        while not stop.wait(period_s):
            if os.getppid() != parent_pid:
                stop.set()
    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv=None) -> int:
    """``python -m ground.drives.epos4.emulator_cli --interface socketcan --channel vcan0``.

    Serves emulated EPOS4 drives on a bus shared between processes (SocketCAN/vcan, a USB
    adapter in loopback, python-can-remote's ``remote`` interface to a
    :mod:`ground.drives.epos4.bushub` on loopback: ``--interface remote --channel
    ws://127.0.0.1:PORT/``), until SIGINT / SIGTERM; on the wall clock, or with ``--clock sync``
    on the master's SYNCs (a lockstep flight service). The flight service then runs with
    the same interface (no ``rwhil-emulated``: the drives are not in its process).
    """
    import argparse
    import signal
    import sys

    ap = argparse.ArgumentParser(prog="python -m ground.drives.epos4.emulator_cli")
    ap.add_argument("--interface", default="socketcan", help="python-can interface (default socketcan)")
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--bitrate", type=int, default=None)
    ap.add_argument("--nodes", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--truth", default=None, help="emulator truth YAML (default: EC 60 flat, builtin effects)")
    ap.add_argument("--clock", default="wall", choices=["wall", "sync"],
                    help="wall: real time; sync: time moves one --sync-period-s per SYNC (a lockstep "
                         "flight service: the drives follow its simulation time)")
    ap.add_argument("--sync-period-s", type=float, default=0.05,
                    help="with --clock sync: the master's SYNC period (the wheel task's period)")
    ap.add_argument("--parent-pid", type=int, default=None,
                    help="stop when this process is gone (the SIL runner that started us)")
    ap.add_argument("--serve", default=None, metavar="HOST:PORT",
                    help="be the bus too: a python-can-remote server on HOST:PORT (port 0: a free one) in "
                         "front of an in-process channel the drives sit on; the flight service then uses "
                         "can.interface: remote, can.channel: ws://HOST:PORT/ (printed on stdout)")
    args = ap.parse_args(argv)
    if args.sync_period_s <= 0:
        print(f"error: --sync-period-s: must be > 0, got {args.sync_period_s}", file=sys.stderr)
        return 2
    kw = {"channel": args.channel}
    if args.bitrate:
        kw["bitrate"] = args.bitrate
    server = None
    if args.serve is not None:
        from can_remote.server import RemoteServer
        host, _, port = args.serve.rpartition(":")
        try:
            port_n = int(port)
        except ValueError:
            print(f"error: --serve: expected HOST:PORT, got {args.serve!r}", file=sys.stderr)
            return 2
        local = f"rwhil-emulator-{id(ap)}"
        try:
            server = RemoteServer(host or "127.0.0.1", port_n, interface="rwhil_inproc", channel=local)
        except OSError as e:
            print(f"error: --serve {args.serve}: {e.strerror}", file=sys.stderr)
            return 2
        threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.2}, daemon=True).start()
        args.interface, kw = "rwhil_inproc", {"channel": local}
        print(f"ws://{host or '127.0.0.1'}:{server.server_port}/", flush=True)
    try:
        bus = can.Bus(interface=args.interface, **kw)
    except Exception as exc:          # noqa: BLE001 - any backend error: say which bus failed
        print(f"error: cannot open CAN bus {args.interface}:{args.channel}: {exc}", file=sys.stderr)
        return 2
    clock = WallClock() if args.clock == "wall" else SyncClock(args.sync_period_s)
    try:
        emu = (Epos4Emulator.from_file(bus, args.nodes, clock, args.truth) if args.truth
               else Epos4Emulator.builtin(bus, args.nodes, clock))
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        bus.shutdown()
        return 2
    stop = lambda *_: emu._stop.set()   # noqa: E731
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    if args.parent_pid is not None:
        _stop_with_parent(args.parent_pid, emu._stop)
    print(f"emulating EPOS4 nodes {args.nodes} on {args.interface}:{args.channel} ({args.clock} clock)",
          file=sys.stderr, flush=True)
    try:
        if args.clock == "sync":
            emu.run_on_sync()
        else:
            emu.run_forever()
    finally:
        emu.close()
        if server is not None:
            server.shutdown()
            server.server_close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
