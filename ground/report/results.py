"""`groundsim results --from DIR_OR_FILE ... --out docs/results.md`: the figures tables, generated.

Reads the JSON the benchmarks and the reports write and writes one Markdown file of tables
with a header naming the date, the commit and the machine (nproc, CPU model, load average).
The hand-written explanations of the figures live in ``docs/results-notes.md``, which the
generated file links to; nothing here is typed in by hand.

Each JSON file is recognised by its content, not its name:

============================ ============================================ =====================
written by                   recognised by                                table
============================ ============================================ =====================
``groundsim run`` metrics    ``theta_hat_final`` and ``lambda_cross_time_s`` runs
``groundsim report journal`` table.json: cases of ``{metric: {"ours", "journal"}}`` journal cases
``flightsw bench controller`` ``speedup`` and ``reference_median_us``     flight benchmarks
``flightsw bench cycle``     ``per_task_median_us``                       flight benchmarks
``flightsw bench wheels``    ``"bench": "wheels"``                        flight benchmarks
``flightsw bench scheduler`` ``"benchmark": "scheduler"``                 flight benchmarks
``groundsim bench sil``      ``sil_realtime_ratio_median``                ground benchmarks
``groundsim bench identify`` ``"bench": "identify"``                      ground benchmarks
``groundsim bench campaign`` ``runs_per_min_local_1``                     ground benchmarks
============================ ============================================ =====================

A directory is searched for ``*.json`` below it; the per-case ``metrics.json`` of a journal
report (in the folders beside its ``table.json``) are in the journal table and not listed again
as runs, and the report's other JSON beside ``table.json`` (``notes.json``) is not a table.
A file of none of these kinds is named under "not read". A benchmark's stdout saved with
``> FILE.json`` is read as it is (one JSON object).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

from ground.report.run import md_cell

REPO = Path(__file__).resolve().parents[2]
NOTES = "results-notes.md"
NOT_MEASURED = "—"


# ---- what a JSON file is ------------------------------------------------------------------------

def kind_of(obj) -> str | None:
    """The kind of one parsed JSON file (see the module docstring), or None."""
    if not isinstance(obj, dict):
        return None
    if "theta_hat_final" in obj and "lambda_cross_time_s" in obj:
        return "run"
    if obj.get("bench") == "wheels":
        return "bench_wheels"
    if obj.get("bench") == "identify" or "wheel_log_s" in obj:
        return "bench_identify"
    if obj.get("benchmark") == "scheduler":
        return "bench_scheduler"
    if "speedup" in obj and "reference_median_us" in obj:
        return "bench_controller"
    if "per_task_median_us" in obj and "median_us" in obj:
        return "bench_cycle"
    if "sil_realtime_ratio_median" in obj:
        return "bench_sil"
    if "runs_per_min_local_1" in obj:
        return "bench_campaign"
    if obj and all(isinstance(v, dict) and v and all(isinstance(e, dict) and "ours" in e for e in v.values())
                   for v in obj.values()):
        return "journal"
    return None


def collect(sources) -> dict:
    """``{kind: [(path, obj), ...], "unread": [path, ...]}`` of every JSON file under ``sources``."""
    files: list[Path] = []
    for s in map(Path, sources):
        if s.is_dir():
            files += sorted(s.rglob("*.json"))
        elif s.is_file():
            files.append(s)
        else:
            raise FileNotFoundError(s)
    out: dict = {"unread": []}
    journal_dirs = set()
    parsed = []
    for f in files:
        try:
            obj = json.loads(f.read_text())
        except (OSError, ValueError):
            out["unread"].append(f)
            continue
        k = kind_of(obj)
        if k == "journal":
            journal_dirs.add(f.resolve().parent)
        parsed.append((f, obj, k))
    for f, obj, k in parsed:
        if k != "journal" and journal_dirs.intersection(f.resolve().parents):
            continue              # the journal report's own: its cases' metrics.json (in its table), notes.json
        if k is None:
            out["unread"].append(f)
        else:
            out.setdefault(k, []).append((f, obj))
    return out


# ---- the header: when, which code, which machine ------------------------------------------------

def _git(*args) -> str | None:
    try:
        r = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def commit() -> str:
    """The checkout's commit (short hash and subject), "+ uncommitted changes" when the tree is
    not clean, or "not a git checkout"."""
    h = _git("rev-parse", "--short", "HEAD")
    if h is None:
        return "not a git checkout"
    subject = _git("log", "-1", "--format=%s") or ""
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return f"{h} ({subject})" + (" + uncommitted changes" if dirty else "")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.split(":")[0].strip() in ("model name", "Model", "Hardware"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    """nproc (the CPUs this process may run on, as ``nproc`` prints), the CPU model, the load
    averages (1, 5, 15 min) at generation, the kernel and Python."""
    try:
        nproc = len(os.sched_getaffinity(0))
    except AttributeError:                                  # not Linux
        nproc = os.cpu_count()
    return {"nproc": nproc, "cpu_model": cpu_model(), "load": os.getloadavg(),
            "kernel": f"{platform.system()} {platform.release()} {platform.machine()}",
            "python": platform.python_version()}


# ---- cells --------------------------------------------------------------------------------------

def num(v, fmt: str = "{:.3g}") -> str:
    if v is None:
        return NOT_MEASURED
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        if fmt.endswith("d}") and float(v).is_integer():
            v = int(v)
        try:
            return fmt.format(v)
        except ValueError:                                   # "{:d}" of a fraction
            return f"{v:.3g}"
    return md_cell(str(v))


def us(v) -> str:
    """A time in µs: 3 significant digits, whole µs from 100 up (no 6.49e+03)."""
    if isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) >= 100:
        return f"{v:.0f}"
    return num(v)


def vec(v, fmt: str = "{:.3f}") -> str:
    if v is None:
        return NOT_MEASURED
    return ", ".join(num(x, fmt) for x in v)


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out + [""]


def _src(p: Path, base: Path) -> str:
    try:
        return f"`{p.resolve().relative_to(base.resolve()).as_posix()}`"
    except ValueError:
        return f"`{p}`"


# ---- the tables ---------------------------------------------------------------------------------

def runs_table(items, base: Path) -> list[str]:
    head = ["run (metrics.json)", "scenario", "mode", "θ̂ at the end", "λ crosses [s]", "final attitude error",
            "real-time ratio", "wall [s]", "safe-mode entries", "rejected packets flight / ground",
            "MEKF attitude error RMS / max [°]", "sequence numbers ground→flight / flight→ground",
            "ground copy vs flight controller max \\|Δu\\| [N·m] / \\|Δθ̂\\|"]
    rows = []
    for p, m in items:
        est = m.get("estimation_error") or {}
        rej = m.get("rejected_packets") or {}
        seq = m.get("sequence") or {}
        par = m.get("parallel_check") or {}
        rows.append([_src(p.parent, base), num(m.get("scenario")), num(m.get("mode")),
                     vec(m.get("theta_hat_final"), "{:.4f}"), num(m.get("lambda_cross_time_s"), "{:.1f}"),
                     num(m.get("attitude_error_final"), "{:.3e}"), num(m.get("realtime_ratio"), "{:.1f}×"),
                     num(m.get("wall_time_s"), "{:.2f}"), num(m.get("safe_mode_entries"), "{:d}"),
                     (f"{num(rej.get('flight'), '{:d}')} / {num(rej.get('ground'), '{:d}')}" if rej
                      else NOT_MEASURED),
                     (f"{num(est.get('attitude_rms_deg'), '{:.3f}')} / {num(est.get('attitude_max_deg'), '{:.3f}')}"
                      if est else NOT_MEASURED),
                     " / ".join(_seq(seq.get(k)) for k in ("ground_to_flight", "flight_to_ground")) if seq
                     else NOT_MEASURED,
                     f"{num(par.get('max_abs_du_Nm'))} / {num(par.get('max_abs_dtheta'))}" if par else NOT_MEASURED])
    return _table(head, rows)


def _seq(s: dict | None) -> str:
    if not s:
        return NOT_MEASURED
    how = ("contiguous" if s.get("contiguous") else
           f"{num(s.get('gaps'), '{:d}')} gaps, {num(s.get('reordered'), '{:d}')} reordered")
    return f"{num(s.get('count'), '{:d}')} {how}"


def _ours_journal(e: dict | None, fmt: str) -> str:
    if not e:
        return NOT_MEASURED
    ours = e.get("ours")
    cell = vec(ours, fmt) if isinstance(ours, list) else num(ours, fmt)
    j = e.get("journal")
    if isinstance(j, list) and len(j) == 2 and not (isinstance(ours, list) and len(ours) == 2):
        cell += f" ({num(j[0], fmt)}–{num(j[1], fmt)})"        # a range the journal gives (peaks 0.65–0.86)
    elif j is not None:
        cell += f" ({vec(j, fmt) if isinstance(j, list) else num(j, fmt)})"
    return cell


def journal_table(items, base: Path) -> list[str]:
    head = ["case", "λ crosses [s]", "degraded error [%]", "healthy error [%]",
            "max \\|u\\| per degraded wheel, % of non-adaptive", "error-MRP peak after each switch",
            "back under 0.01 after each switch [s]", "final attitude error", "θ̂ at the end"]
    out = []
    for p, table in items:
        out.append(f"From {_src(p, base)} (journal values in brackets where the journal gives one):")
        out.append("")
        rows = []
        for case, t in table.items():
            torque = [f"w{k[len('max_torque_degraded_pct_wheel'):]}: {_ours_journal(e, '{:.3g}')}"
                      for k, e in t.items() if k.startswith("max_torque_degraded_pct_wheel")]
            rows.append([md_cell(case), _ours_journal(t.get("lambda_cross_time_s"), "{:.1f}"),
                         _ours_journal(t.get("mean_error_degraded_pct"), "{:.3g}"),
                         _ours_journal(t.get("mean_error_healthy_pct"), "{:.3g}"),
                         "; ".join(torque) or NOT_MEASURED,
                         _ours_journal(t.get("peak_error_after_switch"), "{:.2f}"),
                         _ours_journal(t.get("settle_after_switch_s"), "{:.0f}"),
                         _ours_journal(t.get("attitude_error_final"), "{:.3e}"),
                         _ours_journal(t.get("theta_hat_final"), "{:.3f}")])
        out += _table(head, rows)
    return out


def flight_bench_table(found: dict, base: Path) -> list[str]:
    head = ["flight benchmark", "median [µs]", "p99 [µs]", "allocations per cycle", "also", "from"]
    rows = []
    for p, b in found.get("bench_controller", []):
        rows.append(["controller step (ICL law, 4 wheels)", us(b.get("median_us")), us(b.get("p99_us")),
                     num(b.get("allocations_per_step")),
                     f"numpy reference {us(b.get('reference_median_us'))} µs ({num(b.get('speedup'), '{:.0f}')}×); "
                     f"tracking options {us(b.get('track_median_us'))} µs", _src(p, base)])
    for p, b in found.get("bench_wheels", []):
        rows.append([f"wheel cycle, {num(b.get('nodes'), '{:d}')} nodes", us(b.get("median_us")),
                     us(b.get("p99_us")), f"{num(b.get('allocations_per_cycle_own_code'))} own code",
                     f"{num(b.get('allocations_per_cycle'))} allocations per cycle with python-can's virtual bus "
                     f"({num(b.get('allocations_per_received_frame'))} per received frame)",
                     _src(p, base)])
    for p, b in found.get("bench_cycle", []):
        att = b.get("with_attitude") or {}
        rows.append(["full flight cycle, link in → link out", us(b.get("median_us")), us(b.get("p99_us")),
                     f"{num(b.get('allocations_per_cycle_without_can_io'))} outside CAN I/O; "
                     f"{num(b.get('allocations_per_cycle'))} in all",
                     f"with the attitude task {us(att.get('median_us'))} µs median" if att else "",
                     _src(p, base)])
    for p, b in found.get("bench_scheduler", []):
        rows.append([f"scheduler start latency, {num(b.get('policy'))}", us(b.get("latency_median_us")),
                     us(b.get("latency_p99_us")), num(b.get("allocations_per_cycle")),
                     f"cyclictest p99 {us(b.get('cyclictest_p99_us'))} µs; missed ticks "
                     f"{num(b.get('missed_ticks'), '{:d}')}", _src(p, base)])
    return _table(head, rows) if rows else [f"{NOT_MEASURED} (no `flightsw bench NAME --json` output given)", ""]


def ground_bench_table(found: dict, base: Path) -> list[str]:
    head = ["ground benchmark", "figure", "also", "from"]
    rows = []
    for p, b in found.get("bench_sil", []):
        also = f"MIL twin {num(b.get('mil_realtime_ratio'), '{:.1f}')}×; all checks passed: " \
               f"{num(b.get('all_checks_passed'))}"
        if b.get("load_average"):
            also += f"; load average during the bench {', '.join(num(x, '{:.2f}') for x in b['load_average'])}"
        if b.get("sil_emulator_process_realtime_ratio_median") is not None:
            also += f"; drives in their own process {num(b['sil_emulator_process_realtime_ratio_median'], '{:.1f}')}×"
        rows.append([f"SIL main job ({num(b.get('scenario'))}, {num(b.get('duration_s'), '{:g}')} s) "
                     f"× {num(b.get('runs'), '{:d}')}",
                     f"{num(b.get('sil_realtime_ratio_median'), '{:.1f}')}× real time, "
                     f"{num(b.get('sil_wall_s_median'), '{:.2f}')} s wall (medians)", also, _src(p, base)])
    for p, b in found.get("bench_identify", []):
        rows.append(["identification, 4000 s 20 Hz 4-wheel wheel log",
                     f"{num(b.get('wheel_log_s'))} s wall, {num(b.get('wheel_log_cpu_s'))} s CPU",
                     f"target ≤ {num(b.get('wheel_log_target_s'), '{:g}')} s", _src(p, base)])
        rows.append(["identification, 4000 s 10 Hz spacecraft log",
                     f"{num(b.get('spacecraft_log_s'))} s wall, {num(b.get('spacecraft_log_cpu_s'))} s CPU",
                     f"target ≤ {num(b.get('spacecraft_log_target_s'), '{:g}')} s", _src(p, base)])
    for p, b in found.get("bench_campaign", []):
        rows.append([f"campaign, {num(b.get('runs'), '{:d}')} runs of {num(b.get('duration_s'), '{:g}')} s",
                     f"{num(b.get('runs_per_min_local_1'))} / {num(b.get('runs_per_min_local_2'))} / "
                     f"{num(b.get('runs_per_min_dask_2'))} runs/min (1 local, 2 local, 2 Dask workers)",
                     f"scaling efficiency with 2 workers {num(b.get('scaling_efficiency_2'))}; overhead "
                     f"{num(b.get('overhead_pct'), '{:.1f}')} %; load average before "
                     f"{', '.join(num(x, '{:.2f}') for x in b.get('loadavg_before') or [])}", _src(p, base)])
    return _table(head, rows) if rows else [f"{NOT_MEASURED} (no `groundsim bench ... --json` output given)", ""]


def markdown(found: dict, base: Path, argv_text: str, now: _dt.datetime | None = None,
             mach: dict | None = None, rev: str | None = None) -> str:
    now = now or _dt.datetime.now(_dt.timezone.utc)
    mach = mach or machine()
    rev = rev or commit()
    load = ", ".join(f"{x:.2f}" for x in mach["load"])
    lines = ["# Results", "",
             f"Generated by `{argv_text}`; do not edit by hand (rerun the command). What the figures mean, "
             f"how they were obtained and how they compare with the papers: [{NOTES}]({NOTES}).", "",
             f"- date: {now.strftime('%Y-%m-%d %H:%M %Z')}",
             f"- commit: {md_cell(rev)}",
             f"- machine: nproc {mach['nproc']}, {md_cell(mach['cpu_model'])}, load average {load} "
             f"(1, 5, 15 min, at generation), {mach['kernel']}, Python {mach['python']}", ""]
    lines += ["## Runs (`groundsim run`)", ""]
    lines += (runs_table(found["run"], base) if found.get("run")
              else [f"{NOT_MEASURED} (no metrics.json given)", ""])
    lines += ["## Journal cases (`groundsim report journal`)", ""]
    lines += (journal_table(found["journal"], base) if found.get("journal")
              else [f"{NOT_MEASURED} (no table.json given)", ""])
    lines += ["## Flight benchmarks (`flightsw bench NAME --json`)", ""]
    lines += flight_bench_table(found, base)
    lines += ["## Ground benchmarks (`groundsim bench NAME --json`)", ""]
    lines += ground_bench_table(found, base)
    if found.get("unread"):
        lines += ["Not read (not a kind this command knows): "
                  + ", ".join(_src(p, base) for p in found["unread"]), ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    from flightsw.cli import HelpFormatter
    ap = argparse.ArgumentParser(prog="groundsim results", formatter_class=HelpFormatter,
                                 description="Write the figures tables (docs/results.md) from the JSON the "
                                             "benchmarks and reports wrote.")
    ap.add_argument("--from", dest="sources", nargs="+", required=True, metavar="DIR_OR_FILE",
                    help="JSON files or directories searched for *.json")
    ap.add_argument("--out", default="docs/results.md", help="the Markdown file written (default: docs/results.md)")
    a = ap.parse_args(argv)
    try:
        found = collect(a.sources)
    except FileNotFoundError as e:
        print(f"groundsim results: no such file or directory: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    # the "from" cells: paths below the sources' common parent (a run directory given itself
    # shows as its name)
    base = Path(os.path.commonpath([Path(x).resolve().parent for x in a.sources]))
    text = markdown(found, base, "groundsim results --from " + " ".join(a.sources) + f" --out {a.out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    n = sum(len(v) for k, v in found.items() if k != "unread")
    print(f"{out}: {n} JSON files read, {len(found['unread'])} not read")
    return 0


if __name__ == "__main__":
    sys.exit(main())
