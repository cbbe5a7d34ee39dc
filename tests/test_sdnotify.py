"""sd_notify on real AF_UNIX datagram sockets (path and abstract), and from a real service process."""
import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from flightsw.sdnotify import Notifier

ROOT = Path(__file__).resolve().parents[1]


def _recv_all(sock, until_s, stop_on=None):
    out = []
    while time.monotonic() < until_s:
        sock.settimeout(max(0.01, until_s - time.monotonic()))
        try:
            data = sock.recv(4096)
        except socket.timeout:
            break
        out.append((time.monotonic(), data.decode()))
        if stop_on and stop_on in data.decode():
            break
    return out


def test_path_socket_receives_messages(tmp_path):
    path = str(tmp_path / "notify.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    n = Notifier(environ={"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("mode=nominal") and n.watchdog() and n.status("mode=safe")
    got = [srv.recv(4096).decode() for _ in range(3)]
    assert got == ["READY=1\nSTATUS=mode=nominal", "WATCHDOG=1", "STATUS=mode=safe"]
    n.close()
    srv.close()


def test_abstract_socket(tmp_path):
    name = f"rwhil-test-{os.getpid()}-{time.monotonic_ns()}"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind("\0" + name)
    n = Notifier(environ={"NOTIFY_SOCKET": "@" + name})
    assert n.notify("READY=1")
    assert srv.recv(100) == b"READY=1"
    srv.close()


def test_no_socket_is_a_noop_and_watchdog_interval():
    n = Notifier(environ={})
    assert not n.enabled and n.ready() is False and n.watchdog() is False
    assert n.watchdog_interval_s() is None
    assert Notifier(environ={"WATCHDOG_USEC": "2000000"}).watchdog_interval_s() == pytest.approx(1.0)
    assert Notifier(environ={"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid() + 1)}).watchdog_interval_s() is None
    assert Notifier(environ={"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}).watchdog_interval_s() == pytest.approx(1.0)


@contextlib.contextmanager
def _notified_service(tmp_path, cfg: dict, *args: str, **env):
    """A real `flightsw run` of ``cfg`` with $NOTIFY_SOCKET on a socket of ours: (proc, srv);
    the process is killed and the socket closed on the way out."""
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(cfg))
    path = str(tmp_path / "notify.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    proc = subprocess.Popen([sys.executable, "-m", "flightsw.cli", "run", "--config", str(p), *args], cwd=ROOT,
                            env={**os.environ, "NOTIFY_SOCKET": path, **env},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield proc, srv
    finally:
        if proc.poll() is None:
            proc.kill()
        srv.close()


def test_service_ready_status_watchdog_only_while_progressing(tmp_path):
    """A real `flightsw run`: READY=1, STATUS=, WATCHDOG=1 every ~0.1 s, none while a task hangs the loop."""
    cfg = yaml.safe_load((ROOT / "config" / "test-empty.yaml").read_text())
    cfg["scheduler"]["rate_groups"][0]["tasks"] = ["idle", "sleep"]
    cfg["scheduler"]["testing"] = {"sleep_s": 1.0, "sleep_every": 80}    # hangs ~1 s at t ~ 0.8 s
    t_start = time.monotonic()
    with _notified_service(tmp_path, cfg, WATCHDOG_USEC="200000") as (proc, srv):
        msgs = _recv_all(srv, time.monotonic() + 30, stop_on="READY=1")
        assert msgs and msgs[-1][1].startswith("READY=1"), msgs
        msgs += _recv_all(srv, time.monotonic() + 2.6)
        proc.send_signal(signal.SIGTERM)
        msgs += _recv_all(srv, time.monotonic() + 10, stop_on="STOPPING=1")
        out, err = proc.communicate(timeout=30)
    t_stop = time.monotonic()
    assert proc.returncode == 0, err
    texts = [m for _, m in msgs]
    assert any("STATUS=mode=nominal" in m for m in texts)
    assert any(m.startswith("STOPPING=1") for m in texts)
    wd = [t for t, m in msgs if m == "WATCHDOG=1"]
    assert len(wd) >= 5
    gaps = [b - a for a, b in zip(wd, wd[1:])]
    i_hang = int(np.argmax(gaps))
    assert gaps[i_hang] >= 0.9                         # the hang: no ping while the loop was stuck
    assert i_hang < len(gaps) - 1                      # and the pings resumed after it
    # at most one ping per half WATCHDOG_USEC (0.1 s): the service paces them, so however
    # late the process runs there are no more than the time it lived allows
    assert len(wd) <= (t_stop - t_start) / 0.1 + 1


def test_extending_start_sends_extend_timeout_until_the_block_ends(tmp_path):
    path = str(tmp_path / "notify.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    try:
        n = Notifier(address=path)
        with n.extending_start(every_s=0.05, extend_s=2.5):
            t_end = time.monotonic() + 30.0          # repeats: wait for 3 (load only slows them)
            while n.sent < 3 and time.monotonic() < t_end:
                time.sleep(0.01)
        after = n.sent
        time.sleep(0.2)
        assert n.sent == after                              # the thread stopped with the block
        msgs = _recv_all(srv, time.monotonic() + 0.5)
    finally:
        srv.close()
    texts = [m for _, m in msgs]
    assert set(texts) == {"EXTEND_TIMEOUT_USEC=2500000"}
    assert len(texts) == after >= 3                        # at once, then again until the block ended
    with Notifier(environ={}).extending_start():            # no $NOTIFY_SOCKET: nothing, no thread
        pass


def test_service_asks_for_more_start_time_while_it_warms_up(tmp_path):
    """A real `flightsw run` with the JIT warm-up on: EXTEND_TIMEOUT_USEC before READY=1 (a
    cold-cache first boot may take longer than systemd's TimeoutStartSec), none after it."""
    cfg = yaml.safe_load((ROOT / "config" / "test-empty.yaml").read_text())
    cfg["scheduler"]["warm_up"] = True
    with _notified_service(tmp_path, cfg, "--duration", "0.5") as (proc, srv):
        msgs = _recv_all(srv, time.monotonic() + 120, stop_on="STOPPING=1")
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    texts = [m for _, m in msgs]
    ready = next(i for i, m in enumerate(texts) if m.startswith("READY=1"))
    assert texts[0] == "EXTEND_TIMEOUT_USEC=30000000"
    assert all(not m.startswith("EXTEND_TIMEOUT_USEC") for m in texts[ready:])
