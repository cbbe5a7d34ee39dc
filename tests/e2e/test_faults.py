"""End-to-end faults and data loss of the real service.

``flightsw run`` runs as a subprocess on the wall clock with the link on (loopback) and the
builtin EPOS4 emulator; grounds are separate processes (SIGKILLed for real), the fuzzer sends
real datagrams at the service's socket. Every run is bounded (a few seconds of wall time).
"""
from __future__ import annotations

import csv
import hashlib
import hmac
import os
import random
import signal
import socket
import struct
import time
from hashlib import sha256
from pathlib import Path

import psutil
import pytest

from flightsw.link import wire
from flightsw.link.auth import load_key_file
from ground.link_client import FlightLink

from .conftest import udp_drops_by_socket, wait_for

CONTROL_PERIOD_S = 0.1          # default config: base 0.05 s, control divisor 2
STALE_AFTER_PERIODS = 3.0       # link.stale_after_periods default
RECOVER_AFTER = 3               # link.recover_after_packets default
EPS_S = 2e-3                    # float / scheduling slack on tick-time comparisons


def read_csv(path: Path) -> tuple[list[str], list[list[float]]]:
    with open(path, newline="") as f:
        r = csv.reader(f)
        head = next(r)
        rows = [[float(x) for x in row] for row in r if row]
    return head, rows


def log_files(d: Path, stem: str) -> list[Path]:
    return sorted(d.glob(f"{stem}-*.csv"))


def column(head, rows, name):
    i = head.index(name)
    return [r[i] for r in rows]


# ------------------------------------------------------------------------------------------
# 1. ground killed mid-run -> safe mode in time; a new ground -> recovery
# ------------------------------------------------------------------------------------------

def test_ground_killed_safe_mode_and_recovery(flight_config, service, ground, tmp_path):
    g1 = ground(10.0)                        # sending before the service is up: no start-up staleness
    g1.wait_sent(1)
    svc = service(flight_config())
    n0 = len(g1.sent())
    g1.wait_sent(n0 + 20)                    # ~2 s of estimates at 10 Hz into the running service
    assert not svc.events_named("safe_mode_entered")
    t_kill = g1.sigkill()
    sent1 = g1.sent()
    last1 = sent1[-1]

    entered = wait_for(lambda: svc.events_named("safe_mode_entered"), 5.0, what="safe_mode_entered")
    time.sleep(0.3)
    g2 = ground(10.0)
    left = wait_for(lambda: svc.events_named("safe_mode_left"), 5.0, what="safe_mode_left")
    g2.wait_sent(len(g2.sent()) + 5)         # a little nominal running after recovery
    assert svc.terminate() == 0
    sent2 = g2.sent()

    # --- staleness: exactly one entry, within stale_after + one control period of the tick
    # that took the killed ground's last packet (found independently in the flight log)
    assert len(svc.events_named("safe_mode_entered")) == 1
    assert len(svc.events_named("safe_mode_left")) == 1
    e = entered[0]
    assert e["reason"] == "stale_estimate"
    (tlm_file,) = log_files(tmp_path / "logs", "telemetry")
    head, rows = read_csv(tlm_file)
    t_col, seq_col = column(head, rows, "time_s"), column(head, rows, "estimate_seq")
    safe_col = column(head, rows, "safe_mode")
    seqs1 = {p["seq"] for p in sent1}
    g2_first = sent2[0]["seq"]
    assert g2_first > last1["seq"] + 1000        # start-time sequence numbers: not a replay
    old = [i for i, s in enumerate(seq_col) if 0 < s < g2_first]
    last_old_seq = max(int(seq_col[i]) for i in old)
    # the killed ground may have sent one packet it did not get to report
    assert last_old_seq in (last1["seq"], last1["seq"] + 1)
    assert last_old_seq - 1 in seqs1 or last_old_seq in seqs1
    t_taken = min(t_col[i] for i in old if int(seq_col[i]) == last_old_seq)
    stale_after = STALE_AFTER_PERIODS * CONTROL_PERIOD_S
    # in tick times (the schedule's, not when a loaded machine ran them): entry once the estimate
    # is older than stale_after, at the first control tick that ran past it (no logged tick
    # between the limit and the entry); how many wall seconds after the kill that is, is the load's
    assert e["t_s"] - t_taken > stale_after - EPS_S
    ticks_between = [t for t in t_col if t_taken + stale_after + EPS_S < t < e["t_s"] - EPS_S]
    assert not ticks_between, ticks_between
    assert e["t_s"] > last1["t_mono"] and e["t_s"] > t_kill

    # the flight log agrees: nominal before entry, safe from entry until recovery, nominal after
    lv = left[0]
    for t, s in zip(t_col, safe_col):
        if t < e["t_s"] - EPS_S:
            assert s == 0.0, f"safe mode before the entry at t={t}"
        elif e["t_s"] - EPS_S <= t < lv["t_s"] - EPS_S:
            assert s == 1.0, f"not in safe mode at t={t} between entry and recovery"
        elif t > lv["t_s"] + EPS_S:
            assert s == 0.0, f"still in safe mode at t={t} after recovery"

    # --- recovery: after recover_after_packets valid packets of the new ground
    assert lv["valid_packets"] >= RECOVER_AFTER
    n_sent_before_left = sum(1 for p in sent2 if p["t_mono"] < lv["t_s"])
    assert n_sent_before_left >= RECOVER_AFTER
    # how soon after the third packet the service left safe mode is the load's (when the tick
    # that takes it runs); that it leaves at the tick the count reaches recover_after_packets is
    # checked on simulated time in tests/tasks/link/test_staleness.py
    # the new ground saw the safe flag go up in telemetry and come down again
    flags = [c["safe"] for c in g2.telemetry_changes()]
    assert flags[:2] == [1, 0], flags
    fin = svc.final_summary()
    assert fin["link"]["rejected_total"] == 0          # the new ground was never taken for a replay
    assert fin["safe_entries"] == 1


# ------------------------------------------------------------------------------------------
# 2. no data lost: SIGTERM loses nothing, SIGKILL at most the last second, a restart writes
#    new files and leaves the old ones as they were
# ------------------------------------------------------------------------------------------

BASE_PERIOD_S = 0.05
CONTROL_DIVISOR = 2
FLUSH_PERIOD_S = 0.5          # logging.flush_period_s of the conftest config (the default)


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def read_csv_tolerant(path: Path) -> tuple[list[str], list[list[float]], int]:
    """Rows of a CSV whose writer may have been SIGKILLed: only a final partial line is dropped.
    Returns (header, rows, number of dropped trailing lines: 0 or 1)."""
    lines = path.read_text().split("\n")
    head = lines[0].split(",")
    body = [ln for ln in lines[1:] if ln != ""]
    rows, dropped = [], 0
    for k, ln in enumerate(body):
        parts = ln.split(",")
        try:
            if len(parts) != len(head):
                raise ValueError(ln)
            rows.append([float(x) for x in parts])
        except ValueError:
            assert k == len(body) - 1, f"{path.name}: malformed line {k + 2} that is not the last"
            dropped = 1
    return head, rows, dropped


def assert_contiguous_records(head, rows, name):
    rec = column(head, rows, "record")
    assert rec == [float(k) for k in range(len(rec))], f"{name}: record numbers not 0..n-1 without gaps"
    t = column(head, rows, "time_s")
    period = BASE_PERIOD_S * CONTROL_DIVISOR
    for a, b in zip(t, t[1:]):
        assert abs((b - a) - period) < 1e-6, f"{name}: control rows {a} -> {b} not one period apart"


def assert_wheel_rows_contiguous(head, rows, name):
    t = column(head, rows, "time_s")
    assert len(t) > 10
    for a, b in zip(t, t[1:]):
        assert abs((b - a) - BASE_PERIOD_S) < 1e-6, f"{name}: wheel rows {a} -> {b} not one tick apart"


def test_no_data_lost_sigterm_sigkill_restart(flight_config, service, ground, tmp_path):
    logs = tmp_path / "logs"
    cfg = flight_config()
    g = ground(10.0)
    g.wait_sent(1)

    # (a) SIGTERM: nothing lost
    svc = service(cfg, tag="run1")
    time.sleep(3.0)
    assert svc.terminate() == 0
    fin = svc.final_summary()
    ticks = fin["ticks"]          # (missed ticks depend on the machine's load: not asserted)
    (tlm1,) = log_files(logs, "telemetry")
    (whl1,) = log_files(logs, "wheels")
    head, rows = read_csv(tlm1)
    assert_contiguous_records(head, rows, tlm1.name)
    # control group: divisor 2, offset 0 -> runs at ticks 0, 2, 4, ... of `ticks` ticks
    assert len(rows) == (ticks + CONTROL_DIVISOR - 1) // CONTROL_DIVISOR
    assert ticks >= 2.5 / BASE_PERIOD_S
    whead, wrows = read_csv(whl1)
    assert_wheel_rows_contiguous(whead, wrows, whl1.name)
    # the wheel task runs every tick and logs the previous step's row (the first tick has none)
    assert len(wrows) in (ticks - 1, ticks)
    before = {p: sha(p) for p in (tlm1, whl1)}

    # (b) a restarted service, SIGKILLed: rows present cover all but at most the last second
    svc2 = service(cfg, tag="run2")
    t_ready = svc2.ready_at
    time.sleep(3.5)
    svc2.proc.send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    svc2.proc.wait()
    svc2.kill()

    # (c) the restart wrote new files and left the old ones as they were
    assert {p: sha(p) for p in (tlm1, whl1)} == before
    tlm_all, whl_all = log_files(logs, "telemetry"), log_files(logs, "wheels")
    assert len(tlm_all) == 2 and len(whl_all) == 2
    (tlm2,) = [p for p in tlm_all if p != tlm1]
    (whl2,) = [p for p in whl_all if p != whl1]
    assert str(svc2.pid) in tlm2.name and str(svc2.pid) in whl2.name

    head2, rows2, dropped = read_csv_tolerant(tlm2)
    assert rows2, "SIGKILL after 3.5 s: not one flushed row"
    assert_contiguous_records(head2, rows2, tlm2.name)
    t2 = column(head2, rows2, "time_s")
    assert t2[0] >= t_ready - 5.0          # this run's clock (CLOCK_MONOTONIC, shared with us)
    lost_s = t_kill - t2[-1]
    # flushed every FLUSH_PERIOD_S by housekeeping that runs after a tick (so up to one base
    # tick late); the newest flushed row may be up to one control period older than the flush
    bound = FLUSH_PERIOD_S + BASE_PERIOD_S + BASE_PERIOD_S * CONTROL_DIVISOR + 0.02
    assert 0.0 < lost_s <= bound, f"SIGKILL lost {lost_s:.3f} s of rows (bound {bound:.3f} s)"
    assert lost_s <= 1.0, f"SIGKILL lost {lost_s:.3f} s of rows: more than the last second"
    whead2, wrows2, _ = read_csv_tolerant(whl2)
    assert_wheel_rows_contiguous(whead2, wrows2, whl2.name)
    assert t_kill - column(whead2, wrows2, "time_s")[-1] <= bound + BASE_PERIOD_S
    print(f"SIGKILL: last telemetry row {lost_s:.3f} s before the kill (bound {bound:.3f} s); "
          f"SIGTERM run: {ticks} ticks, {len(rows)} control rows, {len(wrows)} wheel rows")


# ------------------------------------------------------------------------------------------
# 3. fuzzing at the running service's socket
# ------------------------------------------------------------------------------------------

FUZZ_BASE_PERIOD_S = 0.05          # 20 Hz, control group every tick (link_in at 20 Hz)
BAD_PER_TICK = 50                  # bad datagrams per 50 ms; link_in drains at most 64 per poll
RSS_GROWTH_BOUND_B = 4 << 20       # service RSS after vs before the flood



class Fuzzer:
    """Bad datagrams of predictable rejection reason (seeded), plus a good stream."""

    KINDS = ("random", "random200", "truncated", "oversize", "forged_mac", "wrong_key_mac",
             "bad_version", "bad_type", "unknown_key", "replay", "old", "stale", "non_finite",
             "out_of_range", "other_ground", "ahead")
    # sent from the ground's own address (the flight is locked onto it; from anywhere else an
    # authenticated, valid packet is "other_ground" before its sequence is looked at)
    FROM_GROUND = ("replay", "old", "ahead")
    REASON = {"random": "wrong_size", "random200": "bad_magic", "truncated": "wrong_size",
              "oversize": "wrong_size", "forged_mac": "bad_mac", "wrong_key_mac": "bad_mac",
              "bad_version": "bad_version", "bad_type": "bad_type", "unknown_key": "unknown_key",
              "replay": "replay", "old": "old", "stale": "stale", "non_finite": "non_finite",
              "out_of_range": "out_of_range", "other_ground": "other_ground", "ahead": "ahead"}

    def __init__(self, gl: FlightLink, seed: int = 5):
        self.gl = gl
        self.rng = random.Random(seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.other_secret = os.urandom(32)
        self.low_seq = gl.seq - 10**9          # far behind the good stream: "old" if it got that far
        self.recent: list[bytes] = []          # the good stream's last packets (for replays)
        self.sent_by_kind = {k: 0 for k in self.KINDS}
        self.good = 0
        self.k_good = 0

    def est(self, **kw) -> wire.Estimate:
        d = dict(t_sim_s=self.k_good * FUZZ_BASE_PERIOD_S, omega_BN_B=(0.01, -0.02, 0.0),
                 sigma_BN=(0.1, 0.0, -0.1), sigma_RN=(0.0, 0.0, 0.0), omega_RN_R=(0.0, 0.0, 0.0),
                 domega_RN_R=(0.0, 0.0, 0.0), mode=0, flags=0)
        d.update(kw)
        return wire.Estimate(**d)

    def send_good(self) -> None:
        seq = self.gl.seq
        self.gl.seq += 1
        data = self.gl.encode(self.est(), seq)
        self.gl.send_raw(data)
        self.recent.append(data)
        del self.recent[:-8]
        self.good += 1
        self.k_good += 1

    def signed(self, est: wire.Estimate, *, ts: float | None = None, key_id: int | None = None) -> bytes:
        self.low_seq += 1
        return self.gl.encode(est, self.low_seq, timestamp_s=ts, key_id=key_id)

    def make(self, kind: str) -> bytes:
        r = self.rng
        if kind == "random":
            n = r.choice([0, 1, 4, 31, 32, 199, 201, 528]) if r.random() < 0.3 else r.randrange(0, 1400)
            if n == wire.ESTIMATE_SIZE:
                n += 1
            return r.randbytes(n)
        if kind == "random200":
            b = bytearray(r.randbytes(wire.ESTIMATE_SIZE))
            if struct.unpack_from("<I", b, 0)[0] == wire.MAGIC:
                b[0] ^= 0xFF
            return bytes(b)
        if kind == "truncated":
            return self.signed(self.est())[:r.randrange(0, wire.ESTIMATE_SIZE)]
        if kind == "oversize":
            return self.signed(self.est()) + r.randbytes(r.randrange(1, 400))
        if kind == "forged_mac":
            b = bytearray(self.gl.encode(self.est(), self.gl.seq + 10**6))   # a seq the ground never used
            i = r.randrange(0, wire.ESTIMATE_SIZE)
            if i < 8:                       # keep magic / version / type (else another reason)
                i = wire.ESTIMATE_SIZE - 1 - i
            if 8 <= i < 12:                 # keep the key id
                i += 8
            b[i] ^= 1 << r.randrange(8)
            return bytes(b)
        if kind == "wrong_key_mac":
            return self.gl.encode(self.est(), self.gl.seq + 10**6, secret=self.other_secret)
        if kind == "bad_version":
            b = bytearray(self.signed(self.est()))
            struct.pack_into("<H", b, 4, r.choice([v for v in (0, 1, 2, 3, 0xFFFF) if v != wire.VERSION]))
            return bytes(b)
        if kind == "bad_type":
            b = bytearray(self.signed(self.est()))
            struct.pack_into("<H", b, 6, r.choice([0, wire.TYPE_TELEMETRY, 7, 0xFFFF]))
            return bytes(b)
        if kind == "unknown_key":
            return self.signed(self.est(), key_id=r.choice([0, 2, 99, 0xFFFFFFFF]))
        if kind == "replay":
            return self.recent[-1 - r.randrange(len(self.recent))]      # already sent and accepted
        if kind == "old":
            return self.signed(self.est())                              # fresh time, seq 1e9 behind
        if kind == "other_ground":
            return self.signed(self.est())        # valid, our key, from another socket (a second ground)
        if kind == "ahead":                       # 1000 s of microseconds ahead of any clock
            return self.gl.encode(self.est(), int((time.time() + 1000.0) * 1e6) + self.rng.randrange(10**6))
        if kind == "stale":
            return self.signed(self.est(), ts=time.time() - r.choice([5.0, 60.0, 1e6]))
        if kind == "non_finite":
            v = r.choice([float("nan"), float("inf"), -float("inf")])
            field = r.choice(["omega_BN_B", "sigma_BN", "omega_RN_R", "t_sim_s"])
            return self.signed(self.est(**{field: v if field == "t_sim_s" else (0.0, v, 0.0)}))
        if kind == "out_of_range":
            field = r.choice(["omega_BN_B", "sigma_BN", "domega_RN_R", "t_sim_s", "mode"])
            val = {"omega_BN_B": (0.0, 0.0, 10 * wire.OMEGA_MAX_RAD_S), "sigma_BN": (1.5, 0.0, 0.0),
                   "domega_RN_R": (2 * wire.DOMEGA_MAX_RAD_S2, 0.0, 0.0), "t_sim_s": -1.0,
                   "mode": wire.MODE_MAX + 1}[field]
            return self.signed(self.est(**{field: val}))
        raise ValueError(kind)

    def send_bad(self, kind: str, addr) -> None:
        (self.gl.sock if kind in self.FROM_GROUND else self.sock).sendto(self.make(kind), addr)
        self.sent_by_kind[kind] += 1


def _run_fuzz(n_bad, flight_config, service, key_file, ports, tmp_path):
    # staleness after 1 s, not 0.15 s: this test counts rejections; whether this process (the good
    # stream's sender) is descheduled for 150 ms depends on the machine's load (staleness
    # timing is checked in test_ground_killed_safe_mode_and_recovery, floods in test_flood.py)
    cfg = flight_config(control_divisor=1, base_period_s=FUZZ_BASE_PERIOD_S, link={"stale_after_periods": 20})
    addr = ("127.0.0.1", ports["flight"])
    gl = FlightLink("127.0.0.1", ports["flight"], key_file, bind_port=ports["ground"])
    fz = Fuzzer(gl)
    # the good stream starts before the service (no start-up staleness) from a helper thread,
    # then the main loop takes it over (one thread: good and bad packets in one order)
    import threading
    stop = threading.Event()

    def pre():
        while not stop.is_set():
            fz.send_good()
            stop.wait(FUZZ_BASE_PERIOD_S)
    th = threading.Thread(target=pre, daemon=True)
    th.start()
    try:
        svc = service(cfg, tag="fuzz")
    finally:
        stop.set()
        th.join()
    good_before_ready = fz.good             # some of these reached no socket (not bound yet)
    fz.recent.clear()                       # so replays only repeat packets the service did take
    proc = psutil.Process(svc.pid)
    drops0 = udp_drops_by_socket(ports["flight"])

    def flood(n):
        k = 0
        t_next = time.monotonic()
        while k < n:
            fz.send_good()
            for _ in range(min(BAD_PER_TICK, n - k)):
                fz.send_bad(fz.rng.choice(Fuzzer.KINDS), addr)
                k += 1
            t_next += FUZZ_BASE_PERIOD_S
            time.sleep(max(0.0, t_next - time.monotonic()))

    warm = min(2000, n_bad // 5)
    flood(warm)                              # every kernel path compiled, buffers at size
    rss0 = proc.memory_info().rss
    flood(n_bad - warm)
    for _ in range(10):                      # the backlog drains; a few good packets after
        fz.send_good()
        time.sleep(FUZZ_BASE_PERIOD_S)
    rss1 = proc.memory_info().rss
    drops1 = udp_drops_by_socket(ports["flight"])
    drops = {k: drops1.get(k, 0) - drops0.get(k, 0) for k in drops1}
    assert svc.terminate() == 0
    gl.close()
    fz.sock.close()
    fin = svc.final_summary()
    link = fin["link"]

    expected = {name: 0 for name in wire.REASON_NAMES if name != "accepted"}
    for kind, n in fz.sent_by_kind.items():
        expected[Fuzzer.REASON[kind]] += n
    got = {k: link[k] for k in expected}
    # the ground's own queue (good packets and the kinds forged from the ground's address)
    # never overflows; every bad datagram is rejected for its reason or, on a loaded machine
    # where link_in ran late, dropped by the kernel in the catch-all queue: counted either way,
    # never accepted
    assert drops.get("connected", 0) == 0, drops
    assert all(got[k] <= expected[k] for k in expected), (got, expected)
    assert link["rejected_total"] + drops.get("catch_all", 0) == n_bad == sum(fz.sent_by_kind.values())
    if drops.get("catch_all", 0) == 0:
        assert got == expected
    # every good packet sent after READY=1 taken (those sent while the service started may
    # have found no socket yet)
    assert fz.good - good_before_ready <= link["accepted"] <= fz.good
    # the good stream kept the service out of safe mode
    assert fin["safe_entries"] == 0
    assert not svc.events_named("safe_mode_entered")
    # (the loop's rate and missed ticks depend on the machine's load: reported, not asserted;
    # the benchmarks measure timing)
    iv = fin["counters"]["tick: interval"]
    # the second ground was reported
    assert svc.events_named("other_ground_rejected")
    # no memory growth
    assert rss1 - rss0 <= RSS_GROWTH_BOUND_B, f"RSS grew {rss1 - rss0} B over {n_bad - warm} bad packets"
    print(f"fuzz: {n_bad} bad + {fz.good} good packets; by reason {got}; ticks {fin['ticks']} missed "
          f"{fin['missed_ticks']}; tick interval mean {iv['mean_us']:.1f} us max {iv['max_us']:.0f} us; "
          f"RSS {rss0 / 2**20:.2f} -> {rss1 / 2**20:.2f} MiB ({rss1 - rss0:+d} B); kernel drops {drops}")


def test_fuzz_socket_quick(flight_config, service, key_file, ports, tmp_path):
    _run_fuzz(6000, flight_config, service, key_file, ports, tmp_path)


@pytest.mark.slow
def test_fuzz_socket_1e5(flight_config, service, key_file, ports, tmp_path):
    _run_fuzz(100_000, flight_config, service, key_file, ports, tmp_path)
