"""Metamorphic tests of the logging conventions: the same truth (tests/ground/identify/
truth_models.py, independent numpy) written under four conventions — each column taken at the
row's time or one period later (reflecting the row's own command), the speed and the current
independently; or each column an instantaneous sample or the mean over the sample interval —
must give the same effects on the same wheels with parameters within 5 %, and nothing at all on
a clean log."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import truth_models as tm  # noqa: E402

from ground.identify.cli import identify  # noqa: E402

# (speed column, current column): "previous" = the sample at the row's time, "own" = the one a
# period later
CONVENTIONS = [("previous", "previous"), ("own", "own"), ("previous", "own"), ("own", "previous")]
# (mode, truth effects on wheel 2, [(effect, key, truth value)])
TRUTHS = [
    ("velocity", {}, []),
    ("velocity", {"coulomb": 1e-3}, [("coulomb_friction", "torque_Nm", 1e-3)]),
    ("velocity", {"delay": 0.06}, [("transport_delay", "delay_s", 0.06)]),
    ("current", {}, []),
    ("current", {"scale": 0.85}, [("torque_scale", "scale", 0.85)]),
    ("current", {"deadband": 0.3}, [("current_deadband", "width_A", 0.3)]),
]


def _log(path, mode, effects, conv, seed=11, n_wheels=2, duration_s=150.0, dt_s=0.05):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, dt_s)
    cols = {"time_s": t}
    for i in range(1, n_wheels + 1):
        c = tm.wheel_command(mode, t, i)
        vel, cur = tm._one_wheel(mode, t, c, effects if i == 2 else {}, rng)
        pick = lambda x, how: x[1:] if how == "own" else x[:-1]   # noqa: E731
        name = "cmd_velocity_rad_s" if mode == "velocity" else "cmd_current_A"
        cols[f"rw{i}_{name}"] = c
        cols[f"rw{i}_velocity_rad_s"] = pick(vel, conv[0])
        cols[f"rw{i}_current_A"] = pick(cur, conv[1])
    tm._write(path, cols)


@pytest.mark.slow
@pytest.mark.parametrize("mode,truth,want", TRUTHS,
                         ids=["v-clean", "v-coulomb", "v-delay", "c-clean", "c-scale", "c-deadband"])
def test_same_identification_under_every_convention(tmp_path, mode, truth, want, capsys):
    model = tmp_path / "model.yaml"
    tm.wheel_model(model, mode)
    found = {}
    for conv in CONVENTIONS:
        log = tmp_path / f"log_{conv[0]}_{conv[1]}.csv"
        _log(log, mode, truth, conv)
        r = identify(log, model)
        found[conv] = r
        print(f"\n  {mode} {truth} speed/current {conv}: conventions "      # shown with -s
              + ", ".join(f"{k}={v['value'] if isinstance(v['value'], str) else round(v['value'], 3)}"
                          for k, v in r["conventions"].items())
              + f"; effects {[(e['name'], e['wheel'], e['parameters']) for e in r['effects']]}"
              + f"; unexplained {len(r['unexplained'])}")
        if not want:
            assert r["effects"] == [] and r["unexplained"] == [], conv
            continue
        names = sorted((e["name"], e["wheel"]) for e in r["effects"])
        assert names == sorted((w[0], 2) for w in want), (conv, names)
        for name, key, value in want:
            got = [e for e in r["effects"] if e["name"] == name][0]["parameters"][key]
            assert abs(got - value) <= 0.05 * abs(value), (conv, name, got)
    # the conventions say what was done to the columns: "own" is one period later
    for conv, r in found.items():
        c = r["conventions"]
        if not want or want[0][0] != "transport_delay":
            assert c["speed_alignment_periods"]["value"] == pytest.approx(
                1.0 if conv[0] == "own" else 0.0, abs=0.03), conv


# (speed column, current column, alignment): "sample" = the instantaneous value, "mean" = the
# mean over the period ending at the row's time ("previous") or a period later ("own")
MEAN_CONVENTIONS = [("mean", "sample", "previous"), ("sample", "mean", "previous"),
                    ("mean", "mean", "previous"), ("mean", "mean", "own")]


def _mean_logs(tmp_path, mode, effects, seed=11, n_wheels=2, duration_s=150.0, dt_s=0.05):
    """One truth run per wheel, written under every convention of MEAN_CONVENTIONS (so every
    log holds the same trajectory and the same noise). The truth starts a period before the
    first row (its command held), so that row 0 has a whole interval before it."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, dt_s)
    t_run = np.concatenate([[t[0] - dt_s], t])
    cols = {conv: {"time_s": t} for conv in MEAN_CONVENTIONS}
    for i in range(1, n_wheels + 1):
        c = tm.wheel_command(mode, t, i)
        vel, cur, vel_mean, cur_mean = tm._one_wheel(mode, t_run, np.concatenate([[c[0]], c]),
                                                     effects if i == 2 else {}, rng, means=True)
        name = "cmd_velocity_rad_s" if mode == "velocity" else "cmd_current_A"
        for conv in MEAN_CONVENTIONS:
            rows = slice(2, None) if conv[2] == "own" else slice(1, -1)    # run index = row + 1
            cols[conv][f"rw{i}_{name}"] = c
            cols[conv][f"rw{i}_velocity_rad_s"] = (vel_mean if conv[0] == "mean" else vel)[rows]
            cols[conv][f"rw{i}_current_A"] = (cur_mean if conv[1] == "mean" else cur)[rows]
    paths = {}
    for conv in MEAN_CONVENTIONS:
        paths[conv] = tmp_path / f"log_{'_'.join(conv)}.csv"
        tm._write(paths[conv], cols[conv])
    return paths


def test_truth_interval_mean_of_a_ramp_is_its_midpoint():
    """The truth's interval mean, checked by hand: a current-mode wheel with a constant command
    and no friction turns at a constant rate, so the mean over a period is the mean of its
    ends, and the mean current is the command."""
    t = np.arange(0.0, 1.0, 0.05)
    rng = np.random.default_rng(0)
    vel, cur, vel_mean, cur_mean = tm._one_wheel("current", t, np.full(t.size, 0.2), {}, rng,
                                                 means=True)
    noise_v, noise_c = vel_mean - vel, cur_mean - cur       # equal noise draws cancel ...
    assert np.allclose(noise_v[0], 0.0) and np.allclose(noise_c[0], 0.0)
    clean_v = vel - np.random.default_rng(0).normal(0.0, tm.SPEED_NOISE_RAD_S, t.size + 1)
    # ... so the means minus the samples are the interval means minus the samples
    mid = 0.5 * (clean_v[1:] + clean_v[:-1])
    assert np.allclose(vel_mean[1:] - vel[1:], mid - clean_v[1:], atol=1e-9)
    assert abs(mid[3] - clean_v[4]) > 1e-3      # a ramp: the mean is not the sample
    assert np.allclose(cur_mean[1:] - cur[1:], 0.0, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("mode,truth,want", TRUTHS,
                         ids=["v-clean", "v-coulomb", "v-delay", "c-clean", "c-scale", "c-deadband"])
def test_same_identification_under_sample_or_interval_mean(tmp_path, mode, truth, want):
    model = tmp_path / "model.yaml"
    tm.wheel_model(model, mode)
    logs = _mean_logs(tmp_path, mode, truth)
    found = {}
    for conv, log in logs.items():
        r = identify(log, model)
        found[conv] = r
        print(f"\n  {mode} {truth} speed/current/alignment {conv}: conventions "   # shown with -s
              + ", ".join(f"{k}={v['value'] if isinstance(v['value'], str) else round(v['value'], 3)}"
                          for k, v in r["conventions"].items())
              + f"; effects {[(e['name'], e['wheel'], e['parameters']) for e in r['effects']]}"
              + f"; unexplained {len(r['unexplained'])}")
    for conv, r in found.items():
        assert r["unexplained"] == [], (conv, [u["signature"] for u in r["unexplained"]])
        names = sorted((e["name"], e["wheel"]) for e in r["effects"])
        assert names == sorted((w[0], 2) for w in want), (conv, names)
        for name, key, value in want:
            got = [e for e in r["effects"] if e["name"] == name][0]["parameters"][key]
            assert abs(got - value) <= 0.05 * abs(value), (conv, name, got)
        # the speed's read-out says what was done to the column, up to what the data cannot
        # tell apart: a mean over the period ending at t is, for a speed that is linear over
        # the period (current mode) and nearly so (a velocity loop), the sample half a
        # period earlier
        g_true = 1.0 if conv[2] == "own" else 0.0
        g = r["conventions"]["speed_alignment_periods"]["value"]
        kind = r["conventions"]["speed_sample"]["value"]
        if conv[0] == "sample":
            assert kind == "sample" and abs(g - g_true) <= 0.03, (conv, kind, g)
        else:
            assert ((kind == "period_mean" and abs(g - g_true) <= 0.03)
                    or (kind == "sample" and abs(g - (g_true - 0.5)) <= 0.05)), (conv, kind, g)


# ----- spacecraft level --------------------------------------------------------------------
# (alignment, wheel speed): the row's state at the row's time or a period later (reflecting the
# row's own command); the wheel speed the wheel's absolute spin or relative to the body
SC_CONVENTIONS = [("previous_row", "inertial"), ("previous_row", "relative"),
                  ("own_row", "inertial"), ("own_row", "relative")]
# (truth keywords of truth_models.spacecraft_log, [(effect, wheel, key, truth value)])
SC_TRUTHS = [
    ({}, []),
    ({"constant": np.array([2e-5, -1.5e-5, 1e-5])},
     [("constant_torque", None, "torque_Nm", [2e-5, -1.5e-5, 1e-5])]),
    ({"viscous": [0.0, 0.0, 0.0, 1e-6]}, [("viscous_friction", 4, "coefficient_Nm_s_per_rad", 1e-6)]),
]
# a 1 mrad/s tachometer: the term a relative speed adds to a wheel's rows, J_s ĝᵢᵀω̇ (RMS 5.1e-8
# N·m over a 1 s window here), is then 0.6× their floor (J_s √2 σ / 1 s = 8.1e-8 N·m), decisive
# over 1000 windows × 4 wheels (objective gain ~220); at 0.01 rad/s it is 0.06× and both
# readings fit these logs alike, so the test could not tell whether the reading was found
SC_SPEED_NOISE_RAD_S = 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("truth,want", SC_TRUTHS, ids=["clean", "constant-torque", "viscous-w4"])
def test_spacecraft_same_identification_under_every_convention(tmp_path, truth, want):
    model = tmp_path / "model.yaml"
    tm.spacecraft_model(model)
    logs = {conv: tmp_path / f"sc_{conv[0]}_{conv[1]}.csv" for conv in SC_CONVENTIONS}
    tm.spacecraft_log(None, duration_s=1000.0, seed=3, speed_noise=SC_SPEED_NOISE_RAD_S,
                      conventions={p: c for c, p in logs.items()}, **truth)
    found = {}
    for conv, log in logs.items():
        r = identify(log, model)
        found[conv] = r
        print(f"\n  spacecraft {list(truth)} {conv}: wheel_speed "          # shown with -s
              f"{r['conventions']['wheel_speed']['value']}, alignment "
              f"{r['alignment']['shift_periods']:.3f} periods (used {r['alignment']['used']}); "
              f"effects {[(e['name'], e['wheel'], e['parameters']) for e in r['effects']]}; "
              f"unexplained {[u['signature'][:50] for u in r['unexplained']]}; "
              f"health {np.round(r['health'], 4).tolist()}")
    for conv, r in found.items():
        # the conventions say what was done to the log
        assert r["conventions"]["wheel_speed"]["value"] == conv[1], conv
        assert r["alignment"]["shift_periods"] == pytest.approx(
            -1.0 if conv[0] == "own_row" else 0.0, abs=0.03), conv
        assert r["unexplained"] == [], (conv, [u["signature"] for u in r["unexplained"]])
        if not want:
            assert r["effects"] == [], conv
        else:
            names = sorted((e["name"], e["wheel"] or 0) for e in r["effects"])
            assert names == sorted((w[0], w[1] or 0) for w in want), (conv, names)
            for name, wheel, key, value in want:
                got = next(e for e in r["effects"] if e["name"] == name)["parameters"][key]
                np.testing.assert_allclose(got, value, rtol=0.05, atol=0.0, err_msg=str(conv))
        # the health (not an effect) is the truth's (truth_models' default φ) on every log
        np.testing.assert_allclose(r["health"], [1.0, 1.0, 0.5, 1.0], atol=0.01, err_msg=str(conv))
