"""`groundsim bench identify [--json]`: wall and CPU time of `groundsim identify` on

* a 4000 s, 20 Hz, 4-wheel wheel log (velocity mode, EPOS4 emulator physics
  ``ground.drives.epos4.physics.simulate_log``, 1 ms physics, paper-like noise; Coulomb
  friction on wheel 2 and a speed filter on wheel 3, undeclared): target ≤ 2 s;
* a 4000 s, 10 Hz spacecraft log (the ground truth model, journal case 1 with Coulomb friction
  of 2e-4 N·m on wheel 2, 1e-6 rad/s rate noise): target ≤ 1 s.

Each figure is the median of 3 runs after one warm-up run (JIT compilation, caches); the logs
are generated once, before timing. Timing on a shared machine is noisy: the CPU time of the
process (``cpu_s``) is reported beside the wall time.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

J_RW, K_T, TAU_V = 8.1e-5, 0.0525, 0.05


def _wheel_log(path: Path) -> None:
    from ground.drives.epos4.physics import WheelTruth, simulate_log
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 4000.0, 0.05)
    base = WheelTruth(inertia_kg_m2=J_RW, torque_constant_Nm_per_A=K_T,
                      velocity_loop_time_constant_s=TAU_V)
    effects = {2: [{"name": "coulomb_friction", "parameters": {"torque_Nm": 1e-3}}],
               3: [{"name": "speed_filter", "parameters": {"time_constant_s": 0.03}}]}
    cols = {"time_s": t}
    for i in range(1, 5):
        ph = 0.7 * i
        bias = 100.0 if i in (1, 4) else -100.0
        c = (bias + 60 * np.sin(2 * np.pi * t / 150 + ph) + 15 * np.sin(2 * np.pi * t / 17 + ph)
             + 4 * np.sign(np.sin(2 * np.pi * t / 6.1 + ph)))
        truth = WheelTruth.from_effects(base, effects.get(i, []))
        v, cur = simulate_log(truth, "velocity", t, c, dt_s=1e-3, seed=i, initial_speed_rad_s=c[0])
        cols[f"rw{i}_cmd_velocity_rad_s"] = c
        cols[f"rw{i}_velocity_rad_s"] = v + rng.normal(0, 0.01, t.size)
        cols[f"rw{i}_current_A"] = cur + rng.normal(0, 0.005, t.size)
    names = list(cols)
    np.savetxt(path, np.column_stack([cols[k] for k in names]), delimiter=",",
               header=",".join(names), comments="", fmt="%.10g")


def _wheel_model(path: Path) -> None:
    path.write_text(yaml.safe_dump({"wheel": {
        "command_mode": "velocity", "inertia_kg_m2": J_RW, "torque_constant_Nm_per_A": K_T,
        "velocity_loop_time_constant_s": TAU_V, "effects": []}}, sort_keys=False))


def _spacecraft_log(path: Path, model: Path) -> None:
    from ground.effects import TruthEffectConfig
    from ground.identify.logs import spacecraft_model_from_satellite, spacecraft_table_from_timeseries
    from ground.mil import run_mil
    from ground.scenario import load_scenario, with_effects
    sc = load_scenario("journal-case1")
    sc = dataclasses.replace(sc, file=dataclasses.replace(sc.file, duration_s=4000.0))
    eff = (TruthEffectConfig("coulomb_friction", 2, {"torque_Nm": 2e-4}),)
    r = run_mil(with_effects(sc, eff), quiet=True)
    names, data = spacecraft_table_from_timeseries(r.ts, sc.file.orbit.elements())
    rng = np.random.default_rng(1)
    n = sc.n_wheels
    data[:, 1:4] += rng.normal(0.0, 1e-6, (data.shape[0], 3))
    data[:, 7:7 + n] += rng.normal(0.0, 0.01, (data.shape[0], n))
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.12g")
    model.write_text(yaml.safe_dump(spacecraft_model_from_satellite(sc.satellite), sort_keys=False))


def _time(log, model, repeats=3):
    from ground.identify.cli import identify
    identify(log, model, None)                       # warm-up
    wall, cpu, r = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        r = identify(log, model, None)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu), r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="groundsim bench identify", description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print only the JSON object")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        if not a.json:
            print("generating the logs (not timed) ...", file=sys.stderr)
        _wheel_log(d / "wheel.csv")
        _wheel_model(d / "wheel.yaml")
        _spacecraft_log(d / "sc.csv", d / "sc.yaml")
        ww, wc, wr = _time(d / "wheel.csv", d / "wheel.yaml")
        sw, scpu, sr = _time(d / "sc.csv", d / "sc.yaml")
    out = {"bench": "identify", "repeats": 3, "statistic": "median",
           "wheel_log_s": round(ww, 3), "wheel_log_cpu_s": round(wc, 3), "wheel_log_target_s": 2.0,
           "wheel_log": {"duration_s": 4000.0, "rate_hz": 20, "wheels": 4,
                         "effects": [(e["name"], e["wheel"]) for e in wr["effects"]]},
           "spacecraft_log_s": round(sw, 3), "spacecraft_log_cpu_s": round(scpu, 3),
           "spacecraft_log_target_s": 1.0,
           "spacecraft_log": {"duration_s": 4000.0, "rate_hz": 10,
                              "effects": [(e["name"], e["wheel"]) for e in sr["effects"]]}}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
