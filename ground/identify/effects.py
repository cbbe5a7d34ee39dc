"""The candidate-effects library: every effect `groundsim identify` can look for.

The names, keys and units are the table's (:data:`flightsw.effects.EFFECTS`, layers
``identify_wheel`` and ``identify_spacecraft``: the same table the truth model
(ground/effects.py), the EPOS4 emulator's ``WheelTruth.from_effects`` and
``flightsw.config.EffectConfig`` use). This module gives each its level's view: the level it
belongs to, whether it is per wheel, and how it enters the model:

* ``linear``: a regressor column in a linear least-squares problem (spacecraft level: the
  ICL regression ΔJω + 𝒰 = 𝒴θ + Σ regressor·parameter);
* ``term``: a nonlinear term of the wheel model (a parameter of the simulation in
  :mod:`ground.identify.wheel`), fitted by Gauss–Newton on the simulation output.

Sign conventions (SI throughout):

* ``coulomb_friction`` {torque_Nm}: the friction torque on the wheel is −τ_c·sign(Ω), so the
  wheel passes +τ_c·sign(Ω_i)·ŝ_i to the body (the torque a wheel delivers to the body is
  φu plus its friction, as in ground/effects.py). Positive τ_c is physical friction.
* ``viscous_friction`` {coefficient_Nm_s_per_rad}: friction −b·Ω on the wheel, +b·Ω_i·ŝ_i on
  the body.
* ``current_deadband`` {width_A}: the drive's current loop produces no current for
  |I_cmd| ≤ w and I_cmd − sign(I_cmd)·w beyond it (current mode).
* ``transport_delay`` {delay_s}: the drive applies the command d seconds late.
* ``speed_filter`` {time_constant_s}: the reported speed is the true speed through a
  first-order low-pass filter.
* ``torque_scale`` {scale}: the motor's torque is scale·K_t·I (a torque constant error).
* ``speed_quantization`` {step_rad_s}: the reported speed is rounded to a multiple of step.
* ``gravity_gradient`` {scale}: scale · 3μ/|r|⁵ · r_B × (J r_B).
* ``constant_torque`` {torque_Nm: [x, y, z]}: a constant body-frame disturbance torque.
* ``axis_misalignment`` {spin_axis_B: [x, y, z]} per wheel: the true spin axis (normalised);
  fitted as a tilt perpendicular to the nominal axis (the part along it is the health's).
* ``inertia_error`` {delta_J_kg_m2: 3×3 symmetric}: J_true = J + ΔJ. The scale of J against the
  health θ is fixed only by the wheel-speed rows; when they cannot fix it the output says so
  and reports ΔJ without its component along J.
* ``wheel_imbalance`` {static_kg_m, dynamic_kg_m2, phase_rad} per wheel: the torque
  Ω_i² U_d e(ψ_i + φ) turning with the rotor angle ψ_i (integrated from the logged Ω_i) in the
  plane ⊥ ŝ_i. The static part cannot be told from the body rates without the wheel's lever
  arm (see :mod:`ground.identify.spacecraft`): it is reported 0 and a declared nonzero
  static_kg_m is rejected (fold m·r·(axial offset) into dynamic_kg_m2).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from flightsw.effects import EFFECTS, Effect, effects


@dataclass(frozen=True)
class EffectDef:
    name: str
    keys: tuple[str, ...]          # parameter keys, in the order of the fit vector
    level: str                     # "wheel" | "spacecraft"
    per_wheel: bool
    kind: str                      # "linear" | "term"
    modes: tuple[str, ...] = ("velocity", "current")   # wheel level: command modes it applies to
    vector_key: str | None = None  # a key whose value is a 3-vector or a 3×3 matrix
    units: tuple[str, ...] = ()    # one per key (SI; "" dimensionless)
    doc: str = ""


# the command modes a wheel-level model knows (the drive's torque mode is not identified)
_MODEL_MODES = ("velocity", "current")


def _view(e: Effect, level: str) -> EffectDef:
    layer = "identify_wheel" if level == "wheel" else "identify_spacecraft"
    keys = e.accepted(layer)
    vec = [k for k in keys if e.param(k).kind in ("vec3", "direction", "sym3")]
    return EffectDef(e.name, keys, level, e.wheel != "none", "term" if level == "wheel" else "linear",
                     modes=tuple(m for m in e.modes if m in _MODEL_MODES),
                     vector_key=vec[0] if vec else None,
                     units=tuple(e.param(k).unit for k in keys), doc=e.meaning)


WHEEL_EFFECTS: dict[str, EffectDef] = {n: _view(e, "wheel") for n, e in effects("identify_wheel").items()}
SPACECRAFT_EFFECTS: dict[str, EffectDef] = {n: _view(e, "spacecraft")
                                            for n, e in effects("identify_spacecraft").items()}
MATRIX_KEYS = {k for e in SPACECRAFT_EFFECTS.values() for k in e.keys
               if EFFECTS[e.name].param(k).kind == "sym3"}


def library(level: str) -> dict[str, EffectDef]:
    return WHEEL_EFFECTS if level == "wheel" else SPACECRAFT_EFFECTS


def check_effect(level: str, name: str, wheel: Any, parameters: Any, n_wheels: int | None,
                 where: str) -> str | None:
    """Return an error message (naming ``where``) if a declared effect is malformed, else None."""
    lib = library(level)
    if name not in lib:
        return f"{where}.name: unknown {level}-level effect {name!r} (known: {', '.join(sorted(lib))})"
    d = lib[name]
    if d.per_wheel:
        if not isinstance(wheel, int) or isinstance(wheel, bool) or wheel < 1 or \
                (n_wheels is not None and wheel > n_wheels):
            rng = f"1..{n_wheels}" if n_wheels else ">= 1"
            return f"{where}.wheel: {name} is per wheel: give a wheel number {rng}, got {wheel!r}"
    elif wheel is not None:
        return f"{where}.wheel: {name} is spacecraft-wide: wheel must be null, got {wheel!r}"
    if not isinstance(parameters, dict):
        return f"{where}.parameters: must be a mapping"
    for k in parameters:
        if k not in d.keys:
            return f"{where}.parameters.{k}: unknown key for {name} (known: {', '.join(d.keys)})"
    for k in d.keys:
        if k not in parameters:
            return f"{where}.parameters.{k}: missing for {name}"
        v = parameters[k]
        num = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)   # noqa: E731
        if k in MATRIX_KEYS:
            ok = isinstance(v, (list, tuple)) and len(v) == 3 and all(
                isinstance(r, (list, tuple)) and len(r) == 3 and all(num(x) for x in r) for r in v)
            if not ok:
                return f"{where}.parameters.{k}: must be a 3×3 list of numbers, got {v!r}"
            if any(abs(v[i][j] - v[j][i]) > 1e-12 * max(1.0, abs(v[i][j])) for i in range(3)
                   for j in range(3)):
                return f"{where}.parameters.{k}: must be symmetric"
        elif d.vector_key == k:
            ok = isinstance(v, (list, tuple)) and len(v) == 3 and all(num(x) for x in v)
            if not ok:
                return f"{where}.parameters.{k}: must be a list of 3 numbers, got {v!r}"
            if EFFECTS[name].param(k).kind == "direction" and sum(x * x for x in v) < 1e-12:
                return f"{where}.parameters.{k}: must be a nonzero direction"
        elif not isinstance(v, (int, float)) or isinstance(v, bool):
            return f"{where}.parameters.{k}: must be a number, got {v!r}"
        elif name == "wheel_imbalance" and k == "static_kg_m" and v != 0:
            return (f"{where}.parameters.{k}: the spacecraft level cannot use a static imbalance "
                    "(its torque needs the wheel's lever arm): give 0 and fold m·r times the "
                    "wheel's axial offset into dynamic_kg_m2")
    return None
