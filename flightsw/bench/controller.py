"""`flightsw bench controller [--json] [--seconds S]`: the ICL step vs the numpy reference.

Both are timed side by side in one run on the same input sequence (one perf_counter_ns pair
around each step; the timer overhead, measured on an empty call, is reported, not removed).
Also times the fault-injection and command-conversion steps. Allocations per step come from
:mod:`flightsw.bench.alloc` (a child process with a malloc counter).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from flightsw.config import ControllerConfig, EffectConfig, FaultProfileConfig, FlightConfig
from flightsw.control.icl import ICLController, ICLParams
from flightsw.control.reference import ReferenceICLController
from flightsw.cli import HelpFormatter


def _make(n_wheels=4, full=False):
    if n_wheels == 6:
        G = np.array([[0.5] * 6, [0, 0.75, 0.75, 0, -0.75, -0.75],
                      [0.866, 0.433, -0.433, -0.866, -0.433, 0.433]])
        G = G / np.linalg.norm(G, axis=0)
        axes = tuple(tuple(float(v) for v in c) for c in G.T)
        cfg = ControllerConfig(spin_axes=axes, bias_speeds_rad_s=(0.0,) * 6)
    else:
        cfg = ControllerConfig()
    if full:
        cfg = ControllerConfig(**{**{f: getattr(cfg, f) for f in cfg.__dataclass_fields__},
                                  "integrator": "rk2", "null_space_gain": 0.1,
                                  "icl_mode": "truncate", "reset_period_s": 50.0,
                                  "effects": (EffectConfig("coulomb_friction", None, {"torque_Nm": 2e-4}),
                                              EffectConfig("gravity_gradient", None, {}),
                                              EffectConfig("inertial_torque", None,
                                                           {"torque_N_Nm": (3e-5, -2e-5, 1e-5)}))})
    return ICLParams.from_config(cfg)


def _inputs_table(n, rows=512):
    tab = np.zeros((rows, 6))
    k = np.arange(rows) * 0.05
    tab[:, 0] = 0.01 * np.sin(k)
    tab[:, 1] = 0.008 * np.cos(0.7 * k)
    tab[:, 2] = 0.004 * np.sin(1.3 * k)
    tab[:, 3] = 0.3 * np.sin(0.1 * k)
    tab[:, 4] = 0.2 * np.cos(0.1 * k)
    tab[:, 5] = 0.1
    return tab


def _stepper(ctl, n):
    """A zero-argument step over a precomputed input table (the loop itself allocates nothing)."""
    tab = _inputs_table(n)
    ctl.Omega_rad_s[:] = 100.0
    ctl.sigma_RN[0] = 0.1
    ctl.omega_RN_R[1] = 1.1e-3
    ctl.mean_motion = 1.1068e-3
    ctl.r_hat_B[2] = 1.0
    rows = tab.shape[0]
    w_rows = [tab[i, 0:3] for i in range(rows)]
    s_rows = [tab[i, 3:6] for i in range(rows)]
    nxt = list(range(1, rows)) + [0]
    om, sg = ctl.omega_BN_B, ctl.sigma_BN
    copyto = np.copyto

    class S:
        __slots__ = ("i", "t")

    s = S()
    s.i = 0
    s.t = 0.0

    def step():
        copyto(om, w_rows[s.i])
        copyto(sg, s_rows[s.i])
        s.i = nxt[s.i]
        s.t += 0.1
        ctl.step(s.t)
    return step


def factory_controller():
    return _stepper(ICLController(_make(4), 0.1), 4)


def factory_controller_full():
    return _stepper(ICLController(_make(6, full=True), 0.1), 6)


def factory_controller_forget_excite():
    """Issue 17's options on (forgetting memory, latched switch, residual-gated null-motion excitation), 4 wheels."""
    import dataclasses
    p = dataclasses.replace(_make(4), icl_forgetting_s=30.0, null_excitation_rad_s=20.0,
                            null_excitation_period_s=20.0, null_excitation_residual_ref_Nm=1e-6)
    return _stepper(ICLController(p, 0.1), 4)


def factory_controller_track():
    """Tracking a changing health (docs/health-tracking.md): the residual-tied memory and the normalised
    ICL gain on top of the options above, 4 wheels; lambda_bar low so the ICL term (the Cholesky
    solve) runs from the first steps."""
    import dataclasses
    p = dataclasses.replace(_make(4), icl_forgetting_s=30.0, null_excitation_rad_s=20.0, lambda_bar=1e-14,
                            null_excitation_period_s=20.0, null_excitation_residual_ref_Nm=1e-6,
                            icl_forgetting_min_s=5.0, icl_convergence_s=10.0)
    return _stepper(ICLController(p, 0.1), 4)


def factory_controller_track_rk2_6w():
    """As factory_controller_track, 6 wheels and the Heun integrator (two solves per step)."""
    import dataclasses
    p = dataclasses.replace(_make(6), icl_forgetting_s=30.0, null_excitation_rad_s=20.0, lambda_bar=1e-14,
                            null_excitation_period_s=20.0, null_excitation_residual_ref_Nm=1e-6,
                            icl_forgetting_min_s=5.0, icl_convergence_s=10.0, integrator="rk2")
    return _stepper(ICLController(p, 0.1), 6)


def _time(step, seconds, min_n=200):
    out = []
    t_end = time.perf_counter() + seconds
    pc = time.perf_counter_ns
    while time.perf_counter() < t_end or len(out) < min_n:
        a = pc()
        step()
        out.append(pc() - a)
    arr = np.array(out, dtype=np.float64) / 1e3
    return float(np.median(arr)), float(np.percentile(arr, 99)), len(arr)


def run(seconds: float = 2.0, alloc: bool = True) -> dict:
    p = _make(4)
    fast = _stepper(ICLController(p, 0.1), 4)
    ref = _stepper(ReferenceICLController(p, 0.1), 4)
    for _ in range(200):
        fast()
        ref()
    # interleave in chunks so both see the same machine state
    fm, fp, fr, rm, rp, rr = [], [], [], [], [], []
    chunks = 4
    for _ in range(chunks):
        m, q, n = _time(fast, seconds / (2 * chunks))
        fm.append(m); fp.append(q); fr.append(n)
        m, q, n = _time(ref, seconds / (2 * chunks))
        rm.append(m); rp.append(q); rr.append(n)
    res = {
        "median_us": round(float(np.median(fm)), 3),
        "p99_us": round(float(np.median(fp)), 3),
        "reference_median_us": round(float(np.median(rm)), 3),
        "reference_p99_us": round(float(np.median(rp)), 3),
        "speedup": round(float(np.median(rm) / np.median(fm)), 1),
        "steps_timed": int(sum(fr)), "reference_steps_timed": int(sum(rr)),
        "n_wheels": 4,
    }
    full = factory_controller_full()
    for _ in range(200):
        full()
    m, q, _ = _time(full, seconds / 4)
    res["full_6w_median_us"] = round(m, 3)
    res["full_6w_p99_us"] = round(q, 3)
    track = factory_controller_track()
    for _ in range(200):
        track()
    m, q, _ = _time(track, seconds / 4)
    res["track_median_us"] = round(m, 3)
    res["track_p99_us"] = round(q, 3)
    empty = _time(lambda: None, 0.1)
    res["timer_overhead_median_us"] = round(empty[0], 3)
    try:
        from flightsw.bench import factories
        for name, fac in (("fault_injection", factories.fault_injection_task),
                          ("command_conversion", factories.command_conversion_task)):
            st = fac()
            for _ in range(200):
                st()
            m, q, _ = _time(st, seconds / 4)
            res[f"{name}_median_us"] = round(m, 3)
            res[f"{name}_p99_us"] = round(q, 3)
    except ImportError as e:  # pragma: no cover
        res["tasks_error"] = str(e)
    if alloc:
        from flightsw.bench.alloc import allocations_per_cycle
        a = allocations_per_cycle("flightsw.bench.controller:factory_controller")
        res["allocations_per_step"] = a["allocations_per_cycle"]
        res["allocations_method"] = a["allocations_method"]
        b = allocations_per_cycle("flightsw.bench.controller:factory_controller_full")
        res["full_6w_allocations_per_step"] = b["allocations_per_cycle"]
        c = allocations_per_cycle("flightsw.bench.controller:factory_controller_track")
        res["track_allocations_per_step"] = c["allocations_per_cycle"]
        for name in ("fault_injection", "command_conversion"):
            c = allocations_per_cycle(f"flightsw.bench.factories:{name}_task")
            res[f"{name}_allocations_per_step"] = c["allocations_per_cycle"]
    return res


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="flightsw bench controller", formatter_class=HelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--seconds", type=float, default=2.0, help="how long the controller step is timed, s")
    ap.add_argument("--no-alloc", action="store_true", help="skip the allocation count")
    a = ap.parse_args(argv)
    res = run(a.seconds, alloc=not a.no_alloc)
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:<36} {v}")
    return 0
