"""`groundsim report seed --out DIR`: the seed paper's HIL set-up, ours beside its table 2 and figures.

Runs (SIL: ``flightsw run`` as a subprocess, EPOS4 drives emulated on the virtual CAN bus with
the EC 60 flat wheel truth, MEKF; :mod:`ground.sil`):

- ``paper-hil`` and ``paper-hil-seed-gains``, HIL-b with commanded wheel feedback (the seed's
  final set-up): the health estimates with the truth (``health.png``) and λ (``lambda.png``);
- HIL-a on ``paper-hil`` (the loop closes on simulated wheels, the commands also drive the
  drives): wheel-speed tracking, commanded / simulated / measured (``hil_a_wheel_speeds.png``);
- HIL-b with the three wheel-feedback methods (commanded, measured speed, measured current) on
  ``paper-hil``: θ̂, attitude and tracking per method (``hil_b_methods.png``; a method that makes the
  simulation diverge is reported as such, as the seed found);
- current commands: ``paper-hil`` in current mode, HIL-a, so the loop stays closed on the
  simulated wheels while the drives receive I = −u / K_t: the commands against the drive's
  ±300 mA deadband and the speed the wheels actually reached (``deadband.png``);
- table 2 counterpart: ``flightsw-profile`` (flightsw/profile.py) attached to the running
  service during a real-time HIL-a run of ``--profile-seconds`` (real time, as the seed's HIL ran;
  in lockstep the service runs as fast as it can and its CPU load says nothing): controller
  execution time mean ± std and max, CPU per core, memory with the idle baseline before the
  service starts. Nothing in that table is a constant of ours; the seed's column is its table.

Writes DIR/table2.json, DIR/seed.md, DIR/summary.json and the figures; each run's own report
folder under DIR/runs/.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]      # the repository (the profiler runs from there)

# The seed paper's table "Jetson Nano Performance Metrics" (AAS 25-778, section on the embedded computer): mean, max, std
SEED_TABLE2 = {
    "controller_execution_time_ms": {"mean": 3.86, "max": 6.62, "std": 0.20},
    "cpu_percent": {"CPU2 (ControllerNode)": {"mean": 14.7, "max": 100.0, "std": 4.4},
                    "CPU3 (RWNode)": {"mean": 10.3, "max": 100.0, "std": 5.0},
                    "CPU0": {"mean": 2.7, "max": 6.90, "std": 0.9},
                    "CPU1": {"mean": 0.3, "max": 3.00, "std": 0.5}},
    "memory_percent": {"idle": {"mean": 16.6, "max": 16.7, "std": 0.01},
                       "running": {"mean": 19.6, "max": 19.8, "std": 0.6}},
}
DEADBAND_A = 0.3          # the seed's "around 300mA"; the emulated EC 60 flat truth uses the same
METHODS = ("commanded", "measured-speed", "measured-current")


def _sc(name, duration_s=None, **file_changes):
    from ground.scenario import load_scenario
    sc = load_scenario(name)
    f = sc.file
    if duration_s is not None:
        f = dataclasses.replace(f, duration_s=float(duration_s))
    if "command_mode" in file_changes:
        cmd = dataclasses.replace(sc.flight.command, mode=file_changes["command_mode"])
        f = dataclasses.replace(f, command=cmd)
        sc = dataclasses.replace(sc, flight=dataclasses.replace(sc.flight, command=cmd))
    return dataclasses.replace(sc, file=f)


def _sil(sc, out: Path, tag: str, **opts):
    from ground.sil import SilError, SilOptions, run_sil
    try:
        return run_sil(sc, out / "runs" / tag, SilOptions(quiet=opts.pop("quiet", False), **opts)), None
    except SilError as e:
        return None, str(e)


def _stat(d):
    return None if not d else {"mean": d.get("mean"), "max": d.get("max"), "std": d.get("std")}


def profile_service(sc, out: Path, seconds: float, baseline_s: float = 3.0, quiet: bool = False,
                    estimator: str = "mekf") -> dict:
    """flightsw-profile against the SIL service during a real-time HIL-a run of ``seconds``
    (``estimator="flight"``: the service runs the attitude task, the ground sends SENSORS)."""
    from flightsw.netutil import free_udp_port
    port = free_udp_port()
    pj = out / "profile.json"
    cmd = [sys.executable, "-m", "flightsw.profile", "--wait-for-pid", "--baseline-seconds", str(baseline_s),
           "--interval", "0.5", "--duration", str(seconds + 3600.0), "--telemetry-port", str(port),
           "--json", str(pj), "--wait-timeout", "120"]
    prof = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 60 + baseline_s
        while time.monotonic() < t_end:                 # the baseline is over once it waits for the service
            line = prof.stderr.readline()
            if not line or "waiting up to" in line:
                break
        res, err = _sil(dataclasses.replace(sc, file=dataclasses.replace(sc.file, duration_s=float(seconds))),
                        out, "profiled-hil-a-realtime" + ("" if estimator == "mekf" else f"-{estimator}"),
                        hil_step="a", pacing="realtime", telemetry_port=port, quiet=quiet, estimator=estimator)
        pout, perr = prof.communicate(timeout=120)
    finally:
        if prof.poll() is None:
            prof.kill()
            prof.wait()
    if not pj.exists():
        return {"status": "failed", "reason": f"flightsw-profile wrote nothing (exit {prof.returncode}): {perr[-500:]}"}
    rep = json.loads(pj.read_text())
    tim = rep.get("timing", {})
    cs = tim.get("counters") or {}
    ctl = next((c for n, c in cs.items() if n.startswith("controller:") and c.get("role") == "task"), None)
    grp = next((c for n, c in cs.items() if n.startswith("control:") and c.get("role") == "group"), None)
    att = next((c for n, c in cs.items() if n.startswith("attitude:") and c.get("role") == "task"), None)

    def ms(c):
        if not c:
            return None
        s = c["since_start"]
        return {"mean": s["mean_us"] / 1e3, "max": s["max_us"] / 1e3, "std": s["std_us"] / 1e3, "count": s["count"]}

    return {
        "status": rep.get("status"), "profiler_exit_code": prof.returncode, "sil_error": err,
        "window_s": rep.get("window_s"), "realtime_run_s": seconds,
        "controller_execution_time_ms": ms(ctl),
        "control_group_execution_time_ms": ms(grp),
        "attitude_execution_time_ms": ms(att),
        "cpu_percent": {f"CPU{pc['cpu']}": _stat(pc.get("percent")) for pc in rep["cpu"]["per_core"]},
        "flightsw_process_cpu_percent_of_one_core": _stat(rep["cpu"].get("service_process_percent")),
        "memory_percent": {"idle": _stat(rep["memory"].get("idle_percent")),
                           "running": _stat(rep["memory"].get("running_percent"))},
        "flightsw_rss_MiB": _stat(rep["memory"].get("service_rss_MiB")),
        "profiler_table": pout,
    }


def _fig(plt, name, out, fig, files):
    from ground.report.plotting import save
    files.append(save(fig, out / name))


def _events(r, scenario: str):
    """The run's events (switches, λ crossing, faults, eclipse; SIL: safe mode, outages)."""
    from ground.report.run_events import from_run
    from ground.scenario import load_scenario
    return from_run(r.ts, load_scenario(scenario), r.switch_times_s, r.extra, r.extra_names)


def figures(out: Path, runs: dict, deadband_res, hil_a) -> list[str]:
    from ground.report import plotting as gp
    from ground.report.run import LAMBDA_UNIT
    plt = gp.pyplot()
    files = []
    # health and lambda, paper-hil (K_ICL 10) and the seed's gains (K_ICL 1)
    fig, axs = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    fig2, ax2 = plt.subplots(figsize=(7, 3.5))
    for ax, key in zip(axs, ("paper-hil", "paper-hil-seed-gains")):
        r = runs.get(key)
        if r is None:
            ax.text(0.5, 0.5, "run failed", transform=ax.transAxes, ha="center")
            continue
        t = r.ts.col("time_s")
        for i in range(r.ts.n):
            l, = ax.plot(t, r.ts.col(f"theta_hat{i + 1}"), label=f"θ̂_{i + 1}")
            ax.plot(t, r.ts.col(f"phi{i + 1}"), ls="--", lw=1, color=l.get_color(), label=f"φ_{i + 1} (truth)")
        gp.mark_events(ax, _events(r, key))
        ax.set_title(f"{key}: health θ̂ (solid), truth (dashed)", fontsize=10)
        gp.time_axis(ax)
        gp.legend(ax, ncol=3, fontsize=6)
        ax2.semilogy(t, np.maximum(r.ts.col("lambda_min"), 1e-16), label=key)
    axs[0].set_ylabel(gp.label("health θ̂, φ", "-"))
    fig.suptitle("Seed set-up (SIL, HIL-b, commanded wheel feedback): RW health estimation")
    _fig(plt, "health.png", out, fig, files)
    ax2.axhline(1e-7, color="k", ls="--", label=f"λ̄ = 1e-07 {LAMBDA_UNIT}")
    if runs.get("paper-hil") is not None:
        gp.mark_events(ax2, _events(runs["paper-hil"], "paper-hil"))
    ax2.set_title("Seed set-up: finite excitation λ_min(S_YY)", fontsize=10)
    gp.time_axis(ax2)
    ax2.set_ylabel(gp.label("λ_min(S_YY)", LAMBDA_UNIT))
    gp.legend(ax2)
    _fig(plt, "lambda.png", out, fig2, files)
    # HIL-a wheel-speed tracking: the SIL report's figure (three curves over each other, and the
    # residual panels under them)
    if hil_a is not None:
        from ground.scenario import load_scenario
        from ground.report.sil import sil_figures
        figs = sil_figures(hil_a, load_scenario("paper-hil"), _events(hil_a, "paper-hil"))
        fig = figs.pop("wheel_speeds_sil.png")
        for other in figs.values():
            plt.close(other)
        fig.suptitle("HIL-a (paper-hil): wheel speed, commanded vs simulated vs measured by the drive, residuals")
        _fig(plt, "hil_a_wheel_speeds.png", out, fig, files)
    # HIL-b methods
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for m in METHODS:
        r = runs.get(f"hil-b-{m}")
        if r is not None:
            ax.plot(r.ts.col("time_s"), r.ts.col("theta_hat3"), label=f"{m}")
    ax.axhline(0.5, color="k", ls=":", label="truth φ₃ = 0.5")
    first = next((runs.get(f"hil-b-{m}") for m in METHODS if runs.get(f"hil-b-{m}") is not None), None)
    if first is not None:
        gp.mark_events(ax, _events(first, "paper-hil"))
    ax.set_title("HIL-b, three wheel-feedback methods: θ̂₃ (paper-hil)", fontsize=10)
    gp.time_axis(ax)
    ax.set_ylabel(gp.label("θ̂₃", "-"))
    gp.legend(ax)
    _fig(plt, "hil_b_methods.png", out, fig, files)
    # deadband
    if deadband_res is not None:
        r = deadband_res
        t = r.ts.col("time_s")
        kt = r.kt
        n = r.ts.n
        names = r.extra_names
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        a1.axhspan(-1e3 * DEADBAND_A, 1e3 * DEADBAND_A, color="0.85", label=f"drive deadband ±{1e3 * DEADBAND_A:.0f} mA")
        for i in range(n):
            a1.plot(t, -1e3 * r.ts.col(f"u_cmd{i + 1}_Nm") / kt, lw=.8, label=f"I_cmd,{i + 1}")
        a1.set_ylabel(gp.label("current command", "mA")); a1.legend(fontsize=7, ncol=5); gp.time_axis(a1, bottom=False)
        a1.set_title("Current commands I = −u / K_t against the deadband (paper-hil, current mode, HIL-a)",
                     fontsize=10)
        for i in range(n):
            l, = a2.plot(t, r.extra[:, names.index(f"Omega_meas{i + 1}")], lw=.8, label=f"measured Ω_{i + 1}")
            a2.plot(t, r.ts.col(f"Omega{i + 1}_rad_s"), lw=.8, ls="--", color=l.get_color())
        a2.set_title("Speed the wheels reached (solid) vs the simulated wheels the loop closes on (dashed)",
                     fontsize=10)
        a2.set_ylabel(gp.label("wheel speed", "rad/s")); gp.time_axis(a2); a2.legend(fontsize=7, ncol=4)
        _fig(plt, "deadband.png", out, fig, files)
    return files


def _run_summary(r, err, sc):
    if r is None:
        return {"status": "failed", "reason": err}
    th = r.ts.cols("theta_hat")
    phi = r.ts.cols("phi")
    s = np.linalg.norm(np.column_stack([r.ts.col(f"sigma_BR{j}") for j in (1, 2, 3)]), axis=1)
    names = r.extra_names
    n = r.ts.n
    meas = r.extra[:, [names.index(f"Omega_meas{i + 1}") for i in range(n)]]
    cmd = r.extra[:, [names.index(f"Omega_cmd{i + 1}") for i in range(n)]]
    return {"status": "ok", "duration_s": float(r.ts.col("time_s")[-1]),
            "theta_hat_final": [float(v) for v in th[-1]], "phi_final": [float(v) for v in phi[-1]],
            "max_abs_theta_error_final": float(np.max(np.abs(th[-1] - phi[-1]))),
            "attitude_error_final": float(s[-1]),
            "wheel_speed_tracking_rms_rad_s": [float(np.sqrt(np.nanmean((meas[1:, i] - cmd[:-1, i]) ** 2)))
                                               for i in range(n)],
            "realtime_ratio": float(r.realtime_ratio), "flight_exit_code": r.flight_exit_code}


def _fv(v, nd=3):
    if v is None:
        return "—"
    return f"{v:.{nd}f}"


def seed_markdown(summary: dict, t2: dict, files: list[str]) -> str:
    L = ["# The seed paper's HIL set-up, ours beside its table 2 and figures", "",
         "`groundsim report seed`. Ours: SIL on this machine (flight service as a subprocess, EPOS4 drives "
         "emulated on a virtual CAN bus with the EC 60 flat truth: 300 mA current deadband, friction, Hall "
         "noise), MEKF. The seed: Jetson Nano with real drives.", "",
         "## Table 2 counterpart (flightsw-profile against the running service)", ""]
    if t2.get("status") in ("ok", "service_exited") and t2.get("controller_execution_time_ms"):
        c = t2["controller_execution_time_ms"]
        s = SEED_TABLE2["controller_execution_time_ms"]
        L += [f"Real-time HIL-a run of {t2['realtime_run_s']:g} s, profile window {t2['window_s']:.1f} s, "
              f"{c['count']} controller steps; since service start.", "",
              "| metric | ours mean | ours max | ours std | seed mean | seed max | seed std |",
              "|---|---|---|---|---|---|---|",
              f"| controller execution time (ms) | {_fv(c['mean'], 4)} | {_fv(c['max'], 4)} | {_fv(c['std'], 4)} | "
              f"{s['mean']} | {s['max']} | {s['std']} |"]
        g = t2.get("control_group_execution_time_ms")
        if g:
            L.append(f"| control rate group, all its tasks (ms) | {_fv(g['mean'], 4)} | {_fv(g['max'], 4)} | "
                     f"{_fv(g['std'], 4)} | | | |")
        seed_cpu = list(SEED_TABLE2["cpu_percent"].items())
        for i, (core, st) in enumerate(t2["cpu_percent"].items()):
            sname, sv = seed_cpu[i] if i < len(seed_cpu) else ("", {})
            st = st or {}
            L.append(f"| CPU % {core} (seed: {sname or '—'}) | {_fv(st.get('mean'), 1)} | {_fv(st.get('max'), 1)} | "
                     f"{_fv(st.get('std'), 1)} | {sv.get('mean', '—')} | {sv.get('max', '—')} | {sv.get('std', '—')} |")
        fp = t2.get("flightsw_process_cpu_percent_of_one_core") or {}
        L.append(f"| flightsw process CPU (% of one core) | {_fv(fp.get('mean'), 1)} | {_fv(fp.get('max'), 1)} | "
                 f"{_fv(fp.get('std'), 1)} | | | |")
        for k in ("idle", "running"):
            st = t2["memory_percent"].get(k) or {}
            sv = SEED_TABLE2["memory_percent"][k]
            L.append(f"| memory % {k} | {_fv(st.get('mean'), 2)} | {_fv(st.get('max'), 2)} | {_fv(st.get('std'), 2)} | "
                     f"{sv['mean']} | {sv['max']} | {sv['std']} |")
        L += ["", "CPU cores are not the seed's: this machine has its own core count and the flight service is "
              "not pinned here (the seed pinned its ControllerNode to CPU2 and RWNode to CPU3), so the rows pair "
              "cores in order only; the ground simulator runs on the same machine and shows in the per-core load.",
              ""]
    else:
        L += [f"Not measured: {t2.get('reason') or t2.get('status')}.", ""]
    L += ["## Runs", "", "| run | status | θ̂ at the end | truth | max \\|θ̂ − φ\\| | \\|σ_BR\\| end | "
          "wheel-speed tracking RMS (rad/s) |", "|---|---|---|---|---|---|---|"]
    for k, r in summary.items():
        if r.get("status") != "ok":
            L.append(f"| {k} | {r.get('status')}: {str(r.get('reason'))[:160]} | | | | | |")
            continue
        L.append(f"| {k} | ok ({r['duration_s']:g} s) | {[round(v, 3) for v in r['theta_hat_final']]} | "
                 f"{[round(v, 3) for v in r['phi_final']]} | {r['max_abs_theta_error_final']:.3f} | "
                 f"{r['attitude_error_final']:.2e} | {[round(v, 2) for v in r['wheel_speed_tracking_rms_rad_s']]} |")
    L += ["", "Figures: " + ", ".join(f"[{f}]({f})" for f in files), ""]
    return "\n".join(L)


def seed_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="groundsim report seed")
    ap.add_argument("--out", default="runs/seed", help="output directory (default runs/seed)")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="shorten the lockstep runs to S simulated seconds (a quick check)")
    ap.add_argument("--profile-seconds", type=float, default=120.0, metavar="S",
                    help="length of the real-time profiled HIL-a run (default 120 s)")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    args = ap.parse_args(argv)
    for opt, v in (("--duration", args.duration), ("--profile-seconds", args.profile_seconds)):
        if v is not None and not v > 0:
            print(f"error: {opt}: must be > 0, got {v}", file=sys.stderr)
            return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    q = args.quiet
    runs, summary = {}, {}
    for key, name in (("paper-hil", "paper-hil"), ("paper-hil-seed-gains", "paper-hil-seed-gains")):
        sc = _sc(name, args.duration)
        r, err = _sil(sc, out, key, hil_step="b", wheel_feedback="commanded", quiet=q)
        runs[key], summary[key] = r, _run_summary(r, err, sc)
    sc = _sc("paper-hil", args.duration)
    hil_a, err = _sil(sc, out, "hil-a", hil_step="a", quiet=q)
    summary["hil-a"] = _run_summary(hil_a, err, sc)
    for m in METHODS:
        r, err = _sil(sc, out, f"hil-b-{m}", hil_step="b", wheel_feedback=m, quiet=q)
        runs[f"hil-b-{m}"], summary[f"hil-b-{m}"] = r, _run_summary(r, err, sc)
    scc = _sc("paper-hil", args.duration, command_mode="current")
    db, err = _sil(scc, out, "current-mode-hil-a", hil_step="a", quiet=q)
    summary["current-mode-hil-a"] = _run_summary(db, err, scc)
    if db is not None:
        db.kt = scc.flight.wheels.torque_constant_Nm_per_A
        u = db.ts.cols("u_cmd", "_Nm")
        frac = float(np.mean(np.abs(u / db.kt) < DEADBAND_A))
        summary["current-mode-hil-a"]["fraction_of_current_commands_inside_deadband"] = frac
    t2 = profile_service(_sc("paper-hil"), out, args.profile_seconds, quiet=q)
    files = figures(out, runs, db, hil_a)
    (out / "table2.json").write_text(json.dumps({"ours": {k: v for k, v in t2.items() if k != "profiler_table"},
                                                 "seed": SEED_TABLE2}, indent=2) + "\n")
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    md = seed_markdown(summary, t2, files)
    if db is not None:
        md += (f"\nCurrent mode: {100 * summary['current-mode-hil-a']['fraction_of_current_commands_inside_deadband']:.1f} % "
               f"of the current commands lie inside the ±{1e3 * DEADBAND_A:.0f} mA deadband (the seed: 'a majority fell "
               "within this deadband'); see deadband.png for the speed the wheels reached.\n")
    (out / "seed.md").write_text(md)
    if t2.get("profiler_table"):
        (out / "profile.txt").write_text(t2["profiler_table"])
    print(f"wrote {out / 'table2.json'} and {out / 'seed.md'}")
    c = t2.get("controller_execution_time_ms")
    if c:
        print(f"  controller execution time {c['mean']:.4f} ± {c['std']:.4f} ms, max {c['max']:.4f} ms "
              f"(seed: 3.86 ± 0.20 ms, max 6.62 ms)")
    for k, r in summary.items():
        print(f"  {k}: {r.get('status')}" + (f", max |θ̂ − φ| {r['max_abs_theta_error_final']:.3f}"
                                              if r.get("status") == "ok" else f" ({str(r.get('reason'))[:100]})"))
    return 0
