"""`groundsim bench attitude [--out DIR] [--seconds S] [--cycle-seconds C] [--json]`: what the
on-board attitude determination costs the flight computer.

1. ``flightsw bench cycle``'s rig (flightsw/bench/cycle.py): the flight chain's time per cycle
   without and with the attitude task, measured in alternating slices of one run (medians side
   by side), and the allocations per cycle of the chain with it.
2. ``flightsw-profile`` (flightsw/profile.py) against the SIL service during a real-time
   HIL-a run of ``S`` seconds, once with ``--estimator mekf`` (the ground estimates) and once
   with ``--estimator flight`` (the service runs the attitude task), beside the seed's table 2
   (its controller node: 3.86 +- 0.20 ms on the Jetson Nano).

Writes ``attitude_cost.json`` and ``attitude_cost.md`` in ``--out`` and prints the JSON
object (``--json``) or the table.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _fv(v, nd=3) -> str:
    return "—" if v is None else f"{v:.{nd}f}"


def markdown(res: dict) -> str:
    from ground.seed_report import SEED_TABLE2
    c = res["cycle"]
    w = c.get("with_attitude") or {}
    L = ["# The on-board attitude task's cost", "",
         "## flightsw bench cycle (the flight chain, link in to link out)", "",
         "| chain | median µs | p99 µs | max µs | cycles | attitude task median µs | allocations / cycle "
         "(without the CAN I/O) |",
         "|---|---|---|---|---|---|---|",
         f"| ground estimates (ESTIMATE) | {_fv(c['median_us'], 1)} | {_fv(c['p99_us'], 1)} | {_fv(c['max_us'], 1)} | "
         f"{c['cycles']} | — | {c.get('allocations_per_cycle_without_can_io', '—')} |"]
    if w:
        L.append(f"| on board (SENSORS, attitude task) | {_fv(w['median_us'], 1)} | {_fv(w['p99_us'], 1)} | "
                 f"{_fv(w['max_us'], 1)} | {w['cycles']} | {_fv(w['per_task_median_us'].get('attitude'), 1)} | "
                 f"{w.get('allocations_per_cycle_without_can_io', '—')} |")
        L += ["", "Allocations with the CAN I/O (python-can's virtual bus copies every frame per receiver): "
              f"{c.get('allocations_per_cycle', '—')} and {w.get('allocations_per_cycle', '—')} per cycle.",
              "", f"Difference of the medians: {c['attitude_cost_median_us']:.1f} µs per control cycle "
              "(the attitude task, link_in's SENSORS copy, link_out's ATTITUDE report)."]
    s = SEED_TABLE2["controller_execution_time_ms"]
    L += ["", "## flightsw-profile during a real-time HIL-a run, beside the seed's table 2", "",
          "| run | controller mean / max / std (ms) | attitude task mean / max / std (ms) | "
          "control group mean / max / std (ms) | flightsw CPU % of one core (mean) |", "|---|---|---|---|---|"]
    for name in ("mekf", "flight"):
        p = res["profile"].get(name) or {}
        ctl = p.get("controller_execution_time_ms")
        att = p.get("attitude_execution_time_ms")
        grp = p.get("control_group_execution_time_ms")
        cpu = (p.get("flightsw_process_cpu_percent_of_one_core") or {}).get("mean")

        def t3(d):
            return "—" if not d else f"{d['mean']:.4f} / {d['max']:.4f} / {d['std']:.4f}"
        if p.get("status") not in ("ok", "service_exited"):
            L.append(f"| --estimator {name} | not measured: {p.get('reason') or p.get('status')} | | | |")
            continue
        L.append(f"| --estimator {name} | {t3(ctl)} | {t3(att)} | {t3(grp)} | {_fv(cpu, 1)} |")
    L.append(f"| seed (Jetson Nano, ControllerNode) | {s['mean']} / {s['max']} / {s['std']} | (on the ground) | | |")
    L += ["", "This machine is not a Jetson Nano and its cores are shared with the ground simulator; the "
          "seed's 3.86 ms is its whole ROS 2 controller node, ours the controller task alone (and the "
          "control rate group, all its tasks).", ""]
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="groundsim bench attitude")
    ap.add_argument("--out", default="runs/attitude-cost")
    ap.add_argument("--seconds", type=float, default=60.0, help="real-time HIL-a run profiled, per estimator")
    ap.add_argument("--cycle-seconds", type=float, default=10.0, help="flightsw bench cycle, per chain")
    ap.add_argument("--no-profile", action="store_true", help="only the bench cycle part")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from flightsw.bench import cycle
    from flightsw.bench.alloc import allocations_per_cycle
    res = {"cycle": cycle.run(args.cycle_seconds, on_board=True), "profile": {}}
    al = "flightsw.bench.cycle:alloc_factory"
    c, w = res["cycle"], res["cycle"]["with_attitude"]
    c.update(allocations_per_cycle(al, n1=500, n2=1500, warm=100))
    c["allocations_per_cycle_without_can_io"] = allocations_per_cycle(
        al + "_flight_code", n1=500, n2=1500, warm=100)["allocations_per_cycle"]
    w["allocations_per_cycle"] = allocations_per_cycle(al + "_on_board", n1=500, n2=1500,
                                                       warm=100)["allocations_per_cycle"]
    w["allocations_per_cycle_without_can_io"] = allocations_per_cycle(
        al + "_flight_code_on_board", n1=500, n2=1500, warm=100)["allocations_per_cycle"]
    if not args.no_profile:
        from ground.scenario import load_scenario
        from ground.seed_report import profile_service
        sc = load_scenario("paper-hil")
        for est in ("mekf", "flight"):
            (out / est).mkdir(parents=True, exist_ok=True)
            res["profile"][est] = profile_service(sc, out / est, args.seconds, quiet=True, estimator=est)
    (out / "attitude_cost.json").write_text(json.dumps(res, indent=2, default=str) + "\n")
    md = markdown(res)
    (out / "attitude_cost.md").write_text(md)
    print(json.dumps(res, default=str) if args.json else md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
