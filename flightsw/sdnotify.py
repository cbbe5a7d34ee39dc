"""sd_notify without libsystemd: one AF_UNIX datagram per message to ``$NOTIFY_SOCKET``.

- ``$NOTIFY_SOCKET`` is a filesystem path or, when it starts with ``@``, a Linux abstract
  socket (the ``@`` becomes a leading NUL byte).
- Without ``$NOTIFY_SOCKET`` every call is a no-op returning False: the service runs the
  same outside systemd.
- The socket is non-blocking: a notification the receiver cannot take now (its queue is
  full) is dropped and counted in ``errors``, never waited for: the loop must not stall on
  a slow or absent reader.
- ``watchdog_interval_s()``: half of ``$WATCHDOG_USEC`` (when ``$WATCHDOG_PID`` is unset or
  names this process), else None. The service sends ``WATCHDOG=1`` at that interval only
  while the loop is making progress.
"""
from __future__ import annotations

import contextlib
import os
import socket
import threading


class Notifier:
    def __init__(self, address: str | None = None, environ=None):
        env = os.environ if environ is None else environ
        addr = address if address is not None else env.get("NOTIFY_SOCKET")
        self.address = addr or None
        self._addr = None
        self._sock = None
        self.sent = 0
        self.errors = 0
        self.last_error: str | None = None
        if self.address:
            self._addr = "\0" + self.address[1:] if self.address.startswith("@") else self.address
            self._sock = socket.socket(socket.AF_UNIX,
                                       socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        self.watchdog_usec = None
        if usec and (not pid or pid == str(os.getpid())):
            try:
                v = int(usec)
                self.watchdog_usec = v if v > 0 else None
            except ValueError:
                self.watchdog_usec = None

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def watchdog_interval_s(self) -> float | None:
        return None if self.watchdog_usec is None else self.watchdog_usec * 1e-6 / 2.0

    def notify(self, message: str | bytes) -> bool:
        if self._sock is None:
            return False
        data = message.encode() if isinstance(message, str) else message
        try:
            self._sock.sendto(data, self._addr)
            self.sent += 1
            return True
        except OSError as exc:
            self.errors += 1
            self.last_error = f"{exc.strerror or exc}"
            return False

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, status: str) -> bool:
        return self.notify(f"STATUS={status}")

    def watchdog(self) -> bool:
        return self.notify(b"WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1" + (f"\nSTATUS={status}" if status else ""))

    @contextlib.contextmanager
    def extending_start(self, every_s: float = 10.0, extend_s: float = 30.0):
        """While the block runs (a long start-up step: the JIT warm-up on a cold cache), send
        ``EXTEND_TIMEOUT_USEC=extend_s`` now and every ``every_s`` from a thread: systemd (and
        the SIL runner waiting for ``READY=1``) then wait as long as the process shows it is
        still at work, instead of killing a slow first boot at a fixed start timeout. No-op
        without ``$NOTIFY_SOCKET``."""
        if self._sock is None:
            yield
            return
        msg = f"EXTEND_TIMEOUT_USEC={int(extend_s * 1e6)}".encode()
        done = threading.Event()

        def beat():
            while True:
                self.notify(msg)
                if done.wait(every_s):
                    return
        th = threading.Thread(target=beat, name="sd-extend-start", daemon=True)
        th.start()
        try:
            yield
        finally:
            done.set()
            th.join(timeout=5.0)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
