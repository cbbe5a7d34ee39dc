"""`groundsim bench identify [--json]`: wall and CPU time of `groundsim identify` on

* a 4000 s, 20 Hz, 4-wheel wheel log (velocity mode, EPOS4 emulator physics
  ``ground.drives.epos4.physics.simulate_log``, 1 ms physics, paper-like noise; Coulomb
  friction on wheel 2 and a speed filter on wheel 3, undeclared): target ≤ 2 s;
* a 4000 s, 10 Hz spacecraft log (the ground truth model, journal case 1 with Coulomb friction
  of 2e-4 N·m on wheel 2, 1e-6 rad/s rate noise): target ≤ 1 s;

and how the cost grows with the log's length: the same wheel log (same commands, effects and
noise) 1 h and 24 h long (72 000 and 1 728 000 rows, 12 and 291 MB of CSV), each identified by
a real ``groundsim identify`` subprocess: wall time (``wheel_log_1h_s``, ``wheel_log_24h_s``,
target ≤ 30 s, start-up included) and the child's peak resident memory (``peak_rss_1h_mb``,
``peak_rss_24h_mb``, target ≤ 2 × ``file_24h_mb``). The peak is the kernel's high-water mark
of the child's own memory (``VmHWM``, read by the child as it exits): ``getrusage`` of the
children would carry the parent's peak across fork and exec.

The long logs are made with the same 1 ms physics, in blocks of one hour: each block is
simulated from 20 s before its start (the command's own history; the velocity loop and the
speed filter forget their start in well under a second) on a time axis of its own, so that
the physics' step count per row stays exact (on one axis running to 86 400 s, the rounding
of the row times makes ``simulate_log`` give about half the rows from 8192 s on 51 steps of
1 ms instead of 50, which shows as a structured residual on clean wheels), and written as it
is made (the bench holds one block). About 12 s, once, into a temporary folder, before any timing.

Each figure is the median of 3 runs (``--repeats``; the in-process runs after one warm-up
run: JIT compilation, caches); the logs are generated once, before timing. Timing on a
shared machine is noisy: the CPU time of the process (``cpu_s``) is reported beside the
wall time.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

J_RW, K_T, TAU_V = 8.1e-5, 0.0525, 0.05


# the bench's wheel logs: undeclared effects per wheel
WHEEL_EFFECTS = {2: [{"name": "coulomb_friction", "parameters": {"torque_Nm": 1e-3}}],
                 3: [{"name": "speed_filter", "parameters": {"time_constant_s": 0.03}}]}


def _command(t: np.ndarray, i: int) -> np.ndarray:
    """Wheel i's velocity command (rad/s) at the times t: a bias and slow manoeuvres."""
    ph = 0.7 * i
    bias = 100.0 if i in (1, 4) else -100.0
    return (bias + 60 * np.sin(2 * np.pi * t / 150 + ph) + 15 * np.sin(2 * np.pi * t / 17 + ph)
            + 4 * np.sign(np.sin(2 * np.pi * t / 6.1 + ph)))


def _wheel_log(path: Path) -> None:
    from ground.drives.epos4.physics import WheelTruth, simulate_log
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 4000.0, 0.05)
    base = WheelTruth(inertia_kg_m2=J_RW, torque_constant_Nm_per_A=K_T,
                      velocity_loop_time_constant_s=TAU_V)
    cols = {"time_s": t}
    for i in range(1, 5):
        c = _command(t, i)
        truth = WheelTruth.from_effects(base, WHEEL_EFFECTS.get(i, []))
        v, cur = simulate_log(truth, "velocity", t, c, dt_s=1e-3, seed=i, initial_speed_rad_s=c[0])
        cols[f"rw{i}_cmd_velocity_rad_s"] = c
        cols[f"rw{i}_velocity_rad_s"] = v + rng.normal(0, 0.01, t.size)
        cols[f"rw{i}_current_A"] = cur + rng.normal(0, 0.005, t.size)
    names = list(cols)
    np.savetxt(path, np.column_stack([cols[k] for k in names]), delimiter=",",
               header=",".join(names), comments="", fmt="%.10g")


LONG_BLOCK_S = 3600.0          # the long logs are simulated an hour at a time ...
LONG_WARMUP_S = 20.0           # ... each from this long before its block
LONG_RATE_HZ = 20
ROOT = Path(__file__).resolve().parents[2]


def _long_wheel_log(path: Path, duration_s: float, seed: int = 0) -> None:
    """The bench's wheel log (commands, effects, noise of :func:`_wheel_log`), ``duration_s``
    long, made and written an hour at a time (see the module docstring)."""
    from ground.drives.epos4.physics import WheelTruth, simulate_log
    base = WheelTruth(inertia_kg_m2=J_RW, torque_constant_Nm_per_A=K_T,
                      velocity_loop_time_constant_s=TAU_V)
    truths = {i: WheelTruth.from_effects(base, WHEEL_EFFECTS.get(i, [])) for i in range(1, 5)}
    n_rows = int(round(duration_s * LONG_RATE_HZ))
    n_block, n_warm = int(round(LONG_BLOCK_S * LONG_RATE_HZ)), int(round(LONG_WARMUP_S * LONG_RATE_HZ))
    names = ["time_s"] + [f"rw{i}_{q}" for i in range(1, 5)
                          for q in ("cmd_velocity_rad_s", "velocity_rad_s", "current_A")]
    with open(path, "w") as f:
        f.write(",".join(names) + "\n")
        for b, k0 in enumerate(range(0, n_rows, n_block)):
            k1 = min(k0 + n_block, n_rows)
            rng = np.random.default_rng([seed, b])
            k = np.arange(k0 - n_warm, k1)
            t = k / LONG_RATE_HZ                        # the log's time axis
            t_block = (k - k[0]) / LONG_RATE_HZ         # the physics' own, from 0
            out = np.empty((k1 - k0, len(names)))
            out[:, 0] = t[n_warm:]
            for i in range(1, 5):
                c = _command(t, i)
                v, cur = simulate_log(truths[i], "velocity", t_block, c, dt_s=1e-3,
                                      seed=int(rng.integers(2**31)), initial_speed_rad_s=c[0])
                out[:, 3 * i - 2] = c[n_warm:]
                out[:, 3 * i - 1] = v[n_warm:] + rng.normal(0, 0.01, k1 - k0)
                out[:, 3 * i] = cur[n_warm:] + rng.normal(0, 0.005, k1 - k0)
            np.savetxt(f, out, delimiter=",", fmt="%.10g")


# the child: `groundsim identify ...`, its own peak memory (VmHWM) printed as it exits
_CHILD = """import atexit, sys
def _hwm():
    for line in open('/proc/self/status'):
        if line.startswith('VmHWM:'):
            return int(line.split()[1]) * 1024
atexit.register(lambda: print('peak_rss_bytes', _hwm(), file=sys.stderr))
from ground.cli import main
sys.exit(main(['identify'] + sys.argv[1:]))
"""


def identify_subprocess(log: Path, model: Path, out: Path, root: Path = ROOT) -> tuple[float, int, dict]:
    """One ``groundsim identify LOG --model MODEL --out OUT`` in a child process of the
    project at ``root``: (wall time in s, the child's peak resident memory in bytes, its
    identification.json)."""
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", _CHILD, str(log), "--model", str(model), "--out",
                        str(out)], cwd=root, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"groundsim identify {log} failed ({r.returncode}): {r.stderr[-2000:]}")
    peak = int(r.stderr.rsplit("peak_rss_bytes", 1)[1].split()[0])
    return wall, peak, json.loads((out / "identification.json").read_text())


def _time_long(log: Path, model: Path, out: Path, repeats: int) -> dict:
    walls, peaks, res = [], [], None
    for k in range(repeats):
        w, pk, res = identify_subprocess(log, model, out / f"run{k}")
        walls.append(w)
        peaks.append(pk)
    return {"s": statistics.median(walls), "peak_rss_mb": statistics.median(peaks) / 2**20,
            "file_mb": log.stat().st_size / 2**20,
            "effects": [(e["name"], e["wheel"]) for e in res["effects"]],
            "unexplained": len(res["unexplained"])}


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


def _time(log, model, repeats):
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
    ap.add_argument("--repeats", type=int, default=3,
                    help="runs per figure, the median reported (default: %(default)s)")
    a = ap.parse_args(argv)
    if a.repeats < 1:
        ap.error("--repeats: at least 1")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        if not a.json:
            print("generating the logs (not timed) ...", file=sys.stderr)
        _wheel_log(d / "wheel.csv")
        _wheel_model(d / "wheel.yaml")
        _spacecraft_log(d / "sc.csv", d / "sc.yaml")
        _long_wheel_log(d / "wheel_1h.csv", 3600.0)
        _long_wheel_log(d / "wheel_24h.csv", 86400.0)
        ww, wc, wr = _time(d / "wheel.csv", d / "wheel.yaml", a.repeats)
        sw, scpu, sr = _time(d / "sc.csv", d / "sc.yaml", a.repeats)
        if not a.json:
            print("the long logs, in child processes ...", file=sys.stderr)
        h1 = _time_long(d / "wheel_1h.csv", d / "wheel.yaml", d / "out_1h", a.repeats)
        h24 = _time_long(d / "wheel_24h.csv", d / "wheel.yaml", d / "out_24h", a.repeats)
    out = {"bench": "identify", "repeats": a.repeats, "statistic": "median",
           "wheel_log_s": round(ww, 3), "wheel_log_cpu_s": round(wc, 3), "wheel_log_target_s": 2.0,
           "wheel_log": {"duration_s": 4000.0, "rate_hz": 20, "wheels": 4,
                         "effects": [(e["name"], e["wheel"]) for e in wr["effects"]]},
           "spacecraft_log_s": round(sw, 3), "spacecraft_log_cpu_s": round(scpu, 3),
           "spacecraft_log_target_s": 1.0,
           "spacecraft_log": {"duration_s": 4000.0, "rate_hz": 10,
                              "effects": [(e["name"], e["wheel"]) for e in sr["effects"]]},
           "wheel_log_1h_s": round(h1["s"], 3), "peak_rss_1h_mb": round(h1["peak_rss_mb"], 1),
           "file_1h_mb": round(h1["file_mb"], 1),
           "wheel_log_24h_s": round(h24["s"], 3), "wheel_log_24h_target_s": 30.0,
           "peak_rss_24h_mb": round(h24["peak_rss_mb"], 1), "file_24h_mb": round(h24["file_mb"], 1),
           "peak_rss_24h_over_file": round(h24["peak_rss_mb"] / h24["file_mb"], 3),
           "peak_rss_24h_target_over_file": 2.0,
           "long_logs": {"rate_hz": LONG_RATE_HZ, "wheels": 4, "measured": "groundsim identify "
                         "in a child process: wall time with start-up, the child's VmHWM",
                         "effects_1h": h1["effects"], "effects_24h": h24["effects"],
                         "unexplained_1h": h1["unexplained"], "unexplained_24h": h24["unexplained"]}}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
