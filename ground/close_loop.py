"""`groundsim close-loop --scenario NAME|FILE --out DIR [--window-s 1] [--no-plots]`.

Closes the identification loop inside the system, in MIL:

1. *before*: run the scenario (:func:`ground.mil.run_mil`); DIR/before/ holds its report
   (:func:`ground.report.run.write_report`: metrics.json, timeseries.csv, summary.md, plots).
2. export the run's spacecraft-level log (DIR/before/spacecraft_log.csv,
   :func:`ground.identify.logs.spacecraft_log_from_timeseries`) and the model the controller
   had (the satellite file plus the controller's configured ``effects``,
   DIR/model_before.yaml); identify (spacecraft level, θ estimated jointly):
   DIR/identify/ (identification.json, model.yaml, report.md, plots).
3. *after*: add the found effects to the controller's model (``ControllerConfig.effects``:
   feed-forward plus the ICL regression; an ``axis_misalignment`` goes into the controller's
   G (``spin_axes``), an ``inertia_error`` into its J (``inertia_kg_m2``); a discovered term
   where the law has a place for it, ``discovered_inertial_torque`` as the controller's
   ``inertial_torque``, :data:`ground.identify.discovered_spacecraft.CONTROLLER_PLACE`) and run again:
   DIR/after/. The updated model file is
   DIR/model.yaml (= DIR/identify/model.yaml).
4. identify again on the after-run's log with the updated model (DIR/identify_after/): the
   identification error once the loop is closed (nothing should be left).
5. *truth model* (reference): the same scenario with the controller given the truth's own
   effects; the floor the closed loop can reach with this controller and metric window.

DIR/close_loop.json: ``effects`` (what was added), ``mean_error_healthy_pct_before/after``,
``mean_error_degraded_pct_before/after`` (ground.report.run definitions: window from λ crossing +
``metrics.settle_s`` to the end), the same over the last quarter of the run
(``..._steady_...``, where the law's own convergence transient has died out), the truth-model
run's figures, the identification RMS errors before/after and the final θ̂. DIR/report.md
says what changed and whether it mattered (an effect that moves the healthy-wheel error by
less than ``MATTERS_PCT`` percentage points "barely matters to θ̂").
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml

from flightsw.config import EffectConfig
from flightsw.configschema import ConfigError
from flightsw.effects import EFFECTS

MATTERS_PCT = 0.5          # percentage points of healthy-wheel error


# effects that change the controller's model itself (its G and J), not its effect list
MODEL_EFFECTS = tuple(n for n, e in EFFECTS.items() if e.controller_via is not None)
# effects no controller model takes (e.g. a wheel imbalance turns at the spin rate, 5–60 Hz, far
# above the control rate): they stay in the model file but not in the controller's effects
NOT_CONTROLLER_EFFECTS = tuple(n for n, e in EFFECTS.items()
                               if "controller" not in e.layers and e.controller_via is None)


def _controller_model(ctl, found) -> dict:
    """``with_controller`` changes for the found model effects: a misaligned wheel's axis goes
    into the controller's G (``spin_axes``), an inertia error into its J (``inertia_kg_m2``)."""
    axes = [list(map(float, a)) for a in ctl.spin_axes]
    J = np.array(ctl.inertia_kg_m2, dtype=float)
    changed = {}
    for e in found:
        name = e["name"] if isinstance(e, dict) else e.name
        wheel = e["wheel"] if isinstance(e, dict) else e.wheel
        par = e["parameters"] if isinstance(e, dict) else e.parameters
        if name == "axis_misalignment":
            a = np.array(par["spin_axis_B"], dtype=float)
            axes[wheel - 1] = (a / np.linalg.norm(a)).tolist()
            changed["spin_axes"] = True
        elif name == "inertia_error":
            J = J + np.array(par["delta_J_kg_m2"], dtype=float)
            changed["inertia_kg_m2"] = True
    out = {}
    if "spin_axes" in changed:
        out["spin_axes"] = tuple(tuple(a) for a in axes)
    if "inertia_kg_m2" in changed:
        Js = 0.5 * (J + J.T)
        out["inertia_kg_m2"] = tuple(tuple(float(x) for x in r) for r in Js)
    return out


def _controller_effects(found: list[dict]) -> tuple[EffectConfig, ...]:
    from ground.identify.discovered_spacecraft import controller_effect
    out = []
    for e in found:
        if e.get("discovered"):
            # a discovered term goes where the law has a place for it (else nowhere)
            place = controller_effect(e)
            if place is not None:
                name, par = place
                out.append(EffectConfig(name=name, wheel=None, parameters={
                    k: (tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else float(v))
                    for k, v in par.items()}))
            continue
        if e["name"] in MODEL_EFFECTS or e["name"] in NOT_CONTROLLER_EFFECTS:
            continue
        p = {k: (tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else float(v))
             for k, v in e["parameters"].items()}
        out.append(EffectConfig(name=e["name"], wheel=e["wheel"], parameters=p))
    return tuple(out)


def _truth_as_controller_effects(truth) -> tuple[EffectConfig, ...]:
    out = []
    for e in truth:
        if e.name in MODEL_EFFECTS or e.name in NOT_CONTROLLER_EFFECTS:
            continue
        # a key the controller takes and the truth does not (gravity_gradient's scale): the
        # truth's value is the table's default (the physical torque)
        d = EFFECTS[e.name]
        p = {**{k: d.param(k).default for k in d.accepted("controller")
                if k not in d.accepted("truth")}, **dict(e.parameters)}
        p = {k: (tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else float(v))
             for k, v in p.items()}
        out.append(EffectConfig(name=e.name, wheel=e.wheel, parameters=p))
    return tuple(out)


def _effect_dict(e: EffectConfig) -> dict:
    return {"name": e.name, "wheel": e.wheel,
            "parameters": {k: (list(v) if isinstance(v, tuple) else v) for k, v in e.parameters.items()}}


def steady_errors(ts, fraction: float = 0.25) -> dict:
    """Mean |θ̂ − φ| (percent) over the last ``fraction`` of the run, healthy / degraded."""
    t = ts.col("time_s")
    th, phi = ts.cols("theta_hat"), ts.cols("phi")
    w = t >= t[-1] - fraction * (t[-1] - t[0])
    deg = phi[-1] < 1.0 - 1e-9
    err = 100.0 * np.abs(th - phi)[w]
    return {"window_start_s": float(t[w][0]),
            "healthy": float(err[:, ~deg].mean()) if (~deg).any() else None,
            "degraded": float(err[:, deg].mean()) if deg.any() else None}


def _run(sc, out_dir: Path, make_plots: bool) -> tuple[dict, object]:
    from ground.mil import run_mil
    from ground.report.run import write_report
    res = run_mil(sc, quiet=True)
    m = write_report(out_dir, sc, res.ts, res.wall_time_s, res.realtime_ratio, res.switch_times_s,
                     baseline=None, make_plots=make_plots)
    m["steady"] = steady_errors(res.ts)
    return m, res.ts


def _plot_theta(path: Path, runs: dict, sc=None) -> None:
    """θ̂ of each run (before / after closing the loop / with the truth model) over the truth,
    the events of the first run marked (scenario ``sc``: its schedule and orbit)."""
    from ground.report import plotting as gp
    plt = gp.pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    styles = {"before": "-", "after": "--", "truth model": ":"}
    for label, ts in runs.items():
        t, th = ts.col("time_s"), ts.cols("theta_hat")
        for i in range(th.shape[1]):
            ax.plot(t, th[:, i], styles.get(label, "-"), color=f"C{i}", label=f"θ̂{i + 1} {label}", lw=1)
    ts = next(iter(runs.values()))
    phi = ts.cols("phi")
    for i in range(phi.shape[1]):
        ax.plot(ts.col("time_s"), phi[:, i], color=f"C{i}", alpha=0.3, lw=3, label=f"φ{i + 1} (truth)")
    if sc is not None:
        from ground.report.run_events import from_run
        gp.mark_events(ax, from_run(ts, sc, [float(s.start_s) for s in sc.file.schedule[1:]]))
    gp.time_axis(ax)
    ax.set_ylabel(gp.label("health θ̂, φ", "-"))
    gp.legend(ax, ncol=3)
    gp.save(fig, path)


def close_loop(scenario: str, out, window_s: float = 1.0, make_plots: bool = True) -> dict:
    """Run the loop (see the module docstring); returns the close_loop.json mapping.
    Raises ConfigError for a bad scenario before anything is written."""
    from ground.identify.cli import identify
    from ground.identify.logs import spacecraft_log_from_timeseries, spacecraft_model_from_satellite
    from ground.scenario import load_scenario, with_controller, with_effects

    sc = load_scenario(scenario)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    el = sc.file.orbit.elements()
    m_before, ts_before = _run(sc, out / "before", make_plots)
    log_before = spacecraft_log_from_timeseries(ts_before, el, out / "before" / "spacecraft_log.csv")
    known = [_effect_dict(e) for e in sc.controller.effects]
    model_before = out / "model_before.yaml"
    model_before.write_text(yaml.safe_dump(spacecraft_model_from_satellite(sc.satellite, known),
                                           sort_keys=False))
    ident = identify(log_before, model_before, out / "identify", window_s=window_s)
    added = _controller_effects(ident["effects"])
    (out / "model.yaml").write_text((out / "identify" / "model.yaml").read_text())

    sc_after = with_controller(sc, effects=tuple(sc.controller.effects) + added,
                               **_controller_model(sc.controller, ident["effects"]))
    m_after, ts_after = _run(sc_after, out / "after", make_plots)
    log_after = spacecraft_log_from_timeseries(ts_after, el, out / "after" / "spacecraft_log.csv")
    ident_after = identify(log_after, out / "model.yaml", out / "identify_after", window_s=window_s)

    sc_truth = with_controller(sc, effects=tuple(sc.controller.effects)
                               + _truth_as_controller_effects(sc.file.truth_effects),
                               **_controller_model(sc.controller, sc.file.truth_effects))
    m_truth, ts_truth = _run(sc_truth, out / "truth_model", False)
    m_clean, _ = _run(with_effects(sc, ()), out / "truth_without_effects", False)

    d_healthy = (m_after["mean_error_healthy_pct"] or 0.0) - (m_before["mean_error_healthy_pct"] or 0.0)
    impact = (m_before["mean_error_healthy_pct"] or 0.0) - (m_clean["mean_error_healthy_pct"] or 0.0)
    matters = abs(d_healthy) >= MATTERS_PCT or abs(impact) >= MATTERS_PCT
    result = {
        "scenario": sc.file.name,
        "truth_effects": [_effect_dict(EffectConfig(e.name, e.wheel, dict(e.parameters)))
                          for e in sc.file.truth_effects],
        "effects": ident["effects"],
        "controller_effects_after": [_effect_dict(e) for e in sc_after.controller.effects],
        "controller_spin_axes_after": [list(a) for a in sc_after.controller.spin_axes],
        "controller_inertia_kg_m2_after": [list(r) for r in sc_after.controller.inertia_kg_m2],
        "mean_error_healthy_pct_before": m_before["mean_error_healthy_pct"],
        "mean_error_healthy_pct_after": m_after["mean_error_healthy_pct"],
        "mean_error_degraded_pct_before": m_before["mean_error_degraded_pct"],
        "mean_error_degraded_pct_after": m_after["mean_error_degraded_pct"],
        "mean_error_healthy_pct_truth_model": m_truth["mean_error_healthy_pct"],
        "mean_error_degraded_pct_truth_model": m_truth["mean_error_degraded_pct"],
        "mean_error_healthy_pct_truth_without_effects": m_clean["mean_error_healthy_pct"],
        "mean_error_degraded_pct_truth_without_effects": m_clean["mean_error_degraded_pct"],
        "effect_impact_healthy_pct_points": impact,
        "metric_window_start_s": m_before["window_start_s"],
        "steady_window_start_s": m_before["steady"]["window_start_s"],
        "mean_error_healthy_pct_steady_before": m_before["steady"]["healthy"],
        "mean_error_healthy_pct_steady_after": m_after["steady"]["healthy"],
        "mean_error_healthy_pct_steady_truth_model": m_truth["steady"]["healthy"],
        "mean_error_degraded_pct_steady_before": m_before["steady"]["degraded"],
        "mean_error_degraded_pct_steady_after": m_after["steady"]["degraded"],
        "theta_hat_final_before": m_before["theta_hat_final"],
        "theta_hat_final_after": m_after["theta_hat_final"],
        "phi_final": m_before["phi_final"],
        "identification_error_before": ident["error_before"]["overall"],
        "identification_error_after_fit": ident["error_after"]["overall"],
        "identification_after_closing": {"effects": ident_after["effects"],
                                         "error": ident_after["error_before"]["overall"]},
        "health_identified": ident["health"],
        "health_identified_without_effects": ident["health_before"],
        "healthy_error_change_pct_points": d_healthy,
        "matters_to_theta": matters,
        "notes": [],
    }
    disc = [e["name"] for e in ident["effects"] if e.get("discovered")]
    if disc:
        result["notes"].append(
            f"discovered terms ({', '.join(disc)}): the controller took "
            f"{[e.name for e in added if e.name not in {x['name'] for x in ident['effects']}] or 'none of them'}; "
            "the model file declares them under `discovered:` for the identification after "
            "closing the loop")
    mt = m_truth["mean_error_healthy_pct"]
    if mt is not None and mt >= 1.0:
        result["notes"].append(
            f"with the truth's own effects in the controller the healthy-wheel error over the "
            f"metric window is {mt:.2f} %: that is the controller's convergence transient "
            f"(θ̂ still settling after {m_before['window_start_s']:.0f} s), the floor of this "
            f"window; see the *_steady_* figures for the steady state.")
    if make_plots:
        _plot_theta(out / "theta_hat.png", {"before": ts_before, "after": ts_after,
                                            "truth model": ts_truth}, sc)
    (out / "close_loop.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "report.md").write_text(markdown(result, make_plots))
    return result


def _f(v, fmt="{:.3g}"):
    return "—" if v is None else fmt.format(v)


def markdown(r: dict, plots: bool) -> str:
    L = [f"# close-loop: {r['scenario']}", "",
         "Truth effects: " + (", ".join(f"{e['name']}" + (f" (wheel {e['wheel']})" if e["wheel"] else "")
                                        + f" {e['parameters']}" for e in r["truth_effects"]) or "none"),
         "", "## Found and added to the controller's model", ""]
    if not r["effects"]:
        L.append("Nothing significant missing: no effect added.")
    for e in r["effects"]:
        w = f" wheel {e['wheel']}" if e["wheel"] is not None else ""
        L.append(f"- {e['name']}{w}: {e['parameters']} (1σ {e['uncertainty']}, "
                 f"ΔBIC {e['evidence']['delta_bic']:.0f})")
    ib, ia = r["identification_error_before"], r["identification_after_closing"]["error"]
    L += ["", "## Identification error (RMS torque residual, N·m)", "",
          "| | before (model the controller had) | after (updated model, new run) |", "|---|---|---|",
          f"| torque_residual_Nm | {_f(ib['torque_residual_Nm'])} | {_f(ia['torque_residual_Nm'])} |",
          f"| omega_rad_s | {_f(ib['omega_rad_s'])} | {_f(ia['omega_rad_s'])} |", "",
          f"Effects still found after closing the loop: "
          f"{[e['name'] for e in r['identification_after_closing']['effects']] or 'none'}.", "",
          "## Health-estimate error (%, ground/report/run.py definitions)", "",
          "| | before | after | truth model in the controller |", "|---|---|---|---|",
          f"| healthy, window from {r['metric_window_start_s']:.0f} s | {_f(r['mean_error_healthy_pct_before'])} | "
          f"{_f(r['mean_error_healthy_pct_after'])} | {_f(r['mean_error_healthy_pct_truth_model'])} |",
          f"| degraded, window from {r['metric_window_start_s']:.0f} s | {_f(r['mean_error_degraded_pct_before'])} | "
          f"{_f(r['mean_error_degraded_pct_after'])} | {_f(r['mean_error_degraded_pct_truth_model'])} |",
          f"| healthy, steady (from {r['steady_window_start_s']:.0f} s) | {_f(r['mean_error_healthy_pct_steady_before'])} | "
          f"{_f(r['mean_error_healthy_pct_steady_after'])} | {_f(r['mean_error_healthy_pct_steady_truth_model'])} |",
          "", f"θ̂ final before {np.round(r['theta_hat_final_before'], 4).tolist()}, after "
          f"{np.round(r['theta_hat_final_after'], 4).tolist()} (truth φ {r['phi_final']}).", ""]
    d = r["healthy_error_change_pct_points"]
    imp = r["effect_impact_healthy_pct_points"]
    L.append(f"Without any effect in the truth the healthy-wheel error is "
             f"{_f(r['mean_error_healthy_pct_truth_without_effects'])} %: the truth's effects cost "
             f"{imp:+.3f} percentage points before the loop is closed.")
    L.append("")
    if r["effects"] and not r["matters_to_theta"]:
        L.append(f"**The effect is found but barely matters to θ̂**: it moves the healthy-wheel "
                 f"error by {imp:+.3f} percentage points against a truth without it, and adding "
                 f"it to the controller changes it by {d:+.3f} (both < {MATTERS_PCT}).")
    elif r["effects"]:
        L.append(f"**The effect matters to θ̂**: adding it changes the healthy-wheel error by "
                 f"{d:+.2f} percentage points.")
    for n in r["notes"]:
        L += ["", f"Note: {n}"]
    if plots:
        L += ["", "![θ̂ before / after](theta_hat.png)"]
    return "\n".join(L) + "\n"


def main(argv: list[str]) -> int:
    from flightsw.cli import HelpFormatter
    ap = argparse.ArgumentParser(prog="groundsim close-loop", description=__doc__.splitlines()[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--scenario", required=True, help="shipped scenario name or a path to a YAML file")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--window-s", type=float, default=1.0, help="identification window (s)")
    ap.add_argument("--no-plots", action="store_true", help="write no PNG plots (metrics and tables only)")
    a = ap.parse_args(argv)
    try:
        r = close_loop(a.scenario, a.out, a.window_s, not a.no_plots)
    except ConfigError as e:
        print(f"groundsim close-loop: {e}", file=sys.stderr)
        return 2
    print(f"{r['scenario']}: added {[(e['name'], e['wheel']) for e in r['effects']]}")
    for k in ("mean_error_healthy_pct", "mean_error_degraded_pct", "mean_error_healthy_pct_steady"):
        print(f"  {k}: {_f(r[k + '_before'], '{:.3f}')} -> {_f(r[k + '_after'], '{:.3f}')}"
              + (f" (truth model {_f(r.get(k + '_truth_model'), '{:.3f}')})" if r.get(k + "_truth_model") is not None else ""))
    print(f"wrote {Path(a.out) / 'close_loop.json'}, report.md")
    return 0
