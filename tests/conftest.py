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
