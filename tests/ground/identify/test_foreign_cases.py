"""`pytest -m foreign`: identification on the logs other tools made, judged by their README.

Runs :mod:`foreign` (the scorer) on every case of ../shared/data/foreign/ (two worker
processes) and prints the table at the end of the session. A case that is right must stay
right; the cases still wrong are expected failures (not strict), each with the reason it was
wrong when last measured, so the table shows the true score.
"""
import os
import tempfile
from pathlib import Path

import pytest

import foreign

pytestmark = pytest.mark.foreign

# case -> why it is still wrong (measured; see docs/guide/identification.md)
STILL_WRONG = {
}

_ROWS: dict = {}


def _cases():
    d = foreign.foreign_dir()
    return [a for a in foreign.ARCHIVES if (d / f"{a}.tar.gz").exists()]


@pytest.fixture(scope="module")
def scored():
    if not _cases():
        pytest.skip(f"no foreign archives in {foreign.foreign_dir()}")
    with tempfile.TemporaryDirectory() as d:
        cases = foreign.unpack(Path(d))
        rows = foreign.score_all(cases, jobs=int(os.environ.get("RWHIL_FOREIGN_JOBS", "2")))
    out = {r["case"]: r for r in rows}
    _ROWS.update(out)
    return out


CASES = ["w1_coulomb_w2", "w2_deadband", "w3_delay", "w4_viscous_w4", "w5_clean", "w6_scale_w1",
         "w7_filter", "w8_coulomb_delay", "b1_wheel_friction", "s1_gravity_gradient",
         "s2_constant_torque", "s3_clean", "s4_wheel_friction", "o1_wheel_imbalance",
         "o2_axis_misalignment", "o3_inertia_error", "o4_clean", "o5_wheel_ood"]


def _param(c):
    if c in STILL_WRONG:
        return pytest.param(c, marks=pytest.mark.xfail(reason=STILL_WRONG[c], strict=False))
    return c


def test_every_case_is_scored(scored):
    assert sorted(scored) == sorted(CASES)


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_case_right_by_the_readme_rules(scored, case):
    r = scored[case]
    assert r["ok"], f"{case}: " + "; ".join(r["reasons"])


def foreign_table() -> str | None:
    if not _ROWS:
        return None
    return foreign.table([_ROWS[c] for c in CASES if c in _ROWS])


WHEEL_CASES = [c for c in CASES if c[0] == "w" or c in ("b1_wheel_friction", "o5_wheel_ood")]


def test_wheel_noise_floor_within_25_percent_of_the_truths_noise(scored):
    """On every foreign wheel log whose truth gives the noise (TRUTH.json, or a current-mode
    log's current: foreign.wheel_truth_noise), each wheel's floor is within 25 % of it."""
    checked = [(c, n) for c in WHEEL_CASES for n in scored[c]["noise_checked"]]
    # the current-mode logs (w2, w4, w6, b1, o5), four wheels each, are checked at least
    assert len({c for c, _ in checked}) >= 5 and len(checked) >= 20
    off = [f"{c} w{n['wheel']} {n['channel']}: floor/noise {n['ratio']:.3f}"
           for c, n in checked if abs(n["ratio"] - 1.0) > foreign.TOL]
    assert not off, "; ".join(off)
