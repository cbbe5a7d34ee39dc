"""`flightsw bench cycle --json [--seconds S]`: one full flight cycle, link in to link out.

The real tasks, built by the real topology from a SIL-like config (link on with a fresh
key, EPOS4 drives emulated on the virtual CAN bus, velocity commands, 4 wheels), run as one
cycle in the service's order::

    link_in -> controller -> fault_injection -> command_conversion -> flight_log
            -> wheels (SYNC + 4 RxPDO out, TxPDOs in) -> link_out

Timed per cycle with ``time.perf_counter``: that chain only. Not timed (test equipment):
the ground-side packet sender (one authenticated ESTIMATE per cycle on loopback, sent
before the cycle so link_in finds it), the emulator's step, the drain of the telemetry the
flight sends. Time advances 0.1 s per cycle on a manual lockstep clock, so every cycle is
a control cycle (the service runs the wheel group twice per control cycle; the extra wheel
tick is in ``wheels_cycle`` of ``flightsw bench wheels``).

Keys: median_us, p99_us, max_us, mean_us, cycles, per_task_median_us,
allocations_per_cycle (the timed chain; method in allocations_method),
allocations_per_cycle_without_can_io (the chain minus the wheel task), target_median_us;
``with_attitude`` (unless ``--no-attitude``): the same figures for the chain with the on-board
attitude task after link_in, the ground sending SENSORS (one per cycle: gyro every cycle,
magnetometer and sun sensor every fifth), measured in alternating half-second slices of the
same run, and ``attitude_cost_median_us`` (its median minus the default's).
"""
from __future__ import annotations

import argparse
import hmac
import json
import os
import socket
import tempfile
import time
from hashlib import sha256
from pathlib import Path

import numpy as np
from flightsw.cli import HelpFormatter

TASK_ORDER = ("link_in", "controller", "fault_injection", "command_conversion", "flight_log", "wheels",
              "link_out")


def rig_config(key_file, flight_port: int, ground_port: int, log_dir, on_board: bool = False,
               channel_suffix: str = ""):
    """The SIL-like flight config the rig runs (4 emulated drives, velocity commands, link on);
    ``on_board``: the attitude task after link_in (groundsim's ``--estimator flight``)."""
    from flightsw.config import FlightConfig, build
    from flightsw.configschema import to_dict
    d = to_dict(FlightConfig())
    d.pop("source")
    d["scheduler"].update({"base_period_s": 0.1, "clock": "lockstep", "policy": "other", "mlockall": False,
                           "cpu_affinity": [],
                           "rate_groups": [{"name": "control", "divisor": 1, "offset": 0, "budget_s": 0.05,
                                            "tasks": list(TASK_ORDER[:1]) + (["attitude"] if on_board else [])
                                            + list(TASK_ORDER[1:5])},
                                           {"name": "io", "divisor": 1, "offset": 0, "budget_s": 0.05,
                                            "tasks": list(TASK_ORDER[5:])}]})
    d["link"].update({"enabled": True, "bind_port": flight_port, "ground_port": ground_port,
                      "key_file": str(key_file), "max_age_s": 60.0})
    d["telemetry"]["port"] = 0
    d["logging"].update({"dir": str(log_dir), "record_capacity": 1 << 16})
    d["can"].update({"interface": "rwhil-emulated", "channel": f"rwhil-bench-{os.getpid()}{channel_suffix}",
                     "options": {"truth": "builtin", "transport": "virtual"}})
    return build(FlightConfig, d, "<bench cycle>")


class Rig:
    """The flight topology plus its test equipment (sender, emulator, telemetry sink)."""

    def __init__(self, on_board: bool = False):
        from flightsw.clock import LockstepClock
        from flightsw.link import wire
        from flightsw.link.auth import load_key_file, write_key_file
        from flightsw.netutil import free_udp_port
        from flightsw import topology

        self.tmp = Path(tempfile.mkdtemp(prefix="rwhil-bench-cycle-"))
        key = self.tmp / "link.key"
        write_key_file(key)
        flight_port, self.ground_port = free_udp_port(), free_udp_port()
        self.on_board = on_board
        cfg = rig_config(key, flight_port, self.ground_port, self.tmp / "logs", on_board,
                         "-attitude" if on_board else "")
        self.clock = LockstepClock.manual(0.0)
        self.topo = topology.build(cfg, self.clock, None)
        self.tasks = [self.topo.tasks[n] for n in TASK_ORDER]
        self.order = TASK_ORDER[:1] + (("attitude",) if on_board else ()) + TASK_ORDER[1:]
        self.t_attitude = self.topo.tasks.get("attitude")
        if on_board:                  # the ground's SENSORS: a turning spacecraft (test equipment)
            from flightsw.bench.factories import AttitudeFeed
            self.feed = AttitudeFeed()
            self.sbuf = bytearray(wire.SENSORS_SIZE)
        self.emulator = self.topo.tasks.get("emulator")
        (self.t_link_in, self.t_ctl, self.t_fi, self.t_cc, self.t_log, self.t_wheels,
         self.t_link_out) = self.tasks
        # ground side: sender (stdlib hmac, struct codec: independent of the flight's numba HMAC)
        ring = load_key_file(key)
        self.secret, self.key_id = ring.current.secret, ring.current.key_id
        self.wire = wire
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.bind(("127.0.0.1", self.ground_port))
        self.rx.setblocking(False)
        self.flight_addr = ("127.0.0.1", flight_port)
        self.buf = bytearray(wire.ESTIMATE_SIZE)
        self.sink = bytearray(wire.MAX_DATAGRAM)
        self.seq = time.time_ns() // 1000
        self.t = 0.0
        self.k = 0
        self.perf = time.perf_counter

    def send(self) -> None:
        """Untimed: one ESTIMATE for the next cycle; drain telemetry; step the emulator."""
        w = self.wire
        try:
            while True:
                self.rx.recv_into(self.sink)
        except BlockingIOError:
            pass
        if self.emulator is not None and self.k > 0:
            self.emulator.step(self.t)
        self.k += 1
        self.t = self.k * 0.1
        if self.on_board:
            s = self.feed.sample(self.k)
            s.flags = w.FLAG_LOCKSTEP
            self.seq += 1
            w.pack_sensors(self.sbuf, s, key_id=self.key_id, seq=self.seq, timestamp_s=time.time())
            body = bytes(self.sbuf[:w.SENSORS_SIZE - w.TAG_SIZE])
            self.tx.sendto(body + hmac.new(self.secret, body, sha256).digest(), self.flight_addr)
            self.clock.advance_to(self.t)
            return
        a = 0.01 * np.sin(0.001 * self.k)
        est = w.Estimate(self.t, (1e-3, 2e-3 * a, -1e-3), (a, 0.02, -0.01), (0.0, 0.0, 0.0),
                         (0.0, 1.1e-3, 0.0), (0.0, 0.0, 0.0), 1, w.FLAG_LOCKSTEP)
        self.seq += 1
        w.pack_estimate(self.buf, est, key_id=self.key_id, seq=self.seq, timestamp_s=time.time())
        body = bytes(self.buf[:w.ESTIMATE_SIZE - w.TAG_SIZE])
        self.tx.sendto(body + hmac.new(self.secret, body, sha256).digest(), self.flight_addr)
        self.clock.advance_to(self.t)

    def cycle(self, can_io: bool = True) -> None:
        """Timed: the flight chain of one control cycle (``can_io=False``: without the wheel task)."""
        t = self.t
        self.t_link_in.step(t)
        if self.on_board:
            self.t_attitude.step(t)
        self.t_ctl.step(t)
        self.t_fi.step(t)
        self.t_cc.step(t)
        self.t_log.step(t)
        if can_io:
            self.t_wheels.step(t)
        self.t_link_out.step(t)

    def close(self) -> None:
        self.topo.ctx.close_all()
        self.tx.close()
        self.rx.close()
        import shutil
        shutil.rmtree(self.tmp, ignore_errors=True)


def _warm_rig(cycles: int = 50, on_board: bool = False) -> Rig:
    rig = Rig(on_board=on_board)
    for _ in range(cycles):       # bring the wheels to their bias speeds, compile everything
        rig.send()
        rig.cycle()
    return rig


def _warm_rig_on_board(cycles: int = 50) -> Rig:
    return _warm_rig(cycles, on_board=True)


def alloc_factory():
    rig = _warm_rig()
    return rig.cycle, rig.send


def alloc_factory_on_board():
    """The chain with the attitude task, the ground sending SENSORS (as alloc_factory)."""
    rig = _warm_rig_on_board()
    return rig.cycle, rig.send


def _without_can_io(rig: Rig):
    def counted():
        rig.cycle(can_io=False)

    def other():
        rig.send()
        rig.t_wheels.step(rig.t)
    return counted, other


def alloc_factory_flight_code():
    """The chain without the CAN I/O (the wheel task, incl. python-can's virtual bus, runs
    uncounted); the wheel task's own code is counted separately by ``flightsw bench wheels``
    (``allocations_per_cycle_own_code``) on a replay bus."""
    return _without_can_io(_warm_rig())


def alloc_factory_flight_code_on_board():
    """alloc_factory_flight_code for the chain with the attitude task."""
    return _without_can_io(_warm_rig_on_board())


def _stats(us: np.ndarray) -> dict:
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()), "mean_us": float(us.mean()), "cycles": int(us.size)}


def _per_task(rig: Rig, n: int) -> dict:
    """A separate pass for the per-task split (timing each task adds overhead)."""
    perf = time.perf_counter
    tasks = [rig.topo.tasks[name] for name in rig.order]
    per = {name: [] for name in rig.order}
    for _ in range(n):
        rig.send()
        t = rig.t
        for name, task in zip(rig.order, tasks):
            a = perf()
            task.step(t)
            per[name].append(perf() - a)
    return {k: float(np.median(v) * 1e6) for k, v in per.items()}


def run(seconds: float, on_board: bool = True) -> dict:
    """The chain's timing; with ``on_board`` also the chain with the attitude task (the ground
    sending SENSORS), the two measured in alternating half-second slices of the same run so
    that both see the same machine (``seconds`` of cycles each)."""
    rigs = {"ground": Rig()}
    try:
        if on_board:
            rigs["on_board"] = Rig(on_board=True)
        for rig in rigs.values():
            for _ in range(100):
                rig.send()
                rig.cycle()
        total = {k: [] for k in rigs}
        perf = time.perf_counter
        spent = {k: 0.0 for k in rigs}
        while min(spent.values()) < seconds:
            for k, rig in rigs.items():
                t_slice = perf() + min(0.5, seconds - spent[k] + 1e-3)
                t_in = perf()
                acc = total[k]
                while perf() < t_slice:
                    rig.send()
                    t0 = perf()
                    rig.cycle()
                    acc.append(perf() - t0)
                spent[k] += perf() - t_in
        per_task = {k: _per_task(rig, max(200, len(total[k]) // 5)) for k, rig in rigs.items()}
        counters = {k: (rig.topo.ctx.link.counters() if rig.topo.ctx.link is not None else {})
                    for k, rig in rigs.items()}
    finally:
        for rig in rigs.values():
            rig.close()
    us = np.array(total["ground"]) * 1e6
    c = counters["ground"]
    res = {**_stats(us),
           "per_task_median_us": per_task["ground"],
           "link_rejected": {k: v for k, v in c.items()
                             if v and k not in ("accepted", "tx_sent", "tx_errors", "rejected_total")},
           "link_accepted": c.get("accepted"), "target_median_us": 300.0}
    if on_board:
        ob = np.array(total["on_board"]) * 1e6
        co = counters["on_board"]
        res["with_attitude"] = {**_stats(ob), "per_task_median_us": per_task["on_board"],
                                "link_accepted": co.get("accepted"),
                                "link_rejected": {k: v for k, v in co.items()
                                                  if v and k not in ("accepted", "tx_sent", "tx_errors",
                                                                     "rejected_total")},
                                "note": "the same chain with the attitude task after link_in (the ground "
                                        "sends SENSORS instead of ESTIMATE; link_out also sends the "
                                        "ATTITUDE report), measured in alternating slices of this run"}
        res["attitude_cost_median_us"] = res["with_attitude"]["median_us"] - res["median_us"]
    return res


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="flightsw bench cycle", formatter_class=HelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object (default: also a summary)")
    ap.add_argument("--seconds", type=float, default=10.0, help="how long the cycle is timed, s")
    ap.add_argument("--no-alloc", action="store_true", help="skip the allocation count (a child process)")
    ap.add_argument("--no-attitude", action="store_true",
                    help="skip the chain with the on-board attitude task (measured beside the default)")
    args = ap.parse_args(argv)
    res = run(args.seconds, on_board=not args.no_attitude)
    if not args.no_alloc:
        from flightsw.bench.alloc import allocations_per_cycle
        res.update(allocations_per_cycle("flightsw.bench.cycle:alloc_factory", n1=500, n2=1500, warm=100))
        own = allocations_per_cycle("flightsw.bench.cycle:alloc_factory_flight_code", n1=500, n2=1500, warm=100)
        res["allocations_per_cycle_without_can_io"] = own["allocations_per_cycle"]
        if "with_attitude" in res:
            ob = allocations_per_cycle("flightsw.bench.cycle:alloc_factory_on_board", n1=500, n2=1500, warm=100)
            res["with_attitude"]["allocations_per_cycle"] = ob["allocations_per_cycle"]
            ob = allocations_per_cycle("flightsw.bench.cycle:alloc_factory_flight_code_on_board",
                                       n1=500, n2=1500, warm=100)
            res["with_attitude"]["allocations_per_cycle_without_can_io"] = ob["allocations_per_cycle"]
        res["allocations_note"] = ("allocations_per_cycle includes python-can's virtual bus, which copies every "
                                   "sent Message for each receiver; allocations_per_cycle_without_can_io is the "
                                   "rest of the chain; the wheel task's own code: flightsw bench wheels "
                                   "(allocations_per_cycle_own_code)")
    if args.json:
        print(json.dumps(res))
    else:
        print(json.dumps(res, indent=2))
    return 0
