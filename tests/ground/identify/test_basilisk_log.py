"""`groundsim identify` on logs another simulator wrote: Basilisk 2.12.1 (data/README.md says
how they were made), read in Basilisk's names and units through a column map.

- Wheels far from zero speed: the wheel speed is read as relative to the body (Basilisk's
  wheel equation J_s(Ω̇ + ĝᵀω̇) = u_s − friction: a convention, fitted), Basilisk's Coulomb
  friction (5e-4 N·m) found on every wheel within 0.1 %, no other effect, health within 1e-3.
  What is left (noise-free data: the floor is 1e-6 of the signal) is an inertia-like residual
  (ω̇ or ω × ΔJ ω) with coefficients far below the inertia candidate's resolution floor (0.5 %
  of J), and the health stays flagged unreliable.
- Wheel 3 passing through zero: Coulomb found on every wheel within 2 %, and what is left traced
  first to wheel 3 at rest or near zero speed (Basilisk's friction near zero is its own: linear
  below omegaLimitCycle), explaining most of the structured residual.
"""
import gzip
import shutil
from pathlib import Path

import numpy as np
import pytest

from ground.identify.cli import identify

DATA = Path(__file__).parent / "data"
COULOMB_NM = 5e-4


def _run(tmp_path, name):
    log = tmp_path / f"{name}.csv"
    with gzip.open(DATA / f"basilisk-{name}.csv.gz", "rb") as src, open(log, "wb") as dst:
        shutil.copyfileobj(src, dst)
    return identify(log, DATA / "basilisk-model.yaml", tmp_path / "out", columns=DATA / "basilisk-map.yaml")


def _coulomb(r):
    return {e["wheel"]: e["parameters"]["torque_Nm"] for e in r["effects"] if e["name"] == "coulomb_friction"}


@pytest.mark.slow
def test_basilisk_friction_far_from_zero_found_on_every_wheel(tmp_path):
    r = _run(tmp_path, "far-from-zero")
    assert [e["name"] for e in r["effects"]] == ["coulomb_friction"] * 4
    for w, c in _coulomb(r).items():
        assert abs(c - COULOMB_NM) < 1e-3 * COULOMB_NM, (w, c)
    np.testing.assert_allclose(r["health"], 1.0, atol=1e-3)
    assert r["alignment"]["shift_s"] == 0.0
    # Basilisk's Omega is relative to the body: a convention, fitted (the ĝᵀω̇ coupling)
    assert r["conventions"]["wheel_speed"]["value"] == "relative"
    # what is left is an inertia-like residual far below the candidate's resolution
    assert r["unexplained"] and r["unexplained"][0]["evidence"]["signal"] in (
        "omega_dot", "omega_cross_dJ_omega")
    assert max(abs(c) for c in r["unexplained"][0]["evidence"]["coefficients"]) < 1e-3   # kg m^2


@pytest.mark.slow
def test_basilisk_wheel_through_zero_traced_to_that_wheel(tmp_path):
    r = _run(tmp_path, "near-zero")
    assert [e["name"] for e in r["effects"]] == ["coulomb_friction"] * 4
    for w, c in _coulomb(r).items():
        assert abs(c - COULOMB_NM) < 0.02 * COULOMB_NM, (w, c)
    first = r["unexplained"][0]
    assert first["evidence"]["signal"] == "low_speed3" and first["wheel"] == 3
    assert first["evidence"]["fraction_of_structured_part"] > 0.8
    assert r["health_reliable"] is False


def _map_with(tmp_path, conventions_yaml):
    cmap = tmp_path / "map.yaml"
    cmap.write_text((DATA / "basilisk-map.yaml").read_text() + conventions_yaml)
    return cmap


@pytest.mark.slow
@pytest.mark.parametrize("stated,contradicted", [("relative", False), ("inertial", True)])
def test_a_stated_wheel_speed_is_used_and_checked(tmp_path, stated, contradicted):
    # Basilisk's Omega is relative to the body: stated so in the column map, the same Coulomb
    # on every wheel and nothing contradicted; stated inertial (wrong), it is used as stated
    # and reported as contradicted by the data
    log = tmp_path / "far.csv"
    with gzip.open(DATA / "basilisk-far-from-zero.csv.gz", "rb") as src, open(log, "wb") as dst:
        shutil.copyfileobj(src, dst)
    cmap = _map_with(tmp_path, f"conventions:\n  wheel_speed: {stated}\n")
    r = identify(log, DATA / "basilisk-model.yaml", None, columns=cmap)
    c = r["conventions"]["wheel_speed"]
    assert c["value"] == stated and c["evidence"]["fixed_by"] == "the columns map"
    assert c["evidence"]["fitted_value"] == "relative"
    assert c["evidence"]["contradicted_by_data"] is contradicted
    assert ("wheel_speed" in r["conventions_contradicted"]) is contradicted
    if not contradicted:
        assert [e["name"] for e in r["effects"]] == ["coulomb_friction"] * 4
        for w, cf in _coulomb(r).items():
            assert abs(cf - COULOMB_NM) < 1e-3 * COULOMB_NM, (w, cf)
