"""One flight service per UDP port and per CAN bus on a host.

The link's two receiving sockets share their port with ``SO_REUSEPORT`` (see
:mod:`flightsw.link.udp`), which would also let a second service of the same user bind it and
take the estimates, and two services on one CAN bus are two masters on it. Before it opens
anything, ``flightsw run`` claims:

- ``udp-<port>``: the link's ``bind_port`` (any address; an ephemeral port 0 is not claimed),
- ``can-<interface>-<channel>``: the CAN bus, unless it lives inside one process
  (python-can's ``virtual``, the project's ``rwhil_inproc`` and the emulated drives'
  ``rwhil-emulated`` buses cannot be shared),

each by an exclusive ``flock`` on a file ``rwhil-flightsw-<claim>.lock`` in the runtime
directory (``$RUNTIME_DIRECTORY`` when systemd gives one, else the temporary directory). The
lock is the process's (close-on-exec, released by the kernel when the process ends however it
ends: no stale file to clean up). The file holds the owner's pid, which the refusal names. The
port is also probed with a plain ``bind`` (no ``SO_REUSEPORT``), which fails while any other
socket holds it, so a service in another mount namespace (systemd's ``PrivateTmp``) is found too.
"""
from __future__ import annotations

import errno
import fcntl
import os
import re
import socket
import tempfile
from pathlib import Path

PROCESS_LOCAL_CAN = ("virtual", "rwhil_inproc", "rwhil-emulated")


class InstanceBusy(Exception):
    """Another flight service holds this port or bus (the message names it)."""


def runtime_dir() -> Path:
    return Path(os.environ.get("RUNTIME_DIRECTORY") or tempfile.gettempdir())


def claims(cfg) -> list[tuple[str, str]]:
    """(lock name, what it is for the operator) of the resources ``cfg`` would hold."""
    out = []
    if cfg.link.enabled and int(cfg.link.bind_port) != 0:
        out.append((f"udp-{int(cfg.link.bind_port)}", f"UDP port {int(cfg.link.bind_port)} (link.bind_port)"))
    if cfg.can.interface not in PROCESS_LOCAL_CAN:
        safe = re.sub(r"[^A-Za-z0-9_.-]", "_", f"{cfg.can.interface}-{cfg.can.channel}")
        out.append((f"can-{safe}", f"CAN bus {cfg.can.interface} {cfg.can.channel!r} (can.interface, can.channel)"))
    return out


def _owner(fd: int) -> str:
    try:
        pid = os.pread(fd, 32, 0).decode().strip()
    except OSError:
        return ""
    return f" (pid {pid})" if pid.isdigit() else ""


def _take(path: Path, what: str) -> int:
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except PermissionError:           # another user's file: locking needs only a read descriptor
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        who = _owner(fd)
        os.close(fd)
        raise InstanceBusy(f"another flight service{who} is running on {what} (lock {path})") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    except OSError:
        pass                          # a read-only descriptor: the lock holds, the pid is not noted
    return fd


def _probe_port(host: str, port: int, what: str) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError as e:
        if e.errno == errno.EADDRINUSE:
            raise InstanceBusy(f"{what} on {host} is already in use by another process "
                               f"(another flight service?)") from None
        # anything else (an address not of this host): the link's own bind reports it
    finally:
        s.close()


def claim(cfg) -> list[int]:
    """Take every claim of ``cfg``; returns the lock descriptors (keep them open while the
    service runs). InstanceBusy naming the port or bus when another service holds one."""
    fds: list[int] = []
    try:
        for name, what in claims(cfg):
            fds.append(_take(runtime_dir() / f"rwhil-flightsw-{name}.lock", what))
        if cfg.link.enabled and int(cfg.link.bind_port) != 0:
            _probe_port(cfg.link.bind_host, int(cfg.link.bind_port), f"UDP port {int(cfg.link.bind_port)} (link.bind_port)")
    except BaseException:
        for fd in fds:
            os.close(fd)
        raise
    return fds
