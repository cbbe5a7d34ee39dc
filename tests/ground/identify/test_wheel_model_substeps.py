"""The wheel model without its substep trajectories (what the fits of a long log use when the
read-out is the rows' own samples): the same rows, bit for bit, in a fifth of the memory."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from identify_gen import J_RW, K_T, TAU_V, wheel_commands  # noqa: E402

from ground.identify.wheel import OFF, P_COULOMB, P_DELAY, P_FILTER, P_QUANT, Readout, WheelModelSim  # noqa: E402


@pytest.mark.parametrize("mode", ["velocity", "current"])
def test_rows_are_the_same_without_substeps(mode):
    t = np.arange(0.0, 120.0, 0.05)
    c = wheel_commands(mode, t, 2)
    p = OFF.copy()
    p[P_COULOMB], p[P_DELAY], p[P_FILTER], p[P_QUANT] = 2e-3, 0.013, 0.03, 0.01
    w0 = float(c[0]) if mode == "velocity" else 60.0
    full = WheelModelSim(t, c, mode, J_RW, K_T, TAU_V)
    lean = WheelModelSim(t, c, mode, J_RW, K_T, TAU_V, keep_substeps=False)
    v1, i1 = (x.copy() for x in full.run(p, w0))
    v2, i2 = lean.run(p, w0)
    assert np.array_equal(v1, v2) and np.array_equal(i1, i2)
    # the rows are the substep trajectory's every fourth point (what the full model keeps)
    assert np.array_equal(v1, full.vel_sub[: (t.size - 1) * full.substeps + 1: full.substeps])
    held = sum(a.nbytes for a in vars(lean).values() if isinstance(a, np.ndarray))
    kept = sum(a.nbytes for a in vars(full).values() if isinstance(a, np.ndarray))
    assert held < 0.25 * kept
    # a read-out between the rows needs the substeps: refused, not extrapolated
    lean.readout = Readout(vel_offset_s=0.02)
    with pytest.raises(RuntimeError, match="substep"):
        lean.run(p, w0)
