"""Spacecraft-level test data: the ground truth model (ground.mil.run_mil on journal case 1,
shortened) with effects in ``truth_effects``, exported by
ground.identify.logs.spacecraft_table_from_timeseries, plus measurement noise."""
from __future__ import annotations

import dataclasses

import numpy as np
import yaml

from ground.effects import TruthEffectConfig
from ground.identify.logs import spacecraft_model_from_satellite, spacecraft_table_from_timeseries
from ground.mil import run_mil
from ground.scenario import load_scenario, with_effects

# rate noise of an attitude estimate (rad/s per 10 Hz sample) and wheel-speed noise (rad/s)
OMEGA_NOISE_RAD_S = 1e-6
SPEED_NOISE_RAD_S = 0.01
PHI_TRUTH = np.array([1.0, 1.0, 0.0, 1.0])     # journal case 1: wheel 3 failed


def scenario(duration_s: float = 1500.0):
    sc = load_scenario("journal-case1")
    return dataclasses.replace(sc, file=dataclasses.replace(sc.file, duration_s=duration_s))


def spacecraft_log(path, effects: list[dict], omega_noise=OMEGA_NOISE_RAD_S, seed=0,
                   duration_s: float = 1500.0):
    sc = scenario(duration_s)
    eff = tuple(TruthEffectConfig(e["name"], e.get("wheel"), dict(e.get("parameters", {})))
                for e in effects)
    r = run_mil(with_effects(sc, eff), quiet=True)
    names, data = spacecraft_table_from_timeseries(r.ts, sc.file.orbit.elements())
    rng = np.random.default_rng(seed)
    n = sc.n_wheels
    data[:, 1:4] += rng.normal(0.0, omega_noise, (data.shape[0], 3))
    data[:, 7:7 + n] += rng.normal(0.0, SPEED_NOISE_RAD_S, (data.shape[0], n))
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.12g")
    return sc


def spacecraft_model_yaml(path, effects=()):
    path.write_text(yaml.safe_dump(spacecraft_model_from_satellite(scenario().satellite, effects),
                                   sort_keys=False))
