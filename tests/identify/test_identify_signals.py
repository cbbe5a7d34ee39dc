"""``groundsim identify`` stopped by SIGINT / SIGTERM: one line on stderr, no traceback, exit
130 / 143 (real process, real signals).

The log is long (400 000 rows) so that the identification is still reading or fitting when
the signal comes; the signal is sent once the process shows a SIGTERM handler installed
(``SigCgt`` in /proc/PID/status: Python catches SIGINT by default, SIGTERM only when the
command installs its handler, right before the work starts).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.identify.identify_gen import wheel_log, wheel_model_yaml


@pytest.fixture(scope="module")
def long_log(tmp_path_factory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("sig")
    small, log, model = d / "small.csv", d / "log.csv", d / "model.yaml"
    wheel_log(small, "velocity", {}, n_wheels=4, duration_s=1000.0, seed=3)
    header = small.read_text().splitlines()[0]
    a = np.loadtxt(small, delimiter=",", skiprows=1)
    span = a[-1, 0] + (a[1, 0] - a[0, 0])
    tiles = []
    for k in range(20):                       # the same 1000 s, 20 times, one after the other
        b = a.copy()
        b[:, 0] += k * span
        tiles.append(b)
    np.savetxt(log, np.vstack(tiles), delimiter=",", header=header, comments="", fmt="%.10g")
    wheel_model_yaml(model, "velocity", [])
    return log, model


def _caught(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return int(line.split()[1], 16)
    return 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_identify_signal_one_line_exit_code(tmp_path, long_log, sig):
    log, model = long_log
    p = subprocess.Popen([sys.executable, "-m", "ground.cli", "identify", str(log), "--model", str(model),
                          "--out", str(tmp_path / "out")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         stdin=subprocess.DEVNULL)
    bit = 1 << (signal.SIGTERM - 1)
    while p.poll() is None and not _caught(p.pid) & bit:
        time.sleep(0.01)
    assert p.poll() is None, "identify ended before its SIGTERM handler was seen: " + p.communicate()[1].decode()
    os.kill(p.pid, sig)
    out, err = p.communicate(timeout=600)
    err = err.decode(errors="replace")
    assert p.returncode == 128 + sig, (p.returncode, err)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines == [f"groundsim identify: interrupted by {signal.Signals(sig).name}; the identification "
                     f"did not finish"], err
    assert not (tmp_path / "out" / "identification.json").exists()
