"""The SIL/HIL part of the report: link health, estimation, wheels, timing.

Adds to the MIL report (:func:`ground.report.write_report`, same metrics and plots):

- ``metrics.json`` keys: ``mode``, ``hil_step``, ``wheel_feedback`` (= ``feedback_method``),
  ``effectiveness_true`` (per wheel, the torque the emulated wheel delivered over the torque
  commanded, least squares over the last 600 s, from the emulator's truth log; with
  ``effectiveness_true_after_events`` the same from the emulator's last scheduled event to the
  end, and ``command_rms_last_600_s_Nm`` to judge how well the last 600 s condition it), ``estimator``,
  ``realtime_ratio`` (simulated seconds per wall second of the whole closed loop, both
  processes), ``safe_mode_entries`` (flight side, from its telemetry), ``rejected_packets``
  (``flight``: rejected by the flight's link; ``ground``: by the ground's), ``sequence``
  (contiguity of the sequence numbers both ways: gaps and reorderings),
  ``estimation_error`` (attitude error angle of the MEKF in degrees: RMS, max, and the same
  for |omega_hat - omega| in rad/s), ``wheel_speed_tracking`` (RMS of measured minus
  commanded wheel speed, rad/s), ``parallel_check`` (max |du| N·m and |dtheta| between the
  flight controller and the ground's copy on the same inputs), ``flight_timing`` (the
  service's final timing summary: per task execution time and per rate group start latency,
  µs), ``flight_exit_code``, ``answer_latency_ms`` (wall time from sending an estimate to
  the arrival of its answer at the ground's socket, the kernel's receive time stamp, in
  lockstep; to the end of the period's receive window under real-time pacing: median,
  p99, max), ``flight_wheel_events`` (the flight's own ``wheel_lost`` / ``wheel_recovered``
  events from its log: wheel, node, t_s, cause; SIL only, where the service's log is ours).
- plots: ``wheel_speeds_sil.png`` (commanded, simulated, measured), ``estimation_error.png``,
  ``timing_histogram.png`` (controller execution time per control step as reported in the
  telemetry, and the round-trip answer latency).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def _col(res, name):
    return res.extra[:, res.extra_names.index(name)]


def _cols(res, prefix, n):
    return np.column_stack([_col(res, f"{prefix}{i + 1}") for i in range(n)])


def _seq_stats(seqs) -> dict:
    a = np.asarray(seqs, dtype=np.int64)
    if a.size < 2:
        return {"count": int(a.size), "gaps": 0, "reordered": 0, "contiguous": True}
    d = np.diff(a)
    return {"count": int(a.size), "gaps": int(np.sum(d > 1)), "reordered": int(np.sum(d < 1)),
            "contiguous": bool(np.all(d == 1))}


def final_timing(events: list[dict]) -> dict | None:
    for ev in reversed(events):
        if ev.get("event") == "timing_summary" and ev.get("final"):
            return ev
    for ev in reversed(events):
        if ev.get("event") == "timing_summary":
            return ev
    return None


def sil_metrics(res, sc) -> dict:
    n = sc.n_wheels
    t = res.ts.col("time_s")
    om_meas = _cols(res, "Omega_meas", n)
    om_cmd = _cols(res, "Omega_cmd", n)
    att = _col(res, "att_est_err_deg")
    rate = _col(res, "rate_est_err_rad_s")
    safe = _col(res, "safe_mode")
    last = res.last_tlm
    timing = final_timing(res.flight_events)
    lat = res.answer_latency_s * 1e3
    flight_counters = None
    for ev in reversed(res.flight_events):
        if ev.get("event") == "link_counters":
            flight_counters = {k: v for k, v in ev.items() if k not in ("event", "timestamp", "level", "logger")}
            break
    m = {
        "mode": "sil" if res.opts.flight is None else "hil",
        "hil_step": res.opts.hil_step,
        "wheel_feedback": res.opts.wheel_feedback,
        "feedback_method": res.opts.wheel_feedback,
        # per wheel, delivered / commanded torque over the last 600 s (emulator truth log)
        "effectiveness_true": getattr(res, "effectiveness_true", None),
        **(getattr(res, "effectiveness_extra", None) or {}),
        "estimator": res.estimator,
        "realtime_ratio": float(res.realtime_ratio),
        "safe_mode_entries": int(last.safe_entries) if last is not None else None,
        "safe_mode_samples": int(np.nansum(safe > 0)),
        "rejected_packets": {"flight": int(last.rejected_total) if last is not None else None,
                             "ground": int(res.link_counters.get("rejected_total", 0)),
                             "flight_by_reason": flight_counters,
                             "ground_by_reason": res.link_counters},
        "sequence": {"ground_to_flight": _seq_stats(res.est_seqs),
                     "flight_to_ground": _seq_stats(res.telemetry_seqs)},
        "estimation_error": {"attitude_rms_deg": float(np.sqrt(np.nanmean(att ** 2))),
                             "attitude_max_deg": float(np.nanmax(att)),
                             "rate_rms_rad_s": float(np.sqrt(np.nanmean(rate ** 2))),
                             "rate_max_rad_s": float(np.nanmax(rate))},
        "wheel_speed_tracking_rms_rad_s": [float(np.sqrt(np.nanmean((om_meas[1:, i] - om_cmd[:-1, i]) ** 2)))
                                           for i in range(n)],
        "parallel_check": {"max_abs_du_Nm": float(np.nanmax(_col(res, "parallel_du_Nm"))),
                           "max_abs_dtheta": float(np.nanmax(_col(res, "parallel_dtheta")))},
        "answer_latency_ms": {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)),
                              "max": float(np.max(lat))},
        "flight_exit_code": res.flight_exit_code,
        "flight_timing": ({k: v for k, v in timing.items() if k in ("counters", "ticks", "missed_ticks", "slips")}
                          if timing else None),
        "duration_s": float(t[-1]) if t.size else 0.0,
        "flight_wheel_events": [{k: ev.get(k) for k in ("event", "wheel", "node", "t_s", "cause") if k in ev}
                                for ev in res.flight_events if ev.get("event") in ("wheel_lost", "wheel_recovered")],
    }
    ecl = _in_eclipse(sc, t)
    if ecl is not None and ecl.any():       # the same error while the sun sensor is blind
        m["estimation_error"]["attitude_rms_eclipse_deg"] = float(np.sqrt(np.nanmean(att[ecl] ** 2)))
        m["estimation_error"]["attitude_max_eclipse_deg"] = float(np.nanmax(att[ecl]))
        m["estimation_error"]["eclipse_fraction"] = float(ecl.mean())
    health = getattr(res, "estimator_health", None)
    if health is not None:                  # --estimator flight: the on-board filter's health
        m["estimator_health"] = health
    return m


def _in_eclipse(sc, t) -> np.ndarray | None:
    """Per row, whether the spacecraft is in the Earth's shadow (the ground's environment model:
    the sun sensor gives no sample there)."""
    from ground.environment import Environment, EnvironmentConfig
    from ground.orbit import orbit_rv
    ecfg = getattr(sc, "environment", None) or EnvironmentConfig()
    if not ecfg.eclipse or not t.size:
        return None
    env = Environment(ecfg)
    el = sc.file.orbit.elements()
    r, v = np.zeros(3), np.zeros(3)
    out = np.zeros(t.size, dtype=bool)
    for i, ti in enumerate(t):
        orbit_rv(float(ti), el, r, v)
        out[i] = not env.sun_visible(r)
    return out


def sil_figures(res, sc, events=None) -> dict:
    """The SIL/HIL figures, ``{file name: Figure}``, the time plots with the run's events marked
    (:mod:`ground.plotting`): per wheel the commanded, simulated and measured speed (three
    curves on top of each other) above a residual panel (measured − commanded, simulated −
    commanded); the estimation error; the controller execution time and the round trip (log
    axes: both span decades)."""
    from ground import plotting as gp
    plt = gp.pyplot()

    n = sc.n_wheels
    t = res.ts.col("time_s")
    figs = {}
    fig, axes = plt.subplots(2 * n, 1, figsize=(9, 2.6 * n), sharex=True, squeeze=False,
                             gridspec_kw={"height_ratios": [2.2, 1.0] * n})
    om_sim = res.ts.cols("Omega", "_rad_s")
    om_meas = _cols(res, "Omega_meas", n)
    om_cmd = _cols(res, "Omega_cmd", n)
    for i in range(n):
        ax, rx = axes[2 * i, 0], axes[2 * i + 1, 0]
        ax.plot(t, om_cmd[:, i], lw=1.0, label="commanded")
        ax.plot(t, om_sim[:, i], lw=1.0, ls="--", label="simulated")
        ax.plot(t, om_meas[:, i], lw=0.7, alpha=0.8, label="measured (drive)")
        ax.set_ylabel(gp.label(f"Ω{i + 1}", "rad/s"))
        rx.plot(t, om_meas[:, i] - om_cmd[:, i], lw=0.7, color="tab:green", label="measured − commanded")
        rx.plot(t, om_sim[:, i] - om_cmd[:, i], lw=0.7, ls="--", color="tab:orange", label="simulated − commanded")
        rx.axhline(0.0, color="k", lw=0.5)
        # scaled to the 99th percentile: the spin-up transient would flatten the rest
        res_abs = np.abs(np.concatenate([om_meas[:, i] - om_cmd[:, i], om_sim[:, i] - om_cmd[:, i]]))
        res_abs = res_abs[np.isfinite(res_abs)]
        if res_abs.size:
            lim = 1.2 * max(float(np.percentile(res_abs, 99)), 1e-6)
            rx.set_ylim(-lim, lim)
        rx.set_ylabel(gp.label(f"ΔΩ{i + 1}", "rad/s"))
        gp.mark_events(ax, events, legend=(i == 0), text=(i == 0))
        gp.mark_events(rx, events, legend=False, text=False)
        gp.time_axis(ax, bottom=False)
        gp.time_axis(rx, bottom=(i == n - 1))
    gp.legend(axes[0, 0], ncol=4)
    gp.legend(axes[1, 0], ncol=2)
    fig.suptitle(f"{sc.file.name}: wheel speeds, commanded, simulated, measured, and their residuals")
    figs["wheel_speeds_sil.png"] = fig

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    a1.semilogy(t, np.maximum(_col(res, "att_est_err_deg"), 1e-6), lw=0.8, label="attitude estimate error")
    a1.set_ylabel(gp.label("attitude error", "deg"))
    a2.semilogy(t, np.maximum(_col(res, "rate_est_err_rad_s"), 1e-9), lw=0.8, label="|ω̂ − ω|")
    a2.set_ylabel(gp.label("|ω̂ − ω|", "rad/s"))
    gp.mark_events(a1, events)
    gp.mark_events(a2, events, legend=False, text=False)
    gp.time_axis(a1, bottom=False)
    gp.time_axis(a2)
    gp.legend(a1, ncol=3)
    fig.suptitle(f"{sc.file.name}: estimation error ({res.estimator})")
    figs["estimation_error.png"] = fig

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ex = _col(res, "ctrl_exec_last_us")
    ex = ex[np.isfinite(ex) & (ex > 0)]
    if ex.size:
        a1.hist(ex, bins=_log_bins(ex))
        a1.set_xscale("log")
        a1.set_yscale("log")
    a1.set_xlabel(gp.label("controller execution time", "µs"))
    a1.set_ylabel(gp.label("control steps", "count"))
    a1.set_title(f"median {np.median(ex):.1f} µs, max {np.max(ex):.1f} µs" if ex.size else "no data")
    lat = res.answer_latency_s * 1e3
    lat = lat[np.isfinite(lat) & (lat > 0)]
    if lat.size:
        a2.hist(lat, bins=_log_bins(lat))
        a2.set_xscale("log")
        a2.set_yscale("log")
    a2.set_xlabel(gp.label("estimate → answer round trip", "ms"))
    a2.set_ylabel(gp.label("periods", "count"))
    a2.set_title(f"median {np.median(lat):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms" if lat.size else "no data")
    for a in (a1, a2):
        a.grid(alpha=0.3, which="both")
    fig.suptitle(f"{sc.file.name}: controller execution time and link round trip (log axes)")
    figs["timing_histogram.png"] = fig
    return figs


def _log_bins(x, n: int = 60):
    lo = max(float(np.min(x)), 1e-3)
    hi = max(float(np.max(x)) * 1.01, lo * 1.1)
    return np.logspace(np.log10(lo), np.log10(hi), n)


def sil_events(res, sc, metrics: dict | None = None):
    """The run's events with what only SIL/HIL knows: safe-mode intervals and wheel outages."""
    from ground.run_events import from_run
    return from_run(res.ts, sc, res.switch_times_s, res.extra, res.extra_names, metrics=metrics)


def sil_plots(res, sc, out: Path, events=None) -> list[str]:
    from ground.plotting import save_all
    return save_all(sil_figures(res, sc, events if events is not None else sil_events(res, sc)), out)


def write_sil_report(out_dir, sc, res, base_metrics: dict, make_plots: bool = True) -> dict:
    out = Path(out_dir)
    m = dict(base_metrics)
    m.update(sil_metrics(res, sc))
    m["wall_time_s"] = float(res.wall_time_s)
    from ground.report import not_applicable
    m["not_applicable"] = not_applicable(m, m["mode"])
    if make_plots:
        ev = sil_events(res, sc, m)
        if ev.safe_mode or ev.wheel_outages:
            # the MIL report's plots were drawn from the time series alone: again with these marks
            from ground.report import plots
            plots(res.ts, out, sc.controller.lambda_bar, None, title=f"{sc.file.name} ({m['mode'].upper()})",
                  events=ev, torque_limit_Nm=sc.satellite.wheels.max_torque_Nm)
        m["plots"] = list(m.get("plots", [])) + sil_plots(res, sc, out, ev)
    names = ["time_s"] + res.extra_names
    np.savetxt(out / "timeseries_sil.csv", np.column_stack([res.ts.col("time_s"), res.extra]),
               delimiter=",", header=",".join(names), comments="", fmt="%.10g")
    eff, th = m.get("effectiveness_true"), m.get("theta_hat_final")
    if eff and th and all(v is not None for v in eff):
        m["theta_hat_max_error_vs_effectiveness"] = float(max(abs(a - b) for a, b in zip(th, eff)))
    (out / "metrics.json").write_text(json.dumps(m, indent=2, allow_nan=False, default=_default) + "\n")
    with open(out / "summary.md", "a") as fh:
        fh.write(_markdown(m, sc.file.reference))
    return m


def _default(o):
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _na(m: dict, key: str):
    v = m.get(key)
    if v is None:
        why = (m.get("not_applicable") or {}).get(key)
        return f"not applicable ({why})" if why else "not available (no telemetry received)"
    return v


def _outages(m: dict) -> str:
    from ground.wheel_outages import describe
    o = m.get("wheel_outages")
    return describe(o) if o else "none"


def _markdown(m: dict, reference: dict | None = None) -> str:
    from ground.report import md_cell
    e = m["estimation_error"]
    seq = m["sequence"]
    lines = [
        "",
        f"## {m['mode'].upper()} run (HIL step {m['hil_step']}, wheel feedback: {m['wheel_feedback']})",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| real-time ratio (simulated s per wall s) | {m['realtime_ratio']:.1f} |",
        f"| safe-mode entries (flight) | {_na(m, 'safe_mode_entries')} |",
        f"| packets rejected: flight / ground | {m['rejected_packets']['flight']} / {m['rejected_packets']['ground']} |",
        f"| sequence ground→flight contiguous | {seq['ground_to_flight']['contiguous']} ({seq['ground_to_flight']['count']} packets) |",
        f"| sequence flight→ground contiguous | {seq['flight_to_ground']['contiguous']} ({seq['flight_to_ground']['count']} packets) |",
        f"| attitude estimation error RMS / max | {e['attitude_rms_deg']:.4f}° / {e['attitude_max_deg']:.4f}° |",
        f"| rate estimation error RMS | {e['rate_rms_rad_s']:.2e} rad/s |",
        f"| parallel controller check max abs du / dθ̂ | {m['parallel_check']['max_abs_du_Nm']:.2e} N·m / {m['parallel_check']['max_abs_dtheta']:.2e} |",
        f"| round trip median / p99 | {m['answer_latency_ms']['median']:.2f} / {m['answer_latency_ms']['p99']:.2f} ms |",
        f"| flight service exit code | {m['flight_exit_code']} |",
        f"| run status | {m.get('status', 'completed')} |",
        f"| wheel outages | {_outages(m)} |",
    ]
    if "attitude_rms_eclipse_deg" in e:
        at = next(i for i, s in enumerate(lines) if s.startswith("| attitude estimation error RMS / max"))
        lines.insert(at + 1, f"| attitude estimation error RMS in eclipse ({100 * e['eclipse_fraction']:.0f} % of the run) | "
                         f"{e['attitude_rms_eclipse_deg']:.4f}° |")
    h = m.get("estimator_health")
    if h:
        bad = {k: v for k, v in h.get("periods_by_safe_reason", {}).items() if k != "nominal"}
        lines.append(f"| on-board estimator: magnetometer used / rejected | {h.get('mag_used')} / {h.get('mag_rejected')} |")
        lines.append(f"| on-board estimator: sun sensor used / rejected | {h.get('sun_used')} / {h.get('sun_rejected')} |")
        lines.append(f"| on-board estimator: starved / diverged entries | {h.get('starved_entries')} / {h.get('diverged_entries')} |")
        lines.append("| safe mode by reason (periods) | " +
                     (", ".join(f"{k}: {v}" for k, v in bad.items()) if bad else "none") + " |")
    lines.append("")
    bound = (reference or {}).get("theta_hat_max_error_vs_effectiveness")
    if bound is not None:
        v = m.get("theta_hat_max_error_vs_effectiveness")
        what = "max over the wheels of |θ̂ − the drive's true effectiveness| (emulator truth log)"
        verdict = ("not judged: no effectiveness from the emulator's truth log" if v is None else
                   f"{'met' if v <= bound else 'not met'}: {v:.3g} {'≤' if v <= bound else '>'} {bound:g}")
        lines += ["| reference | verdict |", "|---|---|", f"| {md_cell(what)} | {md_cell(verdict)} |", ""]
    return "\n".join(lines)
