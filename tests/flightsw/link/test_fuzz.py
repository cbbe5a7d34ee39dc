"""Fuzzing the flight socket: random bytes, truncations, bit flips, forged MACs, replays and
reordering, sent over real UDP. Everything bad is rejected and counted, nothing raises, the
good packets are accepted exactly once, and memory does not grow over 1e5 bad packets."""
from __future__ import annotations

import os
import random
import time

import psutil
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from flightsw.link import wire
from linkkit import forge, make_pair

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


class Seq:
    def __init__(self):
        self.n = 10

    def next(self):
        self.n += 1
        return self.n


@pytest.fixture(scope="module")
def fz(tmp_path_factory):
    from flightsw.link.auth import write_key_file
    ring = write_key_file(tmp_path_factory.mktemp("k") / "key")
    p = make_pair(ring)
    p.seq = Seq()
    yield p
    p.ep.close()
    p.gl.close()


def _deliver(p, packets):
    before_total = int(p.ep.counts.sum())
    before_ok = int(p.ep.counts[0])
    for x in packets:
        p.send(x)
    c = p.settle(before_total + len(packets))
    assert int(p.ep.counts.sum()) == before_total + len(packets), c
    return int(p.ep.counts[0]) - before_ok


@FUZZ
@given(data=st.lists(st.binary(max_size=600), min_size=1, max_size=8))
def test_random_bytes_rejected(fz, data):
    assert _deliver(fz, data) == 0


@FUZZ
@given(cut=st.integers(0, wire.ESTIMATE_SIZE - 1))
def test_truncations_rejected(fz, cut):
    pkt = forge(fz.secret, seq=fz.seq.next())
    before = fz.ep.counters()["wrong_size"]
    assert _deliver(fz, [pkt[:cut]]) == 0
    assert fz.ep.counters()["wrong_size"] == before + 1


@FUZZ
@given(bit=st.integers(0, 8 * wire.ESTIMATE_SIZE - 1))
def test_bit_flips_rejected(fz, bit):
    pkt = bytearray(forge(fz.secret, seq=fz.seq.next()))
    pkt[bit // 8] ^= 1 << (bit % 8)
    assert _deliver(fz, [bytes(pkt)]) == 0


@FUZZ
@given(tag=st.binary(min_size=32, max_size=32), key=st.binary(min_size=16, max_size=64))
def test_forged_macs_rejected(fz, tag, key):
    pkt = forge(fz.secret, seq=fz.seq.next())
    before = fz.ep.counters()["bad_mac"]
    assert _deliver(fz, [pkt[:-32] + tag, forge(key, seq=fz.seq.next())]) == 0
    assert fz.ep.counters()["bad_mac"] == before + 2


@FUZZ
@given(perm=st.permutations(list(range(12))))
def test_reordering_accepted_once_and_replays_rejected(fz, perm):
    base = fz.seq.n + 1
    fz.seq.n += 12
    pkts = [forge(fz.secret, seq=base + i, t_sim=1.0 + i) for i in range(12)]
    assert _deliver(fz, [pkts[i] for i in perm]) == 12          # reordered within the window
    before = fz.ep.counters()["replay"]
    assert _deliver(fz, [pkts[i] for i in reversed(perm)]) == 0
    assert fz.ep.counters()["replay"] == before + 12


def test_no_memory_growth_over_1e5_bad_packets(fz):
    rnd = random.Random(5)
    bad = []
    for i in range(512):
        kind = i % 6
        good = forge(fz.secret, seq=10 ** 9 + i)
        if kind == 0:
            bad.append(os.urandom(rnd.randrange(0, 400)))
        elif kind == 1:
            bad.append(good[:rnd.randrange(0, wire.ESTIMATE_SIZE)])
        elif kind == 2:
            b = bytearray(good)
            j = rnd.randrange(0, 8 * len(b))
            b[j // 8] ^= 1 << (j % 8)
            bad.append(bytes(b))
        elif kind == 3:
            bad.append(good[:-32] + os.urandom(32))
        elif kind == 4:
            bad.append(forge(fz.secret, seq=10 ** 9 + i, omega=(float("nan"), 0, 0)))
        else:
            bad.append(forge(fz.secret, seq=10 ** 9 + i, ts=time.time() - 100))
    proc = psutil.Process()
    sock, addr = fz.gl.sock, fz.gl.flight_addr
    ep = fz.ep

    def blast(n):
        """Send n bad datagrams in bursts of 64 (fits the socket buffer), draining after each."""
        sent = 0
        start = int(ep.counts.sum())
        while sent < n:
            i = sent % 512
            burst = bad[i:i + 64]
            for x in burst:
                sock.sendto(x, addr)
            sent += len(burst)
            deadline = time.monotonic() + 2.0
            while int(ep.counts.sum()) < start + sent and time.monotonic() < deadline:
                ep.poll()
        return sent

    total0 = int(ep.counts.sum())
    ok0 = int(ep.counts[0])
    blast(10_000)                       # warm-up
    rss0 = proc.memory_info().rss
    total0 = int(ep.counts.sum())
    n = blast(100_000)
    fz.settle(total0 + n)
    rss1 = proc.memory_info().rss
    assert int(ep.counts[0]) == ok0                         # nothing accepted
    assert int(ep.counts.sum()) - total0 >= 0.999 * n       # (loopback may drop a handful)
    assert rss1 - rss0 < 2 * 1024 * 1024, (rss0, rss1)
    print(f"bad packets: {n}, counted {int(ep.counts.sum()) - total0}, rss growth {rss1 - rss0} B", ep.counters())
