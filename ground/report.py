"""The run's report: metrics.json, summary.md and plots like the papers' figures.

Metric definitions (all computed from ``timeseries.csv``; t_end = scenario duration):

- ``lambda_cross_time_s``: first sample time at which lambda_min(S_YY) >= lambda_bar
  (the ICL switch; null if it never happens). Journal: "lambda crosses 1e-7 near 720 s".
- Estimation error of wheel i at time t: ``e_i(t) = 100 |theta_hat_i(t) - phi_i(t)|``, in
  percent of the nominal health 1 (so a failed wheel, phi = 0, has a defined error; for a
  healthy wheel it equals the relative error).
- Evaluation window ``W = [t_lambda + settle_s, t_end]`` (t_lambda = lambda_cross_time_s,
  or 0 when lambda never crosses; ``metrics.settle_s`` in the scenario, default 730 s, so
  W starts at 1450 s in case 1 -- the journal's "after convergence", when its phi_hat_3
  reaches about 0.01).
- ``mean_error_degraded_pct`` / ``mean_error_healthy_pct``: the time mean of e_i over W,
  averaged over the degraded wheels (phi_i(t_end) < 1) / the healthy ones. The journal's
  table 3 reports the mean estimation error of the degraded and the healthy wheels after
  convergence (1.38 % and 6.38 % in case 1); the journal does not spell out its window,
  so ours is stated here and the numbers are comparable in kind, not to the digit.
- ``max_torque_degraded_pct``: max over W and over degraded wheels of |u_cmd,i| in this run,
  divided by the same maximum for the non-adaptive controller (theta_hat held at its initial
  value: Gamma = 0, K_ICL = 0; the ``baseline`` run), times 100. Journal: 6.46 %.
  null when no baseline was run. ``max_torque_degraded_pct_per_wheel``: the same ratio for
  each degraded wheel on its own (in the order of ``degraded_wheels``): a wheel that has
  failed completely gets no command once theta_hat_i = 0, so with two degraded wheels the
  combined number is the partly degraded one's.
- ``attitude_error_final``: |sigma_BR| at t_end. ``peak_error_after_switch`` and
  ``settle_after_switch_s``: for each guidance switch, the peak |sigma_BR| until the next
  switch, and the time after the switch from which |sigma_BR| stays below 0.01 until the next
  switch (null if it never does).
- ``degraded_within_0p05_time_s`` (``_0p01_``): first time from which |theta_hat_i - phi_i|
  < 0.05 (0.01) for every degraded wheel until t_end.
- ``max_abs_torque_Nm`` (commanded, all wheels, whole run) next to the wheel limit.
- Tracking a health that changes (docs/health-tracking.md): ``degraded_decay_rate_max_per_s``,
  the largest |dphi_i/dt| of the degraded wheels (finite differences of the truth; (1 - value) /
  duration for a ramp); ``degraded_max_error_after_lambda``, max |theta_hat_i - phi_i| over the
  degraded wheels from the lambda crossing to t_end (the largest lag once ICL is on);
  ``attitude_error_max_in_holds_after_lambda``, max |sigma_BR| from the lambda crossing on,
  leaving out the first ``HOLD_AFTER_SWITCH_S`` after each guidance switch (the slews' own
  transients), the attitude error a lagging theta_hat costs (null when nothing is left).
- ``wall_time_s``, ``realtime_ratio`` (simulated s per wall s) of the MIL loop.
- ``wheel_outages`` (SIL/HIL): ``[{wheel, from_s, to_s, cause, recovered}]``, the periods the
  flight's telemetry said a wheel was unavailable (:mod:`ground.wheel_outages`). The health
  metrics above leave those rows of that wheel out: the error means, the degraded/healthy
  split (a wheel's truth phi at its last row outside an outage) and the "within" times. A run
  with an outage has ``status`` ``degraded``, and summary.md names the outages.
- ``status``: ``completed``, ``degraded`` (a wheel outage), ``interrupted`` (SIGINT/SIGTERM:
  the report of the periods run until then), ``flight_exited``.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ground.timeseries import TimeSeries

ATT_TOL = 0.01
HOLD_AFTER_SWITCH_S = 300.0     # a slew's transient: settled under ATT_TOL in ~110 s in the journal cases


def _first_persistent(t, ok):
    """First time from which ok stays True to the end (None if not true at the end)."""
    if ok.size == 0 or not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    i = 0 if bad.size == 0 else bad[-1] + 1
    return float(t[i])


def compute_metrics(ts: TimeSeries, lambda_bar: float, settle_s: float, switch_times_s,
                    duration_s: float, baseline: TimeSeries | None = None,
                    max_torque_Nm: float | None = None, exclude=None) -> dict:
    """``exclude``: (rows, n) bool, the rows of each wheel the health metrics leave out (its
    outages, :func:`ground.wheel_outages.outage_mask`); None or all False: every row."""
    if exclude is not None and np.any(exclude):
        return _metrics_without(ts, lambda_bar, settle_s, switch_times_s, duration_s, baseline,
                                max_torque_Nm, np.asarray(exclude, bool))
    t = ts.col("time_s")
    lam = ts.col("lambda_min")
    th = ts.cols("theta_hat")
    phi = ts.cols("phi")
    u = ts.cols("u_cmd", "_Nm")
    s_br = np.linalg.norm(np.column_stack([ts.col(f"sigma_BR{j}") for j in (1, 2, 3)]), axis=1)
    crossed = np.nonzero(lam >= lambda_bar)[0]
    t_lam = float(t[crossed[0]]) if crossed.size else None
    w = t >= (t_lam or 0.0) + settle_s
    deg = phi[-1] < 1.0 - 1e-9
    err = 100.0 * np.abs(th - phi)
    m = {}
    m["lambda_cross_time_s"] = t_lam
    m["lambda_final"] = float(lam[-1])
    m["theta_hat_final"] = [float(v) for v in th[-1]]
    m["phi_final"] = [float(v) for v in phi[-1]]
    m["degraded_wheels"] = [int(i + 1) for i in np.nonzero(deg)[0]]
    m["window_start_s"] = float((t_lam or 0.0) + settle_s)
    if w.any():
        m["mean_error_degraded_pct"] = float(err[w][:, deg].mean()) if deg.any() else None
        m["mean_error_healthy_pct"] = float(err[w][:, ~deg].mean()) if (~deg).any() else None
        m["mean_error_per_wheel_pct"] = [float(v) for v in err[w].mean(axis=0)]
    else:
        m["mean_error_degraded_pct"] = m["mean_error_healthy_pct"] = None
        m["mean_error_per_wheel_pct"] = None
    m["max_torque_degraded_pct"] = None
    m["max_torque_degraded_pct_per_wheel"] = None
    if baseline is not None and deg.any() and w.any():
        ub = baseline.cols("u_cmd", "_Nm")
        wb = baseline.col("time_s") >= m["window_start_s"]
        denom = float(np.abs(ub[wb][:, deg]).max()) if wb.any() else 0.0
        if denom > 0:
            m["max_torque_degraded_pct"] = 100.0 * float(np.abs(u[w][:, deg]).max()) / denom
        if wb.any():
            per = []
            for i in np.nonzero(deg)[0]:
                d_i = float(np.abs(ub[wb][:, i]).max())
                per.append(100.0 * float(np.abs(u[w][:, i]).max()) / d_i if d_i > 0 else None)
            m["max_torque_degraded_pct_per_wheel"] = per
    m["attitude_error_final"] = float(s_br[-1])
    peaks, settles = [], []
    edges = list(switch_times_s) + [duration_s + 1e-9]
    for a, b in zip(edges[:-1], edges[1:]):
        seg = (t >= a) & (t < b)
        if not seg.any():
            continue
        peaks.append(float(s_br[seg].max()))
        ts_ = _first_persistent(t[seg], s_br[seg] < ATT_TOL)
        settles.append(None if ts_ is None else ts_ - a)
    m["switch_times_s"] = [float(v) for v in switch_times_s]
    m["peak_error_after_switch"] = peaks
    m["settle_after_switch_s"] = settles
    if deg.any():
        ok = np.all(np.abs(th[:, deg] - phi[:, deg]) < 0.05, axis=1)
        m["degraded_within_0p05_time_s"] = _first_persistent(t, ok)
        ok = np.all(np.abs(th[:, deg] - phi[:, deg]) < 0.01, axis=1)
        m["degraded_within_0p01_time_s"] = _first_persistent(t, ok)
    else:
        m["degraded_within_0p05_time_s"] = m["degraded_within_0p01_time_s"] = None
    m["max_abs_torque_Nm"] = float(np.abs(u).max())
    m["torque_limit_Nm"] = max_torque_Nm
    m.update(_tracking_metrics(t, th, phi, deg, s_br, t_lam, switch_times_s))
    return m


def _tracking_metrics(t, th, phi, deg, s_br, t_lam, switch_times_s) -> dict:
    """The tracking metrics of a changing health (module docstring)."""
    m = {"degraded_decay_rate_max_per_s": None, "degraded_max_error_after_lambda": None,
         "attitude_error_max_in_holds_after_lambda": None}
    if deg.any() and t.size >= 2:
        m["degraded_decay_rate_max_per_s"] = float(np.max(np.abs(np.diff(phi[:, deg], axis=0))
                                                          / np.diff(t)[:, None]))
    if t_lam is None:
        return m
    after = t >= t_lam
    if deg.any():
        m["degraded_max_error_after_lambda"] = float(np.max(np.abs(th[after][:, deg] - phi[after][:, deg])))
    hold = after.copy()
    for ts_ in switch_times_s:
        hold &= ~((t >= ts_) & (t < ts_ + HOLD_AFTER_SWITCH_S))
    if hold.any():
        m["attitude_error_max_in_holds_after_lambda"] = float(s_br[hold].max())
    return m


def _metrics_without(ts, lambda_bar, settle_s, switch_times_s, duration_s, baseline, max_torque_Nm,
                     exclude) -> dict:
    """compute_metrics with each wheel's ``exclude`` rows left out of the health metrics."""
    m = compute_metrics(ts, lambda_bar, settle_s, switch_times_s, duration_s, baseline, max_torque_Nm)
    t = ts.col("time_s")
    th = ts.cols("theta_hat")
    phi = ts.cols("phi")
    keep = ~exclude
    n = phi.shape[1]
    # degraded: the truth at the wheel's last row outside an outage (none: not judged, healthy)
    phi_end = np.ones(n)
    for i in range(n):
        rows = np.nonzero(keep[:, i])[0]
        if rows.size:
            phi_end[i] = phi[rows[-1], i]
    deg = phi_end < 1.0 - 1e-9
    err = np.where(keep, 100.0 * np.abs(th - phi), np.nan)
    w = t >= m["window_start_s"]
    m["degraded_wheels"] = [int(i + 1) for i in np.nonzero(deg)[0]]

    def mean(a):
        a = a[np.isfinite(a)]
        return float(a.mean()) if a.size else None
    if w.any():
        m["mean_error_degraded_pct"] = mean(err[w][:, deg]) if deg.any() else None
        m["mean_error_healthy_pct"] = mean(err[w][:, ~deg]) if (~deg).any() else None
        m["mean_error_per_wheel_pct"] = [mean(err[w][:, i]) for i in range(n)]
    for tol, key in ((0.05, "degraded_within_0p05_time_s"), (0.01, "degraded_within_0p01_time_s")):
        if not deg.any():
            m[key] = None
            continue
        ok = np.all((np.abs(th - phi) < tol)[:, deg] | exclude[:, deg], axis=1)
        judged = np.any(keep[:, deg], axis=1)
        m[key] = _first_persistent(t[judged], ok[judged])
    m["max_torque_degraded_pct"] = m["max_torque_degraded_pct_per_wheel"] = None   # (MIL baseline only)
    m["health_metrics_exclude"] = "wheel outages (wheel_outages)"
    return m


def not_applicable(m: dict, mode: str = "mil") -> dict:
    """For each metric that is null, the reason it does not apply to this run (shown instead
    of a bare None/dash by the CLI and summary.md)."""
    out = {}
    deg = bool(m.get("degraded_wheels"))
    if m.get("health_metrics_exclude"):       # null because the outages left nothing to judge
        for k in ("mean_error_degraded_pct", "mean_error_healthy_pct", "degraded_within_0p05_time_s"):
            if m.get(k) is None and (k != "mean_error_degraded_pct" or deg):
                out[k] = ("the wheels' rows in the metric window all lie in wheel outages (wheel_outages: "
                          "an unavailable wheel is not an estimate)")
    if m.get("max_torque_degraded_pct") is None:
        if not deg:
            out["max_torque_degraded_pct"] = "no degraded wheel"
        elif mode != "mil":
            out["max_torque_degraded_pct"] = ("no non-adaptive baseline run in SIL/HIL (the ratio needs the "
                                              "same scenario with theta_hat held; run --mode mil)")
        else:
            out["max_torque_degraded_pct"] = "no non-adaptive baseline run (--no-baseline or scenario baseline: false)"
    for k in ("mean_error_degraded_pct", "degraded_within_0p05_time_s"):
        if m.get(k) is None and not deg:
            out[k] = "no degraded wheel"
    if (m.get("mean_error_healthy_pct") is None and m.get("mean_error_per_wheel_pct") is not None
            and "mean_error_healthy_pct" not in out):
        out["mean_error_healthy_pct"] = "no healthy wheel"
    if m.get("lambda_cross_time_s") is None:
        out["lambda_cross_time_s"] = "lambda_min(S_YY) never reached lambda_bar (the ICL term never switched on)"
    if m.get("safe_mode_entries") is None and mode == "mil":
        out["safe_mode_entries"] = "MIL runs the control tasks only; safe mode is the flight service's (SIL/HIL)"
    return out


def _fmt(v, f="{:.3g}"):
    if v is None:
        return "—"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x, f) for x in v) + "]"
    if isinstance(v, float):
        return f.format(v)
    return str(v)


def summary_markdown(name: str, description: str, metrics: dict, reference: dict, effects: str,
                     mode: str = "mil") -> str:
    ref = dict(reference or {})
    na = metrics.get("not_applicable") or {}
    rows = [("λ crosses λ̄ (s)", "lambda_cross_time_s"),
            ("mean estimation error, degraded (%)", "mean_error_degraded_pct"),
            ("mean estimation error, healthy (%)", "mean_error_healthy_pct"),
            ("max torque degraded wheel vs non-adaptive (%)", "max_torque_degraded_pct")]
    has_paper = any(ref.get(k) is not None for _, k in rows)

    def ours(key):
        v = metrics.get(key)
        return f"not applicable ({na[key]})" if v is None and key in na else _fmt(v)

    out = [f"# {name}", "", description, ""]
    out += status_lines(metrics)
    out += [f"Truth effects: {effects}", "",
           "## Journal table 3 metrics (definitions: `ground/report.py` docstring)", "",
           f"Metric window: from {_fmt(metrics.get('window_start_s'))} s to the end of the run.", ""]
    if has_paper:
        out += ["| metric | this run | paper |", "|---|---|---|"]
        for label, key in rows:
            pv = ref.get(key)
            out.append(f"| {label} | {ours(key)} | {_fmt(pv) if pv is not None else 'not reported'} |")
    else:
        out += ["| metric | this run |", "|---|---|"]
        for label, key in rows:
            out.append(f"| {label} | {ours(key)} |")
        out += ["", "The paper reports none of these numbers for this scenario, so there is no paper column."]
    if ref.get("source"):
        out += ["", f"Paper reference: {ref['source']}."]
    out += ["", "## Other results", "",
            f"- θ̂ final: {_fmt(metrics['theta_hat_final'], '{:.4f}')} (truth φ {_fmt(metrics['phi_final'], '{:.3g}')})",
            f"- degraded wheels within 0.05 of the truth from: {ours('degraded_within_0p05_time_s')} s",
            f"- error-MRP peaks after the switches {_fmt(metrics['switch_times_s'])} s: "
            f"{_fmt(metrics['peak_error_after_switch'])}; back under {ATT_TOL} after "
            f"{_fmt(metrics['settle_after_switch_s'])} s",
            f"- final |σ_BR|: {_fmt(metrics['attitude_error_final'])}",
            f"- λ at the end: {_fmt(metrics['lambda_final'])}",
            f"- max |u| commanded: {_fmt(metrics['max_abs_torque_Nm'])} N·m (limit {_fmt(metrics['torque_limit_Nm'])})",
            f"- {mode.upper()} wall time {_fmt(metrics.get('wall_time_s'))} s, real-time ratio "
            f"{_fmt(metrics.get('realtime_ratio'), '{:.0f}')}×",
            ""]
    return "\n".join(out)


def status_lines(metrics: dict) -> list[str]:
    """summary.md's word on how the run ended, unless it simply completed: degraded (the wheel
    outages named), interrupted (by which signal, at what time), the flight exited."""
    from ground.wheel_outages import describe
    st = metrics.get("status")
    out = []
    if st == "interrupted":
        out.append(f"**Status: interrupted** by {metrics.get('interrupted_by', 'a signal')} at "
                   f"t = {_fmt(metrics.get('time_reached_s'), '{:.1f}')} s of the planned "
                   f"{_fmt(metrics.get('planned_duration_s'), '{:.1f}')} s: the results below are those "
                   f"of the periods run until then.")
    elif st == "degraded":
        out.append("**Status: degraded**: the run went to its end, but with wheel outages.")
    elif st == "flight_exited":
        out.append(f"**Status: flight_exited**: the flight service exited (code "
                   f"{metrics.get('flight_exit_code')}) before the end of the run.")
    if metrics.get("wheel_outages"):
        out.append(f"Wheel outages (the health metrics leave them out): {describe(metrics['wheel_outages'])}.")
    return out + [""] if out else []


def plots(ts: TimeSeries, out_dir: Path, lambda_bar: float, baseline: TimeSeries | None = None,
          title: str = "") -> list[str]:
    """The journal's figures for one run, each titled ``title: what``: error MRP (log scale,
    with the 0.01 settling line), body rates, wheel speeds, lambda with lambda_bar, theta_hat
    with the truth, torques (and the non-adaptive baseline's)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = ts.col("time_s")
    n = ts.n
    files = []
    pre = f"{title}: " if title else ""

    def save(fig, ax, name, what):
        ax.set_title(pre + what, fontsize=10)
        fig.tight_layout()
        p = out_dir / name
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(name)

    fig, ax = plt.subplots(figsize=(7, 3.5))
    s_br = np.column_stack([ts.col(f"sigma_BR{j}") for j in (1, 2, 3)])
    for j in range(3):
        ax.semilogy(t, np.maximum(np.abs(s_br[:, j]), 1e-12), lw=0.8, label=f"|σ_BR,{j + 1}|")
    ax.semilogy(t, np.maximum(np.linalg.norm(s_br, axis=1), 1e-12), color="k", lw=1.0, label="|σ_BR|")
    ax.axhline(ATT_TOL, color="r", ls="--", lw=1, label=f"{ATT_TOL} (settled)")
    ax.set_ylim(1e-9, 2.0)
    ax.set_xlabel("t (s)"); ax.set_ylabel("error MRP"); ax.legend(fontsize=7, ncol=5); ax.grid(alpha=.3, which="both")
    save(fig, ax, "error_mrp.png", "attitude error MRP σ_BR (log scale)")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for c in "xyz":
        ax.plot(t, ts.col(f"omega_BN_B_{c}"), label=f"ω_{c}")
    ax.set_xlabel("t (s)"); ax.set_ylabel("body rate (rad/s)"); ax.legend(); ax.grid(alpha=.3)
    save(fig, ax, "body_rates.png", "body rates ω_BN (body frame)")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for i in range(n):
        ax.plot(t, ts.col(f"Omega{i + 1}_rad_s"), label=f"Ω_{i + 1}")
    ax.set_xlabel("t (s)"); ax.set_ylabel("wheel speed (rad/s)"); ax.legend(); ax.grid(alpha=.3)
    save(fig, ax, "wheel_speeds.png", "wheel speeds")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    lam = ts.col("lambda_min")
    ax.semilogy(t, np.maximum(lam, 1e-16), label="λ_min(S_YY)")
    ax.axhline(lambda_bar, color="k", ls="--", label="λ̄")
    ax.set_xlabel("t (s)"); ax.set_ylabel("λ"); ax.legend(); ax.grid(alpha=.3)
    save(fig, ax, "lambda.png", "finite excitation λ_min(S_YY) and the threshold λ̄")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for i in range(n):
        l, = ax.plot(t, ts.col(f"theta_hat{i + 1}"), label=f"θ̂_{i + 1}")
        ax.plot(t, ts.col(f"phi{i + 1}"), ls="--", color=l.get_color(), lw=1)
    ax.set_xlabel("t (s)"); ax.set_ylabel("health (θ̂ solid, truth dashed)"); ax.legend(); ax.grid(alpha=.3)
    save(fig, ax, "theta_hat.png", "health estimates θ̂ and the truth φ")
    fig, axs = plt.subplots(2 if baseline is not None else 1, 1, figsize=(7, 6 if baseline is not None else 3.5),
                            sharex=True, squeeze=False)
    for i in range(n):
        axs[0, 0].plot(t, 1e3 * ts.col(f"u_cmd{i + 1}_Nm"), label=f"u_{i + 1}")
    axs[0, 0].set_ylabel("u, adaptive (mN·m)"); axs[0, 0].legend(); axs[0, 0].grid(alpha=.3)
    if baseline is not None:
        tb = baseline.col("time_s")
        for i in range(n):
            axs[1, 0].plot(tb, 1e3 * baseline.col(f"u_cmd{i + 1}_Nm"), label=f"u_{i + 1}")
        axs[1, 0].set_ylabel("u, non-adaptive (mN·m)"); axs[1, 0].grid(alpha=.3)
    axs[-1, 0].set_xlabel("t (s)")
    save(fig, axs[0, 0], "torques.png", "commanded wheel torques" + (" (top: adaptive, bottom: non-adaptive)"
                                                                    if baseline is not None else ""))
    return files


def write_report(out_dir: str | Path, sc, ts: TimeSeries, wall_time_s: float, realtime_ratio: float,
                 switch_times_s, baseline: TimeSeries | None = None, make_plots: bool = True,
                 mode: str = "mil", status: dict | None = None, wheel_outages: list | None = None) -> dict:
    """``status``: keys that say how the run ended (``status``, ``interrupted_by``, ...), put in
    the metrics before summary.md is written; ``wheel_outages``: the SIL run's, left out of the
    health metrics."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    exclude = None
    if wheel_outages:
        from ground.wheel_outages import outage_mask
        exclude = outage_mask(ts.col("time_s"), wheel_outages, ts.n)
    m = compute_metrics(ts, sc.controller.lambda_bar, sc.file.metrics.settle_s, switch_times_s,
                        sc.file.duration_s, baseline, sc.satellite.wheels.max_torque_Nm, exclude=exclude)
    if wheel_outages is not None:
        m["wheel_outages"] = list(wheel_outages)
    if status:
        m.update(status)
    m["wall_time_s"] = float(wall_time_s)
    m["realtime_ratio"] = float(realtime_ratio)
    m["scenario"] = sc.file.name
    ts.write_csv(out / "timeseries.csv")
    if baseline is not None:
        baseline.write_csv(out / "timeseries_baseline.csv")
    from ground.effects import TruthEffects
    eff = TruthEffects(sc.file.truth_effects, sc.n_wheels).describe()
    m["truth_effects"] = eff
    m["mode"] = mode
    m["not_applicable"] = not_applicable(m, mode)
    m["plots"] = (plots(ts, out, sc.controller.lambda_bar, baseline, title=f"{sc.file.name} ({mode.upper()})")
                  if make_plots else [])
    (out / "metrics.json").write_text(json.dumps(m, indent=2, allow_nan=False, default=_json_default) + "\n")
    (out / "summary.md").write_text(summary_markdown(sc.file.name, sc.file.description, m, sc.file.reference, eff,
                                                         mode=mode))
    return m


def _json_default(o):
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    raise TypeError(type(o))
