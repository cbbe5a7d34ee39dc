"""Perf counters against independent numpy computations."""
import math

import numpy as np
import pytest

from flightsw.perf import NBINS, PerfCounter, PerfSet, bin_upper_edge_s


def test_welford_mean_std_min_max_match_numpy():
    rng = np.random.default_rng(1)
    x = rng.lognormal(mean=math.log(2e-4), sigma=0.7, size=20000)
    c = PerfCounter("t: cycle", "elapsed")
    for v in x:
        c.record(float(v))
    assert c.count == len(x)
    assert c.mean == pytest.approx(float(np.mean(x)), rel=1e-10)
    assert c.std == pytest.approx(float(np.std(x, ddof=1)), rel=1e-8)
    assert c.min == float(x.min()) and c.max == float(x.max())
    assert c.last == float(x[-1])


def test_p99_is_conservative_and_within_one_bin():
    rng = np.random.default_rng(2)
    x = rng.lognormal(mean=math.log(5e-5), sigma=1.0, size=50000)
    c = PerfCounter("g: latency", "latency")
    for v in x:
        c.record(float(v))
    exact = float(np.quantile(x, 0.99, method="inverted_cdf"))
    width = bin_upper_edge_s(2) / bin_upper_edge_s(1)          # ratio between bin edges
    p99 = c.percentile(0.99)
    assert exact <= p99 <= exact * width * (1 + 1e-12)
    med = c.percentile(0.5)
    assert float(np.median(x)) <= med * (1 + 1e-12) <= float(np.median(x)) * width * (1 + 1e-9)


def test_histogram_extremes_and_overruns():
    c = PerfCounter("t: cycle", "elapsed", budget_s=1e-3)
    samples = [0.0, 5e-7, 2e-3, 50.0, 5e-4, 1.5e-3]
    for v in samples:
        c.record(v)
    assert c.hist[0] == 2              # below 1 µs (incl. zero)
    assert c.hist[NBINS - 1] == 1      # above 10 s
    assert sum(c.hist) == len(samples)
    assert c.overruns == sum(1 for v in samples if v > 1e-3)


def test_interval_and_elapsed_with_a_scripted_clock():
    times = iter([10.0, 10.5, 11.25, 11.25, 13.0])
    c = PerfCounter("tick: interval", "interval", clock=lambda: next(times))
    for _ in range(5):
        c.tick()
    assert c.count == 4                # the first tick only arms it
    assert c.mean == pytest.approx(np.mean([0.5, 0.75, 0.0, 1.75]))
    t2 = iter([1.0, 1.002, 5.0, 5.01])
    e = PerfCounter("x: cycle", "elapsed", budget_s=0.005, clock=lambda: next(t2))
    e.begin(); e.end(); e.begin(); e.end()
    assert e.count == 2 and e.overruns == 1
    assert e.max == pytest.approx(0.01)


def test_summary_units_and_empty_counter():
    s = PerfSet()
    a = s.add("a: cycle", "elapsed")
    s.add("b: latency", "latency")
    a.record(0.002)
    a.record(0.004)
    d = s.summary()
    assert set(d) == {"a: cycle", "b: latency"}
    assert d["a: cycle"]["mean_us"] == pytest.approx(3000.0)
    assert d["a: cycle"]["max_us"] == pytest.approx(4000.0)
    assert d["a: cycle"]["count"] == 2 and d["a: cycle"]["kind"] == "elapsed"
    assert d["b: latency"]["count"] == 0 and d["b: latency"]["mean_us"] is None
    assert "avg 3000.0us" in a.line()
    with pytest.raises(ValueError):
        s.add("a: cycle")
    with pytest.raises(ValueError):
        PerfCounter("z", "bogus")
