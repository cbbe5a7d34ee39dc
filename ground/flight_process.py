"""The flight service as a child process of the ground: ``flightsw run`` started, awaited
(READY=1 on the ground's own NOTIFY_SOCKET, systemd's meaning of ``EXTEND_TIMEOUT_USEC``),
watched and stopped in order; used by the SIL runner (:mod:`ground.sil`) and the end-to-end
tests."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ground import interrupt


class SilError(RuntimeError):
    """The run cannot go on (flight service did not start, stopped answering, ...)."""



def extended_deadline(deadline: float, msg: str, now: float, limit: float) -> float:
    """The READY=1 deadline after the sd_notify message ``msg``: systemd's meaning of
    ``EXTEND_TIMEOUT_USEC=N`` (the service needs N µs more from now), never past ``limit``."""
    for line in msg.split("\n"):
        if line.startswith("EXTEND_TIMEOUT_USEC="):
            try:
                usec = int(line.split("=", 1)[1])
            except ValueError:
                continue
            deadline = max(deadline, min(now + usec * 1e-6, limit))
    return deadline


class FlightProcess:
    """``flightsw run --config FILE`` in a subprocess; READY=1 is awaited on our own NOTIFY_SOCKET.

    The one place that starts the service as a child (the SIL runner, the end-to-end tests):
    stdout (JSON lines) and stderr go to ``<work>/<tag>.stdout.jsonl`` / ``.stderr.txt``; the
    notify socket is drained for the whole run (an unread one fills up, which systemd never
    lets happen); :meth:`events` parses the log.
    """

    def __init__(self, config_path: Path, work: Path, ready_timeout_s: float = 120.0, tag: str = "flightsw",
                 cwd: Path | None = None):
        self.work = work
        self.stdout_path = work / f"{tag}.stdout.jsonl"
        self.stderr_path = work / f"{tag}.stderr.txt"
        self.notify_path = Path(tempfile.mkdtemp(prefix="rwhil-notify-")) / "notify.sock"
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(str(self.notify_path))
        env = dict(os.environ)
        env["NOTIFY_SOCKET"] = str(self.notify_path)
        env.setdefault("PYTHONUNBUFFERED", "1")
        self._out = open(self.stdout_path, "wb")
        self._err = open(self.stderr_path, "wb")
        # --parent-pid: the service stops (orderly) when we die, even by SIGKILL (PR_SET_PDEATHSIG
        # is tied to the thread that forks: create FlightProcess in a thread that outlives it)
        self.proc = subprocess.Popen([sys.executable, "-m", "flightsw.cli", "run", "--config", str(config_path),
                                      "--parent-pid", str(os.getpid())],
                                     stdout=self._out, stderr=self._err, stdin=subprocess.DEVNULL, env=env,
                                     cwd=None if cwd is None else str(cwd))
        self.pid = self.proc.pid
        self.ready_at: float | None = None        # time.monotonic() when READY=1 arrived
        self.notifications: list[str] = []
        try:
            self._wait_ready(ready_timeout_s)
        except interrupt.Interrupted:
            self.stop(timeout_s=10.0)             # SIGTERM while it starts: the orderly stop
            raise
        self._reader = threading.Thread(target=self._drain_notify, daemon=True)
        self._reader.start()

    # a flight that keeps sending EXTEND_TIMEOUT_USEC (its JIT warm-up on a cold cache) is
    # waited for up to this long past ready_timeout_s, no longer
    MAX_EXTENSION_S = 900.0

    def _wait_ready(self, timeout_s: float) -> None:
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        self.notify.settimeout(0.2)
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise SilError(f"flightsw exited with code {self.proc.returncode} before READY=1; "
                               f"stderr: {self.stderr_tail()}")
            if interrupt.requested() is not None:     # SIGINT / SIGTERM to the ground meanwhile
                raise interrupt.Interrupted(interrupt.requested())
            try:
                msg = self.notify.recv(4096).decode(errors="replace")
            except socket.timeout:
                continue
            self.notifications.append(msg)
            if "READY=1" in msg.split("\n"):
                self.ready_at = time.monotonic()
                return
            deadline = extended_deadline(deadline, msg, time.monotonic(), t0 + timeout_s + self.MAX_EXTENSION_S)
        self.kill()
        waited = time.monotonic() - t0
        raise SilError(f"flightsw did not report READY=1 within {waited:.0f} s"
                       + (f" (it asked for more time than the {timeout_s:.0f} s start timeout)"
                          if waited > timeout_s + 1.0 else ""))

    def _drain_notify(self) -> None:
        while True:
            try:
                msg = self.notify.recv(4096).decode(errors="replace")
            except socket.timeout:
                if self.proc.poll() is not None:
                    return
                continue
            except OSError:
                return
            if len(self.notifications) < 10000:
                self.notifications.append(msg)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stderr_tail(self, n: int = 12) -> str:
        if not self._err.closed:
            self._err.flush()
        try:
            return " | ".join(self.stderr_path.read_text(errors="replace").strip().splitlines()[-n:])
        except OSError:
            return ""

    def stop(self, timeout_s: float = 30.0) -> int:
        """SIGTERM, wait, return the exit code (SIGKILL after the timeout)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._close()
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._close()

    def _close(self) -> None:
        for f in (self._out, self._err):
            try:
                f.close()
            except OSError:
                pass
        try:
            self.notify.close()
            self.notify_path.unlink(missing_ok=True)
            self.notify_path.parent.rmdir()
        except OSError:
            pass

    def events(self) -> list[dict]:
        out = []
        try:
            for line in self.stdout_path.read_text(errors="replace").splitlines():
                line = line.strip()
                if line.startswith("{"):
                    try:
                        out.append(json.loads(line))
                    except json.JSONDecodeError:
                        pass
        except OSError:
            pass
        return out

    def events_named(self, name: str) -> list[dict]:
        return [e for e in self.events() if e.get("event") == name]
