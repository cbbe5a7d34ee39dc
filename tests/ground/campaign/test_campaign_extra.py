"""pyarrow is the ``campaign`` extra, not a runtime dependency: without it ``groundsim campaign``
exits 2 before any run, naming ``pip install '.[campaign]'``; ``--only K`` (no table) and the
other tools run. "Without it" is a child Python in which ``import pyarrow`` fails (a
sitecustomize puts None in sys.modules: the ImportError an absent package gives)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[3]


def without_pyarrow(tmp_path: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    site = tmp_path / "no-pyarrow"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text("import sys\nsys.modules['pyarrow'] = None\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(ROOT)]), MPLBACKEND="Agg")
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env=env)


def spec(tmp_path: Path) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({
        "name": "c", "scenario": "journal-case1", "runs": 2, "seed": 3, "time_limit_s": 120,
        "parameters": {"duration_s": {"dist": "fixed", "value": 20.0}},
        "criteria": {"attitude_small": "attitude_error_final < 1"}}, sort_keys=False))
    return p


def test_the_blocker_works(tmp_path):
    r = without_pyarrow(tmp_path, "-c", "import pyarrow")
    assert r.returncode == 1 and "ModuleNotFoundError" in r.stderr    # an ImportError subclass


def test_campaign_without_pyarrow_is_exit_2_naming_the_extra_before_any_run(tmp_path):
    out = tmp_path / "out"
    r = without_pyarrow(tmp_path, "-m", "ground.cli", "campaign", str(spec(tmp_path)), "--out", str(out),
                        "--workers", "1", "--quiet")
    assert r.returncode == 2, r.stderr
    assert "pip install '.[campaign]'" in r.stderr and "pyarrow" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (out / "runs").exists() or not list((out / "runs").iterdir())     # nothing ran


def test_only_and_the_other_tools_run_without_pyarrow(tmp_path):
    out = tmp_path / "out"
    r = without_pyarrow(tmp_path, "-m", "ground.cli", "campaign", str(spec(tmp_path)), "--out", str(out),
                        "--only", "1", "--no-plots")
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "run-00001" / "metrics.json").read_text())
    r = without_pyarrow(tmp_path, "-m", "ground.cli", "run", "--mode", "mil", "--scenario", "journal-case1",
                        "--duration", "5", "--out", str(tmp_path / "mil"), "--quiet", "--no-plots", "--no-baseline")
    assert r.returncode == 0, r.stderr
    # the flight software imports nothing of it
    r = without_pyarrow(tmp_path, "-c", "import flightsw.service, flightsw.topology, flightsw.cli; "
                        "import ground.sil, ground.mil, ground.replay")
    assert r.returncode == 0, r.stderr
