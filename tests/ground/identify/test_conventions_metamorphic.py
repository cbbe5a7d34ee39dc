"""Metamorphic tests of the logging conventions: the same truth (tests/ground/identify/
truth_models.py, independent numpy) written under four conventions — each column taken at the
row's time or one period later (reflecting the row's own command), the speed and the current
independently — must give the same effects on the same wheels with parameters within 5 %, and
nothing at all on a clean log."""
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
