"""A wheel log from the EPOS4 emulator's physics, for ``groundsim identify``.

    python -m tools.emulator_wheel_log --truth ground/scenarios/emulator/ec60-faithful.yaml \
        --mode current --out runs/ec60-faithful-current.csv [--duration 400]

Each wheel of the truth file (nodes 1..4) is run in a closed speed loop around the paper's bias
speeds (see _closed_loop_log), sampled at 20 Hz as the wheel task logs it (the measurement of
the SYNC, then the command held until the next one).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np


def _reference(t: float, wheel: int) -> float:
    ph = 0.7 * wheel
    bias = 100.0 if wheel in (1, 4) else -100.0
    return bias + 60 * np.sin(2 * np.pi * t / 150 + ph) + 15 * np.sin(2 * np.pi * t / 17 + ph)


def _closed_loop_log(truth, t, wheel, mode, seed, dt_s):
    """A wheel run the way the flight software runs it: speed reference (bias plus slow
    manoeuvres); velocity mode sends it, current mode closes a speed loop on the reported
    speed with the seed's deadband offset, I = sign(e) 0.3 A + k e, plus a 0.05 A dither, so
    the commands sit on both sides of the deadband while the speed stays in the flight range."""
    from ground.drives.epos4.physics import WheelPhysics
    ph = WheelPhysics(truth, dt_s=dt_s, seed=seed, initial_speed_rad_s=_reference(0.0, wheel))
    k = truth.inertia_kg_m2 / (truth.torque_constant_Nm_per_A * 0.5)       # 0.5 s speed loop
    n = t.size
    cmd, vel, cur = np.zeros(n), np.zeros(n), np.zeros(n)
    for j in range(n):
        vel[j] = ph.measured_speed_rad_s
        cur[j] = ph.current_A
        ref = _reference(t[j], wheel)
        if mode == "velocity":
            c = ref
        else:
            e = ref - vel[j]
            c = 0.3 * np.sign(e) + k * e + 0.05 * np.sign(np.sin(2 * np.pi * t[j] / 3.1 + wheel))
        cmd[j] = c
        ph.set_command(mode, c)
        if j + 1 < n:
            ph.advance(t[j + 1] - t[j])
    return cmd, vel, cur


def main(argv=None) -> int:
    from flightsw.configschema import ConfigError
    from ground.drives.epos4.emulator import load_truth
    ap = argparse.ArgumentParser(prog="python -m tools.emulator_wheel_log")
    ap.add_argument("--truth", required=True, help="emulator truth YAML")
    ap.add_argument("--mode", default="current", choices=["current", "velocity"])
    ap.add_argument("--out", required=True)
    ap.add_argument("--duration", type=float, default=400.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    try:
        truths, speeds, cfg = load_truth(a.truth, [1, 2, 3, 4])
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t = np.arange(0.0, a.duration, 0.05)
    cols = {"time_s": t}
    for i in range(1, 5):
        c, v, cur = _closed_loop_log(truths[i], t, i, a.mode, a.seed + i, cfg.dt_s)
        name = "cmd_velocity_rad_s" if a.mode == "velocity" else "cmd_current_A"
        cols[f"rw{i}_{name}"] = c
        cols[f"rw{i}_velocity_rad_s"] = v
        cols[f"rw{i}_current_A"] = cur
    names = list(cols)
    np.savetxt(a.out, np.column_stack([cols[k] for k in names]), delimiter=",", header=",".join(names),
               comments="", fmt="%.10g")
    print(f"wrote {a.out}: {t.size} rows, 4 wheels, {a.mode} mode")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
