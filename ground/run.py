"""`groundsim run [--scenario NAME|FILE] [--mode sil|mil|hil] [--out DIR] ...`.

Runs a scenario closed loop and writes DIR/metrics.json, DIR/timeseries.csv, DIR/summary.md
and the plots (see :mod:`ground.report`, :mod:`ground.sil_report`). A mode maps to a runner
function in ``RUNNERS``:

- ``sil`` (the default): ``flightsw run`` as a subprocess on loopback, lockstep over the
  authenticated UDP link, EPOS4 drives emulated on its in-process virtual CAN bus, sensors
  and the MEKF on the ground (:mod:`ground.sil`). Default scenario: ``paper-hil``.
- ``hil``: the same loop against a service already running elsewhere (``--flight
  HOST:PORT --key-file K``), e.g. on the Jetson with real drives.
- ``mil``: the flight tasks and the truth in one process (:mod:`ground.mil`).
With a baseline (scenario key ``baseline``, default true) the same scenario is also run with
a non-adaptive controller (Gamma = 0, K_ICL = 0: theta_hat held at its initial value) for
the torque comparison of the journal's table 3.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flightsw.configschema import ConfigError, load_or_report


def run_mil_mode(sc, args) -> dict:
    from ground.mil import run_mil
    from ground.report import write_report
    from ground.scenario import with_controller

    if args.duration is not None:                 # --duration shortens the scenario in every mode
        import dataclasses
        sc = dataclasses.replace(sc, file=dataclasses.replace(
            sc.file, duration_s=min(args.duration, sc.file.duration_s)))
    res = run_mil(sc, quiet=args.quiet, estimator="flight" if args.estimator == "flight" else "truth",
                  seed=args.seed)
    base = None
    if sc.file.baseline and not args.no_baseline and res.interrupted is None:
        bsc = with_controller(sc, gamma=0.0, k_icl=0.0)
        bres = run_mil(bsc, quiet=args.quiet, label=f"{sc.file.name} (non-adaptive baseline)")
        base = bres.ts if bres.interrupted is None else None
    from ground import interrupt
    if interrupt.requested() is not None:        # SIGINT / SIGTERM: the report of what ran
        return _report_partial(sc, args, res, _interrupted_mark(res.interrupted or interrupt.requested(),
                                                                sc.file.duration_s), write_report)
    m = write_report(args.out, sc, res.ts, res.wall_time_s, res.realtime_ratio, res.switch_times_s,
                     baseline=base, make_plots=not args.no_plots)
    if not res.phi_exposed:
        m["note"] = "truth phi reconstructed from applied/commanded torque"
    if getattr(res, "estimator", None) == "flight":      # the attitude task ran in process
        import json
        for k in ("estimator", "estimation_error", "estimator_health"):
            m[k] = getattr(res, k)
        p = Path(args.out) / "metrics.json"
        p.write_text(json.dumps({**json.loads(p.read_text()), **{k: m[k] for k in
                                 ("estimator", "estimation_error", "estimator_health")}}, indent=2) + "\n")
    return m


def _emulator_choice(sc, arg):
    """--emulator, else the scenario's ``emulator`` (a truth file beside it), else builtin."""
    if arg is None:
        return sc.file.emulator_path or "builtin"
    return None if arg == "none" else arg


def run_sil_mode(sc, args) -> dict:
    from ground.report import write_report
    from ground.sil import SilError, SilOptions, run_sil
    from ground.sil_report import write_sil_report

    if args.mode == "hil" and not args.flight:
        raise NotImplementedError("--mode hil needs --flight HOST:PORT and --key-file (a running flightsw)")
    opts = SilOptions(hil_step=args.hil_step, wheel_feedback=args.wheel_feedback, takeover_s=args.takeover_s,
                      estimator=args.estimator, flight=args.flight, key_file=args.key_file, seed=args.seed,
                      duration_s=args.duration, quiet=args.quiet, pacing=args.pacing,
                      emulator=_emulator_choice(sc, args.emulator), live=args.live,
                      live_rate_hz=args.live_rate, listen=args.listen, speed_filter_s=args.speed_filter_s,
                      wheel_model=args.wheel_model or sc.file.wheel_model_path,
                      emulator_process=args.emulator_process, sensor_faults=tuple(args.sensor_fault))
    if opts.emulator not in (None, "builtin") and opts.flight is None:
        # a bad truth file (--emulator or the scenario's) is found here, before any folder,
        # key or process exists
        from ground.drives.epos4.emulator import load_truth
        load_truth(opts.emulator, sc.flight.wheels.node_ids)
    if opts.wheel_model and opts.wheel_feedback == "observer":
        from ground.wheel_observer import params_from_model
        params_from_model(opts.wheel_model, sc.n_wheels)      # a bad file: exit 2 before anything runs
    try:
        res = run_sil(sc, args.out, opts)
    except SilError as e:
        raise RuntimeError(str(e)) from None
    status = getattr(res, "status", "completed")
    if status == "interrupted":
        return _report_partial(sc, args, res, _interrupted_mark(res.interrupted, res.planned_duration_s),
                               write_report, write_sil_report)
    if status == "flight_exited":
        return _report_flight_exited(sc, args, res, write_report, write_sil_report)
    dur = float(res.ts.col("time_s")[-1])
    import dataclasses
    sc_run = dataclasses.replace(sc, file=dataclasses.replace(sc.file, duration_s=dur))
    m = write_report(args.out, sc_run, res.ts, res.wall_time_s, res.realtime_ratio, res.switch_times_s,
                     baseline=None, make_plots=not args.no_plots, mode=args.mode,
                     status={"status": status}, wheel_outages=getattr(res, "wheel_outages", None))
    return write_sil_report(args.out, sc_run, res, m, make_plots=not args.no_plots)


def _interrupted_mark(signum: int, planned_duration_s: float) -> dict:
    from ground.interrupt import signal_name
    return {"status": "interrupted", "interrupted_by": signal_name(signum), "signal": int(signum),
            "planned_duration_s": float(planned_duration_s)}


def _report_partial(sc, args, res, mark: dict, write_report, write_sil_report=None) -> dict:
    """The report of the periods a run that ended early ran (``res``: a MIL or SIL result),
    with ``mark`` (how it ended: ``status`` ...) in metrics.json and summary.md; with fewer
    than two periods, metrics.json holds ``mark`` and the reason, and timeseries.csv the rows."""
    import dataclasses
    import json
    out = Path(args.out)
    rows = res.ts.rows
    t_end = float(res.ts.col("time_s")[-1]) if rows else 0.0
    mark = {**mark, "periods_answered": rows, "time_reached_s": t_end}
    try:
        if rows < 2:
            raise ValueError("fewer than two periods answered")
        sc_run = dataclasses.replace(sc, file=dataclasses.replace(sc.file, duration_s=t_end))
        m = write_report(out, sc_run, res.ts, res.wall_time_s, res.realtime_ratio, res.switch_times_s,
                         baseline=None, make_plots=not args.no_plots, mode=args.mode, status=mark,
                         wheel_outages=getattr(res, "wheel_outages", None))
        if write_sil_report is not None:
            m = write_sil_report(out, sc_run, res, m, make_plots=not args.no_plots)
    except (ValueError, IndexError, ZeroDivisionError) as e:
        out.mkdir(parents=True, exist_ok=True)
        if rows:
            res.ts.write_csv(out / "timeseries.csv")
        m = {**mark, "scenario": sc.file.name, "note": str(e)}
        (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
    return m


def _report_flight_exited(sc, args, res, write_report, write_sil_report):
    """The flight service died mid-run: the report of the periods it answered, marked
    ``"status": "flight_exited"`` with its exit code, then an error (exit 1)."""
    out = Path(args.out)
    rows = res.ts.rows
    t_end = float(res.ts.col("time_s")[-1]) if rows else 0.0
    _report_partial(sc, args, res, {"status": "flight_exited", "flight_exit_code": res.flight_exit_code},
                    write_report, write_sil_report)
    raise RuntimeError(f"the flight service exited with code {res.flight_exit_code} at t = {t_end:.1f} s "
                       f"(its stderr: {res.flight_stderr or 'empty'}); wrote the report of the {rows} periods "
                       f"it answered to {out / 'metrics.json'} (status flight_exited)")


RUNNERS = {"mil": run_mil_mode, "sil": run_sil_mode, "hil": run_sil_mode}


def main(argv: list[str]) -> int:
    from flightsw.cli import HelpFormatter
    ap = argparse.ArgumentParser(prog="groundsim run", formatter_class=HelpFormatter,
                                 description="Run a scenario closed loop and write its report folder.",
                                 epilog="modes: mil: the flight tasks and the truth in one process (fastest, no "
                                        "link, no drives); sil: flightsw run as a subprocess on loopback, the "
                                        "authenticated UDP link in lockstep, emulated EPOS4 drives on its virtual "
                                        "CAN bus; hil: the same loop against a service already running elsewhere "
                                        "(--flight HOST:PORT --key-file K), e.g. on the Jetson with real drives")
    ap.add_argument("--scenario", default="paper-hil", help="shipped scenario name or a path to a YAML file "
                    "(default: paper-hil)")
    ap.add_argument("--mode", default="sil", choices=sorted(RUNNERS),
                    help="mil | sil | hil (see modes below); default: sil")
    ap.add_argument("--out", default="runs/latest", help="output directory (created; default runs/latest)")
    g = ap.add_argument_group("sil / hil")
    g.add_argument("--hil-step", default="c", choices=["a", "b", "c"],
                   help="a: loop on simulated wheels, commands also to the drives; b: drives in the loop; "
                        "c (default): b plus the ground's controller copy in parallel")
    g.add_argument("--wheel-feedback", default="commanded",
                   choices=["commanded", "measured-speed", "measured-current", "observer"],
                   help="how wheel states enter the equations of motion (default: commanded; observer: "
                        "a Kalman filter per wheel, see ground.wheel_observer)")
    g.add_argument("--wheel-model", default=None, metavar="FILE",
                   help="observer feedback: the wheel model file groundsim identify wrote (friction, "
                        "deadband, filter); default: the documented defaults of ground.wheel_observer")
    g.add_argument("--speed-filter-s", type=float, default=0.3,
                   help="measured-speed feedback: time constant of the low pass after the derivative "
                        "(default 0.3 s)")
    g.add_argument("--takeover-s", type=float, default=0.0,
                   help="HIL-c: the ground's controller copy drives until this time, then the flight's")
    g.add_argument("--estimator", default="mekf", choices=["mekf", "truth", "flight"],
                   help="mekf: the ground's MEKF sends ESTIMATEs (default); flight: the ground sends "
                        "SENSORS and the flight's attitude task estimates on board (MIL: the task in "
                        "process); truth: the true state (MIL runs on the truth unless flight)")
    g.add_argument("--sensor-fault", action="append", default=[], metavar="FAULT",
                   help="--estimator flight: gyro-outage:FROM:TO (no gyro sample sent) or "
                        "mag-stuck:FROM (the magnetometer repeats its last vector); repeatable")
    g.add_argument("--flight", default=None, help="HOST:PORT of a running flightsw (real HIL)")
    g.add_argument("--key-file", default=None, help="with --flight: the pre-shared link key")
    g.add_argument("--listen", default=None, metavar="HOST:PORT",
                   help="where the flight's telemetry arrives (its link.ground_port); default with --flight: "
                        "127.0.0.1:47201")
    g.add_argument("--duration", type=float, default=None, help="stop after S simulated seconds")
    g.add_argument("--seed", type=int, default=0, help="sensor noise seed")
    g.add_argument("--pacing", default="lockstep", choices=["lockstep", "realtime"],
                   help="lockstep: the flight runs on simulation time, faster than real time (default); "
                        "realtime: both on the wall clock")
    g.add_argument("--emulator", default=None,
                   help="the emulated drives' truth: builtin, none, or an emulator truth YAML (effects, "
                        "faults); default: the scenario's emulator key, else builtin")
    g.add_argument("--emulator-process", action="store_true",
                   help="the emulated drives in a process of their own, on a CAN bus hub on loopback "
                        "(python-can-remote): the flight process holds only the flight software")
    g.add_argument("--live", default=None, metavar="HOST:PORT",
                   help="send JSON telemetry datagrams (PlotJuggler UDP source) to HOST:PORT")
    g.add_argument("--live-rate", type=float, default=10.0, help="live datagrams per simulated second")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    ap.add_argument("--progress-every", type=float, default=None, metavar="S",
                    help="when stdout is not a terminal: one progress line every S wall seconds (default 10)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the non-adaptive comparison run")
    ap.add_argument("--no-plots", action="store_true", help="write no PNG plots (metrics, time series, summary only)")
    args = ap.parse_args(argv)
    from ground.cli_checks import run_args
    if (problem := run_args(args)) is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    import math
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print(f"error: --duration: must be a number of seconds > 0, got {args.duration:g}", file=sys.stderr)
        return 2
    if args.emulator_process and (args.flight is not None or args.mode != "sil"):
        print("error: --emulator-process: only with --mode sil (the service and its drives started here), "
              "not with --flight", file=sys.stderr)
        return 2
    if args.sensor_fault and args.estimator != "flight":
        print("error: --sensor-fault: only with --estimator flight (the ground sends the sensors' samples)",
              file=sys.stderr)
        return 2
    if args.sensor_fault:
        from ground.flight_estimator import SensorFaults
        try:
            SensorFaults.parse(args.sensor_fault)
        except ValueError as e:
            print(f"error: --sensor-fault: {e}", file=sys.stderr)
            return 2
    if args.progress_every is not None:
        if not args.progress_every >= 0:
            print(f"error: --progress-every: must be >= 0, got {args.progress_every}", file=sys.stderr)
            return 2
        from ground.progress import Progress
        Progress.LINE_PERIOD_S = args.progress_every
    from ground.scenario import load_scenario
    sc = load_or_report(load_scenario, args.scenario)
    if sc is None:
        return 2
    from ground import interrupt
    import time
    t_start = time.time()
    try:
        # SIGINT / SIGTERM: the periods stop at a boundary, the flight gets its orderly stop,
        # the report of what ran is written with status interrupted; exit 130 / 143, one line
        with interrupt.handling(), interrupt.soft():
            m = RUNNERS[args.mode](sc, args)
    except interrupt.Interrupted as e:       # while starting (or a second signal): nothing ran to keep
        _write_interrupted_marker(sc, args, e.signum, t_start)
        print(interrupt.exit_line("groundsim run", e.signum,
                                  f"no period ran; wrote {Path(args.out) / 'metrics.json'} (status interrupted)"),
              file=sys.stderr)
        return e.exit_code
    except NotImplementedError as e:
        print(f"groundsim run: {e}", file=sys.stderr)
        return 2
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:
        print(f"groundsim run: error: {e}", file=sys.stderr)
        return 1
    sig = interrupt.requested()
    if sig is not None:
        what = (f"stopped at t = {m.get('time_reached_s', 0.0):.1f} s of {m.get('planned_duration_s', 0.0):.0f} s; "
                if m.get("status") == "interrupted" else "after the run had ended; ")
        print(interrupt.exit_line("groundsim run", sig, what + f"wrote {Path(args.out) / 'metrics.json'} "
                                  f"(status {m.get('status')})"), file=sys.stderr)
        return 128 + sig
    print(f"{sc.file.name}: wrote {Path(args.out) / 'metrics.json'}")
    for line in summary_lines(m):
        print(line)
    return 0


def _write_interrupted_marker(sc, args, signum: int, t_start: float) -> None:
    """metrics.json of a run interrupted before its first period (unless this command already
    wrote the report of periods that did run: a second signal while it wrote the plots)."""
    import json
    out = Path(args.out)
    try:
        path = out / "metrics.json"
        m = json.loads(path.read_text())
        if path.stat().st_mtime >= t_start and m.get("status") == "interrupted" and m.get("periods_answered"):
            return
    except (OSError, ValueError):
        pass
    try:
        out.mkdir(parents=True, exist_ok=True)
        planned = sc.file.duration_s if args.duration is None else min(args.duration, sc.file.duration_s)
        (out / "metrics.json").write_text(json.dumps({**_interrupted_mark(signum, planned),
                                                      "periods_answered": 0, "time_reached_s": 0.0,
                                                      "scenario": sc.file.name}, indent=2) + "\n")
    except OSError:
        pass


SUMMARY_KEYS = ("lambda_cross_time_s", "theta_hat_final", "mean_error_degraded_pct", "mean_error_healthy_pct",
                "max_torque_degraded_pct", "attitude_error_final", "wall_time_s", "realtime_ratio",
                "safe_mode_entries", "feedback_method", "effectiveness_true")


def summary_lines(m: dict) -> list[str]:
    """The lines ``groundsim run`` prints from a run's metrics (a value a run could not
    compute is "not available", in a list too: a short run's effectiveness_true)."""
    na = m.get("not_applicable") or {}
    lines = [f"  status: {m['status']}"] if m.get("status") else []
    for k in SUMMARY_KEYS:
        v = m.get(k)
        if v is None:
            v = f"not applicable ({na[k]})" if k in na else "not available"
        elif isinstance(v, float):
            v = f"{v:.4g}"
        elif isinstance(v, list):
            v = "[" + ", ".join("not available" if x is None else f"{x:.4f}" for x in v) + "]"
        lines.append(f"  {k}: {v}")
    if m.get("wheel_outages"):
        from ground.wheel_outages import describe
        lines.append(f"  wheel_outages: {describe(m['wheel_outages'])}")
    if m.get("metric_window_warning"):
        lines.append(f"  warning: {m['metric_window_warning']}")
    return lines
