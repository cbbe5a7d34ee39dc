"""The effect table (flightsw/effects.py) against the four layers that implement effects.

For every layer (truth model, emulator, controller, identification at wheel and spacecraft
level): each effect the table gives the layer is accepted with the table's keys and changes the
layer's model (it is implemented, not only validated); each effect the table does not give it,
and a name outside the table, is rejected; the layers' own implementation maps name only
table effects and keys. Plus the table's own consistency (units match the key names, the
emulator's defaults are the table's).
"""
from __future__ import annotations

import dataclasses
import typing
from types import SimpleNamespace

import numpy as np
import pytest

from flightsw.config import ControllerConfig
from flightsw.configschema import ConfigError, build
from flightsw.control.icl import SUPPORTED_EFFECTS, ICLParams
from ground.drives.epos4.physics import WheelTruth
from flightsw.effects import EFFECTS, LAYERS, names
from ground.effects import TruthEffectConfig, TruthEffects
from ground.identify import effects as ident
from ground.identify import wheel as ident_wheel

N = 4
NOT_IN_TABLE = "frobnication"


def _params(e, layer):
    return {k: e.param(k).example for k in e.accepted(layer)}


def _wheel(e, layer):
    """A wheel the layer accepts for the effect (null where it is spacecraft-wide)."""
    if e.wheel == "none":
        return None
    return 1 if (e.wheel == "one" or layer.startswith("identify")) else None


def _others(layer):
    return [n for n in EFFECTS if n not in names(layer)] + [NOT_IN_TABLE]


def test_table_is_consistent():
    suffix_unit = [("_Nm_s_per_rad", "N·m·s/rad"), ("_Nm", "N·m"), ("_kg_m2", "kg·m²"),
                   ("_kg_m", "kg·m"), ("_rad_s", "rad/s"), ("_rad", "rad"), ("_A", "A"),
                   ("_s", "s"), ("_m", "m")]
    for e in EFFECTS.values():
        assert e.layers, e.name
        assert e.wheel in ("each", "one", "none")
        for layer in e.layers:
            assert layer in LAYERS
            assert set(e.required(layer)) | set(e.optional(layer)) == set(e.accepted(layer))
            assert not set(e.required(layer)) & set(e.optional(layer))
        for p in e.params:
            assert p.example is not None, (e.name, p.key)
            unit = next((u for s, u in suffix_unit if p.key.endswith(s)), "")
            assert p.unit == unit, f"{e.name}.{p.key}: unit {p.unit!r}, the key says {unit!r}"
        if e.controller_via is not None:
            assert e.controller_via in {f.name for f in dataclasses.fields(ControllerConfig)}
            assert "controller" not in e.layers


# ---- truth model (ground/effects.py) -------------------------------------------------------

@pytest.mark.parametrize("name", names("truth"))
def test_truth_accepts_and_implements(name):
    e = EFFECTS[name]
    cfg = build(TruthEffectConfig, {"name": name, "wheel": _wheel(e, "truth"),
                                    "parameters": _params(e, "truth")})
    assert TruthEffects((cfg,), N).describe() != "none"
    for k in e.required("truth"):
        with pytest.raises(ConfigError, match=k):
            build(TruthEffectConfig, {"name": name, "wheel": _wheel(e, "truth"),
                                      "parameters": {q: v for q, v in _params(e, "truth").items()
                                                     if q != k}})


def test_truth_names_are_the_table_s():
    hint = typing.get_type_hints(TruthEffectConfig)["name"]
    assert set(typing.get_args(hint)) == set(names("truth"))
    for name in _others("truth"):
        with pytest.raises(ConfigError, match="name"):
            build(TruthEffectConfig, {"name": name, "parameters": {}})


# ---- emulator (ground/drives/epos4/physics.py) -------------------------------------------

@pytest.mark.parametrize("name", names("emulator"))
def test_emulator_accepts_and_implements(name):
    e = EFFECTS[name]
    base = WheelTruth()
    tr = WheelTruth.from_effects(base, [{"name": name, "parameters": _params(e, "emulator")}])
    assert tr != base
    for k in e.accepted("emulator"):      # each key on its own moves its field
        one = WheelTruth.from_effects(base, [{"name": name, "parameters": {k: e.param(k).example}}])
        field = WheelTruth.EFFECTS[name][k]
        assert getattr(one, field) == pytest.approx(e.param(k).example) != getattr(base, field)


def test_emulator_names_keys_and_defaults_are_the_table_s():
    assert set(WheelTruth.EFFECTS) == set(names("emulator"))
    defaults = WheelTruth()
    for name, fields in WheelTruth.EFFECTS.items():
        assert set(fields) == set(EFFECTS[name].accepted("emulator")), name
        for k, f in fields.items():
            assert getattr(defaults, f) == EFFECTS[name].param(k).default, (name, k)
    for name in _others("emulator"):
        with pytest.raises(ValueError, match="unknown effect"):
            WheelTruth.from_effects(WheelTruth(), [{"name": name, "parameters": {}}])


# ---- controller (flightsw/config.py, flightsw/control/icl.py) -------------------------------

def _icl(effects):
    return ICLParams.from_config(build(ControllerConfig, {"effects": effects}))


def _model(p):
    return np.concatenate([p.coulomb_Nm, p.viscous_Nm_s_per_rad, [p.gravity_gradient_scale],
                           p.constant_torque_Nm, p.inertial_torque_N_Nm])


@pytest.mark.parametrize("name", names("controller"))
def test_controller_accepts_and_implements(name):
    e = EFFECTS[name]
    base = _model(_icl([]))
    for params in (_params(e, "controller"), {k: e.param(k).example for k in e.required("controller")}):
        p = _icl([{"name": name, "wheel": _wheel(e, "controller"), "parameters": params}])
        assert not np.array_equal(_model(p), base)


def test_controller_names_are_the_table_s():
    assert set(SUPPORTED_EFFECTS) == set(names("controller"))
    for name, keys in SUPPORTED_EFFECTS.items():
        assert keys == EFFECTS[name].required("controller")
    for name in _others("controller"):
        with pytest.raises(ConfigError, match=r"effects\[0\]\.name"):
            build(ControllerConfig, {"effects": [{"name": name, "parameters": {}}]})


# ---- identification (ground/identify) -------------------------------------------------------

@pytest.mark.parametrize("name", names("identify_wheel"))
def test_identify_wheel_accepts_and_implements(name):
    e = EFFECTS[name]
    assert ident.check_effect("wheel", name, _wheel(e, "identify_wheel"),
                              _params(e, "identify_wheel"), N, "wheel.effects[0]") is None
    for k in e.accepted("identify_wheel"):
        assert (name, k) in ident_wheel.P_INDEX


def test_identify_wheel_names_are_the_table_s():
    assert {n for n, _ in ident_wheel.P_INDEX} == set(names("identify_wheel"))
    for name in _others("identify_wheel"):
        assert "unknown wheel-level effect" in ident.check_effect("wheel", name, 1, {}, N, "x")


def _spacecraft_problem(declared=()):
    from ground.identify.spacecraft import SpacecraftProblem
    rng = np.random.default_rng(0)
    n = 400
    t = 0.1 * np.arange(n)
    Om = 20.0 + 5.0 * np.sin(0.05 * t)[:, None] * np.array([1.0, -1.0, 0.5, 2.0])
    ang = 1.1e-3 * t
    log = SimpleNamespace(t_s=t, omega_rad_s=1e-3 * rng.standard_normal((n, 3)),
                          mrp=np.zeros((n, 3)), Omega_rad_s=Om,
                          u_Nm=1e-3 * rng.standard_normal((n, N)),
                          r_m=7.0e6 * np.stack([np.cos(ang), np.sin(ang), 0.3 * np.cos(ang)], axis=1))
    s = 0.5773502691896258
    model = SimpleNamespace(inertia_kg_m2=[[0.3, 0.01, 0.0], [0.01, 0.42, 0.0], [0.0, 0.0, 0.42]],
                            wheels=SimpleNamespace(spin_axes=[[s, s, s], [-s, s, s], [s, -s, s],
                                                              [-s, -s, s]], inertia_kg_m2=8.1e-5))
    return SpacecraftProblem(log, model, list(declared), window_s=1.0)


@pytest.mark.parametrize("name", names("identify_spacecraft"))
def test_identify_spacecraft_accepts_and_implements(name):
    e = EFFECTS[name]
    wheel = _wheel(e, "identify_spacecraft")
    params = _params(e, "identify_spacecraft")
    assert ident.check_effect("spacecraft", name, wheel, params, N, "effects[0]") is None
    plain = _spacecraft_problem()
    assert name in {t.effect for t in plain.candidates()}          # it can be looked for
    declared = _spacecraft_problem([SimpleNamespace(name=name, wheel=wheel, parameters=params)])
    assert not np.allclose(declared.b, plain.b, rtol=0, atol=0)   # and a declared one is modelled


def test_identify_spacecraft_names_are_the_table_s():
    assert {t.effect for t in _spacecraft_problem().candidates()} <= set(names("identify_spacecraft"))
    for name in _others("identify_spacecraft"):
        assert "unknown spacecraft-level effect" in ident.check_effect("spacecraft", name, 1, {}, N, "x")


# ---- the ground's other readers of effect names --------------------------------------------

def test_other_readers_use_table_names():
    from ground import close_loop
    from ground.wheel_observer import _EFFECT_FIELDS
    for name, key in _EFFECT_FIELDS:
        assert key in EFFECTS[name].accepted("identify_wheel")
    for name in close_loop.MODEL_EFFECTS + close_loop.NOT_CONTROLLER_EFFECTS:
        assert name in EFFECTS and "controller" not in EFFECTS[name].layers
    # every identified spacecraft-level effect reaches the controller: as an effect or a model field
    for name in names("identify_spacecraft"):
        e = EFFECTS[name]
        assert ("controller" in e.layers or e.controller_via is not None
                or name in close_loop.NOT_CONTROLLER_EFFECTS)
