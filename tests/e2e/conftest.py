"""Fixtures of the end-to-end fault tests: the real ``flightsw run`` as a subprocess on the wall
clock, the link on (loopback, a fresh key file), the builtin EPOS4 emulator on a private virtual
CAN channel, and ground processes that send estimates at the control rate.

Everything is real: UDP sockets on 127.0.0.1, subprocesses, files. Every process a fixture
starts is stopped (SIGKILL as a last resort) when the test ends.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import yaml

from flightsw.link.auth import write_key_file
from flightsw.netutil import free_udp_port  # noqa: F401 - the fixtures' and tests' port helper
from ground.sil import FlightProcess

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = REPO / "config" / "flightsw.yaml"


@pytest.fixture
def key_file(tmp_path) -> Path:
    path = tmp_path / "link.key"
    write_key_file(path, key_id=1)
    assert (path.stat().st_mode & 0o077) == 0
    return path


@pytest.fixture
def ports() -> dict:
    """Free loopback UDP ports: flight (estimates in), ground (telemetry in)."""
    return {"flight": free_udp_port(), "ground": free_udp_port()}


def write_flight_config(path: Path, key_file: Path, flight_port: int, ground_port: int, log_dir: Path,
                        *, base_period_s: float = 0.05, control_divisor: int = 2,
                        link: dict | None = None, channel: str | None = None) -> Path:
    """A WALL-clock flight config from the documented default (config/flightsw.yaml): link on,
    builtin emulator, no real-time privileges needed, logs under ``log_dir``."""
    d = yaml.safe_load(DEFAULT_CONFIG.read_text())
    sch = d["scheduler"]
    sch.update({"base_period_s": base_period_s, "clock": "wall", "cpu_affinity": [], "policy": "other",
                "mlockall": False})
    for g in sch["rate_groups"]:
        if g["name"] == "control":
            g["divisor"] = control_divisor
            g["budget_s"] = base_period_s * control_divisor / 2.0
        else:
            g["budget_s"] = base_period_s / 2.0
    lk = {"enabled": True, "bind_host": "127.0.0.1", "bind_port": flight_port,
          "ground_host": "127.0.0.1", "ground_port": ground_port, "key_file": str(key_file)}
    lk.update(link or {})
    d["link"] = lk
    d["telemetry"] = {"host": "127.0.0.1", "port": 0, "period_s": 1.0}
    d["logging"] = {"dir": str(log_dir), "level": "info", "flush_period_s": 0.5, "record_capacity": 256}
    d["can"] = {"interface": "rwhil-emulated", "channel": channel or f"rwhil-e2e-{os.getpid()}-{flight_port}",
                "options": {"truth": "builtin"}}
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


@pytest.fixture
def flight_config(tmp_path, key_file, ports):
    """``make(**overrides) -> Path``: write a flight config (see :func:`write_flight_config`)."""
    def make(name: str = "flightsw.yaml", **kw) -> Path:
        return write_flight_config(tmp_path / name, key_file, ports["flight"], ports["ground"],
                                   tmp_path / "logs", **kw)
    return make


class Service(FlightProcess):
    """The SIL runner's service subprocess (:class:`ground.sil.FlightProcess`: READY=1 awaited on
    our NOTIFY_SOCKET, the socket drained, stdout JSON lines in a file), with the tests' stricter
    stop: a service that ignores SIGTERM for ``timeout_s`` fails the test."""

    def __init__(self, config: Path, work: Path, tag: str = "flightsw", ready_timeout_s: float = 60.0):
        super().__init__(config, work, ready_timeout_s=ready_timeout_s, tag=tag, cwd=REPO)

    def terminate(self, timeout_s: float = 20.0) -> int:
        """SIGTERM and wait; returns the exit code (SIGKILL, and an error, after the timeout)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()
                raise AssertionError(f"flightsw did not stop within {timeout_s} s of SIGTERM")
        self._close()
        return self.proc.returncode

    def final_summary(self) -> dict:
        fin = [e for e in self.events_named("timing_summary") if e.get("final")]
        assert len(fin) == 1, f"expected one final timing_summary, got {len(fin)}"
        return fin[0]


@pytest.fixture
def service(tmp_path):
    """``start(config, tag=...) -> Service``; every service started is stopped at teardown."""
    started: list[Service] = []

    def start(config: Path, tag: str = "flightsw") -> Service:
        s = Service(config, tmp_path, tag=tag)
        started.append(s)
        return s
    yield start
    for s in started:
        s.kill()


# A ground station in its own process: estimates at a fixed rate to the flight port, telemetry
# received and counted; prints one JSON line per event to stdout (flushed):
#   {"ev": "sent", "seq": .., "t_wall": .., "t_mono": ..}   every packet
#   {"ev": "tlm", "safe": 0|1, "t_mono": ..}                on each change of the safe flag
GROUND_SCRIPT = textwrap.dedent("""
    import json, sys, time
    from ground.link_client import FlightLink
    host, port, key, bind_port, rate = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4]), float(sys.argv[5])
    gl = FlightLink(host, port, key, bind_port=bind_port)
    period = 1.0 / rate
    t0 = time.monotonic()
    k = 0
    safe = None
    while True:
        due = t0 + k * period
        while True:
            rem = due - time.monotonic()
            if rem <= 0:
                break
            t = gl.receive(rem)
            if t is not None:
                s = 1 if t.safe_mode else 0
                if s != safe:
                    safe = s
                    print(json.dumps({"ev": "tlm", "safe": s, "t_mono": time.monotonic()}), flush=True)
        seq = gl.send_estimate(k * period, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        print(json.dumps({"ev": "sent", "seq": seq, "t_wall": time.time(), "t_mono": time.monotonic()}),
              flush=True)
        k += 1
""")


class Ground:
    """A ground subprocess (GROUND_SCRIPT); its stdout lines are read by a thread."""

    def __init__(self, flight_port: int, ground_port: int, key: Path, rate_hz: float = 10.0):
        self.proc = subprocess.Popen([sys.executable, "-c", GROUND_SCRIPT, "127.0.0.1", str(flight_port),
                                      str(key), str(ground_port), str(rate_hz)],
                                     cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     stdin=subprocess.DEVNULL, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.lines: list[dict] = []
        self._lock = threading.Lock()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for raw in self.proc.stdout:
            try:
                ev = json.loads(raw)
            except json.JSONDecodeError:
                continue
            with self._lock:
                self.lines.append(ev)

    def sent(self) -> list[dict]:
        with self._lock:
            return [e for e in self.lines if e["ev"] == "sent"]

    def telemetry_changes(self) -> list[dict]:
        with self._lock:
            return [e for e in self.lines if e["ev"] == "tlm"]

    def wait_sent(self, n: int, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while len(self.sent()) < n:
            if self.proc.poll() is not None:
                raise RuntimeError(f"ground exited: {self.proc.stderr.read().decode(errors='replace')[-2000:]}")
            if time.monotonic() > deadline:
                raise AssertionError(f"ground sent {len(self.sent())} < {n} packets in {timeout_s} s")
            time.sleep(0.02)

    def sigkill(self) -> float:
        """SIGKILL; returns time.monotonic() right after the process is gone."""
        self.proc.kill()
        self.proc.wait()
        self._t.join(5.0)
        return time.monotonic()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._t.join(5.0)


@pytest.fixture
def ground(key_file, ports):
    """``start(rate_hz=10) -> Ground``; every ground started is killed at teardown."""
    started: list[Ground] = []

    def start(rate_hz: float = 10.0) -> Ground:
        g = Ground(ports["flight"], ports["ground"], key_file, rate_hz)
        started.append(g)
        return g
    yield start
    for g in started:
        g.stop()


def wait_for(pred, timeout_s: float, step_s: float = 0.05, what: str = "condition"):
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(step_s)


def udp_drops_by_socket(port: int) -> dict:
    """Kernel drops (receive buffer full) of each UDP socket bound to 127.0.0.1:port, keyed
    'connected' (the flight's per-ground socket) and 'catch_all' (everyone else's)."""
    want = f"0100007F:{port:04X}"
    out = {}
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        if f[1] == want:
            key = "catch_all" if f[2] == "00000000:0000" else "connected"
            out[key] = out.get(key, 0) + int(f[-1])
    if not out:
        raise AssertionError(f"no UDP socket on 127.0.0.1:{port}")
    return out
