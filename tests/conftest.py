"""Fixtures shared by every test folder.

``jit_switched``: run a Python snippet in a process of its own with numba's JIT on or off
(``NUMBA_DISABLE_JIT``, which numba reads once, at its import) and the checkout first on the
path; it must exit 0 and print ``jit`` or ``python`` last, as ``flightsw.kernels.JIT`` says, so
a test cannot compare a compiled run with itself.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run_jit_switched(script: str, args, jit: bool, timeout_s: float = 900.0) -> str:
    env = dict(os.environ)
    env.pop("NUMBA_DISABLE_JIT", None)
    if not jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    r = subprocess.run([sys.executable, "-c", script, *map(str, args)], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout_s)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.split()[-1] == ("jit" if jit else "python"), r.stdout[-500:]
    return r.stdout


@pytest.fixture
def jit_switched():
    """``jit_switched(script, args, jit, timeout_s=900)``: see the module docstring."""
    return _run_jit_switched


# ---- the quick subset (tools/run-tests --quick) ------------------------------------------------
# Everything not marked slow, hardware or index, except the folders and files below (end to end,
# campaigns, deployment, the profiler, identification on 4000 s logs, the paper reports, MEKF
# statistics) and the tests that start a child process to count allocations or run with the
# JIT off; a test marked ``quick`` explicitly is in whatever its file. About 3 minutes on 2
# cores; the whole suite (tools/run-tests) is what CI runs.
QUICK_EXCLUDED_PATHS = (
    "tests/e2e/", "tests/ground/campaign/", "tests/deploy/",
    # identification on long logs (the rest of tests/ground/identify/ is quick)
    "tests/ground/identify/test_basilisk_log.py", "tests/ground/identify/test_close_loop_model_effects.py",
    "tests/ground/identify/test_foreign_log.py", "tests/ground/identify/test_input_problems.py",
    "tests/ground/identify/test_noise_judgement.py", "tests/ground/identify/test_stickslip_identify.py",
    "tests/ground/identify/test_truth_identify.py", "tests/ground/identify/test_truth_model_effects.py",
    "tests/ground/identify/test_wheel_imbalance_identify.py",
    "tests/flightsw/test_profile.py", "tests/flightsw/test_nojit.py", "tests/flightsw/test_sdnotify.py", "tests/flightsw/test_warmup.py",
    "tests/ground/report/test_paper_report.py", "tests/ground/test_mekf.py", "tests/ground/report/test_markdown_tables.py",
    "tests/ground/identify/test_flightsw_wheel_log.py", "tests/ground/drives/epos4/test_emulator_nojit.py",
    "tests/ground/drives/epos4/test_emulator_own_process.py", "tests/ground/test_progress.py",
    "tests/flightsw/control/test_icl_closed_loop.py", "tests/ground/test_replay.py", "tests/flightsw/test_kernels.py",
)
QUICK_EXCLUDED_NAMES = ("allocat", "nojit", "plain_python", "million_ticks", "imbalance", "two_undeclared")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("quick"):
            continue
        if any(item.get_closest_marker(m) for m in ("slow", "hardware", "index")):
            continue
        rel = Path(str(item.fspath)).resolve().relative_to(ROOT).as_posix()
        if rel.startswith(QUICK_EXCLUDED_PATHS) or any(s in item.name for s in QUICK_EXCLUDED_NAMES):
            continue
        item.add_marker(pytest.mark.quick)
