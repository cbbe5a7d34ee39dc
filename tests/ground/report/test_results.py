"""`groundsim results` (ground/report/results.py): docs/results.md's tables from the JSON the
benchmarks and reports write. Small JSON files of each kind, written here with values chosen
here, go through the real command (a subprocess); the tables must render (GFM, the checker of
markdown_tables.py) and hold those values, rounded as stated, in the right cells; the header
must name this checkout's commit and this machine."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

from markdown_tables import tables

ROOT = Path(__file__).resolve().parents[3]

RUN = {"scenario": "paper-hil", "mode": "sil", "theta_hat_final": [0.974912, 0.962981, 0.524849, 0.98634],
       "lambda_cross_time_s": 745.14, "attitude_error_final": 1.96612e-05, "realtime_ratio": 533.14,
       "wall_time_s": 7.504, "safe_mode_entries": 0, "rejected_packets": {"flight": 0, "ground": 3},
       "estimation_error": {"attitude_rms_deg": 0.09412, "attitude_max_deg": 0.3},
       "sequence": {"ground_to_flight": {"count": 40001, "gaps": 0, "reordered": 0, "contiguous": True},
                    "flight_to_ground": {"count": 80001, "gaps": 2, "reordered": 1, "contiguous": False}},
       "parallel_check": {"max_abs_du_Nm": 0.0, "max_abs_dtheta": 0.0}}


def _e(ours, journal=None):
    return {"ours": ours, "journal": journal, "window_s": [0, 4000], "tolerance": None, "within_tolerance": None}


TABLE = {
    "journal-case1": {"lambda_cross_time_s": _e(720.14, 720.0), "mean_error_degraded_pct": _e(0.2812, 1.38),
                      "mean_error_healthy_pct": _e(0.06213, 6.38), "max_torque_degraded_pct_wheel3": _e(1.5012, 6.46),
                      "peak_error_after_switch": _e([0.781, 0.712, 0.68], [0.65, 0.86]), "settle_after_switch_s": _e([109.2, 106, 105]),
                      "attitude_error_final": _e(9.114e-09), "theta_hat_final": _e([1.0, 0.99995, 0.0002, 1.0])},
    "journal-case3": {"lambda_cross_time_s": _e(739.8), "mean_error_degraded_pct": _e(0.1234),
                      "mean_error_healthy_pct": _e(0.3049), "max_torque_degraded_pct_wheel2": _e(0.005),
                      "max_torque_degraded_pct_wheel5": _e(80.94)},
}

BENCH = {
    "controller.json": {"median_us": 1.764, "p99_us": 3.71, "reference_median_us": 175.2, "reference_p99_us": 200.0,
                        "speedup": 99.3, "track_median_us": 2.254, "allocations_per_step": 0},
    "wheels.json": {"bench": "wheels", "nodes": 4, "median_us": 60.12, "p99_us": 118.4,
                    "allocations_per_cycle_own_code": 0.0, "allocations_per_cycle": 8.64,
                    "allocations_per_received_frame": 52.0},
    "cycle.json": {"median_us": 110.4, "p99_us": 206.1, "per_task_median_us": {"link_in": 20.0},
                   "allocations_per_cycle": 342.0, "allocations_per_cycle_without_can_io": 2.0,
                   "with_attitude": {"median_us": 150.25}},
    "identify.json": {"bench": "identify", "wheel_log_s": 1.19, "wheel_log_cpu_s": 1.05, "wheel_log_target_s": 2.0,
                      "spacecraft_log_s": 0.75, "spacecraft_log_cpu_s": 0.52, "spacecraft_log_target_s": 1.0},
    "sil.json": {"scenario": "paper-hil", "duration_s": 4000.0, "runs": 3, "sil_realtime_ratio_median": 533.1,
                 "sil_wall_s_median": 7.5, "mil_realtime_ratio": 4592.0, "all_checks_passed": True,
                 "load_average": [1.234, 0.5, 0.25]},
}


def _write(d: Path, obj) -> None:
    d.parent.mkdir(parents=True, exist_ok=True)
    d.write_text(json.dumps(obj))


def _results(tmp_path, *sources) -> str:
    out = tmp_path / "out" / "results.md"
    r = subprocess.run([sys.executable, "-m", "ground.cli", "results", "--from", *map(str, sources),
                        "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return out.read_text()


def _table_with(text: str, first_head: str) -> list[dict]:
    """The rows (header → cell) of the one table whose first header cell is ``first_head``."""
    found = [t for t in tables(text) if t[0][0] == first_head]
    assert len(found) == 1, [t[0][0] for t in tables(text)]
    head, *rows = found[0]
    return [dict(zip(head, r)) for r in rows]


def _fixtures(tmp_path) -> list[Path]:
    _write(tmp_path / "runs" / "main" / "metrics.json", RUN)
    _write(tmp_path / "journal" / "table.json", TABLE)
    # a journal case's own report folder: in the journal table, not a second row of runs
    _write(tmp_path / "journal" / "journal-case1" / "metrics.json", dict(RUN, scenario="journal-case1", mode="mil"))
    _write(tmp_path / "journal" / "notes.json", {"journal-case1": ["a note"]})
    _write(tmp_path / "journal" / "journal-case5" / "case5.json", {"tracking": []})
    for name, obj in BENCH.items():
        _write(tmp_path / "bench" / name, obj)
    _write(tmp_path / "other" / "settings.json", {"colour": "blue"})
    (tmp_path / "other" / "half.json").write_text('{"median_us": 1')
    return [tmp_path / "runs", tmp_path / "journal", tmp_path / "bench", tmp_path / "other"]


def test_each_kind_of_json_lands_in_its_table_rounded_as_stated(tmp_path):
    text = _results(tmp_path, *_fixtures(tmp_path))

    runs = _table_with(text, "run (metrics.json)")
    assert len(runs) == 1
    r = runs[0]
    assert r["run (metrics.json)"] == "`runs/main`"
    assert (r["scenario"], r["mode"]) == ("paper-hil", "sil")
    assert r["θ̂ at the end"] == "0.9749, 0.9630, 0.5248, 0.9863"
    assert r["λ crosses [s]"] == "745.1"
    assert r["final attitude error"] == "1.966e-05"
    assert r["real-time ratio"] == "533.1×"
    assert r["wall [s]"] == "7.50"
    assert r["rejected packets flight / ground"] == "0 / 3"
    assert r["MEKF attitude error RMS / max [°]"] == "0.094 / 0.300"
    assert r["sequence numbers ground→flight / flight→ground"] == "40001 contiguous / 80001 2 gaps, 1 reordered"

    cases = {c["case"]: c for c in _table_with(text, "case")}
    assert set(cases) == {"journal-case1", "journal-case3"}
    c1, c3 = cases["journal-case1"], cases["journal-case3"]
    assert c1["λ crosses [s]"] == "720.1 (720.0)"
    assert c1["degraded error [%]"] == "0.281 (1.38)"
    assert c1["healthy error [%]"] == "0.0621 (6.38)"
    assert c1["max \\|u\\| per degraded wheel, % of non-adaptive"] == "w3: 1.5 (6.46)"
    assert c1["error-MRP peak after each switch"] == "0.78, 0.71, 0.68 (0.65–0.86)"     # the journal's range
    assert c1["θ̂ at the end"] == "1.000, 1.000, 0.000, 1.000"
    assert c3["degraded error [%]"] == "0.123"                      # no journal value: no brackets
    assert c3["max \\|u\\| per degraded wheel, % of non-adaptive"] == "w2: 0.005; w5: 80.9"
    assert c3["final attitude error"] == "—"                         # not in that case's table

    bench = {b["flight benchmark"]: b for b in _table_with(text, "flight benchmark")}
    ctl = bench["controller step (ICL law, 4 wheels)"]
    assert (ctl["median [µs]"], ctl["p99 [µs]"], ctl["allocations per cycle"]) == ("1.76", "3.71", "0")
    assert "175 µs (99×)" in ctl["also"]
    wh = bench["wheel cycle, 4 nodes"]
    assert (wh["median [µs]"], wh["p99 [µs]"], wh["allocations per cycle"]) == ("60.1", "118", "0 own code")
    assert wh["also"] == "8.64 allocations per cycle with python-can's virtual bus (52 per received frame)"
    cy = bench["full flight cycle, link in → link out"]
    assert (cy["median [µs]"], cy["p99 [µs]"]) == ("110", "206")
    assert cy["allocations per cycle"] == "2 outside CAN I/O; 342 in all"
    assert cy["also"] == "with the attitude task 150 µs median"

    ground = {b["ground benchmark"]: b for b in _table_with(text, "ground benchmark")}
    assert ground["SIL main job (paper-hil, 4000 s) × 3"]["figure"] == "533.1× real time, 7.50 s wall (medians)"
    assert ground["SIL main job (paper-hil, 4000 s) × 3"]["also"] == \
        "MIL twin 4592.0×; all checks passed: yes; load average during the bench 1.23, 0.50, 0.25"
    assert ground["identification, 4000 s 20 Hz 4-wheel wheel log"]["figure"] == "1.19 s wall, 1.05 s CPU"
    assert ground["identification, 4000 s 10 Hz spacecraft log"]["also"] == "target ≤ 1 s"

    unread = [line for line in text.splitlines() if line.startswith("Not read")]
    assert len(unread) == 1 and "`other/half.json`" in unread[0] and "`other/settings.json`" in unread[0]
    assert "journal/" not in unread[0]                              # the journal report's own files


def test_the_header_names_the_date_this_commit_and_this_machine(tmp_path):
    _write(tmp_path / "runs" / "main" / "metrics.json", RUN)
    text = _results(tmp_path, tmp_path / "runs")
    head = text.split("## ")[0]
    h = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    assert re.search(rf"^- commit: {h} \(", head, re.M), head
    assert re.search(r"^- date: \d{4}-\d\d-\d\d \d\d:\d\d UTC$", head, re.M), head
    m = re.search(r"^- machine: nproc (\d+), (.+), load average ([\d.]+), ([\d.]+), ([\d.]+) ", head, re.M)
    assert m, head
    assert int(m.group(1)) == len(os.sched_getaffinity(0))
    models = [line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
              if line.startswith("model name")]
    if models:
        assert m.group(2) == models[0]
    assert "[results-notes.md](results-notes.md)" in head
    # the sections with nothing given say so instead of leaving a table out silently
    assert "## Journal cases" in text and "— (no table.json given)" in text


def test_a_source_that_does_not_exist_is_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ground.cli", "results", "--from", str(tmp_path / "nothing"),
                        "--out", str(tmp_path / "r.md")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "nothing" in r.stderr
    assert not (tmp_path / "r.md").exists()


def test_the_committed_results_page_is_generated_and_links_its_notes():
    text = (ROOT / "docs" / "results.md").read_text()
    assert "Generated by `groundsim results --from" in text
    assert re.search(r"^- commit: [0-9a-f]{7,}", text, re.M)
    assert re.search(r"^- machine: nproc \d+, ", text, re.M)
    tables(text)                                                    # every table renders
    assert (ROOT / "docs" / "results-notes.md").is_file()
