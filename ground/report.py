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
    m["duration_s"] = float(t[-1]) if t.size else 0.0
    m["lambda_bar"] = float(lambda_bar)
    m["theta_hat_max_error_final"] = float(np.max(np.abs(th[-1] - phi[-1])))
    # the degraded wheels' error where the window starts and at the end: is it still decaying?
    m["error_degraded_pct_window_start"] = (float(err[w][0, deg].mean()) if deg.any() and w.any() else None)
    m["error_degraded_pct_final"] = float(err[-1, deg].mean()) if deg.any() else None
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


def plain_s(v) -> str:
    """A time as a reader writes it: ``1480 s``, ``745.1 s``, ``0.25 s`` (no exponent)."""
    if v is None:
        return "—"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(plain_s(x).removesuffix(" s") for x in v) + "] s"
    v = float(v)
    if not math.isfinite(v):
        return f"{v} s"
    txt = f"{v:.1f}" if abs(v) >= 1.0 else f"{v:.3g}"
    return (txt[:-2] if txt.endswith(".0") else txt) + " s"


def md_cell(text) -> str:
    """A Markdown table cell: ``|`` escaped (``|σ_BR|`` would end the cell), no line breaks."""
    return str(text).replace("\\|", "|").replace("|", "\\|").replace("\n", " ")


# a window shorter than this makes a time mean over it mean little (a few periods of the
# slowest dynamics the metrics look at: the slews take ~100 s to settle)
SHORT_WINDOW_S = 300.0

# reference checks of the scenario file's ``reference`` (besides the journal's table 3):
# reference key -> (what, the metric it bounds, at most)
REFERENCE_BOUNDS = {
    "theta_hat_max_error_final": ("max over the wheels of |θ̂ − φ| at the end", "theta_hat_max_error_final"),
}


def reference_verdicts(metrics: dict, reference: dict, duration_s: float | None = None) -> list[tuple[str, str]]:
    """``[(what, verdict)]`` for each checkable reference: "met: 0.037 ≤ 0.04" / "not met: …";
    a reference stated at a time the run does not reach is "not judged" with the reason."""
    ref = dict(reference or {})
    out = []
    at = ref.get("at_s")
    for key, (what, mkey) in REFERENCE_BOUNDS.items():
        if ref.get(key) is None:
            continue
        bound = float(ref[key])
        what_at = what + (f" (by {plain_s(at)})" if at is not None else "")
        v = metrics.get(mkey)
        if at is not None and duration_s is not None and duration_s + 1e-6 < float(at):
            out.append((what_at, f"not judged: the run ends at {plain_s(duration_s)}, the reference is at "
                                 f"{plain_s(at)} (ours at the end: {_fmt(v, '{:.3g}')})"))
        elif v is None:
            out.append((what_at, "not judged: the run gives no value"))
        else:
            ok = v <= bound
            out.append((what_at, f"{'met' if ok else 'not met'}: {v:.3g} {'≤' if ok else '>'} {bound:g}"))
    return out


def journal_verdict(key: str, ours, journal) -> str:
    """One cell: whether ours meets the journal's number by the stated tolerance, with the
    numbers and the ratio ours / journal (``ground.paper_report.TOLERANCES``)."""
    from ground.paper_report import TOLERANCES
    if journal is None:
        return "not judged (the paper does not report it)"
    if ours is None:
        return "not judged (no value in this run)"
    if key not in TOLERANCES or TOLERANCES[key][2] is None:
        return "not judged (no tolerance stated)"
    _, tol, check = TOLERANCES[key]
    ok = bool(check(ours, journal))
    word = "met" if ok else "not met"
    if key == "lambda_cross_time_s":
        return f"{word}: {plain_s(ours)}, {plain_s(abs(ours - journal))} from the journal's ({tol})"
    ratio = f" ({ours / journal:.2g}× the journal's)" if journal else ""
    return f"{word}: {ours:.3g} {'≤' if ok else '>'} {journal:g}{ratio}"


def _why_degraded_above_healthy(m: dict) -> str | None:
    """The one-line reason when the degraded wheels' mean error is above the healthy wheels'
    (the journal's table has it the other way round)."""
    d, h = m.get("mean_error_degraded_pct"), m.get("mean_error_healthy_pct")
    a, e = m.get("error_degraded_pct_window_start"), m.get("error_degraded_pct_final")
    if d is None or h is None or d <= h or a is None or e is None:
        return None
    if a > e:
        return (f"Why the degraded wheels' error is above the healthy wheels': their estimate is still converging "
                f"inside the window ({a:.3g} % at its start, {e:.3g} % at the end), and the time mean keeps that "
                f"tail.")
    return (f"The degraded wheels' error is above the healthy wheels' and not decaying in the window "
            f"({a:.3g} % at its start, {e:.3g} % at the end): the estimate has settled off the truth.")


def window_warning(metrics: dict) -> str | None:
    """What is wrong with the metric window, if anything: empty, or under SHORT_WINDOW_S."""
    w0, duration = metrics.get("window_start_s"), metrics.get("duration_s")
    if w0 is None or duration is None:
        return None
    span = duration - w0
    if span <= 0:
        return (f"the run ends before the metric window starts ({plain_s(duration)} < {plain_s(w0)}): "
                "there are no mean errors; run the scenario's full duration.")
    if span < SHORT_WINDOW_S:
        return (f"the metric window is only {plain_s(span)} long (under {plain_s(SHORT_WINDOW_S)}): the mean "
                "errors over it mean little; run the scenario's full duration.")
    return None


def summary_markdown(name: str, description: str, metrics: dict, reference: dict, effects: str,
                     mode: str = "mil") -> str:
    ref = dict(reference or {})
    na = metrics.get("not_applicable") or {}
    rows = [("λ crosses λ̄", "lambda_cross_time_s"),
            ("mean estimation error, degraded (%)", "mean_error_degraded_pct"),
            ("mean estimation error, healthy (%)", "mean_error_healthy_pct"),
            ("max torque degraded wheel vs non-adaptive (%)", "max_torque_degraded_pct")]
    has_paper = any(ref.get(k) is not None for _, k in rows)

    def ours(key):
        v = metrics.get(key)
        if v is None and key in na:
            return f"not applicable ({na[key]})"
        return plain_s(v) if key.endswith("_s") else _fmt(v)

    duration = metrics.get("duration_s")
    w0 = metrics.get("window_start_s")
    heading = ("Ours beside the journal's table 3" if has_paper else "Health-estimation metrics")
    out = [f"# {name}", "", description, ""]
    out += status_lines(metrics)
    out += [f"Truth effects: {effects}", "",
           f"## {heading}", "", "Definitions: the docstring of `ground/report.py`.", "",
           f"Metric window: from {plain_s(w0)} to the end of the run"
           + (f" ({plain_s(duration)})." if duration is not None else "."), ""]
    warning = window_warning(metrics)
    if warning:
        out += [f"**Warning**: {warning}", ""]
    if has_paper:
        out += ["| metric | this run | paper | verdict |", "|---|---|---|---|"]
        for label, key in rows:
            pv = ref.get(key)
            paper = (plain_s(pv) if key.endswith("_s") else _fmt(pv)) if pv is not None else "not reported"
            out.append(f"| {md_cell(label)} | {md_cell(ours(key))} | {md_cell(paper)} | "
                       f"{md_cell(journal_verdict(key, metrics.get(key), pv))} |")
    else:
        out += ["| metric | this run |", "|---|---|"]
        for label, key in rows:
            out.append(f"| {md_cell(label)} | {md_cell(ours(key))} |")
        out += ["", "The paper reports none of these numbers for this scenario, so there is no paper column."]
    why = _why_degraded_above_healthy(metrics)
    if why:
        out += ["", why]
    verdicts = reference_verdicts(metrics, ref, duration)
    if verdicts:
        out += ["", "| reference | verdict |", "|---|---|"]
        out += [f"| {md_cell(w)} | {md_cell(v)} |" for w, v in verdicts]
    if ref.get("source"):
        out += ["", f"Reference: {ref['source']}."]
    out += ["", "## Other results", "",
            f"- θ̂ final: {_fmt(metrics['theta_hat_final'], '{:.4f}')} (truth φ {_fmt(metrics['phi_final'], '{:.3g}')})",
            f"- degraded wheels within 0.05 of the truth from: {ours('degraded_within_0p05_time_s')}",
            f"- error-MRP peaks after the switches at {plain_s(metrics['switch_times_s'])}: "
            f"{_fmt(metrics['peak_error_after_switch'])}; back under {ATT_TOL} after "
            f"{plain_s(metrics['settle_after_switch_s'])}",
            f"- final |σ_BR|: {_fmt(metrics['attitude_error_final'])}",
            f"- λ at the end: {_fmt(metrics['lambda_final'])} {LAMBDA_UNIT} (λ̄ = "
            f"{_fmt(metrics.get('lambda_bar'))} {LAMBDA_UNIT})",
            f"- max |u| commanded: {_fmt(metrics['max_abs_torque_Nm'])} N·m (limit {_fmt(metrics['torque_limit_Nm'])} N·m)",
            f"- {mode.upper()} wall time {plain_s(metrics.get('wall_time_s'))}, real-time ratio "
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
                   f"t = {plain_s(metrics.get('time_reached_s'))} of the planned "
                   f"{plain_s(metrics.get('planned_duration_s'))}: the results below are those "
                   f"of the periods run until then.")
    elif st == "degraded":
        out.append("**Status: degraded**: the run went to its end, but with wheel outages.")
    elif st == "flight_exited":
        out.append(f"**Status: flight_exited**: the flight service exited (code "
                   f"{metrics.get('flight_exit_code')}) before the end of the run.")
    if metrics.get("wheel_outages"):
        out.append(f"Wheel outages (the health metrics leave them out): {describe(metrics['wheel_outages'])}.")
    return out + [""] if out else []


LAMBDA_UNIT = "N²·m²·s²"       # S_YY = Σ 𝒴ᵢᵀ𝒴ᵢ, 𝒴 = ∫ G diag(u) dτ in N·m·s


def figures(ts: TimeSeries, lambda_bar: float, baseline: TimeSeries | None = None, title: str = "",
            events=None, torque_limit_Nm: float | None = None) -> dict:
    """The journal's figures for one run, ``{file name: Figure}``, each titled ``title: what``
    and with the run's events marked (:mod:`ground.plotting`): error MRP (log scale, with the
    0.01 settling line), body rates, wheel speeds, λ with λ̄ (its value), θ̂ with the truth φ
    (both in the legend), commanded torques with the torque limit (and the non-adaptive
    baseline's)."""
    from ground import plotting as gp
    plt = gp.pyplot()

    t = ts.col("time_s")
    n = ts.n
    figs = {}
    pre = f"{title}: " if title else ""

    def done(fig, ax, name, what, legend_kw=None):
        ax.set_title(pre + what, fontsize=10)
        gp.legend(ax, **(legend_kw or {}))
        figs[name] = fig

    fig, ax = plt.subplots(figsize=(7, 3.5))
    s_br = np.column_stack([ts.col(f"sigma_BR{j}") for j in (1, 2, 3)])
    for j in range(3):
        ax.semilogy(t, np.maximum(np.abs(s_br[:, j]), 1e-12), lw=0.8, label=f"|σ_BR,{j + 1}|")
    ax.semilogy(t, np.maximum(np.linalg.norm(s_br, axis=1), 1e-12), color="k", lw=1.0, label="|σ_BR|")
    ax.axhline(ATT_TOL, color="r", ls="--", lw=1, label=f"{ATT_TOL} (settled)")
    ax.set_ylim(1e-9, 2.0)
    gp.mark_events(ax, events)
    gp.time_axis(ax)
    ax.set_ylabel(gp.label("error MRP |σ_BR|", "-"))
    done(fig, ax, "error_mrp.png", "attitude error MRP σ_BR (log scale)", {"ncol": 4})
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for c in "xyz":
        ax.plot(t, ts.col(f"omega_BN_B_{c}"), label=f"ω_{c}")
    gp.mark_events(ax, events)
    gp.time_axis(ax)
    ax.set_ylabel(gp.label("body rate ω_BN", "rad/s"))
    done(fig, ax, "body_rates.png", "body rates ω_BN (body frame)", {"ncol": 3})
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for i in range(n):
        ax.plot(t, ts.col(f"Omega{i + 1}_rad_s"), label=f"Ω_{i + 1}")
    gp.mark_events(ax, events)
    gp.time_axis(ax)
    ax.set_ylabel(gp.label("wheel speed Ω", "rad/s"))
    done(fig, ax, "wheel_speeds.png", "wheel speeds", {"ncol": 3})
    fig, ax = plt.subplots(figsize=(7, 3.5))
    lam = ts.col("lambda_min")
    ax.semilogy(t, np.maximum(lam, 1e-16), label="λ_min(S_YY)")
    ax.axhline(lambda_bar, color="k", ls="--", label=f"λ̄ = {lambda_bar:.3g} {LAMBDA_UNIT}")
    gp.mark_events(ax, events)
    gp.time_axis(ax)
    ax.set_ylabel(gp.label("λ_min(S_YY)", LAMBDA_UNIT))
    done(fig, ax, "lambda.png", "finite excitation λ_min(S_YY) and the threshold λ̄")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for i in range(n):
        line, = ax.plot(t, ts.col(f"theta_hat{i + 1}"), label=f"θ̂_{i + 1}")
        ax.plot(t, ts.col(f"phi{i + 1}"), ls="--", color=line.get_color(), lw=1,
                label=f"φ_{i + 1} (truth)")
    gp.mark_events(ax, events)
    gp.time_axis(ax)
    ax.set_ylabel(gp.label("health θ̂, φ", "-"))
    done(fig, ax, "theta_hat.png", "health estimates θ̂ (solid) and the truth φ (dashed)", {"ncol": 3})
    fig, axs = plt.subplots(2 if baseline is not None else 1, 1, figsize=(7, 6 if baseline is not None else 3.5),
                            sharex=True, squeeze=False)
    for i in range(n):
        axs[0, 0].plot(t, 1e3 * ts.col(f"u_cmd{i + 1}_Nm"), label=f"u_{i + 1}")
    if baseline is not None:
        tb = baseline.col("time_s")
        for i in range(n):
            axs[1, 0].plot(tb, 1e3 * baseline.col(f"u_cmd{i + 1}_Nm"), label=f"u_{i + 1}")
        axs[0, 0].set_ylabel(gp.label("u, adaptive", "mN·m"))
        axs[1, 0].set_ylabel(gp.label("u, non-adaptive", "mN·m"))
    else:
        axs[0, 0].set_ylabel(gp.label("u commanded", "mN·m"))
    for k, a in enumerate(axs[:, 0]):
        if torque_limit_Nm:
            for sgn in (1.0, -1.0):
                a.axhline(sgn * 1e3 * torque_limit_Nm, color="k", lw=0.8, ls="--",
                          label=f"limit ±{1e3 * torque_limit_Nm:g} mN·m" if sgn > 0 else "_nolegend_",
                          gid="torque_limit")
        gp.mark_events(a, events, legend=(k == 0), text=(k == 0))
        gp.time_axis(a, bottom=(k == len(axs) - 1))
    if baseline is not None:
        gp.legend(axs[1, 0], ncol=3)
    done(fig, axs[0, 0], "torques.png", "commanded wheel torques" + (" (top: adaptive, bottom: non-adaptive)"
                                                                  if baseline is not None else ""), {"ncol": 3})
    return figs


def plots(ts: TimeSeries, out_dir: Path, lambda_bar: float, baseline: TimeSeries | None = None,
          title: str = "", events=None, torque_limit_Nm: float | None = None) -> list[str]:
    """:func:`figures` written to ``out_dir``; returns the file names."""
    from ground.plotting import save_all
    return save_all(figures(ts, lambda_bar, baseline, title, events, torque_limit_Nm), out_dir)


def write_report(out_dir: str | Path, sc, ts: TimeSeries, wall_time_s: float, realtime_ratio: float,
                 switch_times_s, baseline: TimeSeries | None = None, make_plots: bool = True,
                 mode: str = "mil", events=None, status: dict | None = None,
                 wheel_outages: list | None = None) -> dict:
    """Metrics, time series, summary.md and (``make_plots``) the plots of one run; ``events``
    (:class:`ground.run_events.RunEvents`) are the marks on the plots, by default those the
    time series and the scenario give (switches, λ crossing, faults, eclipse). ``status``: keys
    that say how the run ended (``status``, ``interrupted_by``, ...), put in the metrics before
    summary.md is written; ``wheel_outages``: the SIL run's, left out of the health metrics."""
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
    m["metric_window_warning"] = window_warning(m)
    if make_plots and events is None:
        from ground.run_events import from_run
        events = from_run(ts, sc, switch_times_s)
    m["plots"] = (plots(ts, out, sc.controller.lambda_bar, baseline, title=f"{sc.file.name} ({mode.upper()})",
                        events=events, torque_limit_Nm=sc.satellite.wheels.max_torque_Nm)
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
