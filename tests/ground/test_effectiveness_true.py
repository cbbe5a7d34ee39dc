"""ground.sil.effectiveness_true: delivered over commanded torque from the emulator's truth log,
on a log written here (not by the emulator), where the answer is known."""
from __future__ import annotations

import numpy as np
import pytest

from ground.sil import effectiveness_true


def _write_log(path, t_s, tau):
    with open(path, "w") as fh:
        fh.write("t_s," + ",".join(f"tau_body_{i + 1}" for i in range(tau.shape[1])) + "\n")
        for t, row in zip(t_s, tau):
            fh.write(f"{t:.9g}," + ",".join(f"{v:.9g}" for v in row) + "\n")


@pytest.mark.parametrize("extra_rows_at_end", [0, 1, 3])
def test_the_shutdown_rows_at_the_last_sync_time_do_not_count(tmp_path, extra_rows_at_end):
    """Each wheel delivers 0.8, 1.0, 0.5 of its command; the safe stop at the end writes rows
    of zero torque at the last SYNC's time (how many depends on a race): the ratio stays."""
    dt, n = 0.1, 3
    t_cmd = np.arange(0.0, 100.0 + 1e-9, dt)
    rng = np.random.default_rng(4)
    u = rng.uniform(-0.01, 0.01, (t_cmd.size, n))
    phi = np.array([0.8, 1.0, 0.5])
    t_sync = np.arange(0.0, 100.0 + 1e-9, dt / 2)
    k = np.searchsorted(t_cmd, t_sync - 1e-6, side="left") - 1      # the command in force over the row
    tau = np.where(k[:, None] >= 0, u[np.maximum(k, 0)] * phi, 0.0)
    t_log = np.concatenate([t_sync, np.full(extra_rows_at_end, t_sync[-1])])
    tau_log = np.vstack([tau, np.zeros((extra_rows_at_end, n))])
    _write_log(tmp_path / "truth.csv", t_log, tau_log)
    eff = effectiveness_true(tmp_path / "truth.csv", t_cmd, u, max_torque_Nm=1.0, window_s=30.0)
    assert eff == pytest.approx(phi.tolist(), rel=1e-6)
