"""Side-by-side report of HIL-b wheel-feedback methods on the same scenario.

    python -m ground.feedback_report RUN_DIR [RUN_DIR ...] --out DIR

Each RUN_DIR is the ``--out`` of a ``groundsim run --hil-step b --wheel-feedback METHOD``; the
report (DIR/feedback_report.md, DIR/feedback_theta.png) lists per method: stable or not
(the run reached its end, final attitude error), theta_hat_final beside effectiveness_true
(the emulator's truth log: last 600 s, and from the last scheduled event to the end), the
largest |theta_hat - effectiveness_true| of each, the command RMS of the last 600 s (how well
that window conditions the ratio), and plots theta_hat
over time for each method against the truth.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _load(run: Path) -> dict:
    m = json.loads((run / "metrics.json").read_text())
    ts = np.genfromtxt(run / "timeseries.csv", delimiter=",", names=True)
    return {"dir": str(run), "metrics": m, "ts": ts}


def rows(runs: list[dict]) -> list[dict]:
    out = []
    for r in runs:
        m = r["metrics"]
        th = m.get("theta_hat_final")
        eff = m.get("effectiveness_true")
        err = None
        if th is not None and eff is not None:
            err = [abs(a - b) for a, b in zip(th, eff)]
        aft = m.get("effectiveness_true_after_events")
        err_a = [abs(a - b) for a, b in zip(th, aft)] if th is not None and aft is not None else None
        out.append({"method": m.get("feedback_method") or m.get("wheel_feedback"), "dir": r["dir"],
                    "duration_s": m.get("duration_s"), "attitude_error_final": m.get("attitude_error_final"),
                    "theta_hat_final": th, "effectiveness_true": eff, "abs_error": err,
                    "max_abs_error": max(err) if err else None,
                    "effectiveness_true_after_events": aft, "max_abs_error_after_events": max(err_a) if err_a else None,
                    "command_rms_last_600_s_Nm": m.get("command_rms_last_600_s_Nm")})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ground.feedback_report")
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    try:
        runs = [_load(Path(p)) for p in a.runs]
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    table = rows(runs)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    f = lambda v: "-" if v is None else ("[" + ", ".join(f"{x:.3f}" for x in v) + "]" if isinstance(v, list)  # noqa: E731
                                         else f"{v:.4g}")
    lines = ["# HIL-b wheel feedback methods side by side", "",
             "| method | simulated s | final attitude error (MRP) | theta_hat_final | effectiveness_true "
             "(last 600 s) | max diff | effectiveness_true after the events | max diff | command RMS last 600 s "
             "[uN m] |", "|---|---|---|---|---|---|---|---|---|"]
    for r in table:
        rms = r["command_rms_last_600_s_Nm"]
        rms = "-" if rms is None else "[" + ", ".join(f"{x * 1e6:.1f}" for x in rms) + "]"
        lines.append(f"| {r['method']} | {f(r['duration_s'])} | {f(r['attitude_error_final'])} | "
                     f"{f(r['theta_hat_final'])} | {f(r['effectiveness_true'])} | {f(r['max_abs_error'])} | "
                     f"{f(r['effectiveness_true_after_events'])} | {f(r['max_abs_error_after_events'])} | {rms} |")
    lines += ["", "Runs: " + ", ".join(r["dir"] for r in table)]
    (out / "feedback_report.md").write_text("\n".join(lines) + "\n")
    (out / "feedback_report.json").write_text(json.dumps(table, indent=2) + "\n")
    from ground import plotting as gp
    plt = gp.pyplot()
    fig, axes = plt.subplots(len(runs), 1, figsize=(9, 2.6 * len(runs)), sharex=True, squeeze=False)
    for ax, r, row in zip(axes[:, 0], runs, table):
        ts = r["ts"]
        n = sum(1 for c in ts.dtype.names if c.startswith("theta_hat"))
        for i in range(n):
            ln, = ax.plot(ts["time_s"], ts[f"theta_hat{i + 1}"], lw=1.0, label=f"θ̂{i + 1}")
            if row["effectiveness_true"]:
                ax.axhline(row["effectiveness_true"][i], color=ln.get_color(), ls=":", lw=1.0)
            if row["effectiveness_true_after_events"]:
                ax.axhline(row["effectiveness_true_after_events"][i], color=ln.get_color(), ls="--", lw=1.0)
        ax.set_title(f"{row['method']} (true effectiveness, emulator truth log: dotted last 600 s, "
                     f"dashed from the last event)", fontsize=9)
        ax.set_ylabel(gp.label("θ̂", "-"))
        ax.legend(fontsize=7, ncol=4)
        gp.time_axis(ax, bottom=False)
    gp.time_axis(axes[-1, 0])
    gp.save(fig, out / "feedback_theta.png")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
