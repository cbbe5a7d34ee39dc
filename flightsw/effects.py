"""One definition per effect: its name, parameter keys (with units and meaning) and the layers
that implement it.

Every layer that knows model effects takes their names, keys, units and value kinds from
:data:`EFFECTS` and keeps only its own physics (or regressor):

============================  ===============================================================
layer                         where the effect's math lives
============================  ===============================================================
``truth``                     ground/effects.py (the ground truth model: scenario ``truth_effects``)
``emulator``                  ground/drives/epos4/physics.py (``WheelTruth.from_effects``:
                              the emulated drive; the emulator truth YAML's ``effects``)
``controller``                flightsw/control/icl.py (``ControllerConfig.effects``: feed-forward
                              and the ICL regression)
``identify_wheel``            ground/identify/wheel.py (``groundsim identify``, wheel level: a
                              nonlinear term of the simulated drive)
``identify_spacecraft``       ground/identify/spacecraft.py (spacecraft level: a regressor column)
============================  ===============================================================

An effect added here for identification is known at once, by name and parameters, to every
layer that lists it in ``layers``; ``tests/flightsw/test_effect_table.py`` fails until each of those
layers accepts it (and implements it: the test checks that it changes the layer's model), and
fails if a layer accepts a name the table does not give it.

Per layer, :class:`Use` says which keys are required and which optional (an optional key left
out takes :attr:`Param.default`, except in the emulator, where it keeps the preset's value).
Where the layers take an effect differently, the table says so explicitly (see the ``note``
of each such use); the layers' numerics and their own value checks are unchanged:

- ``gravity_gradient``: the truth takes no parameter (the physical torque, scale 1); the
  controller an optional ``scale`` (default 1); identification a required ``scale`` (fitted).
- ``wheel_imbalance``: the truth needs ``static_kg_m`` and ``dynamic_kg_m2`` with ``phase_rad``
  and ``position_m`` optional (0); identification needs the first three (``static_kg_m`` = 0:
  the body rates cannot tell a static imbalance without the wheel's lever arm) and no
  ``position_m``.
- ``inertial_torque``: the truth and the controller only (the truth rotates it by the true
  attitude, the controller by its estimate); identification has no such named effect and
  finds it as a discovered term (ground/identify/discovered_spacecraft.py).
- ``wheel`` (the wheel a per-wheel effect acts on, 1-based): the truth and the controller
  read a null wheel on a friction effect as "every wheel"; identification model files name
  the wheel of every per-wheel effect; the emulator has no ``wheel`` (its truth file sets
  effects for every node or per node).

Units are SI; ``""`` is dimensionless. flightsw imports nothing from ground: this module is
the flight side's, and ground imports it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Optional

LAYERS = ("truth", "emulator", "controller", "identify_wheel", "identify_spacecraft")

Kind = Literal["nonneg", "positive", "real", "vec3", "direction", "sym3"]


@dataclass(frozen=True)
class Param:
    """One parameter key of an effect.

    ``kind``: ``nonneg`` (a number >= 0), ``positive`` (> 0), ``real`` (any finite number),
    ``vec3`` (a list of 3 numbers), ``direction`` (a nonzero 3-vector, normalised where used),
    ``sym3`` (a symmetric 3x3 list of lists). ``default``: the value that means "as nominal"
    (the effect off, or its nominal size) where a layer lets the key be left out.
    ``example``: a value for the tests (differs from the default).
    """
    key: str
    unit: str
    kind: Kind
    meaning: str
    default: Any = 0.0
    example: Any = None

    @property
    def size(self) -> int:
        """Numbers in the value: 1, 3 (vectors) or 9 (3x3)."""
        return {"vec3": 3, "direction": 3, "sym3": 9}.get(self.kind, 1)


@dataclass(frozen=True)
class Use:
    """How one layer takes an effect: its required and optional keys ("*": every key)."""
    required: tuple[str, ...] | str = "*"
    optional: tuple[str, ...] | str = ()
    note: str = ""


ALL = Use()                       # every key required
ANY = Use(required=(), optional="*")   # every key optional (the emulator: unset keys keep the preset)


@dataclass(frozen=True)
class Effect:
    """One effect. ``wheel``: ``each`` (per wheel; a null wheel means every wheel), ``one`` (per
    wheel, the wheel must be given), ``none`` (spacecraft-wide). ``modes``: the drive command
    modes a wheel-level effect acts in. ``controller_via``: for an effect the controller does
    not take as an effect, the ControllerConfig field that carries it (or None)."""
    name: str
    meaning: str
    params: tuple[Param, ...]
    layers: dict[str, Use]
    wheel: Literal["each", "one", "none"] = "each"
    modes: tuple[str, ...] = ("velocity", "current", "torque")
    controller_via: Optional[str] = None

    def __post_init__(self):
        for layer, use in self.layers.items():
            if layer not in LAYERS:
                raise ValueError(f"{self.name}: unknown layer {layer!r}")
            for k in (() if use.required == "*" else use.required) + \
                    (() if use.optional == "*" else use.optional):
                if k not in self.keys:
                    raise ValueError(f"{self.name}: layer {layer} names unknown key {k!r}")

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(p.key for p in self.params)

    def param(self, key: str) -> Param:
        for p in self.params:
            if p.key == key:
                return p
        raise KeyError(f"{self.name}: no parameter {key!r}")

    def required(self, layer: str) -> tuple[str, ...]:
        r = self.layers[layer].required
        return self.keys if r == "*" else tuple(k for k in self.keys if k in r)

    def optional(self, layer: str) -> tuple[str, ...]:
        o = self.layers[layer].optional
        return self.keys if o == "*" else tuple(k for k in self.keys if k in o)

    def accepted(self, layer: str) -> tuple[str, ...]:
        """The keys ``layer`` takes, in the table's order (required and optional)."""
        req, opt = self.required(layer), self.optional(layer)
        return tuple(k for k in self.keys if k in req or k in opt)


def _p(key, unit, kind, meaning, default=0.0, example=None) -> Param:
    return Param(key, unit, kind, meaning, default, example)


EFFECTS: dict[str, Effect] = {e.name: e for e in (
    # --- friction: a wheel effect every layer knows --------------------------------------------
    Effect("coulomb_friction",
           "dry friction on the wheel, -T_c sign(Omega); the body gets +T_c sign(Omega_i) s_i",
           (_p("torque_Nm", "N·m", "nonneg", "Coulomb friction torque T_c", example=2e-4),),
           {"truth": ALL, "emulator": ANY, "controller": ALL, "identify_wheel": ALL,
            "identify_spacecraft": ALL}),
    Effect("viscous_friction",
           "viscous friction on the wheel, -b Omega; the body gets +b Omega_i s_i",
           (_p("coefficient_Nm_s_per_rad", "N·m·s/rad", "nonneg", "viscous coefficient b",
               example=1e-7),),
           {"truth": ALL, "emulator": ANY, "controller": ALL, "identify_wheel": ALL,
            "identify_spacecraft": ALL}),
    # --- the drive and its measurement chain (the emulator; identification at wheel level) ------
    Effect("current_deadband",
           "the current loop makes no current for |I_cmd| <= w and I_cmd - sign(I_cmd) w beyond "
           "(external current / torque commands; the velocity loop hides it)",
           (_p("width_A", "A", "nonneg", "deadband half-width w", example=0.3),),
           {"emulator": ANY, "identify_wheel": ALL}, modes=("current", "torque")),
    Effect("transport_delay", "the drive applies the command d seconds late",
           (_p("delay_s", "s", "nonneg", "delay d (emulator: rounded to whole physics steps)",
               example=2e-3),),
           {"emulator": ANY, "identify_wheel": ALL}),
    Effect("speed_filter",
           "the reported speed is the Hall speed through a first-order low-pass (0x30D3:01)",
           (_p("time_constant_s", "s", "nonneg", "filter time constant (0: off)", example=0.03),),
           {"emulator": ANY, "identify_wheel": ALL}),
    Effect("torque_scale", "the motor makes scale·K_t·I (a torque-constant error)",
           (_p("scale", "", "real", "torque per ampere relative to the nominal K_t", default=1.0,
               example=0.9),),
           {"emulator": ANY, "identify_wheel": ALL}),
    Effect("speed_quantization", "the speed estimate is rounded to a multiple of the step",
           (_p("step_rad_s", "rad/s", "nonneg", "quantization step q (0: off)", example=0.1),),
           {"emulator": ANY, "identify_wheel": ALL}),
    Effect("hall_noise", "white noise on the Hall speed estimate, only near zero speed",
           (_p("std_rad_s", "rad/s", "nonneg", "noise std at standstill, per physics step (0: off)",
               example=0.05),
            _p("band_rad_s", "rad/s", "positive", "speed at which the noise has faded to 0",
               default=10.0, example=20.0)),
           {"emulator": ANY}),
    Effect("current_noise", "white noise on the reported motor current",
           (_p("std_A", "A", "nonneg", "noise std (0: off)", example=0.005),),
           {"emulator": ANY}),
    Effect("hall_edges", "the speed estimate from Hall edge timing instead of the true speed",
           (_p("pole_pairs", "", "nonneg", "motor pole pairs (0: off; EC 60 flat: 7)", example=7.0),
            _p("edge_error_rad", "rad", "nonneg", "edge position error std (electrical)",
               example=0.01),
            _p("sample_period_s", "s", "nonneg", "edge time quantum", example=4e-5)),
           {"emulator": ANY}),
    Effect("current_filter",
           "the reported current low-passed (0x30D1:01 averaging), noise drawn per physics step",
           (_p("time_constant_s", "s", "nonneg", "filter time constant (0: off)", example=0.01),),
           {"emulator": ANY}),
    Effect("drag", "a brake on top of the friction: Coulomb torque plus viscous coefficient "
           "(also the emulator's ``drag`` fault event)",
           (_p("torque_Nm", "N·m", "nonneg", "Coulomb part", example=1e-3),
            _p("coefficient_Nm_s_per_rad", "N·m·s/rad", "nonneg", "viscous part", example=1e-6)),
           {"emulator": ANY}),
    # --- spacecraft-wide effects (truth model, controller, identification at spacecraft level) ---
    Effect("gravity_gradient", "scale · 3 mu / |r|^3 · r_hat x (J r_hat), r_hat in the body",
           (_p("scale", "", "real", "multiplier of the physical torque", default=1.0, example=1.0),),
           {"truth": Use(required=(), note="the physical torque (scale 1): takes no parameter"),
            "controller": Use(required=(), optional=("scale",)),
            "identify_spacecraft": ALL},
           wheel="none"),
    Effect("constant_torque", "a constant body-fixed disturbance torque",
           (_p("torque_Nm", "N·m", "vec3", "torque in the body frame", default=[0.0, 0.0, 0.0],
               example=[2e-5, 0.0, 0.0]),),
           {"truth": ALL, "controller": ALL, "identify_spacecraft": ALL}, wheel="none"),
    Effect("inertial_torque",
           "a disturbance torque fixed in the inertial frame N (the body gets C_BN torque_N; "
           "e.g. solar pressure over a short arc). Not an identification effect: the "
           "identification discovers it (discovered_inertial_torque) from its residual",
           (_p("torque_N_Nm", "N·m", "vec3", "torque in the inertial frame N",
               default=[0.0, 0.0, 0.0], example=[3e-5, -2e-5, 1e-5]),),
           {"truth": ALL, "controller": Use(note="rotated into the body by the controller's "
                                                 "attitude estimate")}, wheel="none"),
    Effect("axis_misalignment",
           "the wheel's true spin axis differs from the nominal one (identification: a tilt "
           "perpendicular to the nominal axis)",
           (_p("spin_axis_B", "", "direction", "the true spin axis in the body (normalised)",
               default=None, example=[0.6, 0.58, 0.55]),),
           {"truth": ALL, "identify_spacecraft": ALL}, wheel="one", controller_via="spin_axes"),
    Effect("inertia_error", "J_true = J (satellite file) + delta_J",
           (_p("delta_J_kg_m2", "kg·m²", "sym3", "inertia error delta_J (J + delta_J positive "
               "definite)", default=[[0.0] * 3] * 3,
               example=[[0.0433, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),),
           {"truth": ALL, "identify_spacecraft": ALL}, wheel="none",
           controller_via="inertia_kg_m2"),
    Effect("wheel_imbalance",
           "a torque turning with the rotor, growing with Omega^2 (Masterson et al. 2002); at "
           "the wheel speed, far above the control rate: no controller model takes it",
           (_p("static_kg_m", "kg·m", "nonneg", "static imbalance U_s = m r (a force; torque via "
               "the wheel's position)", example=0.0),
            _p("dynamic_kg_m2", "kg·m²", "nonneg", "dynamic imbalance U_d (a rotor product of "
               "inertia)", example=2e-7),
            _p("phase_rad", "rad", "real", "the imbalance's angle phi at rotor angle 0",
               example=0.3),
            _p("position_m", "m", "vec3", "the wheel's position r_i in the body (static part)",
               default=[0.0, 0.0, 0.0], example=[0.1, 0.0, 0.0])),
           {"truth": Use(required=("static_kg_m", "dynamic_kg_m2"),
                         optional=("phase_rad", "position_m")),
            "identify_spacecraft": Use(required=("static_kg_m", "dynamic_kg_m2", "phase_rad"),
                                       note="static_kg_m must be 0; no position_m")},
           wheel="one"),
)}


def names(layer: str) -> tuple[str, ...]:
    """The effects ``layer`` implements, in the table's order."""
    if layer not in LAYERS:
        raise ValueError(f"unknown layer {layer!r} (known: {', '.join(LAYERS)})")
    return tuple(n for n, e in EFFECTS.items() if layer in e.layers)


def effects(layer: str) -> dict[str, Effect]:
    return {n: EFFECTS[n] for n in names(layer)}


def keys(layer: str, name: str) -> tuple[str, ...]:
    """The keys ``layer`` takes for ``name`` (KeyError for an effect the layer does not take)."""
    e = EFFECTS[name]
    if layer not in e.layers:
        raise KeyError(f"{layer} does not implement {name}")
    return e.accepted(layer)


__all__ = ["ALL", "ANY", "EFFECTS", "Effect", "LAYERS", "Param", "Use", "effects", "keys", "names"]
