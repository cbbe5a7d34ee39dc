"""The flight log task (flightsw/tasks/flight_log.py) against its docstring: one row per
control period, the documented columns in the documented order, each value the content of
its port at that period, ``record`` counting from 0 without gaps (a missing number is a lost
row), a flush writing every committed row, and a close losing none."""
from __future__ import annotations

import csv
import dataclasses
import re

import numpy as np
import pytest

from flightsw.config import FlightConfig
from flightsw.tasks import flight_log
from flightsw.topology import BuildContext, Ports

N = 4


def documented_columns(n: int) -> list[str]:
    """The column list of the module docstring, expanded for n wheels (independent of
    :func:`flight_log.columns`): ``a_x..z_b`` is three columns, ``a1..3`` three, ``a{i}b`` n."""
    doc = flight_log.__doc__
    text = doc[doc.index("Columns (N wheels):") + len("Columns (N wheels):"):]
    text = text[:text.index("``.")]
    text = " ".join(text.replace("``", "").split())
    out = []
    for item in (s.strip() for s in text.split(",")):
        m = re.fullmatch(r"(\w*?)x\.\.z(\w*)", item)
        if m:
            out += [f"{m[1]}{ax}{m[2]}" for ax in "xyz"]
            continue
        m = re.fullmatch(r"(\w*?)1\.\.3", item)
        if m:
            out += [f"{m[1]}{j}" for j in (1, 2, 3)]
            continue
        if "{i}" in item:
            out += [item.replace("{i}", str(i + 1)) for i in range(n)]
            continue
        out.append(item)
    return out


def read_log(path) -> tuple[list[str], np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(v) for v in r] for r in rows[1:]], dtype=float).reshape(-1, len(rows[0]))


class FakeLink:
    """The link endpoint's int64 metadata, where ``build`` takes the estimate's wire sequence."""

    def __init__(self):
        from flightsw.link.udp import M_SEQ
        self.meta = np.zeros(8, dtype=np.int64)
        self.m_seq = M_SEQ


def make(tmp_path, capacity: int = 256, link=None):
    cfg = FlightConfig()
    cfg = dataclasses.replace(cfg, logging=dataclasses.replace(cfg.logging, dir=str(tmp_path / "logs"),
                                                               record_capacity=capacity))
    ports = Ports(N)
    ctx = BuildContext(config=cfg, clock=None, log=None, system=ports.system, link=link)
    task = flight_log.build(cfg, ports, ctx)
    return task, ports, ctx


def fill(ports: Ports, rng: np.random.Generator, k: int) -> dict[str, float]:
    """New contents for every port the log reads; returns the row the log must write."""
    e, s, w, tc, ta, dc, ct = (ports.estimate, ports.system, ports.wheel_state, ports.torque_cmd,
                               ports.torque_applied, ports.drive_cmd, ports.controller_tlm)
    e.t_sample_s = float(rng.normal()); e.valid = bool(k % 2)
    s.safe_mode = bool(k % 3 == 1); s.safe_reason = int(rng.integers(0, 5))
    for a in (e.omega_BN_B, e.sigma_BN, e.sigma_RN, ct.sigma_BR, w.speed_rad_s, tc.u_Nm, ta.u_Nm,
              dc.velocity_rad_s, dc.current_A, ct.theta_hat, ct.residual_Nm):
        a[:] = rng.normal(size=a.shape) * 10.0 ** rng.integers(-9, 3)
    w.available[:] = rng.random(N) < 0.7
    ta.enabled[:] = rng.random(N) < 0.7
    ct.lambda_min = float(rng.random()); ct.icl_active = bool(k % 2 == 0)
    row = {"estimate_t_s": e.t_sample_s, "estimate_valid": float(e.valid), "safe_mode": float(s.safe_mode),
           "safe_reason": float(s.safe_reason), "lambda_min": ct.lambda_min, "icl_active": float(ct.icl_active)}
    for j, ax in enumerate("xyz"):
        row[f"omega_est_{ax}_rad_s"] = e.omega_BN_B[j]
        row[f"residual_{ax}_Nm"] = ct.residual_Nm[j]
    for j in range(3):
        row[f"sigma_est{j + 1}"] = e.sigma_BN[j]
        row[f"sigma_ref{j + 1}"] = e.sigma_RN[j]
        row[f"sigma_BR{j + 1}"] = ct.sigma_BR[j]
    for i in range(N):
        row[f"speed{i + 1}_rad_s"] = w.speed_rad_s[i]
        row[f"available{i + 1}"] = float(w.available[i])
        row[f"u_cmd{i + 1}_Nm"] = tc.u_Nm[i]
        row[f"u_applied{i + 1}_Nm"] = ta.u_Nm[i]
        row[f"enabled{i + 1}"] = float(ta.enabled[i])
        row[f"cmd_velocity{i + 1}_rad_s"] = dc.velocity_rad_s[i]
        row[f"cmd_current{i + 1}_A"] = dc.current_A[i]
        row[f"theta_hat{i + 1}"] = ct.theta_hat[i]
    return {k: float(v) for k, v in row.items()}


def one_file(tmp_path):
    files = sorted((tmp_path / "logs").glob("telemetry-*.csv"))
    assert len(files) == 1, files
    return files[0]


@pytest.mark.parametrize("n", [3, 4, 6])
def test_columns_are_the_documented_ones_in_order(n):
    assert flight_log.columns(n) == documented_columns(n)
    assert len(documented_columns(n)) == 24 + 8 * n


def test_one_row_per_period_each_value_the_ports_content(tmp_path):
    task, ports, ctx = make(tmp_path)
    rng = np.random.default_rng(13)
    periods = 40
    want = []
    for k in range(periods):
        t = 0.1 * k + 1000.0
        row = fill(ports, rng, k)
        ports.estimate.seq[0] = 7 * k + 3              # the newest estimate's wire sequence (link_in's port)
        task.step(t)
        row.update(record=float(k), time_s=t, estimate_seq=float(7 * k + 3))
        want.append(row)
        # what the log copied is this period's content, not a reference to the port
        fill(ports, rng, k + 1000)
    assert ctx.flush_recorders() == []
    header, data = read_log(one_file(tmp_path))
    assert header == documented_columns(N)
    assert data.shape == (periods, len(header))
    for k, row in enumerate(want):
        got = dict(zip(header, data[k]))
        assert set(got) == set(row)
        for name, v in row.items():
            assert got[name] == v, (k, name, got[name], v)      # exact: the CSV round-trips floats


def test_the_estimate_seq_is_the_ports_not_the_links(tmp_path):
    link = FakeLink()
    link.meta[link.m_seq] = 99           # the endpoint's private metadata: the log must not read it
    task, ports, ctx = make(tmp_path, link=link)
    for k in range(3):
        ports.estimate.seq[0] = 5 + k
        task.step(0.1 * k)
    ctx.flush_recorders()
    header, data = read_log(one_file(tmp_path))
    assert list(data[:, header.index("estimate_seq")]) == [5.0, 6.0, 7.0]


def test_flush_writes_every_committed_row_and_records_have_no_gaps(tmp_path):
    task, ports, ctx = make(tmp_path, capacity=16)
    rng = np.random.default_rng(1)
    written = 0
    for batch in (5, 16, 1, 0, 9):       # up to the ring's capacity between two flushes
        for _ in range(batch):
            fill(ports, rng, written)
            task.step(0.05 * written)
            written += 1
        assert ctx.flush_recorders() == []
        _, data = read_log(one_file(tmp_path))
        assert data.shape[0] == written                     # everything committed is on disk
        np.testing.assert_array_equal(data[:, 0], np.arange(written))
        np.testing.assert_array_equal(data[:, 1], 0.05 * np.arange(written))


def test_close_loses_nothing(tmp_path):
    task, ports, ctx = make(tmp_path)
    rng = np.random.default_rng(2)
    for k in range(10):
        fill(ports, rng, k)
        task.step(float(k))
    ctx.flush_recorders()
    last = []
    for k in range(10, 17):              # committed after the last flush
        last.append(fill(ports, rng, k))
        task.step(float(k))
    assert ctx.close_all() == []         # the service's stop: the closers (flight_log's closes its recorder)
    header, data = read_log(one_file(tmp_path))
    np.testing.assert_array_equal(data[:, 0], np.arange(17))
    for j, row in enumerate(last):
        got = dict(zip(header, data[10 + j]))
        assert all(got[name] == v for name, v in row.items())
    assert ctx.flush_recorders() == []   # a late flush after close writes nothing, starts no file
    assert len(list((tmp_path / "logs").glob("telemetry-*.csv"))) == 1
    assert read_log(one_file(tmp_path))[1].shape[0] == 17


def test_a_lost_row_shows_as_a_missing_record_number(tmp_path):
    """More rows than the ring holds between two flushes: the oldest are overwritten, and the
    file's ``record`` column shows the gap."""
    task, ports, ctx = make(tmp_path, capacity=16)
    rng = np.random.default_rng(3)
    for k in range(20):
        fill(ports, rng, k)
        task.step(float(k))
    ctx.flush_recorders()
    _, data = read_log(one_file(tmp_path))
    np.testing.assert_array_equal(data[:, 0], np.arange(4, 20))
