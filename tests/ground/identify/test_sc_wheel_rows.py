"""Spacecraft level, every row diagnosed: the diagnostic library also runs on each wheel's own
rows (−J_RW ΔΩ_i/T against θ_i u_i), so a wheel-local effect the vocabulary has no name for is
put on its wheel. Truth: tests/ground/identify/truth_models.py (plain numpy), a command deadband
of 2e-4 N·m on wheel 2's torque, outside the spacecraft vocabulary (and outside the discovered
library: its best term, u|u|, leaves 36× the floor, so it is not added)."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import truth_models as tm  # noqa: E402

from ground.identify.cli import identify  # noqa: E402


def _sc(tmp_path, **kw):
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    tm.spacecraft_log(log, duration_s=1000.0, seed=2, **kw)
    tm.spacecraft_model(model)
    return identify(log, model, None)


@pytest.fixture(scope="module")
def deadband(tmp_path_factory):
    return _sc(tmp_path_factory.mktemp("deadband"), torque_deadband=[0.0, 2e-4, 0.0, 0.0])


def test_wheel_local_effect_is_put_on_its_wheel(deadband, capsys):
    r = deadband
    wheel_rows = [u for u in r["unexplained"] if u["channel"].startswith("wheel")]
    disc = [e for e in r["effects"] if e.get("discovered")]
    # flagged on wheel 2's own rows, or modelled there (a discovered term on wheel 2)
    assert any(u["channel"] == "wheel2_torque_residual_Nm" and u["wheel"] == 2
               for u in wheel_rows) or any(e["wheel"] == 2 for e in disc), \
        [(u["channel"], u["signature"][:50]) for u in r["unexplained"]]
    # nothing on the clean wheels' rows, every wheel-row entry carries its wheel
    assert all(u["wheel"] == 2 for u in wheel_rows), [(u["wheel"], u["channel"]) for u in wheel_rows]
    assert all(e["wheel"] == 2 for e in disc)
    # no vocabulary effect offered as the whole explanation
    assert not any(e.get("explains_all") for e in r["effects"] if not e.get("discovered"))
    # the first entry that names a wheel names wheel 2; on its own rows, what it follows first
    # is a function of its command alone (the deadband is one)
    assert next(u["wheel"] for u in r["unexplained"] if u["wheel"] is not None) == 2
    assert "u_2·|u_2|" in wheel_rows[0]["signature"], wheel_rows[0]["signature"]
    assert r["health_reliable"] is False
    print(f"\n  deadband on wheel 2: effects {[(e['name'], e['wheel']) for e in r['effects']]}, "
          f"wheel-row entries {[(u['wheel'], u['signature'][:40]) for u in wheel_rows]}")


def test_clean_log_wheel_rows_stay_clean(tmp_path):
    r = _sc(tmp_path)
    assert r["effects"] == [] and r["unexplained"] == []
    for j in r["noise"]["after"]:
        if j["channel"].startswith("wheel"):
            # the wheel floor is the speed noise (0.01 rad/s): J_RW √2 σ / T, not 10³ × it
            want = tm.J_RW_SC * np.sqrt(2.0) * tm.SPEED_NOISE_RAD_S / 1.0
            assert abs(j["noise_floor"] / want - 1) < 0.15, (j["channel"], j["noise_floor"], want)
            assert j["consistent_with_noise"]
