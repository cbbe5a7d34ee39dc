"""The EPOS4 emulator runs in plain Python (NUMBA_DISABLE_JIT=1) and gives the compiled result.

Its physics, readouts and steady SYNC pass reach their buffers by address
(``flightsw.nbptr``'s casts, ctypes pointers when numba is off): a cast that exists only as a
numba intrinsic, or a ``.compile`` call on a kernel, stops the emulator's start-up without the
JIT (both did once). Each run is its own process (the JIT switch is read at numba's import): the
EPOS4 master brings four emulated drives up and runs 300 cycles of velocity commands whose
square wave drives the current limit in and out; every frame on the bus, in order, and every physics state must agree.
"""
from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[3]

_RUN = r"""
import math, pickle, sys, uuid
import can
from flightsw import kernels
from flightsw.clock import ManualClock
from flightsw.drivers.epos4.driver import Epos4Driver
from ground.drives.epos4.emulator import Epos4Emulator
IDS = [1, 2, 3, 4]
ch = "nojit-" + uuid.uuid4().hex
eb, mb, sniffer = (can.Bus(interface="rwhil_inproc", channel=ch) for _ in range(3))
clk = ManualClock(0.0)
emu = Epos4Emulator.builtin(eb, IDS, clk, steady_sync=True)
drv = Epos4Driver(mb, IDS, clk, directions=(1, -1, -1, 1), mode="velocity", pump=emu.poll)
frames = []
drv.bring_up()
for k in range(300):
    clk.advance(0.05)
    big = 1.0 if (k // 25) % 2 == 0 else -1.0
    drv.cmd[:] = [big * 250.0 + 20.0 * math.sin(0.1 * k + j) for j in range(4)]
    drv.cycle(clk.t_s)
    emu.step(clk.t_s)
    m = sniffer.recv(timeout=0)
    while m is not None:
        frames.append((m.arbitration_id, bytes(m.data)))
        m = sniffer.recv(timeout=0)
state = {n: emu.node(n).physics._s.copy() for n in IDS}
with open(sys.argv[1], "wb") as f:
    pickle.dump({"frames": frames, "state": state, "steady": emu.steady_syncs}, f)
for b in (eb, mb, sniffer):
    b.shutdown()
print("jit" if kernels.JIT else "python")
"""


def _run(tmp_path, jit_switched, jit: bool) -> dict:
    out = tmp_path / ("jit.pkl" if jit else "python.pkl")
    jit_switched(_RUN, [out], jit)
    with open(out, "rb") as f:
        return pickle.load(f)


@pytest.mark.slow
def test_emulator_plain_python_equals_compiled(tmp_path, jit_switched):
    compiled = _run(tmp_path, jit_switched, jit=True)
    plain = _run(tmp_path, jit_switched, jit=False)
    assert compiled["steady"] > 250                   # the steady pass handled the cycles
    assert plain["steady"] == compiled["steady"]
    assert len(plain["frames"]) == len(compiled["frames"]) > 2000
    assert plain["frames"] == compiled["frames"]
    for n, s in compiled["state"].items():
        np.testing.assert_allclose(plain["state"][n], s, rtol=1e-12, atol=1e-12)
