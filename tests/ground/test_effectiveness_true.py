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


def test_a_window_with_next_to_no_command_is_not_available(tmp_path):
    """Wheels 1-2 commanded at 1e-4 N m while they put 5e-3 N m of other torque on the body
    (a 20 s run's spin-up): their least-squares ratio is noise (standard error ~2) and must
    not be reported; wheel 3, commanded at 1e-2 N m under the same disturbance, is (0.7)."""
    dt, n = 0.1, 3
    t_cmd = np.arange(0.0, 20.0 + 1e-9, dt)
    rng = np.random.default_rng(7)
    u = np.column_stack([rng.uniform(-1e-4, 1e-4, t_cmd.size), rng.uniform(-1e-4, 1e-4, t_cmd.size),
                         rng.uniform(-1e-2, 1e-2, t_cmd.size)])
    t_sync = np.arange(0.0, 20.0 + 1e-9, dt / 2)
    k = np.searchsorted(t_cmd, t_sync - 1e-6, side="left") - 1
    disturbance = rng.normal(0.0, 5e-3, (t_sync.size, n))
    tau = np.where(k[:, None] >= 0, u[np.maximum(k, 0)] * 0.7, 0.0) + disturbance
    _write_log(tmp_path / "truth.csv", t_sync, tau)
    eff = effectiveness_true(tmp_path / "truth.csv", t_cmd, u, max_torque_Nm=1.0)
    assert eff[0] is None and eff[1] is None
    assert eff[2] == pytest.approx(0.7, abs=0.1)
