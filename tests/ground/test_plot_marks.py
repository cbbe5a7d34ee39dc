"""Every plot of a short SIL run, rendered, with its events marked where they happened.

A 90 s paper-hil variant that has every event a run can have in 90 s: a guidance switch at
20 s, λ̄ low enough to be crossed, wheel 3 at φ = 0.5 from 10 s to 25 s (an intermittent
fault), node 3 silent from 60 s (a wheel outage; wheel 3's truth health is 0 from then), and
an orbit phased so that eclipse begins inside the run. The event times are found here from
the files the run wrote (timeseries.csv, timeseries_sil.csv) and from the shadow geometry
evaluated independently; the figures' marks (artists tagged by gid, ground.plotting) must sit
at them. Safe mode cannot be caused in a lockstep SIL run (the link is never stale), so its
spans are checked on a safe-mode column set by the test.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from ground import plotting
from ground.report import figures
from ground.run_events import from_run
from ground.sil import SilOptions, run_sil
from ground.sil_report import sil_events, sil_figures

SC_DIR = Path(__file__).resolve().parents[2] / "ground" / "scenarios"
DURATION_S = 90.0
T_SWITCH = 20.0
FAULT = (10.0, 25.0)
T_SILENT = 60.0
LAMBDA_BAR = 1e-9
NU0_SHIFT_S = 1120.0        # paper-hil's eclipse starts near 1160 s: phased to start near 40 s
TIME_PLOTS = ("error_mrp.png", "body_rates.png", "wheel_speeds.png", "lambda.png", "theta_hat.png",
              "torques.png", "wheel_speeds_sil.png", "estimation_error.png")


def _table(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    data = np.array([[float(x) for x in r] for r in rows[1:] if r])
    return {name: data[:, j] for j, name in enumerate(rows[0])}


def _shadow_start(orbit, t: np.ndarray) -> float:
    """First sample time in the Earth's cylindrical shadow, from the two-body circular orbit
    written out here (not ground.orbit) and the default sun direction."""
    sun = np.array([0.6, 0.7, 0.387298334620742])
    sun /= np.linalg.norm(sun)
    n = math.sqrt(orbit["mu"] / orbit["a_m"] ** 3)
    for tk in t:
        u = orbit["argp_rad"] + orbit["nu0_rad"] + n * tk              # argument of latitude
        O, i = orbit["raan_rad"], orbit["i_rad"]
        r = orbit["a_m"] * np.array([math.cos(O) * math.cos(u) - math.sin(O) * math.sin(u) * math.cos(i),
                                     math.sin(O) * math.cos(u) + math.cos(O) * math.sin(u) * math.cos(i),
                                     math.sin(u) * math.sin(i)])
        along = r @ sun
        if along < 0 and np.linalg.norm(r - along * sun) <= 6378.137e3:
            return float(tk)
    raise AssertionError("no eclipse in the run")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from ground.scenario import load_scenario
    tmp = tmp_path_factory.mktemp("marks")
    d = yaml.safe_load((SC_DIR / "paper-hil.yaml").read_text())
    d["name"] = "marks"
    d["satellite"] = str(SC_DIR / d["satellite"])
    d["controller"]["lambda_bar"] = LAMBDA_BAR
    d["fault_injection"] = [{"wheel": 3, "kind": "intermittent", "value": 0.5, "start_s": FAULT[0],
                             "duration_s": FAULT[1] - FAULT[0], "period_s": 1000.0}]
    d["schedule"] = [{"start_s": 0, "mode": "inertial"}, {"start_s": T_SWITCH, "mode": "nadir"}]
    d["duration_s"] = DURATION_S
    mean_motion = math.sqrt(3.986004418e14 / d["orbit"]["a_m"] ** 3)
    d["orbit"]["nu0_rad"] = d["orbit"]["nu0_rad"] + mean_motion * NU0_SHIFT_S
    (tmp / "marks.yaml").write_text(yaml.safe_dump(d))
    (tmp / "emu.yaml").write_text(yaml.safe_dump({"preset": "ec60_flat", "events": [
        {"at_s": T_SILENT, "node_id": 3, "kind": "silent"}]}))
    sc = load_scenario(str(tmp / "marks.yaml"))
    out = tmp / "out"
    res = run_sil(sc, out, SilOptions(estimator="truth", quiet=True, emulator=str(tmp / "emu.yaml")))
    res.ts.write_csv(out / "timeseries.csv")
    np.savetxt(out / "timeseries_sil.csv", np.column_stack([res.ts.col("time_s"), res.extra]), delimiter=",",
               header=",".join(["time_s"] + res.extra_names), comments="", fmt="%.10g")
    ev = sil_events(res, sc)
    figs = {**figures(res.ts, sc.controller.lambda_bar, None, "marks", events=ev,
                      torque_limit_Nm=sc.satellite.wheels.max_torque_Nm), **sil_figures(res, sc, ev)}
    yield sc, res, out, d, figs
    plotting.pyplot().close("all")


def _lines(ax, gid):
    return [float(a.get_xdata()[0]) for a in ax.get_lines() if a.get_gid() == gid]


def _spans(ax, gid):
    return [(a.get_x(), a.get_x() + a.get_width()) for a in ax.patches if a.get_gid() == gid]


def _time_axes(fig):
    return [ax for ax in fig.axes if ax.get_xlabel() in ("", plotting.T_LABEL)]


@pytest.mark.quick
def test_every_time_plot_marks_the_events_at_their_times(run):
    sc, res, out, d, figs = run
    ts = _table(out / "timeseries.csv")
    sil = _table(out / "timeseries_sil.csv")
    t = ts["time_s"]
    # the event times, from the files
    t_lam = float(t[np.argmax(ts["lambda_min"] >= LAMBDA_BAR)])
    assert ts["lambda_min"].max() >= LAMBDA_BAR and 0 < t_lam < DURATION_S
    deg = ts["phi3"] < 1.0
    t_fault = float(t[np.argmax(deg)])
    t_fault_end = float(t[np.argmax(t > t_fault) + np.argmax(~deg[t > t_fault])])
    assert t_fault == pytest.approx(FAULT[0], abs=0.11) and t_fault_end == pytest.approx(FAULT[1], abs=0.11)
    out3 = (sil["available_mask"].astype(int) >> 2) & 1 == 0            # wheel 3 (node 3) unavailable
    t_out = float(t[np.argmax(out3 & (t > 1.0))])
    assert T_SILENT < t_out < T_SILENT + 1.0
    t_ecl = _shadow_start({**d["orbit"], "mu": 3.986004418e14}, t)
    assert 0 < t_ecl < DURATION_S
    assert set(TIME_PLOTS) <= set(figs)
    for name in TIME_PLOTS:
        for ax in _time_axes(figs[name]):
            where = f"{name} / {ax.get_ylabel()}"
            assert _lines(ax, "switch") == [T_SWITCH], where
            assert _lines(ax, "lambda") == pytest.approx([t_lam], abs=1e-9), where
            starts = _lines(ax, "fault_start")
            assert starts[0] == pytest.approx(t_fault, abs=1e-9), where
            assert _lines(ax, "fault_end") == pytest.approx([t_fault_end], abs=1e-9), where
            assert any(abs(s - t_out) < 1e-9 for s in starts), where          # φ₃ = 0 once lost
            (o_a, o_b), = _spans(ax, "wheel_outage")
            assert o_a == pytest.approx(t_out, abs=1e-9) and o_b == pytest.approx(t[-1]), where
            (e_a, e_b), = _spans(ax, "eclipse")
            assert e_a == pytest.approx(t_ecl, abs=1e-6) and e_b == pytest.approx(t[-1]), where
            assert not _spans(ax, "safe_mode"), where
        xl = [ax.get_xlabel() for ax in figs[name].axes if ax.get_xlabel()]
        assert xl == [plotting.T_LABEL], (name, xl)                  # one bottom axis, "t [s]"
    # truth in the legend, the torque limit, λ̄'s value, a residual panel, log histograms
    leg = [x.get_text() for x in figs["theta_hat.png"].axes[0].get_legend().get_texts()]
    assert "φ_3 (truth)" in leg and "θ̂_3" in leg and "eclipse" in leg and "guidance switch" in leg
    lim = [a.get_ydata()[0] for a in figs["torques.png"].axes[0].get_lines() if a.get_gid() == "torque_limit"]
    assert sorted(lim) == [-50.0, 50.0]                            # mN·m: paper-hil's 50 mN·m
    assert "N²·m²·s²" in figs["lambda.png"].axes[0].get_ylabel()
    assert any("λ̄ = 1e-09" in x.get_text() for x in figs["lambda.png"].axes[0].get_legend().get_texts())
    ws = figs["wheel_speeds_sil.png"].axes
    assert len(ws) == 2 * sc.n_wheels and ws[1].get_ylabel() == "ΔΩ1 [rad/s]"
    h = figs["timing_histogram.png"].axes
    assert all(a.get_xscale() == "log" and a.get_yscale() == "log" for a in h)
    # every figure renders
    for name, fig in figs.items():
        fig.canvas.draw()


@pytest.mark.quick
def test_safe_mode_intervals_are_shaded(run):
    sc, res, out, d, figs = run
    t = res.ts.col("time_s")
    extra = res.extra.copy()
    j = res.extra_names.index("safe_mode")
    extra[:, j] = 0.0
    on = (t >= 30.0) & (t < 45.0)
    extra[on, j] = 1.0
    ev = from_run(res.ts, sc, res.switch_times_s, extra, res.extra_names, with_eclipse=False)
    figs2 = figures(res.ts, sc.controller.lambda_bar, None, "", events=ev)
    for name, fig in figs2.items():
        for ax in _time_axes(fig):
            (a, b), = _spans(ax, "safe_mode")
            assert a == pytest.approx(30.0) and b == pytest.approx(45.0), name
