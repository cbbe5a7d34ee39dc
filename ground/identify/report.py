"""Outputs of `groundsim identify`: identification.json, model.yaml, plots, report.md.

Everything is computed first and written last (by :func:`write_outputs`) so a failure leaves
nothing half-written in the output folder.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


def _f(x):
    x = float(x)
    return x if math.isfinite(x) else None


def effect_record(step, problem) -> dict:
    t, v = step.term, step.fit.values[-1]
    cov = step.fit.cov[-1]
    sd = [(_f(math.sqrt(c)) if c is not None and np.isfinite(c) and c >= 0 else None)
          for c in np.diag(cov)]
    extra = {}
    if t.effect == "constant_torque":
        params = {"torque_Nm": [float(x) for x in v]}
        unc = {"torque_Nm": sd}
    elif t.effect == "axis_misalignment":
        from ground.identify.spacecraft import _perp_basis
        s0 = problem.G[:, t.wheel - 1] / np.linalg.norm(problem.G[:, t.wheel - 1])
        e1, e2 = _perp_basis(s0)
        s1 = s0 + v[0] * e1 + v[1] * e2
        s1 = s1 / np.linalg.norm(s1)
        params = {"spin_axis_B": [float(x) for x in s1]}
        tilt = math.degrees(math.atan(math.hypot(float(v[0]), float(v[1]))))
        sdp = [x if x is not None else float("nan") for x in sd]
        unc = {"spin_axis_B": [_f(math.hypot(sdp[0] * a, sdp[1] * b)) for a, b in zip(e1, e2)]}
        extra = {"tilt_deg": tilt, "nominal_spin_axis_B": [float(x) for x in s0]}
    elif t.effect == "inertia_error":
        from ground.identify.spacecraft import sym_from_vector
        params = {"delta_J_kg_m2": sym_from_vector(v)}
        unc = {"delta_J_kg_m2": sym_from_vector([x if x is not None else float("nan") for x in sd])}
        unc["delta_J_kg_m2"] = [[_f(x) for x in row] for row in unc["delta_J_kg_m2"]]
        note = getattr(problem, "inertia_scale_note", None)
        extra = note(v, cov) if note else {}
        if extra.get("scale_removed") is not None:
            params = {"delta_J_kg_m2": extra.pop("scale_removed")}
    elif t.effect == "wheel_imbalance":
        U = math.hypot(float(v[0]), float(v[1]))
        ph = math.atan2(float(v[1]), float(v[0]))
        c = np.asarray(cov, float)
        if U > 0 and np.all(np.isfinite(c)):
            g = np.array([v[0], v[1]]) / U                  # ∂U/∂v
            h = np.array([-v[1], v[0]]) / U ** 2            # ∂φ/∂v
            uU, uph = _f(math.sqrt(max(g @ c @ g, 0))), _f(math.sqrt(max(h @ c @ h, 0)))
        else:
            uU = uph = None
        params = {"static_kg_m": 0.0, "dynamic_kg_m2": U, "phase_rad": ph}
        unc = {"static_kg_m": None, "dynamic_kg_m2": uU, "phase_rad": uph}
        extra = {"static_note": (
            "body rates give the torque turning with the rotor in the plane ⊥ the spin axis: "
            "the dynamic imbalance plus the static one (m·r) times the wheel's axial offset "
            "from the centre of mass; they cannot be separated, nor m·r found without the "
            "lever arm, so dynamic_kg_m2 is the equivalent dynamic imbalance and static_kg_m "
            "is 0"),
            "phase_reference": "phase_rad is relative to the rotor angle integrated from the "
                               "log's first sample, about â, b̂ = ŝ × â (â = ŝ × e_k, e_k the "
                               "body axis least aligned with ŝ)"}
    else:
        params = {t.names[0]: float(v[0])}
        unc = {t.names[0]: sd[0]}
    if getattr(t, "loop_integral", False):
        extra["velocity_loop"] = ("integral: the drive's velocity loop holds the speed response "
                                  "and supplies this effect's torque, which shows in the current")
    return {"name": t.effect, "wheel": t.wheel, "parameters": params, "uncertainty": unc,
            **extra,
            "evidence": {"delta_bic": float(step.delta_bic),
                         "wald_z": _f(step.z) if math.isfinite(step.z) else None,
                         "weighted_residual_explained": float(step.gain),
                         "note": "held parameter (non-smooth): set by a lattice scan"
                         if not t.smooth else ""}}


PLOT_POINTS = 50_000      # points of a residual plot (a pixel scatter): a longer series is thinned


def thinned(*series):
    """Every k-th row of each series, k the smallest that leaves at most PLOT_POINTS (a pixel
    scatter of a day's log looks the same; drawing and holding 1.7e6 points did not)."""
    k = max(1, -(-len(series[0]) // PLOT_POINTS))
    return tuple(np.ascontiguousarray(np.asarray(s)[::k]) for s in series)   # (a copy when k > 1)


def plot_effect(path: Path, title: str, t, before, after, xlabel, x, ylabel) -> None:
    from ground.report import plotting as gp
    plt = gp.pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(t, before, ",", alpha=0.5, label="before")
    ax[0].plot(t, after, ",", alpha=0.5, label="after")
    ax[0].set_xlabel(gp.T_LABEL)
    ax[0].set_ylabel(ylabel)
    ax[0].legend(markerscale=20)
    ax[1].plot(x, before, ",", alpha=0.5, label="before")
    ax[1].plot(x, after, ",", alpha=0.5, label="after")
    ax[1].set_xlabel(xlabel)
    ax[1].set_ylabel(ylabel)
    fig.suptitle(title)
    gp.save(fig, path)


def markdown(result: dict, plots: list[str]) -> str:
    lines = [f"# Identification ({result['level']} level)", "",
             f"Log: `{result['log']}`  Model: `{result['model']}`", ""]
    if not result["effects"]:
        lines += ["**Nothing significant is missing**: no candidate effect lowers BIC enough "
                  "(see `identification.json`, `candidates_last_round`).", ""]
    else:
        lines += ["| effect | wheel | parameters | 1σ | ΔBIC |", "|---|---|---|---|---|"]
        for e in result["effects"]:
            lines.append(f"| {e['name']} | {e['wheel'] if e['wheel'] is not None else '—'} | "
                         f"{json.dumps(e['parameters'])} | {json.dumps(e['uncertainty'])} | "
                         f"{e['evidence']['delta_bic']:.0f} |")
        lines.append("")
    lines += ["## RMS error before and after", "", "| channel | before | after |", "|---|---|---|"]
    for k, v in result["error_before"]["overall"].items():
        lines.append(f"| {k} | {v:.4g} | {result['error_after']['overall'][k]:.4g} |")
    lines += ["", f"Stop: {result['stop_reason']}", ""]
    if result.get("health"):
        lines += ["## Health θ (jointly estimated)", "",
                  ", ".join(f"{h:.4f}" for h in result["health"]), ""]
    for p in plots:
        lines.append(f"![{p}]({p})")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, result: dict, model_yaml: str, plot_jobs: list) -> None:
    out.mkdir(parents=True, exist_ok=True)
    names = []
    for name, args in plot_jobs:
        plot_effect(out / name, *args)
        names.append(name)
    (out / "identification.json").write_text(json.dumps(result, indent=2))
    (out / "model.yaml").write_text(model_yaml)
    (out / "report.md").write_text(markdown(result, names))
