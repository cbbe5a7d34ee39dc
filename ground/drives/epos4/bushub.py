"""A CAN bus between processes on loopback: python-can-remote's server on an in-process bus.

``python -m ground.drives.epos4.bushub [--host 127.0.0.1] [--port 0]`` prints
``ws://HOST:PORT/`` on its first stdout line, then serves until SIGTERM / SIGINT. Every
process that opens ``can.Bus(interface="remote", channel="ws://HOST:PORT/")`` (python-can-remote's
interface plugin) is a node on the same bus: it receives what the others send, not its own
frames. The hub is the cable, not a node: the flight service and the emulated drives
(``python -m ground.drives.epos4.emulator_cli --interface remote ...``) each connect to it, so a
killed drives process leaves the bus up and the flight's driver sees the drives fall silent,
as with a real cable to powered-off drives.

Why python-can-remote (see README, "SIL speed"): pure Python on PyPI, works with python-can 4.6
as an ordinary interface plugin, TCP on 127.0.0.1 (no route, no privilege, nothing leaves the
machine), a binary frame encoding, any number of clients on one bus. python-can's own
``udp_multicast`` sends through the multicast route (the default route's interface here, not
loopback) and needs msgpack; ``socketcand`` needs the socketcand daemon on a SocketCAN device.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading


def main(argv=None) -> int:
    from can_remote.server import RemoteServer

    ap = argparse.ArgumentParser(prog="python -m ground.drives.epos4.bushub")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=0, help="TCP port (0: a free one, printed)")
    ap.add_argument("--channel", default=f"rwhil-hub-{os.getpid()}", help="the in-process channel behind it")
    ap.add_argument("--parent-pid", type=int, default=None,
                    help="stop when this process is gone (the SIL runner that started us)")
    args = ap.parse_args(argv)
    try:
        server = RemoteServer(args.host, args.port, interface="rwhil_inproc", channel=args.channel)
    except OSError as e:
        print(f"error: cannot listen on {args.host}:{args.port}: {e.strerror}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    t = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.2}, daemon=True)
    t.start()
    if args.parent_pid is not None:
        from ground.drives.epos4.emulator_cli import _stop_with_parent
        _stop_with_parent(args.parent_pid, stop)
    print(f"ws://{args.host}:{server.server_port}/", flush=True)
    stop.wait()
    server.shutdown()
    server.server_close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
