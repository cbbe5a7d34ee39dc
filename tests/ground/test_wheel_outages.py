"""Wheel outages from the telemetry (ground/wheel_outages.py) and the health metrics that leave
them out (ground/report.py compute_metrics(exclude=...))."""
import numpy as np
import pytest

from ground.report import compute_metrics, not_applicable
from ground.timeseries import TimeSeries
from ground.wheel_outages import OutageTracker, describe, outage_mask


def test_tracker_outages_from_masks_and_loss_counts():
    tr = OutageTracker(4)
    # t=0: nothing heard yet (not an outage); from 0.1 all up; wheel 2 off 1.0..1.2 (back at
    # 1.3); wheel 3 lost and back between 2.0 and 2.1 (only its count says so); wheel 4 off
    # from 2.5 to the end
    for k in range(31):
        t = round(0.1 * k, 10)
        up = [k > 0] * 4
        if 10 <= k < 13:
            up[1] = False
        if k >= 25:
            up[3] = False
        count = [0, 1 if k >= 10 else 0, 1 if k >= 21 else 0, 1 if k >= 25 else 0]
        cause = [0, 1 if k >= 10 else 0, 2 if k >= 21 else 0, 4 if k >= 25 else 0]
        tr.update(t, up, count, cause)
    got = tr.outages()
    assert got == [
        {"wheel": 2, "from_s": 1.0, "to_s": 1.3, "cause": "heartbeat", "recovered": True},
        {"wheel": 3, "from_s": 2.0, "to_s": 2.1, "cause": "pdo_timeout", "recovered": True},
        {"wheel": 4, "from_s": 2.5, "to_s": 3.0, "cause": "drive_fault", "recovered": False},
    ]
    text = describe(got)
    assert "wheel 2 from 1.0 s to 1.3 s, cause heartbeat" in text and "not recovered" in text
    m = outage_mask(np.round(np.arange(31) * 0.1, 10), got, 4)
    assert np.nonzero(m[:, 1])[0].tolist() == [10, 11, 12]
    assert np.nonzero(m[:, 2])[0].tolist() == [20]
    assert np.nonzero(m[:, 3])[0].tolist() == list(range(25, 31))
    assert not m[:, 0].any()


def _series(n_rows=3001, dt=1.0):
    """4 wheels; wheel 3 degraded (phi 0.5); the truth and the estimate of wheel 1 go to 0 in
    an outage from 2000 s to 2500 s (as a SIL record of an unavailable wheel does)."""
    ts = TimeSeries(4, n_rows)
    x = np.zeros(10)
    z3, z4 = np.zeros(3), np.zeros(4)
    for k in range(n_rows):
        t = k * dt
        phi = np.array([1.0, 1.0, 0.5, 1.0])
        th = np.array([1.02, 0.99, 0.51, 1.0])
        if 2000.0 <= t < 2500.0:
            phi[0] = 0.0
            th[0] = 1.0 - (t - 2000.0) / 500.0         # the ICL drags theta_hat_1 down meanwhile
        lam = 1.0 if t >= 100.0 else 0.0
        ts.record(t, 0.0, x, z3, z3, z4, z4, th, phi, lam, 1.0, z3)
    return ts


def test_metrics_leave_the_outage_rows_out():
    ts = _series()
    t = ts.col("time_s")
    outs = [{"wheel": 1, "from_s": 2000.0, "to_s": 2500.0, "cause": "heartbeat", "recovered": True}]
    ex = outage_mask(t, outs, 4)
    assert ex[:, 0].sum() == 500 and ex[:, 1:].sum() == 0
    args = (ts, 1e-3, 730.0, [], 3000.0)
    plain = compute_metrics(*args)
    kept = compute_metrics(*args, exclude=ex)
    # independent: the window starts at 100 + 730 s; healthy wheels 1, 2, 4 with wheel 1's
    # outage rows dropped
    w = t >= 830.0
    th, phi = ts.cols("theta_hat"), ts.cols("phi")
    e = 100 * np.abs(th - phi)
    healthy = np.concatenate([e[w & ~ex[:, 0], 0], e[w, 1], e[w, 3]])
    assert kept["mean_error_healthy_pct"] == pytest.approx(healthy.mean(), rel=1e-12)
    assert kept["mean_error_degraded_pct"] == pytest.approx(e[w, 2].mean(), rel=1e-12)
    assert kept["mean_error_per_wheel_pct"][0] == pytest.approx(e[w & ~ex[:, 0], 0].mean(), rel=1e-12)
    assert kept["degraded_wheels"] == [3] and plain["degraded_wheels"] == [3]
    # with the outage counted, wheel 1's error is far larger (the outage is not an estimate)
    assert plain["mean_error_per_wheel_pct"][0] > 5 * kept["mean_error_per_wheel_pct"][0]
    # no outage: the same numbers as without the argument
    assert compute_metrics(*args, exclude=np.zeros_like(ex)) == plain


def test_wheel_out_to_the_end_is_not_a_degraded_wheel_and_says_why():
    ts = _series(n_rows=1001)
    t = ts.col("time_s")
    outs = [{"wheel": i, "from_s": 50.0, "to_s": 1000.0, "cause": "heartbeat", "recovered": False}
            for i in (1, 2, 3, 4)]
    ex = outage_mask(t, outs, 4)
    m = compute_metrics(ts, 1e-3, 730.0, [], 1000.0, exclude=ex)
    assert m["degraded_wheels"] == [3]              # phi at each wheel's last row before the outage
    assert m["mean_error_healthy_pct"] is None and m["mean_error_degraded_pct"] is None
    na = not_applicable(m, "sil")
    assert "wheel outages" in na["mean_error_healthy_pct"] and "wheel outages" in na["mean_error_degraded_pct"]
