"""`groundsim identify` on logs of independent truth models (tests/ground/identify/truth_models.py:
plain numpy, nothing imported from ground/): vocabulary effects, two effects on one wheel, the
other logging alignment, effects in no list (each must give an `unexplained` entry naming what
the residual follows, and no vocabulary effect offered as the whole answer), clean data."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import truth_models as tm  # noqa: E402

from ground.identify.cli import identify  # noqa: E402


def _wheel(tmp_path, mode, effects, alignment="previous_row", n_wheels=3, seed=3):
    log, model = tmp_path / "log.csv", tmp_path / "model.yaml"
    tm.wheel_log(log, mode, effects, n_wheels=n_wheels, duration_s=200.0, seed=seed,
                 alignment=alignment)
    tm.wheel_model(model, mode)
    r = identify(log, model, tmp_path / "out")
    assert json.loads((tmp_path / "out" / "identification.json").read_text())["level"] == "wheel"
    return r


def _held_out_ratio(r, wheel):
    """Held-out RMS after / before on the channel the effect moves most."""
    b = {c: v[wheel - 1] for c, v in r["error_before"]["per_wheel"].items()}
    a = {c: v[wheel - 1] for c, v in r["error_after"]["per_wheel"].items()}
    c = max(b, key=lambda k: b[k] / max(a[k], 1e-300))
    return c, b[c], a[c]


@pytest.mark.parametrize("mode,alignment", [("velocity", "previous_row"), ("velocity", "own_row"),
                                            ("current", "previous_row"), ("current", "own_row")])
def test_clean_wheel_log_nothing_found(tmp_path, mode, alignment):
    r = _wheel(tmp_path, mode, {}, alignment)
    assert r["effects"] == [] and r["unexplained"] == []
    want = -0.05 if alignment == "own_row" else 0.0
    assert abs(r["alignment"]["shift_s"] - want) < 0.005
    for w in r["noise"].values():
        assert all(j["consistent_with_noise"] for j in w["after"])


# (mode, alignment, truth effects on one wheel, wheel, [(effect, key, truth)])
VOCAB = [
    ("velocity", "own_row", {"coulomb": 1e-3}, 2, [("coulomb_friction", "torque_Nm", 1e-3)]),
    ("velocity", "previous_row", {"coulomb": 1e-3, "delay": 0.06}, 2,
     [("coulomb_friction", "torque_Nm", 1e-3), ("transport_delay", "delay_s", 0.06)]),
    ("current", "previous_row", {"scale": 0.85, "deadband": 0.3}, 1,
     [("torque_scale", "scale", 0.85), ("current_deadband", "width_A", 0.3)]),
    ("current", "own_row", {"coulomb": 1e-3}, 2, [("coulomb_friction", "torque_Nm", 1e-3)]),
    ("velocity", "previous_row", {"filter": 0.03}, 3, [("speed_filter", "time_constant_s", 0.03)]),
]


@pytest.mark.parametrize("mode,alignment,truth,wheel,want", VOCAB)
def test_vocabulary_effects_found(tmp_path, mode, alignment, truth, wheel, want, capsys):
    r = _wheel(tmp_path, mode, {wheel: truth}, alignment)
    found = {(e["name"], e["wheel"]): e for e in r["effects"]}
    assert {w for _, w in found} == {wheel}
    assert r["unexplained"] == []
    for name, key, value in want:
        est = found[(name, wheel)]["parameters"][key]
        assert abs(est - value) <= 0.2 * value, (name, est)
    ch, b, a = _held_out_ratio(r, wheel)
    print(f"\n  truth {mode}/{alignment} {truth} wheel {wheel}: " + ", ".join(
        f"{n} {found[(n, wheel)]['parameters'][k]:.4g} (truth {v:g})" for n, k, v in want)
        + f"; held-out {ch} {b:.3g} -> {a:.3g} ({a / b:.3f})")
    assert a <= 0.5 * b


# effects in no list: (mode, truth, wheel, words the signature must contain)
OUTSIDE_WHEEL = [
    ("velocity", {"current_offset": 0.03}, 1, "constant offset"),
    ("velocity", {"ripple": (1e-3, 2)}, 1, "rotor-angle harmonic 2"),
    ("velocity", {"drag15": 1e-6}, 3, "Ω"),
]


@pytest.mark.parametrize("mode,truth,wheel,words", OUTSIDE_WHEEL,
                         ids=["current_sensor_offset", "torque_ripple_2x", "bearing_drag_1.5"])
def test_wheel_effects_outside_vocabulary(tmp_path, mode, truth, wheel, words, capsys):
    r = _wheel(tmp_path, mode, {wheel: truth})
    # flagged in `unexplained`, or modelled: a discovered effect on that wheel, from the entry
    # that named it, whose held-out residual then sits within 1.3x its floor
    disc = [e for e in r["effects"] if e.get("discovered") and e["wheel"] == wheel
            and e["evidence"]["held_out_after_over_floor"] <= 1.3]
    ent = [e for e in r["unexplained"] if e["wheel"] == wheel] + disc
    assert ent, "no unexplained entry and no discovered effect"
    assert any(words in e["signature"] for e in ent), [e["signature"] for e in ent]
    assert all(e["wheel"] == wheel for e in r["unexplained"])
    # no vocabulary effect offered as the whole answer
    assert all(not e["explains_all"] for e in r["effects"] if not e.get("discovered"))
    print(f"\n  outside {truth} wheel {wheel}: effects "
          f"{[(e['name'], e['parameters']) for e in r['effects']]}, unexplained "
          f"{[(e.get('channel', e.get('name')), e['signature'][:40], round(e.get('rms', e['evidence'].get('held_out_after_over_floor', 0.0)), 5)) for e in ent[:3]]}")


def _sc(tmp_path, **kw):
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    tm.spacecraft_log(log, duration_s=1000.0, seed=2, **kw)
    tm.spacecraft_model(model)
    return identify(log, model, tmp_path / "out")


@pytest.mark.parametrize("alignment", ["previous_row", "own_row"])
def test_clean_spacecraft_log_nothing_found(tmp_path, alignment):
    r = _sc(tmp_path, alignment=alignment)
    assert r["effects"] == [] and r["unexplained"] == []
    assert r["health_reliable"] is True
    np.testing.assert_allclose(r["health"], [1, 1, 0.5, 1], atol=0.01)
    want = -0.1 if alignment == "own_row" else 0.0
    assert abs(r["alignment"]["shift_s"] - want) < 0.01
    for j in r["noise"]["after"]:
        assert j["consistent_with_noise"]
        assert -0.6 < j["whiteness"]["lag1"] < -0.4        # the differenced-noise null


def test_spacecraft_viscous_friction_found(tmp_path, capsys):
    r = _sc(tmp_path, viscous=[0, 1e-6, 0, 0])
    assert [(e["name"], e["wheel"]) for e in r["effects"]] == [("viscous_friction", 2)]
    est = r["effects"][0]["parameters"]["coefficient_Nm_s_per_rad"]
    assert abs(est - 1e-6) < 0.2e-6 and r["unexplained"] == []
    b = r["error_before"]["overall"]["torque_residual_Nm"]
    a = r["error_after"]["overall"]["torque_residual_Nm"]
    print(f"\n  spacecraft viscous wheel 2: {est:.4g} (truth 1e-6), held-out torque residual "
          f"{b:.3g} -> {a:.3g} ({a / b:.3f})")
    assert a <= 0.5 * b


# (the spacecraft effects outside the vocabulary are now modelled, not only flagged: a
# residual magnetic dipole in test_sc_discovery.py, a torque fixed in the inertial frame in
# test_discovered_spacecraft.py)


def _tilted_axes(wheel: int, deg: float):
    """Nominal G with wheel's axis tilted by ``deg`` about an axis perpendicular to it."""
    G = tm.G_SC.copy()
    s = G[:, wheel - 1]
    p = np.cross(s, [0.0, 0.0, 1.0])
    p /= np.linalg.norm(p)
    a = np.radians(deg)
    G[:, wheel - 1] = np.cos(a) * s + np.sin(a) * np.cross(p, s)
    return G


def test_spacecraft_axis_misalignment_found(tmp_path, capsys):
    G = _tilted_axes(1, 2.0)
    r = _sc(tmp_path, spin_axes=G)
    found = [(e["name"], e["wheel"]) for e in r["effects"]]
    assert ("axis_misalignment", 1) in found and len(found) == 1, found
    e = r["effects"][0]
    s_est = np.array(e["parameters"]["spin_axis_B"])
    tilt_err = np.degrees(np.arccos(np.clip(s_est @ G[:, 0], -1, 1)))
    b = r["error_before"]["overall"]["torque_residual_Nm"]
    a = r["error_after"]["overall"]["torque_residual_Nm"]
    print(f"\n  misalignment wheel 1 (2°): tilt found {e['tilt_deg']:.3f}°, axis error "
          f"{tilt_err:.3f}°, held-out torque residual {b:.3g} -> {a:.3g} ({a / b:.3f})")
    assert abs(e["tilt_deg"] - 2.0) <= 0.4 and tilt_err < 0.4
    assert a <= 0.5 * b


def test_spacecraft_inertia_error_found(tmp_path, capsys):
    J = tm.J_SC.copy()
    J[0, 0] *= 1.10
    r = _sc(tmp_path, J_true=J)
    assert [(e["name"], e["wheel"]) for e in r["effects"]] == [("inertia_error", None)]
    e = r["effects"][0]
    dJ = np.array(e["parameters"]["delta_J_kg_m2"])
    truth = J - tm.J_SC
    b = r["error_before"]["overall"]["torque_residual_Nm"]
    a = r["error_after"]["overall"]["torque_residual_Nm"]
    print(f"\n  inertia error J_xx +10 %: ΔJ_xx {dJ[0, 0]:.5g} (truth {truth[0, 0]:.5g}), "
          f"max other |ΔJ| {np.max(np.abs(dJ - np.diag([dJ[0, 0], 0, 0]))):.2g}; "
          f"{e['inertia_scale']['note']}; held-out {b:.3g} -> {a:.3g} ({a / b:.3f})")
    assert abs(dJ[0, 0] - truth[0, 0]) <= 0.2 * truth[0, 0]
    assert np.max(np.abs(dJ - np.diag([dJ[0, 0], 0, 0]))) < 0.2 * truth[0, 0]
    assert e["inertia_scale"]["separable"] is True
    np.testing.assert_allclose(r["health"], [1, 1, 0.5, 1], atol=0.01)
    assert a <= 0.5 * b


@pytest.mark.parametrize("alignment", ["previous_row", "own_row"])
def test_friction_every_wheel_speeds_held_degraded_wheel(tmp_path, alignment, capsys):
    """The missed kind 3: Coulomb friction in every wheel, speeds held (never reversing), one
    wheel degraded (φ₃ = 0.5): every wheel's friction found, θ at the truth, nothing left."""
    r = _sc(tmp_path, coulomb=[2e-4] * 4, bias=(100, -100, -100, 100), u_scale=0.4,
            hold_null_space=True, alignment=alignment)
    fr = {e["wheel"]: e["parameters"]["torque_Nm"] for e in r["effects"]
          if e["name"] == "coulomb_friction"}
    assert sorted(fr) == [1, 2, 3, 4] and len(r["effects"]) == 4, r["effects"]
    for v in fr.values():
        assert abs(v - 2e-4) <= 0.2 * 2e-4
    np.testing.assert_allclose(r["health"], [1, 1, 0.5, 1], atol=0.01)
    assert r["unexplained"] == [] and r["health_reliable"] is True
    b = r["error_before"]["overall"]["torque_residual_Nm"]
    a = r["error_after"]["overall"]["torque_residual_Nm"]
    print(f"\n  friction every wheel, held speeds, {alignment}: {fr}, health "
          f"{np.round(r['health'], 4).tolist()} (before {np.round(r['health_before'], 3).tolist()}),"
          f" held-out {b:.3g} -> {a:.3g} ({a / b:.3f})")
    assert a <= 0.5 * b


SPEED_NOISE_UNINFORMATIVE = 40.0


def test_inertia_scale_not_separable_says_so(tmp_path, capsys):
    """Wheel speeds logged with heavy noise: the wheel rows cannot fix θ, so the scale of
    J against θ is undetermined; the output says so and reports ΔJ without its part along J."""
    J = tm.J_SC.copy()
    J[0, 0] *= 1.10
    r = _sc(tmp_path, J_true=J, speed_noise=SPEED_NOISE_UNINFORMATIVE)
    e = next(e for e in r["effects"] if e["name"] == "inertia_error")
    sc = e["inertia_scale"]
    dJ = np.array(e["parameters"]["delta_J_kg_m2"])
    along = float(np.sum(dJ * tm.J_SC)) / float(np.sum(tm.J_SC * tm.J_SC))
    print(f"\n  inertia error, noisy wheel speeds: {sc['note']}; ΔJ_xx reported {dJ[0, 0]:.4g}")
    assert sc["separable"] is False and "cannot separate" in sc["note"]
    assert abs(along) < 1e-9


def test_torque_droop_alone_on_an_open_integrator(tmp_path):
    """A current-mode wheel is an open integrator, and one whose torque droops with speed is
    unstable while it brakes: fitted open loop over the whole log, the model's own integrator
    differs from the truth's (0.25 ms Euler) by enough to be taken for friction beside the
    droop. With the fit re-started along the log the droop is found alone, at its value."""
    r = _wheel(tmp_path, "current", {2: {"droop_speed": 3000.0}})
    effects = {(e["name"], e["wheel"]): e for e in r["effects"]}
    assert list(effects) == [("discovered_torque_current_speed", 2)], list(effects)
    e = effects[("discovered_torque_current_speed", 2)]
    assert abs(e["parameters"]["speed_rad_s"] / 3000.0 - 1.0) < 0.05
    # β = −K_t / Ω₀, independently of the tool's parametrisation
    assert abs(e["parameters"]["coefficient_Nm_per_A_rad_s"] / (-tm.K_T / 3000.0) - 1.0) < 0.05
    assert e["evidence"]["held_out_after_over_floor"] < 1.3
    assert not [u for u in r["unexplained"] if u["wheel"] in (1, 3)]
