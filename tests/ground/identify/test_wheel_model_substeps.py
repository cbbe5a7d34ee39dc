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


@pytest.mark.parametrize("mode", ["velocity", "current"])
def test_shooting_rows_are_the_same_without_substeps(mode):
    """The multiple-shooting re-starts read the model's past rows: from the substeps or, when
    none are kept, from the rows themselves; at the rows' own samples the two agree bit for
    bit, and the re-starts do move the trajectory toward the measured speed."""
    t = np.arange(0.0, 120.0, 0.05)
    c = wheel_commands(mode, t, 2)
    p = OFF.copy()
    p[P_COULOMB], p[P_FILTER] = 2e-3, 0.03
    w0 = float(c[0]) if mode == "velocity" else 60.0
    full = WheelModelSim(t, c, mode, J_RW, K_T, TAU_V)
    lean = WheelModelSim(t, c, mode, J_RW, K_T, TAU_V, keep_substeps=False)
    v_open = full.run(p, w0)[0].copy()
    y = v_open + 3.0                  # a "measured" speed 3 rad/s above the model's
    for m in (full, lean):
        m.y_meas, m.restart_rows, m.window_rows = y, 100, 50
    v1 = full.shoot(full.run(p, w0)[0].copy(), y)
    v2 = lean.shoot(lean.run(p, w0)[0].copy(), y)
    assert np.array_equal(v1, v2)
    # past the first segment (its initial speed is the base parameter's) the offset is taken
    if mode == "current":
        # exactly, in every segment where neither speed comes near zero (elsewhere the
        # friction's sign makes the shift nonlinear)
        far = np.array([np.min(np.abs(v_open[k:k + 100])) > 20.0 for k in range(100, t.size, 100)])
        err = np.array([np.max(np.abs((y - v1)[k:k + 100])) for k in range(100, t.size, 100)])
        assert far.sum() >= 10 and np.all(err[far] < 1e-4)
    else:
        assert np.mean(np.abs((y - v1)[100:])) < np.mean(np.abs((y - v_open)[100:]))
