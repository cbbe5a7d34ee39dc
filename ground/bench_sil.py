"""``groundsim bench sil [--json]``: the README's main job against its MIL twin, timed.

The main job is ``groundsim run`` (SIL, paper-hil, 4000 s, lockstep, MEKF, authenticated UDP
link, flight service subprocess, emulated CANopen drives). Here it runs ``--runs`` times
(default 3) through :func:`ground.sil.run_sil` with the same options, next to one MIL run of
the same scenario in the same invocation, so the ratios are measured side by side on the same
(shared, noisy) machine. With ``--emulator-process`` every round also runs the same job with
the drives in their own process (``groundsim run --emulator-process``).

Reported (JSON with ``--json``): ``sil_realtime_ratio_median``, ``sil_wall_s_median`` (the
closed loop's wall time, as ``realtime_ratio`` in metrics.json: the service's start-up and
the report are not in it), ``mil_realtime_ratio``, every run's figures, and the checks each
run must pass to count (flight exit code 0, no rejected packet on either side, contiguous
sequence numbers both ways); a run that fails a check makes the exit code 1.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path


def _one_sil(sc, out: Path, emulator_process: bool, duration_s) -> dict:
    from ground.sil import SilOptions, run_sil
    t0 = time.perf_counter()
    r = run_sil(sc, out, SilOptions(quiet=True, duration_s=duration_s, emulator_process=emulator_process))
    total = time.perf_counter() - t0
    seq_tx = r.est_seqs
    seq_rx = sorted(r.telemetry_seqs)
    flight_rejected = None
    for e in r.flight_events:
        if e.get("event") == "link_counters":
            flight_rejected = e.get("rejected_total")
    checks = {
        "flight_exit_code_0": r.flight_exit_code == 0,
        "ground_rejected_0": r.link_counters.get("rejected_total", 0) == 0,
        "flight_rejected_0": flight_rejected in (0, None),
        "estimate_seqs_contiguous": all(b - a == 1 for a, b in zip(seq_tx, seq_tx[1:])),
        "telemetry_seqs_contiguous": all(b - a == 1 for a, b in zip(seq_rx, seq_rx[1:])),
    }
    return {"realtime_ratio": round(r.realtime_ratio, 2), "loop_wall_s": round(r.wall_time_s, 3),
            "total_wall_s": round(total, 3), "simulated_s": float(r.ts.col("time_s")[-1]),
            "answer_latency_median_ms": round(1e3 * float(statistics.median(r.answer_latency_s)), 3),
            "checks": checks, "ok": all(checks.values())}


def main(argv=None) -> int:
    from flightsw.cli import HelpFormatter
    ap = argparse.ArgumentParser(prog="groundsim bench sil", description=__doc__.split("\n\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--runs", type=int, default=3, help="SIL runs (default 3; the median is reported)")
    ap.add_argument("--duration", type=float, default=None, help="shorten the scenario (default: its 4000 s)")
    ap.add_argument("--scenario", default="paper-hil", help="shipped scenario name or a path to a YAML file")
    ap.add_argument("--emulator-process", action="store_true",
                    help="also run each round with the drives in their own process")
    ap.add_argument("--out", default=None, help="keep the runs' folders here (default: a temporary folder)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.runs < 1:
        print("groundsim bench sil: --runs: must be >= 1", file=sys.stderr)
        return 2
    import dataclasses
    from flightsw.configschema import ConfigError
    from ground.mil import run_mil
    from ground.scenario import load_scenario
    try:
        sc = load_scenario(args.scenario)
    except ConfigError as e:
        print(f"groundsim bench sil: {e}", file=sys.stderr)
        return 2
    if args.duration is not None:
        sc = dataclasses.replace(sc, file=dataclasses.replace(sc.file, duration_s=min(args.duration, sc.file.duration_s)))
    tmp = None
    if args.out is None:
        tmp = tempfile.TemporaryDirectory(prefix="rwhil-bench-sil-")
        root = Path(tmp.name)
    else:
        root = Path(args.out)
        root.mkdir(parents=True, exist_ok=True)
    try:
        mil = run_mil(sc, quiet=True)
        runs, runs_ep = [], []
        for i in range(args.runs):
            runs.append(_one_sil(sc, root / f"sil-{i}", False, None))
            if not args.json:
                print(f"sil run {i + 1}/{args.runs}: {runs[-1]['realtime_ratio']}x", file=sys.stderr)
            if args.emulator_process:
                runs_ep.append(_one_sil(sc, root / f"sil-emulator-process-{i}", True, None))
                if not args.json:
                    print(f"sil --emulator-process run {i + 1}/{args.runs}: {runs_ep[-1]['realtime_ratio']}x",
                          file=sys.stderr)
    finally:
        if tmp is not None:
            tmp.cleanup()
    out = {
        "scenario": sc.file.name, "duration_s": sc.file.duration_s, "runs": args.runs,
        "sil_realtime_ratio_median": statistics.median(r["realtime_ratio"] for r in runs),
        "sil_wall_s_median": statistics.median(r["loop_wall_s"] for r in runs),
        "mil_realtime_ratio": round(mil.realtime_ratio, 1), "mil_wall_s": round(mil.wall_time_s, 3),
        "sil_runs": runs, "load_average": list(os.getloadavg()), "cpus": os.cpu_count(),
    }
    if runs_ep:
        out["sil_emulator_process_realtime_ratio_median"] = statistics.median(r["realtime_ratio"] for r in runs_ep)
        out["sil_emulator_process_wall_s_median"] = statistics.median(r["loop_wall_s"] for r in runs_ep)
        out["sil_emulator_process_runs"] = runs_ep
    ok = all(r["ok"] for r in runs + runs_ep)
    out["all_checks_passed"] = ok
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{out['scenario']} {out['duration_s']:g} s: SIL {out['sil_realtime_ratio_median']}x real time "
              f"(median of {args.runs}, {out['sil_wall_s_median']:.1f} s wall), MIL {out['mil_realtime_ratio']}x")
        if runs_ep:
            print(f"  drives in their own process: {out['sil_emulator_process_realtime_ratio_median']}x "
                  f"({out['sil_emulator_process_wall_s_median']:.1f} s wall)")
        if not ok:
            print("  a run failed a check: see the JSON (--json)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
