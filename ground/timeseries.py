"""The run's time series: a preallocated table filled once per control period, then
written as ``timeseries.csv`` (one header line, one row per period, SI units).

Columns (N wheels): ``time_s, mode, sigma_BN1..3, omega_BN_B_x..z (rad/s), sigma_BR1..3
(error MRP), sigma_RN1..3, Omega1..N_rad_s, u_cmd1..N_Nm (controller's u, saturated),
u_body1..N_Nm (torque each wheel actually delivered to the body, mean over the period, from
the wheel's momentum change, friction included), theta_hat1..N, phi1..N (truth health),
lambda_min, icl_active, residual1..3_Nm``.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from contextlib import contextmanager

import numpy as np
from flightsw.kernels import kernel


# One policy for every output file (reports, CSVs, logs, plots): 0644 masked by the umask,
# as open() and flightsw's recorders create them; only key files are 0600 (flightsw.link.auth).
OUTPUT_FILE_MODE = 0o644


def output_file_mode() -> int:
    """OUTPUT_FILE_MODE with the process umask applied (for files made by mkstemp, which is 0600)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return OUTPUT_FILE_MODE & ~mask


@contextmanager
def atomic_output(path: str | Path, mode: str = "w", **open_kw):
    """Write ``path`` all or nothing: a temp file beside it with the shared output mode, flushed
    and fsynced, then renamed over it; on any error the temp file is removed and ``path`` is
    untouched. The one way ground code writes an output file."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=str(p.parent or "."))
    try:
        os.fchmod(fd, output_file_mode())        # mkstemp makes 0600: outputs share one mode
        with os.fdopen(fd, mode, **open_kw) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def columns(n: int) -> list[str]:
    c = ["time_s", "mode", "sigma_BN1", "sigma_BN2", "sigma_BN3",
         "omega_BN_B_x", "omega_BN_B_y", "omega_BN_B_z",
         "sigma_BR1", "sigma_BR2", "sigma_BR3", "sigma_RN1", "sigma_RN2", "sigma_RN3"]
    c += [f"Omega{i + 1}_rad_s" for i in range(n)]
    c += [f"u_cmd{i + 1}_Nm" for i in range(n)]
    c += [f"u_body{i + 1}_Nm" for i in range(n)]
    c += [f"theta_hat{i + 1}" for i in range(n)]
    c += [f"phi{i + 1}" for i in range(n)]
    c += ["lambda_min", "icl_active", "residual1_Nm", "residual2_Nm", "residual3_Nm"]
    return c


@kernel
def _record(rec, k, t, mode, x, sigma_BR, sigma_RN, u_cmd, u_body, theta_hat, phi, lam, icl, residual):
    n = u_cmd.shape[0]
    row = rec[k]
    row[0] = t; row[1] = mode
    for j in range(6):
        row[2 + j] = x[3 + j] if j < 3 else x[j - 3]
    for j in range(3):
        row[8 + j] = sigma_BR[j]; row[11 + j] = sigma_RN[j]
    b = 14
    for i in range(n):
        row[b + i] = x[6 + i]
        row[b + n + i] = u_cmd[i]
        row[b + 2 * n + i] = u_body[i]
        row[b + 3 * n + i] = theta_hat[i]
        row[b + 4 * n + i] = phi[i]
    b += 5 * n
    row[b] = lam; row[b + 1] = icl
    for j in range(3):
        row[b + 2 + j] = residual[j]


class TimeSeries:
    def __init__(self, n_wheels: int, n_rows: int):
        self.n = n_wheels
        self.names = columns(n_wheels)
        self.data = np.full((n_rows, len(self.names)), np.nan)
        self.rows = 0

    def record(self, t, mode, x, sigma_BR, sigma_RN, u_cmd, u_body, theta_hat, phi, lam, icl, residual):
        _record(self.data, self.rows, t, mode, x, sigma_BR, sigma_RN, u_cmd, u_body, theta_hat, phi,
                lam, icl, residual)
        self.rows += 1

    def table(self) -> np.ndarray:
        return self.data[: self.rows]

    def col(self, name: str) -> np.ndarray:
        return self.table()[:, self.names.index(name)]

    def cols(self, prefix: str, suffix: str = "") -> np.ndarray:
        return np.column_stack([self.col(f"{prefix}{i + 1}{suffix}") for i in range(self.n)])

    def write_csv(self, path: str | Path) -> None:
        with atomic_output(path) as fh:
            fh.write(",".join(self.names) + "\n")
            np.savetxt(fh, self.table(), delimiter=",", fmt="%.10g")

    @classmethod
    def read_csv(cls, path: str | Path) -> "TimeSeries":
        p = Path(path)
        with open(p) as fh:
            names = fh.readline().strip().split(",")
        data = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
        n = sum(1 for c in names if c.startswith("theta_hat"))
        ts = cls(n, data.shape[0])
        if names != ts.names:
            raise ValueError(f"{p}: unexpected columns")
        ts.data[:] = data
        ts.rows = data.shape[0]
        return ts
