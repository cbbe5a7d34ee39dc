"""`groundsim run` with stdout on a pipe (a CI log, `> file`): periodic progress lines arrive
while the run is going, with simulated time, real-time ratio and ETA; stderr stays empty
(the live \\r line is for terminals only)."""
from __future__ import annotations

import re
import subprocess
import sys
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LINE = re.compile(r"^progress: (?P<name>\S+): t = +(?P<t>[\d.]+) / (?P<total>\d+) s \( *(?P<pct>[\d.]+) %\), "
                  r"+(?P<rt>\d+)x real time, ETA (?P<eta>\d+ s|\?)$")


def test_progress_lines_on_a_pipe(tmp_path):
    src = (ROOT / "ground/scenarios/journal-case1.yaml").read_text()
    sat = (ROOT / "ground/scenarios/satellite-journal.yaml").resolve()
    sc = tmp_path / "short.yaml"
    sc.write_text(src.replace("satellite: satellite-journal.yaml", f"satellite: {sat}")
                  .replace("duration_s: 4000", "duration_s: 3000"))
    p = subprocess.Popen([sys.executable, "-m", "ground.cli", "run", "--mode", "mil", "--scenario", str(sc),
                          "--out", str(tmp_path / "out"), "--no-baseline", "--no-plots", "--progress-every", "0"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    progress, rest, alive_when_read = [], [], []
    err = []
    te = threading.Thread(target=lambda: err.append(p.stderr.read()), daemon=True)
    te.start()
    try:
        for line in p.stdout:                 # read as they come: the lines are flushed one by one
            if line.startswith("progress: "):
                progress.append(line.rstrip("\n"))
                alive_when_read.append(p.poll() is None)
            else:
                rest.append(line)
        rc = p.wait(timeout=600)
    finally:
        if p.poll() is None:
            p.kill()
    te.join(timeout=10)
    assert rc == 0, err
    assert err == [""]
    # --progress-every 0: every report the MIL loop makes, one per 256 control steps (25.6 s
    # simulated) for k = 0, 256, ... < 30000 steps: ceil(30000 / 256) = 118 lines
    assert len(progress) == 118, progress[:3]
    assert any(alive_when_read), "no progress line arrived before the run ended"
    parsed = [LINE.match(s) for s in progress]
    assert all(parsed), [s for s, m in zip(progress, parsed) if not m][:3]
    t = [float(m["t"]) for m in parsed]
    assert max(abs(a - 25.6 * k) for k, a in enumerate(t)) < 0.05
    assert all(m["eta"] != "?" for m in parsed[1:])
    assert {m["total"] for m in parsed} == {"3000"} and {m["name"] for m in parsed} == {"journal-case1"}
    # percent matches the simulated time
    assert all(abs(float(m["pct"]) - 100 * float(m["t"]) / 3000) < 0.06 for m in parsed)
    # the final summary still follows the progress
    assert rest and rest[0].startswith("journal-case1: wrote")
    # what does not apply is said, with the reason, not printed as None
    out = "".join(rest)
    assert "None" not in out
    assert "safe_mode_entries: not applicable (MIL runs the control tasks only" in out
    assert "max_torque_degraded_pct: not applicable (no non-adaptive baseline run" in out
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "MIL wall time" in summary and "| — |" not in summary


def test_one_progress_class_serves_the_run_and_the_campaign():
    """ground.progress.Progress is the one home: the run's line (MIL/SIL) and the campaign's
    line are its wordings, on streams that are not terminals (plain lines, no \\r)."""
    import io

    from ground import mil, sil
    from ground.campaign import engine
    from ground.progress import Progress
    assert mil.Progress is Progress and sil.Progress is Progress
    assert not hasattr(engine, "Progress") or engine.Progress is Progress

    out, err = io.StringIO(), io.StringIO()
    p = Progress("run", 100.0, line_period_s=0.0, line_stream=out, live_stream=err)
    assert not p.live
    p.update(25.0)
    p.done()
    (line,) = out.getvalue().splitlines()
    m = LINE.match(line)
    assert m and m["name"] == "run" and float(m["t"]) == 25.0 and float(m["pct"]) == 25.0
    # the ETA is what is left at the rate so far: 25 s simulated in 5 s of wall time is 5x real
    # time, and the 75 s left take 15 s
    m = LINE.match("progress: " + p.text(25.0, 5.0))
    assert m and int(m["rt"]) == 5 and m["eta"] == "15 s"
    assert err.getvalue() == ""

    s = io.StringIO()
    c = engine.campaign_progress(10, 4, stream=s, log_every_s=0.0)
    c.update(0, running=2, failed=0)              # a resumed campaign: 4 on disk, none new yet
    c.update(3, running=1, failed=1)
    c.done(final_line=True, running=0)
    lines = s.getvalue().splitlines()
    assert [ln.split(",")[0] for ln in lines] == ["campaign: 4/10 runs done", "campaign: 7/10 runs done",
                                                  "campaign: 7/10 runs done"]
    assert lines[0].endswith("ETA ?") and "2 in flight" in lines[0]
    assert "1 failed, 0 in flight" in lines[2]
