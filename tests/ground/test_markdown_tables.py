"""Every Markdown table the run reports write renders: summary.md of a MIL and a SIL run,
table.md of `groundsim report journal` (tests/markdown_tables.py checks them against the GFM
rules). Also what they say: plain times, a verdict per reference, the short-window warning."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from markdown_tables import tables

ROOT = Path(__file__).resolve().parents[2]


def _groundsim(*args):
    r = subprocess.run([sys.executable, "-m", "ground.cli", *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def test_the_checker_finds_an_unescaped_pipe():
    with pytest.raises(AssertionError, match="unescaped"):
        tables("| a | b |\n|---|---|\n| |σ_BR| | 1 |\n")
    assert tables("| a | b |\n|---|---|\n| \\|σ_BR\\| | 1 |\n") == [[["a", "b"], ["\\|σ_BR\\|", "1"]]]


@pytest.mark.quick
def test_mil_summary_tables_verdicts_and_the_short_window_warning(tmp_path):
    out = tmp_path / "case1"
    r = _groundsim("run", "--mode", "mil", "--scenario", "journal-case1", "--duration", "1500", "--out", str(out),
                   "--quiet", "--no-plots")
    assert "warning: the metric window is only 49.9 s long" in r.stdout
    md = (out / "summary.md").read_text()
    t = tables(md)
    assert t and t[0][0] == ["metric", "this run", "paper", "verdict"]
    rows = {r[0]: r for r in t[0][1:]}
    lam = rows["λ crosses λ̄"]
    assert re.fullmatch(r"\d+(\.\d)? s", lam[1]) and lam[2] == "720 s" and lam[3].startswith("met: ")
    healthy = rows["mean estimation error, healthy (%)"]
    assert re.match(r"(met|not met): [0-9.]+ (≤|>) 6\.38 \([0-9.e-]+× the journal's\)$", healthy[3]), healthy
    # window 1450.1 s .. 1500 s: 50 s
    assert "**Warning**: the metric window is only 49.9 s long" in md
    assert not re.search(r"e[+-]\d+ s\b", md) and "DESIGN" not in md      # times without exponents


@pytest.mark.slow
def test_sil_summary_says_met_for_paper_hil_in_plain_times(tmp_path):
    out = tmp_path / "hil"
    _groundsim("run", "--scenario", "paper-hil", "--out", str(out), "--quiet", "--no-plots")
    md = (out / "summary.md").read_text()
    t = tables(md)
    verdict = [r for tab in t for r in tab if r[0].startswith("max over the wheels of")]
    assert verdict and verdict[0][1] in ("met: 0.037 ≤ 0.04",), verdict
    assert "Why the degraded wheels' error is above the healthy wheels'" in md
    assert not re.search(r"e[+-]\d+ s\b", md) and "DESIGN" not in md and "issue 1" not in md


def test_journal_table_md_renders_and_gives_the_ratio(tmp_path):
    out = tmp_path / "journal"
    _groundsim("report", "journal", "--cases", "journal-case1,journal-case2", "--duration", "1600", "--out", str(out),
               "--no-plots")
    md = (out / "table.md").read_text()
    t = tables(md)
    assert len(t) == 2 and all(tab[0] == ["metric", "ours", "journal", "tolerance", "within"] for tab in t)
    att = [r for r in t[0] if r[0] == "\\|σ_BR\\| at the end"]
    assert att, [r[0] for r in t[0]]
    # beside every verdict on a single number: the ratio (a time: how far from the journal's)
    single = [r for r in t[0][1:] if r[4] != "—" and not r[1].startswith("[")]
    assert len(single) >= 3, t[0]
    for r in single:
        assert re.search(r"\(([0-9.e+-]+× the journal's|[0-9.]+ s (after|before) the journal's)\)$", r[4]), r
    lam = [r for r in t[0] if r[0].startswith("λ crosses")][0]
    assert lam[4] == "yes (0.1 s after the journal's)", lam
    for case in ("journal-case1", "journal-case2"):
        tables((out / case / "summary.md").read_text())
    assert "DESIGN" not in md


@pytest.mark.quick
def test_the_user_guide_tables_render_and_list_every_live_field():
    text = (ROOT / "docs" / "guide" / "using.md").read_text()
    t = tables(text)
    live = next(tab for tab in t if tab[0] == ["field", "type", "what"])
    listed = " ".join(r[0] for r in live[1:])
    # the fields ground.sil.LiveView sends (read from its source, not from a run)
    src = (ROOT / "ground" / "sil.py").read_text()
    body = src[src.index("class LiveView"):src.index("def close(self)", src.index("class LiveView"))]
    keys = set(re.findall(r'd\[f?"([a-zA-Z_]+)', body))
    for k in keys:
        assert k.split("{")[0] in listed, k


@pytest.mark.quick
def test_every_markdown_file_of_the_repository_renders_its_tables():
    files = [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))
    for f in files:
        try:
            tables(f.read_text())
        except AssertionError as e:
            raise AssertionError(f"{f.relative_to(ROOT)}: {e}") from None
