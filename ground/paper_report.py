"""`groundsim report journal|seed --out DIR`: both papers' results, ours beside theirs.

``journal``: runs journal cases 1-5 in MIL (each with its non-adaptive baseline where the
scenario asks for one) and writes

- ``DIR/<case>/``: the run's report folder (:func:`ground.report.write_report`: metrics.json,
  timeseries.csv, summary.md) with the journal's figures, titled: error MRP on a log scale
  with the 0.01 line, body rates, wheel speeds, torques (adaptive and non-adaptive), theta_hat
  with the truth, lambda with lambda_bar;
- ``DIR/table.json``: ``{case: {metric: {"ours": x, "journal": y, "window_s": [a, b],
  "tolerance": text, "within_tolerance": bool | null, "note": text}}}``. The journal's numbers
  come from the scenario file's ``reference`` (one place: ``ground/scenarios/journal-case*.yaml``,
  taken from docs/design.md §3); where the journal's value is not available it is null and
  ``note`` says why. Nothing here invents a journal number;
- ``DIR/table.md``: the same as tables, the metric window of each case, and for each case
  where ours differs from the journal by more than the stated tolerance, or where the journal
  reports a behaviour rather than a number, what differs and why (measured from the run).

``seed``: see :func:`seed_main` (the seed paper's HIL set-up, table 2 from the profiler).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from ground.report import md_cell, plain_s

JOURNAL_CASES = tuple(f"journal-case{i}" for i in range(1, 6))

NOT_AVAILABLE = ("not available to this project: the scenario file's reference quotes the journal's numbers "
                 "for case 1 only")

# metric -> (label, tolerance text, check(ours, journal) -> bool)
TOLERANCES = {
    "lambda_cross_time_s": ("λ crosses λ̄ (s)", "within ±150 s of the journal's",
                            lambda o, j: abs(o - j) <= 150.0),
    "mean_error_degraded_pct": ("mean estimation error, degraded wheels (%)", "at most the journal's",
                                lambda o, j: o <= j),
    "mean_error_healthy_pct": ("mean estimation error, healthy wheels (%)", "at most the journal's",
                               lambda o, j: o <= j),
    "max_torque_degraded_pct": ("max |u| on the degraded wheels after convergence, % of non-adaptive",
                                "at most the journal's", lambda o, j: o <= j),
    "degraded_within_0p01_time_s": ("degraded θ̂ within 0.01 of the truth from (s)",
                                    "at most the journal's + 50 s (the journal's is read off a figure)",
                                    lambda o, j: o <= j + 50.0),
    "peak_error_after_switch": ("error-MRP peak after each switch", "each inside the journal's range ± 0.1",
                                lambda o, j: all(j[0] - 0.1 <= p <= j[1] + 0.1 for p in o)),
    "settle_after_switch_s": ("back under 0.01 after each switch (s)", "each at most the journal's",
                              lambda o, j: all(s is not None and s <= j for s in o)),
    "attitude_error_final": ("|σ_BR| at the end", "—", None),
    "theta_hat_final": ("θ̂ at the end (truth: phi_final)", "—", None),
}
# the scenario reference key that holds the journal's number for a metric
REFERENCE_KEY = {"peak_error_after_switch": "peak_error_after_switch_range"}


def _shortened(sc, duration_s: float | None):
    if duration_s is None:
        return sc
    return dataclasses.replace(sc, file=dataclasses.replace(sc.file, duration_s=float(duration_s)))


def run_case(name: str, out_dir: Path, duration_s: float | None = None, make_plots: bool = True):
    """MIL run of one case (plus its non-adaptive baseline), report folder out_dir/name."""
    from ground.mil import run_mil
    from ground.report import write_report
    from ground.scenario import load_scenario, with_controller

    sc = _shortened(load_scenario(name), duration_s)
    res = run_mil(sc, label=name)
    base = None
    if sc.file.baseline:
        base = run_mil(with_controller(sc, gamma=0.0, k_icl=0.0), label=f"{name} (non-adaptive baseline)").ts
    m = write_report(out_dir / name, sc, res.ts, res.wall_time_s, res.realtime_ratio, res.switch_times_s,
                     baseline=base, make_plots=make_plots, mode="mil")
    return sc, res, m


def _entry(key: str, ours, ref: dict, window, journal_key: str | None = None, note: str | None = None):
    jk = journal_key or REFERENCE_KEY.get(key, key)
    journal = ref.get(jk)
    _, tol, check = TOLERANCES.get(key, (key, "—", None))
    within = None
    if journal is not None and ours is not None and check is not None:
        within = bool(check(ours, journal))
    e = {"ours": ours, "journal": journal, "window_s": window, "tolerance": tol if journal is not None else None,
         "within_tolerance": within}
    if journal is None:
        e["note"] = note or NOT_AVAILABLE
    elif note:
        e["note"] = note
    return e


def case_table(sc, m: dict) -> dict:
    """The case's row of table.json (see the module docstring)."""
    ref = dict(sc.file.reference or {})
    end = float(sc.file.duration_s)
    w = [m["window_start_s"], end] if m["window_start_s"] <= end else None     # None: the run ends before it
    whole = [0.0, end]
    t = {}
    t["lambda_cross_time_s"] = _entry("lambda_cross_time_s", m["lambda_cross_time_s"], ref, whole)
    t["mean_error_degraded_pct"] = _entry("mean_error_degraded_pct", m["mean_error_degraded_pct"], ref, w)
    t["mean_error_healthy_pct"] = _entry("mean_error_healthy_pct", m["mean_error_healthy_pct"], ref, w)
    # the journal's torque metric, per degraded wheel (a wheel that failed completely gets no
    # command once theta_hat_i = 0; the partly degraded one keeps being used, rightly)
    per = m.get("max_torque_degraded_pct_per_wheel") or [None] * len(m["degraded_wheels"])
    phi_end = m["phi_final"]
    j_all = ref.get("max_torque_degraded_pct")
    for wheel, v in zip(m["degraded_wheels"], per):
        kind = ("failed (φ = 0): no command once θ̂ = 0" if phi_end[wheel - 1] < 1e-9 else
                f"partly degraded (φ = {phi_end[wheel - 1]:.3g}): rightly still used")
        jv = j_all if len(m["degraded_wheels"]) == 1 else None
        note = f"wheel {wheel}, {kind}"
        if sc.file.baseline is False:
            note += ("; ours: not applicable, no non-adaptive baseline in this case (scenario baseline: false; "
                     "without ICL nothing converges to compare after)")
        if jv is None:
            note += f"; journal: {NOT_AVAILABLE}"
        t[f"max_torque_degraded_pct_wheel{wheel}"] = _entry("max_torque_degraded_pct", v, {"x": jv}, w,
                                                            journal_key="x", note=note)
    t["degraded_within_0p01_time_s"] = _entry("degraded_within_0p01_time_s", m.get("degraded_within_0p01_time_s"),
                                              ref, whole)
    t["peak_error_after_switch"] = _entry("peak_error_after_switch", m["peak_error_after_switch"], ref, whole)
    t["settle_after_switch_s"] = _entry("settle_after_switch_s", m["settle_after_switch_s"], ref, whole)
    t["attitude_error_final"] = _entry("attitude_error_final", m["attitude_error_final"], ref, [end, end])
    t["theta_hat_final"] = _entry("theta_hat_final", m["theta_hat_final"], ref, [end, end],
                                  note=f"truth φ at the end: {[round(x, 4) for x in m['phi_final']]}; "
                                       f"journal: {NOT_AVAILABLE}")
    return t


# ---- what differs and why, measured from the run ------------------------------------------------

def _case2_why(res, m) -> list[str]:
    """Gradient adaptation without ICL: theta_hat moves only while r != 0, and r -> 0."""
    ts = res.ts
    t = ts.col("time_s")
    th = ts.cols("theta_hat")
    phi = ts.cols("phi")
    u = ts.cols("u_cmd", "_Nm")
    G_res = np.column_stack([ts.col(f"residual{j}_Nm") for j in (1, 2, 3)])
    s_br = np.linalg.norm(np.column_stack([ts.col(f"sigma_BR{j}") for j in (1, 2, 3)]), axis=1)
    last = t >= max(t[-1] - 1000.0, 0.0)
    dth = np.abs(np.diff(th[last], axis=0)).max() / (t[1] - t[0]) if last.sum() > 1 else float("nan")
    deg = [w - 1 for w in m["degraded_wheels"]]
    lines = [
        "The journal shows case 2 as the example of θ̂ that does not converge; so does ours: "
        f"θ̂ at the end {_fmtl(m['theta_hat_final'])} against the truth {_fmtl(m['phi_final'])} "
        f"(degraded-wheel error {_f(m['mean_error_degraded_pct'])} %).",
        "Why: without the ICL term the update is the gradient term alone, θ̂̇ = ¼ Γ Yᵀ J⁻ᵀ Bᵀ r, which is "
        "proportional to the tracking error r. The controller tracks well with a wrong θ̂ (four wheels, three "
        f"axes: the pseudo-inverse allocation still produces the demanded torque), so r → 0 and θ̂ stops: "
        f"|σ_BR| at the end {_f(m['attitude_error_final'])}, max |θ̂̇| over the last 1000 s {_f(dth)} 1/s.",
    ]
    if G_res is not None and deg:
        act = t >= 720.0
        rr = float(np.sqrt(np.mean(np.sum(G_res[act] ** 2, axis=1))))
        ur = float(np.sqrt(np.mean(np.sum(u[act] ** 2, axis=1))))
        lines.append(
            "The information was in the data: λ crossed λ̄ at "
            f"{_f(m['lambda_cross_time_s'])} s here too, and the ICL residual ΔJω + 𝒰 − 𝒴 θ̂ (the torque the "
            f"model does not explain, = 𝒴 θ̃) has RMS {_f(rr)} N·m after 720 s against a commanded |u| RMS of "
            f"{_f(ur)} N·m; only the ICL term (case 1) feeds it back into θ̂.")
    lines.append(f"Error of the degraded wheel {deg[0] + 1 if deg else '?'} at the end: "
                 f"{_f(100 * abs(th[-1, deg[0]] - phi[-1, deg[0]]) if deg else float('nan'))} % of nominal.")
    return lines


def _slow_tail_why(res, m) -> str:
    """Measured decay of the degraded wheels' estimation error between the ICL switch and 0.05."""
    ts = res.ts
    t = ts.col("time_s")
    deg = [w - 1 for w in m["degraded_wheels"]]
    e = np.max(np.abs(ts.cols("theta_hat")[:, deg] - ts.cols("phi")[:, deg]), axis=1)
    lam = ts.col("lambda_min")
    a = (m["lambda_cross_time_s"] or 0.0) + 80.0
    b = m.get("degraded_within_0p05_time_s") or t[-1]
    ia, ib = int(np.searchsorted(t, a)), int(np.searchsorted(t, b))
    if ib <= ia + 1 or e[ib] <= 0:
        return "The 0.01 time is later than the journal's; the decay could not be measured (run too short)."
    rate = math.log(e[ia] / e[ib]) / (t[ib] - t[ia])
    return (f"Why the 0.01 time is later: after the ICL switch the degraded-wheel error decays exponentially, "
            f"at {rate:.2e} 1/s between {t[ia]:.0f} s and {t[ib]:.0f} s (λ_min(S_YY) = {lam[ia]:.3g} there; the "
            f"rate is set by Γ K₁ S_YY, i.e. by how much the attitude profile has excited the data), so from 0.05 "
            f"at {t[ib]:.0f} s it takes ln 5 / rate ≈ {math.log(5) / rate:.0f} s more to reach 0.01 "
            f"(measured: {_f(m.get('degraded_within_0p01_time_s'))} s). The journal's ≈1450 s is read off its figure "
            f"(an 'about'); this project's check, 0.05 by 1600 s, is met "
            f"({_f(m.get('degraded_within_0p05_time_s'))} s).")


def _f(v, f="{:.3g}"):
    if v is None:
        return "—"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return f.format(v)


def _fmtl(v):
    return "[" + ", ".join(f"{x:.3f}" for x in v) + "]"


def case_notes(name: str, sc, res, m, table: dict, case1_ts=None) -> list[str]:
    notes = []
    ref = sc.file.reference or {}
    if ref.get("fault_values"):
        notes.append(f"Fault values: {ref['fault_values']} ({_faults(sc)}).")
    for k, e in table.items():
        if e.get("within_tolerance") is False:
            notes.append(f"**Differs from the journal beyond the tolerance**: {k}: ours {_fv(e['ours'])}, journal "
                         f"{_fv(e['journal'])} ({e['tolerance']}).")
    if table.get("degraded_within_0p01_time_s", {}).get("within_tolerance") is False:
        notes.append(_slow_tail_why(res, m))
    if name == "journal-case1":
        notes.append("Ours is below the journal's errors: this truth has no dynamics the controller lacks, and θ̂ "
                     "is bounded to [0, 1]; the journal attributes its 6.38 % healthy-wheel error to forward-Euler "
                     "integration and to dynamics in its simulation that the controller model lacks "
                     "(for unmodelled truth effects see journal-case1-wheel-friction and groundsim close-loop).")
    if name == "journal-case2":
        notes += _case2_why(res, m)
    if name in ("journal-case3", "journal-case4"):
        notes.append("Torque metric per degraded wheel: the failed wheel's command is 0 once its θ̂ reaches 0, "
                     "so the ratio over all degraded wheels is the partly degraded wheel's, which the controller "
                     "rightly keeps using at a torque close to the non-adaptive one (it still delivers φ of it).")
        notes.append("The 6-wheel array has a health direction d = [−1, 1, −1, 1, −1, 1] that pseudo-inverse "
                     "allocation never excites (G diag(d) Gᵀ = 0); the scenario's null-space term "
                     "(null_space_gain 0.1) provides it.")
    if name == "journal-case5":
        notes += _case5_notes(sc, res, m, case1_ts)
    return notes


def _sigma_norm(ts):
    return np.linalg.norm(np.column_stack([ts.col(f"sigma_BR{j}") for j in (1, 2, 3)]), axis=1)


def excitation_cost(ts, ts_ref, period_s: float) -> dict:
    """Wheel speed and power the excitation costs: the last 1000 s of a run against a run without it.

    Wheel-speed swing: max |Omega_i - its moving mean over one excitation period|; power: the
    mean mechanical shaft power sum_i |u_body,i Omega_i| (W)."""
    out = {}
    for tag, x in (("with", ts), ("without", ts_ref)):
        t = x.col("time_s")
        last = t >= t[-1] - 1000.0
        om = x.cols("Omega", "_rad_s")
        u = x.cols("u_body", "_Nm")
        k = max(int(round(period_s / (t[1] - t[0]))), 1)
        ker = np.ones(k) / k
        swing = max(float(np.max(np.abs(om[last, i] - np.convolve(om[last, i], ker, mode="same"))[k:-k]))
                    for i in range(om.shape[1]))
        out[tag] = {"wheel_speed_swing_rad_s": swing, "max_abs_wheel_speed_rad_s": float(np.abs(om).max()),
                    "mean_shaft_power_W": float(np.mean(np.sum(np.abs(u[last] * om[last]), axis=1)))}
    return out


def case5_summary(sc, res, case1_ts=None) -> dict:
    """Issue 17's goal for case 5, measured: tracking of phi_3(t) over the last 1000 s, the attitude
    error against case 1's over the same windows, the journal's variant (truncate + reset) and the
    excitation's cost (a run of the same case without excitation and forgetting)."""
    from ground.mil import run_mil
    from ground.scenario import with_controller
    ts = res.ts
    t = ts.col("time_s")
    th = ts.cols("theta_hat")
    phi = ts.cols("phi")
    deg = int(np.argmin(phi[-1]))
    last = t >= t[-1] - 1000.0
    s = _sigma_norm(ts)
    out = {"wheel": deg + 1, "max_abs_error_last_1000_s": float(np.max(np.abs(th[last, deg] - phi[last, deg]))),
           "theta_hat_end": float(th[-1, deg]), "phi_end": float(phi[-1, deg]),
           "attitude_error_last_1000_s": {"max": float(s[last].max()), "mean": float(s[last].mean())}}
    whole = t >= 0.0
    out["attitude_error_whole_run"] = {"max": float(s[whole].max()), "mean": float(s[whole].mean())}
    if case1_ts is not None:
        s1 = _sigma_norm(case1_ts)
        t1 = case1_ts.col("time_s")
        l1 = t1 >= t1[-1] - 1000.0
        out["case1_attitude_error_last_1000_s"] = {"max": float(s1[l1].max()), "mean": float(s1[l1].mean())}
        out["case1_attitude_error_whole_run"] = {"max": float(s1.max()), "mean": float(s1.mean())}
    c = sc.controller
    journal_variant = with_controller(sc, icl_mode="truncate", reset_period_s=1000.0, icl_forgetting_s=0.0,
                                      null_excitation_rad_s=0.0, icl_forgetting_min_s=0.0, icl_convergence_s=0.0)
    rj = run_mil(journal_variant, quiet=True).ts
    tj = rj.col("time_s")
    lj = tj >= tj[-1] - 1000.0
    thj, phj = rj.cols("theta_hat"), rj.cols("phi")
    out["journal_variant"] = {"icl": "truncate, reset every 1000 s, no excitation",
                              "max_abs_error_last_1000_s": float(np.max(np.abs(thj[lj, deg] - phj[lj, deg]))),
                              "theta_hat_end": float(thj[-1, deg])}
    out["tracking_windows"] = {"this law": tracking_windows(ts, deg)}
    late = t >= 1000.0
    out["max_abs_error_from_1000_s"] = (float(np.max(np.abs(th[late, deg] - phi[late, deg]))) if late.any()
                                        else None)
    trace = {"time_s": t[::100].tolist(), "phi": phi[::100, deg].tolist(), "this law": th[::100, deg].tolist()}
    if c.icl_forgetting_min_s > 0 or c.icl_convergence_s > 0:
        # the same case with a fixed 120 s memory and the gain gamma k_icl: what sets the lag
        rf = run_mil(with_controller(sc, icl_forgetting_min_s=0.0, icl_convergence_s=0.0), quiet=True).ts
        out["tracking_windows"][FIXED_MEMORY] = tracking_windows(rf, deg)
        trace[FIXED_MEMORY] = rf.cols("theta_hat")[::100, deg].tolist()
    out["tracking_trace"] = trace
    if c.null_excitation_rad_s > 0:
        no_ex = with_controller(sc, null_excitation_rad_s=0.0)
        rn = run_mil(no_ex, quiet=True).ts
        tn = rn.col("time_s")
        ln = tn >= tn[-1] - 1000.0
        out["forgetting_without_excitation"] = {
            "max_abs_error_last_1000_s": float(np.max(np.abs(rn.cols("theta_hat")[ln, deg] - rn.cols("phi")[ln, deg])))}
        out["tracking_windows"]["without excitation"] = tracking_windows(rn, deg)
        out["cost"] = excitation_cost(ts, rn, c.null_excitation_period_s)
        out["cost_per_window"] = excitation_cost_per_window(ts, rn, sc)
        out["excitation_torque_amplitude_Nm"] = (sc.satellite.wheels.inertia_kg_m2 * c.null_excitation_rad_s
                                                 * 2 * math.pi / c.null_excitation_period_s)
    return out


FIXED_MEMORY = "fixed 120 s memory, gain Γ K_ICL"
CASE5_WINDOWS_S = ((500.0, 1000.0), (1000.0, 1500.0), (1500.0, 2000.0), (2000.0, 2500.0), (2500.0, 3000.0),
                   (3000.0, 4000.0))
# the attitude error the excitation may add in a hold (|sigma_BR|, MRP; 4e-4 rad, 0.023 deg): the bound
# it is held to, so that it stays invisible to a payload pointing at the 0.1 deg level
EXCITATION_ATTITUDE_BOUND = 1.0e-4


def tracking_windows(ts, wheel: int) -> list[dict]:
    """max and mean |theta_hat - phi| of one wheel (0-based) in each of CASE5_WINDOWS_S."""
    t = ts.col("time_s")
    e = np.abs(ts.cols("theta_hat")[:, wheel] - ts.cols("phi")[:, wheel])
    out = []
    for a, b in CASE5_WINDOWS_S:
        w = (t >= a) & (t < b) if b < t[-1] else (t >= a)
        if w.any():
            out.append({"window_s": [a, b], "max": float(e[w].max()), "mean": float(e[w].mean())})
    return out


def _holds(t, switch_times_s):
    from ground.report import HOLD_AFTER_SWITCH_S
    hold = np.ones(t.size, dtype=bool)
    for ts_ in switch_times_s:
        hold &= ~((t >= ts_) & (t < ts_ + HOLD_AFTER_SWITCH_S))
    return hold


def excitation_cost_per_window(ts, ts_ref, sc) -> list[dict]:
    """What the excitation costs in each window, against the same case without it: the wheel torque
    (max |u_cmd| over the wheels, and the RMS of its null-space part P_G u, where the excitation lives)
    and max |sigma_BR| in the holds (the first HOLD_AFTER_SWITCH_S after each guidance switch left out)."""
    from flightsw.control.icl import null_space_projector
    P = null_space_projector(sc.satellite.G())
    switches = [s.start_s for s in sc.file.schedule[1:]]
    out = []
    for a, b in CASE5_WINDOWS_S:
        row = {"window_s": [a, b]}
        for tag, x in (("with", ts), ("without", ts_ref)):
            t = x.col("time_s")
            w = ((t >= a) & (t < b)) if b < t[-1] else (t >= a)
            if not w.any():
                break
            u = x.cols("u_cmd", "_Nm")[w]
            un = u @ P
            s = _sigma_norm(x)[w & _holds(t, switches)]
            row[tag] = {"max_abs_torque_Nm": float(np.abs(u).max()),
                        "null_space_torque_rms_Nm": float(np.sqrt(np.mean(np.sum(un ** 2, axis=1)))),
                        "attitude_error_max_in_holds": float(s.max()) if s.size else None}
        if "without" in row:
            out.append(row)
    return out


def case5_tracking_figure(out_dir: Path, s5: dict) -> str:
    """case5_tracking.png: theta_hat of the decaying wheel against phi(t), and |theta_hat - phi| (log) with
    the 0.05 line, for this law and the fixed-memory law, during the decay and after."""
    from ground import plotting as gp
    plt = gp.pyplot()
    tr = s5["tracking_trace"]
    t = np.array(tr["time_s"])
    phi = np.array(tr["phi"])
    w = s5["wheel"]
    fig, axs = plt.subplots(2, 1, figsize=(7.5, 6), sharex=True)
    axs[0].plot(t, phi, "k--", lw=1.2, label=f"φ_{w}(t) (truth)")
    for i, key in enumerate(k for k in tr if k not in ("time_s", "phi")):
        th = np.array(tr[key])
        axs[0].plot(t, th, color=f"C{i}", label=f"θ̂_{w}, {key}")
        axs[1].semilogy(t, np.maximum(np.abs(th - phi), 1e-7), color=f"C{i}", label=key)
    axs[1].axhline(0.05, color="r", ls=":", lw=1, label="0.05")
    axs[1].axvline(1000.0, color="grey", ls=":", lw=1)
    axs[0].set_ylabel(gp.label("health", "-")); axs[1].set_ylabel(gp.label(f"|θ̂_{w} − φ_{w}|", "-"))
    axs[1].set_xlabel(gp.T_LABEL)
    axs[1].set_ylim(1e-6, 1.0)
    for ax in axs:
        ax.grid(alpha=.3, which="both"); ax.legend(fontsize=7)
    axs[0].set_title(f"journal-case5 (MIL): θ̂_{w} while wheel {w}'s health decays", fontsize=10)
    return gp.save(fig, out_dir / "case5_tracking.png")


def _case5_notes(sc, res, m, case1_ts=None) -> list[str]:
    s5 = case5_summary(sc, res, case1_ts)
    m["case5"] = s5
    c = sc.controller
    out = [f"Goal: θ̂_{s5['wheel']} within 0.05 of φ_{s5['wheel']}(t) over the last 1000 s: max error "
           f"{s5['max_abs_error_last_1000_s']:.3g} ({'met' if s5['max_abs_error_last_1000_s'] < 0.05 else 'NOT met'}); "
           f"θ̂ at the end {s5['theta_hat_end']:.4f} against φ = {s5['phi_end']:.3f}.",
           f"ICL memory: exponential forgetting, {c.icl_forgetting_s:g} s, instead of the journal's truncation and "
           f"reset; null-motion excitation ±{c.null_excitation_rad_s:g} rad/s, period {c.null_excitation_period_s:g} s"
           + (f", gated by the model residual: amplitude × r²/(r² + ref²), r² the {c.null_excitation_period_s:g} s low-pass "
              f"of |residual|², ref = {c.null_excitation_residual_ref_Nm:g} N·m, so the excitation runs only while θ̂ does "
              "not explain the data" if c.null_excitation_residual_ref_Nm > 0 else "")
           + " (flightsw/control/icl.py). " f"The journal's variant on the same case (truncate, reset every 1000 s): max "
           f"error {s5['journal_variant']['max_abs_error_last_1000_s']:.3f}, θ̂ at the end "
           f"{s5['journal_variant']['theta_hat_end']:.3f}: after the last reset the nadir hold carries almost no "
           "information and the ICL term stays off."]
    if s5.get("tracking_windows"):
        tw = s5["tracking_windows"]
        e1000 = s5["max_abs_error_from_1000_s"]
        goal = ("the run ends before 1000 s" if e1000 is None else
                f"{e1000:.3g} ({'met' if e1000 <= 0.05 else 'NOT met'})")
        out.append(f"During the decay (goal: θ̂_{s5['wheel']} within 0.05 of φ_{s5['wheel']}(t) from 1000 s on): max "
                   f"{goal}; max / mean |θ̂ − φ| per window: "
                   + "; ".join(f"{k}: " + ", ".join(f"{r['window_s'][0]:.0f}–{r['window_s'][1]:.0f} s "
                                                    f"{r['max']:.3g} / {r['mean']:.3g}" for r in rows)
                               for k, rows in tw.items())
                   + f". Memory {c.icl_forgetting_s:g} s shortened to {c.icl_forgetting_min_s:g} s by the misfit gain, "
                     f"normalised ICL gain {c.icl_convergence_s:g} s (docs/health-tracking.md); figure case5_tracking.png.")
    if "forgetting_without_excitation" in s5:
        out.append(f"Forgetting alone (no excitation): max error {s5['forgetting_without_excitation']['max_abs_error_last_1000_s']:.3f}: "
                   "the nadir hold does not refresh the forgotten data; the excitation does.")
    a5, w5 = s5["attitude_error_last_1000_s"], s5["attitude_error_whole_run"]
    line = (f"Attitude error |σ_BR|: last 1000 s max {a5['max']:.2e}, mean {a5['mean']:.2e}; whole run mean "
            f"{w5['mean']:.3g}, peaks after the switches {_fv(m['peak_error_after_switch'])}")
    if "case1_attitude_error_last_1000_s" in s5:
        a1, w1 = s5["case1_attitude_error_last_1000_s"], s5["case1_attitude_error_whole_run"]
        line += (f". Case 1: last 1000 s max {a1['max']:.2e}, mean {a1['mean']:.2e}; whole run mean {w1['mean']:.3g}. "
                 f"Whole run (slews included): case 5 / case 1 = {w5['mean'] / w1['mean']:.4f}; final nadir hold: "
                 f"case 5 is {'below' if a5['max'] <= a1['max'] else 'ABOVE'} case 1's level "
                 f"({a5['max'] / a1['max']:.3g}×): the excitation moves the body by G (Φ − Θ̂) P̂ x while θ̂ is not "
                 "exact (with the gate: while θ̂ converges after the last slew, an attitude error that then decays "
                 "slowly), still far under the 0.01 settling line")
    out.append(line + ".")
    if "cost" in s5:
        cw, cn = s5["cost"]["with"], s5["cost"]["without"]
        out.append(f"Cost of the excitation (last 1000 s, against the same case without it): wheel-speed swing "
                   f"{cw['wheel_speed_swing_rad_s']:.3g} rad/s (without: {cn['wheel_speed_swing_rad_s']:.3g}), max |Ω| over "
                   f"the run {cw['max_abs_wheel_speed_rad_s']:.0f} rad/s (without: {cn['max_abs_wheel_speed_rad_s']:.0f}); mean "
                   f"shaft power Σ|u Ω| {1e3 * cw['mean_shaft_power_W']:.2f} mW (without: {1e3 * cn['mean_shaft_power_W']:.3f} mW); "
                   f"torque amplitude {1e3 * s5['excitation_torque_amplitude_Nm']:.2f} mN·m.")
    if "cost_per_window" in s5:
        def _a(v):
            return "—" if v is None else f"{v:.2g}"
        worst = max([(r["with"]["attitude_error_max_in_holds"] or 0.0) for r in s5["cost_per_window"]] or [0.0])
        out.append("Cost of the excitation per window (with / without it; max |u| over the wheels, RMS of the "
                   "null-space torque P_G u, max |σ_BR| in the holds, 300 s after each switch left out): "
                   + "; ".join(f"{r['window_s'][0]:.0f}–{r['window_s'][1]:.0f} s: "
                               f"{1e3 * r['with']['max_abs_torque_Nm']:.2f} / {1e3 * r['without']['max_abs_torque_Nm']:.2f} mN·m, "
                               f"{1e3 * r['with']['null_space_torque_rms_Nm']:.3f} / "
                               f"{1e3 * r['without']['null_space_torque_rms_Nm']:.3f} mN·m, "
                               f"{_a(r['with']['attitude_error_max_in_holds'])} / "
                               f"{_a(r['without']['attitude_error_max_in_holds'])}"
                               for r in s5["cost_per_window"])
                   + f". Bound held: |σ_BR| in the holds ≤ {EXCITATION_ATTITUDE_BOUND:g} (4e-4 rad, 0.023°) while the "
                     f"excitation runs: worst {worst:.2g} ({'held' if worst <= EXCITATION_ATTITUDE_BOUND else 'NOT held'}).")
    out.append("The torque metric of case 5 includes the excitation torque (in the baseline too), so it is not "
               "the journal's kind of number.")
    return out


def _faults(sc) -> str:
    parts = []
    for f in sc.file.fault_injection:
        d = {k: v for k, v in dataclasses.asdict(f).items() if v not in (None, 0.0) or k == "value"}
        parts.append(", ".join(f"{k} {v}" for k, v in d.items()))
    return "; ".join(parts)


def _fv(v):
    if v is None:
        return "—"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fv(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _ratio(key: str, e: dict) -> str:
    """Beside "within" where ours and the journal's are single numbers: ``(0.012× the
    journal's)``, for a time ``(25.1 s after the journal's)``: "yes" alone hides whether ours
    is just under the journal's or a hundred times below it."""
    o, j = e.get("ours"), e.get("journal")
    if e.get("within_tolerance") is None or not isinstance(o, (int, float)) or not isinstance(j, (int, float)) or not j:
        return ""
    if key.endswith("_time_s"):
        return f" ({plain_s(abs(o - j))} {'after' if o >= j else 'before'} the journal's)"
    return f" ({o / j:.2g}× the journal's)"


def table_markdown(tables: dict, notes: dict, windows: dict, figures: dict) -> str:
    out = ["# Journal cases 1–5, ours beside the journal's table 3", "",
           "MIL (`groundsim report journal`), θ̂ bounded to [0, 1]. Metric definitions: `ground/report.py`. "
           "The journal does not state its metric window; ours is stated per case. "
           "A dash in the journal column: the journal's number is not available to this project "
           "(the scenario files quote case 1 only).", ""]
    for case, t in tables.items():
        out += [f"## {case}", "", f"Metric window: {windows[case]}.", "",
                "| metric | ours | journal | tolerance | within |", "|---|---|---|---|---|"]
        for k, e in t.items():
            label = TOLERANCES.get(k, (k,))[0]
            if k.startswith("max_torque_degraded_pct_wheel"):
                label = f"max \\|u\\| wheel {k.rsplit('wheel', 1)[1]} after convergence, % of non-adaptive"
            within = {True: "yes", False: "**no**", None: "—"}[e["within_tolerance"]] + _ratio(k, e)
            j = _fv(e["journal"]) if e["journal"] is not None else "—"
            extra = f" ({e['note'].split('; journal:')[0]})" if k.startswith("max_torque") and e.get("note") else ""
            out.append("| " + " | ".join(md_cell(c) for c in (f"{label}{extra}", _fv(e["ours"]), j,
                                                              e["tolerance"] or "—", within)) + " |")
        out += [""] + [f"- {n}" for n in notes[case]] + [""]
        out += ["Figures: " + ", ".join(f"[{f}]({case}/{f})" for f in figures[case]), ""]
    return "\n".join(out)


def journal_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="groundsim report journal")
    ap.add_argument("--out", default="runs/journal", help="output directory (default runs/journal)")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="shorten every case to S simulated seconds (a quick check; the table's numbers then "
                         "do not compare with the journal's)")
    ap.add_argument("--cases", default=",".join(JOURNAL_CASES), help="comma-separated subset (default all five)")
    ap.add_argument("--no-plots", action="store_true", help="write no PNG plots (tables only)")
    args = ap.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in JOURNAL_CASES]
    if bad or not cases:
        print(f"error: --cases: unknown case(s) {bad} (choose from {', '.join(JOURNAL_CASES)})", file=sys.stderr)
        return 2
    if args.duration is not None and not args.duration > 0:
        print(f"error: --duration: must be > 0, got {args.duration}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tables, notes, windows, figures = {}, {}, {}, {}
    case1_ts = None
    for case in cases:
        sc, res, m = run_case(case, out, args.duration, make_plots=not args.no_plots)
        if case == "journal-case1":
            case1_ts = res.ts
        tables[case] = case_table(sc, m)
        notes[case] = case_notes(case, sc, res, m, tables[case], case1_ts)
        if "case5" in m:
            (out / case / "case5.json").write_text(json.dumps(m["case5"], indent=2) + "\n")
            if not args.no_plots and m["case5"].get("tracking_trace"):
                m.setdefault("plots", []).append(case5_tracking_figure(out / case, m["case5"]))
        windows[case] = ("" if m["window_start_s"] <= sc.file.duration_s else "EMPTY (the run is shorter): ") + (
                         f"errors and torques from {m['window_start_s']:g} s (λ crossing + "
                         f"{sc.file.metrics.settle_s:g} s) to {sc.file.duration_s:g} s; λ, switches and "
                         f"convergence times over the whole run")
        figures[case] = list(m.get("plots", []))
    (out / "table.json").write_text(json.dumps(tables, indent=2, allow_nan=False, default=_json_default) + "\n")
    (out / "notes.json").write_text(json.dumps(notes, indent=2, ensure_ascii=False) + "\n")
    (out / "table.md").write_text(table_markdown(tables, notes, windows, figures))
    print(f"wrote {out / 'table.json'} and {out / 'table.md'}")
    for case, t in tables.items():
        off = [k for k, e in t.items() if e["within_tolerance"] is False]
        print(f"  {case}: " + ", ".join(f"{k} {_fv(e['ours'])}" + (f" (journal {_fv(e['journal'])})"
                                                                     if e["journal"] is not None else "")
                                       for k, e in t.items() if k in ("mean_error_degraded_pct",
                                                                      "mean_error_healthy_pct",
                                                                      "lambda_cross_time_s"))
              + (f"; beyond tolerance: {', '.join(off)}" if off else ""))
    return 0


def _json_default(o):
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.integer):
        return int(o)
    raise TypeError(type(o))


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: groundsim report {journal,seed} [--out DIR] ...\n\n"
              "  journal  journal cases 1-5 (MIL), table 3 ours beside the journal's, the figures\n"
              "  seed     the seed paper's HIL set-up: table 2 from the profiler, health, λ, HIL-a, deadband")
        return 0 if argv else 2
    which, rest = argv[0], argv[1:]
    if which == "journal":
        return journal_main(rest)
    if which == "seed":
        from ground.seed_report import seed_main
        return seed_main(rest)
    print(f"error: groundsim report: unknown report {which!r} (journal, seed)", file=sys.stderr)
    return 2
